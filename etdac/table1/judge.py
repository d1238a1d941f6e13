"""The four Table 1 verdicts and the measured columns of one mechanism, from its rows (docs/table1.md).

Verdicts (:class:`Verdict`): ``holds``, ``contradicted``, ``inconclusive``,
``not-applicable``.  Per seed the limit rules give pass / fail / inconclusive
(:mod:`etdac.verification.trend`); over the seeds a property is contradicted
when any seed fails, holds when every seed passes, else inconclusive.
"""

from __future__ import annotations

import enum
import math
import re
from dataclasses import dataclass

import numpy as np

from .plan import (C_HAT_RANGE, C_RATIO, DRAW_KINDS, STORM_EVENTS, STORM_WINDOW, WINDOW_S, ZERO_ERROR_MIN_T,
                   Z_RANGE, Kind)

#: The initialization band: a draw's final-window max |x_tilde| within this factor of the default's worst.
INIT_FACTOR = 2.0
#: Table 1's properties, in the paper's column order.
PROPERTIES = ("initialization", "no_global_information", "zero_error", "uniform_miet")


class Verdict(enum.Enum):
    HOLDS = "holds"
    CONTRADICTED = "contradicted"
    INCONCLUSIVE = "inconclusive"
    NOT_APPLICABLE = "not-applicable"


@dataclass(frozen=True)
class Property:
    """One cell of the measured Table 1: the verdict and the evidence, one paragraph with units."""

    verdict: Verdict
    evidence: str

    def __post_init__(self) -> None:
        if not isinstance(self.verdict, Verdict):
            raise TypeError(f"verdict must be a Verdict, got {self.verdict!r}")
        if not self.evidence:
            raise ValueError("a verdict needs its evidence")

    def to_json(self) -> dict:
        return {"verdict": self.verdict.value, "evidence": self.evidence}


def convergence_band() -> float:
    from ..verification import VerifySettings
    return VerifySettings().convergence_band


def final_index(row: dict) -> int:
    """The last window the run covers at least half of (the last one of a run that ended early)."""
    cov = _arr(row["w_covered"])
    full = np.flatnonzero(cov >= WINDOW_S / 2)
    return int(full[-1]) if full.size else cov.size - 1


def _arr(v) -> np.ndarray:
    return np.array([np.nan if x is None else x for x in (v or [])], dtype=float)


def final_xt(row: dict) -> float:
    """Max |x_tilde| [x] over the agents in the run's final (at least half covered) window."""
    return float(_arr(row["w_xt_max"])[final_index(row)])


def min_interval(row: dict) -> float:
    """The smallest inter-event interval [s] of the run (over its windows and agents; NaN without events)."""
    y = _arr(row["w_min_interval"])
    return float(np.nanmin(y)) if np.isfinite(y).any() else math.nan


def _combine(statuses) -> Verdict:
    if any(s == "fail" for s in statuses):
        return Verdict.CONTRADICTED
    if statuses and all(s == "pass" for s in statuses):
        return Verdict.HOLDS
    return Verdict.INCONCLUSIVE


def _early(rows) -> list:
    return [r for r in rows if r["status"] != "ok"]


def _early_text(r: dict) -> str:
    tail = f"; its last {r['tail_jumps']} jumps took {r['tail_span_s'] * 1e3:.3g} ms" if r["tail_jumps"] else ""
    return (f"{r['kind']} run {r['seed']} ended at t = {r['t_end']:.4g} s after {r['broadcasts']} broadcasts "
            f"({r['message'] or r['termination']}){tail}")


def no_global_information(closed_loop, mechanism) -> Property:
    """``verification.locality`` on the closed loop (per-graph build), plus the parameter rules.

    The shared scalars are the paper's design constants and the mechanism's
    scalar parameters; the rules are the scenario's (:data:`etdac.model.rules.RULES`,
    which every scenario satisfies) and the mechanism's own.
    """
    from ..model.mechanism import Scope
    from ..model.rules import RULES
    from ..verification.locality import DESIGN_CONSTANTS, Locality, locality, rule_locality
    shared = DESIGN_CONSTANTS + tuple(p.name for p in mechanism.parameters if p.scope is Scope.SCALAR)
    rules = [(r.condition, tuple(re.findall(r"[A-Za-z_][A-Za-z0-9_]*", r.condition))) for r in RULES.values()]
    rules += [(rule.source, tuple(sorted(rule.names))) for p in mechanism.parameters for rule in p.rules]
    res = locality(closed_loop, shared=shared).combined(rule_locality(rules))
    if res.verdict is Locality.LOCAL:
        return Property(Verdict.HOLDS, f"local: every agent's flow, guard, jump and switching functions read only its "
                        f"own states, its neighbours' broadcast values and its own and its edges' parameters "
                        f"(shared constants: {', '.join(shared)}); {len(rules)} parameter rules name no global "
                        "quantity")
    return Property(Verdict.CONTRADICTED, res.evidence)


def zero_error(rows: list, t_final: float) -> Property:
    """``thm1.convergence``'s rule per seed on the windows after the last switch (``T >= 200 s`` only)."""
    band = convergence_band()
    if t_final < ZERO_ERROR_MIN_T:
        seen = "; ".join(f"seed {r['seed']}: {r['conv_status']}" for r in rows)
        return Property(Verdict.INCONCLUSIVE, f"horizon T = {t_final:g} s is shorter than the {ZERO_ERROR_MIN_T:g} s "
                        f"on which zero_error is judged (the rule needs 2/mu2 of judged windows); the rule on this "
                        f"run: {seen}")
    early = _early(rows)
    if early:
        return Property(Verdict.INCONCLUSIVE, "the limit is not judged: " + "; ".join(_early_text(r) for r in early))
    verdict = _combine([r["conv_status"] for r in rows])
    finals = [float(np.nanmax(_arr(r["w_xt_max"])[np.asarray(r["w_judged"], dtype=int)[-2:]])) if r["w_judged"]
              else math.nan for r in rows]
    head = (f"thm1.convergence rule, band {band:g} x, windows of {WINDOW_S:g} s after the last switch, "
            f"T = {t_final:g} s: "
            f"max |x~| over the final 2 windows {', '.join(f'{v:.3g}' for v in finals)} x (seeds "
            f"{', '.join(str(r['seed']) for r in rows)})")
    if verdict is Verdict.HOLDS:
        return Property(verdict, head + " <= band on every seed")
    which = "fail" if verdict is Verdict.CONTRADICTED else "inconclusive"
    r = next(r for r in rows if r["conv_status"] == which)
    n = sum(x["conv_status"] == which for x in rows)
    return Property(verdict, f"{head}; {n} of {len(rows)} seeds {which}; seed {r['seed']}: {r['conv_reason']}")


def miet_trend(row: dict) -> tuple:
    """``(first, final, slope, ci)`` of the per-window min interval (min over agents) on the judged windows [s, s/s]."""
    from ..verification.trend import fit
    sel = np.asarray(row["w_judged"], dtype=int)
    y = _arr(row["w_min_interval"])[sel] if sel.size else np.zeros(0)
    t = (_arr(row["w_start"]) + _arr(row["w_covered"]) / 2)[sel] if sel.size else np.zeros(0)
    ok = np.isfinite(y)
    if ok.sum() < 3:
        return (None, None, None, None)
    _, slope, ci = fit(t, y)
    return float(y[ok][0]), float(np.nanmin(y[ok][-2:])), slope, ci


def uniform_miet(rows: list, mechanism) -> Property:
    """``thm2.uniform_over_time``'s rule per seed, the global minimum; an event storm contradicts it."""
    na = mechanism.not_applicable("thm2.uniform_over_time")
    if na:
        return Property(Verdict.NOT_APPLICABLE, na)
    storms = [r for r in rows if r["termination"] == "EVENT_STORM"]
    gmin = min((v for v in map(min_interval, rows) if math.isfinite(v)), default=math.nan)
    gtext = f"global minimum interval {gmin * 1e3:.3g} ms" if math.isfinite(gmin) else "no interval observed"
    if storms:
        return Property(Verdict.CONTRADICTED, f"event storm (more than {STORM_EVENTS} jumps within "
                        f"{STORM_WINDOW * 1e3:g} ms): " + "; ".join(_early_text(r) for r in storms) + f"; {gtext}")
    early = _early(rows)
    if early:
        return Property(Verdict.INCONCLUSIVE, "; ".join(_early_text(r) for r in early) + f"; {gtext}")
    verdict = _combine([r["uot_status"] for r in rows])
    parts = []
    for r in rows:
        first, final, slope, ci = miet_trend(r)
        if first is None:
            parts.append(f"seed {r['seed']}: fewer than 3 judged windows with an interval")
        else:
            parts.append(f"seed {r['seed']}: per-window minimum (over the agents) {first * 1e3:.3g} ms in the first "
                         f"judged window, {final * 1e3:.3g} ms in the final 2, Theil-Sen slope {slope * 1e3:.3g} ms "
                         f"per s (95 % CI [{ci[0] * 1e3:.3g}, {ci[1] * 1e3:.3g}])")
    text = f"thm2.uniform_over_time rule: {'; '.join(parts)}; {gtext}"
    if verdict is not Verdict.HOLDS:
        which = "fail" if verdict is Verdict.CONTRADICTED else "inconclusive"
        r = next(r for r in rows if r["uot_status"] == which)
        text += f"; seed {r['seed']} ({which}): {r['uot_reason']}"
    return Property(verdict, text)


def _quantiles(v) -> str:
    q = np.quantile(np.asarray(v, dtype=float), [0, 0.25, 0.5, 0.75, 1])
    return "/".join(f"{x:.3g}" for x in q)


def initialization(refs: list, draws: list, init_t_final: float) -> Property:
    """Do the draws' final-window max |x_tilde| reach the band of the default initialization's?

    holds: every draw within ``max(INIT_FACTOR x the default's worst, band)``;
    contradicted: a draw outside it whose max |x_tilde| per judged window is not
    significantly decreasing; inconclusive: every draw outside it still decaying
    (the trend rule's "decaying", :func:`decaying`), or a run ended early.
    """
    early = _early(refs + draws)
    if early:
        n = len(early)
        return Property(Verdict.INCONCLUSIVE, f"{n} of {len(refs) + len(draws)} runs ended early, the final window "
                        f"is not reached: " + "; ".join(_early_text(r) for r in early[:3])
                        + ("; ..." if n > 3 else ""))
    ref = max(final_xt(r) for r in refs)
    band = max(INIT_FACTOR * ref, convergence_band())
    k = final_index(refs[0])
    t0 = refs[0]["w_start"][k]
    desc = []
    for kind, what in DRAW_KINDS.items():
        rr = [r for r in draws if r["kind"] == kind.value]
        if rr:
            sums = [abs(r["z0_sum"]) for r in rr]
            desc.append(f"{len(rr)} with {what} (|sum z_i(0)| {min(sums):.3g}-{max(sums):.3g} x, min c(0) "
                        f"{min(r['c0_min'] for r in rr):.3g}): quantiles 0/25/50/75/100 % "
                        f"{_quantiles([final_xt(r) for r in rr])} x, {sum(final_xt(r) > band for r in rr)} "
                        "outside the band")
    head = (f"final window [{t0:g}, {t0 + WINDOW_S:g}) s of {init_t_final:g} s runs, max |x~| over the agents: "
            f"default initialization {', '.join(f'{final_xt(r):.3g}' for r in refs)} x ({len(refs)} seeds), band "
            f"max({INIT_FACTOR:g} x {ref:.3g}, {convergence_band():g}) = {band:.3g} x; draws "
            f"z_i(0) ~ U[-{Z_RANGE:g}, {Z_RANGE:g}], "
            f"c_hat(0) log-uniform on [{C_HAT_RANGE[0]:g}, {C_HAT_RANGE[1]:g}], c(0)/c_hat(0) log-uniform on "
            f"[1, {C_RATIO:g}]: " + "; ".join(desc))
    out = [r for r in draws if final_xt(r) > band]
    if not out:
        return Property(Verdict.HOLDS, f"{head}; every draw within the band")
    stuck = [r for r in out if not decaying(r)]
    worst = max(stuck or out, key=final_xt)
    text = (f"{head}; {len(out)} of {len(draws)} draws outside the band, the worst ({worst['kind']} draw "
            f"{worst['draw']}, min c(0) {worst['c0_min']:.3g}, min c_hat(0) {worst['c_hat0_min']:.3g}) at "
            f"{final_xt(worst):.3g} x")
    if stuck:
        return Property(Verdict.CONTRADICTED, f"{text}; {len(stuck)} of them not decaying (Theil-Sen slope of max "
                        f"|x~| per judged window not significantly negative)")
    return Property(Verdict.INCONCLUSIVE, f"{text}; every one of them still decaying (max |x~| per judged window "
                    f"decreases significantly): a longer --init-t-final decides")


def decaying(row: dict) -> bool:
    """Max |x_tilde| per judged window significantly decreasing (the trend rule's "decaying", 95 % CI < 0)."""
    from ..verification.trend import Trend, fit
    sel = np.asarray(row["w_judged"], dtype=int)
    t = (_arr(row["w_start"]) + _arr(row["w_covered"]) / 2)[sel]
    return fit(t, _arr(row["w_xt_max"])[sel])[0] is Trend.DECREASING


def measured(rows: list) -> dict:
    """The measured columns over the main runs (units in the names; None where there is nothing to measure)."""
    first = [_arr(r["w_rate"])[0] for r in rows]
    last = [_arr(r["w_rate"])[final_index(r)] for r in rows]
    done = [r for r in rows if r["status"] == "ok"]
    xt = max((final_xt(r) for r in done), default=math.nan) if len(done) == len(rows) else math.nan
    mins = [min_interval(r) for r in rows if math.isfinite(min_interval(r))]
    num = lambda v: float(v) if v is not None and math.isfinite(v) else None  # noqa: E731
    return {"broadcasts_per_agent_per_s_first_window": num(float(np.mean(first))),
            "broadcasts_per_agent_per_s_last_window": num(float(np.mean(last))),
            "final_window_max_abs_xtilde_x": num(xt),
            "min_interval_ms": num(min(mins) * 1e3) if mins else None,
            "t_end_s": num(min(r["t_end"] for r in rows)), "seeds": len(rows)}


def entry(mechanism, rows: list, closed_loop, t_final: float, init_t_final: float) -> dict:
    """One mechanism's entry of ``table1.json`` from its rows (every kind) and its closed loop."""
    main = sorted((r for r in rows if r["kind"] == Kind.MAIN.value), key=lambda r: r["seed"])
    refs = sorted((r for r in rows if r["kind"] == Kind.INIT_DEFAULT.value), key=lambda r: r["seed"])
    draws = sorted((r for r in rows if r["kind"] in {k.value for k in DRAW_KINDS}),
                   key=lambda r: (r["kind"], r["draw"]))
    props = {"initialization": initialization(refs, draws, init_t_final),
             "no_global_information": no_global_information(closed_loop, mechanism),
             "zero_error": zero_error(main, t_final),
             "uniform_miet": uniform_miet(main, mechanism)}
    return {"id": mechanism.id, "properties": {k: props[k].to_json() for k in PROPERTIES}, "measured": measured(main)}
