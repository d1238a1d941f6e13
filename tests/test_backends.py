"""The compiled event loop against the Python one, and the event-log-only record mode."""

from __future__ import annotations

import numpy as np
import pytest

from etdac.integrators.hybrid import Backend, Record, SolverSettings, simulate
from etdac.integrators.settings import Recording
from etdac.integrators.native import compiler
from etdac.integrators.tableau import DOP853, DP5
from etdac.model.closed_loop import build_closed_loop
from etdac.model.scenario import paper_scenario

needs_cc = pytest.mark.skipif(compiler() is None, reason="no C compiler: only the Python loop exists here")

# The two loops run the same algorithm on the same CasADi expressions; they
# differ only in floating-point evaluation order (SX virtual machine against
# generated C), i.e. by ~1e-16 relative per operation.  The closed loop
# amplifies event-time differences by ~100x per 0.1 s early on (docs/simulator.md), so a
# 0.2 s horizon keeps them far below 1e-9 s.
T = 0.2


@pytest.fixture(scope="module")
def paper_loop():
    return build_closed_loop(paper_scenario().with_t_final(T))


def _events(sol):
    return [(r.t, r.guards) for r in sol.jumps]


@needs_cc
@pytest.mark.parametrize("tableau", [DP5, DOP853], ids=lambda t: t.name)
def test_native_and_python_loops_give_the_same_events(paper_loop, tableau):
    py = simulate(paper_loop.system, SolverSettings(tableau=tableau, backend=Backend.PYTHON))
    c = simulate(paper_loop.system, SolverSettings(tableau=tableau, backend=Backend.NATIVE))
    assert py.termination.success and c.termination.success
    ep, ec = _events(py), _events(c)
    assert [g for _, g in ep] == [g for _, g in ec]
    assert max(abs(a - b) for (a, _), (b, _) in zip(ep, ec)) < 1e-9
    assert py.stats.steps == c.stats.steps and py.stats.switch_stops == c.stats.switch_stops
    # the dense outputs describe the same trajectory
    np.testing.assert_allclose(c.x_end, py.x_end, rtol=0, atol=1e-7)


@needs_cc
@pytest.mark.parametrize("backend", [Backend.PYTHON, Backend.NATIVE], ids=lambda b: b.value)
def test_event_log_only_record_keeps_events_and_exact_samples(paper_loop, backend):
    dense = simulate(paper_loop.system, SolverSettings(backend=backend))
    dt = 0.01
    log = simulate(paper_loop.system, SolverSettings(backend=backend, recording=Recording(Record.EVENTS, sample_dt=dt)))
    # recording does not change the computation
    assert _events(log) == _events(dense)
    assert log.n_steps == 0 and log.jumps[0].where is None and not log.has_dense
    # samples on the grid k*dt, each equal to the dense output at that (t, j)
    k = np.arange(log.samples_t.size)
    np.testing.assert_array_equal(log.samples_t, k * dt)
    assert log.samples_t[-1] > T - dt - 1e-12
    for t, j, x in zip(log.samples_t, log.samples_j, log.samples_x):
        np.testing.assert_allclose(x, dense.evaluate(t, int(j)), rtol=0, atol=1e-12)


def test_python_loop_sampling_without_compiler(paper_loop):
    # The Python path alone (what a machine without gcc runs) samples the same way.
    log = simulate(paper_loop.system, SolverSettings(backend=Backend.PYTHON, recording=Recording(Record.EVENTS, sample_dt=0.05)))
    np.testing.assert_array_equal(log.samples_t, np.arange(4) * 0.05)
    assert log.samples_x.shape == (4, paper_loop.layout.size)


@needs_cc
def test_native_and_python_loops_agree_on_a_generated_graph():
    from etdac.model.generate import GraphKind, generate_scenario
    from etdac.model.scenario import scenario_from_dict
    sc = scenario_from_dict(generate_scenario(12, graph=GraphKind.RANDOM_GEOMETRIC, degree=4, seed=3, t_final=0.08))
    cl = build_closed_loop(sc)
    py = simulate(cl.system, SolverSettings(backend=Backend.PYTHON))
    c = simulate(cl.system, SolverSettings(backend=Backend.NATIVE))
    ep, ec = _events(py), _events(c)
    assert len(ep) > 50 and [g for _, g in ep] == [g for _, g in ec]
    # generated graphs amplify faster than the paper's (async tests: 1e-10 s by 0.1 s)
    assert max(abs(a - b) for (a, _), (b, _) in zip(ep, ec)) < 1e-9


@needs_cc
def test_cached_library_is_found_without_code_generation(paper_loop, monkeypatch):
    """A second model of the same structure loads the cached build; CasADi's code generator does not run."""
    from etdac.integrators import native
    from etdac.integrators.compiled import compile_system

    first = native.NativeModel(compile_system(paper_loop.system, DP5))
    rebuilt = build_closed_loop(paper_scenario().with_t_final(T))  # new CasADi objects, same expressions

    def no_codegen(*args, **kwargs):
        raise AssertionError("code generation ran although the library is cached")
    monkeypatch.setattr(native, "_source", no_codegen)
    second = native.NativeModel(compile_system(rebuilt.system, DP5))
    assert second.so_path == first.so_path
    # other values (another gamma) are the same structure: p is an input, the build is reused
    import dataclasses
    sc = paper_scenario().with_t_final(T)
    values = build_closed_loop(dataclasses.replace(sc, parameters=dataclasses.replace(sc.parameters, gamma=2.0)))
    assert native.NativeModel(compile_system(values.system, DP5)).so_path == first.so_path
    # a different structure (a reference of another shape) is a different key: it needs its own build
    from etdac.model.expressions import parse_expression
    refs = (parse_expression("1*sin(0.1*t)**2"),) + sc.references[1:]
    other = build_closed_loop(dataclasses.replace(sc, references=refs))
    with pytest.raises(AssertionError, match="code generation ran"):
        native.NativeModel(compile_system(other.system, DP5))


@pytest.mark.parametrize("tableau", [DP5, DOP853], ids=lambda t: t.name)
def test_dense_indicators_are_the_indicators_on_the_dense_output(paper_loop, tableau):
    """What the compiled loop samples and brackets: the indicator Function at t0 + theta h on
    y0 + sum_k G[:, k] theta^(k+1) (summed from the lowest term, as native_loop.c's dense() does), and
    each indicator's own Function equal to its entry of the whole set, bit for bit."""
    from etdac.integrators.compiled import compile_system
    s = paper_loop.system
    cs = compile_system(s, tableau)
    rng = np.random.default_rng(1)
    d = tableau.dense.shape[1]
    G = rng.normal(scale=0.05, size=(s.n_state, d))
    mode = rng.choice([-1.0, 1.0], size=s.n_modes)
    t0, h = 0.37, 2e-3
    for k in range(len(s.phases)):
        every, ones = cs.dense_indicators(k)
        assert len(ones) == s.n_guards + s.n_modes
        for th in (0.0, 0.125, 0.3, 0.875, 1.0):
            y, power = s.x0.copy(), th
            for c in range(d):
                y = y + G[:, c] * power
                power *= th
            ref = np.asarray(cs.indicators[k](t0 + th * h, y, mode, s.p_value)).ravel()
            v = np.asarray(every(t0, h, th, s.x0, G, mode, s.p_value)).ravel()
            np.testing.assert_array_equal(v, ref)
            assert [float(f(t0, h, th, s.x0, G, mode, s.p_value)) for f in ones] == list(v)
