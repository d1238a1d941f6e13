"""``etdac paper`` runs its long-horizon run in a background process: the same results, signals kept.

The long run (streaming-verified, 300 s by default) starts in a forked child
beside the 12 s run, its verification and its figures
(:mod:`etdac.background`); the parent writes what the child computed.  The
files must be those the same run written inline gives, bit for bit (except
wall-clock fields); a SIGINT the parent ignores must not stop the child; a
child still running when the parent stops is stopped with it.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from etdac import background
from etdac.background import BackgroundJob
from etdac.integrators.hybrid import resolve_backend
from etdac.integrators.settings import Backend

needs_native = pytest.mark.skipif(resolve_backend(Backend.AUTO) is not Backend.NATIVE, reason="needs a C compiler")
needs_fork = pytest.mark.skipif(not background.can_fork(), reason="needs fork")

T_RUN, T_LONG = "0.3", "1.5"


def _pid_and(x):
    return os.getpid(), x * 2


def _fail():
    raise ValueError("bad value in the child")


def _sleep():
    time.sleep(120)


@needs_fork
def test_a_job_runs_in_another_process_and_hands_back_its_value_or_its_error():
    with BackgroundJob(_pid_and, 21) as job:
        pid, value = job.result()
    assert job.forked and pid != os.getpid() and value == 42
    with BackgroundJob(_fail) as job, pytest.raises(ValueError, match="bad value in the child"):
        job.result()


@needs_fork
def test_leaving_the_block_stops_a_child_that_still_runs():
    t0 = time.monotonic()
    with BackgroundJob(_sleep) as job:
        pid = job.proc.pid
    assert time.monotonic() - t0 < 60 and not job.proc.is_alive()
    with pytest.raises(ProcessLookupError):   # reaped: the pid is gone
        os.kill(pid, 0)


def test_without_fork_the_job_runs_inline_when_asked(monkeypatch):
    monkeypatch.setattr(background, "can_fork", lambda: False)
    job = BackgroundJob(_pid_and, 4)
    assert not job.forked and job.result() == (os.getpid(), 8)


def _tree(out: Path) -> dict:
    """The long run's files, with what depends on the clock (wall times) taken out."""
    lh = out / "long_horizon"
    summ = json.loads((lh / "summary.json").read_text())
    summ.pop("wall_time")
    summ["stats"].pop("wall_time")
    return {"events": (lh / "events.csv").read_bytes(), "trajectory": (lh / "trajectory.npz").read_bytes(),
            "windows": (lh / "windows.npz").read_bytes(), "verification": (lh / "verification.json").read_bytes(),
            "summary": summ}


def _long_run_into(out: Path) -> bool:
    """What ``etdac paper`` does for its long run, into ``out`` (without the main run and the report)."""
    import argparse
    from etdac import cli_report
    from etdac.model.runfolder import finish_run
    from etdac.model.scenario import paper_scenario
    out.mkdir()
    finish_run(out, ())   # a run folder, as the main run leaves it
    args = argparse.Namespace(long_horizon=float(T_LONG))
    job = cli_report._start_long_horizon(paper_scenario(), args)
    try:
        cli_report._long_horizon(job, out, args)
    finally:
        job.close()
    return job.forked


@needs_native
@needs_fork
def test_the_long_run_in_the_background_writes_what_the_inline_run_writes(tmp_path, monkeypatch):
    assert _long_run_into(tmp_path / "bg")
    monkeypatch.setattr(background, "can_fork", lambda: False)
    assert not _long_run_into(tmp_path / "inline")
    bg, inline = _tree(tmp_path / "bg"), _tree(tmp_path / "inline")
    assert bg == inline
    rep = json.loads(bg["verification"])
    assert rep["run"]["t_end"] == float(T_LONG) and rep["run"]["complete"]
    assert rep["run"]["steps"] > 100 and len(bg["events"].splitlines()) > 100
    # recorded in the run folder's manifest, so the report shows it
    assert "long_horizon/verification.json" in (tmp_path / "bg" / "manifest.json").read_text()


@pytest.mark.slow   # four paper runs with figures: ~40 s idle
@needs_native
@needs_fork
def test_paper_with_the_background_run_writes_what_the_inline_paper_writes(tmp_path, monkeypatch, capsys):
    from etdac.cli import main
    argv = ["--t-final", T_RUN, "--long-horizon", T_LONG, "--tex-only", "--quiet"]
    assert main(["paper", "--out", str(tmp_path / "bg"), *argv]) == 0
    assert "in a background process" in capsys.readouterr().out
    monkeypatch.setattr(background, "can_fork", lambda: False)
    assert main(["paper", "--out", str(tmp_path / "inline"), *argv]) == 0
    assert "in a background process" not in capsys.readouterr().out
    assert _tree(tmp_path / "bg") == _tree(tmp_path / "inline")
    for name in ("events.csv", "trajectory.npz", "verification.json"):   # the main run is untouched by it
        assert (tmp_path / "bg" / name).read_bytes() == (tmp_path / "inline" / name).read_bytes()


@pytest.mark.slow   # two paper runs with figures: ~25 s idle
@needs_native
@needs_fork
def test_a_sigint_the_parent_ignores_does_not_stop_the_background_run(tmp_path):
    argv = [sys.executable, "-m", "etdac.cli", "paper", "--t-final", T_RUN, "--long-horizon", T_LONG, "--tex-only",
            "--quiet"]
    ref = subprocess.run([*argv, "--out", str(tmp_path / "ref")], capture_output=True, text=True, timeout=600)
    assert ref.returncode == 0, ref.stderr
    proc = subprocess.Popen([*argv, "--out", str(tmp_path / "run")], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN))
    sent, t0 = 0, time.monotonic()
    while proc.poll() is None and time.monotonic() - t0 < 600:
        try:
            proc.send_signal(signal.SIGINT)
            for child in _children(proc.pid):   # the background process too, as a terminal's Ctrl-C would
                os.kill(child, signal.SIGINT)
        except ProcessLookupError:
            pass
        sent += 1
        time.sleep(0.05)
    _, err = proc.communicate(timeout=60)
    assert sent > 5 and proc.returncode == 0, err
    assert "Traceback" not in err and "internal error" not in err
    assert _tree(tmp_path / "run") == _tree(tmp_path / "ref")


def _children(pid: int) -> list[int]:
    try:
        text = Path(f"/proc/{pid}/task/{pid}/children").read_text()
    except OSError:
        return []
    return [int(c) for c in text.split()]


def test_what_paper_does_before_it_forks_imports_no_report_builder_and_no_scipy_stats():
    """Everything ``etdac paper`` runs before the fork (--window check, the out-folder check, the shared
    build) delays the long run, the job's critical path: it must not import the report builder's
    matplotlib and sympy (~1.5 s) or scipy.stats (~1 s; the trend rule's Theil-Sen is etdac's own)."""
    code = ("import argparse, sys, pathlib, tempfile\n"
            "from etdac import cli_report as c\n"
            "from etdac.model.scenario import paper_scenario\n"
            "from etdac.streaming import build_shared\n"
            "c._window(argparse.Namespace(window=(11.0, 12.0)))\n"
            "c._check_paper_out(pathlib.Path(tempfile.mkdtemp()))\n"
            "build_shared(paper_scenario())\n"
            "print(sorted(m for m in ('matplotlib', 'sympy', 'scipy.stats', 'etdac.reports.build') "
            "if m in sys.modules))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600, check=True)
    assert out.stdout.strip() == "[]", out.stdout + out.stderr


@pytest.mark.slow   # a 40 s long run and two reports with figures: ~30 s idle
@needs_native
@needs_fork
def test_paper_reports_the_long_run_it_holds_as_report_reads_it_back_from_the_folder(tmp_path):
    """``etdac paper`` hands the long run's report to the builder as it wrote it (no parse back); ``etdac
    report`` of the same folder reads it from long_horizon/verification.json: the same .tex and the same
    long-horizon figures, byte for byte (40 s: the four 10 s windows the section needs)."""
    from etdac.cli import main
    assert main(["paper", "--out", str(tmp_path / "run"), "--t-final", T_RUN, "--long-horizon", "40", "--tex-only",
                 "--quiet"]) == 0
    (tmp_path / "again").mkdir()
    assert main(["report", str(tmp_path / "run"), "--out", str(tmp_path / "again" / "report.pdf"), "--tex-only"]) == 0
    tex = (tmp_path / "run" / "report.tex").read_text()
    assert "Long horizon" in tex and tex == (tmp_path / "again" / "report.tex").read_text()
    for name in ("long_horizon.pdf", "mechanism.pdf"):
        assert (tmp_path / "run" / "report-figures" / name).read_bytes() == \
            (tmp_path / "again" / "report-figures" / name).read_bytes()
