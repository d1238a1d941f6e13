"""The termination codes the C loops return, and the ranges C checks again.

One definition on each side of the ctypes boundary: ``loop_codes.h`` in C,
:class:`LoopCode` here and :data:`.settings.STORM_EVENTS_MAX` (the range
Python checks, next to the other settings), checked against each other by
``tests/test_reentrant.py``.  :func:`termination_of` is the only
place that turns a code into a :class:`~.solution.Termination` or an
exception, for both compiled loops: a code it does not know is an error
naming the code, never a memory error.
"""

from __future__ import annotations

import enum

from .solution import Termination

class LoopCode(enum.IntEnum):
    """``Result.termination`` of ``native_loop.c`` / ``async_dac.c`` (the ``LOOP_*`` defines)."""

    REFUSED = -1
    T_FINAL = 0
    STORM = 1
    UNDERFLOW = 2
    MAX_STEPS = 3
    NO_MEMORY = 4
    MEMORY_BUDGET = 5
    INTERRUPTED = 6
    FUNCTION_FAILED = 7


class Interrupted(RuntimeError):
    """A run stopped by a signal whose handler returned (did not raise): the result is incomplete."""


_COMPLETE = {LoopCode.T_FINAL: Termination.REACHED_T_FINAL, LoopCode.STORM: Termination.EVENT_STORM,
             LoopCode.UNDERFLOW: Termination.STEP_SIZE_UNDERFLOW, LoopCode.MAX_STEPS: Termination.MAX_STEPS,
             LoopCode.MEMORY_BUDGET: Termination.MEMORY_BUDGET}


def termination_of(code: int, loop: str) -> Termination:
    """The Termination of a C loop's ``code``; the codes that are no result raise.

    Parameters
    ----------
    code : int
        ``Result.termination`` as the loop left it.
    loop : str
        The loop's name for the messages ("the native event loop", ...).

    Raises
    ------
    ValueError
        REFUSED: C refused settings that Python should have range-checked.
    MemoryError
        NO_MEMORY only: an allocation failed.
    Interrupted
        INTERRUPTED: a signal stopped the loop and its handler did not raise.
    RuntimeError
        FUNCTION_FAILED, or a code this wrapper does not know.
    """
    try:
        known = LoopCode(code)
    except ValueError:
        raise RuntimeError(f"{loop} returned the unknown termination code {code}") from None
    if known in _COMPLETE:
        return _COMPLETE[known]
    if known is LoopCode.REFUSED:
        raise ValueError(f"{loop} refused settings outside their range")
    if known is LoopCode.NO_MEMORY:
        raise MemoryError(f"{loop} could not allocate its buffers")
    if known is LoopCode.INTERRUPTED:
        raise Interrupted(f"{loop} was stopped by a signal; the run is incomplete")
    raise RuntimeError(f"{loop}: a generated function returned an error")
