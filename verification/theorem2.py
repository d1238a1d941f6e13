"""``thm2.min_interval_bound``: the paper's Table 2 and eq. (33) on every interval.

``eta_bar_i = beta_i sum_j a_ij c_bar_ij e_bar_i`` (below eq. 29) with the
sups taken along the run.  With a switching topology ``a_ij`` is not one
constant: the run-wide bound uses the *union* of the links over all phases,
each link's ``c_bar_ij`` being the sup of ``c_ij`` over the times that link is
active (``eta_i >= -eta_bar_i`` must hold in every phase); the per-interval
bound uses the links active at some time during that interval and the sups
inside it.  Sups are taken over the Gauss-Lobatto samples of every step
(which include both step ends), so they can only under-estimate the true sup
and the resulting lower bounds can only be larger (stricter) than the true
ones.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .context import Context
from .report import Table2Row
from .result import CheckResult, Link, Location, Status, Tolerance, per_label, reduce_links


def _step_sups(ctx: Context) -> tuple[np.ndarray, np.ndarray]:
    """Per step: sup |e_i| (S x n) and sup c_p (S x P) over its sample nodes."""
    sol, lay, nodes = ctx.sol, ctx.cl.layout, ctx.settings.nodes
    e_sup = np.zeros((sol.n_steps, lay.n_agents))
    c_sup = np.zeros((sol.n_steps, 2 * lay.n_edges))
    for ps in ctx.samples:
        steps = ps.step[::nodes]
        e_sup[steps] = np.abs(ps.out["e"]).reshape(steps.size, nodes, -1).max(1)
        c_sup[steps] = ps.x[:, lay.c].reshape(steps.size, nodes, -1).max(1)
    return e_sup, c_sup


def _active(ctx: Context) -> np.ndarray:
    """``a_ij`` per step and directed pair (from the step's topology phase)."""
    return ctx.cl.layout.adjacency[ctx.sol.phase].reshape(ctx.sol.n_steps, -1)


@dataclass(frozen=True, eq=False)
class _Agent:
    row: Table2Row
    links: list


def _agent(ctx: Context, i: int, e_sup, c_sup, act, tol: Tolerance) -> _Agent:
    sol, lay, par = ctx.sol, ctx.cl.layout, ctx.cl.scenario.parameters
    ev = np.concatenate([[0.0], sol.event_times(i)])
    own = [p for p, (a, _) in enumerate(lay.pairs) if a == i]
    sc = c_sup[:, own] * act[:, own]
    e_bar = float(e_sup[:, i].max())
    c_bar = float(sc.max(0).sum()) if own else 0.0
    fbar, delta, beta = par.fbar[i], par.delta[i], par.beta[i]
    eta_bar = beta * c_bar * e_bar
    low, upper = fbar / (eta_bar + delta), fbar / delta
    tau = np.diff(ev)
    k_step = np.searchsorted(ev, sol.t0 + sol.h / 2, side="right") - 1
    starts = np.flatnonzero(np.r_[True, np.diff(k_step) != 0])
    k_of = k_step[starts]
    e_k = np.maximum.reduceat(e_sup[:, i], starts)
    c_k = np.maximum.reduceat(sc, starts, axis=0).sum(1) if own else np.zeros(starts.size)
    low_k = fbar / (beta * c_k * e_k + delta)
    done = k_of < tau.size
    ki = k_of[done]
    t_end, j_end = ev[1:][ki], _j_at(sol, ev[1:][ki])
    links = [Link("(33) interval k >= fbar_i/(eta_bar_i^k + delta_i), sups inside interval k",
                  tau[ki] - low_k[done], tau[ki] + low_k[done], t_end, j_end, agent=np.full(ki.size, i), tolerance=tol),
             Link("interval <= fbar_i/delta_i (df_i/dt <= -delta_i)", upper - tau, upper + tau, ev[1:],
                  _j_at(sol, ev[1:]), agent=np.full(tau.size, i), tolerance=tol),
             Link("open last interval <= fbar_i/delta_i", np.array([upper - (sol.t_end - ev[-1])]),
                  np.array([upper + sol.t_end - ev[-1]]), np.array([sol.t_end]), np.array([sol.final_j]),
                  agent=np.array([i]), tolerance=tol)]
    if tau.size:
        k = int(np.argmin(tau))
        links.insert(0, Link("Table 2: min_i >= low_i", np.array([tau[k] - low]), np.array([tau[k] + low]),
                             ev[k + 1:k + 2], _j_at(sol, ev[k + 1:k + 2]), agent=np.array([i]), tolerance=tol))
    pim = float((tau[ki] - low_k[done]).min()) if ki.size else None
    row = Table2Row(i + 1, low, float(tau.min()) if tau.size else None, int(tau.size), upper, eta_bar, c_bar, e_bar, pim)
    return _Agent(row, links)


def _j_at(sol, times: np.ndarray) -> np.ndarray:
    jt = np.array([r.t for r in sol.jumps])
    return np.searchsorted(jt, times, side="left") + 1 if jt.size else np.zeros(len(times), dtype=int)


def _tolerance(ctx: Context) -> Tolerance:
    """Event times are known to the widest root bracket: an interval to twice that."""
    bracket = max((r.bracket for r in ctx.sol.jumps), default=0.0)
    return Tolerance(ctx.settings.tolerance.rtol, 2 * bracket)


def table2(ctx: Context) -> tuple:
    """Table 2 rows and the links of every agent."""
    e_sup, c_sup = _step_sups(ctx)
    act, tol = _active(ctx), _tolerance(ctx)
    agents = [_agent(ctx, i, e_sup, c_sup, act, tol) for i in range(ctx.cl.layout.n_agents)]
    return tuple(a.row for a in agents), [lk for a in agents for lk in a.links]


def min_interval_bound(ctx: Context, rows: tuple, links: list) -> CheckResult:
    """``thm2.min_interval_bound``: min_i >= low_i for every agent, eq. (33) per interval, intervals <= fbar/delta."""
    intervals = sum(r.total for r in rows)
    status, margin, where, summaries = reduce_links(links, intervals)
    reason = {Status.FAIL: f"an inter-event interval is outside its bound ({where.step if where else ''})",
              Status.INCONCLUSIVE: "no agent has a complete inter-event interval"}.get(status, "")
    tol = {**_tolerance(ctx).to_dict(), "atol_rule": "twice the widest event root bracket (seconds)"}
    return CheckResult("thm2.min_interval_bound", "every inter-event interval of agent i is at least "
                       "low_i = fbar_i/(eta_bar_i + delta_i) (Table 2), at least fbar_i/(eta_bar_i^k + delta_i) with "
                       "the sups inside it, and at most fbar_i/delta_i", "(29)-(33), Table 2", status, margin, where,
                       intervals, tol, {"links": per_label(summaries), "a_ij": "run-wide: union of the links over all "
                       "phases with c_bar_ij = sup of c_ij while the link is active; per interval: links active "
                       "during the interval"}, reason)


def required_min_interval(ctx: Context, rows: tuple, seconds: float) -> CheckResult:
    """``user.min_interval``: every agent's observed minimum interval is at least ``seconds``."""
    have = [r for r in rows if r.min is not None]
    if not have:
        return CheckResult("user.min_interval", f"every agent's minimum inter-event interval >= {seconds:g} s",
                           "(33)", Status.INCONCLUSIVE, None, None, 0, {}, {}, "no complete inter-event interval")
    worst = min(have, key=lambda r: r.min)
    margin = worst.min - seconds
    status = Status.PASS if margin >= 0 else Status.FAIL
    return CheckResult("user.min_interval", f"every agent's minimum inter-event interval >= {seconds:g} s", "(33)",
                       status, margin, Location(agent=worst.agent, step="observed min_i - required"), len(have),
                       {"rtol": 0.0, "atol": 0.0}, {"required": seconds,
                       "min": {r.agent: r.min for r in have}},
                       "" if status is Status.PASS else f"agent {worst.agent} has an interval of {worst.min:.6g} s")
