"""``etdac verify DIR``: the saved dense solution when the run kept one, else the one replay path, bit for bit."""

from __future__ import annotations

import dataclasses
import json
import shutil

import numpy as np
import pytest

from etdac.integrators.replay import firings, replay_pieces
from etdac.integrators.settings import Backend, Record, Recording, SolverSettings
from etdac.integrators.solution import SOLUTION_JSON, SOLUTION_NPZ, HybridSolution
from etdac.model.runfolder import finish_run, has_run_file
from etdac.model.scenario import paper_scenario
from etdac.run import SolutionPolicy, run_scenario, write_outputs
from etdac.verify_run import Source, read_run, verify_folder

T = 0.25
DENSE_ARRAYS = ("t0", "h", "y0", "G", "j", "phase", "mode", "x_start", "x_end", "samples_t", "samples_x")


def _checks(report) -> list:
    return [c.to_dict() for c in report.checks]


@pytest.fixture(scope="module", params=[Backend.NATIVE, Backend.PYTHON], ids=["native", "python"])
def saved(request, tmp_path_factory):
    """A short paper run written with its dense solution."""
    folder = tmp_path_factory.mktemp("saved") / "run"
    run = run_scenario(paper_scenario().with_t_final(T), SolverSettings(backend=request.param))
    write_outputs(run, folder, 1.0, solution=SolutionPolicy.ALWAYS)
    return folder, run


def test_the_replayed_dense_solution_is_the_saved_one_bit_for_bit(saved):
    folder, _ = saved
    stored = HybridSolution.load(folder)
    rec = read_run(folder)
    (again,) = replay_pieces(rec.scenario, rec.settings, p=rec.p, expected=(rec.agents, rec.times))
    for k in DENSE_ARRAYS:
        assert np.array_equal(getattr(again, k), getattr(stored, k)), k
    assert again.n_steps == stored.n_steps > 100 and len(again.jumps) == len(stored.jumps) > 20
    for a, b in zip(again.jumps, stored.jumps):   # every jump: time, guards, bracket and what it changed
        assert (a.t, a.j, a.guards, a.bracket) == (b.t, b.j, b.guards, b.bracket)
        assert np.array_equal(a.where, b.where) and np.array_equal(a.values, b.values)
    # and both are the run that was written (events.csv)
    fa, ft = firings(stored.jumps)
    assert np.array_equal(fa, rec.agents) and np.array_equal(ft, rec.times)


def test_verify_loads_the_saved_solution_and_replay_gives_the_same_report(saved, tmp_path):
    folder, run = saved
    from_saved, source = verify_folder(folder)
    assert source is Source.SAVED and from_saved.run.source == "saved"
    bare = tmp_path / "bare"
    write_outputs(run, bare, 1.0, solution=SolutionPolicy.NEVER)
    assert not (bare / SOLUTION_NPZ).exists()
    from_replay, source = verify_folder(bare)
    assert source is Source.REPLAY
    assert _checks(from_replay) == _checks(from_saved)       # the replay is the run: the same margins, exactly
    assert from_replay.table2 == from_saved.table2


def test_a_new_run_without_a_solution_removes_the_old_ones(saved, tmp_path):
    folder, run = saved
    copy = tmp_path / "run"
    shutil.copytree(folder, copy)
    write_outputs(run, copy, 1.0, solution=SolutionPolicy.NEVER)
    assert not (copy / SOLUTION_NPZ).exists() and not (copy / SOLUTION_JSON).exists()


def test_auto_saves_below_the_size_bound_only(monkeypatch, tmp_path):
    import etdac.run as run_mod
    run = run_scenario(paper_scenario().with_t_final(0.05))
    from etdac.integrators.solution import solution_nbytes
    n = solution_nbytes(run.solution)
    monkeypatch.setattr(run_mod, "SOLUTION_AUTO_BYTES", n)
    write_outputs(run, tmp_path / "a", 1.0)
    assert has_run_file(tmp_path / "a", SOLUTION_NPZ) and (tmp_path / "a" / SOLUTION_NPZ).stat().st_size >= n
    monkeypatch.setattr(run_mod, "SOLUTION_AUTO_BYTES", n - 1)
    write_outputs(run, tmp_path / "b", 1.0)
    assert not (tmp_path / "b" / SOLUTION_NPZ).exists()
    write_outputs(run, tmp_path / "c", 1.0, solution=SolutionPolicy.ALWAYS)
    assert has_run_file(tmp_path / "c", SOLUTION_NPZ)


# --------------------------------------------------------------------------
# the saved solution is untrusted: it must be this run's
# --------------------------------------------------------------------------
def _one_line(err: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


def _copy(folder, dst):
    shutil.copytree(folder, dst)
    return dst


def test_a_solution_from_another_run_is_refused(saved, tmp_path, capsys):
    from etdac.cli import main
    folder, run = saved
    other = run_scenario(dataclasses.replace(run.scenario, z0=(run.scenario.z0[0] + 1e-6,) + run.scenario.z0[1:]),
                         run.settings)
    other_dir = tmp_path / "other"
    write_outputs(other, other_dir, 1.0, solution=SolutionPolicy.ALWAYS)
    mixed = _copy(folder, tmp_path / "mixed")
    for name in (SOLUTION_NPZ, SOLUTION_JSON):
        shutil.copyfile(other_dir / name, mixed / name)
    assert main(["verify", str(mixed)]) == 2                       # the manifest's hashes catch it
    assert "solution" in _one_line(capsys.readouterr().err)
    finish_run(mixed, ("summary.json", "events.csv", "trajectory.npz", SOLUTION_NPZ, SOLUTION_JSON))
    assert main(["verify", str(mixed)]) == 2                       # a manifest written over it: the contents do
    line = _one_line(capsys.readouterr().err)
    assert "solution.json" in line and "does not belong to this run" in line


@pytest.mark.parametrize("damage", ["truncated", "flipped byte"])
def test_a_damaged_solution_with_a_matching_manifest_is_bad_input(saved, tmp_path, capsys, damage):
    from etdac.cli import main
    folder, _ = saved
    bad = _copy(folder, tmp_path / "bad")
    data = bytearray((bad / SOLUTION_NPZ).read_bytes())
    if damage == "truncated":
        data = data[: len(data) // 3]
    else:
        data[len(data) // 2] ^= 0x01
    (bad / SOLUTION_NPZ).write_bytes(bytes(data))
    finish_run(bad, ("summary.json", "events.csv", "trajectory.npz", SOLUTION_NPZ, SOLUTION_JSON))
    assert main(["verify", str(bad)]) == 2
    assert "solution.npz" in _one_line(capsys.readouterr().err)
    assert not (bad / "verification.json").exists()


@pytest.mark.parametrize("what", ["phase", "degree"])
def test_a_consistent_solution_of_the_wrong_shape_is_bad_input(saved, tmp_path, capsys, what):
    """Arrays that agree with their own sidecar but not with the run (a phase index the scenario does not
    have, another interpolant degree) are refused in one line, not an IndexError in the checks."""
    from etdac.cli import main
    folder, run = saved
    bad = tmp_path / "bad"
    shutil.copytree(folder, bad)
    sol = HybridSolution.load(bad)
    if what == "phase":
        sol = dataclasses.replace(sol, phase=sol.phase + 5)
    else:
        sol = dataclasses.replace(sol, G=np.concatenate([sol.G, np.zeros(sol.G.shape[:2] + (1,))], axis=2))
    sol.save(bad)
    finish_run(bad, ("summary.json", "events.csv", "trajectory.npz", SOLUTION_NPZ, SOLUTION_JSON))
    assert main(["verify", str(bad)]) == 2
    line = _one_line(capsys.readouterr().err)
    assert "does not belong to this run" in line and ("phase" in line or "interpolant" in line)


def test_a_solution_the_manifest_does_not_list_is_not_used(saved, tmp_path, capsys):
    from etdac.cli import main
    folder, _ = saved
    loose = _copy(folder, tmp_path / "loose")
    finish_run(loose)   # the run files only: solution.npz was put there by someone else
    assert main(["verify", str(loose), "--require", "thm1.invariants"]) == 0
    assert "solution: replayed from summary.json (no saved" in capsys.readouterr().out


def test_a_huge_header_shape_is_refused_before_it_is_allocated(saved, tmp_path):
    """A member whose .npy header claims 2^40 elements (with a consistent digest) never reaches np.load's allocation."""
    import hashlib
    import io
    import zipfile
    from etdac.integrators.solution import SolutionFileError
    folder, _ = saved
    bad = _copy(folder, tmp_path / "huge")
    buf = io.BytesIO()
    with zipfile.ZipFile(bad / SOLUTION_NPZ) as src, zipfile.ZipFile(buf, "w") as dst:
        for info in src.infolist():
            data = src.read(info)
            if info.filename == "t0.npy":
                head = io.BytesIO()
                np.lib.format.write_array_header_1_0(head, {"descr": "<f8", "fortran_order": False,
                                                            "shape": (2 ** 40,)})
                data = head.getvalue() + data[len(head.getvalue()):]
            dst.writestr(info, data)
    (bad / SOLUTION_NPZ).write_bytes(buf.getvalue())
    meta = json.loads((bad / SOLUTION_JSON).read_text())
    meta["npz_sha256"] = hashlib.sha256(buf.getvalue()).hexdigest()
    (bad / SOLUTION_JSON).write_text(json.dumps(meta))
    with pytest.raises(SolutionFileError, match="array t0"):
        HybridSolution.load(bad)


# --------------------------------------------------------------------------
# event-log run folders: verified by replay through the streaming verifier
# --------------------------------------------------------------------------
def _cli(args):
    import subprocess
    import sys
    return subprocess.run([sys.executable, "-m", "etdac.cli", *args], capture_output=True, text=True, timeout=600)


def test_verify_of_an_events_only_folder_streams_the_replay_and_equals_simulate_verify(tmp_path):
    """simulate --record events --verify (1 s segments) and simulate --record events: the same events.csv bit for
    bit (a segment cuts the output, not the steps), and verify DIR of either folder gives the report --verify wrote."""
    folder = tmp_path / "ev"
    T_EV = "2.3"   # three segments
    proc = _cli(["simulate", "--out", str(folder), "--t-final", T_EV, "--record", "events", "--verify", "--quiet"])
    assert proc.returncode in (0, 3), proc.stderr
    written = json.loads((folder / "verification.json").read_text())
    assert "segment_s" not in json.loads((folder / "summary.json").read_text())
    assert not (folder / SOLUTION_NPZ).exists()
    whole = tmp_path / "whole"
    proc = _cli(["simulate", "--out", str(whole), "--t-final", T_EV, "--record", "events", "--quiet"])
    assert proc.returncode == 0, proc.stderr
    assert (whole / "events.csv").read_bytes() == (folder / "events.csv").read_bytes()
    written["run"].pop("source", None)
    for run in (folder, whole):
        proc = _cli(["verify", str(run), "--out", str(tmp_path / "again")])
        assert proc.returncode in (0, 3), proc.stderr
        assert "segment by segment as it runs" in proc.stdout
        again = json.loads((tmp_path / "again" / "verification.json").read_text())
        assert again["run"].pop("source") == "replay"
        assert again["checks"] == written["checks"] and again["windows"] == written["windows"]
        assert again["table2"] == written["table2"] and again["run"] == written["run"]
        assert all(c["status"] == "pass" for c in again["checks"] if c["id"].startswith(("proof.", "thm2.min")))


def test_any_segment_length_replays_the_run_and_old_segmented_folders_are_refused(tmp_path, capsys):
    """A run verified in 0.1 s segments replays bit for bit in 0.07 s segments and in one piece; a folder of the
    former segmented loop (summary.json segment_s) is refused in one line."""
    from etdac.cli import main
    from etdac.streaming import simulate_verified
    sc = paper_scenario().with_t_final(0.35)
    run, report = simulate_verified(sc, SolverSettings(recording=Recording(Record.EVENTS, sample_dt=0.01)), segment=0.1)
    write_outputs(run, tmp_path / "seg", 1.0, sample_dt=0.01)
    replayed, source = verify_folder(tmp_path / "seg")
    assert source is Source.REPLAY and [c.status for c in replayed.checks] == [c.status for c in report.checks]
    rec = read_run(tmp_path / "seg")
    pieces = list(replay_pieces(rec.scenario, rec.settings, p=rec.p, expected=(rec.agents, rec.times), segment=0.07))
    assert len(pieces) == 5 and sum(len(p.jumps) for p in pieces) == rec.agents.size > 50
    (whole,) = replay_pieces(rec.scenario, rec.settings, p=rec.p, expected=(rec.agents, rec.times))
    assert np.array_equal(np.concatenate([p.t0 for p in pieces]), whole.t0)
    old = tmp_path / "seg"
    summary = json.loads((old / "summary.json").read_text())
    (old / "summary.json").write_text(json.dumps({**summary, "segment_s": 1.0}))
    finish_run(old, ("summary.json", "events.csv", "trajectory.npz"))
    assert main(["verify", str(old)]) == 2
    line = _one_line(capsys.readouterr().err)
    assert "segment_s" in line and "simulate it again" in line


def test_a_one_piece_event_log_too_large_to_replay_is_refused(tmp_path, monkeypatch):
    """The Python loop replays in one piece: its dense output must fit the budget.  The compiled loop streams."""
    import etdac.verify_run as vr
    from etdac.model.errors import InputError
    for backend in (Backend.PYTHON, Backend.NATIVE):
        run = run_scenario(paper_scenario().with_t_final(0.05),
                           SolverSettings(backend=backend, recording=Recording(Record.EVENTS, sample_dt=0.01)))
        write_outputs(run, tmp_path / backend.value, 1.0, sample_dt=0.01)
    need = vr._dense_bytes_estimate(read_run(tmp_path / "python"))
    (again,) = replay_pieces(run.scenario, run.settings)       # the estimate is the dense output's size
    assert again.y0.nbytes + again.G.nbytes <= need <= 2 * (again.y0.nbytes + again.G.nbytes) + 2 ** 20
    monkeypatch.setattr(vr, "_dense_bytes_estimate", lambda rec: 2.0 * rec.settings.budgets.result_bytes)
    with pytest.raises(InputError, match="memory budget"):
        verify_folder(tmp_path / "python")
    report, source = verify_folder(tmp_path / "native")
    assert source is Source.REPLAY and report.run.complete


def test_an_async_run_folder_is_verified_from_its_scenario_without_the_closed_loop(tmp_path, monkeypatch):
    """verify DIR of an async run replays it and judges the event-log checks against the scenario: the global
    closed loop (seconds for large networks) is never built, and the checks that need it say not run."""
    settings = SolverSettings(backend=Backend.ASYNC, recording=Recording(Record.EVENTS, sample_dt=0.01))
    run = run_scenario(paper_scenario().with_t_final(T), settings)
    folder = tmp_path / "async"
    write_outputs(run, folder, 1.0, sample_dt=0.01)

    def no_model(*a, **k):
        raise AssertionError("the global closed loop was built")
    monkeypatch.setattr("etdac.model.closed_loop.build_closed_loop", no_model)
    monkeypatch.setattr("etdac.integrators.replay.build_closed_loop", no_model)
    report, source = verify_folder(folder)
    assert source is Source.REPLAY_ASYNC
    assert sum(row.total for row in report.table2) == int(report.windows.events.sum()) > 50
    assert "not run" in report.get("proof.eq21").reason
    assert "not run" not in report.get("thm2.uniform_over_time").reason
