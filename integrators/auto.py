"""``Backend.AUTO``: the fastest event loop that can give what was asked, and why.

The three loops give the same events (the tests check it); they differ in what
they can record and in what they cost:

* the compiled global loop (``NATIVE``) keeps every step's dense output, but
  its generated C grows with the network and gcc's build time with it, so it
  is used up to :data:`~.hybrid.NATIVE_MAX_INSTRUCTIONS`;
* the asynchronous per-agent kernel (``ASYNC``) costs the same per event for
  any network, needs no model build, but keeps only the event log and grid
  samples, and supports the references of :func:`.async_dac.reference_terms`;
* the Python loop (``PYTHON``) is the readable reference, ~80x slower than the
  compiled one: the last resort, announced with the faster option named.

:func:`choose_backend` returns a :class:`BackendChoice` that says which one was
picked and why, so the CLI can print it and ``summary.json`` records the loop
that actually ran.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

from .hybrid import NATIVE_MAX_INSTRUCTIONS
from .settings import Backend, Record, SolverSettings

if TYPE_CHECKING:
    from ..model.scenario import Scenario
    from ..model.system import HybridSystem

#: CasADi instructions of the DP5 step Function per state component (measured:
#: 196 for the paper's 8 agents, 193 for a 30-agent ring): a model above twice
#: the limit by this estimate is not built just to be measured.
_INSTRUCTIONS_PER_STATE = 190


@dataclass(frozen=True)
class BackendChoice:
    """The loop that will run, what it records, and the one-line reason.

    Attributes
    ----------
    backend : Backend
        Never ``AUTO``.
    record : Record
        ``DENSE`` only where the backend keeps the dense output.
    reason : str
        Why this loop (printed by ``etdac simulate`` unless ``--quiet``).
    notice : str or None
        Set when a slow fallback was taken: the faster option and how to get it.
    """

    backend: Backend
    record: Record
    reason: str
    notice: str | None = None


def async_unsupported(scenario: Scenario) -> str | None:
    """Why the asynchronous kernel cannot run ``scenario``, or None when it can."""
    from .async_dac import UnsupportedReference, mechanism_unsupported, reference_terms
    if mechanism_unsupported(scenario):
        return mechanism_unsupported(scenario)
    try:
        for r in scenario.references:
            reference_terms(r)
    except UnsupportedReference as err:
        return str(err).split(";")[0]
    return None


def _native_size(scenario: Scenario, system: Callable[[], HybridSystem], settings: SolverSettings
                 ) -> tuple[int, str]:
    """The step Function's size in CasADi instructions, and how it is known ("" or "about ")."""
    estimate = _INSTRUCTIONS_PER_STATE * scenario.layout.size
    if estimate > 2 * NATIVE_MAX_INSTRUCTIONS:
        return estimate, "about "
    from .compiled import compile_system
    from .native import step_instructions
    # constructing the CompiledSystem builds no Function; on a warm cache neither does the size
    return step_instructions(compile_system(system(), settings.tableau, settings.events.n_samples)), ""


def choose_backend(scenario: Scenario, system: HybridSystem | Callable[[], HybridSystem], settings: SolverSettings,
                   dense: bool | None = None) -> BackendChoice:
    """Resolve ``settings.backend`` (and, with ``dense=None``, the record) for ``scenario``.

    Parameters
    ----------
    scenario, system : Scenario, HybridSystem or callable
        The scenario and its closed loop's hybrid system, or a function
        building it: it is called only when the size of the compiled model
        must be measured (never for the asynchronous kernel, whose runs
        should not pay for the global CasADi model of 10^3 agents).
    settings : SolverSettings
        ``backend`` (``AUTO`` is resolved), ``tableau``.
    dense : bool or None
        True: the dense output is needed (``verify``, ``--record dense``);
        False: the event log and grid samples suffice (``--record events``);
        None: not said -- dense when the compiled global loop can run, else
        the asynchronous kernel's event log and samples.

    Raises
    ------
    InputError
        An explicit backend that cannot give what was asked (async with dense
        output; async with references outside its family).
    """
    from ..model.errors import InputError
    from .native import compiler
    b = settings.backend
    if b is Backend.ASYNC:
        if dense:
            raise InputError("--record", "dense output is not kept by --backend async (one integrator per "
                             "agent, no global steps)", "use --backend auto or native, or --record events")
        why = async_unsupported(scenario)
        if why:
            raise InputError("--backend", f"async: {why}", "use --backend auto")
        return BackendChoice(b, Record.EVENTS, "asynchronous per-agent integrator (as asked)")
    rec_default = Record.EVENTS if dense is False else Record.DENSE
    if b is not Backend.AUTO:
        return BackendChoice(b, rec_default, f"{b.value} loop (as asked)")
    if compiler() is None:
        return BackendChoice(Backend.PYTHON, rec_default, "Python loop: no C compiler found",
                             "the compiled loop is ~80x faster: install gcc (or set CC)")
    size, about = _native_size(scenario, system if callable(system) else (lambda: system), settings)
    if size <= NATIVE_MAX_INSTRUCTIONS:
        return BackendChoice(Backend.NATIVE, rec_default,
                             f"compiled global loop (step Function of {size:,} instructions)".replace(",", " "))
    too_big = (f"the global model ({about}{size:,} instructions, limit {NATIVE_MAX_INSTRUCTIONS:,}) is too "
               "large to compile in reasonable time").replace(",", " ")
    why_not_async = async_unsupported(scenario)
    if not dense and why_not_async is None:
        return BackendChoice(Backend.ASYNC, Record.EVENTS,
                             f"asynchronous per-agent integrator: {too_big}; it keeps the event log and "
                             "grid samples (verify needs --record dense)")
    if why_not_async is None:
        notice = ("the Python loop is slow on large networks; --record events (or --backend async) runs the "
                  "asynchronous integrator instead (about 200x faster on a 50-agent ring lattice), without dense "
                  "output")
    else:
        notice = f"the Python loop is slow on large networks, and --backend async cannot run this: {why_not_async}"
    return BackendChoice(Backend.PYTHON, rec_default, f"Python loop: {too_big}", notice)
