"""Signals the parent ignored stay ignored (issue 19 item 7).

A job started in the background of a non-interactive shell starts with SIGINT
ignored.  Before, every backend installed its own SIGINT handler over that,
and a SIGINT then stopped the loop and was reported as ``internal error:
MemoryError`` (native, async) or ``AttributeError`` (python).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from etdac.integrators import native

#: horizons that keep each backend busy for a few seconds (native/async ~1 s, python ~2 s of loop, idle)
HORIZON = {"native": "40", "async": "40", "python": "0.3"}


def _ignore_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _simulate(out: Path, backend: str, preexec=None) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "etdac.cli", "simulate", "--t-final", HORIZON[backend],
                             "--record", "events", "--backend", backend, "--out", str(out), "--quiet"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, preexec_fn=preexec)


@pytest.mark.parametrize("backend", ["native", "async", "python"])
def test_sigint_ignored_by_the_parent_stays_ignored_and_the_run_completes(tmp_path, backend):
    if backend != "python" and native.compiler() is None:
        pytest.skip("no C compiler")
    ref = _simulate(tmp_path / "ref", backend)
    _, err = ref.communicate(timeout=300)
    assert ref.returncode == 0, err
    proc = _simulate(tmp_path / "run", backend, preexec=_ignore_sigint)
    sent = 0
    t0 = time.monotonic()
    while proc.poll() is None and time.monotonic() - t0 < 300:
        proc.send_signal(signal.SIGINT)  # again and again: whatever stage the run is in
        sent += 1
        time.sleep(0.05)
    _, err = proc.communicate(timeout=60)
    assert sent > 5  # the signals did arrive while the run was going
    assert proc.returncode == 0, err
    assert "internal error" not in err and "Traceback" not in err
    # the run is the undisturbed one, event for event
    assert (tmp_path / "run" / "events.csv").read_bytes() == (tmp_path / "ref" / "events.csv").read_bytes()


def test_a_handler_that_returns_gives_an_incomplete_run_error_not_a_memory_error(monkeypatch):
    """A Python SIGINT handler that does not raise: the loop stops, and says so (was MemoryError/AttributeError)."""
    import threading

    from etdac.integrators.codes import Interrupted
    from etdac.integrators.settings import Backend, Budgets, Record, Recording, SolverSettings
    from etdac.model.scenario import paper_scenario
    from etdac.run import run_scenario
    backends = ["python"] + (["native", "async"] if native.compiler() is not None else [])
    seen = []
    old = signal.signal(signal.SIGINT, lambda s, f: seen.append(s))
    try:
        for b in backends:
            settings = SolverSettings(backend=Backend(b), recording=Recording(Record.EVENTS))
            sc = paper_scenario().with_t_final(1000.0)
            run_scenario(sc, SolverSettings(backend=Backend(b), recording=Recording(Record.EVENTS),
                                            budgets=Budgets(max_steps=10)))  # build the library first
            timer = threading.Timer(0.5, os.kill, (os.getpid(), signal.SIGINT))
            timer.start()
            with pytest.raises(Interrupted, match="stopped by a signal; the run is incomplete"):
                run_scenario(sc, settings)  # minutes of work
            timer.join()
    finally:
        signal.signal(signal.SIGINT, old)
    assert seen == [signal.SIGINT] * len(backends)  # each delivered once, to the user's handler
