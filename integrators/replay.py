"""The one replay path: a recorded run, simulated again bit for bit.

A run that kept only its event log (long horizons: the dense output would be
gigabytes) can be verified by regenerating its dense output.  That is not an
incidental re-run: every input of the simulation is recorded with the run --
the resolved scenario (random draws done), the resolved solver settings (the
backend that actually ran, never ``auto``), the parameter vector ``p`` -- and
the simulators are deterministic functions of them (no threads, no random
numbers, fixed evaluation order in the generated C), so the replay reproduces
the recorded event log exactly, and this module checks that it does.

Where to hook in (``etdac verify``): when a run folder holds ``solution.npz``
(:meth:`HybridSolution.save`), load it with :meth:`HybridSolution.load`;
otherwise call :func:`replay` with the recorded scenario, settings, ``p`` and
event log, and verify the solution it returns.
"""

from __future__ import annotations


import numpy as np

from ..model.closed_loop import build_closed_loop
from ..model.errors import InputError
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


def replay(scenario, settings: SolverSettings, *, p=None, expected=None, record: Record = Record.DENSE,
           progress=None) -> HybridSolution:
    """Simulate a recorded run again, with its dense output.

    Parameters
    ----------
    scenario : Scenario
        The resolved scenario the run recorded (``summary.json`` ``scenario``,
        read with ``scenario_from_dict``).
    settings : SolverSettings
        The recorded settings (``summary.json`` ``solver``, read with
        ``SolverSettings.from_dict``); their backend must be the one that ran.
    p : array_like, optional
        The recorded parameter vector (``summary.json`` ``parameters.values``);
        it must equal the closed loop's, bit for bit.
    expected : EventLog or sequence of JumpRecord, optional
        The recorded event log; the replay's must be identical.
    record : Record
        What the replay keeps (default: the dense output verification needs).
    progress : callable, optional
        As for :func:`~.hybrid.simulate`.

    Returns
    -------
    HybridSolution

    Raises
    ------
    ReplayMismatch
        ``p`` or the event log differs from the recorded one.
    ValueError
        The recorded backend is ``auto`` (not resolved, so not reproducible).
    """
    if settings.backend is Backend.AUTO:
        raise ValueError("replay needs the backend that ran (the recorded settings name it), not auto")
    cl = build_closed_loop(scenario)
    if p is not None:
        recorded = np.asarray(p, dtype=float).reshape(-1)
        if recorded.shape != cl.system.p_value.shape or not np.array_equal(recorded, cl.system.p_value):
            raise ReplayMismatch("parameters.values", "the recorded parameter vector p differs from the scenario's",
                                 "replay with the scenario the run recorded")
    settings = settings.with_recording(record)
    if settings.backend is Backend.ASYNC:  # events only: the asynchronous kernel keeps no global dense output
        sol = simulate_async(scenario, settings)
    else:
        sol = simulate(cl.system, settings, progress=progress)
    if expected is not None and not same_events(sol.jumps, expected):
        raise ReplayMismatch("events", "the replayed event log differs from the recorded one",
                             "replay with the recorded scenario and settings, on the same etdac build")
    return sol
