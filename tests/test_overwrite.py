"""Replacing a run folder's results (issue 19, items 10 and 11).

* ``simulate`` or ``paper`` into a folder that holds a complete run is refused
  without ``--force``, in one line and before anything is simulated;
* with ``--force`` the new run removes everything etdac derived from the old
  one (verification, report, its figures, the long-horizon run), so a later
  ``paper`` works;
* temporary files a killed etdac left are removed by the next run, and only those.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from cli_checks import one_line

T_RUN = 0.05


_one_line = one_line


def _tree(folder: Path) -> dict:
    """Every file below ``folder`` (relative name -> bytes)."""
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture
def small_windows(monkeypatch):
    """The long-horizon run of ``paper`` verified in 0.25 s windows, so a 1.5 s long run has its section."""
    from etdac import streaming
    from etdac.verification import VerifySettings
    real = streaming.simulate_verified

    def verified(scenario, settings, verify_settings=None, **kw):
        return real(scenario, settings, VerifySettings(window_s=0.25, transient_s=0.0), **kw)
    monkeypatch.setattr(streaming, "simulate_verified", verified)


def _paper(out: Path, *extra: str) -> int:
    from etdac.cli import main
    return main(["paper", "--out", str(out), "--t-final", str(T_RUN), "--long-horizon", "1.5", "--tex-only",
                 "--quiet", *extra])


@pytest.mark.slow
def test_simulate_into_a_paper_run_needs_force_and_then_removes_all_it_derived(tmp_path, capsys, deadline,
                                                                                small_windows):
    # before: simulate --out out/paper replaced the 20 s run silently (exit 0), deleted report.pdf and
    # verification.json, left long_horizon/ and report-figures/, and paper then failed after 74 s
    from etdac.cli import main
    from etdac.model.runfolder import MANIFEST, RUN_FILES
    out = tmp_path / "paper"
    assert _paper(out) == 0
    tex = (out / "report.tex").read_text()
    assert r"\section{Long horizon}" in tex and (out / "report-figures" / "long_horizon.pdf").is_file()
    before = _tree(out)
    capsys.readouterr()
    for argv in (["simulate", "--t-final", "1000"], ["paper", "--t-final", "1000", "--tex-only"]):
        with deadline(30):   # 1000 s would take many minutes: the refusal comes first
            assert main([*argv, "--out", str(out), "--quiet"]) == 2
        line = _one_line(capsys.readouterr().err)
        assert "--force" in line and "complete run" in line and str(out) in line
        assert _tree(out) == before
    assert main(["simulate", "--out", str(out), "--t-final", "0.04", "--quiet", "--force"]) == 0
    left = sorted(p.name for p in out.iterdir())
    assert left == sorted({*RUN_FILES, MANIFEST, "solution.npz", "solution.json"}), left
    capsys.readouterr()
    assert _paper(out, "--force") == 0   # before: "'out/paper/report-figures' was not written by this report builder"
    assert r"\section{Long horizon}" in (out / "report.tex").read_text()


def test_paper_refuses_a_foreign_report_folder_before_simulating(tmp_path, capsys, deadline):
    # a report-figures/ the builder did not write is refused at once, not after the simulation
    from etdac.cli import main
    out = tmp_path / "paper"
    (out / "report-figures").mkdir(parents=True)
    (out / "report-figures" / "mine.png").write_bytes(b"png")
    with deadline(30):
        assert main(["paper", "--out", str(out), "--t-final", "1000", "--tex-only", "--quiet"]) == 2
    assert "report-figures" in _one_line(capsys.readouterr().err)
    assert sorted(p.name for p in out.iterdir()) == ["report-figures"]


def test_a_failed_claim_leaves_no_folder(tmp_path, capsys):
    # the folder created for the run (and its lock file) goes again when the command fails before writing
    from etdac.cli import main
    out = tmp_path / "a" / "b"
    assert main(["simulate", "--out", str(out), "--t-final", "0.05", "--record", "events", "--solution", "always",
                 "--quiet"]) == 2
    _one_line(capsys.readouterr().err)
    assert not (tmp_path / "a").exists()


# --------------------------------------------------------------------------
# item 10: temporary files of a killed write
# --------------------------------------------------------------------------
_PAUSE_IN_EVENTS = """
import sys, time
from pathlib import Path
import etdac.run as run
real = run._events_csv
def slow(*a, **k):
    it = real(*a, **k)
    yield next(it)
    Path(sys.argv[2]).touch()   # the temporary events.csv exists, half written
    time.sleep(300)
    yield from it
run._events_csv = slow
from etdac.cli import main
sys.exit(main(["simulate", "--out", sys.argv[1], "--t-final", "0.05", "--quiet"]))
"""


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGHUP])
def test_temporary_files_of_a_killed_write_are_removed_by_the_next_run(tmp_path, capsys, sig):
    # before: SIGHUP or SIGKILL in the write stage left .events.csv.*.tmp (up to the solution's size) for good
    from etdac.cli import main
    out, paused = tmp_path / "run", tmp_path / "paused"
    proc = subprocess.Popen([sys.executable, "-c", _PAUSE_IN_EVENTS, str(out), str(paused)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        t0 = time.monotonic()
        while not paused.exists() and proc.poll() is None and time.monotonic() - t0 < 120:
            time.sleep(0.05)
        assert paused.exists(), "the writer never reached the write stage"
    finally:
        proc.send_signal(sig)
        proc.wait(timeout=60)
    stale = [p.name for p in out.glob(".events.csv.*.tmp")]
    assert len(stale) == 1
    victim = tmp_path / "victim"
    victim.write_text("mine")
    others = {".trajectory.npz.mine.tmp": "a user's file", ".notes.txt.abcdefgh.tmp": "not our name"}
    for name, text in others.items():
        (out / name).write_text(text)
    os.symlink("../victim", out / ".summary.json.zzzzzzzz.tmp")   # our pattern, but a link: not ours
    assert main(["simulate", "--out", str(out), "--t-final", "0.05", "--quiet"]) == 0   # no run there: no --force
    assert not any((out / n).exists() for n in stale)
    assert {n: (out / n).read_text() for n in others} == others
    assert (out / ".summary.json.zzzzzzzz.tmp").is_symlink() and victim.read_text() == "mine"
    assert not (out / ".etdac.lock").exists()   # the killed writer's lock file was taken over and removed


def test_a_folder_at_a_file_name_is_refused_before_simulating(tmp_path, capsys, deadline):
    # the rename onto summary.json/ would fail only after the simulation, as an internal error
    from etdac.cli import main
    out = tmp_path / "run"
    (out / "summary.json").mkdir(parents=True)
    with deadline(30):
        assert main(["simulate", "--out", str(out), "--t-final", "1000", "--quiet"]) == 2
    assert "summary.json" in _one_line(capsys.readouterr().err)
