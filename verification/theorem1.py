"""Checks of Theorem 1: the flow inequality (26), jumps, the integrated bound (27).

Each function takes the shared :class:`~.context.Context` and returns one
:class:`~.result.CheckResult`.
"""

from __future__ import annotations

import numpy as np

from .context import Context
from .proof import PROOF_STEPS, eq26
from .result import CheckResult, Link, Status, per_label, reduce_links, summarise


def _all_terms(ctx: Context):
    return [T for phase in ctx.terms for T in phase]


def _result(cid: str, claim: str, equation: str, links: list, points: int, ctx: Context,
            details: dict | None = None, fail_reason: str = "", empty_reason: str = "nothing to check") -> CheckResult:
    status, margin, where, summaries = reduce_links(links, points)
    reason = {Status.FAIL: fail_reason or (where.step if where else "violated"),
              Status.INCONCLUSIVE: empty_reason}.get(status, "")
    if status is Status.FAIL and where is not None and fail_reason:
        reason = f"{fail_reason} (worst: {where.step})"
    return CheckResult(cid, claim, equation, status, margin, where, points, ctx.settings.tolerance.to_dict(),
                       {"links": per_label(summaries), **(details or {})}, reason)


def proof_step(ctx: Context, cid: str) -> CheckResult:
    """One of ``proof.eq17`` ... ``proof.eq25``, on every sample point of every component."""
    claim, equation, build = PROOF_STEPS[cid]
    terms = _all_terms(ctx)
    links = [lk for T in terms for lk in build(T, ctx.settings.tolerance)]
    return _result(cid, claim, equation, links, sum(T.t.size for T in terms), ctx,
                   fail_reason="a step of the proof does not hold at a sample point")


def flow_inequality(ctx: Context) -> CheckResult:
    """``thm1.flow_inequality``: dV/dt <= -gamma||x~||^2 + mu_bar1 exp(-mu2 t) during flows (eq. 26)."""
    terms = _all_terms(ctx)
    links = [lk for T in terms for lk in eq26(T, ctx.settings.tolerance)]
    return _result("thm1.flow_inequality",
                   "during flows dV/dt <= -gamma ||x_tilde||^2 + mu_bar1 exp(-mu2 t), per component "
                   "(dV/dt by jtimes along the true flow)", "(26)", links,
                   sum(T.t.size for T in terms), ctx, fail_reason="dV/dt exceeds the bound of (26)")


def jump_nonincrease(ctx: Context) -> CheckResult:
    """``thm1.jump_nonincrease``: V(after) <= V(before) at every event, per firing agents' component."""
    J = ctx.jumps
    links = []
    for k in np.unique(J.phase):
        for ci in np.unique(J.comp[J.phase == k]):
            m = (J.phase == k) & (J.comp == ci)
            comp = ctx.cl.components[k][ci]
            agent = np.array([J.agents[r][0] for r in np.flatnonzero(m)])
            links.append(Link("V(after jump) <= V(before jump)", J.V_before[m] - J.V_after[m],
                              np.abs(J.V_before[m]) + np.abs(J.V_after[m]), J.t[m], J.j[m], tuple(comp), int(k),
                              agent=agent, tolerance=ctx.settings.tolerance))
    dV = J.V_after - J.V_before
    events = [{"t": float(J.t[r]), "j": int(J.j[r]), "agents": [a + 1 for a in J.agents[r]],
               "dV": float(dV[r]), "theta1_times_reset": float(J.predicted[r])} for r in range(J.size)]
    details = {"events": events, "max_dV": float(dV.max()) if J.size else None,
               "increases": int((dV > 0).sum()),
               "dV_minus_theta1_reset_max_abs": float(np.abs(dV - J.predicted).max()) if J.size else None}
    return _result("thm1.jump_nonincrease", "V does not increase at any event (what a hybrid Lyapunov argument "
                   "needs for (27) across events)", "(12), (13b), (27)", links, J.size, ctx, details,
                   fail_reason="V2 = theta1 sum f_i jumps by theta1 (fbar_i - f_i(t-)) = theta1 fbar_i at each event "
                               "of agent i, so V increases at every jump; the proof integrates (26) across events as "
                               "if V were continuous", empty_reason="no events in the run")


def integrated_bound(ctx: Context) -> CheckResult:
    """``thm1.integrated_bound``: V(t) + gamma int ||x~||^2 <= V(0) + mu_bar1/mu2 (1 - e^{-mu2 t}) <= V(0) + mu_bar1/mu2."""
    links, corrected, starts = [], [], []
    for ps, phase_terms in zip(ctx.samples, ctx.terms):
        for ci, T in enumerate(phase_terms):
            out = _integrated_links(ctx, ps, ci, T)
            if out is None:
                continue
            links += out[0]
            corrected.append(out[1])
            starts.append(out[2])
    points = sum(lk.t.size for lk in links[::2]) + len(starts)
    details = {"jump_corrected": per_label([s for s in map(summarise, corrected) if s is not None]),
        "phase_starts": starts,
        "note": "evaluated per phase and component from the phase start tau (V and constants change at a "
                "topology switch): V(t) + gamma int_tau^t ||x~||^2 <= V(tau) + mu_bar1/mu2 (e^{-mu2 tau} - "
                "e^{-mu2 t}); jump_corrected adds the observed V increments at events to the bound, which is "
                "what (26) alone supports"}
    return _result("thm1.integrated_bound",
                   "V(t) + gamma int_0^t ||x_tilde||^2 <= V(0) + mu_bar1/mu2 (1 - e^{-mu2 t}) <= V(0) + mu_bar1/mu2, "
                   "per component and phase", "(27)", links, points, ctx, details,
                   fail_reason="the integrated bound (27) is exceeded; V jumps up at events "
                               "(see thm1.jump_nonincrease) and (27) ignores the jumps")


def _integrated_links(ctx: Context, ps, ci: int, T):
    if ps.size == 0:
        return None
    par, c = ctx.cl.scenario.parameters, T.const
    nodes = ctx.settings.nodes
    steps = ps.size // nodes
    integral = (ps.weight * T.sum_xt2).reshape(steps, nodes).sum(1)
    cum_end = np.cumsum(integral)
    cum_start = cum_end - integral
    ends = np.concatenate([np.arange(steps) * nodes, np.arange(steps) * nodes + nodes - 1])
    cum = np.concatenate([cum_start, cum_end])
    order = np.argsort(ends, kind="stable")
    ends, cum = ends[order], cum[order]
    ends = ends[1:]  # the phase start itself: W = bound by construction
    cum = cum[1:]
    tau, V0 = float(ps.t[0]), float(T.V[0])
    t, j = ps.t[ends], ps.j[ends]
    W = T.V[ends] + par.gamma * cum
    tight = V0 + c.mu_bar1 / par.mu2 * (np.exp(-par.mu2 * tau) - np.exp(-par.mu2 * t))
    loose = np.full_like(t, V0 + c.mu_bar1 / par.mu2 * np.exp(-par.mu2 * tau))
    J = ctx.jumps
    m = (J.phase == ps.phase) & (J.comp == ci)
    jj, dV = J.j[m], (J.V_after - J.V_before)[m]
    steps_dV = np.concatenate([[0.0], np.cumsum(dV)])[np.searchsorted(jj, j, side="right")]
    tol = ctx.settings.tolerance
    mk = lambda label, b: Link(label, b - W, np.abs(W) + np.abs(b), t, j, T.agents, ps.phase, tolerance=tol)
    links = [mk("(27) first inequality: <= V(tau) + mu_bar1/mu2 (e^{-mu2 tau} - e^{-mu2 t})", tight),
             mk("(27) second inequality: <= V(tau) + mu_bar1/mu2 e^{-mu2 tau}", loose)]
    corrected = mk("(27) with the jump increments of V added to the bound", tight + steps_dV)
    start = {"phase": ps.phase + 1, "component": [a + 1 for a in T.agents], "tau": tau, "V_tau": V0,
             "mu_bar1_over_mu2": c.mu_bar1 / par.mu2, "sum_jump_dV": float(dV.sum())}
    return links, corrected, start
