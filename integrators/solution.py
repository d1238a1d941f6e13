"""Typed results of a hybrid simulation on hybrid time ``(t, j)``."""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

import numpy as np


class Termination(enum.Enum):
    """Why a run ended.  Only ``REACHED_T_FINAL`` is a complete run."""

    REACHED_T_FINAL = "reached t_final"
    EVENT_STORM = "event storm: too many jumps in a short time window (Zeno-like behaviour)"
    STEP_SIZE_UNDERFLOW = "step size underflow: the error control asked for a step below round-off"
    MAX_STEPS = "step budget exhausted: SolverSettings.max_steps step attempts (raise it with --max-steps)"
    MEMORY_BUDGET = ("memory budget exhausted: the result would exceed SolverSettings.max_memory bytes "
                     "(raise it with --max-memory, or use --record events)")

    @property
    def success(self) -> bool:
        return self is Termination.REACHED_T_FINAL


@dataclass(frozen=True, eq=False)
class JumpRecord:
    """One jump: the guards that fired together at time ``t``.

    Attributes
    ----------
    t : float
        Event time (right end of the root bracket, so every firing guard is <= 0).
    j : int
        Hybrid time index *after* the jump (the first jump has ``j = 1``).
    guards : tuple of int
        Firing guards (0-based), ascending: the order the jump maps were applied.
    x_before, x_after : ndarray or None
        State just before and just after the jump (None when the run kept only
        its event log, ``Record.EVENTS``).
    bracket : float
        Width in seconds of the root bracket that located ``t`` (0 for a guard
        that was already non-positive at the start of a flow).
    """

    t: float
    j: int
    guards: tuple
    x_before: np.ndarray
    x_after: np.ndarray
    bracket: float


@dataclass(frozen=True, eq=False)
class EventLog:
    """The jumps of a run kept as arrays (``Record.EVENTS``): a sequence of JumpRecord.

    A million jumps as Python objects cost about a gigabyte; as arrays, 30 MB.
    Records are built on access, without states (``x_before = x_after = None``).

    Attributes
    ----------
    t, bracket : ndarray, shape (K,)
    offsets : ndarray, shape (K + 1,)
        Jump ``k`` fired ``guards[offsets[k]:offsets[k + 1]]``.
    guards : ndarray of int
    """

    t: np.ndarray
    bracket: np.ndarray
    offsets: np.ndarray
    guards: np.ndarray

    def __len__(self) -> int:
        return int(self.t.size)

    def __getitem__(self, k):
        if isinstance(k, slice):
            return [self[i] for i in range(*k.indices(len(self)))]
        k = range(len(self))[k]
        g = tuple(int(v) for v in self.guards[self.offsets[k]:self.offsets[k + 1]])
        return JumpRecord(float(self.t[k]), k + 1, g, None, None, float(self.bracket[k]))

    def __iter__(self):
        return (self[k] for k in range(len(self)))

    def times_of(self, guard: int) -> np.ndarray:
        """Times at which ``guard`` fired, vectorised."""
        owner = np.repeat(np.arange(len(self)), np.diff(self.offsets))
        return self.t[owner[self.guards == guard]]


@dataclass
class SolverStats:
    """Counters of one run (mutable while the solver runs, then frozen by copy)."""

    steps: int = 0
    rejected_steps: int = 0
    flow_evaluations: int = 0
    function_calls: int = 0
    jumps: int = 0
    guard_firings: int = 0
    switch_stops: int = 0
    time_event_stops: int = 0
    root_iterations: int = 0
    max_root_bracket: float = 0.0
    wall_time: float = 0.0

    def as_dict(self) -> dict:
        return dict(self.__dict__)


@dataclass(frozen=True, eq=False)
class HybridSolution:
    """A solution on hybrid time with dense output of every accepted step.

    The flow is stored step by step: step ``s`` covers ``[t0[s], t0[s] + h[s]]``
    at hybrid index ``j[s]`` in phase ``phase[s]`` and mode ``mode[s]``, with
    ``y(t0 + theta h) = y0[s] + sum_k G[s, :, k] theta**(k+1)``.

    Attributes
    ----------
    t0, h : ndarray, shape (N,)
    y0 : ndarray, shape (N, n_state)
    G : ndarray, shape (N, n_state, d)
    j, phase : ndarray of int, shape (N,)
    mode : ndarray of int8, shape (N, n_modes)
    jumps : tuple of JumpRecord or EventLog
    t_start, t_end : float
        Where the run started and where it stopped.
    x_start, x_end : ndarray
    termination : Termination
    stats : SolverStats
    settings : dict
        The solver settings used, for provenance.
    state_names, guard_names : tuple of str
    samples_t, samples_j, samples_x : ndarray
        Grid samples (``SolverSettings.sample_dt``), empty when not asked for.
    """

    t0: np.ndarray
    h: np.ndarray
    y0: np.ndarray
    G: np.ndarray
    j: np.ndarray
    phase: np.ndarray
    mode: np.ndarray
    jumps: tuple
    t_start: float
    t_end: float
    x_start: np.ndarray
    x_end: np.ndarray
    termination: Termination
    stats: SolverStats
    settings: dict = field(default_factory=dict)
    state_names: tuple = ()
    guard_names: tuple = ()
    samples_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    samples_j: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    samples_x: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    p: np.ndarray = field(default_factory=lambda: np.zeros(0))
    p_names: tuple = ()

    def __repr__(self) -> str:
        # a solution holds megabytes of arrays: the repr says what it is, not what it holds
        kept = "dense output" if self.has_dense else f"event log, {self.samples_t.size} grid samples"
        backend = self.settings.get("backend", "?")
        return (f"HybridSolution(t in [{self.t_start:g}, {self.t_end:g}] s, {len(self.jumps)} jumps, "
                f"{self.n_steps} steps, {len(self.state_names) or self.x_end.size} states, {kept}, "
                f"backend={backend}, termination={self.termination.name})")

    __str__ = __repr__

    @property
    def has_dense(self) -> bool:
        """Whether every step's dense output was kept (``Record.DENSE``)."""
        return self.settings.get("record", "dense") == "dense"

    @property
    def n_steps(self) -> int:
        return int(self.t0.shape[0])

    def event_times(self, guard: int) -> np.ndarray:
        """Times at which ``guard`` fired (excluding any initial condition)."""
        if isinstance(self.jumps, EventLog):
            return self.jumps.times_of(guard)
        return np.array([r.t for r in self.jumps if guard in r.guards])

    def evaluate_step(self, s: int, theta) -> np.ndarray:
        """State on step ``s`` at fractions ``theta`` (scalar or array) of the step."""
        theta = np.asarray(theta, dtype=float)
        powers = theta[..., None] ** np.arange(1, self.G.shape[2] + 1)
        return self.y0[s] + powers @ self.G[s].T

    def evaluate(self, t: float, j: int | None = None, *, left: bool = False) -> np.ndarray:
        """State at time ``t``.

        At a jump time the state is two-valued; ``j`` selects the hybrid index,
        or ``left=True`` the left limit (before the jump) and the default the
        right limit (after it).
        """
        cand = np.nonzero((self.t0 <= t) & (t <= self.t0 + self.h))[0]
        if j is not None:
            cand = cand[self.j[cand] == j]
        if cand.size == 0:
            if t == self.t_end and (j is None or j == self.final_j):
                return self.x_end.copy()
            raise ValueError(f"t = {t!r} (j = {j}) is not covered by the solution")
        s = int(cand[0] if left else cand[-1])
        theta = (t - self.t0[s]) / self.h[s] if self.h[s] > 0 else 0.0
        return self.evaluate_step(s, min(max(theta, 0.0), 1.0))

    @property
    def final_j(self) -> int:
        return len(self.jumps)

    def sample(self, per_step: int = 1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Samples on every step: ``per_step`` points inside each step plus its start.

        Returns ``(t, j, x)`` ordered in hybrid time; jump instants appear twice
        (before and after), which is what plots and verification need.
        """
        theta = np.arange(per_step + 1) / (per_step + 1) if per_step > 0 else np.zeros(1)
        theta = np.append(theta, 1.0)
        ts = self.t0[:, None] + self.h[:, None] * theta[None, :]
        powers = theta[:, None] ** np.arange(1, self.G.shape[2] + 1)[None, :]
        xs = self.y0[:, None, :] + np.einsum("pk,snk->spn", powers, self.G)
        js = np.repeat(self.j[:, None], theta.size, axis=1)
        return ts.reshape(-1), js.reshape(-1), xs.reshape(-1, self.y0.shape[1])
