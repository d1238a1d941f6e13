"""HybridSolution.save / load (untrusted input on the way back) and the one replay path."""

from __future__ import annotations

import dataclasses
import io
import json

import numpy as np
import pytest

from etdac.integrators.hybrid import Backend, Record, SolverSettings, simulate
from etdac.integrators.settings import Recording
from etdac.integrators.replay import ReplayMismatch, replay, same_events
from etdac.integrators.solution import SOLUTION_JSON, SOLUTION_NPZ, HybridSolution, SolutionFileError
from etdac.model.closed_loop import build_closed_loop
from etdac.model.scenario import paper_scenario

T = 0.03


@pytest.fixture(scope="module")
def run():
    sc = paper_scenario().with_t_final(T)
    cl = build_closed_loop(sc)
    settings = SolverSettings(backend=Backend.PYTHON, recording=Recording(sample_dt=0.01))
    return sc, cl, settings, simulate(cl.system, settings)


def test_save_then_load_gives_the_same_solution(run, tmp_path):
    *_, sol = run
    sol.save(tmp_path)
    back = HybridSolution.load(tmp_path)
    for k in ("t0", "h", "y0", "G", "j", "phase", "mode", "x_start", "x_end", "p", "samples_t", "samples_x"):
        assert np.array_equal(getattr(back, k), getattr(sol, k)), k
    assert same_events(back.jumps, sol.jumps)
    assert all(np.array_equal(a.where, b.where) and np.array_equal(a.values, b.values)
               for a, b in zip(back.jumps, sol.jumps))
    assert sum(r.where.size for r in sol.jumps) == 2 * sum(len(r.guards) for r in sol.jumps)  # x_hat_i, f_i
    assert back.termination is sol.termination and back.stats == sol.stats and back.p_names == sol.p_names
    t = 0.5 * T
    assert np.array_equal(back.evaluate(t), sol.evaluate(t))


def test_an_event_log_round_trips(run, tmp_path):
    sc, cl, settings, _ = run
    log = simulate(cl.system, settings.with_recording(Record.EVENTS))
    log.save(tmp_path)
    back = HybridSolution.load(tmp_path)
    assert back.n_steps == 0 and same_events(back.jumps, log.jumps) and not back.has_dense


def _rewrite(tmp_path, change):
    """Apply ``change(meta, arrays)`` and rewrite both files consistently (matching digest)."""
    import hashlib
    meta = json.loads((tmp_path / SOLUTION_JSON).read_text())
    with np.load(tmp_path / SOLUTION_NPZ) as z:
        arrays = {k: z[k] for k in z.files}
    change(meta, arrays)
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    (tmp_path / SOLUTION_NPZ).write_bytes(buf.getvalue())
    meta["npz_sha256"] = hashlib.sha256(buf.getvalue()).hexdigest()
    (tmp_path / SOLUTION_JSON).write_text(json.dumps(meta))


def _set(key, value):
    def change(meta, arrays):
        arrays[key] = value(arrays[key])
    return change


TAMPERED = [
    ("version", lambda m, a: m.update(version=99), "schema version"),
    ("counts", lambda m, a: m["counts"].update(steps=m["counts"]["steps"] + 1), "array t0"),
    ("termination", lambda m, a: m.update(termination="DONE"), "termination"),
    ("t_end", lambda m, a: m.update(t_end="soon"), "t_end"),
    ("stats", lambda m, a: m["stats"].update(steps=-1), "stats"),
    ("nan", _set("t0", lambda v: np.where(np.arange(v.size) == 1, np.nan, v)), "non-finite"),
    ("mode", _set("mode", lambda v: v * 2), "modes"),
    ("dtype", _set("j", lambda v: v.astype(np.float64)), "array j"),
    ("offsets", _set("jump_offsets", lambda v: v[::-1].copy()), "offsets"),
    ("guard", _set("jump_guards", lambda v: v + 100), "guard indices"),
    ("extra", lambda m, a: a.update(evil=np.zeros(1)), "holds arrays"),
    # schema 2 kept both whole states of every jump; schema 3 keeps what each changed: refused in one line
    ("version 2", lambda m, a: m.update(version=2), "schema version 2; this etdac reads version 3"),
    ("changed entry", _set("jump_where", lambda v: v + 10 ** 6), "state indices"),
    ("value offsets", _set("jump_value_offsets", lambda v: v[::-1].copy()), "value offsets"),
    ("changed value", _set("jump_values", lambda v: np.where(np.arange(v.size) == 0, np.inf, v)), "non-finite"),
]


@pytest.mark.parametrize(("name", "change", "problem"), TAMPERED, ids=[t[0] for t in TAMPERED])
def test_a_tampered_solution_is_refused_with_one_clear_error(run, tmp_path, name, change, problem):
    run[-1].save(tmp_path)
    _rewrite(tmp_path, change)
    with pytest.raises(SolutionFileError, match=problem):
        HybridSolution.load(tmp_path)


def test_a_corrupt_or_missing_file_is_refused(run, tmp_path):
    run[-1].save(tmp_path)
    data = bytearray((tmp_path / SOLUTION_NPZ).read_bytes())
    data[len(data) // 2] ^= 0xFF
    (tmp_path / SOLUTION_NPZ).write_bytes(bytes(data))
    with pytest.raises(SolutionFileError, match="SHA-256"):
        HybridSolution.load(tmp_path)
    (tmp_path / SOLUTION_JSON).write_text("{not json")
    with pytest.raises(SolutionFileError, match="JSON"):
        HybridSolution.load(tmp_path)
    with pytest.raises(SolutionFileError, match="missing"):
        HybridSolution.load(tmp_path / "nowhere")


@pytest.mark.parametrize("backend", [Backend.PYTHON, Backend.NATIVE])
def test_replay_reproduces_an_event_log_bit_for_bit(run, backend):
    sc, cl, settings, _ = run
    settings = dataclasses.replace(settings, backend=backend).with_recording(Record.EVENTS)
    log = simulate(cl.system, settings)
    dense = replay(sc, settings, p=cl.system.p_value, expected=log.jumps)
    assert dense.has_dense and dense.n_steps > 0 and same_events(dense.jumps, log.jumps)
    other = dataclasses.replace(sc, z0=(sc.z0[0] + 1e-9,) + sc.z0[1:])
    with pytest.raises(ReplayMismatch, match="does not reproduce"):
        replay(other, settings, expected=log.jumps)
    with pytest.raises(ReplayMismatch, match="parameter vector"):
        replay(sc, settings, p=cl.system.p_value + 1e-12)
