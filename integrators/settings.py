"""Settings of the hybrid integrator, one frozen group per concern.

:class:`SolverSettings` composes

* :class:`StepControl`: the step-size controller (local error tolerances, step
  bounds), as diffrax's ``stepsize_controller`` or the ``rtol``/``atol``/
  ``max_step``/``first_step`` of scipy's ``solve_ivp``;
* :class:`EventRules`: how events are detected, located and applied (root
  bracket width, sampling of the indicators, simultaneity, mode-switch
  hysteresis, the event-storm rule), as diffrax's ``Event`` and root finder;
* :class:`Budgets`: when a run is stopped before ``t_final`` (steps, memory);
* :class:`Recording`: what a run keeps and how often it reports progress;

plus the two choices of method: the Runge-Kutta pair (``tableau``) and the
implementation of the event loop (``backend``).

Every number of every group reaches C (``native_loop.c``, ``async_dac.c``),
where some size buffers or loops, and settings come back from
``summary.json``, which is untrusted: each group range-checks its own fields
once, in ``__post_init__``, so no path (the CLI, a sweep file, ``from_dict``)
can build settings that C has not been promised.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field, fields
from typing import TYPE_CHECKING, ClassVar

from .tableau import DP5, TABLEAUS, ButcherTableau

#: Largest ``EventSettings.storm_events``: it sizes a ring buffer of ``storm_events + 2`` doubles
#: in C, which checks the same bound (``STORM_EVENTS_MAX`` of ``loop_codes.h``).
STORM_EVENTS_MAX = 10**6

if TYPE_CHECKING:  # settings are imported by the CLI's parser: no CasADi here
    from ..model.system import HybridSystem

#: Version of the nested form written by :meth:`SolverSettings.as_dict`
#: (``summary.json`` ``solver``, the solution sidecar, sweep stores).  Version 1
#: was the flat form of etdac before the settings were grouped; it is refused
#: (one line naming the fix), not guessed at: a run folder is re-simulated in
#: seconds, and a misread setting would reach C.
SCHEMA_VERSION = 2

#: Default memory budget of a run's result: 4 GiB, a sixth of a 24 GB
#: machine, so a handful of runs side by side cannot exhaust it.  The paper
#: scenario needs ~3 kB per step with dense output (20 s: ~0.1 GB).
DEFAULT_MAX_MEMORY = 4 << 30


class Record(enum.Enum):
    """What a run keeps in memory."""

    #: the dense output of every step and the state at every jump (verification needs it).
    DENSE = "dense"
    #: only the complete event log, plus grid samples when ``sample_dt`` is set:
    #: memory that does not grow with the horizon but through the events.
    EVENTS = "events"


class Backend(enum.Enum):
    """Which implementation of the event loop runs."""

    #: this module's loop, calling CasADi Functions from Python.
    PYTHON = "python"
    #: the same algorithm in C (CasADi-generated model code + native_loop.c).
    NATIVE = "native"
    #: native when a C compiler is available, else Python.
    AUTO = "auto"
    #: one integrator per agent (:mod:`.async_dac`): cost per event flat in the
    #: number of agents, for large networks; event log only, needs the scenario.
    ASYNC = "async"


def _check(group: object) -> None:
    """Range-check every field of ``group`` against its class's ``_REAL`` / ``_INT`` tables.

    ``_REAL`` maps a name to ``(lo, hi)``, accepted ``lo < v <= hi``; ``_INT``
    to ``[lo, hi]``; names in ``_OPTIONAL`` may be None.  Booleans are refused
    (``True`` is an int to Python, and never a meaningful tolerance or count).
    """
    optional = getattr(group, "_OPTIONAL", ())
    for name, (lo, hi) in getattr(group, "_REAL", {}).items():
        v = getattr(group, name)
        if v is None and name in optional:
            continue
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or not lo < v <= hi:
            raise ValueError(f"solver setting {name} must be a number in ({lo:g}, {hi:g}], got {v!r}")
    for name, (lo, hi) in getattr(group, "_INT", {}).items():
        v = getattr(group, name)
        if v is None and name in optional:
            continue
        if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
            raise ValueError(f"solver setting {name} must be an integer in [{lo}, {hi}], got {v!r}")


def _group_from_dict(cls, data: object, where: str):
    """``cls(**data)`` for a table of ``cls``'s own fields (missing ones take their defaults)."""
    if not isinstance(data, dict):
        raise ValueError(f"solver settings {where} must be a table, got {type(data).__name__}")
    unknown = set(data) - {f.name for f in fields(cls)}
    if unknown:
        raise ValueError(f"unknown solver settings in {where}: {', '.join(sorted(map(str, unknown)))}")
    return cls(**data)


def _group_as_dict(group) -> dict:
    return {f.name: getattr(group, f.name) for f in fields(group)}


@dataclass(frozen=True)
class StepControl:
    """The step-size controller of the embedded Runge-Kutta pair.

    Attributes
    ----------
    rtol, atol : float
        Local error tolerances: a step is accepted when its error estimate,
        scaled by ``atol + rtol * |x|``, has norm at most 1.
    max_step : float or None
        Largest step in seconds; None means a tenth of the horizon (as
        MATLAB's ode45).  Two crossings of one indicator closer together than
        ``max_step / EventRules.n_samples`` inside one step can be missed (the
        samples see no sign change), so bound it when a guard oscillates.
    first_step : float or None
        Initial step in seconds; chosen automatically (Hairer's rule) when None.
    """

    rtol: float = 1e-12
    atol: float = 1e-12
    max_step: float | None = None
    first_step: float | None = None

    #: accepted ranges ``(lo, hi]``: wide enough for any meaningful run, narrow
    #: enough that nothing read from a tampered file overflows a loop in C.
    _REAL: ClassVar[dict] = {"rtol": (0.0, 1.0), "atol": (0.0, 1e6), "max_step": (0.0, 1e12),
                             "first_step": (0.0, 1e12)}
    _OPTIONAL: ClassVar[tuple] = ("max_step", "first_step")

    def __post_init__(self) -> None:
        _check(self)

    def step_limit(self, t0: float, t_final: float) -> float:
        """The largest step for a run over ``[t0, t_final]``: ``max_step`` or a tenth of the horizon."""
        return self.max_step if self.max_step is not None else (t_final - t0) / 10.0


@dataclass(frozen=True)
class EventRules:
    """How events are detected, located and applied.

    Attributes
    ----------
    root_tol : float
        Width, in seconds, of the final root bracket of every event and mode
        switch (at most 1e-12 s).  The event time reported is the bracket's
        right end, so every firing guard is non-positive there.
    simultaneity : float
        Guards that reach zero within this many seconds after the first one
        fire in the same jump, applied in ascending guard (agent) order.
    switch_tol : float
        A switching function within this distance of zero takes its mode from
        the sign of its time derivative; a mode switch is located where the
        locked sign is violated by more than this.
    n_samples : int
        Indicator samples per step used to detect sign changes (compiled into
        the step function, whose size grows linearly with it).
    storm_window, storm_events : float, int or None
        More than ``storm_events`` jumps within ``storm_window`` seconds end the
        run with ``Termination.EVENT_STORM`` (None: :meth:`storm_limit`).
    """

    root_tol: float = 1e-13
    simultaneity: float = 1e-12
    switch_tol: float = 1e-11
    n_samples: int = 8
    storm_window: float = 1e-9
    storm_events: int | None = None

    _REAL: ClassVar[dict] = {"root_tol": (0.0, 1e-12), "simultaneity": (0.0, 1.0), "switch_tol": (0.0, 1.0),
                             "storm_window": (0.0, 1e6)}
    #: ``storm_events`` sizes a ring buffer in C.
    _INT: ClassVar[dict] = {"n_samples": (1, 64), "storm_events": (1, STORM_EVENTS_MAX)}
    _OPTIONAL: ClassVar[tuple] = ("storm_events",)

    def __post_init__(self) -> None:
        _check(self)

    def storm_limit(self, n_guards: int) -> int:
        """Jumps allowed within ``storm_window``: ``storm_events``, or twice the guards plus eight."""
        return self.storm_events if self.storm_events is not None else 2 * int(n_guards) + 8


@dataclass(frozen=True)
class Budgets:
    """When a run is stopped before ``t_final`` instead of exhausting the machine.

    Attributes
    ----------
    max_steps : int
        A cap on accepted plus rejected steps; the run then ends with
        ``Termination.MAX_STEPS``.
    max_memory : int
        Memory budget in bytes of a run: its recorded result (dense output,
        jumps, event log, grid samples) may take a quarter of it
        (:attr:`result_bytes`); then the run ends with
        ``Termination.MEMORY_BUDGET`` (an event storm slower than
        ``EventRules.storm_window`` grows the result without bound).
    """

    max_steps: int = 50_000_000
    max_memory: int = DEFAULT_MAX_MEMORY

    _INT: ClassVar[dict] = {"max_steps": (1, 10**12), "max_memory": (1 << 16, 1 << 50)}

    def __post_init__(self) -> None:
        _check(self)

    @property
    def result_bytes(self) -> int:
        """Bytes the integrator's own result may take: a quarter of ``max_memory``.

        The rest is for what follows it in the same process: the copy of the
        C buffers into NumPy and the trajectory samples derived from the result
        (about the result's size again), measured on the event storm test.
        """
        return self.max_memory // 4


@dataclass(frozen=True)
class Recording:
    """What a run keeps, and how often it reports progress.

    Attributes
    ----------
    record : Record
        Keep every step's dense output (default) or only the event log.
    sample_dt : float or None
        Also sample the state on the grid ``k * sample_dt`` seconds (from the
        dense output, so as accurate as the steps), e.g. for long runs with
        ``Record.EVENTS``.
    progress_every : int
        Call the progress callback every this many steps.
    """

    record: Record = Record.DENSE
    sample_dt: float | None = None
    progress_every: int = 2000

    _REAL: ClassVar[dict] = {"sample_dt": (1e-12, 1e12)}
    _INT: ClassVar[dict] = {"progress_every": (1, 10**12)}
    _OPTIONAL: ClassVar[tuple] = ("sample_dt",)

    def __post_init__(self) -> None:
        if not isinstance(self.record, Record):
            raise ValueError(f"solver setting record must be a Record, got {self.record!r}")
        _check(self)

    @property
    def dense(self) -> bool:
        """Whether every step's dense output is kept."""
        return self.record is Record.DENSE

    @classmethod
    def from_dict(cls, data: object) -> "Recording":
        if isinstance(data, dict) and "record" in data:
            if not isinstance(data["record"], str) or data["record"] not in {r.value for r in Record}:
                raise ValueError(f"solver setting record must be one of "
                                 f"{', '.join(r.value for r in Record)}, got {data['record']!r}")
            data = {**data, "record": Record(data["record"])}
        return _group_from_dict(cls, data, "recording")

    def as_dict(self) -> dict:
        return {**_group_as_dict(self), "record": self.record.value}


#: The groups of :class:`SolverSettings`, by the key of their table in the nested form.
_GROUPS = {"steps": StepControl, "events": EventRules, "budgets": Budgets, "recording": Recording}


@dataclass(frozen=True)
class SolverSettings:
    """Settings of :func:`.hybrid.simulate` (and of the other loops), one group per concern.

    Attributes
    ----------
    tableau : ButcherTableau
        Embedded Runge-Kutta pair (default DP5: on the paper model as accurate as
        DOP853 at rtol 1e-12 and faster, since most steps end at an event).
    backend : Backend
        Which event loop runs (the Python and the compiled loop: same algorithm,
        same events).
    steps : StepControl
    events : EventRules
    budgets : Budgets
    recording : Recording

    Examples
    --------
    ``SolverSettings(backend=Backend.ASYNC, recording=Recording(Record.EVENTS, sample_dt=1e-3))``;
    derive variants with :func:`dataclasses.replace` on the group that changes.
    """

    tableau: ButcherTableau = DP5
    backend: Backend = Backend.AUTO
    steps: StepControl = field(default_factory=StepControl)
    events: EventRules = field(default_factory=EventRules)
    budgets: Budgets = field(default_factory=Budgets)
    recording: Recording = field(default_factory=Recording)

    def __post_init__(self) -> None:
        if not isinstance(self.tableau, ButcherTableau):
            raise ValueError(f"solver setting tableau must be a ButcherTableau, got {self.tableau!r}")
        if not isinstance(self.backend, Backend):
            raise ValueError(f"solver setting backend must be a Backend, got {self.backend!r}")
        for key, cls in _GROUPS.items():
            if not isinstance(getattr(self, key), cls):
                raise ValueError(f"solver setting {key} must be a {cls.__name__}, got {getattr(self, key)!r}")

    def step_limit(self, system: HybridSystem) -> float:
        """The largest step for ``system``: ``steps.max_step`` or a tenth of its horizon."""
        return self.steps.step_limit(system.t0, system.t_final)

    def with_recording(self, record: Record, sample_dt: float | None = None) -> "SolverSettings":
        """These settings keeping ``record`` (and grid samples every ``sample_dt`` s, when given)."""
        from dataclasses import replace
        rec = replace(self.recording, record=record,
                      sample_dt=self.recording.sample_dt if sample_dt is None else sample_dt)
        return replace(self, recording=rec)

    def as_dict(self) -> dict:
        """The nested JSON form (``summary.json`` ``solver``), with :data:`SCHEMA_VERSION`."""
        d: dict = {"schema": SCHEMA_VERSION, "tableau": self.tableau.name, "backend": self.backend.value}
        for key in _GROUPS:
            group = getattr(self, key)
            d[key] = group.as_dict() if hasattr(group, "as_dict") else _group_as_dict(group)
        return d

    def table_rows(self) -> list[tuple[str, object]]:
        """``(name, JSON value)`` of every setting for a printed table: the method, then each group's fields.

        Field names are unique across the groups, so a table needs no group prefix.
        """
        d = self.as_dict()
        rows = [("tableau", d["tableau"]), ("backend", d["backend"])]
        for key in _GROUPS:
            rows.extend(d[key].items())
        return rows

    @classmethod
    def from_dict(cls, data: object) -> "SolverSettings":
        """Inverse of :meth:`as_dict`; every value is checked (the file is untrusted).

        Raises
        ------
        ValueError
            naming the setting, for a flat table of schema 1 (written by an
            etdac before the settings were grouped), another schema version, an
            unknown key, or a value out of its range.
        """
        if not isinstance(data, dict):
            raise ValueError("solver settings must be a table")
        if "schema" not in data:
            raise ValueError("solver settings are in the flat form of an older etdac (schema 1, before "
                             f"schema {SCHEMA_VERSION}); simulate again with this version")
        if data["schema"] != SCHEMA_VERSION or isinstance(data["schema"], bool):
            raise ValueError(f"solver settings schema {data['schema']!r} is not {SCHEMA_VERSION}, the one this "
                             "etdac reads; simulate again with this version")
        unknown = set(data) - {"schema", "tableau", "backend", *_GROUPS}
        if unknown:
            raise ValueError(f"unknown solver settings: {', '.join(sorted(map(str, unknown)))}")
        name = data.get("tableau", DP5.name)
        if not isinstance(name, str) or name not in TABLEAUS:
            raise ValueError(f"unknown tableau {name!r}; known: {', '.join(TABLEAUS)}")
        backend = data.get("backend", Backend.AUTO.value)
        if not isinstance(backend, str) or backend not in {b.value for b in Backend}:
            raise ValueError(f"solver setting backend must be one of {', '.join(b.value for b in Backend)}, "
                             f"got {backend!r}")
        groups = {}
        for key, group in _GROUPS.items():
            if key in data:
                reader = getattr(group, "from_dict", None)
                groups[key] = reader(data[key]) if reader else _group_from_dict(group, data[key], key)
        return cls(tableau=TABLEAUS[name], backend=Backend(backend), **groups)
