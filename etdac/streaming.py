"""Simulate and verify in one pass (streaming), and write a verification's files.

``etdac simulate --verify`` and ``etdac verify SCENARIO.toml`` use
:func:`simulate_verified`: the compiled loop hands its dense output out in
segments while it runs (:mod:`etdac.integrators.segments`; the cuts are in the
output, not in the steps, so the run is the one ``simulate`` makes, bit for
bit), each segment is verified (:class:`~etdac.verification.StreamVerifier`)
and dropped, and only the event log (arrays, 40 bytes per broadcast) and the
grid samples are kept, so that the run folder can still be written.  Memory
does not grow with the horizon beyond the event log.
"""

from __future__ import annotations

import dataclasses
import os
import time
from pathlib import Path

import numpy as np

from .integrators.hybrid import resolve_backend
from .integrators.settings import Backend, Record
from .integrators.solution import EventLog, HybridSolution, SolverStats, event_log
from .run import Run, atomic_write


class _Collector:
    """Keeps the event log and the grid samples of the segments it sees."""

    def __init__(self) -> None:
        self.t, self.br, self.count, self.guards = [], [], [], []
        self.st, self.sj, self.sx = [], [], []
        self.stats = SolverStats()
        self.last = None

    def __call__(self, seg: HybridSolution) -> None:
        log = event_log(seg.jumps)     # a streamed segment's jumps are arrays already
        self.t.append(np.asarray(log.t, dtype=float))
        self.br.append(np.asarray(log.bracket, dtype=float))
        self.count.append(np.diff(log.offsets).astype(np.int64))
        self.guards.append(np.asarray(log.guards[log.offsets[0]:log.offsets[-1]], dtype=np.int64))
        self.st.append(seg.samples_t)
        self.sj.append(seg.samples_j)
        self.sx.append(seg.samples_x)
        for k, v in seg.stats.as_dict().items():
            cur = getattr(self.stats, k)
            setattr(self.stats, k, max(cur, v) if k == "max_root_bracket" else cur + v)
        self.last = seg

    def solution(self, system, settings, first_x) -> HybridSolution:
        seg = self.last
        cat = lambda parts, dtype=float: np.concatenate(parts).astype(dtype) if parts else np.zeros(0, dtype)  # noqa: E731
        counts = cat(self.count, np.int64)
        log = EventLog(cat(self.t), cat(self.br), np.concatenate([[0], np.cumsum(counts)]).astype(np.int64),
                       cat(self.guards, np.int64))
        nx = system.n_state
        sx = np.concatenate(self.sx).reshape(-1, nx) if self.sx else np.zeros((0, nx))
        empty = np.zeros(0)
        return HybridSolution(
            t0=empty, h=empty, y0=np.zeros((0, nx)), G=np.zeros((0, nx, 1)), j=np.zeros(0, dtype=np.int64),
            phase=np.zeros(0, dtype=np.int64), mode=np.zeros((0, system.n_modes), dtype=np.int8), jumps=log,
            t_start=float(system.t0), t_end=seg.t_end, x_start=np.array(first_x, dtype=float), x_end=seg.x_end,
            termination=seg.termination, stats=self.stats, settings=settings,
            state_names=seg.state_names, guard_names=seg.guard_names, samples_t=cat(self.st),
            samples_j=cat(self.sj, np.int64), samples_x=sx)


def _glibc(name: str):
    try:
        import ctypes
        return getattr(ctypes.CDLL(None), name)  # glibc; elsewhere there is nothing to call
    except (OSError, AttributeError):
        return None


_TRIM, _MALLOPT = _glibc("malloc_trim"), _glibc("mallopt")

#: glibc's trim and mmap thresholds while streamed runs trim the heap themselves (:func:`hold_freed_memory`).
HOLD_BYTES = 64 * 2 ** 20


def hold_freed_memory() -> None:
    """Let glibc keep up to :data:`HOLD_BYTES` of freed memory (``mallopt``), which :class:`HeapTrimmer`
    gives back.

    By default glibc maps a large array afresh and unmaps it when it is freed
    (above its adaptive mmap threshold), and returns the free top of an arena
    at every free above its trim threshold; a segment's arrays (~10 MB each)
    then fault their pages in again in every segment.  Measured over the 300 s
    paper run (benchmarks/RESULTS.md, the long run's Python side): 766 000-818 000
    minor faults by default, 478 000-578 000 with both thresholds at 64 MB,
    about 1.1 s less system time.  Process-wide (a
    streamed run's process: a command, a sweep worker, the forked long run of
    ``etdac paper``); :func:`simulate_verified` trims once more at its end, so
    what a worker holds between runs stays small.
    """
    if _MALLOPT is not None:
        _MALLOPT(-1, HOLD_BYTES)   # M_TRIM_THRESHOLD
        _MALLOPT(-3, HOLD_BYTES)   # M_MMAP_THRESHOLD


def release_freed_memory() -> None:
    """Return the heap freed by the last segment to the system (glibc ``malloc_trim``).

    A segment's dense output and the verifier's node evaluations (tens of MB)
    are freed after each segment, but glibc keeps the freed pages, and their
    fragments are reused unevenly, so the peak RSS of a streamed run grew with
    the horizon (sweep rows verified over 30 / 100 / 300 s: 131 / 210 / 319 MB)
    although the live data do not (tracemalloc: ~4 MB after 40 s).  Trimming
    after every 1 s segment costs a few ms and keeps the RSS flat (measured:
    72-77 MB over a 60 s run, 103-128 MB without).
    """
    if _TRIM is not None:
        _TRIM(0)


#: A streamed run trims its heap when its resident size exceeds the size after the last trim by this.
TRIM_MARGIN = 16 * 2 ** 20


def _resident_bytes() -> int | None:
    """This process's resident set size (Linux ``/proc/self/statm``; None elsewhere)."""
    try:
        with open("/proc/self/statm", "rb") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError, IndexError):
        return None


class HeapTrimmer:
    """:func:`release_freed_memory` after a segment only once the resident size grew by :data:`TRIM_MARGIN`.

    A trim returns every free page, and the next segment's arrays fault them
    in again; a trim itself took 1.2 ms per 1 s segment (0.36 s over the
    300 s paper run).  Trimming when the resident size is 16 MB above its
    level after the last trim trims 5 times in 60 s and keeps the peak within
    a few % of trimming after every segment (300 s: 300-312 MB against
    299-309 MB; never trimming, 340 MB and growing with the horizon).  Without
    ``/proc`` every segment trims.
    """

    def __init__(self, margin: int = TRIM_MARGIN) -> None:
        self.margin, self.limit = margin, -1

    def __call__(self) -> None:
        rss = _resident_bytes()
        if rss is None or rss > self.limit:
            release_freed_memory()
            after = _resident_bytes()
            self.limit = -1 if after is None else after + self.margin


def simulate_verified(scenario, settings, verify_settings=None, *, segment: float = 1.0, progress=None):
    """Simulate ``scenario`` and verify it in one streaming pass.

    Returns ``(run, report)``: ``run.solution`` keeps the event log and the
    grid samples (``settings.recording.sample_dt``) only.  Needs the compiled loop; for
    ``--backend async`` (no dense output) the run is simulated whole and the
    checks that need only the event log and the samples run on it.
    """
    from .model.closed_loop import build_closed_loop
    from .verification import ScenarioLoop, verify, verify_stream
    if settings.backend is Backend.ASYNC:
        # event log and grid samples only: the checks read the scenario, never the global closed loop
        from .run import run_scenario
        run = run_scenario(scenario, settings, progress)
        return run, verify(run.solution, ScenarioLoop(scenario), settings=verify_settings)
    cl = build_closed_loop(scenario)
    backend = resolve_backend(settings.backend, cl.system, settings.tableau)
    w0 = time.perf_counter()
    if backend is not Backend.NATIVE:
        from .model.errors import InputError
        raise InputError("--backend", "streaming verification needs the compiled loop (a C compiler)",
                         "install gcc, or simulate with --record dense and verify the stored run")
    settings = dataclasses.replace(settings, backend=backend).with_recording(Record.EVENTS)
    keep, trim = _Collector(), HeapTrimmer()
    hold_freed_memory()

    def on_piece(seg: HybridSolution) -> None:
        keep(seg)
        trim()

    try:
        report = verify_stream(cl, settings, verify_settings, segment=segment, on_piece=on_piece, progress=progress)
    finally:   # also after a failed or stopped run: what a sweep worker keeps between runs stays small
        release_freed_memory()
    keep.stats.wall_time = time.perf_counter() - w0
    return Run(scenario, cl, keep.solution(cl.system, settings, cl.system.x0), settings), report


def build_shared(scenario, settings=None) -> None:
    """Build what every run of ``scenario``'s structure shares, once per process, before forking another run.

    The closed loop's expressions, the compiled loop and the verification
    kernel are kept per structure (whatever the horizon or the values):
    ``etdac paper`` builds them
    before it forks its long run (:mod:`etdac.background`), which then finds
    them (the main run needs the same, so nothing is built that would not be).
    Only for the compiled loop: the asynchronous kernel builds none of it.
    """
    from .integrators.compiled import compile_system
    from .integrators.native import native_model
    from .integrators.settings import SolverSettings
    from .model.closed_loop import build_closed_loop
    from .verification.kernel import check_kernel
    settings = settings or SolverSettings()
    cl = build_closed_loop(scenario)
    if resolve_backend(settings.backend, cl.system, settings.tableau) is not Backend.NATIVE:
        return
    native_model(compile_system(cl.system, settings.tableau, settings.events.n_samples))
    check_kernel(cl)


def simulate_and_verify(sc, settings, out: Path, stages, args, dense: bool | None):
    """``etdac simulate --verify``: the run folder plus ``verification.json`` and ``windows.npz``.

    With ``--record events`` on the compiled loop the run is verified segment by
    segment while it is simulated (:func:`simulate_verified`); otherwise it is
    simulated as usual and the stored run is verified (event-log runs, e.g.
    ``--backend async``, get the checks that need only the event log and samples).
    """
    from .cli_common import simulate_and_write
    from .run import SolutionPolicy, TrajectoryContent, add_derived, write_outputs
    from .verification import VerifySettings, verify
    vs = VerifySettings(window_s=args.window_s)
    content = TrajectoryContent(args.trajectory)
    if dense is None and resolve_backend(settings.backend) is Backend.NATIVE:
        from .run import choose   # no --record: dense only when its estimate fits the budget, else stream
        choice = choose(sc, settings, None)[2]
        if choice.backend is Backend.NATIVE:     # (a large network: the asynchronous kernel, stored path)
            if choice.record is Record.EVENTS:
                import sys
                print(f"etdac: note: {choice.notice}", file=sys.stderr)
            dense = choice.record is Record.DENSE   # decided: the stored path does not probe again
    if dense is False and resolve_backend(settings.backend) is Backend.NATIVE:
        with stages.stage("simulate + verify"):
            run, report = simulate_verified(sc, settings.with_recording(Record.EVENTS, args.sample_dt), vs)
        with stages.stage("write"):
            write_outputs(run, out, stages.times["simulate + verify"], sample_dt=args.sample_dt, content=content)
    else:
        run, _ = simulate_and_write(sc, settings, out, stages, args.quiet, dense, args.sample_dt, content,
                                    SolutionPolicy(args.solution))
        with stages.stage("verify"):
            from .model.closed_loop import build_closed_loop
            from .verification import ScenarioLoop
            # without dense output (--backend async, --record events) the checks need only the scenario
            loop = run.closed_loop or (build_closed_loop(sc) if run.solution.has_dense else ScenarioLoop(sc))
            report = verify(run.solution, loop, settings=vs)
    add_derived(out, write_verification(out, report))
    return run, report


def write_verification(out: Path, report, junit: Path | None = None, required: tuple | None = None) -> list:
    """``verification.json`` and, when the report has windows, ``windows.npz`` (atomically); returns the
    files written into ``out`` (for the run folder's manifest)."""
    out.mkdir(parents=True, exist_ok=True)
    written = []
    if report.windows is not None:
        atomic_write(out / "windows.npz", report.windows.to_npz_bytes())
        written.append(out / "windows.npz")
    atomic_write(out / "verification.json", report.to_json() + "\n")
    written.append(out / "verification.json")
    if junit is not None:
        junit.parent.mkdir(parents=True, exist_ok=True)
        atomic_write(junit, (report.to_junit(required=required) if required is not None else report.to_junit())
                     + "\n")
    return written
