"""A hybrid system as CasADi expressions: flow map, guards, jump maps, modes.

This is the contract between the model layer (which builds it) and the
integrator layer (which solves it).  Vocabulary follows the hybrid-equations
literature: flow map, jump map, guards (the jump set is where a guard is
non-positive), hybrid time ``(t, j)``.

Non-smooth flows are handled by *mode locking*: every point where the flow is
not smooth is the zero of a *switching function* ``s_k(t, x, m)``.  The flow is
written with the mode vector ``m`` in ``{-1, +1}^n_m`` standing for
``sign(s_k)``, so that inside one mode it is analytic; the integrator stops on
every zero of ``s_k``, flips ``m_k`` and restarts.  (For ``|e|`` the locked form
is ``m * e``; for ``min(eta, 0)`` it is ``(1 - m) / 2 * eta``.)
"""

from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from .layout import phase_index


@dataclass(frozen=True, eq=False)
class FlowPhase:
    """One piece of a time-piecewise flow map.

    Parameters
    ----------
    start : float
        Time from which this phase is active (until the next phase starts).
    rhs : casadi.SX
        ``dx/dt = rhs(t, x, m, p)`` in mode-locked form.
    switches : casadi.SX or None
        Column of switching functions ``s_k(t, x, m, p)`` of this phase, one per
        mode entry (None when the system has no modes).
    label : str
        Human-readable name (``"phase 1 (t >= 0)"``).
    guards : casadi.SX or None
        This phase's guards ``g_k(t, x, p)`` when they depend on the phase (a
        guard that reads the active edges' ``a_ij``); None: the system's.
    """

    start: float
    rhs: ca.SX
    switches: ca.SX | None = None
    label: str = ""
    guards: ca.SX | None = None


@dataclass(frozen=True, eq=False)
class HybridSystem:
    """A hybrid system ``(flow map, guards, jump maps)`` in CasADi.

    Parameters
    ----------
    t, x, m : casadi.SX
        Symbols for time (scalar), state (column) and mode (column, may be empty).
    phases : tuple of FlowPhase
        Flow map, piecewise constant in time; ``phases[0].start`` is the initial time.
    guards : casadi.SX
        Column of guard expressions ``g_k(t, x)``; guard ``k`` fires when it
        reaches ``g_k <= 0`` from above.
    jumps : tuple of casadi.SX
        ``jumps[k]`` is the state after guard ``k`` fires, as an expression of
        ``(t, x)``.  Simultaneous firings are applied in ascending ``k``.
    x0 : ndarray
        Initial state at ``phases[0].start``.
    t_final : float
        End of the horizon.
    state_names, guard_names, switch_names : tuple of str
        Labels for records and reports.
    time_events : tuple of float
        Extra times to step onto exactly (phase starts and ``t_final`` are added
        automatically).
    p : casadi.SX, optional
        Symbols of the numeric parameters the expressions are written in
        (default: none).  Every Function built from this system takes ``p``
        as its last input, so values never enter generated code.
    p_value : ndarray, optional
        The values of ``p`` for this system.
    p_names : tuple of str
        A label per entry of ``p``.
    structure : str
        A key of everything the expressions depend on except ``p_value``,
        ``x0``, the phase start times and ``t_final``; systems with equal
        keys share compiled code.  Empty: use the system's identity.
    """

    name: str
    t: ca.SX
    x: ca.SX
    m: ca.SX
    phases: tuple
    guards: ca.SX
    jumps: tuple
    x0: np.ndarray
    t_final: float
    state_names: tuple = ()
    guard_names: tuple = ()
    switch_names: tuple = ()
    time_events: tuple = field(default_factory=tuple)
    p: ca.SX = field(default_factory=lambda: ca.SX(0, 1))
    p_value: np.ndarray = field(default_factory=lambda: np.zeros(0))
    p_names: tuple = ()
    structure: str = ""

    def __post_init__(self) -> None:
        nx, ng, nm = self.x.numel(), self.guards.numel(), self.m.numel()
        if not self.phases:
            raise ValueError("a hybrid system needs at least one flow phase")
        starts = [p.start for p in self.phases]
        if any(b <= a for a, b in zip(starts, starts[1:])):
            raise ValueError("flow phases must start at strictly increasing times")
        if not self.t_final > starts[0]:
            raise ValueError("t_final must lie after the initial time")
        for p in self.phases:
            if p.rhs.shape != (nx, 1):
                raise ValueError(f"flow map of {p.label or p.start} has shape {p.rhs.shape}, expected ({nx}, 1)")
        if len(self.jumps) != ng or any(J.shape != (nx, 1) for J in self.jumps):
            raise ValueError("one jump map of the state's shape is needed per guard")
        for p in self.phases:
            if p.guards is not None and p.guards.shape != (ng, 1):
                raise ValueError(f"guards of {p.label or p.start} have shape {p.guards.shape}, expected ({ng}, 1)")
            n_sw = 0 if p.switches is None else p.switches.numel()
            if n_sw != nm:
                raise ValueError(f"{p.label or p.start}: one switching function is needed per mode entry")
        x0 = np.asarray(self.x0, dtype=float).reshape(-1)
        if x0.shape != (nx,) or not np.all(np.isfinite(x0)):
            raise ValueError("x0 must be a finite vector of the state's length")
        object.__setattr__(self, "x0", x0)
        pv = np.asarray(self.p_value, dtype=float).reshape(-1)
        if not self.p.is_column() or pv.shape != (self.p.numel(),) or not np.all(np.isfinite(pv)):
            raise ValueError("p_value must be a finite vector of p's length")
        object.__setattr__(self, "p_value", pv)
        if self.p_names and len(self.p_names) != pv.size:
            raise ValueError(f"p_names has {len(self.p_names)} entries, expected {pv.size}")
        for names, n, what in ((self.state_names, nx, "state"), (self.guard_names, ng, "guard"),
                               (self.switch_names, nm, "switch")):
            if names and len(names) != n:
                raise ValueError(f"{what}_names has {len(names)} entries, expected {n}")

    @property
    def t0(self) -> float:
        """Initial time."""
        return float(self.phases[0].start)

    @property
    def n_state(self) -> int:
        return int(self.x.numel())

    @property
    def n_guards(self) -> int:
        return int(self.guards.numel())

    @property
    def n_modes(self) -> int:
        return int(self.m.numel())

    @property
    def n_params(self) -> int:
        return int(self.p.numel())

    def phase_guards(self, k: int) -> ca.SX:
        """The guards active in phase ``k``."""
        g = self.phases[k].guards
        return self.guards if g is None else g

    def phase_at(self, t: float) -> int:
        """Index of the phase active at ``t`` (phases are right-continuous)."""
        return phase_index([p.start for p in self.phases], t)
