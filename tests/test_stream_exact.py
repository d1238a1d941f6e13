"""Streaming verification observes the run ``simulate`` makes: segments cut the output, never the steps.

``simulate --record events --verify`` hands the compiled loop's dense output
out in 1 s segments while it runs; ``simulate --record events`` and
``simulate`` run the same loop in one piece.  The three must take the same
steps and locate the same events bit for bit, and the streaming verifier's
report must equal the one ``verify`` makes of the stored dense run: the same
statuses, the same worst points, the same worst margins (the integrated bound
(27) sums its integral in another order, so to round-off).
"""

from __future__ import annotations

import threading

import numpy as np
import pytest

from etdac.integrators.hybrid import resolve_backend
from etdac.integrators.replay import same_events
from etdac.integrators.segments import simulate_segments
from etdac.integrators.settings import Backend, Record, Recording, SolverSettings
from etdac.model.closed_loop import build_closed_loop
from etdac.model.scenario import paper_scenario
from etdac.run import run_scenario
from etdac.streaming import simulate_verified
from etdac.verification import Status, verify

pytestmark = pytest.mark.skipif(resolve_backend(Backend.AUTO) is not Backend.NATIVE, reason="needs a C compiler")

EVENTS = SolverSettings(recording=Recording(Record.EVENTS, sample_dt=0.01))


def _compare(T: float) -> dict:
    sc = paper_scenario().with_t_final(T)
    events = run_scenario(sc, EVENTS).solution                      # simulate --record events
    streamed_run, streamed = simulate_verified(sc, EVENTS)          # simulate --record events --verify
    dense = run_scenario(sc, SolverSettings())                      # simulate (dense)
    stored = verify(dense.solution, dense.closed_loop)              # verify DIR of the dense run
    s = streamed_run.solution
    assert s.termination.success and s.t_end == events.t_end == dense.solution.t_end == T
    # the same run: events, grid samples and end state bit for bit
    assert same_events(s.jumps, events.jumps) and same_events(s.jumps, dense.solution.jumps)
    assert np.array_equal(s.samples_t, events.samples_t) and np.array_equal(s.samples_x, events.samples_x)
    assert np.array_equal(s.x_end, dense.solution.x_end)
    assert s.stats.steps == dense.solution.stats.steps == events.stats.steps
    assert s.stats.rejected_steps == dense.solution.stats.rejected_steps
    # the same verdicts, worst points and margins
    assert streamed.ids == stored.ids
    margins = {}
    for a, b in zip(streamed.checks, stored.checks):
        assert a.status is b.status, a.id
        assert a.points == b.points, a.id
        if a.margin is None:
            assert b.margin is None, a.id
            continue
        assert a.margin == pytest.approx(b.margin, rel=1e-9, abs=1e-300), a.id
        if a.id != "thm1.integrated_bound":   # pointwise: the same node evaluations, so the same numbers
            assert a.margin == b.margin and a.where == b.where, a.id
        margins[a.id] = (a.margin, b.margin)
    assert streamed.table2 == stored.table2
    for name in ("xt_max", "e_max", "min_interval", "low", "gap_max", "events"):
        np.testing.assert_allclose(getattr(streamed.windows, name), getattr(stored.windows, name), rtol=1e-12)
    assert streamed.run.steps == stored.run.steps and streamed.run.jumps == stored.run.jumps
    assert streamed.run.pieces == int(np.ceil(T))   # 1 s segments
    return {"streamed": streamed, "stored": stored, "margins": margins}


def test_streaming_and_dense_verification_agree_on_5_s():
    out = _compare(5.0)
    rep = out["streamed"]
    # on 5 s the flow inequality holds with margin and V jumps up at events (the paper's finding)
    assert rep.get("thm1.flow_inequality").status is Status.PASS
    assert rep.get("thm1.jump_nonincrease").status is Status.FAIL
    assert len(out["margins"]) >= 10


@pytest.mark.parametrize("T", [20.0, pytest.param(60.0, marks=pytest.mark.slow)])   # 11 s / 44 s at load 14
def test_streaming_and_dense_verification_agree_on_the_long_paper_runs(T):
    out = _compare(T)
    assert out["streamed"].get("thm1.flow_inequality").status is Status.PASS


def test_segments_are_the_one_piece_run_for_any_length_and_closing_stops_the_loop():
    cl = build_closed_loop(paper_scenario().with_t_final(1.5))
    from etdac.integrators.hybrid import simulate
    whole = simulate(cl.system)
    for length in (0.37, 1e-3):
        pieces = list(simulate_segments(cl.system, SolverSettings(), length))
        assert len(pieces) > 1.5 / length * 0.5
        assert np.array_equal(np.concatenate([p.t0 for p in pieces]), whole.t0)
        assert np.array_equal(np.concatenate([p.G for p in pieces]), whole.G)
        assert same_events(tuple(r for p in pieces for r in p.jumps), whole.jumps)
        assert [r.j for p in pieces for r in p.jumps] == [r.j for r in whole.jumps]
        assert sum(p.stats.steps for p in pieces) == whole.stats.steps
    before = threading.active_count()
    gen = simulate_segments(cl.system, SolverSettings(), 0.1)
    first = next(gen)
    gen.close()                          # the consumer stops early: the loop's thread ends, nothing is left
    assert first.t_end >= 0.1 and threading.active_count() == before

    def boom(t):
        raise RuntimeError("progress failed")
    with pytest.raises(RuntimeError, match="progress failed"):   # an error in the loop's thread reaches the consumer
        list(simulate_segments(cl.system, SolverSettings(recording=Recording(progress_every=10)), 0.5, progress=boom))
    assert threading.active_count() == before


@pytest.mark.parametrize("rtol", [1e-9, 0.0])   # the default, and none: identities then fail at round-off
def test_the_kernel_in_two_threads_folds_as_one_pass(monkeypatch, rtol):
    """The verification kernel splits large evaluations into two threads and merges their accumulator rows:
    every check's status, worst point, margin and violation count equals the one-thread fold's, including the
    violating links (with rtol = 0 the identities and invariants fail at round-off, many points each)."""
    from etdac.integrators.hybrid import simulate
    from etdac.verification import kernel
    from etdac.verification.result import Tolerance
    cl = build_closed_loop(paper_scenario().with_t_final(0.6))
    sol = simulate(cl.system)
    monkeypatch.setattr(kernel, "_CORES", 2)
    reports = []
    for split in (10 ** 12, 257):
        monkeypatch.setattr(kernel, "SPLIT_POINTS", split)
        reports.append(verify(sol, cl, tolerance=Tolerance(rtol=rtol), chunk_steps=600))
    one, two = ([c.to_dict() for c in r.checks] for r in reports)
    assert one == two
    if rtol == 0.0:
        failed = [c for c in reports[0].checks if c.status is Status.FAIL and c.points > 0]
        assert len(failed) >= 3


@pytest.mark.parametrize("rtol", [1e-9, 0.0])
def test_preparing_the_next_piece_in_a_worker_thread_changes_nothing(monkeypatch, rtol):
    """feed_pieces evaluates the kernel over piece k + 1 in a worker thread (fresh accumulator rows) while
    piece k is reduced, and merges the rows in feeding order: every check (status, worst point, margin,
    violation count), Table 2 and the windows equal the inline fold's, bit for bit, with and without
    violating links (rtol = 0), with the kernel also split in two threads and on a run with a topology switch."""
    from etdac.integrators.hybrid import simulate
    from etdac.integrators.segments import chunks
    from etdac.verification import VerifySettings, kernel
    from etdac.verification.result import Tolerance
    from etdac.verification.stream import StreamVerifier, feed_pieces
    sc = paper_scenario()
    switch = float(sc.phases[-1].start)
    cl = build_closed_loop(sc.with_t_final(switch + 0.3))   # both phases, so both phases' accumulators merge
    sol = simulate(cl.system, SolverSettings(recording=Recording(Record.DENSE)))
    monkeypatch.setattr(kernel, "_CORES", 2)
    monkeypatch.setattr(kernel, "SPLIT_POINTS", 257)
    settings = VerifySettings(tolerance=Tolerance(rtol=rtol), window_s=0.5)
    reports = []
    for ahead in (False, True):
        v = StreamVerifier(cl, settings)
        seen = []
        feed_pieces(v, chunks(sol, 900), seen.append, ahead=ahead)
        assert [p.t_end for p in seen] == [p.t_end for p in chunks(sol, 900)]   # on_piece: every piece, in order
        reports.append(v.report())
    inline, ahead = reports
    assert inline.run.pieces > 3
    assert [c.to_dict() for c in inline.checks] == [c.to_dict() for c in ahead.checks]
    assert inline.table2 == ahead.table2
    for name in ("xt_max", "xt_rms", "e_max", "min_interval", "low", "gap_max", "c_hat_max", "events"):
        np.testing.assert_array_equal(getattr(inline.windows, name), getattr(ahead.windows, name))
    if rtol == 0.0:
        assert sum(c.status is Status.FAIL and c.points > 0 for c in inline.checks) >= 3


def _jump_states_by_definition(sol):
    """Both sides of every jump, one jump at a time, as the definition in integrators/jumpstates.py reads."""
    xb, xa = [], []
    for k, r in enumerate(sol.jumps):
        steps = np.flatnonzero(sol.j == r.j - 1)
        if steps.size:   # the dense output at the end of the last step of index j - 1
            s = int(steps[-1])
            before = sol.y0[s] + sol.G[s].sum(axis=1)
        else:            # no step since the previous jump (or since the start)
            before = xa[-1] if k else sol.x_start
        after = before.copy()
        after[r.where] = r.values
        xb.append(before)
        xa.append(after)
    return np.array(xb), np.array(xa)


def test_the_jump_states_are_those_of_the_definition_also_without_a_step_between_jumps():
    """jump_states scatters every jump's changes at once, then walks the jumps with no step before them
    (simultaneous jumps, a chunk that starts with a jump) in order: on chunks of 300 steps, many of which
    start with such jumps, both sides of every jump equal the one-jump-at-a-time definition bit for bit."""
    from etdac.integrators.hybrid import simulate
    from etdac.integrators.jumpstates import jump_states
    from etdac.integrators.segments import chunks
    sol = simulate(build_closed_loop(paper_scenario().with_t_final(3.0)).system)
    without_step = 0
    for piece in [sol, *chunks(sol, 300)]:
        xb, xa = jump_states(piece)
        rb, ra = _jump_states_by_definition(piece)
        assert np.array_equal(xb, rb) and np.array_equal(xa, ra)
        without_step += sum(not np.any(piece.j == r.j - 1) for r in piece.jumps)
    assert without_step >= 3


def test_the_phase_of_many_times_at_once_is_phase_at_of_each():
    """The jumps' phases come from one sorted search (verification.context.phases_at): the layout's rule,
    right-continuous at every switch, also exactly at it, just before it and before the first start."""
    from etdac.verification.context import phases_at
    lay = paper_scenario().layout
    starts = np.asarray(lay.phase_starts, dtype=float)
    t = np.concatenate([starts, np.nextafter(starts, -np.inf), np.nextafter(starts, np.inf), [-1.0, 1e9],
                        np.linspace(-1.0, float(starts[-1]) + 5.0, 997)])
    assert len(starts) >= 2 and np.array_equal(phases_at(lay, t), [lay.phase_at(v) for v in t])


@pytest.mark.parametrize("sig, rc", [("SIGINT", 130), ("SIGTERM", 143)])
def test_a_signal_stops_simulate_verify_with_the_loop_in_its_thread(tmp_path, sig, rc):
    """The signal reaches the verifying main thread; the loop's thread, polling its stop flag without the
    interpreter lock, ends within POLL_EVERY passes, and the process exits with the signal's code."""
    import signal
    import subprocess
    import sys
    import time
    from pathlib import Path
    out = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "etdac.cli", "simulate", "--t-final", "1000", "--record", "events",
                             "--verify", "--out", str(out), "--quiet"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    maps = Path(f"/proc/{proc.pid}/maps")
    t0 = time.monotonic()
    while proc.poll() is None and "etdac_checks" not in maps.read_text() and time.monotonic() - t0 < 120:
        time.sleep(0.05)   # until the check kernel is loaded: segments are being verified
    time.sleep(0.5)
    sent = time.monotonic()
    proc.send_signal(getattr(signal, sig))
    _, err = proc.communicate(timeout=60)
    waited = time.monotonic() - sent
    assert proc.returncode == rc, err
    assert waited < 15.0, waited   # the run needs many minutes; a lost signal or a hung thread fails
    assert not out.exists() or not list(out.rglob("*.tmp"))


def _same(a, b) -> bool:
    a, b = np.asarray(a), np.asarray(b)
    return a.dtype == b.dtype and a.shape == b.shape and np.array_equal(a, b)


def test_a_segments_jumps_as_arrays_read_as_its_records():
    """A streamed segment carries its jumps as arrays (EventLog, hybrid index continued from the run's).
    Its records are the one-piece run's, bit for bit, and every reader of a segment -- the event log
    simulate --verify keeps, the firings of Table 2, the states on both sides of every jump, V at the
    jumps -- gets from the arrays exactly what it gets from the same jumps as records.  On 8 s of the
    paper scenario (both phases: the link failure at 6 s) with a 2 ms simultaneity window, so that
    hundreds of jumps fire several agents at once."""
    import dataclasses
    from etdac.integrators.hybrid import simulate
    from etdac.integrators.jumpstates import jump_states
    from etdac.integrators.solution import EventLog
    from etdac.streaming import _Collector
    from etdac.verification.context import JumpRows, VerifySettings, build_context
    from etdac.verification.theorem2 import firings
    base = SolverSettings()
    s = dataclasses.replace(base, events=dataclasses.replace(base.events, simultaneity=2e-3))
    cl = build_closed_loop(paper_scenario().with_t_final(8.0))
    whole = simulate(cl.system, s)
    pieces = list(simulate_segments(cl.system, s, 0.5))
    assert all(isinstance(p.jumps, EventLog) for p in pieces)
    records = [r for p in pieces for r in p.jumps]
    assert len(records) == len(whole.jumps) > 1000
    for a, b in zip(records, whole.jumps):
        assert (a.t, a.j, a.guards, a.bracket) == (b.t, b.j, b.guards, b.bracket)
        assert _same(a.where, b.where) and _same(a.values, b.values)
    kept, kept_records, several, phases = _Collector(), _Collector(), 0, set()
    for p in pieces:
        as_records = dataclasses.replace(p, jumps=tuple(p.jumps))
        assert all(_same(x, y) for x, y in zip(firings(p), firings(as_records)))
        assert all(_same(x, y) for x, y in zip(jump_states(p), jump_states(as_records)))
        rows, rows_records = (build_context(q, cl, VerifySettings()).jumps for q in (p, as_records))
        assert all(_same(getattr(rows, f.name), getattr(rows_records, f.name)) for f in dataclasses.fields(JumpRows))
        kept(p)
        kept_records(as_records)
        several += int((np.diff(p.jumps.offsets) > 1).sum())
        phases |= set(p.phase.tolist())
    log, log_records = (k.solution(cl.system, s, cl.system.x0).jumps for k in (kept, kept_records))
    assert all(_same(getattr(log, f), getattr(log_records, f)) for f in ("t", "bracket", "offsets", "guards"))
    assert several > 100 and phases == {0, 1}
