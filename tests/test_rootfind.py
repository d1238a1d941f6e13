"""The bracketing root finder (Anderson-Bjorck regula falsi with bisection fallback)."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import brentq

from etdac.integrators.rootfind import bracket_sign_change


def at_or_below(v: float) -> bool:
    return v <= 0.0


def below(v: float) -> bool:
    return v < 0.0


def _bisection_budget(width: float, xtol: float) -> int:
    # The fallback forces one bisection after at most three poor shrinks, so
    # every four iterations at least halve the bracket.
    return 4 * math.ceil(math.log2(width / xtol)) + 4


def _check(fun, a, b, xtol, crossed=at_or_below):
    lo, hi, it = bracket_sign_change(fun, a, b, fun(a), fun(b), xtol, crossed)
    assert a <= lo < hi <= b
    assert hi - lo <= xtol
    assert not crossed(fun(lo)) and crossed(fun(hi))
    return lo, hi, it


def test_cos_minus_x_converges_superlinearly():
    # cos x = x at 0.7390851332151607 (Dottie number); with a 1e-14 bracket a
    # superlinear method needs a handful of evaluations, bisection ~47.
    f = lambda x: math.cos(x) - x
    root = brentq(f, 0.0, 1.0, xtol=1e-16, rtol=4 * np.finfo(float).eps)
    lo, hi, it = _check(f, 0.0, 1.0, 1e-14)
    assert lo <= root <= hi or min(abs(root - lo), abs(root - hi)) <= 2 * np.spacing(root)
    assert it <= 12


def test_step_function_uses_bisection_and_brackets_the_jump():
    r = 0.3141592653589793
    f = lambda x: 1.0 if x < r else -1.0
    xtol = 1e-12
    lo, hi, it = _check(f, 0.0, 1.0, xtol)
    assert lo < r <= hi
    assert it <= _bisection_budget(1.0, xtol)


def test_function_exactly_zero_on_a_plateau_counts_as_crossed():
    # crossed = (v <= 0): the first x with f(x) == 0 is the event, not a later sign change.
    r = 0.25
    f = lambda x: max(r - x, 0.0) - max(x - 0.75, 0.0)
    lo, hi, _ = _check(f, 0.0, 1.0, 1e-13)
    assert lo < r <= hi


def test_strict_predicate_finds_first_negative_value():
    # With crossed = (v < 0) the event is where f goes strictly below zero.
    f = lambda x: 0.5 - x  # negative for x > 0.5
    lo, hi, _ = _check(f, 0.0, 1.0, 1e-13, crossed=below)
    assert lo <= 0.5 < hi or lo < 0.5 <= hi


def test_already_narrow_bracket_returns_without_iterating():
    f = lambda x: 1.0 - x
    lo, hi, it = bracket_sign_change(f, 1.0 - 1e-15, 1.0 + 1e-15, f(1.0 - 1e-15), f(1.0 + 1e-15), 1e-14, at_or_below)
    assert it == 0 and (lo, hi) == (1.0 - 1e-15, 1.0 + 1e-15)


def test_flat_then_steep_function_stays_within_bisection_budget():
    # Regula falsi stalls at one end on very convex functions (f = x^20 - tiny);
    # the Anderson-Bjorck weight and the forced bisection keep it bounded.
    r = 0.5
    f = lambda x: r ** 20 - x ** 20
    xtol = 1e-14
    lo, hi, it = _check(f, 0.0, 1.0, xtol)
    assert lo <= r <= hi
    assert it <= _bisection_budget(1.0, xtol)


@settings(max_examples=200, deadline=None, database=None)
@given(
    # 0 or |root| >= 1e-290: then |scale (root - x) q| >= 1e-6 ulp(1e-290) > 0 for
    # every float x != root, so f never underflows to 0 off the root (a root
    # of 5e-324 made f(0) = 0.5 * 5e-324 round to 0, i.e. "crossed" before it).
    root=st.one_of(st.just(0.0), st.floats(1e-290, 1.0), st.floats(-1.0, -1e-290)),
    coeffs=st.lists(st.floats(0.0, 10.0), min_size=0, max_size=4),
    scale=st.floats(1e-6, 1e6),
    a_off=st.floats(1e-9, 10.0),
    b_off=st.floats(1e-9, 10.0),
    xtol_exp=st.integers(-14, -6),
)
def test_random_polynomials_bracket_the_analytic_root(root, coeffs, scale, a_off, b_off, xtol_exp):
    # f(x) = scale * (root - x) * (1 + sum_k c_k x^(2k+2)): the second factor is
    # >= 1, and fl(root - x) has exactly the sign of root - x, so crossed(f(x))
    # holds iff x >= root, exactly (no underflow, by the choice of root above).
    # The root is therefore in (lo, hi].
    a, b = root - a_off, root + b_off
    if not (a < root < b):
        return
    def f(x):
        q = 1.0 + sum(c * x ** (2 * k + 2) for k, c in enumerate(coeffs))
        return scale * (root - x) * q
    xtol = 10.0 ** xtol_exp * (b - a)
    if xtol <= 4 * np.spacing(max(abs(a), abs(b))):
        return  # bracket narrower than the float grid allows
    lo, hi, it = _check(f, a, b, xtol)
    assert lo < root <= hi
    assert it <= _bisection_budget(b - a, xtol)


@settings(max_examples=100, deadline=None, database=None)
@given(r=st.floats(0.05, 0.95), k=st.floats(0.1, 50.0))
def test_smooth_monotone_functions_converge_fast(r, k):
    # tanh(k (r - x)) is smooth and monotone with a simple root: superlinear
    # convergence means far fewer iterations than bisection's ~44 for 1e-13.
    f = lambda x: math.tanh(k * (r - x))
    lo, hi, it = _check(f, 0.0, 1.0, 1e-13)
    assert lo < r <= hi or abs(hi - r) <= 2 * np.spacing(r)
    assert it <= 25
