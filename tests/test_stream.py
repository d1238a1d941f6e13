"""Streaming verification: the stream and the stored run give the same results; memory stays flat."""

from __future__ import annotations

import dataclasses
import math
import tracemalloc
from pathlib import Path

import numpy as np
import pytest

from etdac.integrators.hybrid import SolverSettings, resolve_backend
from etdac.integrators.segments import chunks, concatenate, simulate_segments
from etdac.integrators.settings import Backend
from etdac.model.closed_loop import build_closed_loop
from etdac.model.scenario import load_scenario, paper_scenario
from etdac.verification import Status, StreamVerifier, VerificationReport, verify
from etdac.verification import theorem1

needs_native = pytest.mark.skipif(resolve_backend(Backend.AUTO) is not Backend.NATIVE, reason="needs a C compiler")

#: Checks evaluated point by point (and the per-interval Table 2 check).
POINTWISE = ("thm1.flow_inequality", "thm1.jump_nonincrease", "thm1.integrated_bound",
             *(f"proof.eq{k}" for k in range(17, 26)), "thm1.invariants", "thm2.min_interval_bound")


def _same(a: VerificationReport, b: VerificationReport) -> None:
    assert a.ids == b.ids
    for cid in POINTWISE:
        x, y = a.get(cid), b.get(cid)
        assert x.status is y.status, cid
        assert x.points == y.points > 0, cid
        assert x.margin == pytest.approx(y.margin, rel=1e-12, abs=1e-300), cid
        assert x.where == y.where, cid
    assert a.table2 == b.table2
    for name in ("xt_max", "e_max", "min_interval", "low", "gap_max"):
        np.testing.assert_allclose(getattr(a.windows, name), getattr(b.windows, name), rtol=1e-12)


def _stream_and_stored(t_final: float, segment: float, window_s: float):
    # the rings (scenarios/paper-rings.toml): the step counts below are theirs (> 2 chunks of 997 steps in 1.2 s)
    sc = load_scenario(Path(__file__).resolve().parents[1] / "scenarios" / "paper-rings.toml").with_t_final(t_final)
    cl = build_closed_loop(sc)
    v = StreamVerifier(cl, None)
    v.settings = dataclasses.replace(v.settings, window_s=window_s)
    v.windows.width = window_s
    pieces = []
    for seg in simulate_segments(cl.system, SolverSettings(), segment):
        v.feed(seg)
        pieces.append(seg)
    stored = concatenate(pieces)
    assert stored.termination.success and math.isclose(stored.t_end, t_final)
    # the stored run is cut at other places (chunks of 997 steps) than the segments
    return v.report(), verify(stored, cl, window_s=window_s, chunk_steps=997), stored, pieces


@needs_native
def test_stream_equals_stored_dense_solution():
    streamed, stored, sol, pieces = _stream_and_stored(1.2, 0.25, 0.4)
    assert len(pieces) == 5 and sol.n_steps > 2000
    _same(streamed, stored)
    # a segment ends with the step that passes its boundary (a cut in the output, not a time event);
    # the hybrid index runs on, and the pieces are the one-piece run bit for bit
    for k, (q, p) in enumerate(zip(pieces, pieces[1:]), start=1):
        assert q.t0[-1] < 0.25 * k <= q.t_end == p.t_start == p.t0[0] and np.array_equal(q.x_end, p.x_start)
    assert pieces[-1].t_end == 1.2
    assert all(p.j[0] == (q.jumps[-1].j if q.jumps else q.j[-1]) for q, p in zip(pieces, pieces[1:]) if p.n_steps)
    from etdac.integrators.hybrid import simulate
    rings = load_scenario(Path(__file__).resolve().parents[1] / "scenarios" / "paper-rings.toml")
    whole = simulate(build_closed_loop(rings.with_t_final(1.2)).system)   # the scenario _stream_and_stored ran
    for name in ("t0", "h", "y0", "G", "j", "phase", "mode"):
        assert np.array_equal(getattr(sol, name), getattr(whole, name)), name
    assert [(r.t, r.j, r.guards) for r in sol.jumps] == [(r.t, r.j, r.guards) for r in whole.jumps]


@pytest.mark.slow
@needs_native
def test_stream_equals_stored_on_the_20_s_paper_run():
    streamed, stored, _, _ = _stream_and_stored(20.0, 1.0, 10.0)
    _same(streamed, stored)
    assert streamed.get("thm1.flow_inequality").status is Status.PASS
    assert streamed.get("thm1.jump_nonincrease").status is Status.FAIL


def test_chunking_a_stored_run_does_not_change_any_result():
    sc = paper_scenario().with_t_final(0.3)
    cl = build_closed_loop(sc)
    from etdac.integrators.hybrid import simulate
    sol = simulate(cl.system)
    whole = verify(sol, cl, chunk_steps=10 ** 9)
    assert sum(1 for _ in chunks(sol, 101)) > 5
    _same(whole, verify(sol, cl, chunk_steps=101))


@needs_native
def test_streaming_memory_does_not_grow_with_the_horizon(monkeypatch):
    monkeypatch.setattr(theorem1, "MAX_LISTED_EVENTS", 20)
    sc = paper_scenario().with_t_final(1.6)
    cl = build_closed_loop(sc)
    v = StreamVerifier(cl)
    retained, fed = [], 0
    tracemalloc.start()
    try:
        for seg in simulate_segments(cl.system, SolverSettings(), 0.1):
            fed += seg.G.nbytes + seg.y0.nbytes
            v.feed(seg)
            del seg
            retained.append(tracemalloc.get_traced_memory()[0])
    finally:
        tracemalloc.stop()
    assert len(retained) == 16 and fed > 5e6
    growth = retained[-1] - retained[3]       # after the first pieces warmed the caches
    # 12 more pieces of dense output (~0.45 MB each, ~10x that as evaluated nodes and terms) were fed and dropped
    assert growth < 0.5e6, (growth, retained)
    rep = v.report()
    assert rep.get("thm1.flow_inequality").points > 0


def test_event_log_run_runs_the_windowed_checks_only():
    sc = paper_scenario().with_t_final(0.6)
    cl = build_closed_loop(sc)
    from etdac.integrators.async_dac import simulate_async
    from etdac.integrators.settings import Record, Recording
    settings = SolverSettings(backend=Backend.ASYNC, recording=Recording(Record.EVENTS, sample_dt=0.01))
    sol = simulate_async(sc, settings)
    rep = verify(sol, cl, window_s=0.1)
    for cid in ("thm1.flow_inequality", "proof.eq21", "thm1.invariants"):
        assert rep.get(cid).status is Status.INCONCLUSIVE and "not run" in rep.get(cid).reason
    assert rep.windows.size == 6 and np.all(rep.windows.events.sum(1) > 0)
    assert int(rep.windows.events.sum()) == sum(row.total for row in rep.table2) > 100
    r = rep.get("thm2.min_interval_bound")           # needs the sups of |e_i| along every interval
    assert r.status is Status.INCONCLUSIVE and "not run" in r.reason and "under-estimate" in r.reason
    u = rep.get("thm2.uniform_over_time")            # needs the event log only: judged (too short here)
    assert "not run" not in u.reason and u.details["window_s"] == 0.1
    # the observed columns of Table 2 come from the event log and are exact
    times = [sol.event_times(i) for i in range(8)]
    assert [row.total for row in rep.table2] == [t.size for t in times]
    assert [row.min for row in rep.table2] == [float(np.diff(np.r_[0.0, t]).min()) for t in times]


def test_event_log_checks_from_the_scenario_alone_equal_those_from_the_closed_loop(monkeypatch):
    """An async run verified against ScenarioLoop (no CasADi model) gives the closed loop's windows, Table 2
    and verdicts; simulate_verified on the async backend never builds the global closed loop."""
    from etdac import streaming
    from etdac.integrators.async_dac import simulate_async
    from etdac.integrators.settings import Record, Recording
    from etdac.model import closed_loop as closed_loop_module
    from etdac.verification import ScenarioLoop
    sc = paper_scenario().with_t_final(0.6)
    settings = SolverSettings(backend=Backend.ASYNC, recording=Recording(Record.EVENTS, sample_dt=0.01))
    sol = simulate_async(sc, settings)
    cl = build_closed_loop(sc)
    ref = verify(sol, cl, window_s=0.1)
    got = verify(sol, ScenarioLoop(sc), window_s=0.1)
    assert [c.status for c in got.checks] == [c.status for c in ref.checks]
    assert got.table2 == ref.table2
    for name in ("xt_max", "xt_rms", "e_max", "min_interval", "low", "gap_max", "c_hat_max", "events"):
        np.testing.assert_allclose(getattr(got.windows, name), getattr(ref.windows, name), rtol=1e-12)
    from etdac.integrators.hybrid import simulate
    dense = simulate(build_closed_loop(paper_scenario().with_t_final(0.02)).system)
    with pytest.raises(ValueError, match="ClosedLoop"):     # V at the nodes needs the model
        StreamVerifier(ScenarioLoop(sc)).feed(dense)

    def no_model(*a, **k):
        raise AssertionError("the global closed loop was built")
    monkeypatch.setattr(closed_loop_module, "build_closed_loop", no_model)
    monkeypatch.setattr("etdac.run.build_closed_loop", no_model)
    run, rep = streaming.simulate_verified(sc, settings, None)
    assert run.closed_loop is None and rep.windows.size > 0
    assert "not run" in rep.get("proof.eq21").reason and "not run" not in rep.get("thm2.uniform_over_time").reason


@needs_native
def test_generated_kernel_equals_casadi_virtual_machine():
    """The generated C and CasADi's VM evaluate the same links; the C fold and summarise() pick the same
    worst point, margin, allowance and violation count for every link (violations included)."""
    from etdac.verification.constants import proof_constants
    from etdac.verification.kernel import CheckKernel
    from etdac.verification.result import Tolerance
    sc = paper_scenario().with_t_final(10.0)
    cl = build_closed_loop(sc)
    consts = proof_constants(sc, cl.components)
    compiled, vm = CheckKernel(cl, True), CheckKernel(cl, False)
    rng = np.random.default_rng(1)
    tol = Tolerance(rtol=1e-9, atol=1e-12)
    for phase in range(len(cl.components)):
        n = 200
        X = np.tile(cl.system.x0, (n, 1)) * (1 + 0.3 * rng.standard_normal((n, cl.layout.size)))
        X[::7, cl.layout.f] *= -1.0                      # f_i < 0 and asymmetric gains: violations
        t, j = np.sort(rng.uniform(0, 10, n)), np.arange(n)
        th = np.linspace(2.0, 3.0, len(cl.components[phase]))
        const = [dataclasses.replace(c, theta1=a, theta2=2 * a) for c, a in zip(consts[phase], th)]
        for which in (0, 1):
            accs = []
            for kern in (compiled, vm):
                flows, jumps = kern.accumulators()
                acc = flows[phase] if which == 0 else jumps
                ex = kern.evaluate(phase, which, t, X, j, 1e-6, cl.p_value, const, tol, acc)
                accs.append((acc, ex))
            (a, ex_a), (b, ex_b) = accs
            for name in ex_a:
                np.testing.assert_allclose(ex_a[name], ex_b[name], rtol=1e-12, atol=1e-12 * (1 + np.abs(ex_b[name]).max()))
            bad = 0
            for k in range(len(a.specs)):
                x, y = a.column(k), b.column(k)
                assert (x.violations, x.points, x.where) == (y.violations, y.points, y.where), a.specs[k].label
                assert x.margin == pytest.approx(y.margin, rel=1e-9, abs=1e-9)
                bad += x.violations
            assert bad > 0


def test_window_events_and_minimum_intervals_fed_in_chunks():
    """Per window and agent: broadcasts counted, and the shortest interval ending in the window (from the
    agent's previous broadcast, or t0), whatever the chunks the events come in."""
    from etdac.verification.windows import WindowAccumulator
    cl = build_closed_loop(paper_scenario().with_t_final(1.0))
    rng = np.random.default_rng(3)
    times = np.sort(rng.uniform(0.0, 1.0, 400))
    agents = rng.integers(0, 8, times.size)
    acc = WindowAccumulator(cl, 0.1, 0.0)
    for part in np.array_split(np.arange(times.size), 7):
        acc.add_events(agents[part], times[part])
    ws = acc.finish(1.0, cl.layout.pairs)
    for i in range(8):
        t_i = times[agents == i]
        tau = np.diff(np.r_[0.0, t_i])
        k = np.floor(t_i / 0.1).astype(int)
        for w in range(10):
            assert ws.events[w, i] == np.sum(k == w)
            want = tau[k == w].min() if np.any(k == w) else np.nan
            np.testing.assert_equal(ws.min_interval[w, i], want)


def test_the_heap_is_trimmed_only_after_the_resident_size_grew_by_the_margin(monkeypatch):
    """HeapTrimmer trims at its first segment, then only when the resident size exceeds its level after
    the last trim by the margin; without a resident size to read (no /proc) it trims every segment."""
    import etdac.streaming as streaming
    sizes, trims = iter([100, 90, 95, 106, 80, 89, 91, 70]), []
    monkeypatch.setattr(streaming, "_resident_bytes", lambda: next(sizes))
    monkeypatch.setattr(streaming, "release_freed_memory", lambda: trims.append(True))
    trim = streaming.HeapTrimmer(margin=10)
    # 100: trim, 90 after (limit 100); 95 kept; 106: trim, 80 after (limit 90); 89 kept; 91: trim
    for expected in (1, 1, 2, 2, 3):
        trim()
        assert len(trims) == expected
    monkeypatch.setattr(streaming, "_resident_bytes", lambda: None)
    for expected in (4, 5):
        trim()
        assert len(trims) == expected
