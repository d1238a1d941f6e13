"""``thm1.convergence`` and ``thm1.gain_convergence``: limits judged on a finite run.

Theorem 1 asserts limits as ``t -> infinity``; a finite run can support them
(the quantity is inside a tolerance band over the final window), contradict
them within the horizon (outside the band and not decaying over the last two
windows), or be too short to tell (outside the band but still decaying).
Both are judged per component of the *last* topology phase, whose averages
are the ones the estimates must track at the end.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .context import Context
from .result import CheckResult, Link, LinkKind, Location, Status, per_label, reduce_links


#: The final window's max must be below this fraction of the first window's to count as decaying
#: (so that an oscillation whose peaks merely vary a little is not read as convergence).
DECAY_FACTOR = 0.9


@dataclass(frozen=True)
class Trend:
    """Envelope of a non-negative quantity over the last two windows of the run."""

    final: float          # at the last sample
    max_final: float      # max over the final window
    max_first: float      # max over the first window of the last phase
    last_exit: float | None  # last time the envelope was above the band
    t_worst: float
    status: Status
    reason: str

    def to_dict(self) -> dict:
        return {"final": self.final, "max_final_window": self.max_final, "max_first_window": self.max_first,
                "last_time_outside_band": self.last_exit, "status": self.status.value, "reason": self.reason}


def trend(t: np.ndarray, env: np.ndarray, band: float, window: float) -> Trend:
    """Judge ``env(t) -> 0`` from samples of the last phase.

    Pass: ``env <= band`` over the final window.  Fail: outside the band and
    the final window's max is not below :data:`DECAY_FACTOR` times the first
    window's (no decay).  Inconclusive otherwise (decaying, horizon too short).
    Windows are ``window`` times the phase length; comparing the ends of the
    phase rather than adjacent windows keeps oscillations of the references
    from being read as a trend.
    """
    t_end, t0 = float(t[-1]), float(t[0])
    w = window * (t_end - t0)
    fin, first = t >= t_end - w, t <= t0 + w
    out = np.flatnonzero(env > band)
    last_exit = float(t[out[-1]]) if out.size else None
    if w <= 0 or not fin.any() or not first.any():
        return Trend(float(env[-1]), float(env.max()), float("nan"), last_exit, float(t[-1]), Status.INCONCLUSIVE,
                     "too few samples in the last phase to judge a trend")
    mf, m0 = float(env[fin].max()), float(env[first].max())
    t_worst = float(t[fin][np.argmax(env[fin])])
    mk = lambda status, reason: Trend(float(env[-1]), mf, m0, last_exit, t_worst, status, reason)
    if mf <= band:
        return mk(Status.PASS, "")
    if mf < DECAY_FACTOR * m0:
        return mk(Status.INCONCLUSIVE, f"still outside the band {band:g} but decaying (max {m0:.3g} over the first "
                  f"window of the phase, {mf:.3g} over the final one, windows of {w:.3g} s): the horizon is too "
                  f"short to tell")
    return mk(Status.FAIL, f"outside the band {band:g} and not decaying (max {m0:.3g} over the first window of "
              f"the phase, {mf:.3g} over the final one)")


def _combine(trends: list) -> Status:
    statuses = {tr.status for tr, _ in trends}
    for s in (Status.FAIL, Status.INCONCLUSIVE):
        if s in statuses:
            return s
    return Status.PASS if trends else Status.INCONCLUSIVE


def convergence(ctx: Context) -> CheckResult:
    """``thm1.convergence``: ``x_tilde_i -> 0`` per component of the last phase."""
    ps = ctx.samples[-1]
    band, trends = ctx.settings.convergence_band, []
    for comp in ctx.cl.components[ps.phase]:
        a = np.abs(ps.out["xtilde"][:, list(comp)])
        trends.append((trend(ps.t, a.max(1), band, ctx.settings.window), comp))
    return _asymptotic_result(ctx, "thm1.convergence", "x_tilde_i(t) -> 0 on every component (judged on the final "
                              f"window: |x_tilde_i| <= {band:g}; mu(t) decays on 1/mu2 = "
                              f"{1 / ctx.cl.scenario.parameters.mu2:g} s)", "Theorem 1, (10), (27)", trends, band,
                              ps.size, [], {"band": band})


def _pairs_in_last_phase(ctx: Context) -> list:
    return np.flatnonzero(ctx.cl.layout.adjacency[ctx.samples[-1].phase]).tolist()


def _monotone_links(ctx: Context) -> list:
    """``dc_hat/dt >= 0`` at every sample (eq. 9 with c >= c_hat) and ``c_hat`` unchanged by jumps."""
    lay, tol, links = ctx.cl.layout, ctx.settings.tolerance, []
    nu = lay.per_pair(ctx.cl.scenario.parameters.nu)
    for ps in ctx.samples:
        d = ps.der["chatdot"]
        scale = nu * (np.abs(ps.x[:, lay.c]) + np.abs(ps.x[:, lay.c_hat]))
        n, m = d.shape
        links.append(Link("dc_hat_ij/dt >= 0", d.reshape(-1), scale.reshape(-1), np.repeat(ps.t, m),
                          np.repeat(ps.j, m), None, ps.phase, edge=np.tile(np.arange(m), n), pairs=lay.pairs,
                          tolerance=tol))
    for r in ctx.sol.jumps:
        b, a = r.x_before[lay.c_hat], r.x_after[lay.c_hat]
        links.append(Link("c_hat unchanged by a jump", np.array([-np.abs(a - b).max()]),
                          np.array([np.abs(b).max()]), np.array([r.t]), np.array([r.j]), tolerance=tol,
                          kind=LinkKind.EQUALITY))
    return links


def gain_convergence(ctx: Context) -> CheckResult:
    """``thm1.gain_convergence``: ``c_ij - c_hat_ij -> 0``, ``c_hat_ij`` non-decreasing and converging."""
    ps, lay = ctx.samples[-1], ctx.cl.layout
    P = _pairs_in_last_phase(ctx)
    ch = ps.x[:, lay.c_hat]
    band = ctx.settings.gain_band * float(np.abs(ch).max())
    trends = []
    for comp in ctx.cl.components[ps.phase]:
        Pc = [p for p in P if lay.pairs[p][0] in comp]
        if Pc:
            gap = np.abs(ps.x[:, lay.c][:, Pc] - ch[:, Pc]).max(1)
            trends.append((trend(ps.t, gap, band, ctx.settings.window), comp))
    fin = ps.t >= ps.t[-1] - ctx.settings.window * (ps.t[-1] - ps.t[0])
    growth = (ch[fin][-1] - ch[fin][0])[P] if P else np.zeros(0)
    extra = {"band": band, "band_rule": "gain_band x max c_hat", "c_hat_final": {
        f"{lay.pairs[p][0] + 1}-{lay.pairs[p][1] + 1}": float(ch[-1, p]) for p in P},
        "c_hat_growth_final_window_max": float(growth.max()) if growth.size else None}
    return _asymptotic_result(ctx, "thm1.gain_convergence", "c_ij - c_hat_ij -> 0 and c_hat_ij is non-decreasing, "
                              "hence converging (bounded); c_ij, c_hat_ij reach the same constant",
                              "Theorem 1, (9), (28)", trends, band, ps.size, _monotone_links(ctx), extra)


def _asymptotic_result(ctx, cid, claim, equation, trends, band, points, links, extra) -> CheckResult:
    status = _combine(trends)
    per_comp = [{"component": [a + 1 for a in comp], **tr.to_dict()} for tr, comp in trends]
    margin, where, reason = None, None, ""
    if trends:
        tr, comp = min(trends, key=lambda x: band - x[0].max_final)
        margin = band - tr.max_final
        where = Location(t=tr.t_worst, component=tuple(a + 1 for a in comp), phase=ctx.samples[-1].phase + 1,
                         step="max over the final window")
        reason = "; ".join(f"component {{{','.join(str(a + 1) for a in c)}}}: {t.reason}" for t, c in trends if t.reason)
    else:
        reason = "no component with links in the last phase"
    mono = {}
    if links:
        ms, mm, mw, summaries = reduce_links(links, points)
        mono = {"monotonicity": {"status": ms.value, "margin": mm, "links": per_label(summaries)}}
        if ms is Status.FAIL:
            status, margin, where = Status.FAIL, mm, mw
            reason = f"c_hat decreases ({mw.step}); " + reason
    return CheckResult(cid, claim, equation, status, margin, where, points, ctx.settings.tolerance.to_dict(),
                       {"components": per_comp, **extra, **mono}, reason if status is not Status.PASS else "")
