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

import numpy as np

from ..integrators.jumps import event_log
from .context import Context
from .report import Table2Row
from .result import CheckResult, Link, LinkPool, Location, Status, per_label


def step_sups(ctx: Context) -> tuple[np.ndarray, np.ndarray]:
    """Per step of the context: sup |e_i| (S x n) and sup c_p (S x P) over its sample nodes."""
    sol, lay, nodes = ctx.sol, ctx.cl.layout, ctx.settings.nodes
    e_sup = np.zeros((sol.n_steps, lay.n_agents))
    c_sup = np.zeros((sol.n_steps, 2 * lay.n_edges))
    for ps in ctx.samples:
        if ps.size == 0:
            continue
        steps = ps.step[::nodes]
        e_sup[steps] = node_max(np.abs(ps.out["e"]).reshape(steps.size, nodes, -1))
        c_sup[steps] = node_max(ps.x[:, lay.c].reshape(steps.size, nodes, -1))
    return e_sup, c_sup


def node_max(a) -> np.ndarray:
    """``a.max(1)`` of a ``(steps, nodes, m)`` array as a maximum of its ``nodes`` slices: the same numbers
    (exact in any order; the sups here are of |e_i| and gains, no signed zeros), one pass per node instead of NumPy's short inner loop per step (3x faster)."""
    out = a[:, 0].copy()
    for q in range(1, a.shape[1]):
        np.maximum(out, a[:, q], out=out)
    return out


def active_pairs(cl) -> np.ndarray:
    """``a_ij`` per phase and directed pair (phases x P), from the layout."""
    return np.asarray(cl.layout.adjacency, dtype=float)


def firings(sol) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Every broadcast after t = 0 of a run or chunk: ``(agent, t, j, bracket)`` arrays in time order."""
    log = event_log(sol.jumps)
    off = log.offsets
    if off[-1] == off[0]:
        return np.zeros(0, dtype=int), np.zeros(0), np.zeros(0, dtype=int), np.zeros(0)
    owner = np.repeat(np.arange(len(log)), np.diff(off))   # the jump of every firing
    return (log.guards[off[0]:off[-1]].astype(int), np.asarray(log.t, dtype=float)[owner],
            log.hybrid_j()[owner].astype(int), np.asarray(log.bracket, dtype=float)[owner])


class _AgentState:
    def __init__(self, t0: float, n_own: int) -> None:
        self.last_t, self.last_j, self.last_br = t0, 0, 0.0
        self.open_e, self.open_c, self.open_has = 0.0, np.zeros(n_own), False
        self.e_bar, self.c_bar = 0.0, np.zeros(n_own)
        self.count, self.tau_min, self.min_at = 0, None, None      # min_at: (t, j, bracket sum)
        self.pim = None


class MinInterval:
    """Table 2 and ``thm2.min_interval_bound``, reduced chunk by chunk.

    Carried per agent: the last event, the sups inside the interval still
    open, the run-wide sups (for ``low_i``), the smallest interval so far.
    Intervals are known to the root brackets of their two events: each is
    allowed that much (plus the relative tolerance).
    """

    def __init__(self, cl, settings, t_start: float) -> None:
        self.cl, self.settings, self.pool = cl, settings, LinkPool()
        lay = cl.layout
        owner = lay.pair_array[:, 0] if len(lay.pairs) else np.zeros(0, dtype=np.int64)
        order = np.argsort(owner, kind="stable")       # pairs owned by agent i, in pair order
        self.own = [list(map(int, o)) for o in np.split(order, np.searchsorted(owner[order],
                                                                                 np.arange(1, lay.n_agents)))]
        self.agents = [_AgentState(t_start, len(o)) for o in self.own]
        self.act = active_pairs(cl)
        self.t_end, self.j_end = t_start, 0

    def update(self, ctx: Context, fired=None) -> None:
        """Add a chunk with dense output: sups per step over its Lobatto nodes (``fired``: its
        :func:`firings`, when the caller has them)."""
        sol = ctx.sol
        e_sup, c_sup = step_sups(ctx)
        last_jump = sol.jumps[-1].j if len(sol.jumps) else 0     # hybrid indices ascend: the last is the largest
        j_max = max(int(sol.j.max()) if sol.n_steps else 0, int(last_jump))
        self.update_arrays(sol.t0 + sol.h / 2, sol.phase, e_sup, c_sup, fired if fired is not None else firings(sol),
                           float(sol.t_end), j_max)

    def update_arrays(self, mid, phase, e_sup, c_sup, fired, t_end: float, j_max: int) -> None:
        """Add pieces of flow at times ``mid`` (steps, or grid samples) with their sups, and the broadcasts
        ``fired = (agent, t, j, bracket)`` among them, all in time order."""
        par, tol = self.cl.scenario.parameters, self.settings.tolerance
        n_steps = int(np.size(mid))
        sc_all = c_sup * self.act[np.asarray(phase, dtype=int)].reshape(n_steps, self.act.shape[1])
        fa, ft, fj, fb = fired
        cat = lambda first, rest: np.concatenate(([first], rest))  # noqa: E731 - np.r_, without its parsing
        e_cols = np.ascontiguousarray(np.transpose(e_sup))          # agent i's sups, contiguous
        intervals = []                                              # per agent, added to the pool at once
        for i, st in enumerate(self.agents):
            own = self.own[i]
            sel = fa == i
            ev, evj, evb = cat(st.last_t, ft[sel]), cat(st.last_j, fj[sel]), cat(st.last_br, fb[sel])
            sc = sc_all[:, own]
            n_iv = ev.size - 1                       # intervals completed in this chunk
            e_q, c_q, has = np.zeros(ev.size), np.zeros((ev.size, len(own))), np.zeros(ev.size, dtype=bool)
            e_q[0], c_q[0], has[0] = st.open_e, st.open_c, st.open_has
            if n_steps:
                k_step = np.searchsorted(ev, mid, side="right") - 1
                starts = np.flatnonzero(cat(True, np.diff(k_step) != 0))
                k_of = k_step[starts]
                e_q[k_of] = np.maximum(e_q[k_of], np.maximum.reduceat(e_cols[i], starts))
                if own:
                    c_q[k_of] = np.maximum(c_q[k_of], np.maximum.reduceat(sc, starts, axis=0))
                has[k_of] = True
                st.e_bar = max(st.e_bar, float(e_cols[i].max()))
                if own:
                    st.c_bar = np.maximum(st.c_bar, sc.max(0))
            fbar, delta, beta = par.fbar[i], par.delta[i], par.beta[i]
            upper = fbar / delta
            if n_iv:
                tau, t_e, j_e, br = np.diff(ev), ev[1:], evj[1:], evb[:-1] + evb[1:]
                low_q = fbar / (beta * c_q[:-1].sum(1) * e_q[:-1] + delta)
                ok = has[:-1]
                intervals.append((i, ok, tau, low_q, t_e, j_e, br, upper))
                if ok.any():
                    m = float((tau - low_q)[ok].min())
                    st.pim = m if st.pim is None else min(st.pim, m)
                k = int(np.argmin(tau))
                if st.tau_min is None or tau[k] < st.tau_min:
                    st.tau_min, st.min_at = float(tau[k]), (float(t_e[k]), int(j_e[k]), float(br[k]))
                st.count += n_iv
            st.last_t, st.last_j, st.last_br = float(ev[-1]), int(evj[-1]), float(evb[-1])
            st.open_e, st.open_c, st.open_has = float(e_q[-1]), c_q[-1].copy(), bool(has[-1])
        self._add_intervals(intervals, tol)
        self.t_end = max(self.t_end, t_end)
        self.j_end = max(self.j_end, j_max)

    def _add_intervals(self, intervals: list, tol) -> None:
        """The links of (33) and of the upper bound over the intervals of every agent completed in a chunk.

        One link per label over all agents (agent order) gives the summaries one link per agent gives,
        bit for bit: a summary keeps the first worst point, :func:`~.result.merge` the earlier of two
        equal ones.  A NaN slack (a summary takes the first NaN as the worst point, merge never prefers
        one) takes the agents one by one."""
        def links(i, ok, tau, low_q, t_e, j_e, br, upper):
            return [Link("(33) interval k >= fbar_i/(eta_bar_i^k + delta_i), sups inside interval k",
                         (tau - low_q)[ok], (tau + low_q)[ok], t_e[ok], j_e[ok], agent=np.full(int(ok.sum()), i),
                         tolerance=tol, extra_allowed=br[ok]),
                    Link("interval <= fbar_i/delta_i (df_i/dt <= -delta_i)", upper - tau, upper + tau, t_e, j_e,
                         agent=np.full(tau.size, i), tolerance=tol, extra_allowed=br)]
        per_agent = [links(*iv) for iv in intervals]
        if not per_agent:
            return
        if any(not np.isfinite(lk.slack).all() for pair in per_agent for lk in pair):
            for pair, iv in zip(per_agent, intervals):
                self.pool.add(pair, iv[2].size)
            return
        cat = lambda k, name: np.concatenate([getattr(pair[k], name) for pair in per_agent])  # noqa: E731
        self.pool.add([Link(per_agent[0][k].label, cat(k, "slack"), cat(k, "scale"), cat(k, "t"), cat(k, "j"),
                            agent=cat(k, "agent"), tolerance=tol, extra_allowed=cat(k, "extra_allowed"))
                       for k in (0, 1)], sum(iv[2].size for iv in intervals))

    def rows(self) -> tuple:
        par, out = self.cl.scenario.parameters, []
        for i, st in enumerate(self.agents):
            fbar, delta, beta = par.fbar[i], par.delta[i], par.beta[i]
            c_bar = float(st.c_bar.sum())
            eta_bar = beta * c_bar * st.e_bar
            out.append(Table2Row(i + 1, fbar / (eta_bar + delta), st.tau_min, st.count, fbar / delta, eta_bar,
                                 c_bar, st.e_bar, st.pim))
        return tuple(out)

    def result(self) -> tuple:
        """``(rows, CheckResult)``: Table 2 and ``thm2.min_interval_bound`` (the final links added here)."""
        tol, rows, final = self.settings.tolerance, self.rows(), []
        for i, (st, row) in enumerate(zip(self.agents, rows)):
            open_len = self.t_end - st.last_t
            final.append(Link("open last interval <= fbar_i/delta_i", np.array([row.upper - open_len]),
                              np.array([row.upper + open_len]), np.array([self.t_end]), np.array([self.j_end]),
                              agent=np.array([i]), tolerance=tol, extra_allowed=np.array([st.last_br])))
            if st.tau_min is not None:
                t_e, j_e, br = st.min_at
                final.append(Link("Table 2: min_i >= low_i", np.array([st.tau_min - row.low]),
                                  np.array([st.tau_min + row.low]), np.array([t_e]), np.array([j_e]),
                                  agent=np.array([i]), tolerance=tol, extra_allowed=np.array([br])))
        pool = self.pool
        pool.add(final)
        status, margin, where, summaries = pool.reduce()
        reason = {Status.FAIL: f"an inter-event interval is outside its bound ({where.step if where else ''})",
                  Status.INCONCLUSIVE: "no agent has a complete inter-event interval"}.get(status, "")
        tol_d = {**tol.to_dict(), "atol_rule": "plus the root brackets of the interval's two events (seconds)"}
        return rows, CheckResult(
            "thm2.min_interval_bound", "every inter-event interval of agent i is at least low_i = fbar_i/(eta_bar_i "
            "+ delta_i) (Table 2), at least fbar_i/(eta_bar_i^k + delta_i) with the sups inside it, and at most "
            "fbar_i/delta_i", "(29)-(33), Table 2", status, margin, where, pool.points, tol_d,
            {"links": per_label(summaries), "a_ij": "run-wide: union of the links over all phases with c_bar_ij = "
             "sup of c_ij while the link is active; per interval: links active during the interval"}, reason)


def table2(ctx: Context) -> tuple:
    """Table 2 rows and ``thm2.min_interval_bound`` of one context (a whole run)."""
    acc = MinInterval(ctx.cl, ctx.settings, ctx.sol.t_start)
    acc.update(ctx)
    return acc.result()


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
