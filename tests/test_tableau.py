"""Butcher tableaus: order conditions from our own rooted-tree enumeration,
the constructor's self-check, dense output, and the observed convergence order.

Order conditions (Hairer, Norsett & Wanner, Solving ODEs I, Sec. II.2): a
Runge-Kutta method has order ``p`` iff ``b . Phi(t) = 1 / gamma(t)`` for every
rooted tree ``t`` with at most ``p`` vertices, where ``Phi(t)`` is the vector of
elementary weights.  A continuous extension ``b(theta)`` has order ``p*`` iff
``b(theta) . Phi(t) = theta**|t| / gamma(t)`` for ``|t| <= p*``; with the
monomial matrix ``P`` this is ``P^T Phi(t) = e_{|t|} / gamma(t)`` coefficientwise.
An error estimator ``e = b - b_hat`` of order ``q`` has ``e . Phi(t) = 0`` for
``|t| <= q``.  Nothing here reuses the library's own condition list.
"""

from __future__ import annotations

import dataclasses
import math
from functools import lru_cache

import casadi as ca
import numpy as np
import pytest

from etdac.integrators.compiled import CompiledSystem
from etdac.integrators.tableau import DOP853, DP5, TABLEAUS, ButcherTableau
from etdac.model.system import FlowPhase, HybridSystem

EPS = np.finfo(float).eps


# --------------------------------------------------------------------------
# Rooted trees
# --------------------------------------------------------------------------
# A rooted tree is the sorted tuple of its children's subtrees; () is the
# single vertex.  Sorting makes the representation canonical, so a set of
# them has exactly one entry per unlabelled rooted tree.

@lru_cache(maxsize=None)
def trees(n: int) -> tuple:
    """All rooted trees with exactly ``n`` vertices."""
    if n == 1:
        return ((),)
    smaller = [(t, k) for k in range(1, n) for t in trees(k)]
    out = set()

    def children(start: int, remaining: int, acc: list) -> None:
        if remaining == 0:
            out.add(tuple(sorted(acc)))
            return
        for idx in range(start, len(smaller)):
            t, k = smaller[idx]
            if k <= remaining:
                children(idx, remaining - k, acc + [t])

    children(0, n - 1, [])
    return tuple(sorted(out))


def order(t: tuple) -> int:
    return 1 + sum(order(c) for c in t)


def gamma(t: tuple) -> int:
    return order(t) * math.prod(gamma(c) for c in t)


def phi(t: tuple, A: np.ndarray) -> np.ndarray:
    """Elementary weights of ``t`` for every stage of ``A``."""
    v = np.ones(A.shape[0])
    for child in t:
        v = v * (A @ phi(child, A))
    return v


def test_tree_enumeration_matches_oeis_a000081():
    # Number of rooted trees with n vertices (OEIS A000081): an independent
    # check that the enumeration used below misses no condition.
    assert [len(trees(n)) for n in range(1, 9)] == [1, 1, 2, 4, 9, 20, 48, 115]
    for n in range(1, 9):
        assert all(order(t) == n for t in trees(n))
    # gamma of the bushy tree [tau^(n-1)] is n, of the tall tree n!.
    bushy = tuple([()] * 4)
    tall = ((((),),),)
    assert gamma(bushy) == 5 and gamma(tall) == 24


def residual_bound(t: tuple, A: np.ndarray, w: np.ndarray) -> float:
    """Forward rounding-error bound of ``w . Phi(t)`` evaluated in floats.

    Each coefficient is stored with relative error <= eps/2 and the nested
    products/sums of ``Phi`` involve about ``s * |t|`` operations, so the
    standard bound is ``(s |t|) eps * (|w| . Phi_|A|(t))`` plus the same for
    ``1/gamma``.
    """
    return A.shape[0] * order(t) * EPS * (float(np.abs(w) @ phi(t, np.abs(A))) + 1.0)


@pytest.mark.parametrize("tab", [DP5, DOP853], ids=lambda t: t.name)
def test_all_tree_conditions_up_to_order(tab: ButcherTableau):
    s = tab.n_stages
    A, b = tab.a[:s, :s], tab.b
    for n in range(1, tab.order + 1):
        for t in trees(n):
            res = abs(b @ phi(t, A) - 1.0 / gamma(t))
            assert res <= residual_bound(t, A, b), (tab.name, n, t, res)
    # And the order is not higher: some tree of order p+1 fails by far more
    # than round-off (shows the check above can fail at all).
    worst = max(abs(b @ phi(t, A) - 1.0 / gamma(t)) for t in trees(tab.order + 1))
    assert worst > 1e-6


@pytest.mark.parametrize("tab,orders", [(DP5, (4,)), (DOP853, (5, 3))], ids=["DP5", "DOP853"])
def test_error_estimators_have_their_order(tab: ButcherTableau, orders):
    # DP5: e = b - b_hat with b_hat of order 4.  DOP853: the two estimators
    # are b - b_hat5 and b - b_hat3 (Hairer's err5 / err3), orders 5 and 3.
    s = tab.n_stages
    A = tab.a[: s + 1, : s + 1]  # stage s is the FSAL stage f(t0 + h, y1)
    assert len(tab.errors) == len(orders)
    for e, q in zip(tab.errors, orders):
        for n in range(1, q + 1):
            for t in trees(n):
                assert abs(e @ phi(t, A)) <= residual_bound(t, A, e), (tab.name, q, t)
        # Not of order q+1: otherwise the step-size exponent would be wrong.
        assert max(abs(e @ phi(t, A)) for t in trees(q + 1)) > 1e-6


@pytest.mark.parametrize("tab", [DP5, DOP853], ids=lambda t: t.name)
def test_dense_output_tree_conditions(tab: ButcherTableau):
    P, A = tab.dense, tab.a  # all stages, extras included
    d = P.shape[1]
    for n in range(1, tab.dense_order + 1):
        for t in trees(n):
            coeff = P.T @ phi(t, A)
            want = np.zeros(d)
            want[n - 1] = 1.0 / gamma(t)
            # Bound per coefficient as for the method, with |P| for weights.
            tol = A.shape[0] * n * EPS * (np.abs(P).T @ phi(t, np.abs(A)) + 1.0)
            assert np.all(np.abs(coeff - want) <= tol), (tab.name, n, t, coeff - want)
    worst = 0.0
    for t in trees(tab.dense_order + 1):
        coeff = np.zeros(max(d, tab.dense_order + 1))
        coeff[:d] = P.T @ phi(t, A)
        coeff[tab.dense_order] -= 1.0 / gamma(t)
        worst = max(worst, np.abs(coeff).max())
    assert worst > 1e-6


@pytest.mark.parametrize("tab", [DP5, DOP853], ids=lambda t: t.name)
def test_dense_output_reproduces_y1_and_f0(tab: ButcherTableau):
    s = tab.n_stages
    at_one = tab.dense.sum(axis=1)  # b(1)
    want = np.zeros(tab.n_all_stages)
    want[:s] = tab.b
    # Same rounding argument: sum of d coefficients of size |P|.
    np.testing.assert_allclose(at_one, want, rtol=0, atol=tab.dense.shape[1] * EPS * np.abs(tab.dense).max())
    # b(theta) ~ theta * e_0 for small theta: the interpolant starts with slope f(t0, y0).
    np.testing.assert_array_equal(tab.dense[:, 0] != 0, np.arange(tab.n_all_stages) == 0)
    assert tab.dense[0, 0] == pytest.approx(1.0, abs=4 * EPS)


def test_c_is_row_sum_and_fsal_row():
    for tab in TABLEAUS.values():
        s = tab.n_stages
        np.testing.assert_allclose(tab.a.sum(axis=1), tab.c, rtol=0, atol=tab.n_all_stages * EPS * 50)
        assert tab.c[s] == 1.0
        assert np.all(np.triu(tab.a) == 0)


# --------------------------------------------------------------------------
# Self-check rejects corruption
# --------------------------------------------------------------------------

def _corruptions(tab: ButcherTableau):
    """One coefficient changed by a relative 1e-6 (a plausible typo), each kind."""
    out = []
    s = tab.n_stages
    rows, cols = np.nonzero(tab.a)
    for i, j in list(zip(rows, cols))[:: max(1, len(rows) // 12)]:
        a = tab.a.copy()
        a[i, j] *= 1 + 1e-6
        out.append((f"a[{i},{j}]", dict(a=a)))
    for i in range(1, s + 1):
        c = tab.c.copy()
        c[i] *= 1 + 1e-6
        out.append((f"c[{i}]", dict(c=c)))
    for k, e in enumerate(tab.errors):
        idx = int(np.flatnonzero(e)[-1])
        e2 = e.copy()
        e2[idx] *= 1 + 1e-6
        errs = list(tab.errors)
        errs[k] = e2
        out.append((f"e{k}[{idx}]", dict(errors=tuple(errs))))
    for i, k in [(0, 1), (2, 1), (s, tab.dense.shape[1] - 1)]:
        P = tab.dense.copy()
        P[i, k] = P[i, k] * (1 + 1e-6) + (1e-6 if P[i, k] == 0 else 0.0)
        out.append((f"P[{i},{k}]", dict(dense=P)))
    return out


CORRUPT = [(tab, label, kw) for tab in (DP5, DOP853) for label, kw in _corruptions(tab)]


@pytest.mark.parametrize("tab,label,kw", CORRUPT, ids=[f"{t.name}-{lab}" for t, lab, _ in CORRUPT])
def test_self_check_rejects_one_perturbed_coefficient(tab, label, kw):
    with pytest.raises(ValueError):
        dataclasses.replace(tab, **kw)


@pytest.mark.parametrize("tab", [DP5, DOP853], ids=lambda t: t.name)
def test_self_check_rejects_consistent_stage_perturbation(tab):
    # A change of a[i, j] together with c[i] (so the row-sum test passes) in a
    # row with nonzero weight b_i must still be rejected by the order conditions.
    i = int(np.flatnonzero(tab.b)[-1])
    j = 0
    a, c = tab.a.copy(), tab.c.copy()
    a[i, j] += 1e-6
    c[i] += 1e-6
    with pytest.raises(ValueError):
        dataclasses.replace(tab, a=a, c=c)
    # The unperturbed copy is accepted (the check is not vacuous the other way).
    dataclasses.replace(tab, a=tab.a.copy())


# --------------------------------------------------------------------------
# Observed convergence order on an analytic ODE
# --------------------------------------------------------------------------
# y1' = y2, y2' = -y1 + cos(2 t), y(0) = (1, 0):
#   y1 = 4/3 cos t - 1/3 cos 2t,  y2 = -4/3 sin t + 2/3 sin 2t.
# The forcing makes the right-hand side time dependent, so the stage times c
# enter the error.

def _exact(t):
    return np.array([4 / 3 * np.cos(t) - np.cos(2 * t) / 3, -4 / 3 * np.sin(t) + 2 / 3 * np.sin(2 * t)])


def _forced_oscillator() -> HybridSystem:
    t, x, m = ca.SX.sym("t"), ca.SX.sym("x", 2), ca.SX.sym("m", 0)
    rhs = ca.vertcat(x[1], -x[0] + ca.cos(2 * t))
    return HybridSystem("forced", t, x, m, (FlowPhase(0.0, rhs),), ca.SX(0, 1), (), _exact(0.0), 4.0)


@lru_cache(maxsize=None)
def _stepper(name: str):
    return CompiledSystem(_forced_oscillator(), TABLEAUS[name]).steps[0]


def _fixed_step_errors(name: str, ns, T=4.0):
    step = _stepper(name)
    glob, mid = [], []
    for n in ns:
        h = T / n
        y = _exact(0.0)
        emid = 0.0
        for k in range(n):
            out = step(k * h, y, np.zeros(0), h, np.zeros(0))
            G = np.asarray(out[2])
            ym = y + G @ (0.5 ** np.arange(1, G.shape[1] + 1))
            emid = max(emid, np.abs(ym - _exact((k + 0.5) * h)).max())
            y = np.asarray(out[0]).reshape(-1)
        glob.append(np.abs(y - _exact(T)).max())
        mid.append(emid)
    return np.array(glob), np.array(mid)


def _local_errors(name: str, hs, t0=0.3):
    step = _stepper(name)
    loc, dense, est = [], [], []
    for h in hs:
        out = step(t0, _exact(t0), np.zeros(0), h, np.zeros(0))
        y1, err, G = (np.asarray(o) for o in out[:3])
        loc.append(np.abs(y1.reshape(-1) - _exact(t0 + h)).max())
        ym = _exact(t0) + G @ (0.5 ** np.arange(1, G.shape[1] + 1))
        dense.append(np.abs(ym - _exact(t0 + 0.5 * h)).max())
        est.append(np.abs(err).max(axis=0))
    return np.array(loc), np.array(dense), np.array(est)


def _slope(h, err) -> float:
    return float(np.polyfit(np.log(h), np.log(err), 1)[0])


# Step counts chosen so the errors lie between ~1e-3 and ~1e-12: in the
# asymptotic range, and far above round-off (~1e-15 * n) so the fit measures
# truncation error.  The expected slope is the theoretical order; +-0.5 allows
# for the next error term at the largest step.
CONVERGENCE = {"DP5": (16, 32, 64, 128, 256), "DOP853": (8, 12, 16, 24, 32)}


@pytest.mark.parametrize("name", ["DP5", "DOP853"])
def test_global_convergence_order(name):
    tab = TABLEAUS[name]
    ns = np.array(CONVERGENCE[name])
    glob, mid = _fixed_step_errors(name, ns)
    h = 4.0 / ns
    assert glob.min() > 1e3 * EPS, "errors reached round-off; the fit would be meaningless"
    assert _slope(h, glob) == pytest.approx(tab.order, abs=0.5)
    # Inside steps: global error of the step start (order p) plus the
    # interpolant's local error O(h^(p*+1)), so order min(p, p*+1): 5 for
    # DP5 (p*=4), 8 for DOP853 (p*=7).
    assert _slope(h, mid) == pytest.approx(min(tab.order, tab.dense_order + 1), abs=0.5)


# Steps chosen so a single step's error (~1e-6 .. 1e-13) stays well above the
# round-off of one step (a few eps), i.e. in the asymptotic range.
LOCAL_H = {"DP5": (0.2, 0.1, 0.05, 0.025), "DOP853": (0.8, 0.6, 0.4, 0.3)}


@pytest.mark.parametrize("name", ["DP5", "DOP853"])
def test_local_error_orders(name):
    # One step from the exact solution: y1 has local error O(h^(p+1)), the
    # dense output at theta=1/2 O(h^(p*+1)), each estimator O(h^(q+1)).
    tab = TABLEAUS[name]
    h = np.array(LOCAL_H[name])
    loc, dense, est = _local_errors(name, h)
    assert loc.min() > 100 * EPS and dense.min() > 100 * EPS
    assert _slope(h, loc) == pytest.approx(tab.order + 1, abs=0.5)
    assert _slope(h, dense) == pytest.approx(tab.dense_order + 1, abs=0.5)
    est_orders = {"DP5": (4,), "DOP853": (5, 3)}[name]
    for k, q in enumerate(est_orders):
        assert _slope(h, est[:, k]) == pytest.approx(q + 1, abs=0.5)


@pytest.mark.parametrize("name", ["DP5", "DOP853"])
def test_dense_output_endpoints_match_step(name):
    # theta = 1 reproduces y1.  G = h K P is formed in floats, so the
    # rounding is bounded by (m + d) eps h max|K| sum|P| (the large DOP853
    # dense coefficients, ~500, cancel in exact arithmetic but not in the
    # rounding), with |K| <= max |f| <= |y1| + |y2| + 1 <= 4 here.
    tab = TABLEAUS[name]
    step = _stepper(name)
    y0, h = _exact(0.1), 0.5
    out = step(0.1, y0, np.zeros(0), h, np.zeros(0))
    y1, G = np.asarray(out[0]).reshape(-1), np.asarray(out[2])
    m, d = tab.dense.shape
    tol = (m + d) * EPS * h * 4.0 * np.abs(tab.dense).sum()
    np.testing.assert_allclose(y0 + G.sum(axis=1), y1, rtol=0, atol=tol)
