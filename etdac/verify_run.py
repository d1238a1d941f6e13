"""``etdac verify DIR``: the run folder's solution, taken from where it is kept, and verified.

A run folder yields its solution in one of two ways, and ``verify`` says which
(:class:`Source`, printed and recorded as ``run.source`` in ``verification.json``):

1. **the saved solution** -- ``solution.npz`` + ``solution.json``
   (:meth:`~etdac.integrators.solution.HybridSolution.save`, ``simulate
   --solution``), used only when the manifest lists both (so their SHA-256 were
   checked with the other files) and they belong to the run: the settings
   equal ``summary.json``'s ``solver``, ``p`` and the initial state equal
   those of the recorded scenario, the termination and horizon agree, and the
   event log is ``events.csv`` bit for bit;
2. otherwise **the one replay path** (:func:`etdac.integrators.replay.replay_pieces`):
   the recorded run simulated again from ``summary.json`` (scenario, settings,
   ``p``), every broadcast compared with ``events.csv`` bit for bit as it
   comes.  The compiled loop's replay is handed out in 1 s segments to the
   streaming verifier, each dropped after use (memory does not grow with the
   horizon); segments cut the output, not the steps, so the report equals the
   one ``simulate --verify`` wrote, and the dense run's to round-off.  A run of
   the Python loop is replayed in one piece and verified in chunks; a run of
   the asynchronous integrator is replayed by it and gets the checks that need
   only the event log and the grid samples.

Older folders whose ``summary.json`` records a ``segment_s`` were simulated
with segment boundaries as time events (another step sequence, which no
current loop makes); they are refused in one line.

Everything read here is untrusted: a malformed or inconsistent file is an
``InputError`` (one line, exit code 2), never a silent re-run.
"""

from __future__ import annotations

import dataclasses
import enum
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .model.errors import InputError


class Source(enum.Enum):
    """Where ``verify`` took the solution from (``verification.json`` ``run.source``)."""

    SAVED = "saved"
    REPLAY = "replay"
    REPLAY_ASYNC = "replay-async"
    SIMULATED = "simulated"

    @property
    def description(self) -> str:
        return {
            Source.SAVED: "the saved dense solution (solution.npz; manifest hash, settings, p, initial state and "
                          "events.csv checked)",
            Source.REPLAY: "replayed from summary.json (no saved solution), the compiled loop's segment by "
                           "segment as it runs; events.csv reproduced bit for bit",
            Source.REPLAY_ASYNC: "replayed by the asynchronous integrator (event log and grid samples only); "
                                 "events.csv reproduced bit for bit",
            Source.SIMULATED: "simulated now from the scenario file",
        }[self]


@dataclass(frozen=True, eq=False)
class RecordedRun:
    """What a run folder records about its simulation, read and checked.

    Attributes
    ----------
    folder : Path
    summary : dict
        ``summary.json``.
    scenario : Scenario
        Validated once, from ``summary["scenario"]``.
    settings : SolverSettings
        From ``summary["solver"]`` (every value range-checked).
    p : ndarray
        ``summary["parameters"]["values"]``.
    agents, times : ndarray
        The broadcasts of ``events.csv`` after the initial ones (0-based agents).
    """

    folder: Path
    summary: dict
    scenario: object
    settings: object
    p: np.ndarray
    agents: np.ndarray
    times: np.ndarray


def read_run(folder: Path) -> RecordedRun:
    """Read and check a run folder for verification (see :class:`RecordedRun`)."""
    from .integrators.settings import SolverSettings
    from .model.runfolder import check_run
    from .model.scenario import scenario_from_dict
    check_run(folder)  # one complete run, every file the manifest lists unchanged since simulate wrote it
    from .model.safefs import read_limited
    where = folder / "summary.json"
    try:
        data = json.loads(read_limited(folder, "summary.json", _MAX_SUMMARY_BYTES).decode("utf-8"))
    except FileNotFoundError:
        raise InputError(str(where), "not found; the folder is not a simulate output",
                         "run `etdac simulate --out DIR` first") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise InputError(str(where), f"cannot be read as JSON: {err}") from None
    for key in ("scenario", "solver"):
        if not isinstance(data, dict) or not isinstance(data.get(key), dict):
            raise InputError(f"{where}: {key}", "missing or not a table")
    scenario = scenario_from_dict(data["scenario"], source=f"{where}: scenario")
    try:
        settings = SolverSettings.from_dict(data["solver"])
    except (TypeError, ValueError) as err:
        raise InputError(f"{where}: solver", str(err)) from None
    values = data.get("parameters", {}).get("values") if isinstance(data.get("parameters"), dict) else None
    if not (isinstance(values, list) and all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                             and math.isfinite(v) for v in values)):
        raise InputError(f"{where}: parameters.values", "is not a list of finite numbers", "re-run etdac simulate")
    if data.get("segment_s") is not None:
        raise InputError(f"{where}: segment_s", f"is {data['segment_s']!r}: the run was simulated by an earlier etdac whose "
                         "segment boundaries changed the steps, so it cannot be replayed bit for bit",
                         "simulate it again")
    agents, times = _read_events(folder / "events.csv", scenario.n_agents, float(scenario.phases[0].start))
    return RecordedRun(folder, data, scenario, settings, np.array(values, dtype=float), agents, times)


#: Largest summary.json read (a 10^4-agent run's is a few MB); a larger one is not etdac's.
_MAX_SUMMARY_BYTES = 32 << 20
#: Longest line of events.csv: an agent number, a comma and a float's repr are < 40 characters.
_MAX_LINE = 256


def _read_events(path: Path, n_agents: int, t0: float) -> tuple[np.ndarray, np.ndarray]:
    """``events.csv`` as arrays: the initial broadcast of every agent at ``t0``, then the firings (checked).

    Streamed line by line into two typed arrays (16 bytes per broadcast): a dict per row cost
    883 MB for an 18 MB file (issue 19).
    """
    from array import array

    from .model.safefs import open_regular
    fd = open_regular(path.parent, path.name)
    if fd is None:
        raise InputError(str(path), "not found", "the run folder must contain events.csv")
    agents, times = array("q"), array("d")
    try:
        with open(fd, encoding="utf-8", newline="") as fh:
            lines = iter(lambda: fh.readline(_MAX_LINE + 1), "")
            if next(lines, "").rstrip("\r\n") != "agent,time":
                raise InputError(f"{path}: line 1", "is not the header `agent,time`", "re-run simulate")
            for k, line in enumerate(lines, start=2):
                a, comma, t = line.rstrip("\r\n").partition(",")
                try:
                    if len(line) > _MAX_LINE or not comma:
                        raise ValueError
                    agents.append(int(a) - 1)
                    times.append(float(t))
                except (ValueError, OverflowError):
                    raise InputError(f"{path}: line {k}", "needs integer `agent` and number `time` columns") from None
    except (OSError, UnicodeDecodeError) as err:
        raise InputError(str(path), f"cannot be read as CSV: {type(err).__name__}: {err}", "re-run simulate") from None
    agents, times = np.frombuffer(agents, dtype=np.int64), np.frombuffer(times, dtype=float)
    first = np.arange(n_agents)
    if agents.size < n_agents or not (np.array_equal(agents[:n_agents], first) and np.all(times[:n_agents] == t0)):
        raise InputError(str(path), f"does not start with the initial broadcast of each of the {n_agents} agents "
                         f"at t = {t0:g}", "re-run simulate")
    return agents[n_agents:], times[n_agents:]


def check_belongs(sol, rec: RecordedRun, cl) -> None:
    """Refuse a saved solution that is not this run's (another scenario, p, settings or event log).

    The manifest's hashes already tie the files to one simulate; this ties
    their contents to each other, so a folder assembled from two runs with a
    manifest written over it is still refused.
    """
    from .integrators.replay import firings
    where = str(rec.folder / "solution.json")
    problems = []
    if sol.settings != rec.settings:
        problems.append("its solver settings differ from summary.json's")
    if sol.p.shape != cl.system.p_value.shape or not np.array_equal(sol.p, cl.system.p_value) \
            or not np.array_equal(rec.p, cl.system.p_value):
        problems.append("its parameter vector p differs from the recorded scenario's")
    if sol.x_start.shape != cl.system.x0.shape or not np.array_equal(sol.x_start, cl.system.x0) \
            or sol.t_start != float(cl.system.t0):
        problems.append("its initial state differs from the recorded scenario's")
    if tuple(sol.state_names) != tuple(cl.system.state_names) or tuple(sol.guard_names) != tuple(cl.system.guard_names):
        problems.append("its state or guard names differ from the closed loop's")
    sysm = cl.system
    # shapes and index ranges the checks index with (the sidecar's counts only make them self-consistent)
    if sol.y0.shape[1:] != (sysm.n_state,) or sol.mode.shape[1:] != (sysm.n_modes,) \
            or sol.G.shape[2:] != (rec.settings.tableau.dense.shape[1],):
        problems.append("its state, mode or interpolant sizes differ from the closed loop's and the tableau's")
    elif sol.n_steps and (int(sol.phase.max()) >= len(rec.scenario.phases)
                          or float(sol.t0[0]) < sol.t_start or float(sol.t0[-1] + sol.h[-1]) > sol.t_end):
        problems.append("its steps leave the recorded horizon or name a topology phase the scenario does not have")
    if sol.termination.name != rec.summary.get("termination") or sol.t_end != rec.summary.get("t_end"):
        problems.append("its termination or end time differs from summary.json's")
    a, t = firings(sol.jumps)
    if not (np.array_equal(a, rec.agents) and np.array_equal(t, rec.times)):
        problems.append("its event log differs from events.csv")
    if problems:
        raise InputError(where, f"does not belong to this run: {problems[0]}",
                         "run etdac simulate --out DIR again")


def _dense_bytes_estimate(rec: RecordedRun) -> float:
    """Bytes of the dense output a one-piece replay holds: ~8 (degree + 1) n per step plus ~64 per jump (its
    time, bracket, guards and the two entries it changed)."""
    stats = rec.summary.get("stats") if isinstance(rec.summary.get("stats"), dict) else {}
    steps = stats.get("steps", 0)
    steps = steps if isinstance(steps, int) and steps >= 0 else 0
    n = rec.scenario.layout.size
    from .integrators.budget import capacity   # the C tables reserve doubling capacities, not rows
    row = 8.0 * (4 + n * (rec.settings.tableau.dense.shape[1] + 1))
    return capacity(steps, row) * row + 64.0 * rec.times.size


def verify_folder(folder: Path, settings=None, progress=None):
    """Verify the run in ``folder``; returns ``(VerificationReport, Source)``.

    Raises
    ------
    InputError
        A malformed, inconsistent or foreign file, a replay that does not
        reproduce ``events.csv``, or a one-piece event-log run whose dense
        output would not fit the memory budget.
    """
    from .integrators.budget import size_text
    from .integrators.replay import replay_pieces
    from .integrators.settings import Backend, Record
    from .integrators.solution import SOLUTION_JSON, SOLUTION_NPZ, HybridSolution
    from .model.closed_loop import build_closed_loop
    from .model.runfolder import has_run_file
    from .verification import ScenarioLoop, StreamVerifier, verify
    from .model.safefs import folder_lock
    sol = None
    with folder_lock(folder, "TARGET", shared=True):   # the files are read as one run: no writer meanwhile
        rec = read_run(folder)
        if has_run_file(folder, SOLUTION_NPZ) and has_run_file(folder, SOLUTION_JSON):
            sol = HybridSolution.load(folder)
    expected = (rec.agents, rec.times)
    at = (str(folder / "events.csv"), rec.scenario.n_agents + 2)   # header, then the initial broadcasts
    if sol is not None:
        if sol.has_dense:
            cl = build_closed_loop(rec.scenario)
            check_belongs(sol, rec, cl)
            return with_source(verify(sol, cl, settings=settings), Source.SAVED)
    s = rec.settings
    if s.backend is Backend.ASYNC:   # event log and grid samples: the checks need the scenario, not the closed loop
        (sol,) = replay_pieces(rec.scenario, s, p=rec.p, expected=expected, progress=progress, expected_at=at)
        return with_source(verify(sol, ScenarioLoop(rec.scenario), settings=settings), Source.REPLAY_ASYNC)
    cl = build_closed_loop(rec.scenario)
    if s.backend is Backend.NATIVE:   # streamed: memory does not grow with the horizon
        from .integrators.segments import SEGMENT_S
        v = StreamVerifier(cl, settings)
        for piece in replay_pieces(rec.scenario, s, closed_loop=cl, p=rec.p, expected=expected, segment=SEGMENT_S,
                                   progress=progress, expected_at=at):
            v.feed(piece)
        return with_source(v.report(), Source.REPLAY)
    need = _dense_bytes_estimate(rec)
    if s.recording.record is Record.EVENTS and need > s.budgets.result_bytes:
        raise InputError(str(folder), f"was simulated by the {s.backend.value} loop with --record events; replaying "
                         f"it needs its dense output at once (~{size_text(need)}), above the result's share "
                         f"{size_text(s.budgets.result_bytes)} of the memory budget (--max-memory)",
                         "simulate it with the compiled loop (--backend native), or verify SCENARIO.toml --t-final T "
                         "(one streaming pass)")
    (sol,) = replay_pieces(rec.scenario, s, closed_loop=cl, p=rec.p, expected=expected, progress=progress,
                           expected_at=at)
    return with_source(verify(sol, cl, settings=settings), Source.REPLAY)


def with_source(report, source: Source):
    """``(report with run.source recorded, source)``."""
    return dataclasses.replace(report, run=dataclasses.replace(report.run, source=source.value)), source
