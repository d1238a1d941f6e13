"""``thm1.invariants``: the properties Section III-C states hold at all times.

``c_ij = c_ji``, ``c_hat_ij = c_hat_ji`` (gains are stored per directed pair,
so this is a real check), ``c_ij >= c_hat_ij >= 1``, ``0 <= f_i <= fbar_i``,
``df_i/dt <= 0`` and ``sum_i u_i = 0`` on each component, at every sample
point and at both sides of every jump.  The links are symbolic
(:class:`~.links.LinkSpec`); :mod:`.kernel` evaluates and reduces them.
"""

from __future__ import annotations

import casadi as ca

from .links import LinkSpec
from .result import CheckResult, LinkKind, LinkPool, Status, per_label
from .terms import Params

#: How the event-location allowance of ``f_i >= 0`` is computed (reported with the result).
F_ATOL_RULE = ("|df_i/dt| at the point x max(root_tol, the jump's root bracket): f at a reported event time "
               "(the bracket's right end) may be that far below 0")


def gain_links(lay, xs, phase: int | None, ordered: bool = True) -> list:
    """``c_ij = c_ji``, ``c_hat_ij = c_hat_ji`` and, when ``ordered`` (adaptive gains), ``c >= c_hat >= 1``.

    Section III-C: every mechanism with the paper's input and gains keeps them; with the
    sigma-modification switched off (fixed gains) only the symmetry is a statement.
    """
    c, ch = xs[lay.c], xs[lay.c_hat]
    links = []
    for name, g in (("c", c), ("c_hat", ch)):
        for e in range(lay.n_edges):
            a, b = g[2 * e], g[2 * e + 1]
            links.append(LinkSpec(f"{name}_ij = {name}_ji", -ca.fabs(a - b), ca.fabs(a) + ca.fabs(b), phase,
                                  edge=2 * e, kind=LinkKind.EQUALITY))
    if ordered:
        for p in range(2 * lay.n_edges):
            links.append(LinkSpec("c_ij >= c_hat_ij", c[p] - ch[p], ca.fabs(c[p]) + ca.fabs(ch[p]), phase, edge=p))
        for p in range(2 * lay.n_edges):
            links.append(LinkSpec("c_hat_ij >= 1", ch[p] - 1.0, ca.fabs(ch[p]) + 1.0, phase, edge=p))
    return links


def state_links(cl, fdot, phase: int | None) -> list:
    """Links on the state alone (gains, resources), at sample points of ``phase`` or (None) at jumps.

    ``fdot`` (SX, per agent) sets the event-location allowance of ``f_i >= 0``.
    """
    lay = cl.layout
    xs = cl.xs
    f = xs[lay.f]
    fbar = Params(cl).fbar
    links = gain_links(lay, xs, phase)
    for i in range(lay.n_agents):
        links.append(LinkSpec("f_i >= 0", f[i], ca.fabs(f[i]), phase, agent=i, extra=ca.fabs(fdot[i])))
    for i in range(lay.n_agents):
        links.append(LinkSpec("f_i <= fbar_i", fbar[i] - f[i], ca.fabs(f[i]) + ca.fabs(fbar[i]), phase, agent=i))
    return links


def flow_links(cl, phase: int, out: dict, der: dict) -> list:
    """Links that hold during flows: ``df_i/dt <= 0`` and ``sum_i u_i = 0`` per component."""
    fd, u = der["fdot"], out["u"]
    links = [LinkSpec("df_i/dt <= 0", -fd[i], ca.fabs(fd[i]), phase, agent=i) for i in range(cl.layout.n_agents)]
    for comp in cl.components[phase]:
        uc = ca.vertcat(*[u[i] for i in comp])
        links.append(LinkSpec("sum_i u_i = 0 on the component", -ca.fabs(ca.sum1(uc)), ca.sum1(ca.fabs(uc)), phase,
                              tuple(comp), kind=LinkKind.EQUALITY))
    return links


def monotone_links(cl, phase: int, der: dict) -> list:
    """``dc_hat_ij/dt >= 0`` (eq. 9 with ``c >= c_hat``), per directed pair (part of ``thm1.gain_convergence``)."""
    lay = cl.layout
    nu = Params(cl).nu
    d, c, ch = der["chatdot"], cl.xs[lay.c], cl.xs[lay.c_hat]
    return [LinkSpec("dc_hat_ij/dt >= 0", d[p], nu[p] * (ca.fabs(c[p]) + ca.fabs(ch[p])), phase, edge=p)
            for p in range(2 * lay.n_edges)]


class Invariants:
    """``thm1.invariants`` (Section III-C, eqs. (3), (5), (8), (9)) from the kernel's reduced links."""

    def __init__(self, settings) -> None:
        self.settings = settings

    def result(self, pool: LinkPool, claim: str | None = None, atol_rule: str | None = None) -> CheckResult:
        """The check from the reduced links; ``claim`` and ``atol_rule`` for a mechanism other than the
        paper's law (:mod:`.mechanism_checks`), whose invariants are not the paper's."""
        status, margin, where, summaries = pool.reduce()
        reason = {Status.FAIL: f"an invariant is violated: {where.step if where else ''}",
                  Status.INCONCLUSIVE: "nothing to check"}.get(status, "")
        if claim is None:
            tolerance = {**self.settings.tolerance.to_dict(), "f_atol_rule": F_ATOL_RULE}
            claim = ("c_ij = c_ji, c_hat_ij = c_hat_ji, c_ij >= c_hat_ij >= 1, 0 <= f_i <= fbar_i, df_i/dt <= 0, "
                     "sum_i u_i = 0 on each component")
            equation = "Section III-C, (3), (5), (8), (9)"
        else:
            tolerance = {**self.settings.tolerance.to_dict(), "declared_atol_rule": atol_rule}
            equation = "(3), (8), (9), the mechanism's invariants"
        return CheckResult("thm1.invariants", claim, equation, status, margin, where, pool.points, tolerance,
                           {"links": per_label(summaries)}, reason)
