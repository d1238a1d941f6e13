"""A run as a sequence of time segments, and a stored run as a sequence of chunks.

Streaming verification consumes a solution piece by piece so that memory does
not grow with the horizon.  :func:`simulate_segments` runs the compiled loop
on consecutive segments ``[t_k, t_k + L]``, each resumed from the previous
one's final time and state; :func:`chunks` cuts a stored
:class:`HybridSolution` into pieces of at most ``steps`` steps.  Both yield
ordinary :class:`HybridSolution` objects (hybrid index ``j`` continued across
pieces), so every consumer handles a piece as it would a whole run.

A segment boundary behaves as a time event of the loop: the last step of a
segment is shortened to end on the boundary, guards at or within
``simultaneity`` of zero there fire (the ``t_final`` rule), and the next
segment re-determines the modes and starts with the previous segment's
largest of its last two step sizes.  A segmented run is therefore a valid
solution of the same accuracy, but not bit for bit the unsegmented one (event
times of this closed loop are chaotic after ~0.4 s); compare runs with the same
segment length.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator

import numpy as np

from .solution import EventLog, HybridSolution, JumpRecord

#: Default segment length in seconds: ~7 000 steps of the paper scenario late in a long run.
SEGMENT_S = 1.0


def _shift(sol: HybridSolution, j0: int) -> HybridSolution:
    """``sol`` with its hybrid index continued from ``j0`` jumps."""
    if j0 == 0:
        return sol
    jumps = tuple(JumpRecord(r.t, r.j + j0, r.guards, r.where, r.values, r.bracket) for r in sol.jumps)
    return dataclasses.replace(sol, j=sol.j + j0, jumps=jumps, samples_j=sol.samples_j + j0)


def simulate_segments(system, settings, length: float = SEGMENT_S, *, progress=None) -> Iterator[HybridSolution]:
    """Simulate ``system`` in consecutive segments of ``length`` seconds with the compiled loop.

    Parameters
    ----------
    system : HybridSystem
    settings : SolverSettings
        ``record`` is forced to dense (the consumer drops each piece after use).
    length : float
        Segment length in seconds (> 0).
    progress : callable, optional

    Yields
    ------
    HybridSolution
        One per segment, in time order; the last one ends at ``t_final`` or
        with the run's early termination.
    """
    from .compiled import compile_system
    from .hybrid import time_events
    from .native import native_model
    from .settings import Record

    if not (length > 0 and np.isfinite(length)):
        raise ValueError(f"segment length must be a finite number of seconds > 0, got {length!r}")
    model = native_model(compile_system(system, settings.tableau, settings.events.n_samples))
    tev_all = np.array(time_events(system))
    t, x, j0, first = float(system.t0), system.x0, 0, settings.steps.first_step
    settings = settings.with_recording(Record.DENSE)
    while True:
        t_b = min(t + length, float(system.t_final))
        if system.t_final - t_b < 1e-3 * length:
            t_b = float(system.t_final)
        tev = np.append(tev_all[(tev_all > t) & (tev_all < t_b)], t_b)
        steps = dataclasses.replace(settings.steps, first_step=first)
        seg = model.run(system, dataclasses.replace(settings, steps=steps), tev, progress, start=(t, x))
        seg = _shift(seg, j0)
        yield seg
        if not seg.termination.success or t_b >= system.t_final:
            return
        j0 += len(seg.jumps)
        t, x = t_b, seg.x_end
        if seg.n_steps:
            first = float(seg.h[-2:].max())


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
