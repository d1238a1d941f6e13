"""The trend rule of the limit verdicts on synthetic window sequences (verification/trend.py)."""

from __future__ import annotations

import numpy as np
import pytest

from etdac.verification import Status
from etdac.verification.trend import Trend, TrendRule, judge

W = 10.0
T = 20 + W * np.arange(29) + W / 2       # window midpoints from 25 s to 305 s, as on a 300 s run
RULE = TrendRule(band=1e-2, min_horizon=200.0)


def test_decaying_exponential_outside_band_is_inconclusive_decaying():
    v = judge(T, 0.3 * np.exp(-T / 150), RULE, "max |x~|")
    assert v.status is Status.INCONCLUSIVE and v.trend is Trend.DECREASING
    assert "decaying" in v.reason and v.ci[1] < 0


def test_decaying_exponential_into_the_band_passes():
    v = judge(T, 0.3 * np.exp(-T / 20), RULE, "max |x~|")
    assert v.status is Status.PASS and v.reason == ""


def test_growing_envelope_fails_with_numbers():
    # the measured shape: 0.14 at 20-30 s to 0.31 at 290-300 s, with window-to-window noise
    rng = np.random.default_rng(0)
    y = 0.14 + 0.17 * (T - T[0]) / (T[-1] - T[0]) + 0.01 * rng.standard_normal(T.size)
    v = judge(T, y, RULE, "max |x~| per 10 s window")
    assert v.status is Status.FAIL and v.trend is Trend.INCREASING and v.ci[0] > 0
    assert "grows from 0.1" in v.reason and "CI [" in v.reason and "per s" in v.reason
    assert v.slope == pytest.approx(0.17 / (T[-1] - T[0]), rel=0.2)


def test_growing_envelope_on_a_short_horizon_is_too_short():
    v = judge(T[:8], 0.14 + 1e-3 * T[:8], RULE, "max |x~|")
    assert v.status is Status.INCONCLUSIVE and "too short" in v.reason and "decaying" not in v.reason


def test_flat_inside_the_band_passes():
    v = judge(T, np.full(T.size, 5e-3) + 1e-4 * np.sin(T), RULE, "max |x~|")
    assert v.status is Status.PASS


@pytest.mark.parametrize("period", [2 * np.pi / 0.33, 2 * np.pi / 0.05, 37.0])
def test_modulation_by_the_references_is_not_a_trend(period):
    # window maxima of a stationary signal modulated at a period that is not a multiple of W
    y = 0.2 + 0.05 * np.sin(2 * np.pi * T / period + 0.3)
    v = judge(T, y, RULE, "max |x~|")
    assert v.trend is Trend.FLAT, (v.slope, v.ci)
    assert v.status is Status.FAIL and "flat" in v.reason        # a floor outside the band, not converging
    inside = judge(T, 2e-3 + 1e-3 * np.sin(2 * np.pi * T / period), RULE, "max |x~|")
    assert inside.status is Status.PASS


def test_too_few_windows():
    v = judge(T[:3], np.ones(3), RULE, "max |x~|")
    assert v.status is Status.INCONCLUSIVE and v.trend is Trend.UNKNOWN and "too short" in v.reason


def test_rule_validated():
    with pytest.raises(ValueError, match="band"):
        TrendRule(band=0.0, min_horizon=1.0)
    with pytest.raises(ValueError, match="confidence"):
        TrendRule(band=1.0, min_horizon=1.0, confidence=1.5)


def _windows(c_hat: np.ndarray, gap: float, cl):
    from etdac.verification.windows import WindowSeries
    K, P, n = c_hat.shape[0], 2 * cl.layout.n_edges, cl.layout.n_agents
    agent = np.ones((K, n))
    return WindowSeries(W, W * np.arange(K), np.full(K, W), "nodes", agent, agent, agent, agent, agent * 1e-3,
                        agent * 1e-3, agent, np.full((K, P), gap), np.repeat(c_hat[:, None], P, 1),
                        np.repeat(c_hat[:, None], P, 1), cl.layout.pairs)


@pytest.mark.parametrize("shape, want", [("linear", Status.FAIL), ("saturating", Status.PASS)])
def test_gain_convergence_needs_c_hat_increments_to_vanish(shape, want):
    # the gap c - c_hat is inside the band in both; only c_hat's drift differs
    from etdac.model.closed_loop import build_closed_loop
    from etdac.model.scenario import paper_scenario
    from etdac.verification.asymptotic import gain_convergence, judged_windows
    from etdac.verification.result import LinkPool
    cl = build_closed_loop(paper_scenario().with_t_final(310.0))
    t = W * np.arange(31)
    c_hat = 64 + (0.1 * t if shape == "linear" else 14 * (1 - np.exp(-t / 30)))
    ws = _windows(c_hat, 1e-3, cl)
    sel = judged_windows(ws, 6.0, W)
    r = gain_convergence(ws, cl, TrendRule(band=1e-3 * c_hat.max(), min_horizon=200.0), sel, LinkPool())
    assert r.status is want, r.reason
    if want is Status.FAIL:
        assert "increase of max c_hat_ij" in r.reason and "drift" in r.reason


def test_equal_reasons_are_named_once_and_different_ones_each():
    from etdac.verification.asymptotic import join_reasons
    same = [(str(i), "too short: 0 window(s)") for i in range(1, 9)]
    assert join_reasons(same, "agent") == "agents 1-8: too short: 0 window(s)"
    gaps = [(str(i), "r") for i in (9, 1, 2, 3, 5, 7, 8, 10)]   # runs of 3+ as ranges, the rest listed
    assert join_reasons(gaps, "agent") == "agents 1-3, 5, 7-10: r"
    assert join_reasons([(str(i), "r") for i in (4, 5)], "agent") == "agents 4, 5: r"
    mixed = [("{1,2}", "grows"), ("{3}", "flat"), ("{4,5}", "grows")]
    # every label appears exactly once, each with its own reason, in first-seen order of the reasons
    assert join_reasons(mixed, "component") == "components {1,2}, {4,5}: grows; component {3}: flat"
    assert join_reasons([], "agent") == ""
    # the same component twice with one reason (two signals judged alike) is one label
    assert join_reasons([("{1,2}", "too short"), ("{1,2}", "too short"), ("{3}", "too short")], "component") \
        == "components {1,2}, {3}: too short"


# -- the slope and its interval: etdac's Theil-Sen against SciPy's, an independent implementation ------------
from hypothesis import given, settings, strategies as st  # noqa: E402


def _scipy_theil_sen(x, y, confidence):
    import warnings
    from scipy.stats import theilslopes
    with warnings.catch_warnings():   # its sqrt of a negative variance under many ties (then NaN bounds)
        warnings.simplefilter("ignore", RuntimeWarning)
        r = theilslopes(y, x, alpha=confidence)
    return r.slope, r.low_slope, r.high_slope


@settings(max_examples=150, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 12), st.integers(-6, 6)), min_size=3, max_size=40),
       st.sampled_from([0.8, 0.9, 0.95, 0.99]))
def test_theil_sen_equals_scipy_with_ties_in_both_coordinates(points, confidence):
    """Small integers make ties in x and in y (Sen's variance correction) and repeated slopes the rule: the
    slope and both bounds are the same order statistics of the same sorted slopes as scipy.stats.theilslopes."""
    from etdac.verification.trend import theil_sen
    x, y = (np.array(v, dtype=float) for v in zip(*points))
    if np.unique(x).size < 2:
        return   # no pair with distinct x: scipy warns and returns NaN; ours returns NaN (tested below)
    np.testing.assert_array_equal(theil_sen(x, y, confidence), _scipy_theil_sen(x, y, confidence))   # NaN == NaN


def test_theil_sen_equals_scipy_on_a_noisy_window_sequence_and_recovers_the_slope():
    from etdac.verification.trend import theil_sen
    rng = np.random.default_rng(7)
    y = 0.2 + 3e-4 * T + 0.01 * rng.standard_normal(T.size)
    got = theil_sen(T, y, 0.95)
    assert got == _scipy_theil_sen(T, y, 0.95)
    assert got[1] < 3e-4 < got[2] and got[0] == pytest.approx(3e-4, rel=0.3)


def test_theil_sen_of_identical_x_is_nan():
    from etdac.verification.trend import theil_sen
    assert all(np.isnan(theil_sen(np.ones(5), np.arange(5.0))))
