"""One simulation run of a scenario and what it leaves on disk.

This is the application layer the CLI calls: scenario -> closed loop ->
HybridSolution -> files.  Writing is atomic: every file goes to a temporary
name in the target folder and is renamed into place only once complete.
"""

from __future__ import annotations

import dataclasses
import enum
import json
import math
import os
import platform
import re
import tempfile
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import __version__
from .integrators.auto import BackendChoice, choose_backend
from .integrators.budget import ended
from .integrators.hybrid import Backend, SolverSettings, simulate
from .integrators.settings import Record
from .integrators.solution import EventLog, HybridSolution
from .model.closed_loop import ClosedLoop, build_closed_loop
from .model.errors import InputError
from .model.runfolder import RUN_FILES, add_derived, begin_run, finish_run  # noqa: F401 (re-exported)
from .model.runfolder import atomic_write as _atomic_write
from .model.outputs_numpy import numpy_outputs
from .model.pvector import ParameterLayout, structure_key
from .model.safefs import folder_lock
from .model.scenario import Scenario


@dataclass(frozen=True, eq=False)
class Run:
    """A finished simulation: the closed loop it solved (None for the asynchronous
    integrator, which never builds the global one) and its solution."""

    scenario: Scenario
    closed_loop: ClosedLoop | None
    solution: HybridSolution
    settings: SolverSettings
    choice: BackendChoice | None = None


def choose(scenario: Scenario, settings: SolverSettings | None = None, dense: bool | None = None
           ) -> tuple[ClosedLoop | None, SolverSettings, BackendChoice]:
    """The closed loop of ``scenario`` (None for the asynchronous kernel) and the settings with backend and
    record resolved.

    ``dense`` as in :func:`~etdac.integrators.auto.choose_backend` (None: not
    said); the settings recorded with the run then name the loop that actually
    ran and what it kept (re-simulation reproduces it bit for bit).
    """
    settings = settings or SolverSettings()
    built: list[ClosedLoop] = []

    def system():  # built only when the choice needs it: the async kernel never does
        if not built:
            built.append(build_closed_loop(scenario))
        return built[0].system
    choice = choose_backend(scenario, system, settings, dense)
    if dense is None and choice.record is Record.DENSE and choice.backend is Backend.NATIVE:
        choice = _fit_record(choice, system(), settings)
    settings = dataclasses.replace(settings, backend=choice.backend).with_recording(choice.record)
    if choice.backend is not Backend.ASYNC:
        system()
    return (built[0] if built else None), settings, choice


def _fit_record(choice: BackendChoice, system, settings: SolverSettings) -> BackendChoice:
    """Keep the dense output only when its estimate fits the result's budget, else the event log (one line why).

    Nothing asked for the dense output (``dense=None``: no ``--record``), so a
    run whose dense output would end it on the memory budget records the
    event log and grid samples instead (``simulate --verify`` then verifies it
    while it runs) rather than stopping early (:func:`.integrators.budget.estimate_recording`).
    """
    from .integrators.budget import estimate_recording
    budget = settings.budgets.result_bytes
    est = estimate_recording(system, settings)
    if est.dense_bytes <= budget:
        return choice
    note = (f"{est.line(budget)}: recording the event log and grid samples instead (--record dense to insist, "
            "--max-memory to raise the budget; --verify verifies it while it runs)")
    return dataclasses.replace(choice, record=Record.EVENTS, notice=note if choice.notice is None
                               else f"{choice.notice}; {note}")


def run_scenario(scenario: Scenario, settings: SolverSettings | None = None, progress=None,
                 resolved: tuple | None = None) -> Run:
    """Build the closed loop of ``scenario`` and simulate it to ``t_final``.

    ``settings.recording.record`` says what is needed (``Record.DENSE``, the default,
    can be verified); ``Backend.AUTO`` picks the fastest loop that keeps it.
    ``resolved`` is the result of :func:`choose` when the caller already has
    it (the CLI, to let AUTO also choose the record).
    """
    if resolved is None:
        settings = settings or SolverSettings()
        resolved = choose(scenario, settings, settings.recording.dense)
    cl, settings, choice = resolved
    check_sample_grid(scenario, settings.recording.sample_dt, settings.budgets.max_memory)  # before integrating
    if settings.backend is Backend.ASYNC:
        # per-agent integration from the scenario: the global CasADi closed loop
        # (seconds to build for 10^3 agents) is not built
        from .integrators.async_dac import simulate_async
        sol = simulate_async(scenario, settings, progress=progress)
    else:
        sol = simulate(cl.system, settings, progress=progress)
    return Run(scenario, cl, sol, settings, choice)


def broadcasts(sol: HybridSolution, n_agents: int) -> tuple[np.ndarray, np.ndarray]:
    """All broadcasts as arrays ``(agents, times)``, 0-based agents, the initial ones at t = 0 first.

    Notes
    -----
    Every agent broadcasts at ``t_i^0 = 0`` (Section III-B: ``x_hat_i(t) =
    x_i(t_i^k)`` from ``t_i^0 = 0``); later rows are the jumps of eq. (7) in
    time order, simultaneous ones by ascending agent.  Arrays, because a long
    run has millions.
    """
    jumps = sol.jumps
    if isinstance(jumps, EventLog):
        owner = np.repeat(np.arange(len(jumps)), np.diff(jumps.offsets))
        agents, times = jumps.guards.astype(np.int64), jumps.t[owner]
    else:
        agents = np.array([g for r in jumps for g in r.guards], dtype=np.int64)
        times = np.array([r.t for r in jumps for _ in r.guards], dtype=float)
    return (np.concatenate([np.arange(n_agents, dtype=np.int64), agents]),
            np.concatenate([np.full(n_agents, float(sol.t_start)), times]))


def agent_summary(sol: HybridSolution, n_agents: int) -> list[dict]:
    """Per agent (numbered from 1): events after t = 0, min and mean inter-event interval.

    One stable sort of the event log by agent (times are already in order), so
    the cost is that of the sort, not agents x events.
    """
    agents, times = broadcasts(sol, n_agents)
    order = np.argsort(agents, kind="stable")
    a, tt = agents[order], times[order]
    gaps = np.diff(tt)
    same = a[1:] == a[:-1]  # a gap within one agent's own sequence
    owner = a[1:][same]
    gaps = gaps[same]
    count = np.bincount(owner, minlength=n_agents)
    total = np.bincount(owner, weights=gaps, minlength=n_agents)
    low = np.full(n_agents, np.inf)
    np.minimum.at(low, owner, gaps)
    return [{"agent": i + 1, "events": int(count[i]),
             "min_interval": float(low[i]) if count[i] else None,
             "mean_interval": float(total[i] / count[i]) if count[i] else None} for i in range(n_agents)]


class TrajectoryContent(enum.Enum):
    """What ``trajectory.npz`` holds."""

    #: what ``report`` draws and ``compare`` reads: ``t, j, phase, x, xtilde, rbar, r, c, c_hat, f``
    #: on the ``sample_dt`` grid and on both sides of every jump (the sawtooth of f_i), a few MB.
    REPORT = "report"
    #: every step boundary and every named output (adds ``z, x_hat, e, eta, u``): tens of MB.
    FULL = "full"


_REPORT_KEYS = ("x", "xtilde", "rbar", "r")
_FULL_KEYS = ("x", "xtilde", "rbar", "r", "e", "u", "eta")


def _sample_points(sol: HybridSolution, sample_dt: float, every_step: bool
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Sample points ``(step, theta, t, j)`` in time order.

    Always both sides of every jump (the first step of each ``j`` starts just
    after it, the last one ends just before it) and a ``sample_dt`` grid;
    with ``every_step`` also every step start.
    """
    N = sol.n_steps
    ends = sol.t0 + sol.h
    last_of_j = np.ones(N, dtype=bool)
    last_of_j[:-1] = sol.j[1:] != sol.j[:-1]
    first_of_j = np.ones(N, dtype=bool)
    first_of_j[1:] = last_of_j[:-1]
    starts = np.arange(N) if every_step else np.nonzero(first_of_j)[0]
    step_idx = [starts, np.nonzero(last_of_j)[0]]
    theta = [np.zeros(starts.size), np.ones(int(last_of_j.sum()))]
    if sample_dt > 0:
        grid = np.arange(sol.t_start, sol.t_end, sample_dt)
        s = np.clip(np.searchsorted(sol.t0, grid, side="right") - 1, 0, N - 1)
        th = np.where(sol.h[s] > 0, (grid - sol.t0[s]) / np.where(sol.h[s] > 0, sol.h[s], 1), 0.0)
        keep = (th > 0) & (th < 1)
        step_idx.append(s[keep])
        theta.append(th[keep])
    s_all = np.concatenate(step_idx)
    th_all = np.concatenate(theta)
    t_all = sol.t0[s_all] + th_all * sol.h[s_all]
    t_all = np.where(th_all == 1.0, ends[s_all], t_all)
    order = np.lexsort((th_all, s_all))
    return s_all[order], th_all[order], t_all[order], sol.j[s_all[order]]


#: Rows of samples whose outputs are computed at once (their per-pair temporaries: ~10 MB for 200 agents).
_ROWS = 1024


def trajectory(run: Run, sample_dt: float = 1e-3,
               content: TrajectoryContent = TrajectoryContent.REPORT) -> dict[str, np.ndarray]:
    """Samples of the run for plots and comparisons without re-simulating.

    Samples are both sides of each jump plus a uniform grid of ``sample_dt``
    (``TrajectoryContent.FULL``: also every step start); the state comes from
    each step's dense output, the named outputs from
    :func:`~etdac.model.outputs_numpy.numpy_outputs`.  A run that kept only its
    event log (``Record.EVENTS``) gives its own grid samples
    (``SolverSettings.recording.sample_dt``) and the final state instead.
    """
    sol, sc = run.solution, run.scenario
    full = content is TrajectoryContent.FULL
    if sol.has_dense and sol.n_steps:  # a run that ended before its first step has only its end state
        s, th, t, j = _sample_points(sol, sample_dt, every_step=full)
        X = np.zeros((s.size, sol.y0.shape[1]))
        for k in range(sol.G.shape[2] - 1, -1, -1):  # Horner in theta; no (samples, n, d) temporary
            X += sol.G[s, :, k]
            X *= th[:, None]
        X += sol.y0[s]
        phase = sol.phase[s]
        blocks = [X]
    else:  # event log only: the solver's grid samples (if any) and the final state
        t = np.append(sol.samples_t, sol.t_end)
        j = np.append(sol.samples_j, sol.final_j)
        # two blocks, not one stacked copy: the grid of a 200-agent run is ~0.5 GB
        blocks = [sol.samples_x.reshape(-1, sol.x_end.size), sol.x_end[None, :]]
        phase = np.array([sc.layout.phase_at(tt) for tt in t], dtype=np.int64)
    names = _FULL_KEYS if full else _REPORT_KEYS
    lay = sc.layout
    kept = ("c", "c_hat", "f", "z", "x_hat") if full else ("c", "c_hat", "f")
    outs = {name: np.empty((t.size, sc.n_agents)) for name in names}
    outs.update({name: np.empty((t.size, len(range(*getattr(lay, name).indices(lay.size))))) for name in kept})
    off = 0
    for B in (B for B in blocks if len(B)):
        ph = phase[off:off + len(B)]
        cuts = np.flatnonzero(np.diff(ph)) + 1   # samples are in time order: each phase is one run of rows
        for a0, b0 in zip(np.r_[0, cuts], np.r_[cuts, len(B)]):
            for a in range(int(a0), int(b0), _ROWS):   # in blocks of rows: the outputs' temporaries stay small
                b = min(a + _ROWS, int(b0))
                rows = slice(off + a, off + b)
                for name, v in numpy_outputs(sc, int(ph[a]), t[rows], B[a:b], names).items():
                    outs[name][rows] = v
                for name in kept:
                    outs[name][rows] = B[a:b, getattr(lay, name)]
        off += len(B)
    ev_agent, ev_time = broadcasts(sol, sc.n_agents)
    arrays = {"t": t, "j": j, "phase": phase, **{k: outs[k] for k in names},
              "c": outs["c"], "c_hat": outs["c_hat"], "f": outs["f"]}
    if full:
        arrays.update(z=outs["z"], x_hat=outs["x_hat"])
    arrays.update(pairs=np.array(lay.pairs, dtype=np.int64).reshape(-1, 2) + 1,
                  event_agent=ev_agent + 1, event_time=ev_time)
    return arrays


class _Drain:
    """A write-only stream whose bytes are taken out as they come (no tell/seek: zipfile streams)."""

    def __init__(self) -> None:
        self.parts: list = []

    def write(self, data) -> int:
        self.parts.append(bytes(data))
        return len(data)

    def flush(self) -> None:
        pass

    def take(self) -> list:
        out, self.parts = self.parts, []
        return out


def npz_chunks(arrays: dict[str, np.ndarray]):
    """``arrays`` as uncompressed ``.npz`` byte chunks, one array at a time (what :func:`npz_bytes` returns).

    For :func:`atomic_write`: the file is never held whole in memory (a
    200-agent trajectory is ~1 GB).  Not deflated: on the 20 s paper run's
    event-log trajectory (13.5 MB of float arrays) zlib at level 1 saved
    5.8 MB (43 %) but took 0.29 s to write on an idle core and 0.2 s more to
    read (benchmarks/RESULTS.md, "Streaming that observes the run"); on the
    200-agent run it was 28-35 s of the run.
    """
    drain = _Drain()
    with zipfile.ZipFile(drain, "w", compression=zipfile.ZIP_STORED) as zf:
        for name, value in arrays.items():
            with zf.open(f"{name}.npy", "w", force_zip64=True) as fh:
                np.lib.format.write_array(fh, np.ascontiguousarray(value), allow_pickle=False)
            yield from drain.take()   # the pieces as written: no joined copy of an array
    yield from drain.take()


def npz_bytes(arrays: dict[str, np.ndarray]) -> bytes:
    """``arrays`` as uncompressed ``.npz`` bytes (what ``np.savez`` writes and ``numpy.load`` reads)."""
    return b"".join(npz_chunks(arrays))


def installed_version(name: str) -> str | None:
    """The version of distribution ``name`` from its ``<name>-<version>.dist-info`` folder on ``sys.path``.

    What ``importlib.metadata.version`` reads, without importing it (with the
    ``email`` package it pulls in: 50-60 ms of ``simulate``'s start-up on a
    loaded machine) or importing the package itself (scipy: 0.1-0.4 s).
    """
    import sys
    prefix = name.lower().replace("-", "_") + "-"
    for base in sys.path:
        try:
            entries = os.listdir(base or ".")
        except OSError:
            continue
        for entry in entries:
            if entry.endswith(".dist-info") and entry.lower().startswith(prefix):
                return entry[len(prefix):-len(".dist-info")]
    return None


def versions() -> dict:
    import casadi
    return {"etdac": __version__, "casadi": casadi.__version__, "numpy": np.__version__,
            "scipy": installed_version("scipy"), "python": platform.python_version()}


def parameter_record(sc: Scenario) -> dict:
    """The closed loop's input ``p`` of ``sc`` (names, values) and its structure key, for summary.json.

    From the scenario alone (no closed loop is built for it: the asynchronous
    backend has none), in the order every CasADi Function takes ``p``.
    """
    layout = ParameterLayout.of(sc)
    return {"structure": structure_key(sc), "names": list(layout.names(sc.edges)),
            "values": [float(v) for v in layout.values(sc)]}


def summary(run: Run, wall_time: float) -> dict:
    sol, sc = run.solution, run.scenario
    return {
        "scenario_name": sc.name,
        "agents": agent_summary(sol, sc.n_agents),
        "termination": sol.termination.name,
        "termination_message": ended(sol),
        "t_end": sol.t_end,
        "components": [[[i + 1 for i in comp] for comp in sc.layout.components(k)] for k in range(len(sc.phases))],
        "scenario": sc.to_dict(),
        "scenario_hash": sc.content_hash(),
        # the closed loop's input p (every CasADi Function takes it; compiled
        # code is keyed by the structure alone, so p is what a rerun needs)
        "parameters": parameter_record(sc),
        "solver": run.settings.as_dict(),
        "stats": {k: (float(v) if isinstance(v, (np.floating, float)) else v)
                  for k, v in sol.stats.as_dict().items()},
        "versions": versions(),
        "wall_time": wall_time,
        "notes": list(sc.notes),
    }


def _events_csv(agents: np.ndarray, times: np.ndarray, chunk: int = 100_000):
    """``events.csv`` as byte chunks: header, then ``agent,time`` with times in repr precision."""
    yield b"agent,time\n"
    for i in range(0, agents.size, chunk):
        rows = zip((agents[i:i + chunk] + 1).tolist(), times[i:i + chunk].tolist())
        yield "".join(f"{a},{t!r}\n" for a, t in rows).encode()


def folder_name(name: str, fallback: str = "scenario") -> str:
    """A single, harmless path component for a scenario ``name`` (else ``fallback``).

    Scenario names are text from a file (``"/abs/path"`` or ``"../../x"`` must
    not choose where results go): anything but letters, digits, ``.``, ``_``
    and ``-`` becomes ``_``, leading dots and dashes are dropped (no hidden or
    option-like names, no ``..``).
    """
    for cand in (name, fallback, "scenario"):
        safe = re.sub(r"[^A-Za-z0-9._-]", "_", str(cand))[:100].lstrip(".-")
        if safe.strip("_"):
            return safe
    return "scenario"


def default_out_dir(name: str, fallback: str, root: Path = Path("out")) -> Path:
    """``root/<folder_name(name)>``, checked to lie inside ``root``."""
    out = root / folder_name(name, fallback)
    if not out.resolve().is_relative_to(root.resolve()):  # e.g. out/<name> is a symlink elsewhere
        raise InputError("--out", f"{str(out)!r} leads outside {str(root)!r}", "give --out DIR")
    return out


def check_sample_grid(scenario: Scenario, sample_dt: float | None, max_memory: int, option: str = "--sample-dt") -> None:
    """Refuse, before integrating, a sample grid whose arrays would exceed the memory budget.

    ``trajectory.npz`` holds, per sample, the state and about as many named
    outputs again (x, x~, r, eta, e, u, ...): ~16 bytes per state component.
    """
    if not sample_dt:
        return
    n = (scenario.t_final - scenario.phases[0].start) / sample_dt
    need = n * 16.0 * scenario.layout.size
    if need > max_memory:
        raise InputError(option, f"{sample_dt:g} s over {scenario.t_final:g} s is {n:.3g} samples, ~{need / 1e9:.3g} "
                         f"GB, above the memory budget of {max_memory / 1e9:.3g} GB",
                         "choose a coarser grid or raise --max-memory")


#: Kernel file systems: writing results there is never meant (and fails late or oddly).
_PSEUDO_FS = (Path("/proc"), Path("/sys"), Path("/dev"))


def prepare_out_dir(out: str | os.PathLike, option: str = "--out") -> Path:
    """Check, before any work is done, that ``out`` can be (or already is) a folder etdac can write.

    Refuses a path under a regular file, under /proc, /sys or /dev, and one
    whose nearest existing folder does not let us create an entry (tested by
    creating and removing a temporary folder there, which is what counts; an
    access check can say yes on a read-only file system).  Creates nothing.
    """
    p = Path(out)
    resolved = p.resolve()
    if any(resolved == fs or resolved.is_relative_to(fs) for fs in _PSEUDO_FS):
        raise InputError(option, f"{str(p)!r} is on a kernel file system ({resolved.parts[1]})",
                         "choose a folder on disk")
    if p.exists() and not p.is_dir():
        raise InputError(option, f"{str(p)!r} exists and is not a folder", "give a folder path")
    probe = p
    while not probe.exists() and not probe.is_symlink() and probe != probe.parent:
        probe = probe.parent
    if not probe.is_dir():
        raise InputError(option, f"{str(p)!r} is under {str(probe)!r}, which is not a folder", "give a folder path")
    try:
        os.rmdir(tempfile.mkdtemp(dir=probe, prefix=".etdac-probe."))
    except OSError as err:
        raise InputError(option, f"cannot create anything in {str(probe)!r} ({err.strerror})",
                         "choose a writable folder") from None
    return p


class SolutionPolicy(enum.Enum):
    """Whether a run folder keeps the dense solution (``solution.npz`` + ``solution.json``, ``simulate --solution``).

    ``verify DIR`` loads a saved solution; without one it takes the one replay
    path (:mod:`etdac.integrators.replay`), which re-simulates the recorded
    run bit for bit.  Saving costs disk (``8 (d + 1) n`` bytes per step: 100 MB
    for the 20 s paper run) and write time (~0.2 s for that run); replaying
    costs the simulation again (~0.5 s for it).
    """

    #: save it when the run kept its dense output and the arrays are at most :data:`SOLUTION_AUTO_BYTES`
    AUTO = "auto"
    #: save it whenever the run kept its dense output, whatever its size
    ALWAYS = "always"
    #: never save it (verify replays)
    NEVER = "never"


#: Largest solution ``SolutionPolicy.AUTO`` saves: 256 MiB, about 45 s of the paper scenario.  Beyond it
#: replaying (seconds) is cheaper than the disk, and long runs keep the event log anyway.
SOLUTION_AUTO_BYTES = 256 << 20


def keeps_solution(sol: HybridSolution, policy: SolutionPolicy) -> bool:
    """Whether ``policy`` saves ``sol`` (only dense solutions are saved: an event log is replayed)."""
    if policy is SolutionPolicy.NEVER or not sol.has_dense:
        return False
    from .integrators.solution import solution_nbytes
    return policy is SolutionPolicy.ALWAYS or solution_nbytes(sol) <= SOLUTION_AUTO_BYTES


def atomic_write(path: Path, data) -> None:
    """:func:`..model.runfolder.atomic_write`, naming ``path`` in an OS error that names no file.

    A full disk surfaces from ``write()`` as ``[Errno 28] No space left on
    device`` with no file name; the CLI reports the name it carries.
    """
    try:
        _atomic_write(path, data)
    except OSError as err:
        if err.filename is None:
            raise OSError(err.errno, err.strerror, str(path)) from None
        raise


def write_outputs(run: Run, out: Path, wall_time: float, sample_dt: float = 1e-3,
                  content: TrajectoryContent = TrajectoryContent.REPORT,
                  solution: SolutionPolicy = SolutionPolicy.AUTO) -> dict:
    """Write events.csv, summary.json and trajectory.npz into ``out`` as one run (:mod:`..model.runfolder`).

    With ``solution`` (:class:`SolutionPolicy`) also the dense solution
    (``solution.npz``, ``solution.json``), recorded in the manifest like the
    other files.  Each file is written atomically and the manifest last, so an
    interrupted write leaves a folder that verify and report refuse; results
    derived from a previous run in ``out`` (and its saved solution) are removed.
    """
    sc = run.scenario
    summ = summary(run, wall_time)
    summ["trajectory"] = content.value
    summary_bytes = (json.dumps(summ, indent=2, allow_nan=False, default=_json_default) + "\n").encode()
    npz = trajectory(run, sample_dt, content)
    out.mkdir(parents=True, exist_ok=True)
    with folder_lock(out):  # one writer per folder (the CLI already holds it from before the simulation)
        begin_run(out)  # from here until finish_run the folder is refused as incomplete
        atomic_write(out / "trajectory.npz", npz_chunks(npz))
        atomic_write(out / "events.csv", _events_csv(*broadcasts(run.solution, sc.n_agents)))
        atomic_write(out / "summary.json", summary_bytes)
        names, digests = RUN_FILES, {}
        if keeps_solution(run.solution, solution):
            digests = run.solution.save(out)
            names = (*RUN_FILES, *digests)
        finish_run(out, names, digests)
    return summ


def _json_default(o):
    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, np.floating):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, float) and math.isinf(o):
        return None
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")
