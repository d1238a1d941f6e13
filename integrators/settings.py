"""Settings of the hybrid integrator: tolerances, event semantics, loop and record choices."""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

from .tableau import DOP853, DP5, TABLEAUS, ButcherTableau

if TYPE_CHECKING:  # settings are imported by the CLI's parser: no CasADi here
    from ..model.system import HybridSystem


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


#: Accepted ranges ``(lo, hi]`` of the real settings (seconds or tolerances).
#: Wide enough for any meaningful run, narrow enough that nothing read from a
#: tampered summary.json overflows a size or a loop in C.
_REAL_RANGES = {"rtol": (0.0, 1.0), "atol": (0.0, 1e6), "root_tol": (0.0, 1e-12), "simultaneity": (0.0, 1.0),
                "switch_tol": (0.0, 1.0), "max_step": (0.0, 1e12), "first_step": (0.0, 1e12),
                "storm_window": (0.0, 1e6), "sample_dt": (1e-12, 1e12)}
#: Accepted ranges ``[lo, hi]`` of the integer settings.  ``n_samples`` is
#: compiled into the step function (its size grows linearly with it);
#: ``storm_events`` sizes a ring buffer in C.
_INT_RANGES = {"n_samples": (1, 64), "max_steps": (1, 10**12), "storm_events": (1, 10**6),
               "progress_every": (1, 10**12), "max_memory": (1 << 16, 1 << 50)}

#: Default memory budget of a run's result: 4 GiB, a sixth of a 24 GB
#: machine, so a handful of runs side by side cannot exhaust it.  The paper
#: scenario needs ~3 kB per step with dense output (20 s: ~0.1 GB).
DEFAULT_MAX_MEMORY = 4 << 30


@dataclass(frozen=True)
class SolverSettings:
    """Settings of :func:`simulate`.

    Attributes
    ----------
    tableau : ButcherTableau
        Embedded Runge-Kutta pair (default DP5: on the paper model as accurate as
        DOP853 at rtol 1e-12 and faster, since most steps end at an event).
    rtol, atol : float
        Local error tolerances of the step-size control.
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
        Indicator samples per step used to detect sign changes.
    max_step : float or None
        Largest step in seconds; None means a tenth of the horizon (as
        MATLAB's ode45).  Two crossings of one indicator closer together than
        ``max_step / n_samples`` inside one step can be missed (the samples
        see no sign change), so bound it when a guard oscillates.
    first_step : float or None
        Initial step; chosen automatically when None.
    max_steps : int
        Step budget: a cap on accepted plus rejected steps; the run then ends
        with ``Termination.MAX_STEPS``.
    max_memory : int
        Memory budget in bytes of a run: its recorded result (dense output,
        jumps, event log, grid samples) may take a quarter of it
        (:attr:`result_budget`); then the run ends with
        ``Termination.MEMORY_BUDGET`` instead of exhausting the machine (an
        event storm slower than ``storm_window`` grows the result without
        bound).
    storm_window, storm_events : float, int or None
        More than ``storm_events`` jumps within ``storm_window`` seconds end the
        run with ``Termination.EVENT_STORM`` (None: twice the number of guards
        plus eight).
    progress_every : int
        Call the progress callback every this many steps.
    backend : Backend
        Python or compiled event loop (same algorithm, same events).
    record : Record
        Keep every step's dense output (default) or only the event log.
    sample_dt : float or None
        Also sample the state on the grid ``k * sample_dt`` (from the dense
        output, so as accurate as the steps), e.g. for long runs with
        ``Record.EVENTS``.
    """

    tableau: ButcherTableau = DP5
    rtol: float = 1e-12
    atol: float = 1e-12
    root_tol: float = 1e-13
    simultaneity: float = 1e-12
    switch_tol: float = 1e-11
    n_samples: int = 8
    max_step: float | None = None
    first_step: float | None = None
    max_steps: int = 50_000_000
    max_memory: int = DEFAULT_MAX_MEMORY
    storm_window: float = 1e-9
    storm_events: int | None = None
    progress_every: int = 2000
    backend: Backend = Backend.AUTO
    record: Record = Record.DENSE
    sample_dt: float | None = None

    def __post_init__(self) -> None:
        # Every number here reaches C (native_loop.c, async_dac.c) and sizes
        # buffers or loops there; settings also come back from summary.json,
        # which is untrusted, so each one is range-checked, not just typed.
        for name, (lo, hi) in _REAL_RANGES.items():
            v = getattr(self, name)
            if v is None and name in ("max_step", "first_step", "sample_dt"):
                continue
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) \
                    or not lo < v <= hi:
                raise ValueError(f"solver setting {name} must be a number in ({lo:g}, {hi:g}], got {v!r}")
        if self.root_tol > 1e-12:
            raise ValueError("solver setting root_tol must be at most 1e-12 s (the documented event accuracy)")
        for name, (lo, hi) in _INT_RANGES.items():
            v = getattr(self, name)
            if v is None and name == "storm_events":
                continue
            if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
                raise ValueError(f"solver setting {name} must be an integer in [{lo}, {hi}], got {v!r}")
        if not isinstance(self.backend, Backend):
            raise ValueError(f"solver setting backend must be a Backend, got {self.backend!r}")
        if not isinstance(self.record, Record):
            raise ValueError(f"solver setting record must be a Record, got {self.record!r}")

    @classmethod
    def from_dict(cls, data: dict) -> "SolverSettings":
        """Inverse of :meth:`as_dict` (the form stored in summary.json)."""
        if not isinstance(data, dict):
            raise ValueError("solver settings must be a table")
        d = dict(data)
        name = d.pop("tableau", DOP853.name)
        if not isinstance(name, str) or name not in TABLEAUS:
            raise ValueError(f"unknown tableau {name!r}; known: {', '.join(TABLEAUS)}")
        unknown = set(d) - set(cls.__dataclass_fields__)
        if unknown:
            raise ValueError(f"unknown solver settings: {', '.join(sorted(unknown))}")
        for key, kind in (("backend", Backend), ("record", Record)):
            if key in d:
                if not isinstance(d[key], str):
                    raise ValueError(f"solver setting {key} must be a string, got {d[key]!r}")
                d[key] = kind(d[key])
        return cls(tableau=TABLEAUS[name], **d)

    @property
    def result_budget(self) -> int:
        """Bytes the integrator's own result may take: a quarter of ``max_memory``.

        The rest is for what follows it in the same process: the copy of the
        C buffers into NumPy and the trajectory samples derived from the result
        (about the result's size again), measured on the event storm test.
        """
        return self.max_memory // 4

    def step_limit(self, system: HybridSystem) -> float:
        """The largest step for ``system``: ``max_step`` or a tenth of its horizon."""
        return self.max_step if self.max_step is not None else (system.t_final - system.t0) / 10.0

    def as_dict(self) -> dict:
        d = {k: getattr(self, k) for k in self.__dataclass_fields__ if k != "tableau"}
        d["tableau"] = self.tableau.name
        d["backend"] = self.backend.value
        d["record"] = self.record.value
        return d
