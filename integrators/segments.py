"""A running simulation handed out in segments, and a stored run as a sequence of chunks.

Streaming verification consumes a solution piece by piece so that memory does
not grow with the horizon.  :func:`simulate_segments` runs the compiled loop
once over the whole horizon and takes its output from it every ``length``
seconds of simulated time (``NativeModel.run(chunk_dt=...)``): the loop cuts
its tables between two passes, never inside a step, so segmentation is an
output concern only -- the steps and events are those of the same run without
segments, bit for bit, whatever the segment length.  :func:`chunks` cuts a
stored :class:`HybridSolution` into pieces of at most ``steps`` steps.  Both
yield ordinary :class:`HybridSolution` objects (hybrid index ``j`` continued
across pieces), so every consumer handles a piece as it would a whole run.

The loop runs in a thread of its own (the C code holds no Python lock, so it
uses a second core) while the consumer works on the previous segments: at most
:data:`AHEAD` segments wait, so memory stays bounded by a few segments.
"""

from __future__ import annotations

import ctypes
import dataclasses
import queue
import threading
from collections.abc import Iterator

import numpy as np

from .solution import EventLog, HybridSolution

#: Default segment length in seconds: ~7 000 steps of the paper scenario late in a long run.
SEGMENT_S = 1.0

#: Segments the loop may run ahead of their consumer before it waits.
AHEAD = 2


def simulate_segments(system, settings, length: float = SEGMENT_S, *, progress=None) -> Iterator[HybridSolution]:
    """Simulate ``system`` with the compiled loop, handing its dense output out in segments of ``length`` seconds.

    Parameters
    ----------
    system : HybridSystem
    settings : SolverSettings
        ``record`` is forced to dense (the consumer drops each piece after use).
    length : float
        Segment length in seconds (> 0); it changes where the output is cut, never the run.
    progress : callable, optional
        Called (from the loop's thread) as for :func:`~.hybrid.simulate`.

    Yields
    ------
    HybridSolution
        One per segment, in time order, each from the end of the step that
        passed the previous segment time to the end of the step that passes
        the next one; the last one ends at ``t_final`` or with the run's early
        termination.  Closing the generator early stops the loop.
    """
    from .compiled import compile_system
    from .hybrid import time_events
    from .native import RunStopped, native_model
    from .settings import Record

    if not (length > 0 and np.isfinite(length)):
        raise ValueError(f"segment length must be a finite number of seconds > 0, got {length!r}")
    settings = settings.with_recording(Record.DENSE)
    model = native_model(compile_system(system, settings.tableau, settings.events.n_samples))
    tev = np.array(time_events(system))   # the whole run's, as hybrid.simulate passes them
    pieces: queue.Queue = queue.Queue(AHEAD)
    stop = ctypes.c_int(0)   # read by the C loop itself (no interpreter lock) and by the callbacks

    def put(item) -> None:
        while not stop.value:
            try:
                pieces.put(item, timeout=0.05)
                return
            except queue.Full:
                continue

    def loop() -> None:
        try:
            put((True, model.run(system, settings, tev, progress, chunk_dt=float(length),
                                 on_chunk=lambda piece: put((True, piece)), stop=stop)))
            put((False, None))
        except RunStopped:
            pass
        except BaseException as err:  # noqa: BLE001 - handed to the consumer's thread and raised there
            put((False, err))

    worker = threading.Thread(target=loop, name="etdac-loop", daemon=True)
    worker.start()
    try:
        while True:
            more, item = pieces.get()
            if not more:
                if item is not None:
                    raise item
                return
            yield item
    finally:
        stop.value = 1
        worker.join()


def chunks(sol: HybridSolution, steps: int = 20000) -> Iterator[HybridSolution]:
    """Consecutive pieces of a stored run of at most ``steps`` steps each.

    Piece ``[a, b)`` holds the jumps with ``j[a-1] < j <= j[b-1]`` (those
    between its steps); jumps after the last step go to the last piece.
    """
    if not sol.has_dense:
        raise ValueError("only a run with dense output can be cut into chunks")
    if isinstance(sol.jumps, EventLog):
        raise ValueError("a dense run keeps its jumps as records")
    n = sol.n_steps
    bounds = list(range(0, n, steps)) + [n] if n else [0, 0]
    jj = np.array([r.j for r in sol.jumps], dtype=np.int64)
    t_prev, x_prev, j_lo = sol.t_start, sol.x_start, 0
    for a, b in zip(bounds[:-1], bounds[1:]):
        last = b == n
        j_hi = np.iinfo(np.int64).max if last else int(sol.j[b - 1])
        sel = np.flatnonzero((jj > j_lo) & (jj <= j_hi))
        t_end = sol.t_end if last else float(sol.t0[b - 1] + sol.h[b - 1])
        x_end = sol.x_end if last else sol.evaluate_step(b - 1, 1.0)
        sm = (sol.samples_t >= t_prev) & ((sol.samples_t < t_end) | last)
        yield dataclasses.replace(
            sol, t0=sol.t0[a:b], h=sol.h[a:b], y0=sol.y0[a:b], G=sol.G[a:b], j=sol.j[a:b], phase=sol.phase[a:b],
            mode=sol.mode[a:b], jumps=tuple(sol.jumps[k] for k in sel), t_start=t_prev, t_end=t_end,
            x_start=x_prev, x_end=x_end, samples_t=sol.samples_t[sm], samples_j=sol.samples_j[sm],
            samples_x=sol.samples_x[sm] if sol.samples_x.size else sol.samples_x)
        t_prev, x_prev, j_lo = t_end, x_end, j_hi


def concatenate(pieces: list) -> HybridSolution:
    """One stored run from consecutive dense pieces (the inverse of :func:`chunks`, e.g. for tests)."""
    if not pieces:
        raise ValueError("nothing to concatenate")
    first, last = pieces[0], pieces[-1]
    cat = lambda name: np.concatenate([getattr(p, name) for p in pieces])  # noqa: E731
    return dataclasses.replace(
        last, t0=cat("t0"), h=cat("h"), y0=cat("y0"), G=cat("G"), j=cat("j"), phase=cat("phase"), mode=cat("mode"),
        jumps=tuple(r for p in pieces for r in p.jumps), t_start=first.t_start, x_start=first.x_start,
        samples_t=cat("samples_t"), samples_j=cat("samples_j"),
        samples_x=np.concatenate([p.samples_x.reshape(-1, first.y0.shape[1]) for p in pieces]))
