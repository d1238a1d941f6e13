"""The built-in triggering mechanisms and the user-file examples checked against their mathematics.

Each test runs a mechanism on a small scenario (2-4 agents on a path,
:func:`mechanism_reference.small`) and checks what its equations say, with
the quantities recomputed in NumPy from the paper's equations
(:class:`mechanism_reference.PaperModel`), never from etdac's CasADi code:

* ``periodic``: every inter-event interval is ``h_i``;
* ``threshold`` (and the user file ``decaying-threshold.toml``): ``|e_i|``
  equals the threshold just before every broadcast;
* ``girard``: the internal variable stays positive (Girard's invariant) and
  the guard is zero at every broadcast;
* ``fixed-gain``: the gains never move, and the events are not the paper's;
* the default is the paper's law, bit for bit.

Tolerances come from the solver settings the run used
(:class:`~etdac.integrators.settings.EventRules`): an event time is the
right end of a root bracket of width ``<= root_tol`` (the run records each
width, ``JumpRecord.bracket``), and guards reaching zero up to
``simultaneity`` seconds later fire in the same jump, i.e. early by at most
that much.  A guard therefore sits, just before its broadcast, in
``[-|g'| bracket, |g'| simultaneity]`` around zero, plus the round-off of
evaluating it.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from mechanism_reference import PaperModel, small

from etdac.integrators.jumpstates import jump_states
from etdac.integrators.solution import Termination
from etdac.model.errors import ScenarioError
from etdac.model.pvector import structure_key
from etdac.model.scenario import paper_scenario_data, scenario_from_dict
from etdac.model.variants import scenario_with_sets
from etdac.run import run_scenario

SCENARIOS = Path(__file__).resolve().parents[1] / "scenarios"


def _run(data: dict, sets=(), base_dir=None):
    sc = scenario_with_sets(data, list(sets), base_dir=base_dir)
    run = run_scenario(sc)
    assert run.solution.termination is Termination.REACHED_T_FINAL, run.solution.termination
    return run


def _roundoff(*values) -> float:
    """A few units in the last place of the largest magnitude among ``values`` (one formula's rounding)."""
    return 8.0 * float(np.spacing(max(float(np.max(np.abs(v))) for v in values)))


def _firings(sol):
    """``(k, agent)`` for every agent firing in jump ``k`` (0-based), in the order the jumps were applied."""
    return [(k, i) for k, rec in enumerate(sol.jumps) for i in rec.guards]


def _pre_jump(run):
    """Per jump: the time, the state just before it, and the state just after it (rebuilt from the dense output)."""
    xb, xa = jump_states(run.solution)
    return np.array([r.t for r in run.solution.jumps]), xb, xa


# -- periodic -------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("h", [0.037, [0.03, 0.045, 0.07]], ids=["one-h", "per-agent-h"])
def test_periodic_intervals_are_h(h):
    """Every inter-event interval of agent i is h_i: ``tau_i' = -1``, ``tau_i <- h_i`` at its broadcast.

    Integrating ``tau' = -1`` is exact for any Runge-Kutta pair, so the
    interval is ``h_i`` up to the event location: the end of an interval is
    late by at most its bracket (``<= root_tol``; the start's lateness is
    carried by the reset), or early by at most ``simultaneity`` when the
    broadcast joined another agent's jump.  The horizon is no multiple of
    any h, so agent i broadcasts exactly ``floor(T / h_i)`` times after t = 0.
    """
    T = 1.0
    run = _run(small(3, T, [0.0, 1.0, 2.0]), ['mechanism.name="periodic"', f"mechanism.parameters.h={h}"])
    sol, ev = run.solution, run.solution.settings.events
    hs = np.broadcast_to(np.asarray(h, dtype=float), (3,))
    for i in range(3):
        times = np.concatenate([[0.0], sol.event_times(i)])
        gaps = np.diff(times)
        assert gaps.size == math.floor(T / hs[i])
        ro = 16 * float(np.spacing(T))
        assert np.all(gaps - hs[i] <= ev.root_tol + ro), (i, (gaps - hs[i]).max())
        assert np.all(gaps - hs[i] >= -ev.simultaneity - ro), (i, (gaps - hs[i]).min())


# -- threshold ------------------------------------------------------------------------------------------------------
def _threshold_residuals(run, model: PaperModel, threshold, threshold_rate):
    """Per broadcast: ``|e_i(t-)| - threshold_i(t)`` and the window it must lie in (see the module docstring).

    ``e_i(t-) = x_hat_i(t-) - (z_i + r_i)(t-)`` is read from the state just
    before the jump; ``|g'| <= |x_i'| + |threshold'|`` with ``x_i'`` by eqs.
    (1)-(3).
    """
    sol = run.solution
    lay, ev = run.closed_loop.layout, sol.settings.events
    times, xb, _ = _pre_jump(run)
    out = []
    for k, i in _firings(sol):
        t, x = times[k], xb[k]
        y = np.concatenate([x[lay.z], x[lay.c], x[lay.c_hat]])
        e = x[lay.x_hat][i] - (x[lay.z][i] + model.r(t)[i])
        rate = abs(model.xdot(t, y, x[lay.x_hat])[i]) + abs(threshold_rate(t, i))
        ro = _roundoff(x[lay.x_hat], x[lay.z] + model.r(t))
        out.append((abs(e) - threshold(t, i), -rate * ev.simultaneity - ro, rate * sol.jumps[k].bracket + ro))
    return np.array(out)


def test_threshold_error_equals_eps_at_every_broadcast():
    """|e_i| = eps_i just before every broadcast of agent i (guard ``eps_i - |e_i|``), within the root tolerance."""
    eps = [0.05, 0.02, 0.08, 0.03]
    data = small(4, 1.0, [0.0, 3.0, 6.0, 9.0])
    run = _run(data, ['mechanism.name="threshold"', f"mechanism.parameters.eps={eps}"])
    assert all(run.solution.event_times(i).size >= 3 for i in range(4))   # every agent is tested
    res = _threshold_residuals(run, PaperModel(data), lambda t, i: eps[i], lambda t, i: 0.0)
    assert np.all(res[:, 0] >= res[:, 1]) and np.all(res[:, 0] <= res[:, 2]), np.abs(res[:, 0]).max()


def test_decaying_threshold_file_fires_at_its_threshold():
    """The user file ``scenarios/mechanisms/decaying-threshold.toml``: |e_i| = eps_i + kappa_i exp(-lam t) at broadcasts."""
    eps, kappa, lam = [0.02, 0.03, 0.01], 0.1, 2.0
    data = small(3, 1.0, [0.0, 3.0, 6.0])
    run = _run(data, ['mechanism.file="mechanisms/decaying-threshold.toml"', f"mechanism.parameters.eps={eps}",
                      f"mechanism.parameters.kappa={kappa}", f"mechanism.parameters.lam={lam}"], base_dir=SCENARIOS)
    assert run.scenario.mechanism.id == "decaying-threshold"
    assert all(run.solution.event_times(i).size >= 3 for i in range(3))
    res = _threshold_residuals(run, PaperModel(data), lambda t, i: eps[i] + kappa * math.exp(-lam * t),
                               lambda t, i: lam * kappa * math.exp(-lam * t))
    assert np.all(res[:, 0] >= res[:, 1]) and np.all(res[:, 0] <= res[:, 2]), np.abs(res[:, 0]).max()
    # the decaying term is tested too: some broadcasts come while it is still above half its initial kappa
    assert min(float(run.solution.event_times(i)[0]) for i in range(3)) < math.log(2.0) / lam


def test_periodic_file_gives_the_builtin_events_bit_for_bit():
    """``scenarios/mechanisms/periodic.toml`` and the built-in periodic with the same h: the same run, bit for bit."""
    data = small(3, 0.5, [0.0, 1.0, 2.0])
    h = "mechanism.parameters.h=[0.03, 0.045, 0.07]"
    a = _run(data, ['mechanism.name="periodic"', h]).solution
    b = _run(data, ['mechanism.file="mechanisms/periodic.toml"', h], base_dir=SCENARIOS).solution
    assert len(a.jumps) == len(b.jumps) > 0
    assert [r.guards for r in a.jumps] == [r.guards for r in b.jumps]
    assert np.array_equal([r.t for r in a.jumps], [r.t for r in b.jumps])
    assert np.array_equal(a.x_end, b.x_end)


# -- girard ---------------------------------------------------------------------------------------------------------
#: Girard's constants for the tests: a small sig and a fast decay, so that chi_i falls at close to the fastest rate
#: the invariant allows (lam + 1/theta = 10/s) whenever a broadcast is due, and 4 agents broadcast 8-48 times in 1 s.
GIRARD = {"lam": 5.0, "sig": 0.001, "theta": 0.2, "chi0": 0.01}


@pytest.fixture(scope="module")
def girard():
    """A 4-agent path whose middle link fails at 0.5 s: d2_2 and d2_3 lose a term there (guards per phase)."""
    data = small(4, 1.0, [0.0, 3.0, 6.0, 9.0], cut=0.5)
    run = _run(data, ['mechanism.name="girard"'] + [f"mechanism.parameters.{k}={v!r}" for k, v in GIRARD.items()])
    assert all(run.solution.event_times(i).size >= 5 for i in range(4))
    return data, run


def test_girard_internal_variable_stays_positive(girard):
    """chi_i > 0 along the dense output: Girard's invariant, in the quantitative form its proof gives.

    Between broadcasts agent i's guard has not fired, ``chi + theta (sig d2
    - e^2) >= 0``, i.e. ``sig d2 - e^2 >= -chi / theta``; with the flow
    ``chi' = -lam chi + (sig d2 - e^2)`` this gives ``chi' >= -(lam +
    1/theta) chi``, so by comparison ``chi(t) >= chi(s) exp(-(lam + 1/theta)
    (t - s)) > 0`` for all ``s < t``.  chi is continuous across broadcasts
    (no reset), so this holds across them too.  It is checked between
    consecutive nodes of the dense output (5 per step), where it is tight
    just before a broadcast (there the guard is 0 and chi falls at exactly
    that rate).  Slack per pair of nodes: one step's local error, at most
    ``sqrt(n_state) (atol + rtol |chi|)`` under the controller's RMS norm.
    """
    _, run = girard
    sol, lay = run.solution, run.closed_loop.layout
    t, _, X = sol.sample(per_step=4)
    chi = X[:, lay.f]
    steps = sol.settings.steps
    slack = math.sqrt(X.shape[1]) * (steps.atol + steps.rtol * np.abs(chi[:-1]))
    rate = GIRARD["lam"] + 1.0 / GIRARD["theta"]
    gap = chi[1:] - chi[:-1] * np.exp(-rate * np.diff(t))[:, None]
    assert np.all(gap >= -slack), gap.min()
    assert chi.min() > 0.0
    assert chi.min() < 0.1 * GIRARD["chi0"]         # chi did fall: the invariant was exercised


def test_girard_guard_is_zero_at_every_broadcast(girard):
    """At every broadcast ``g_i = chi_i + theta (sig d2_i - e_i^2) = 0`` within the root tolerance, and ``g_i >= 0``
    inside every step.

    ``g_i' = chi_i' - 2 theta e_i e_i'`` (d2_i is constant between
    broadcasts), with ``e_i' = -x_i'`` by eqs. (1)-(3).  A broadcast of a
    neighbour changes ``d2_i``, and so does a link failure; when that makes
    ``g_i <= 0`` agent i fires at that instant (bracket 0), so there ``g_i
    <= 0`` is what is asked.
    """
    data, run = girard
    model = PaperModel(data)
    sol, lay, ev = run.solution, run.closed_loop.layout, run.solution.settings.events
    lam, sig, theta = GIRARD["lam"], GIRARD["sig"], GIRARD["theta"]

    def guard(t, x):
        e = x[lay.x_hat] - (x[lay.z] + model.r(t))
        d2 = model.d2(t, x[lay.x_hat])
        return x[lay.f] + theta * (sig * d2 - e ** 2), e, d2

    def _guard_roundoff(x, e, d2):
        # the sum's own rounding, plus e = x_hat - (z + r) and d = x_hat_i - x_hat_j rounded at the scale of x
        # (d(e^2) = 2 |e| de; d(d2) <= 2 deg max|d| dd with deg <= 2 on the path, max|d| <= sqrt(d2))
        dx = _roundoff(x[lay.x_hat], np.abs(x[lay.z]) + model.A)
        return (_roundoff(x[lay.f], theta * sig * d2, theta * e ** 2)
                + theta * (2 * np.abs(e).max() * dx + sig * 4 * np.sqrt(d2.max()) * dx))

    times, xb, _ = _pre_jump(run)
    immediate = 0
    for k, i in _firings(sol):
        t, x = times[k], xb[k]
        g, e, d2 = guard(t, x)
        y = np.concatenate([x[lay.z], x[lay.c], x[lay.c_hat]])
        chidot = -lam * x[lay.f][i] + sig * d2[i] - e[i] ** 2
        rate = abs(chidot) + 2 * theta * abs(e[i]) * abs(model.xdot(t, y, x[lay.x_hat])[i])
        ro = _guard_roundoff(x, e, d2)
        bracket = sol.jumps[k].bracket
        if bracket == 0.0:   # fired on entering the flow: a neighbour's broadcast or a link failure changed d2_i
            assert (k > 0 and times[k - 1] == t) or t in model.starts, (k, i, t)
            assert g[i] <= ro
            immediate += 1
        else:
            assert -rate * bracket - ro <= g[i] <= rate * ev.simultaneity + ro, (k, i, g[i])
    # inside every step (strictly before its end, where a broadcast may be due) no guard is negative
    for s in range(sol.n_steps):
        for theta_s in (0.0, 0.25, 0.5, 0.75):
            t, x = sol.t0[s] + theta_s * sol.h[s], sol.evaluate_step(s, theta_s)
            g, e, d2 = guard(t, x)
            assert np.all(g >= -_guard_roundoff(x, e, d2)), (s, theta_s, g.min())
    assert immediate < len(_firings(sol))


# -- fixed-gain -----------------------------------------------------------------------------------------------------
def test_fixed_gain_keeps_the_gains_and_changes_the_events():
    """fixed-gain: c_ij = c_ij(0), c_hat_ij = c_hat_ij(0) exactly (their flow is 0); the events are not xu-dynamic's.

    The gains start away from their equilibrium (c(0) = 60 > c_hat(0) = 50,
    sigma = nu = 5), so under eqs. (8)-(9) they move at once, and the
    trigger (6) reads them: the event times must differ.
    """
    data = small(3, 1.0, [0.0, 3.0, 6.0], alpha=0.01, beta=100.0, c0=60.0, c_hat0=50.0)
    fixed = _run(data, ['mechanism.name="fixed-gain"'])
    paper = _run(data, [])
    lay = fixed.closed_loop.layout
    sol = fixed.solution
    _, _, X = sol.sample(per_step=4)
    for block, value in ((lay.c, 60.0), (lay.c_hat, 50.0)):
        assert np.all(X[:, block] == value) and np.all(sol.x_end[block] == value)
        assert np.all(jump_states(sol)[1][:, block] == value)
    moved = paper.solution.x_end[lay.c] - 60.0
    assert np.all(np.abs(moved) > 1e-3)                   # the paper's gains did move
    a, b = fixed.solution, paper.solution
    assert len(a.jumps) > 5 and len(b.jumps) > 5
    first = [(r.t, r.guards) for r in a.jumps[:5]], [(r.t, r.guards) for r in b.jumps[:5]]
    assert first[0] != first[1]


# -- the default is the paper's law, bit for bit -------------------------------------------------------------------
def _old_structure_key(sc) -> str:
    """The key as written before mechanisms existed (commit 148b282, model/pvector.py), for the paper's scenario."""
    import hashlib
    import json
    data = {"agents": sc.n_agents, "edges": [list(e) for e in sc.edges],
            "phases": [[list(e) for e in ph.edges] for ph in sc.phases],
            "references": [r.shape for r in sc.references]}
    return hashlib.sha256(json.dumps(data, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def test_default_is_the_paper_law_bit_for_bit():
    """No [mechanism] table and ``name = "xu-dynamic"``: one structure key (the one from before mechanisms), one run."""
    data = paper_scenario_data()
    plain = scenario_with_sets(data, ["t_final=0.2"])
    named = scenario_with_sets(data, ['mechanism.name="xu-dynamic"', "t_final=0.2"])
    assert named.mechanism is plain.mechanism and named.mechanism.is_paper
    assert structure_key(plain) == structure_key(named) == _old_structure_key(plain)
    assert "mechanism" not in plain.to_dict() and "mechanism" not in named.to_dict()
    a, b = run_scenario(plain).solution, run_scenario(named).solution
    assert len(a.jumps) == len(b.jumps) > 0
    assert [r.guards for r in a.jumps] == [r.guards for r in b.jumps]
    assert np.array_equal([r.t for r in a.jumps], [r.t for r in b.jumps])
    assert np.array_equal(a.x_end, b.x_end) and a.n_steps == b.n_steps


# -- parameter rules ------------------------------------------------------------------------------------------------
def _mechanism_data(name: str, parameters: dict) -> dict:
    data = small(3, 0.1, [0.0, 1.0, 2.0])
    data["mechanism"] = {"name": name, "parameters": parameters}
    return data


_VALUES = st.floats(min_value=-2.0, max_value=2.0, allow_nan=False, allow_infinity=False) | st.sampled_from(
    [0.0, -0.0, 1.0, 5e-324, -5e-324, 1.0 - 2 ** -53, 1e-300])


@given(h=st.lists(_VALUES, min_size=1, max_size=3).filter(lambda v: len(v) in (1, 3)))
def test_periodic_h_is_accepted_iff_positive(h):
    """periodic's rule ``h > 0``: a value (one, or one per agent) is accepted iff every entry satisfies it."""
    value = h[0] if len(h) == 1 else h
    ok = all(v > 0 for v in h)
    if ok:
        sc = scenario_from_dict(_mechanism_data("periodic", {"h": value}))
        assert dict(sc.mechanism_values)["h"] == tuple(np.broadcast_to(np.asarray(h, dtype=float), (3,)))
    else:
        with pytest.raises(ScenarioError) as err:
            scenario_from_dict(_mechanism_data("periodic", {"h": value}))
        assert err.value.field.startswith("mechanism.parameters.h") and "h > 0" in str(err.value)


@given(sig=st.lists(_VALUES, min_size=3, max_size=3))
def test_girard_sig_is_accepted_iff_in_the_open_unit_interval(sig):
    """girard's rule ``0 < sig < 1`` per agent: accepted iff every agent's value satisfies it."""
    ok = all(0 < v < 1 for v in sig)
    data = _mechanism_data("girard", {"sig": sig})
    if ok:
        assert dict(scenario_from_dict(data).mechanism_values)["sig"] == tuple(sig)
    else:
        with pytest.raises(ScenarioError) as err:
            scenario_from_dict(data)
        bad = next(k for k, v in enumerate(sig, 1) if not 0 < v < 1)
        assert err.value.field == f"mechanism.parameters.sig[{bad}]"
