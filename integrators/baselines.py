"""Independent baselines: the closed loop written again in NumPy, two ways of solving it.

Nothing here uses the CasADi model or our event loop, so agreement with
:func:`etdac.integrators.hybrid.simulate` checks both the model and the
integrator.

* :func:`scipy_event_restart`: ``scipy.integrate.solve_ivp`` (DOP853) with the
  guards ``f_i`` as terminal events, restarted after every jump.  Exact up to
  its tolerances; the flow is integrated as written (``|e|``, ``min``), so
  its steps cross the kinks and rely on error control there.
* :func:`cvode_event_restart`: SUNDIALS CVODE (scikit-sundae, an optional
  dependency: ``pip install etdac[bench]``) with root finding on the guards,
  restarted after every jump; the same NumPy model and tolerances as scipy.
* :func:`euler_fixed_step`: forward Euler with ``dt`` and the trigger checked at
  samples, as in the paper's own simulation (Section IV, ``dt = 1e-4 s``);
  event times are quantised to ``dt``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from scipy.integrate import solve_ivp


if TYPE_CHECKING:
    from ..model.scenario import Scenario


@dataclass(frozen=True, eq=False)
class BaselineResult:
    """Events and final state of a baseline run.

    Attributes
    ----------
    jumps : list of (float, tuple of int)
        Event time and the agents (0-based) that broadcast then, in time order.
    x_end : ndarray
        State at ``t_final`` in :class:`~etdac.model.layout.StateLayout` order.
    wall_time : float
    info : dict
    """

    jumps: list
    x_end: np.ndarray
    wall_time: float
    info: dict = field(default_factory=dict)

    def event_times(self, agent: int) -> np.ndarray:
        return np.array([t for t, ag in self.jumps if agent in ag])


class NumpyClosedLoop:
    """Eqs. (1)-(9) in NumPy, vectorised over agents and directed pairs."""

    def __init__(self, scenario: Scenario) -> None:
        sc = scenario
        self.sc = sc
        self.lay = sc.layout
        self.I, self.J = self.lay.pair_array[:, 0], self.lay.pair_array[:, 1]
        p = sc.parameters
        self.gamma, self.mu1, self.mu2 = p.gamma, p.mu1, p.mu2
        self.fbar, self.delta = np.array(p.fbar), np.array(p.delta)
        self.alpha, self.beta = np.array(p.alpha), np.array(p.beta)
        self.sigma, self.nu = self.lay.per_pair(p.sigma), self.lay.per_pair(p.nu)
        self.masks = list(self.lay.adjacency)
        self.refs = sc.references

    def r(self, t: float) -> np.ndarray:
        return np.array([float(ref(t)) for ref in self.refs])

    def x0(self) -> np.ndarray:
        sc = self.sc
        return self.lay.pack(sc.z0, sc.c0, sc.c_hat0, sc.parameters.fbar, np.array(sc.z0) + self.r(0.0))

    def rhs(self, t: float, y: np.ndarray, phase: int, r: np.ndarray | None = None) -> np.ndarray:
        lay, n = self.lay, self.sc.n_agents
        z, c, ch, xh = y[lay.z], y[lay.c], y[lay.c_hat], y[lay.x_hat]
        a = self.masks[phase]
        mu = self.mu1 * np.exp(-self.mu2 * t)
        r = self.r(t) if r is None else r
        e = xh - (z + r)
        d = xh[self.I] - xh[self.J]
        den = np.abs(d) + mu
        q = a * d * d / den
        u = np.bincount(self.I, weights=-a * c * d / den, minlength=n)
        direct = np.bincount(self.I, weights=q, minlength=n)
        gain = np.bincount(self.I, weights=a * c, minlength=n)
        eta = self.alpha * direct - self.beta * gain * np.abs(e)
        return np.concatenate([-self.gamma * z + u, q - self.sigma * (c - ch), self.nu * (c - ch),
                               np.minimum(eta, 0.0) - self.delta, np.zeros(n)])

    def jump(self, t: float, y: np.ndarray, agents) -> np.ndarray:
        y = y.copy()
        lay = self.lay
        r = self.r(t)
        for i in sorted(agents):
            y[lay.x_hat.start + i] = y[lay.z.start + i] + r[i]
            y[lay.f.start + i] = self.fbar[i]
        return y


def _phase_bounds(sc: Scenario) -> list:
    starts = [min(p.start, sc.t_final) for p in sc.phases] + [sc.t_final]
    return [(k, starts[k], starts[k + 1]) for k in range(len(sc.phases)) if starts[k] < starts[k + 1]]


def scipy_event_restart(scenario: Scenario, *, rtol: float = 1e-12, atol: float = 1e-12,
                        simultaneity: float = 1e-12, max_jumps: int = 10_000_000) -> BaselineResult:
    """``solve_ivp(DOP853)`` with terminal guard events, restarted after each jump.

    Agents whose guard is within ``simultaneity`` seconds of firing (value below
    ``simultaneity`` times its slope) jump together with the one that fired.
    """
    m = NumpyClosedLoop(scenario)
    lay = m.lay
    y = m.x0()
    jumps, nfev, restarts = [], 0, 0
    w0 = time.perf_counter()
    for phase, ta, tb in _phase_bounds(scenario):
        t = ta
        while t < tb and len(jumps) < max_jumps:
            events = [_guard_event(lay.f.start + i) for i in range(scenario.n_agents)]
            sol = solve_ivp(m.rhs, (t, tb), y, method="DOP853", rtol=rtol, atol=atol,
                            events=events, args=(phase,))
            nfev += sol.nfev
            restarts += 1
            if sol.status == 1:
                fired = [i for i, te in enumerate(sol.t_events) if te.size]
                t_e = float(min(sol.t_events[i][0] for i in fired))
                y_e = sol.y[:, -1]
                slope = m.rhs(t_e, y_e, phase)[lay.f]
                near = np.nonzero(y_e[lay.f] <= simultaneity * np.abs(slope))[0]
                agents = sorted(set(near.tolist()) | {i for i in fired if sol.t_events[i][0] == t_e})
                y = m.jump(t_e, y_e, agents)
                jumps.append((t_e, tuple(agents)))
                t = t_e
            else:
                y, t = sol.y[:, -1], tb
    return BaselineResult(jumps, y, time.perf_counter() - w0, {"nfev": nfev, "restarts": restarts,
                                                              "rtol": rtol, "atol": atol})


def cvode_event_restart(scenario: Scenario, *, rtol: float = 1e-12, atol: float = 1e-12, method: str = "Adams",
                        simultaneity: float = 1e-12, max_jumps: int = 10_000_000) -> BaselineResult:
    """SUNDIALS CVODE with root finding on the guards ``f_i``, restarted after each jump.

    The peer a control engineer would reach for: the right-hand side is
    :class:`NumpyClosedLoop` (as for :func:`scipy_event_restart`), the roots
    are CVODE's own (direction -1, terminal), and each jump re-initialises the
    solver.  ``method`` is ``"Adams"`` (non-stiff, variable order up to 12:
    this closed loop is not stiff) or ``"BDF"``.  Needs ``scikit-sundae``.
    """
    from sksundae.cvode import CVODE  # optional dependency: ImportError names it

    m = NumpyClosedLoop(scenario)
    lay, n = m.lay, scenario.n_agents
    fs = lay.f
    y = m.x0()
    jumps, nfev, restarts = [], 0, 0
    w0 = time.perf_counter()
    for phase, ta, tb in _phase_bounds(scenario):
        def rhs(t, yy, yp, ph):
            yp[:] = m.rhs(t, yy, ph)

        def guards(t, yy, out, ph):
            out[:] = yy[fs]
        guards.terminal = [True] * n
        guards.direction = [-1] * n
        solver = CVODE(rhs, userdata=phase, eventsfn=guards, num_events=n, rtol=rtol, atol=atol, method=method,
                       max_num_steps=1_000_000)
        t = ta
        while t < tb and len(jumps) < max_jumps:
            sol = solver.solve(np.array([t, tb]), y)
            nfev += int(sol.nfev)
            restarts += 1
            if not sol.success:
                raise RuntimeError(f"CVODE failed at t = {t!r}: {sol.message}")
            if sol.status == 2 and sol.t_events is not None and len(sol.t_events):
                t_e, y_e = float(sol.t_events[-1]), np.array(sol.y_events[-1])
                fired = set(np.nonzero(np.asarray(sol.i_events[-1]) != 0)[0].tolist())
                slope = m.rhs(t_e, y_e, phase)[fs]
                near = np.nonzero(y_e[fs] <= simultaneity * np.abs(slope))[0]
                agents = sorted(fired | set(near.tolist()))
                y = m.jump(t_e, y_e, agents)
                jumps.append((t_e, tuple(agents)))
                t = t_e
            else:
                y, t = np.array(sol.y[-1]), tb
    return BaselineResult(jumps, y, time.perf_counter() - w0, {"nfev": nfev, "restarts": restarts,
                                                              "rtol": rtol, "atol": atol, "method": method})


def _guard_event(index: int):
    def guard(t, y, *args):
        return y[index]
    guard.terminal = True
    guard.direction = -1
    return guard


def euler_fixed_step(scenario: Scenario, dt: float = 1e-4) -> BaselineResult:
    """Forward Euler with step ``dt``; an agent broadcasts at the first sample with ``f_i <= 0``.

    Notes
    -----
    This is the paper's own discretisation (Section IV: "the discretization
    period is 1e-4 s").  The references are tabulated once on the grid so the
    loop is pure array arithmetic.
    """
    m = NumpyClosedLoop(scenario)
    lay = m.lay
    n_steps = int(round(scenario.t_final / dt))
    ts = np.arange(n_steps + 1) * dt
    R = np.stack([np.asarray(ref(ts), dtype=float) * np.ones_like(ts) for ref in m.refs], axis=1)
    starts = [p.start for p in scenario.phases]
    y = m.x0()
    jumps = []
    fsl, zsl, xsl = lay.f, lay.z, lay.x_hat
    w0 = time.perf_counter()
    phase = 0
    for k in range(n_steps):
        t = ts[k]
        while phase + 1 < len(starts) and t >= starts[phase + 1] - 0.5 * dt:
            phase += 1
        y = y + dt * m.rhs(t, y, phase, R[k])
        fired = np.nonzero(y[fsl] <= 0.0)[0]
        if fired.size:
            y[xsl.start + fired] = y[zsl.start + fired] + R[k + 1, fired]
            y[fsl.start + fired] = m.fbar[fired]
            jumps.append((float(ts[k + 1]), tuple(fired.tolist())))
    return BaselineResult(jumps, y, time.perf_counter() - w0, {"dt": dt, "steps": n_steps})
