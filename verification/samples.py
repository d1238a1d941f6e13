"""The solution's dense output evaluated at Gauss-Lobatto nodes of every step.

Inside a step the solution is smooth (steps are cut at every jump, mode
switch and topology switch), so the nodes of each step, which include both of
its ends, see every point where an inequality could be tightest next to a
jump, and the Lobatto weights integrate ``||x_tilde||^2`` along the step
(exact for polynomials of degree ``2 nodes - 3``).  All CasADi evaluations are
mapped over the points in chunks; there is no per-point Python loop.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from .derivatives import DER_NAMES, derivatives_function

#: Largest number of points per mapped CasADi call (bounds memory).
CHUNK = 20000


def lobatto(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Gauss-Lobatto nodes and weights on ``[0, 1]`` (both ends included)."""
    if n < 2:
        raise ValueError("Gauss-Lobatto needs at least 2 nodes")
    P = np.polynomial.legendre.Legendre.basis(n - 1)
    inner = np.sort(P.deriv().roots().real) if n > 2 else np.zeros(0)
    x = np.concatenate([[-1.0], inner, [1.0]])
    w = 2.0 / (n * (n - 1) * P(x) ** 2)
    return (x + 1) / 2, w / 2


@dataclass(frozen=True, eq=False)
class PhaseSamples:
    """All sample points of one topology phase, in hybrid-time order.

    Attributes
    ----------
    phase : int
    t, j, step : ndarray, shape (N,)
        Time, hybrid index and step index of each point.
    node : ndarray of int, shape (N,)
        Lobatto node index within its step (0 = step start, nodes-1 = step end).
    weight : ndarray, shape (N,)
        Quadrature weight ``h * w_node`` of each point.
    x : ndarray, shape (N, n_state)
    out : dict of ndarray
        ``ClosedLoop.outputs`` at the points.
    der : dict of ndarray
        ``V, Vdot, V1, V1dot, V2dot, V3dot`` (N x n_components) and ``fdot``,
        ``chatdot`` from the true flow map.
    """

    phase: int
    t: np.ndarray
    j: np.ndarray
    step: np.ndarray
    node: np.ndarray
    weight: np.ndarray
    x: np.ndarray
    out: dict
    der: dict

    @property
    def size(self) -> int:
        return int(self.t.size)


def evaluate_derivatives(cl, phase: int, t: np.ndarray, X: np.ndarray, theta1: np.ndarray,
                         theta2: np.ndarray) -> dict:
    """:data:`DER_NAMES` at points ``(t[k], X[k])`` of ``phase`` (mapped, chunked)."""
    fn = derivatives_function(cl, phase)
    parts = []
    for a in range(0, t.size, CHUNK):
        b = min(a + CHUNK, t.size)
        m = fn.map(b - a)
        res = m(t[None, a:b], X[a:b].T, cl.p_value, theta1, theta2)  # one column each: broadcast
        parts.append([np.asarray(v).T for v in res])
    if not parts:
        return {k: np.zeros((0, int(fn.size1_out(k)))) for k in DER_NAMES}
    return {k: np.concatenate([p[i] for p in parts]) for i, k in enumerate(DER_NAMES)}


def evaluate_outputs(cl, phase: int, t: np.ndarray, X: np.ndarray) -> dict:
    """The named outputs of ``ClosedLoop.outputs`` at the points ``(t, X)``.

    Those that are vector formulas of the state (x, e, u, eta, q, ...) with
    NumPy (:func:`~etdac.model.outputs_numpy.numpy_outputs`, equal to the
    CasADi Functions to round-off: ``tests/test_outputs_numpy.py``; mapping
    the CasADi Function over 3e5 points cost a third of ``verify``), ``rdot``
    (CasADi's derivative of the references, a function of ``t`` alone) from
    CasADi in chunks of :data:`CHUNK` points.
    """
    from ..model.closed_loop import OUTPUT_NAMES
    from ..model.outputs_numpy import NUMPY_OUTPUTS, numpy_outputs
    out = numpy_outputs(cl.scenario, phase, t, X)
    rdot, p = _rdot_function(cl, phase), cl.p_value
    parts = [np.asarray(rdot.map(min(CHUNK, t.size - a))(t[None, a:a + CHUNK], p)).T for a in range(0, t.size, CHUNK)]
    out["rdot"] = np.concatenate(parts) if parts else np.zeros((0, cl.scenario.n_agents))
    assert set(out) == set(OUTPUT_NAMES) and set(NUMPY_OUTPUTS) | {"rdot"} == set(OUTPUT_NAMES)
    return {k: out[k] for k in OUTPUT_NAMES}


def _rdot_function(cl, phase: int) -> ca.Function:
    """``(t, p) -> dr/dt`` of ``cl``'s references (kept per structure and phase)."""
    return cl.derived(("rdot", phase),
                      lambda: ca.Function(f"rdot_{phase}", [cl.t, cl.p], [cl.outputs_expr(phase)["rdot"]]))


def evaluate_all(cl, phase: int, t: np.ndarray, X: np.ndarray, theta1: np.ndarray,
                 theta2: np.ndarray) -> tuple[dict, dict]:
    """Outputs and :data:`DER_NAMES` at points ``(t[k], X[k])``: generated C when a compiler exists
    (:mod:`.kernel`), else CasADi's virtual machine; the same expressions either way."""
    from .kernel import point_kernel
    kern = point_kernel(cl)
    if kern is None:
        return evaluate_outputs(cl, phase, t, X), evaluate_derivatives(cl, phase, t, X, theta1, theta2)
    return kern(phase, t, X, cl.p_value, theta1, theta2)


def sample_phases(sol, cl, constants, nodes: int = 5) -> tuple:
    """:class:`PhaseSamples` of every phase at ``nodes`` Gauss-Lobatto nodes per step."""
    theta, w = lobatto(nodes)
    out = []
    for k in range(len(cl.components)):
        steps = np.flatnonzero(sol.phase == k)
        powers = theta[:, None] ** np.arange(1, sol.G.shape[2] + 1)[None, :]
        X = sol.y0[steps, None, :] + np.einsum("pk,snk->spn", powers, sol.G[steps])
        t = sol.t0[steps, None] + sol.h[steps, None] * theta[None, :]
        flat = (steps.size * nodes,)
        X = X.reshape(flat + (sol.y0.shape[1],))
        t = t.reshape(flat)
        th1 = np.array([c.theta1 for c in constants[k]])
        th2 = np.array([c.theta2 for c in constants[k]])
        out.append(PhaseSamples(
            k, t, np.repeat(sol.j[steps], nodes), np.repeat(steps, nodes), np.tile(np.arange(nodes), steps.size),
            (sol.h[steps, None] * w[None, :]).reshape(flat), X, *evaluate_all(cl, k, t, X, th1, th2)))
    return tuple(out)
