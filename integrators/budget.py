"""The memory a run's recording takes: the messages of a budget termination, and the estimate before integrating.

Budgets are in bytes (``--max-memory SIZE``, binary units: ``4G`` = 4 GiB);
the integrators' own result may take a quarter of it
(:attr:`~.settings.Budgets.result_bytes`).
"""

from __future__ import annotations

from .settings import Record, SolverSettings
from .solution import Termination


def size_text(nbytes: float) -> str:
    """A byte count as people read it, in the binary units ``--max-memory`` takes (``4G`` = 4 GiB): ``"412 MiB"``."""
    for unit, scale in (("TiB", 2.0 ** 40), ("GiB", 2.0 ** 30), ("MiB", 2.0 ** 20), ("KiB", 2.0 ** 10)):
        if nbytes >= scale:
            return f"{nbytes / scale:.3g} {unit}"
    return f"{nbytes:.0f} B"


def ended(sol) -> str:
    """Why the run ``sol`` (a HybridSolution) ended, in one line (:func:`termination_message`)."""
    return termination_message(sol.termination, sol.settings, sol.t_end)


def termination_message(termination: Termination, settings: SolverSettings, t_end: float) -> str:
    """Why a run ended, in one line with the sizes and the option that changes them.

    The :class:`Termination` values are fixed texts; a run that hit a budget
    also says at what time, how large the budget was, and what to change
    (``--max-memory``, ``--max-steps``, ``--record events``).
    """
    if termination is Termination.MEMORY_BUDGET:
        b = settings.budgets
        twice = f"{2 * b.max_memory >> 30}G" if 2 * b.max_memory >= 1 << 30 else f"{max(2 * b.max_memory >> 20, 1)}M"
        alt = ("" if settings.recording.record is Record.EVENTS else
               ", or keep only the event log (--record events; verified while it runs with --verify)")
        return (f"memory budget exhausted at t = {t_end:g} s: the recorded result "
                f"({settings.recording.record.value}) reached its share {size_text(b.result_bytes)} of --max-memory "
                f"{size_text(b.max_memory)}; raise --max-memory (e.g. --max-memory {twice})"
                + alt)
    if termination is Termination.MAX_STEPS:
        return (f"step budget exhausted at t = {t_end:g} s: {settings.budgets.max_steps} step attempts "
                f"(raise it with --max-steps)")
    return termination.value
