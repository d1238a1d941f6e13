"""Statistics of a sweep table: per-point seed statistics, Pareto fronts, the measured trade-off.

Section III-E of the paper argues that a larger ``fbar_i`` or a smaller
``delta_i`` raises the inter-event lower bound ``fbar_i / (eta_bar_i +
delta_i)`` (Theorem 2, eq. (33)) but slows convergence.  :func:`tradeoff`
turns that into four measured claims: the elasticities (log-log slopes) of
the smallest observed inter-event interval and of the final-window error
with respect to ``fbar`` and ``delta``, from an ordinary least-squares fit
over every run (seeds as replicates), each with a 95 % confidence interval
and a verdict: ``confirmed`` (the interval excludes 0 on the claimed side),
``contradicted`` (it excludes 0 on the other side) or ``inconclusive``.
Two more claims use the window trend (issue 9's windows): the effect of
``fbar`` and ``delta`` on the Theil-Sen slope of the per-window max
``|x_tilde|`` (a larger slope is slower convergence), measured when the
horizon gives at least 3 judged windows.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numpy as np

#: the paper's Section III-E claims: (response, parameter, sign of the claimed effect, words, scale).
#: scale "log": an elasticity d log y / d log p; "linear": d y / d log p (the window-trend slope changes
#: sign, so it is regressed as it is).
CLAIMS = (
    ("min_interval", "fbar", +1, "a larger fbar raises the smallest inter-event interval", "log"),
    ("min_interval", "delta", -1, "a smaller delta raises the smallest inter-event interval", "log"),
    ("err_final_max", "fbar", +1, "a larger fbar slows convergence (larger final-window error)", "log"),
    ("err_final_max", "delta", -1, "a smaller delta slows convergence (larger final-window error)", "log"),
    ("trend_xt_max_slope_per_s", "fbar", +1,
     "a larger fbar slows convergence (the per-window max error decays slower or grows faster)", "linear"),
    ("trend_xt_max_slope_per_s", "delta", -1,
     "a smaller delta slows convergence (the per-window max error decays slower or grows faster)", "linear"),
)
#: short names of the responses in the report's tables
SHORT = {"min_interval": "min interval", "err_final_max": "final max error",
         "trend_xt_max_slope_per_s": "window-trend slope"}
RESPONSES = {"min_interval": "min interval [s]",
             "err_final_max": r"final max $|\tilde x_i|$ [unit of $r$]",
             "broadcasts_per_agent_s": "broadcasts/(agent s) [1/s]",
             "trend_xt_max_slope_per_s": r"slope of window max $|\tilde x_i|$ [unit of $r$/s]",
             "rate_final_window_per_agent_s": "final-window broadcasts/(agent s) [1/s]"}
#: the limit checks whose per-run verdicts the report counts
VERDICTS = ("verdict_thm1_convergence", "verdict_thm1_gain_convergence", "verdict_thm2_uniform_over_time")


def t_interval(x: np.ndarray, level: float = 0.95) -> tuple[float, float, int]:
    """Mean and half-width of the Student-t confidence interval of the mean of ``x`` (NaNs dropped)."""
    from scipy import stats
    x = np.asarray(x, dtype=float)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return math.nan, math.nan, 0
    if x.size == 1:
        return float(x[0]), math.nan, 1
    half = stats.t.ppf(0.5 + level / 2, x.size - 1) * x.std(ddof=1) / math.sqrt(x.size)
    return float(x.mean()), float(half), int(x.size)


def pareto_mask(cost: np.ndarray) -> np.ndarray:
    """Rows of ``cost`` (smaller is better in every column) that no other row dominates."""
    cost = np.asarray(cost, dtype=float)
    ok = np.all(np.isfinite(cost), axis=1)
    mask = np.zeros(len(cost), dtype=bool)
    for i in np.flatnonzero(ok):
        others = cost[ok]
        dominated = np.any(np.all(others <= cost[i], axis=1) & np.any(others < cost[i], axis=1))
        mask[i] = not dominated
    return mask


@dataclass(frozen=True)
class Columns:
    """The ok rows of a table as arrays: swept scalars, seeds, responses, per-agent lists."""

    params: dict          # axis name -> (R,) float, scalar axes only
    point: np.ndarray
    seed: np.ndarray
    resp: dict            # column -> (R,)
    per_agent: dict       # total_i, min_i, low_i -> (R, n)
    verdicts: dict = None  # verdict_<check> -> (R,) "pass" | "fail" | "inconclusive" | "" (no windows)

    @property
    def size(self) -> int:
        return int(self.point.size)


def columns(table, axes: list[str]) -> Columns:
    """Extract the ``ok`` rows (runs that reached t_final) of a pyarrow table."""
    rows = [r for r in table.to_pylist() if r["status"] == "ok"]
    params = {}
    for a in axes:
        vals = [r.get(f"p_{a}") for r in rows]
        if all(isinstance(v, (int, float)) for v in vals):
            params[a] = np.array(vals, dtype=float)

    def arr(col):
        return np.array([np.nan if r.get(col) is None else r[col] for r in rows], dtype=float)

    def mat(col):
        lists = [r.get(col) or [] for r in rows]
        n = max((len(x) for x in lists), default=0)
        return np.array([[np.nan if v is None else v for v in x] + [np.nan] * (n - len(x)) for x in lists], dtype=float)

    return Columns(params, np.array([r["point"] for r in rows], dtype=int), np.array([r["seed"] for r in rows]),
                   {c: arr(c) for c in RESPONSES}, {c: mat(c) for c in ("total_i", "min_i", "low_i")},
                   {v: np.array([r.get(v) or "" for r in rows], dtype=object) for v in VERDICTS})


@dataclass(frozen=True)
class PointStats:
    """Seed statistics of one parameter point (means with 95 % t half-widths)."""

    point: int
    values: dict
    seeds: int
    stats: dict           # name -> (mean, half-width)


def point_stats(c: Columns) -> list[PointStats]:
    """Per point: mean over seeds (and 95 % CI) of the agent-averaged total_i, min_i, low_i and the responses."""
    out = []
    for p in np.unique(c.point):
        m = c.point == p
        s = {}
        for name in ("total_i", "min_i", "low_i"):
            with warnings.catch_warnings():  # all-NaN rows (low_i of unverified runs) give NaN, as meant
                warnings.simplefilter("ignore", RuntimeWarning)
                agent_mean = np.nanmean(c.per_agent[name][m], axis=1) if c.per_agent[name].size else np.full(m.sum(), np.nan)
            s[name] = t_interval(agent_mean)[:2]
        for name in RESPONSES:
            s[name] = t_interval(c.resp[name][m])[:2]
        out.append(PointStats(int(p), {a: float(v[m][0]) for a, v in c.params.items()}, int(m.sum()), s))
    return out


@dataclass(frozen=True)
class Effect:
    """One measured claim: elasticity of ``response`` with respect to ``parameter``."""

    response: str
    parameter: str
    claimed_sign: int
    claim: str
    slope: float          # d log(response) / d log(parameter) ("log"), d response / d log(parameter) ("linear")
    half_width: float     # 95 % CI half-width of the slope
    runs: int
    verdict: str          # confirmed | contradicted | inconclusive | not swept | not measured
    scale: str = "log"

    @property
    def change_per_doubling(self) -> float:
        """Change of the response when the parameter doubles: relative, ``2**slope - 1`` ("log");
        absolute, ``slope ln 2`` in the response's units ("linear")."""
        return 2.0 ** self.slope - 1.0 if self.scale == "log" else self.slope * math.log(2.0)


def _ols(X: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """Coefficients and their standard errors of ``y ~ X`` (X with an intercept column)."""
    beta, *_ = np.linalg.lstsq(X, y, rcond=None)
    dof = X.shape[0] - X.shape[1]
    resid = y - X @ beta
    s2 = float(resid @ resid) / dof if dof > 0 else math.nan
    cov = s2 * np.linalg.pinv(X.T @ X)
    return beta, np.sqrt(np.maximum(np.diag(cov), 0.0)), dof


def tradeoff(c: Columns) -> list[Effect]:
    """The claims of Section III-E as measured effects with 95 % confidence intervals.

    Model: ``g(y) = b0 + sum_a b_a log p_a + noise`` over all ok runs with a
    finite response, ``g = log`` (elasticities: min interval, final-window
    error) or the identity (the window-trend slope, which may be negative),
    with every swept scalar axis ``a`` that takes at least two positive
    values as a regressor (so the effect of fbar is measured at fixed delta
    and vice versa); the seeds are the replicates that give the noise.  A
    response no run measured (window trends of runs too short for 3 judged
    windows) is "not measured".
    """
    from scipy import stats
    regs = [a for a, v in c.params.items() if np.unique(v).size >= 2 and np.all(v > 0)]
    effects = []
    for resp, param, sign, words, scale in CLAIMS:
        if param not in regs:
            effects.append(Effect(resp, param, sign, words, math.nan, math.nan, 0, "not swept", scale))
            continue
        y = c.resp.get(resp, np.full(c.size, np.nan))
        ok = np.isfinite(y) & ((y > 0) if scale == "log" else True)
        if ok.sum() < len(regs) + 2:  # no residual degree of freedom: nothing to measure
            effects.append(Effect(resp, param, sign, words, math.nan, math.nan, int(ok.sum()), "not measured", scale))
            continue
        X = np.column_stack([np.ones(ok.sum())] + [np.log(c.params[a][ok]) for a in regs])
        beta, se, dof = _ols(X, np.log(y[ok]) if scale == "log" else y[ok])
        k = 1 + regs.index(param)
        half = float(stats.t.ppf(0.975, dof) * se[k]) if dof > 0 else math.nan
        lo, hi = beta[k] - half, beta[k] + half
        if not math.isfinite(half):
            verdict = "inconclusive"
        elif (sign > 0 and lo > 0) or (sign < 0 and hi < 0):
            verdict = "confirmed"
        elif (sign > 0 and hi < 0) or (sign < 0 and lo > 0):
            verdict = "contradicted"
        else:
            verdict = "inconclusive"
        effects.append(Effect(resp, param, sign, words, float(beta[k]), half, int(ok.sum()), verdict, scale))
    return effects


def verdict_counts(c: Columns) -> dict:
    """Per limit check: how many ok runs it passed, failed, left inconclusive (and how many had no verdict)."""
    out = {}
    for name, v in (c.verdicts or {}).items():
        out[name] = {s: int(np.sum(v == s)) for s in ("pass", "fail", "inconclusive")}
        out[name]["none"] = int(v.size - sum(out[name].values()))
    return out
