"""The solution's dense output evaluated at Gauss-Lobatto nodes of every step.

Inside a step the solution is smooth (steps are cut at every jump, mode
switch and topology switch), so the nodes of each step, which include both of
its ends, see every point where an inequality could be tightest next to a
jump, and the Lobatto weights integrate ``||x_tilde||^2`` along the step
(exact for polynomials of degree ``2 nodes - 3``).  The points are evaluated
by the generated check kernel (:mod:`.kernel`); there is no per-point Python loop.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Largest number of points per mapped CasADi call of the kernel's virtual-machine path (bounds memory).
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
        ``xtilde`` and ``e`` (N x n_agents) at the points.
    der : dict of ndarray
        ``V`` and ``xt2 = ||x_tilde||^2`` per component (N x n_components).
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


def sample_phases(sol, cl, constants, nodes: int, kernel, accumulators, tolerance) -> tuple:
    """:class:`PhaseSamples` of every phase at ``nodes`` Gauss-Lobatto nodes per step.

    Every pointwise link of the phase is evaluated at the nodes and folded
    into ``accumulators[phase]`` by the :class:`~.kernel.CheckKernel` on the way.
    """
    root_tol = float(sol.settings.events.root_tol)
    theta, w = lobatto(nodes)
    out = []
    for k in range(len(cl.components)):
        steps = np.flatnonzero(sol.phase == k)
        # a chunk inside one phase is a range of steps: a slice reads the arrays without copying them
        sel = slice(int(steps[0]), int(steps[-1]) + 1) if steps.size and steps[-1] - steps[0] + 1 == steps.size \
            else steps
        powers = theta[:, None] ** np.arange(1, sol.G.shape[2] + 1)[None, :]
        # G is (steps, state, order): a batched matrix product (twice einsum's speed here)
        X = sol.y0[sel, None, :] + np.matmul(sol.G[sel], powers.T).transpose(0, 2, 1)
        t = sol.t0[sel, None] + sol.h[sel, None] * theta[None, :]
        flat = (steps.size * nodes,)
        X = X.reshape(flat + (sol.y0.shape[1],))
        t = t.reshape(flat)
        j = np.repeat(sol.j[sel], nodes)
        ex = kernel.evaluate(k, 0, t, X, j, root_tol, cl.p_value, constants[k], tolerance, accumulators[k])
        out.append(PhaseSamples(
            k, t, j, np.repeat(steps, nodes), np.tile(np.arange(nodes), steps.size),
            (sol.h[sel, None] * w[None, :]).reshape(flat), X, {"xtilde": ex["xtilde"], "e": ex["e"]},
            {k: ex[k] for k in ("V", "xt2") if k in ex}))   # none for a mechanism other than the paper's law
    return tuple(out)
