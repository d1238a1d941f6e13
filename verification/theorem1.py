"""Checks of Theorem 1: the flow inequality (26), jumps, the integrated bound (27).

The proof's links are evaluated and reduced by the generated kernel
(:mod:`.kernel`); the classes here turn the reductions into
:class:`~.result.CheckResult` objects and carry what spans chunks.
"""

from __future__ import annotations

import numpy as np

from .context import Context
from .proof import PROOF_STEPS
from .result import CheckResult, Link, LinkPool, Status, per_label


#: Events listed one by one in ``thm1.jump_nonincrease`` details (the rest are counted, not listed).
MAX_LISTED_EVENTS = 2000


def _result(cid: str, claim: str, equation: str, pool: LinkPool, ctx_settings, details: dict | None = None,
            fail_reason: str = "", empty_reason: str = "nothing to check") -> CheckResult:
    status, margin, where, summaries = pool.reduce()
    reason = {Status.FAIL: fail_reason or (where.step if where else "violated"),
              Status.INCONCLUSIVE: empty_reason}.get(status, "")
    if status is Status.FAIL and where is not None and fail_reason:
        reason = f"{fail_reason} (worst: {where.step})"
    return CheckResult(cid, claim, equation, status, margin, where, pool.points, ctx_settings.tolerance.to_dict(),
                       {"links": per_label(summaries), **(details or {})}, reason)


class ProofStep:
    """``proof.eq17`` ... ``proof.eq25`` (and, with ``cid = None``, ``thm1.flow_inequality`` (26)), on
    every sample point of every component: the generated kernel folds the links into accumulators
    (:mod:`.kernel`); this turns their summaries into the check's result."""

    def __init__(self, cid: str | None, settings) -> None:
        self.cid, self.settings = cid, settings

    @property
    def check_id(self) -> str:
        return self.cid or "thm1.flow_inequality"

    def pool(self, accumulators, components) -> LinkPool:
        """The check's links over the flow accumulators of every phase (points: samples x components)."""
        pool = LinkPool()
        for acc, comps in zip(accumulators, components):
            pool.add_summaries(acc.summaries(self.check_id), acc.points * len(comps))
        return pool

    def result(self, accumulators, components) -> CheckResult:
        pool = self.pool(accumulators, components)
        if self.cid is None:
            return _result("thm1.flow_inequality",
                           "during flows dV/dt <= -gamma ||x_tilde||^2 + mu_bar1 exp(-mu2 t), per component "
                           "(dV/dt by jtimes along the true flow)", "(26)", pool, self.settings,
                           fail_reason="dV/dt exceeds the bound of (26)")
        claim, equation, _ = PROOF_STEPS[self.cid]
        return _result(self.cid, claim, equation, pool, self.settings,
                       fail_reason="a step of the proof does not hold at a sample point")


def proof_step(ctx: Context, cid: str | None) -> CheckResult:
    """One of ``proof.eq17`` ... ``proof.eq25`` (None: ``thm1.flow_inequality``) on one context."""
    return ProofStep(cid, ctx.settings).result(ctx.links, ctx.cl.components)


class JumpNonincrease:
    """``thm1.jump_nonincrease``: V(after) <= V(before) at every event, per firing agents' component."""

    def __init__(self, settings) -> None:
        self.settings, self.pool = settings, LinkPool()
        self.events, self.n, self.max_dV, self.increases, self.pred_err = [], 0, None, 0, None

    def update(self, ctx: Context) -> None:
        J = ctx.jumps
        links = []
        for k in np.unique(J.phase):
            for ci in np.unique(J.comp[J.phase == k]):
                m = (J.phase == k) & (J.comp == ci)
                comp = ctx.cl.components[k][ci]
                agent = J.first_agent[m]
                links.append(Link("V(after jump) <= V(before jump)", J.V_before[m] - J.V_after[m],
                                  np.abs(J.V_before[m]) + np.abs(J.V_after[m]), J.t[m], J.j[m], tuple(comp), int(k),
                                  agent=agent, tolerance=self.settings.tolerance))
        self.pool.add(links, J.size)
        if not J.size:
            return
        dV = J.V_after - J.V_before
        room = MAX_LISTED_EVENTS - len(self.events)
        self.events += [{"t": float(J.t[r]), "j": int(J.j[r]), "agents": [a + 1 for a in J.agents(r)],
                         "dV": float(dV[r]), "theta1_times_reset": float(J.predicted[r])}
                        for r in range(min(room, J.size))]
        self.n += J.size
        self.max_dV = max(float(dV.max()), self.max_dV if self.max_dV is not None else -np.inf)
        self.increases += int((dV > 0).sum())
        err = float(np.abs(dV - J.predicted).max())
        self.pred_err = err if self.pred_err is None else max(err, self.pred_err)

    def result(self) -> CheckResult:
        details = {"events": self.events, "events_listed": len(self.events), "events_total": self.n,
                   "max_dV": self.max_dV, "increases": self.increases, "dV_minus_theta1_reset_max_abs": self.pred_err}
        return _result("thm1.jump_nonincrease", "V does not increase at any event (what a hybrid Lyapunov argument "
                       "needs for (27) across events)", "(12), (13b), (27)", self.pool, self.settings, details,
                       fail_reason="V2 = theta1 sum f_i jumps by theta1 (fbar_i - f_i(t-)) = theta1 fbar_i at each "
                                   "event of agent i, so V increases at every jump; the proof integrates (26) across "
                                   "events as if V were continuous", empty_reason="no events in the run")


def jump_nonincrease(ctx: Context) -> CheckResult:
    """``thm1.jump_nonincrease`` on one context."""
    acc = JumpNonincrease(ctx.settings)
    acc.update(ctx)
    return acc.result()


class _Running:
    """Carried state of (27) on one component of one phase."""

    def __init__(self, tau: float, V_tau: float) -> None:
        self.tau, self.V_tau = tau, V_tau
        self.integral = 0.0        # gamma-free int_tau^t ||x~||^2 so far
        self.base_dV = 0.0         # sum of V increments of jumps already consumed
        self.pending = np.zeros((0, 2))  # (j, dV) of jumps after the last point seen
        self.sum_dV = 0.0


class IntegratedBound:
    """``thm1.integrated_bound``: V(t) + gamma int ||x~||^2 <= V(tau) + mu_bar1/mu2 (e^{-mu2 tau} - e^{-mu2 t}).

    Evaluated at every step end, per phase and component from the phase start
    ``tau``, with the running integral and the jump increments carried across chunks.
    """

    def __init__(self, settings, constants) -> None:
        self.settings, self.pool, self.corrected = settings, LinkPool(), LinkPool()
        self.state: dict = {}
        self._consts = constants

    def update(self, ctx: Context) -> None:
        J = ctx.jumps
        for ps in ctx.samples:
            for ci in range(len(ctx.constants[ps.phase])):
                m = (J.phase == ps.phase) & (J.comp == ci)
                jumps = np.column_stack([J.j[m], (J.V_after - J.V_before)[m]]) if m.any() else np.zeros((0, 2))
                key = (ps.phase, ci)
                if ps.size == 0:
                    if key in self.state:
                        st = self.state[key]
                        st.pending = np.concatenate([st.pending, jumps])
                        st.sum_dV += float(jumps[:, 1].sum())
                    continue
                self._chunk(ctx, ps, ci, jumps)

    def _chunk(self, ctx, ps, ci, jumps) -> None:
        par, c, nodes = ctx.cl.scenario.parameters, ctx.constants[ps.phase][ci], self.settings.nodes
        V, xt2 = ps.der["V"][:, ci], ps.der["xt2"][:, ci]
        key = (ps.phase, ci)
        first = key not in self.state
        if first:
            self.state[key] = _Running(float(ps.t[0]), float(V[0]))
        st = self.state[key]
        st.sum_dV += float(jumps[:, 1].sum())
        steps = ps.size // nodes
        integral = (ps.weight * xt2).reshape(steps, nodes).sum(1)
        cum_end = st.integral + np.cumsum(integral)
        cum_start = cum_end - integral
        st.integral = float(cum_end[-1])
        ends = np.concatenate([np.arange(steps) * nodes, np.arange(steps) * nodes + nodes - 1])
        cum = np.concatenate([cum_start, cum_end])
        order = np.argsort(ends, kind="stable")
        ends, cum = ends[order], cum[order]
        if first:      # the phase start itself: W = bound by construction
            ends, cum = ends[1:], cum[1:]
        t, j = ps.t[ends], ps.j[ends]
        W = V[ends] + par.gamma * cum
        tight = st.V_tau + c.mu_bar1 / par.mu2 * (np.exp(-par.mu2 * st.tau) - np.exp(-par.mu2 * t))
        loose = np.full_like(t, st.V_tau + c.mu_bar1 / par.mu2 * np.exp(-par.mu2 * st.tau))
        allj = np.concatenate([st.pending, jumps])
        allj = allj[np.argsort(allj[:, 0], kind="stable")]
        steps_dV = st.base_dV + np.concatenate([[0.0], np.cumsum(allj[:, 1])])[
            np.searchsorted(allj[:, 0], j, side="right")]
        used = allj[:, 0] <= ps.j.max()
        st.base_dV += float(allj[used, 1].sum())
        st.pending = allj[~used]
        tol = self.settings.tolerance
        mk = lambda label, b: Link(label, b - W, np.abs(W) + np.abs(b), t, j, c.agents, ps.phase,  # noqa: E731
                                   tolerance=tol)
        self.pool.add([mk("(27) first inequality: <= V(tau) + mu_bar1/mu2 (e^{-mu2 tau} - e^{-mu2 t})", tight)],
                      t.size + int(first))
        self.pool.add([mk("(27) second inequality: <= V(tau) + mu_bar1/mu2 e^{-mu2 tau}", loose)])
        self.corrected.add([mk("(27) with the jump increments of V added to the bound", tight + steps_dV)])

    def result(self, ctx_cl) -> CheckResult:
        par = ctx_cl.scenario.parameters
        starts = []
        for (k, ci), st in sorted(self.state.items()):
            const = self._consts[k][ci]
            starts.append({"phase": k + 1, "component": [a + 1 for a in const.agents], "tau": st.tau,
                           "V_tau": st.V_tau, "mu_bar1_over_mu2": const.mu_bar1 / par.mu2, "sum_jump_dV": st.sum_dV})
        details = {"jump_corrected": per_label(self.corrected.summaries), "phase_starts": starts,
                   "note": "evaluated per phase and component from the phase start tau (V and constants change at a "
                           "topology switch): V(t) + gamma int_tau^t ||x~||^2 <= V(tau) + mu_bar1/mu2 (e^{-mu2 tau} - "
                           "e^{-mu2 t}); jump_corrected adds the observed V increments at events to the bound, which "
                           "is what (26) alone supports"}
        return _result("thm1.integrated_bound",
                       "V(t) + gamma int_0^t ||x_tilde||^2 <= V(0) + mu_bar1/mu2 (1 - e^{-mu2 t}) <= V(0) + "
                       "mu_bar1/mu2, per component and phase", "(27)", self.pool, self.settings, details,
                       fail_reason="the integrated bound (27) is exceeded; V jumps up at events "
                                   "(see thm1.jump_nonincrease) and (27) ignores the jumps")


def integrated_bound(ctx: Context) -> CheckResult:
    """``thm1.integrated_bound`` on one context."""
    acc = IntegratedBound(ctx.settings, ctx.constants)
    acc.update(ctx)
    return acc.result(ctx.cl)
