"""The hybrid integrator on systems whose events and solutions are known exactly."""

from __future__ import annotations

import dataclasses
import math

import casadi as ca
import numpy as np
import pytest
from scipy.optimize import brentq

from etdac.integrators import hybrid
from etdac.integrators.hybrid import SolverSettings
from etdac.integrators.settings import Budgets, StepControl
from etdac.integrators.solution import Termination
from etdac.model.system import FlowPhase, HybridSystem

EPS = np.finfo(float).eps
DEFAULT = SolverSettings()

# Every test runs on both event-loop implementations (the Python loop and the
# C one); the mathematics they must reproduce is the same.
_BACKENDS = ["python", "native"]


@pytest.fixture(params=_BACKENDS, scope="module")
def backend(request):
    if request.param == "native":
        from etdac.integrators import native
        if native.compiler() is None:
            pytest.skip("no C compiler for the native backend")
    return request.param


@pytest.fixture(scope="module")
def simulate(backend):
    """``simulate(system, settings=None, **overrides)`` on the selected backend."""
    def run(system, settings=None, **kw):
        base = settings or SolverSettings()
        return hybrid.simulate(system, dataclasses.replace(base, backend=hybrid.Backend(backend), **kw))
    return run


def _syms(n: int, n_modes: int = 0):
    return ca.SX.sym("t"), ca.SX.sym("x", n), ca.SX.sym("m", n_modes)


def _step_ends(sol) -> np.ndarray:
    return sol.t0 + sol.h


# --------------------------------------------------------------------------
# (a) four independent linear guards, simultaneous firings
# --------------------------------------------------------------------------
RATES = (1.0, 2.0, 3.0, 3.7)


def four_guards(t_final: float) -> HybridSystem:
    """f_k' = -rate_k, guard f_k, jump f_k <- 1: guard k fires at n / rate_k."""
    t, x, m = _syms(4)
    rhs = ca.vertcat(*[-r + 0 * x[k] for k, r in enumerate(RATES)])
    jumps = []
    for k in range(4):
        xp = ca.SX(x)
        xp[k] = 1.0
        jumps.append(xp)
    return HybridSystem("four", t, x, m, (FlowPhase(0.0, rhs),), x, tuple(jumps), np.ones(4), t_final)


@pytest.fixture(scope="module")
def four_run(simulate):
    return simulate(four_guards(10.5))


def test_four_guards_event_counts_and_times(four_run):
    sol = four_run
    assert sol.termination is Termination.REACHED_T_FINAL and sol.t_end == 10.5
    for k, rate in enumerate(RATES):
        et = sol.event_times(k)
        n = np.arange(1, len(et) + 1)
        assert len(et) == math.floor(10.5 * rate)  # 10, 21, 31, 38
        # The n-th firing restarts the flow at the located time, so location
        # errors add up: each is at most root_tol (the bracket) plus the
        # rounding of t + theta h (a few ulp of t <= 10.5).
        tol = n * (DEFAULT.events.root_tol + 4 * np.spacing(10.5))
        assert np.all(np.abs(et - n / rate) <= tol), (k, np.abs(et - n / rate).max())


def test_four_guards_simultaneous_firings_are_one_record(four_run):
    sol = four_run
    # Exact event times: rates 1, 2, 3 coincide at the integers; 3.7 joins them
    # at t = 10 (37 / 3.7).  Everything else fires alone.
    expected = {}
    for k, rate in enumerate(RATES):
        for n in range(1, math.floor(10.5 * rate) + 1):
            expected.setdefault(round(n / rate, 9), set()).add(k)
    assert len(sol.jumps) == len(expected)
    got = [(r.t, r.guards) for r in sol.jumps]
    for (t_rec, guards), (t_exp, ks) in zip(got, sorted(expected.items())):
        assert abs(t_rec - t_exp) < 1e-9
        assert tuple(int(g) for g in guards) == tuple(sorted(ks))  # one record, ascending
    assert [r.j for r in sol.jumps] == list(range(1, len(sol.jumps) + 1))
    times = np.array([r.t for r in sol.jumps])
    assert np.all(np.diff(times) > 0)


def test_four_guards_residual_at_each_event(four_run):
    from etdac.integrators.jumpstates import jump_states
    sol = four_run
    xb, xa = jump_states(sol)
    for r, g, after in zip(sol.jumps, xb, xa):
        fired = np.array([int(k) for k in r.guards])
        slopes = np.array(RATES)
        lead = fired[np.argmin(g[fired])]
        if r.t < sol.t_end:
            # A located event: the guard that stopped the step sits at the
            # bracket's right end, g <= 0 and at most |slope| * bracket below
            # zero (plus rounding of the dense output).
            assert 0.0 < r.bracket <= DEFAULT.events.root_tol
            assert g[lead] <= 0.0
            assert g[lead] >= -slopes[lead] * r.bracket - 8 * EPS
        else:
            # At t_final (10.5 = 21 / 2, guard 1) nothing is located: guards
            # that reach zero within the simultaneity window fire there.
            assert r.t == 10.5 and r.bracket == 0.0 and 1 in fired
        # Co-firing guards reach zero within the simultaneity window.
        assert np.all(g[fired] <= slopes[fired] * DEFAULT.events.simultaneity + 8 * EPS)
        # Guards that did not fire are strictly positive.
        others = np.setdiff1d(np.arange(4), fired)
        assert np.all(g[others] > 0.0)
        # Jump map: fired guards reset to exactly 1, the rest untouched.
        assert np.all(after[fired] == 1.0)
        np.testing.assert_array_equal(after[others], g[others])
        assert set(r.where.tolist()) <= set(fired.tolist())      # a jump records only what it changed


def test_guards_reaching_zero_at_t_final_fire_there(simulate):
    # Over exactly 10 s the last crossings (all four guards, t = 10 in exact
    # arithmetic) fall on t_final.  Numerically each guard's crossing is at
    # t_last + 1 / rate, t_last its previous located firing (which carries the
    # accumulated root-bracket drift); _finish must fire exactly the guards
    # whose crossing is within the simultaneity window of t_final.
    sol = simulate(four_guards(10.0))
    assert sol.termination is Termination.REACHED_T_FINAL and sol.t_end == 10.0
    last = sol.jumps[-1]
    assert last.t == 10.0  # located on t_final or fired there by _finish
    final = {int(g) for g in last.guards}
    for k, rate in enumerate(RATES):
        before = [r.t for r in sol.jumps[:-1] if k in r.guards]
        # every earlier crossing was located: n / rate for n < 10 rate
        assert len(before) == round(10 * rate) - 1
        crossing = before[-1] + 1.0 / rate
        lead = crossing - 10.0  # > 0: after t_final
        if abs(lead - DEFAULT.events.simultaneity) > 64 * EPS * 10.0:  # not a rounding tie
            assert (k in final) == (lead <= DEFAULT.events.simultaneity), (k, lead)
        # the drift itself is bounded by n root brackets
        assert abs(lead) <= round(10 * rate) * (DEFAULT.events.root_tol + 4 * np.spacing(10.0))
    # rates 1, 2, 3 were synchronised at t = 9 and need <= 3 more brackets: they fire.
    assert {0, 1, 2} <= final


@pytest.mark.parametrize("offset", [3e-13, 5e-13])
@pytest.mark.parametrize("step_end_at_crossing", [False, True])
def test_simultaneity_window_does_not_depend_on_step_ends(simulate, offset, step_end_at_crossing):
    # Guard 0 crosses at t = 1 exactly, guard 1 `offset` s later (< the
    # simultaneity window of 1e-12 s): they must fire in one jump, whether or
    # not a step happens to end at t = 1 (forced here by a time event).
    t, x, m = _syms(2)
    rhs = ca.vertcat(-1.0 + 0 * x[0], -1.0 + 0 * x[1])
    sys = HybridSystem("window", t, x, m, (FlowPhase(0.0, rhs),), x,
                       (ca.vertcat(1.0, x[1]), ca.vertcat(x[0], 1.0)), np.array([1.0, 1.0 + offset]), 1.5,
                       time_events=(1.0,) if step_end_at_crossing else ())
    assert offset < DEFAULT.events.simultaneity
    sol = simulate(sys)
    assert [tuple(int(g) for g in r.guards) for r in sol.jumps] == [(0, 1)]
    assert abs(sol.jumps[0].t - 1.0) <= DEFAULT.events.root_tol + 4 * EPS


# --------------------------------------------------------------------------
# (h) left and right limits at a jump
# --------------------------------------------------------------------------

def test_evaluate_left_and_right_limits_at_jump(four_run):
    from etdac.integrators.jumpstates import jump_states
    sol = four_run
    xb, xa = jump_states(sol)   # rebuilt from the dense output at t and what each jump changed
    for r, before, after in zip(sol.jumps[:6], xb, xa):
        left = sol.evaluate(r.t, left=True)
        right = sol.evaluate(r.t)
        # The left limit is the dense output at the end of the truncated step, the right limit the
        # start of the next step, i.e. the loop's state after the jump map: the changed entries
        # bit for bit, the others the left limit's (the located state, rescaled: a few ulp).
        np.testing.assert_allclose(left, before, rtol=0, atol=16 * EPS)
        np.testing.assert_allclose(right, after, rtol=0, atol=16 * EPS)
        np.testing.assert_array_equal(right[r.where], r.values)
        np.testing.assert_allclose(sol.evaluate(r.t, j=r.j - 1), before, rtol=0, atol=16 * EPS)
        np.testing.assert_array_equal(sol.evaluate(r.t, j=r.j)[r.where], after[r.where])
        # Between events the flow is exact: f_k(t) = 1 - rate_k (t - last firing).
    t = 0.3
    np.testing.assert_allclose(sol.evaluate(t), 1.0 - np.array(RATES) * t + np.array([0, 0, 0, 1.0]), atol=1e-13)
    with pytest.raises(ValueError):
        sol.evaluate(11.0)


# --------------------------------------------------------------------------
# (b) repeated crossings of one guard
# --------------------------------------------------------------------------
OMEGA = 2 * math.pi  # period 1 s


def cos_guard(t_final: float) -> HybridSystem:
    """g = s (cos(omega t) - 1/2) with s' = 0 and s <- -s at each firing.

    Every crossing of cos(omega t) = 1/2 is an event (downward with s = +1,
    upward with s = -1): t = 1/6 + k and 5/6 + k.  The flow is constant, so
    the error estimate is zero and the error control alone would let the
    steps grow without bound.
    """
    t, x, m = _syms(2)
    g = x[0] * (ca.cos(OMEGA * t) - 0.5)
    return HybridSystem("cos", t, x, m, (FlowPhase(0.0, ca.SX.zeros(2)),), g,
                        (ca.vertcat(-x[0], x[1] + 1),), np.array([1.0, 0.0]), t_final)


def _cos_crossings(t_final):
    k = np.arange(0, math.ceil(t_final) + 1)
    ts = np.sort(np.concatenate([k + 1 / 6, k + 5 / 6]))
    return ts[ts <= t_final]


def _check_cos_events(sol, t_final):
    exact = _cos_crossings(t_final)
    et = sol.event_times(0)
    assert sol.termination is Termination.REACHED_T_FINAL
    assert len(et) == len(exact), f"found {len(et)} of {len(exact)} crossings"
    # |dg/dt| = omega sin(pi/3) at every crossing; each event is within one
    # bracket (root_tol) of the dense-output root, and the flow is exact.
    assert np.all(np.abs(et - exact) <= DEFAULT.events.root_tol + 8 * EPS * t_final)
    assert sol.x_end[1] == len(exact)


@pytest.mark.parametrize("max_step", [1.0, 2.5])
def test_repeated_crossings_within_one_large_step(max_step, simulate):
    # Steps of up to 2.5 periods: every step as attempted contains up to five
    # crossings.  Consecutive crossings are 1/3 s apart, more than the sample
    # spacing max_step / n_samples (<= 0.3125 s), so a sample falls between
    # any two of them and none may be lost; the step is truncated at the
    # earliest and the next crossings are found in the following steps.
    assert 1 / 3 > max_step / DEFAULT.events.n_samples
    sol = simulate(cos_guard(10.0), SolverSettings(steps=StepControl(max_step=max_step)))
    _check_cos_events(sol, 10.0)
    # The steps really are long where no crossing truncates them.
    assert sol.h.max() > 0.3


def test_repeated_crossings_with_default_step_limit(simulate):
    # Default settings: nothing in the (constant) flow limits the step, so the
    # default step limit must keep the indicator sampling fine enough for
    # crossings 1/3 s apart.
    sol = simulate(cos_guard(10.0))
    _check_cos_events(sol, 10.0)


# --------------------------------------------------------------------------
# (c) a guard left on zero by another jump
# --------------------------------------------------------------------------

def test_guard_left_on_zero_by_a_jump_fires_at_the_same_time(simulate):
    # x0' = -1, guard x0, jump 0: x0 <- 1, x1 <- 0 (puts guard 1 exactly on zero);
    # x1' = -0.1 from 5 would not fire before 50 s; jump 1: x1 <- 5.
    t, x, m = _syms(2)
    rhs = ca.vertcat(-1.0 + 0 * x[0], -0.1 + 0 * x[1])
    sys = HybridSystem("c", t, x, m, (FlowPhase(0.0, rhs),), x,
                       (ca.vertcat(1.0, 0.0), ca.vertcat(x[0], 5.0)), np.array([1.0, 5.0]), 2.5)
    sol = simulate(sys)
    assert sol.termination is Termination.REACHED_T_FINAL
    assert [tuple(int(g) for g in r.guards) for r in sol.jumps] == [(0,), (1,), (0,), (1,)]
    assert [r.j for r in sol.jumps] == [1, 2, 3, 4]
    from etdac.integrators.jumpstates import jump_states
    xb, xa = jump_states(sol)   # the second jump has no step before it: its before-state is the first's after
    for k in (0, 2):
        first, second = sol.jumps[k], sol.jumps[k + 1]
        assert second.t == first.t  # same instant, separate jump
        assert second.bracket == 0.0  # no flow in between
        np.testing.assert_array_equal(xb[k + 1], xa[k])
        np.testing.assert_array_equal(xa[k + 1], [1.0, 5.0])
        np.testing.assert_array_equal(sol.evaluate(second.t, j=second.j), xa[k + 1])
        # Guard 1 was positive at the first jump (x1 ~ 5 - 0.1 t), so it did not co-fire.
        assert xb[k][1] > 4.0
    np.testing.assert_allclose([sol.jumps[0].t, sol.jumps[2].t], [1.0, 2.0], atol=2 * DEFAULT.events.root_tol + 8 * EPS)
    # x1 after the last reset: 5 - 0.1 (2.5 - t_2).
    assert sol.x_end[1] == pytest.approx(5.0 - 0.1 * (2.5 - sol.jumps[2].t), abs=1e-13)


# --------------------------------------------------------------------------
# (d) Zeno-like event storm
# --------------------------------------------------------------------------
G_ACC, RESTITUTION = 9.81, 0.5


def test_bouncing_ball_ends_in_event_storm_not_a_hang(deadline, simulate):
    # h' = v, v' = -g, guard h, jump h <- 1e-21 (tiny positive), v <- -e v.
    # Bounce times accumulate at t_inf = t1 (1 + 2 e / (1 - e)),
    # t1 = sqrt(2 h0 / g); the flow is quadratic, so DOP853 integrates it
    # exactly and every bounce is located to root_tol.
    t, x, m = _syms(2)
    sys = HybridSystem("ball", t, x, m, (FlowPhase(0.0, ca.vertcat(x[1], -G_ACC + 0 * x[0])),), x[0],
                       (ca.vertcat(1e-21, -RESTITUTION * x[1]),), np.array([1.0, 0.0]), 3.0)
    with deadline(20.0):
        sol = simulate(sys)
    assert sol.termination is Termination.EVENT_STORM
    assert not sol.termination.success
    t1 = math.sqrt(2.0 / G_ACC)
    t_inf = t1 * (1 + 2 * RESTITUTION / (1 - RESTITUTION))
    # The storm is declared once more than storm_events jumps fall within
    # storm_window = 1e-9 s, i.e. when the inter-bounce time is ~1e-10 s; the
    # time left to t_inf is then of that order (geometric tail, ratio e), and
    # the ~40 bounce locations add at most 40 root_tol.  1e-8 s covers both.
    assert abs(sol.t_end - t_inf) <= 1e-8
    bounces = [r.t for r in sol.jumps]
    # The first bounces are where the analytic series puts them.
    k = np.arange(5)
    exact = t1 + 2 * t1 * RESTITUTION * (1 - RESTITUTION ** k) / (1 - RESTITUTION)
    np.testing.assert_allclose(bounces[:5], exact, rtol=0, atol=1e-12)
    storm_events = DEFAULT.events.storm_events or 2 * sys.n_guards + 8
    assert np.sum(np.array(bounces) > sol.t_end - DEFAULT.events.storm_window) > storm_events


# --------------------------------------------------------------------------
# (e) step size underflow, max_steps
# --------------------------------------------------------------------------

def _blow_up() -> HybridSystem:
    # y' = y^2, y(0) = 1: y = 1 / (1 - t) blows up at t = 1.
    t, x, m = _syms(1)
    return HybridSystem("blowup", t, x, m, (FlowPhase(0.0, x ** 2),), ca.SX(0, 1), (), np.array([1.0]), 2.0)


def test_finite_time_blow_up_ends_with_step_size_underflow(deadline, simulate):
    with deadline(20.0):
        sol = simulate(_blow_up())
    assert sol.termination is Termination.STEP_SIZE_UNDERFLOW
    # Shift of the blow-up time: a relative error rho of y at time t moves it
    # by rho (1 - t) <= rho; summed over the steps (< 1000) at rtol 1e-12 this
    # is < 1e-9.
    assert abs(sol.t_end - 1.0) <= 1e-9
    assert sol.x_end[0] > 1e9  # it really went up to the singularity
    # Before the end the solution is still accurate: check a few early steps.
    s = np.searchsorted(sol.t0, 0.9)
    assert sol.y0[s, 0] == pytest.approx(1.0 / (1.0 - sol.t0[s]), rel=1e-9)


def test_max_steps_terminates_early(simulate):
    sol = simulate(_blow_up(), SolverSettings(budgets=Budgets(max_steps=10)))
    assert sol.termination is Termination.MAX_STEPS
    assert sol.n_steps + sol.stats.rejected_steps <= 10
    assert sol.t_end < 1.0
    assert sol.x_end[0] == pytest.approx(1.0 / (1.0 - sol.t_end), rel=1e-10)


# --------------------------------------------------------------------------
# (f) mode locking on a kink of the flow
# --------------------------------------------------------------------------
# y' = -|y - sin t|, y(0) = 1, written y' = -m (y - sin t) with switch s = y - sin t.
# m = +1: y = 3/2 e^-t + (sin t - cos t)/2, until s = 0 at t1 (cos t1 > 0:
# transversal).  m = -1: y = B e^t + (sin t + cos t)/2 with y(t1) = sin t1.

def _s1(t):
    return 1.5 * math.exp(-t) - (math.sin(t) + math.cos(t)) / 2


T1 = brentq(_s1, 0.5, 1.0, xtol=1e-16, rtol=4 * EPS)
B = (math.sin(T1) - (math.sin(T1) + math.cos(T1)) / 2) * math.exp(-T1)


def _y_exact(t):
    t = np.asarray(t, dtype=float)
    before = 1.5 * np.exp(-t) + (np.sin(t) - np.cos(t)) / 2
    after = B * np.exp(t) + (np.sin(t) + np.cos(t)) / 2
    return np.where(t <= T1, before, after)


def _kink_system(t_final=3.0) -> HybridSystem:
    t, x, m = _syms(1, 1)
    s = x[0] - ca.sin(t)
    return HybridSystem("kink", t, x, m, (FlowPhase(0.0, -m[0] * s, s),), ca.SX(0, 1), (), np.array([1.0]),
                        t_final)


def test_mode_locking_stops_on_the_kink_and_matches_analytic_solution(simulate):
    tt = np.linspace(T1 + 1e-6, 3.0, 200)
    assert np.all(_y_exact(tt) - np.sin(tt) < 0), "reference: a single crossing on [0, 3]"
    sol = simulate(_kink_system())
    assert sol.termination is Termination.REACHED_T_FINAL
    assert sol.stats.switch_stops == 1 and not sol.jumps
    ends = _step_ends(sol)
    k = int(np.argmin(np.abs(ends - T1)))
    t_stop = ends[k]
    # The stop is where the locked sign is violated by switch_tol, i.e.
    # s = -switch_tol, which is switch_tol / |s'(t1)| after t1 (s' = -cos t1),
    # to within the root bracket and the global error of y (~1e-12).
    slope = math.cos(T1)
    assert abs(t_stop - T1) <= (DEFAULT.events.switch_tol + 1e-12) / slope + DEFAULT.events.root_tol
    y_stop = sol.evaluate_step(k, 1.0)[0]
    assert abs(y_stop - math.sin(t_stop)) <= DEFAULT.events.switch_tol + slope * DEFAULT.events.root_tol + 1e-12
    # Modes: +1 up to the stop, -1 after it.
    assert np.all(sol.mode[: k + 1, 0] == 1) and np.all(sol.mode[k + 1:, 0] == -1)
    # No step straddles the kink.
    assert not np.any((sol.t0 < T1 - 1e-9) & (ends > T1 + 1e-9))
    # Accuracy: each step's local error is <= rtol |y| + atol (|y| <= 1), and
    # the unstable m = -1 flow amplifies it by at most e^(3 - t1) < 10, so the
    # global error is below n_steps * 2e-12 * 10.  A step across the kink
    # (order 1 there) would break this by orders of magnitude.
    ts, _, xs = sol.sample(per_step=3)
    tol = sol.n_steps * (DEFAULT.steps.rtol + DEFAULT.steps.atol) * math.exp(3.0 - T1)
    assert tol < 1e-8
    np.testing.assert_allclose(xs[:, 0], _y_exact(ts), rtol=0, atol=tol)


# --------------------------------------------------------------------------
# (g) time events: phase switches and extra times are stepped onto exactly
# --------------------------------------------------------------------------

def test_phase_switch_and_time_events_land_exactly(simulate):
    t, x, m = _syms(1)
    t_switch, t_extra = 1.0, 1 / 3
    phases = (FlowPhase(0.0, ca.cos(t) + 0 * x[0]), FlowPhase(t_switch, -2.0 * ca.cos(t) + 0 * x[0]))
    sys = HybridSystem("two-phase", t, x, m, phases, ca.SX(0, 1), (), np.array([0.0]), 2.5,
                       time_events=(t_extra,))
    sol = simulate(sys)
    assert sol.termination is Termination.REACHED_T_FINAL and sol.t_end == 2.5
    ends = _step_ends(sol)
    for te in (t_extra, t_switch):
        # Some step starts bit-exactly at the time event and the previous
        # one ends on it (t0 + h is one rounded addition: within 1 ulp).
        starts = np.flatnonzero(sol.t0 == te)
        assert starts.size == 1, te
        s = int(starts[0])
        assert abs(ends[s - 1] - te) <= np.spacing(te)
    # Phases: 0 strictly before the switch, 1 from it on.
    assert np.all(sol.phase[sol.t0 < t_switch] == 0) and np.all(sol.phase[sol.t0 >= t_switch] == 1)
    assert np.all(ends[sol.phase == 0] <= t_switch + np.spacing(t_switch))
    # y = sin t until 1, then sin 1 - 2 (sin t - sin 1): smooth pieces, each
    # integrated to rtol 1e-12 over a few steps.
    ts, _, xs = sol.sample(per_step=2)
    exact = np.where(ts <= 1.0, np.sin(ts), np.sin(1.0) - 2 * (np.sin(ts) - np.sin(1.0)))
    np.testing.assert_allclose(xs[:, 0], exact, rtol=0, atol=1e-11)
