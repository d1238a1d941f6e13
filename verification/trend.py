"""Verdicts on limits from a sequence of window statistics: the stated rule.

Theorem 1 claims limits as ``t -> infinity``; a finite run can support them,
contradict them, or be too short.  The rule, applied to one window sequence
``y_k`` (e.g. max ``|x_tilde|`` per window) at window midpoints ``t_k`` after
the last topology switch and its transient:

* Theil-Sen slope of ``y`` against ``t`` with its two-sided confidence
  interval (Sen 1968, :func:`theil_sen`, level ``confidence``): *increasing*
  when the interval lies above 0, *decreasing* when below, *flat* otherwise.
* **pass**: the maximum over the final ``final_windows`` windows is inside
  the band.
* **fail**: outside the band over those windows, the trend increasing or flat,
  and the judged horizon at least ``min_horizon`` seconds (a few ``1/mu2``:
  long enough for ``mu(t)`` to have decayed, so the claim's transient is over).
* **inconclusive, "decaying"**: outside the band but significantly
  decreasing; **inconclusive, "too short"**: fewer than ``min_windows``
  windows, or a horizon below ``min_horizon``.

Window statistics of an oscillation whose period differs from W vary from
window to window without a trend; the rank-based slope does not read such a
modulation as one (tested), which is why the rule uses it rather than a
comparison of the first and the last window.  The interval assumes roughly
independent windows; windows of W >> the references' periods make that
reasonable.
"""

from __future__ import annotations

import enum
import math
import statistics
from dataclasses import dataclass

import numpy as np

from .result import Status


class Trend(enum.Enum):
    INCREASING = "increasing"
    DECREASING = "decreasing"
    FLAT = "flat"
    UNKNOWN = "unknown"      # too few windows


@dataclass(frozen=True)
class TrendRule:
    """Parameters of the rule (see the module docstring)."""

    band: float
    min_horizon: float
    confidence: float = 0.95
    min_windows: int = 4
    final_windows: int = 2

    def __post_init__(self) -> None:
        if not (math.isfinite(self.band) and self.band > 0):
            raise ValueError(f"band must be a finite number > 0, got {self.band!r}")
        if not (0.5 < self.confidence < 1):
            raise ValueError(f"confidence must be in (0.5, 1), got {self.confidence!r}")
        if not (self.min_windows >= 3 and self.final_windows >= 1):
            raise ValueError("min_windows must be >= 3 and final_windows >= 1")


@dataclass(frozen=True)
class Verdict:
    """Outcome of the rule on one sequence."""

    status: Status
    trend: Trend
    slope: float | None         # per second
    ci: tuple | None            # (low, high) per second
    first: float | None         # y over the first judged window
    final: float | None         # max over the final windows
    t_from: float | None
    t_to: float | None
    windows: int
    reason: str

    def to_dict(self) -> dict:
        return {"status": self.status.value, "trend": self.trend.value, "slope_per_s": self.slope,
                "slope_ci": list(self.ci) if self.ci else None, "first_window": self.first,
                "final_windows_max": self.final, "from_s": self.t_from, "to_s": self.t_to, "windows": self.windows,
                "reason": self.reason}


def fit(t: np.ndarray, y: np.ndarray, confidence: float = 0.95) -> tuple:
    """``(trend, slope, (low, high))`` of the finite values of ``y`` against ``t`` (Theil-Sen, CI at ``confidence``)."""
    t, y = np.asarray(t, dtype=float), np.asarray(y, dtype=float)
    ok = np.isfinite(y)
    if ok.sum() < 3:
        return Trend.UNKNOWN, None, None
    slope, lo, hi = theil_sen(t[ok], y[ok], confidence)
    return (Trend.INCREASING if lo > 0 else Trend.DECREASING if hi < 0 else Trend.FLAT), slope, (lo, hi)


def _tie_term(v: np.ndarray) -> float:
    """``sum k (k - 1) (2 k + 5)`` over the sizes ``k`` of the groups of equal values in ``v`` (Sen's ties)."""
    k = np.unique(v, return_counts=True)[1].astype(float)
    return float(np.sum(k * (k - 1) * (2 * k + 5)))


def theil_sen(x: np.ndarray, y: np.ndarray, confidence: float = 0.95) -> tuple[float, float, float]:
    """Theil-Sen slope of ``y`` against ``x`` and its two-sided confidence interval, ``(slope, low, high)``.

    The slope is the median of the pairwise slopes over ``x_i < x_j``; the
    interval is Sen's (1968, eq. 2.6): the order statistics of the sorted
    slopes at ``(N -/+ z sigma) / 2``, ``z`` the normal quantile of the level
    and ``sigma^2`` the variance of Kendall's statistic with ties in ``x`` and
    ``y``.  The same computation as ``scipy.stats.theilslopes`` (tested to
    give the same numbers), written here because importing ``scipy.stats``
    costs ~1 s of every verifying process's start, more than all its
    windows' fits.  NaN bounds when there are no pairs with distinct ``x``, or
    when the ties make Sen's variance negative.
    """
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    dx, dy = x[:, None] - x, y[:, None] - y
    up = dx > 0
    slopes = np.sort(dy[up] / dx[up])
    if not slopes.size:
        return float("nan"), float("nan"), float("nan")
    alpha = 1.0 - confidence if confidence > 0.5 else confidence
    z = statistics.NormalDist().inv_cdf(alpha / 2.0)
    n = y.size
    var = (n * (n - 1) * (2 * n + 5) - _tie_term(x) - _tie_term(y)) / 18.0
    if not var >= 0:   # so many ties that the variance formula goes negative: no interval (as SciPy)
        return float(np.median(slopes)), float("nan"), float("nan")
    sigma = math.sqrt(var)
    hi = min(int(np.round((slopes.size - z * sigma) / 2.0)), slopes.size - 1)
    lo = max(int(np.round((slopes.size + z * sigma) / 2.0)) - 1, 0)
    return float(np.median(slopes)), float(slopes[lo]), float(slopes[hi])


def judge(t: np.ndarray, y: np.ndarray, rule: TrendRule, what: str, unit: str = "", scale: float = 1.0) -> Verdict:
    """Apply the rule to the sequence ``y`` at window midpoints ``t``; ``what`` names it in the reason.

    ``unit`` and ``scale`` only shape the reason's numbers (``y * scale`` in ``unit``, e.g. intervals in
    ``" ms"`` with scale 1e3); the verdict's fields stay in the units of ``y``.
    """
    t, y = np.asarray(t, dtype=float), np.asarray(y, dtype=float)
    ok = np.isfinite(y)
    t, y = t[ok], y[ok]
    n = int(y.size)
    if n < rule.min_windows:
        return Verdict(Status.INCONCLUSIVE, Trend.UNKNOWN, None, None, _first(y), _final(y, rule), _t(t, 0),
                       _t(t, -1), n, f"too short: {n} window(s) after the transient, the rule needs "
                       f"{rule.min_windows}")
    trend, slope, (lo, hi) = fit(t, y, rule.confidence)
    first, final = float(y[0]), float(y[-rule.final_windows:].max())
    horizon = float(t[-1] - t[0])
    k = scale
    nums = (f"{what} {'grows' if final > first else 'goes'} from {first * k:.3g}{unit} to {final * k:.3g}{unit} "
            f"between {t[0]:.4g} s and {t[-1]:.4g} s (window midpoints), Theil-Sen slope {slope * k:.3g}{unit} per s, "
            f"{100 * rule.confidence:.0f} % CI [{lo * k:.3g}, {hi * k:.3g}]{unit} per s")
    mk = lambda status, reason: Verdict(status, trend, slope, (lo, hi), first, final, float(t[0]),  # noqa: E731
                                        float(t[-1]), n, reason)
    if final <= rule.band:
        return mk(Status.PASS, "")
    if trend is Trend.DECREASING:
        return mk(Status.INCONCLUSIVE, f"decaying but still outside the band {rule.band:g}: {nums}")
    if horizon < rule.min_horizon:
        return mk(Status.INCONCLUSIVE, f"too short: outside the band {rule.band:g} and {trend.value} over "
                  f"{horizon:.3g} s, less than the {rule.min_horizon:.3g} s the rule needs: {nums}")
    return mk(Status.FAIL, f"outside the band {rule.band:g} and {trend.value}, not converging: {nums}")


def _first(y):
    return float(y[0]) if y.size else None


def _final(y, rule):
    return float(y[-rule.final_windows:].max()) if y.size else None


def _t(t, k):
    return float(t[k]) if t.size else None
