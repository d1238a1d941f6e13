"""The limit claims judged on the window sequence: ``thm1.convergence``, ``thm1.gain_convergence``,
``thm2.uniform_over_time``.

Each uses the windows (:mod:`.windows`) that start after the last topology
switch plus a transient (one window by default), per connected component of
the last phase, and the rule of :mod:`.trend`.  Only the event log and grid
samples are needed, so these checks also run on ``--backend async`` runs.
"""

from __future__ import annotations

import numpy as np

from .result import CheckResult, Location, Status, per_label
from .trend import Trend, TrendRule, fit, judge
from .windows import WindowSeries

_ORDER = {Status.FAIL: 0, Status.INCONCLUSIVE: 1, Status.PASS: 2}


def judged_windows(ws: WindowSeries, t_switch: float, transient: float) -> np.ndarray:
    """Indices of the windows the limits are judged on: starting at or after the last switch + transient,
    and at least half covered by the run."""
    return np.flatnonzero((ws.start >= t_switch + transient - 1e-9) & (ws.covered >= ws.width / 2))


def _combine(verdicts: list) -> Status:
    return min((v.status for v, _ in verdicts), key=_ORDER.get) if verdicts else Status.INCONCLUSIVE


def join_reasons(items, noun: str) -> str:
    """Join per-agent or per-component reasons, naming once those that share a reason.

    ``items`` are ``(label, reason)`` pairs in order; eight agents that are all
    "too short" read as one clause instead of eight equal ones.
    """
    groups: dict[str, list[str]] = {}
    for label, reason in items:
        labels = groups.setdefault(reason, [])
        if label not in labels:   # a component judged on two signals with one reason is named once
            labels.append(label)
    return "; ".join(f"{noun if len(labels) == 1 else noun + 's'} {_label_list(labels)}: {reason}"
                     for reason, labels in groups.items())


def int_ranges(values, sep: str = ", ") -> str:
    """``1, 2, 3, 4, 7`` as ``1-4, 7``: runs of three or more consecutive integers as ranges (200 agents in a
    reason read as "1-200", not as 200 numbers)."""
    vals = sorted(set(int(v) for v in values))
    out, k = [], 0
    while k < len(vals):
        j = k
        while j + 1 < len(vals) and vals[j + 1] == vals[j] + 1:
            j += 1
        out += [f"{vals[k]}-{vals[j]}"] if j - k >= 2 else [str(v) for v in vals[k:j + 1]]
        k = j + 1
    return sep.join(out)


def _label_list(labels) -> str:
    return int_ranges(labels) if labels and all(str(x).isdigit() for x in labels) else ", ".join(labels)


def _result(cid, claim, equation, verdicts, band, ws, sel, extra, rule_text) -> CheckResult:
    status = _combine(verdicts)
    per = [{"component": [a + 1 for a in comp], **v.to_dict()} for v, comp in verdicts]
    margin, where, reason = None, None, "no component with links in the last phase"
    if verdicts:
        v, comp = max(verdicts, key=lambda x: x[0].final if x[0].final is not None else -np.inf)
        if v.final is not None:
            margin = band - v.final
            where = Location(t=v.t_to, component=tuple(a + 1 for a in comp), step="max over the final windows")
        reason = join_reasons([("{" + int_ranges((a + 1 for a in c), ",") + "}", x.reason) for x, c in verdicts
                               if x.reason and x.status is status], "component")
    return CheckResult(cid, claim, equation, status, margin, where, int(sel.size), {"rule": rule_text},
                       {"components": per, "band": band, "windows_judged": [int(k) for k in sel],
                        "window_s": ws.width, **extra}, reason if status is not Status.PASS else "")


def rule_text(rule: TrendRule, what: str) -> str:
    return (f"{what} per window after the last topology switch and its transient: pass if its max over the final "
            f"{rule.final_windows} windows is <= {rule.band:g}; else Theil-Sen slope with {100 * rule.confidence:.0f} "
            f"% CI: fail if increasing or flat (CI contains 0) over at least {rule.min_horizon:g} s; inconclusive "
            f"('decaying') if significantly decreasing; inconclusive ('too short') with fewer than "
            f"{rule.min_windows} windows or a shorter horizon")


def convergence(ws: WindowSeries, cl, rule: TrendRule, sel: np.ndarray) -> CheckResult:
    """``thm1.convergence``: ``x_tilde_i -> 0`` per component of the last phase."""
    comps = cl.components[-1]
    verdicts = [(judge(ws.mid[sel], ws.xt_max[sel][:, list(c)].max(1), rule, "max |x~| per window"), c)
                for c in comps]
    return _result("thm1.convergence", "x_tilde_i(t) -> 0 on every component, judged on the windows after the "
                   f"last switch (mu(t) decays on 1/mu2 = {1 / cl.scenario.parameters.mu2:g} s)",
                   "Theorem 1, (10), (27)", verdicts, rule.band, ws, sel, {},
                   rule_text(rule, "max |x_tilde_i| over the component"))


def gain_convergence(ws: WindowSeries, cl, rule: TrendRule, sel: np.ndarray, monotone) -> CheckResult:
    """``thm1.gain_convergence``: ``c_ij - c_hat_ij -> 0``, ``c_hat_ij`` non-decreasing (pointwise) and converging.

    Two window sequences per component go through the rule with the same band
    (``gain_band x max c_hat``): the gap ``max (c_ij - c_hat_ij)`` and the
    per-window increment of ``max c_hat_ij``.  A non-decreasing ``c_hat``
    converges only if its increments go to 0, so increments that stay outside
    the band without decaying contradict the claim as a growing gap does.
    """
    lay = cl.layout
    P = np.flatnonzero(lay.adjacency[-1]).tolist()
    verdicts, drift = [], []
    inc_all = np.diff(ws.c_hat_max, axis=0, prepend=np.full((1, ws.c_hat_max.shape[1]), np.nan))
    inc_sel = sel[sel >= 1]
    for comp in cl.components[-1]:
        Pc = [p for p in P if lay.pairs[p][0] in comp]
        if not Pc:
            continue
        verdicts.append((judge(ws.mid[sel], ws.gap_max[sel][:, Pc].max(1), rule, "max (c_ij - c_hat_ij) per window"),
                         comp))
        inc = np.fmax.reduce(inc_all[inc_sel][:, Pc], axis=1) if inc_sel.size else np.zeros(0)
        verdicts.append((judge(ws.mid[inc_sel], inc, rule, "the per-window increase of max c_hat_ij"), comp))
        ch = ws.c_hat_max[sel][:, Pc].max(1)
        trend, slope, ci = fit(ws.mid[sel], ch, rule.confidence)
        drift.append({"component": [a + 1 for a in comp], "trend": trend.value, "slope_per_s": slope,
                      "slope_ci": list(ci) if ci else None, "first_window": float(ch[0]) if ch.size else None,
                      "final_windows_max": float(ch[-rule.final_windows:].max()) if ch.size else None})
    res = _result("thm1.gain_convergence", "c_ij - c_hat_ij -> 0 and c_hat_ij is non-decreasing, hence converging "
                  "(bounded); c_ij, c_hat_ij reach the same constant", "Theorem 1, (9), (28)", verdicts, rule.band,
                  ws, sel, {"c_hat_drift": drift, "band_rule": "gain_band x max c_hat"},
                  rule_text(rule, "max (c_ij - c_hat_ij), and the increase of max c_hat_ij, over the component's "
                            "active pairs"))
    ms, mm, mw, summaries = monotone.reduce()
    details = {**res.details, "monotonicity": {"status": ms.value, "margin": mm, "links": per_label(summaries)}}
    grows = [d for d in drift if d["trend"] == Trend.INCREASING.value]
    reason = res.reason
    if grows and res.status is not Status.PASS:
        d = grows[0]
        reason += (f"; the gains drift: max c_hat_ij rises from {d['first_window']:.4g} to "
                   f"{d['final_windows_max']:.4g} (slope {d['slope_per_s']:.3g} per s)")
    if ms is Status.FAIL:
        return CheckResult(res.id, res.claim, res.equation, Status.FAIL, mm, mw, res.points + monotone.points,
                           res.tolerance, details, f"c_hat decreases ({mw.step}); " + reason)
    return CheckResult(res.id, res.claim, res.equation, res.status, res.margin, res.where, res.points + monotone.points,
                       res.tolerance, details, reason if res.status is not Status.PASS else "")


def uniform_over_time(ws: WindowSeries, cl, rule: TrendRule, sel: np.ndarray) -> CheckResult:
    """``thm2.uniform_over_time``: the per-window minimum interval stays bounded away from zero.

    Per agent, the Theil-Sen slope of the per-window minima (windows after the
    transient): **fail** when they decrease significantly over at least the
    rule's horizon (no uniform positive bound is in sight: the run keeps
    finding shorter intervals), **pass** when flat or increasing over enough
    windows, else inconclusive.  The ratio of each minimum to the window's own
    ``low_i^W`` is reported: (33) on the window says it is >= 1.
    """
    per, worst = [], None
    t = ws.mid[sel]
    for i in range(cl.layout.n_agents):
        y = ws.min_interval[sel, i]
        v = judge(t, y, TrendRule(np.finfo(float).tiny, rule.min_horizon, rule.confidence, rule.min_windows),
                  f"the per-window minimum interval of agent {i + 1}", unit=" ms", scale=1e3)
        ok = np.isfinite(y)
        ratio = (y / ws.low[sel, i])[ok]
        ratio = ratio[np.isfinite(ratio)]        # no low_i^W for a mechanism other than the paper's law
        if v.trend is Trend.UNKNOWN:
            st, why = Status.INCONCLUSIVE, v.reason
        elif v.trend is Trend.DECREASING and v.t_to - v.t_from >= rule.min_horizon:
            st, why = Status.FAIL, (f"shrinks: from {v.first * 1e3:.3g} ms to {np.nanmin(y[-rule.final_windows:]) * 1e3:.3g}"
                                    f" ms between {v.t_from:.4g} s and {v.t_to:.4g} s, Theil-Sen slope "
                                    f"{v.slope * 1e3:.3g} ms per s, {100 * rule.confidence:.0f} % CI [{v.ci[0] * 1e3:.3g}, "
                                    f"{v.ci[1] * 1e3:.3g}]" + (f"; the window's own low_i^W falls with it (ratio "
                                    f"min/low {ratio.min():.3g}-{ratio.max():.3g})" if ratio.size else ""))
        elif v.trend is Trend.DECREASING:
            # the band of the judge (the smallest float) means nothing here: keep only its numbers
            st, why = Status.INCONCLUSIVE, f"decreasing over {v.t_to - v.t_from:.3g} s, shorter than " \
                                          f"{rule.min_horizon:g} s: {v.reason.split(': ', 1)[-1]}"
        else:
            st, why = Status.PASS, ""
        entry = {"agent": i + 1, "status": st.value, "trend": v.trend.value, "slope_s_per_s": v.slope,
                 "slope_ci": list(v.ci) if v.ci else None, "min_first_window": v.first,
                 "min_final_windows": float(np.nanmin(y[-rule.final_windows:])) if ok.any() else None,
                 "ratio_to_window_low_min": float(ratio.min()) if ratio.size else None, "reason": why}
        per.append(entry)
        key = (_ORDER[st], entry["min_final_windows"] if entry["min_final_windows"] is not None else np.inf)
        if worst is None or key < worst[0]:
            worst = (key, entry, st)
    status = worst[2] if worst else Status.INCONCLUSIVE
    e = worst[1] if worst else None
    margin = e["min_final_windows"] if e else None
    where = Location(agent=e["agent"], step="smallest interval over the final windows") if e else None
    reason = join_reasons([(str(x["agent"]), x["reason"]) for x in per if x["status"] == status.value and x["reason"]],
                          "agent")
    return CheckResult("thm2.uniform_over_time", "the minimum inter-event interval has a positive lower bound uniform "
                       "over time ('for any time', Theorem 2): the per-window minima do not shrink",
                       "Theorem 2, (33)", status, margin, where, int(np.isfinite(ws.min_interval[sel]).sum()),
                       {"rule": "per agent, Theil-Sen slope of the per-window minimum interval after the transient: "
                        f"fail if significantly decreasing over at least {rule.min_horizon:g} s, pass if flat or "
                        f"increasing over >= {rule.min_windows} windows, else inconclusive"},
                       {"agents": per, "windows_judged": [int(k) for k in sel], "window_s": ws.width},
                       reason if status is not Status.PASS else "")
