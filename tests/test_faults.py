"""Faults that must stop a run cleanly (issue 12): signals, and event storms that budgets end.

Split from ``test_hostile.py`` (tampered inputs); each test reproduces a run that
used to go on, hang or exhaust the machine, and checks that it now stops at
once, with the termination, exit code and message that name the limit.
"""

from __future__ import annotations

import dataclasses
import os
import subprocess
import sys
from pathlib import Path

import pytest

from etdac.integrators import native
from etdac.integrators.settings import Budgets, Recording, SolverSettings

needs_cc = pytest.mark.skipif(native.compiler() is None, reason="needs a C compiler")


# --------------------------------------------------------------------------
# SIGINT / SIGTERM stop the compiled loops
# --------------------------------------------------------------------------
def _paper(t_final: float):
    from etdac.model.scenario import paper_scenario
    return paper_scenario().with_t_final(t_final)


@pytest.mark.parametrize("backend", ["native", "python", "async"])
def test_sigint_stops_the_loop_at_once(backend, deadline):
    # before: "Exception ignored on calling ctypes callback function ... KeyboardInterrupt", run went on to rc 0
    import signal
    import threading
    import time

    from etdac.integrators.settings import Backend, Record
    from etdac.run import run_scenario
    if backend != "python" and native.compiler() is None:
        pytest.skip("no C compiler")
    settings = SolverSettings(backend=Backend(backend), recording=Recording(Record.EVENTS))
    # build (or load) the library first: the signal must reach the loop, not the compiler
    run_scenario(_paper(1000.0), dataclasses.replace(settings, budgets=Budgets(max_steps=10)))
    sent = []
    timer = threading.Timer(0.5, lambda: (sent.append(time.perf_counter()), os.kill(os.getpid(), signal.SIGINT)))
    with deadline(60):
        timer.start()
        with pytest.raises(KeyboardInterrupt):
            run_scenario(_paper(1000.0), settings)  # minutes of work
        stopped = time.perf_counter()
    # Measured 0.14 s idle; the bound is loose so that a loaded CI machine cannot
    # fail it, yet far below the minutes the run needs, so a lost signal still fails.
    assert sent and stopped - sent[0] < 10.0


@needs_cc
@pytest.mark.parametrize("sig, rc", [("SIGINT", 130), ("SIGTERM", 143)])
def test_cli_exits_130_143_and_leaves_no_temporary_files(tmp_path, sig, rc):
    import signal
    import time
    out = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "etdac.cli", "simulate", "--t-final", "1000", "--record",
                             "events", "--out", str(out), "--quiet"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    maps = Path(f"/proc/{proc.pid}/maps")
    t0 = time.monotonic()
    while proc.poll() is None and "etdac_" not in maps.read_text() and time.monotonic() - t0 < 120:
        time.sleep(0.05)  # until the compiled loop is loaded, i.e. about to run
    time.sleep(0.5)
    sent = time.monotonic()
    proc.send_signal(getattr(signal, sig))
    _, err = proc.communicate(timeout=60)
    waited = time.monotonic() - sent
    assert proc.returncode == rc, err
    assert waited < 15.0, waited  # measured ~0.15 s; loose for a loaded machine, far below the run's minutes
    assert not out.exists() or not list(out.rglob("*.tmp"))


# --------------------------------------------------------------------------
# event storms end within a step and a memory budget
# --------------------------------------------------------------------------
def _storm(t_final: float = 1.0):
    from etdac.model.scenario import scenario_from_dict
    d = _paper(t_final).to_dict()
    d["parameters"]["beta"] = 1e12  # events ~1e-8 s apart: slower than the 1e-9 s storm window
    return scenario_from_dict(d)


@pytest.mark.parametrize("backend, record", [("native", "dense"), ("python", "dense"), ("native", "events"),
                                             ("async", "events")])
def test_event_storm_ends_on_the_memory_budget(backend, record, deadline):
    # before: 300 000 steps reached t = 0.003 s, memory grew ~60 MB/s until the OOM killer
    from etdac.integrators.settings import Backend, Record
    from etdac.integrators.solution import Termination
    from etdac.run import run_scenario
    if backend != "python" and native.compiler() is None:
        pytest.skip("no C compiler")
    budget = 4 << 20  # the result may take 1 MiB
    settings = SolverSettings(backend=Backend(backend), recording=Recording(Record(record)),
                              budgets=Budgets(max_memory=budget))
    with deadline(60):
        sol = run_scenario(_storm(), settings).solution
    assert sol.termination is Termination.MEMORY_BUDGET
    assert sol.t_end < 0.01
    per_jump = 8 * 4 + (2 * 8 * sol.x_end.size if record == "dense" else 0)
    assert len(sol.jumps) * per_jump <= settings.budgets.result_bytes  # the recorded jumps fit the budget
    assert "memory budget" in sol.termination.value and "--max-memory" in sol.termination.value
    from etdac.integrators.budget import ended
    msg = ended(sol)  # what the CLI prints: the sizes in MB/GB and the options, no attribute names
    assert "1 MiB" in msg and "4 MiB" in msg and f"t = {sol.t_end:g} s" in msg and "SolverSettings" not in msg
    assert ("--record events" in msg) == (record == "dense") and "--max-memory 8M" in msg


@pytest.mark.parametrize("backend", ["native", "python"])
def test_event_storm_ends_on_the_step_budget(backend, deadline):
    from etdac.integrators.settings import Backend
    from etdac.integrators.solution import Termination
    from etdac.run import run_scenario
    if backend != "python" and native.compiler() is None:
        pytest.skip("no C compiler")
    with deadline(60):
        sol = run_scenario(_storm(), SolverSettings(backend=Backend(backend), budgets=Budgets(max_steps=500))).solution
    assert sol.termination is Termination.MAX_STEPS and "--max-steps" in sol.termination.value
    assert sol.stats.steps + sol.stats.rejected_steps == 500


@needs_cc
def test_cli_storm_names_the_limit_and_exits_1(tmp_path):
    import resource
    toml = tmp_path / "storm.toml"
    toml.write_text(_storm().to_toml())
    proc = subprocess.run([sys.executable, "-m", "etdac.cli", "simulate", str(toml), "--out", str(tmp_path / "o"),
                           "--max-memory", "16M", "--quiet"], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 1
    assert "memory budget" in proc.stderr and "Traceback" not in proc.stderr
    assert resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss < 2 << 20  # kB: well under 2 GB
