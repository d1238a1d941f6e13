"""``thm1.invariants``: the properties Section III-C states hold at all times.

``c_ij = c_ji``, ``c_hat_ij = c_hat_ji`` (gains are stored per directed pair,
so this is a real check), ``c_ij >= c_hat_ij >= 1``, ``0 <= f_i <= fbar_i``,
``df_i/dt <= 0`` and ``sum_i u_i = 0`` on each component, at every sample
point and at both sides of every jump.
"""

from __future__ import annotations

import numpy as np

from .context import Context
from .result import CheckResult, Link, LinkKind, LinkPool, Status, per_label


def _flat(label, slack, scale, t, j, tol, phase=None, comp=None, agent=None, edge=None, pairs=(),
          kind=LinkKind.INEQUALITY, extra=None):
    """A 2-D link: per-point-per-index arrays (N x m), t and j per point, index arrays of length m."""
    arr = lambda idx: None if idx is None else np.asarray(idx)  # noqa: E731
    return Link(label, slack, scale, t, j, comp, phase, arr(agent), arr(edge), pairs, tol, kind, extra)


def _states(ctx: Context):
    """(t, j, X, phase, fdot, bracket) blocks: every phase's samples, then the states before and after each jump."""
    root_tol = float(ctx.sol.settings.events.root_tol)
    for ps in ctx.samples:
        yield ps.t, ps.j, ps.x, ps.phase, ps.der["fdot"], root_tol
    J = ctx.jumps
    if J.jt.size:
        br = np.maximum(np.array([r.bracket for r in ctx.sol.jumps]), root_tol)[:, None]
        yield J.jt, J.jj - 1, J.x_before, None, J.fdot_before, br
        yield J.jt, J.jj, J.x_after, None, J.fdot_after, br


#: How the event-location allowance of ``f_i >= 0`` is computed (reported with the result).
F_ATOL_RULE = ("|df_i/dt| at the point x max(root_tol, the jump's root bracket): f at a reported event time "
               "(the bracket's right end) may be that far below 0")


def _state_links(ctx: Context) -> list:
    lay, par = ctx.cl.layout, ctx.cl.scenario.parameters
    tol = ctx.settings.tolerance
    E = lay.n_edges
    fbar = np.asarray(par.fbar)
    agents, edges = np.arange(lay.n_agents), np.arange(0, 2 * E, 2)
    links = []
    for t, j, X, phase, fdot, bracket in _states(ctx):
        c, ch, f = X[:, lay.c], X[:, lay.c_hat], X[:, lay.f]
        kw = dict(phase=phase, pairs=lay.pairs)
        for name, g in (("c", c), ("c_hat", ch)):
            a, b = g[:, 0::2], g[:, 1::2]
            links.append(_flat(f"{name}_ij = {name}_ji", -np.abs(a - b), np.abs(a) + np.abs(b), t, j, tol,
                               edge=edges, kind=LinkKind.EQUALITY, **kw))
        allp = np.arange(2 * E)
        links.append(_flat("c_ij >= c_hat_ij", c - ch, np.abs(c) + np.abs(ch), t, j, tol, edge=allp, **kw))
        links.append(_flat("c_hat_ij >= 1", ch - 1.0, np.abs(ch) + 1.0, t, j, tol, edge=allp, **kw))
        links.append(_flat("f_i >= 0", f, np.abs(f), t, j, tol, phase=phase, agent=agents,
                           extra=np.abs(fdot) * bracket))
        links.append(_flat("f_i <= fbar_i", fbar - f, np.abs(f) + fbar, t, j, tol, phase=phase, agent=agents))
    return links


def _flow_links(ctx: Context) -> list:
    tol, links = ctx.settings.tolerance, []
    for ps in ctx.samples:
        fd = ps.der["fdot"]
        links.append(_flat("df_i/dt <= 0", -fd, np.abs(fd), ps.t, ps.j, tol, phase=ps.phase,
                           agent=np.arange(fd.shape[1])))
        u = ps.out["u"]
        for comp in ctx.cl.components[ps.phase]:
            uc = u[:, list(comp)]
            links.append(Link("sum_i u_i = 0 on the component", -np.abs(uc.sum(1)), np.abs(uc).sum(1), ps.t, ps.j,
                              tuple(comp), ps.phase, tolerance=tol, kind=LinkKind.EQUALITY))
    return links


class Invariants:
    """``thm1.invariants`` (Section III-C, eqs. (3), (5), (8), (9)), reduced chunk by chunk."""

    def __init__(self, settings) -> None:
        self.settings, self.pool = settings, LinkPool()

    def update(self, ctx: Context) -> None:
        self.pool.add(_state_links(ctx) + _flow_links(ctx),
                      sum(ps.size for ps in ctx.samples) + 2 * int(ctx.jumps.jt.size))

    def result(self) -> CheckResult:
        status, margin, where, summaries = self.pool.reduce()
        reason = {Status.FAIL: f"an invariant is violated: {where.step if where else ''}",
                  Status.INCONCLUSIVE: "nothing to check"}.get(status, "")
        tolerance = {**self.settings.tolerance.to_dict(), "f_atol_rule": F_ATOL_RULE}
        return CheckResult("thm1.invariants", "c_ij = c_ji, c_hat_ij = c_hat_ji, c_ij >= c_hat_ij >= 1, "
                           "0 <= f_i <= fbar_i, df_i/dt <= 0, sum_i u_i = 0 on each component",
                           "Section III-C, (3), (5), (8), (9)", status, margin, where, self.pool.points, tolerance,
                           {"links": per_label(summaries)}, reason)


def invariants(ctx: Context) -> CheckResult:
    """``thm1.invariants`` on one context."""
    acc = Invariants(ctx.settings)
    acc.update(ctx)
    return acc.result()
