"""The named outputs of the closed loop evaluated with NumPy, for many samples at once.

:meth:`ClosedLoop.evaluate_outputs` evaluates the CasADi output Functions
(the definition the integrator and the verification use); mapping them over
the ~10^5 samples of a run costs seconds (a CasADi ``map`` per call plus the
conversion of its result).  Writing ``trajectory.npz`` needs only a handful of
them, which are short vector formulas; this module evaluates those with NumPy
in milliseconds.  ``tests/test_closed_loop.py`` checks that both give the same
numbers to round-off at random states of every phase.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from .scenario import Scenario

#: Outputs this module evaluates (a subset of ``closed_loop.OUTPUT_NAMES``).
NUMPY_OUTPUTS = ("x", "xtilde", "rbar", "r", "e", "u", "eta", "q", "mu")


def numpy_outputs(sc: Scenario, phase: int, t: np.ndarray, X: np.ndarray,
                  names: tuple[str, ...] = NUMPY_OUTPUTS) -> dict[str, np.ndarray]:
    """Named outputs of ``phase`` at the samples ``(t[k], X[k])``.

    Parameters
    ----------
    sc : Scenario
        Its references, parameters and layout (``a_ij``, components) define the outputs.
    phase : int
        Topology phase whose graph ``a_ij`` and components apply.
    t : numpy.ndarray
        ``(N,)`` times [s].
    X : numpy.ndarray
        ``(N, n_state)`` states ``(z, c, c_hat, f, x_hat)``.
    names : tuple of str
        Which of :data:`NUMPY_OUTPUTS` to return; only what they need is computed.

    Returns
    -------
    dict of str to numpy.ndarray
        Each ``(N, m)``, as :meth:`ClosedLoop.evaluate_outputs` returns them.

    Notes
    -----
    Eq. (1) ``x_i = z_i + r_i``; ``rbar`` the average of ``r`` over the
    connected component of ``i`` in this phase; eq. (4) ``e_i = x_hat_i - x_i``;
    with ``d_ij = x_hat_i - x_hat_j`` and ``mu = mu1 exp(-mu2 t)``:
    eq. (3) ``u_i = -sum_j a_ij c_ij d_ij / (|d_ij| + mu)``, the adaptation term
    ``q_ij = a_ij d_ij^2 / (|d_ij| + mu)`` of eq. (8) and eq. (6)
    ``eta_i = alpha_i sum_j q_ij - beta_i |e_i| sum_j a_ij c_ij``.
    """
    unknown = set(names) - set(NUMPY_OUTPUTS)
    if unknown:
        raise ValueError(f"not evaluated with NumPy: {', '.join(sorted(unknown))}")
    lay = sc.layout
    par = sc.parameters
    t = np.asarray(t, dtype=float).reshape(-1)
    X = np.asarray(X, dtype=float).reshape(t.size, lay.size)
    out: dict[str, np.ndarray] = {}
    r = np.stack([np.broadcast_to(ref(t), t.shape) for ref in sc.references], axis=1)
    x = X[:, lay.z] + r
    out["r"], out["x"] = r, x
    if {"rbar", "xtilde"} & set(names):
        rbar = np.empty_like(r)
        for comp in lay.components(phase):
            idx = list(comp)
            rbar[:, idx] = r[:, idx].mean(axis=1, keepdims=True)
        out["rbar"], out["xtilde"] = rbar, x - rbar
    xh = X[:, lay.x_hat]
    e = xh - x
    out["e"] = e
    mu = par.mu1 * np.exp(-par.mu2 * t)
    out["mu"] = mu[:, None]
    if {"u", "eta", "q"} & set(names):
        pairs, a = lay.pair_array, lay.adjacency[phase]
        d = xh[:, pairs[:, 0]] - xh[:, pairs[:, 1]]
        w = a * d / (np.abs(d) + mu[:, None])
        c = X[:, lay.c]
        q = w * d
        n = sc.n_agents
        owner = pairs[:, 0]
        u, direct, gain = (np.zeros((t.size, n)) for _ in range(3))
        for p in np.nonzero(a)[0]:  # a sum over the directed pairs owned by each agent
            u[:, owner[p]] -= c[:, p] * w[:, p]
            direct[:, owner[p]] += q[:, p]
            gain[:, owner[p]] += c[:, p]
        out["u"], out["q"] = u, q
        out["eta"] = np.asarray(par.alpha) * direct - np.asarray(par.beta) * gain * np.abs(e)
    return {k: out[k] for k in names}
