"""The one replay path: a recorded run, simulated again bit for bit.

A run folder without a saved solution (``simulate --solution never``, a
dense run above the size bound, a run that kept only its event log) is
verified by regenerating its dense output.  That is not an incidental
re-run: every input of the simulation is recorded with the run -- the
resolved scenario (random draws done), the resolved solver settings (the
backend that actually ran, never ``auto``), the parameter vector ``p`` -- and
the simulators are deterministic functions of them (no random numbers, fixed
evaluation order in the generated C; the compiled loop's segments, when it
hands its output out in segments, cut the output and never the steps),
so the replay reproduces the recorded event log exactly, and this module
checks that it does, broadcast by broadcast, as the pieces come.

:func:`replay_pieces` is the path; :func:`replay` is its one-piece form.
``etdac verify DIR`` (:mod:`etdac.verify_run`) loads ``solution.npz`` when
the run folder's manifest lists it and replays otherwise.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from ..model.closed_loop import build_closed_loop
from ..model.errors import InputError
from ..model.pvector import ParameterLayout
from .async_dac import simulate_async
from .hybrid import simulate
from .settings import Backend, Record, SolverSettings
from .solution import EventLog, HybridSolution


class ReplayMismatch(InputError):
    """The replayed run differs from the recorded one (other inputs, or another build of the simulator)."""


def _log(jumps) -> EventLog:
    if isinstance(jumps, EventLog):
        return jumps
    counts = [len(r.guards) for r in jumps]
    return EventLog(np.array([r.t for r in jumps], dtype=float), np.array([r.bracket for r in jumps], dtype=float),
                    np.concatenate([[0], np.cumsum(counts)]).astype(np.int64),
                    np.array([g for r in jumps for g in r.guards], dtype=np.int64))


def same_events(a, b) -> bool:
    """Whether two event logs (EventLog or sequences of JumpRecord) are identical, times bit for bit."""
    la, lb = _log(a), _log(b)
    return (la.t.shape == lb.t.shape and np.array_equal(la.t, lb.t) and np.array_equal(la.offsets, lb.offsets)
            and np.array_equal(la.guards, lb.guards))


def firings(jumps) -> tuple[np.ndarray, np.ndarray]:
    """``(agents, times)`` of every guard firing in a jump sequence, in order (what ``events.csv`` lists)."""
    log = _log(jumps)
    owner = np.repeat(np.arange(len(log)), np.diff(log.offsets))
    return log.guards.astype(np.int64), log.t[owner]


class _Matcher:
    """Checks the replay's firings against the recorded ones, piece by piece (bit for bit)."""

    def __init__(self, expected, where: str = "events", first_row: int = 1) -> None:
        self.where, self.first_row = where, first_row
        if expected is None:
            self.agents = None
            return
        if isinstance(expected, tuple) and len(expected) == 2 and isinstance(expected[0], np.ndarray):
            self.agents, self.times = (np.asarray(expected[0], dtype=np.int64), np.asarray(expected[1], dtype=float))
        else:
            self.agents, self.times = firings(expected)
        self.k = 0

    def piece(self, sol: HybridSolution) -> None:
        if self.agents is None:
            return
        a, t = firings(sol.jumps)
        k = self.k
        ra, rt = self.agents[k:k + a.size], self.times[k:k + a.size]
        if ra.size < a.size or not (np.array_equal(ra, a) and np.array_equal(rt, t)):
            m = next((i for i in range(min(ra.size, a.size)) if ra[i] != a[i] or rt[i] != t[i]), min(ra.size, a.size))
            got = f"agent {a[m] + 1} at t = {float(t[m])!r}" if m < a.size else "no broadcast"
            want = f"agent {ra[m] + 1} at t = {float(rt[m])!r}" if m < ra.size else "no broadcast"
            raise ReplayMismatch(self.where, f"row {self.first_row + k + m} is {want} but the replayed event log has "
                                 f"{got}: the replay does not reproduce the recorded run",
                                 "the folder does not come from this scenario and solver (or from this etdac "
                                 "build); simulate again")
        self.k += a.size

    def finish(self) -> None:
        if self.agents is not None and self.k != self.agents.size:
            raise ReplayMismatch(self.where, f"has {self.agents.size} broadcasts after the initial ones, the replay "
                                 f"{self.k}", "the folder does not come from this scenario and solver; simulate again")


def replay_pieces(scenario, settings: SolverSettings, *, closed_loop=None, p=None, expected=None,
                  segment: float | None = None, record: Record = Record.DENSE, progress=None,
                  expected_at: tuple = ("events", 1)) -> Iterator[HybridSolution]:
    """Simulate a recorded run again, piece by piece, as it was simulated.

    Parameters
    ----------
    scenario : Scenario
        The resolved scenario the run recorded (``summary.json`` ``scenario``).
    settings : SolverSettings
        The recorded settings (``summary.json`` ``solver``); their backend must
        be the one that ran.
    closed_loop : ClosedLoop, optional
        ``build_closed_loop(scenario)`` when the caller has it already.
    p : array_like, optional
        The recorded parameter vector (``summary.json`` ``parameters.values``);
        it must equal the closed loop's, bit for bit.
    expected : EventLog, sequence of JumpRecord or (agents, times) arrays, optional
        The recorded firings after t = 0 (0-based agents); the replay's must be
        identical, checked as each piece arrives.
    segment : float or None
        Hand the replay out in dense pieces of ``segment`` seconds
        (:func:`.segments.simulate_segments`, compiled loop only: memory does
        not grow with the horizon, and the steps are those of one piece); None
        replays in one piece.
    record : Record
        What a one-piece replay keeps (default: the dense output verification
        needs; segments are always dense, the asynchronous kernel never is).
    progress : callable, optional
        As for :func:`~.hybrid.simulate`.
    expected_at : (str, int)
        Where ``expected`` was read and the row of its first firing, for the
        message of a mismatch (``etdac verify``: ``events.csv``, row n + 2).

    Yields
    ------
    HybridSolution
        The pieces in time order (hybrid index continued across them).

    Raises
    ------
    ReplayMismatch
        ``p`` or the event log differs from the recorded one.
    ValueError
        The recorded backend is ``auto`` (not resolved, so not reproducible),
        or segments were asked of a loop that does not run in segments.
    """
    if settings.backend is Backend.AUTO:
        raise ValueError("replay needs the backend that ran (the recorded settings name it), not auto")
    if segment is not None and settings.backend is not Backend.NATIVE:
        raise ValueError(f"only the compiled loop hands its output out in segments; the recorded backend is "
                         f"{settings.backend.value}")
    if p is not None:
        # the closed loop's system.p_value, from the scenario alone: the async kernel needs no closed loop
        p_value = ParameterLayout.of(scenario).values(scenario)
        recorded = np.asarray(p, dtype=float).reshape(-1)
        if recorded.shape != p_value.shape or not np.array_equal(recorded, p_value):
            raise ReplayMismatch("parameters.values", "the recorded parameter vector p differs from the scenario's",
                                 "replay with the scenario the run recorded")
    match = _Matcher(expected, *expected_at)
    if settings.backend is Backend.ASYNC:  # events only: the asynchronous kernel keeps no global dense output
        pieces = iter([simulate_async(scenario, settings.with_recording(Record.EVENTS))])
    else:
        cl = closed_loop if closed_loop is not None else build_closed_loop(scenario)
        if segment is not None:
            from .segments import simulate_segments
            pieces = simulate_segments(cl.system, settings, segment, progress=progress)
        else:
            pieces = iter([simulate(cl.system, settings.with_recording(record), progress=progress)])
    for piece in pieces:
        match.piece(piece)
        yield piece
    match.finish()


def replay(scenario, settings: SolverSettings, *, p=None, expected=None, record: Record = Record.DENSE,
           progress=None) -> HybridSolution:
    """Simulate a recorded run again in one piece, with its dense output (:func:`replay_pieces`, no segments).

    Returns
    -------
    HybridSolution

    Raises
    ------
    ReplayMismatch
        ``p`` or the event log differs from the recorded one.
    ValueError
        The recorded backend is ``auto``.
    """
    (sol,) = replay_pieces(scenario, settings, p=p, expected=expected, record=record, progress=progress)
    return sol
