"""The asynchronous, event-driven integrator against the global event loop.

Contract: the same events as :func:`etdac.integrators.hybrid.simulate` --
identical agent sequence, times within 1e-9 s -- on the paper scenario over
0.2 s and on generated degree-4 ring lattices (n = 10..30, references
``a_i sin(b_i t)``) over 0.1 s.  The rings amplify perturbations faster than
the paper scenario: there the global loop itself (rtol 1e-12) is off a
DOP853 rtol-1e-14 reference by ~1e-10 s at 0.1 s but ~3e-9 s at 0.15 s and
~7e-8 s at 0.2 s, so a 1e-9 s agreement is only a meaningful demand up to
~0.1 s.  The rings use the global loop's Python backend (same algorithm and
events as the native one, which takes minutes to compile for 30 agents).
"""

from __future__ import annotations

import numpy as np
import pytest

from etdac.integrators import native
from etdac.model.closed_loop import build_closed_loop
from etdac.model.expressions import parse_expression
from etdac.model.scenario import paper_scenario, scenario_from_dict

pytestmark = pytest.mark.skipif(native.compiler() is None, reason="the asynchronous integrator needs a C compiler")

from etdac.integrators.async_dac import (  # noqa: E402
    AsyncStats, UnsupportedReference, reference_terms, simulate_async)
from etdac.integrators.hybrid import Backend, Record, SolverSettings, simulate  # noqa: E402
from etdac.integrators.settings import Budgets, Recording  # noqa: E402
from etdac.integrators.solution import Termination  # noqa: E402

EVENT_TOL = 1e-9


def ring_scenario(n: int, k: int = 2, t_final: float = 0.1, seed: int = 1, switch: float | None = None,
                  refs: list | None = None) -> object:
    """Ring lattice (each agent linked to its ``k`` nearest on each side, degree ``2k``),
    paper parameters, ``r_i = a_i sin(b_i t)``; with ``switch``, only the ring
    ``i -- i+1`` survives from that time on (a topology time event)."""
    rng = np.random.default_rng(seed + 1000)
    edges = sorted({tuple(sorted((i, (i + d) % n))) for i in range(n) for d in range(1, k + 1)})
    if refs is None:
        refs = [f"{round(float(rng.uniform(1, 8)), 3)}*sin({round(float(rng.uniform(0.1, 0.8)), 3)}*t)"
                for _ in range(n)]
    topo = [{"from": 0.0, "edges": [[i + 1, j + 1] for i, j in edges]}]
    if switch is not None:
        ring = [[i + 1, j + 1] for i, j in edges if (j - i) % n in (1, n - 1)]
        topo.append({"from": switch, "edges": ring})
    return scenario_from_dict({
        "name": f"ring{n}", "agents": n, "t_final": t_final, "seed": seed,
        "parameters": {"gamma": 1.0, "mu1": 1.0, "mu2": 0.01, "fbar": 10.0, "delta": 1.0, "alpha": 0.01,
                       "beta": 100.0, "sigma": 5.0, "nu": 5.0},
        "references": {"r": refs},
        "initial": {"z": {"uniform": [-5.0, 5.0]}, "c": {"uniform": [60.0, 80.0]}, "c_hat": 50.0},
        "topology": topo})


def assert_same_events(glob, asyn) -> float:
    seq_g = [r.guards for r in glob.jumps]
    seq_a = [r.guards for r in asyn.jumps]
    assert len(seq_g) == len(seq_a), (len(seq_g), len(seq_a))
    first = next((k for k, (a, b) in enumerate(zip(seq_g, seq_a)) if a != b), None)
    assert first is None, f"jump {first}: global {seq_g[first]} at {glob.jumps[first].t}, async {seq_a[first]}"
    dt = max(abs(a.t - b.t) for a, b in zip(glob.jumps, asyn.jumps))
    assert dt <= EVENT_TOL, dt
    return dt


@pytest.fixture(scope="module")
def paper_pair():
    sc = paper_scenario().with_t_final(0.2)
    glob = simulate(build_closed_loop(sc).system, SolverSettings())
    return sc, glob, simulate_async(sc)


def test_paper_scenario_same_events(paper_pair):
    sc, glob, asyn = paper_pair
    assert asyn.termination.success and asyn.t_end == pytest.approx(0.2, abs=0)
    assert len(asyn.jumps) > 100
    assert assert_same_events(glob, asyn) < 1e-10
    assert np.max(np.abs(asyn.x_end - glob.x_end)) < 1e-6
    assert asyn.stats.jumps == glob.stats.jumps and asyn.stats.guard_firings == glob.stats.guard_firings


def test_paper_scenario_jump_changes(paper_pair):
    """Each jump records what it changed -- the firing agents' f_i = fbar_i and x_hat_i = x_i(t), at their
    StateLayout indices -- as the global loop does, and nothing else."""
    from etdac.integrators.jumpstates import jump_states
    sc, glob, asyn = paper_pair
    lay = sc.layout
    r = [parse_expression(str(e)) for e in sc.references]
    gb, ga = jump_states(glob)
    for a, g, before, after in zip(asyn.jumps, glob.jumps, gb, ga):
        fired = list(a.guards)
        np.testing.assert_array_equal(a.where, [lay.f.start + i for i in fired] + [lay.x_hat.start + i for i in fired])
        np.testing.assert_array_equal(a.where, g.where)
        assert np.max(np.abs(a.values - after[a.where])) < 1e-6
        np.testing.assert_array_equal(a.values[:len(fired)], np.asarray(sc.parameters.fbar)[fired])
        x_now = [before[lay.z][i] + float(r[i](a.t)) for i in fired]   # eq. (7): x_hat_i = x_i(t_i^k)
        assert np.max(np.abs(a.values[len(fired):] - x_now)) < 1e-6
        assert min(before[lay.f][i] for i in fired) <= 1e-9  # the event is at the bracket's right end
        assert 0.0 < a.bracket <= SolverSettings().events.root_tol


@pytest.mark.parametrize("n", [10, 20, 30])
def test_ring_lattices_same_events(n):
    sc = ring_scenario(n, seed=n)
    glob = simulate(build_closed_loop(sc).system, SolverSettings(backend=Backend.PYTHON))
    asyn = simulate_async(sc)
    assert asyn.termination.success
    assert len(asyn.jumps) > 10 * n
    assert_same_events(glob, asyn)


def test_ring_with_topology_switch_same_events():
    sc = ring_scenario(12, seed=5, switch=0.05)
    glob = simulate(build_closed_loop(sc).system, SolverSettings(backend=Backend.PYTHON))
    asyn = simulate_async(sc)
    assert asyn.stats.time_event_stops == glob.stats.time_event_stops == 2
    assert_same_events(glob, asyn)
    assert any(r.t > 0.05 for r in asyn.jumps)


def test_dense_restart_also_agrees_on_paper(paper_pair):
    sc, glob, _ = paper_pair
    assert_same_events(glob, simulate_async(sc, restart="dense"))


def test_cost_per_event_flat_in_n():
    """Local steps per event (a count, not a time) do not grow with n."""
    small = simulate_async(ring_scenario(20, t_final=0.05), record_states=False).stats
    large = simulate_async(ring_scenario(200, t_final=0.05), record_states=False).stats
    assert isinstance(small, AsyncStats)
    assert large.jumps > 5 * small.jumps
    ratio = large.steps_per_event / small.steps_per_event
    assert 1 / 1.5 < ratio < 1.5, (small.steps_per_event, large.steps_per_event)
    rhs = (large.flow_evaluations / large.jumps) / (small.flow_evaluations / small.jumps)
    assert 1 / 1.5 < rhs < 1.5


def test_states_not_recorded_when_large():
    sol = simulate_async(ring_scenario(300, t_final=0.002))
    assert sol.settings.backend is Backend.ASYNC and sol.settings.recording.record is Record.EVENTS
    assert sol.jumps and sol.jumps[0].where is None and sol.jumps[0].values is None
    assert sol.x_end.shape == (ring_scenario(300, t_final=0.002).layout.size,)


@pytest.mark.parametrize("src", ["1*sin(0.1*t)", "2*cos(0.2*t) + 1.5", "-sin(t)/2", "3*sin(0.5*t + pi/4)",
                                 "sin(2*(t - 1)) - 0.5*cos(3*t)", "4"])
def test_reference_family_matches_expression(src):
    expr = parse_expression(src)
    ts = np.linspace(0, 10, 7)
    val = sum(A * (np.sin(B * ts + P) if k == 0 else np.cos(B * ts + P) if k == 1 else np.ones_like(ts))
              for k, A, B, P in reference_terms(expr))
    np.testing.assert_allclose(val, np.asarray(expr(ts), dtype=float) * np.ones_like(ts), rtol=0, atol=1e-13)


def test_unsupported_reference_is_a_clear_error():
    with pytest.raises(UnsupportedReference, match="exp"):
        reference_terms(parse_expression("exp(-t)*sin(t)"))
    sc = ring_scenario(4, k=1, refs=["sin(t)", "cos(t)", "sin(t)**2", "1"])
    with pytest.raises(UnsupportedReference):
        simulate_async(sc)


def test_grid_samples_match_the_global_loop():
    """``sample_dt``: every agent's state on the grid, from its own dense output.

    Over 0.2 s both integrators give the same events (to < 1e-10 s), so their
    grid samples must agree to the integration accuracy: the same times, the
    same jump counts (a grid time on a jump is taken after it in both), and
    states within 1e-6 (as ``x_end``).  A sample taken from a stale step or
    before a restart would be off by O(1) in f_i or x_hat_i.
    """
    sc = paper_scenario().with_t_final(0.2)
    st = SolverSettings(recording=Recording(Record.EVENTS, sample_dt=0.01))
    glob = simulate(build_closed_loop(sc).system, st)
    asyn = simulate_async(sc, st)
    assert asyn.samples_t.size == 20
    np.testing.assert_array_equal(asyn.samples_t, glob.samples_t)
    np.testing.assert_array_equal(asyn.samples_j, glob.samples_j)
    assert np.max(np.abs(asyn.samples_x - glob.samples_x)) < 1e-6
    assert np.ptp(asyn.samples_x[:, 0]) > 0.1  # the samples move: not the initial state repeated
    assert simulate_async(sc).samples_t.size == 0  # no sample_dt, no samples


def test_grid_samples_reserve_only_the_grid():
    """Sample tables grow with the grid, not by 1024 state-sized rows at once.

    A sample row holds the whole state; reserving 1024 rows up front took
    1.2 GB for 10^4 agents and ended a 60 MB run on the memory budget.  Here
    (jump states not recorded) 0.05 s on a 1 ms grid is 50 rows of 7.2 KB
    (0.4 MB) while 1024 rows would be 7.4 MB: an 8 MB budget (2 MB for the
    result) must suffice, and a budget below the samples must still stop the run.
    """
    sc = ring_scenario(60, k=3, t_final=0.05)
    row = 8 * (2 + sc.layout.size)
    st = SolverSettings(recording=Recording(Record.EVENTS, sample_dt=1e-3), budgets=Budgets(max_memory=8 << 20))
    ok = simulate_async(sc, st, record_states=False)
    assert ok.termination.success and ok.samples_t.size == 50
    assert 52 * row < (8 << 20) // 4 < 1024 * row  # the budget separates the two growth rules
    tight = simulate_async(sc, SolverSettings(recording=Recording(Record.EVENTS, sample_dt=1e-3),
                                                 budgets=Budgets(max_memory=1 << 20)),
                           record_states=False)
    assert tight.termination is Termination.MEMORY_BUDGET
