"""The hybrid integrator: flow, locate, jump, restart.

The event loop is ours because CasADi's experimental integrator events lose
events on this system (a second crossing in one output interval and
simultaneous triggers).  Each accepted Runge-Kutta step returns its dense
output and the indicators sampled on it; the earliest sign change is refined by
a bracketing root finder to ``root_tol`` seconds, the integration stops there,
and the jump map (guards) or the mode (switching functions) is updated before
restarting.  Phase starts and ``t_final`` are stepped onto exactly.
"""

from __future__ import annotations

import collections
import math
import time
from typing import Callable

import numpy as np

from ..model.system import HybridSystem
from . import native
from .compiled import CompiledSystem, compile_system
from .rootfind import bracket_sign_change
from .codes import Interrupted
from .jumpstates import changes
from .solution import EventLog, HybridSolution, JumpRecord, SolverStats, Termination
# Settings live in their own module; they are re-exported here, where users look.
from .settings import Backend, Record, SolverSettings  # noqa: F401
from .tableau import DP5, ButcherTableau, ErrorNorm

_SAFETY, _MIN_FACTOR, _MAX_FACTOR = 0.9, 0.2, 10.0

#: Largest step Function (in CasADi instructions) that AUTO compiles: the
#: generated C grows with the network (DP5: 11 000 for the paper's 8 agents,
#: 58 000 for a 30-agent ring, 267 000 for 100 agents, which took gcc 60 s at
#: -O0 and 3 GB).  Larger models run in the Python loop; for large networks the
#: asynchronous integrator (Backend.ASYNC) is the one to use.
NATIVE_MAX_INSTRUCTIONS = 60_000


def resolve_backend(backend: Backend, system: HybridSystem | None = None,
                    tableau: ButcherTableau = DP5) -> Backend:
    """AUTO becomes NATIVE when a C compiler exists and the model is small enough to build, else PYTHON.

    Without ``system`` only the compiler is looked at.
    """
    if backend is not Backend.AUTO:
        return backend
    if native.compiler() is None:
        return Backend.PYTHON
    if system is not None:
        size = native.step_instructions(compile_system(system, tableau))
        if size > NATIVE_MAX_INSTRUCTIONS:
            return Backend.PYTHON
    return Backend.NATIVE


class _Run:
    """State of one simulation; split out of :func:`simulate` to keep functions short."""

    def __init__(self, system: HybridSystem, settings: SolverSettings,
                 progress: Callable[[float], None] | None) -> None:
        self.sys, self.set = system, settings
        self.cs: CompiledSystem = compile_system(system, settings.tableau, settings.events.n_samples)
        self.progress = progress
        self.stats = SolverStats()
        self.t = system.t0
        self.x = system.x0.copy()
        self.p = system.p_value  # the parameters: an input of every Function, never in the code
        self.j = 0
        self.phase = system.phase_at(self.t)
        self.mode = np.ones(system.n_modes)
        self.jumps: list[JumpRecord] = []
        self.recent = collections.deque()
        self.storm_events = settings.events.storm_limit(system.n_guards)
        self.rec: dict[str, list] = {k: [] for k in ("t0", "h", "y0", "G", "j", "phase", "mode")}
        self.time_events = time_events(system)
        exponent = -1.0 / (settings.tableau.error_order + 1)
        self.exponent = exponent
        self.tev_idx = 0
        self.max_step = settings.step_limit(system)
        self.next_sample = 0
        self.samples: dict[str, list] = {"t": [], "j": [], "x": []}
        self.last_step = None  # (h, G) of the last full step, for the window at t_final
        self.last_x0 = None
        self.ng = system.n_guards
        # Bytes the recorded result takes, against settings.budgets.max_memory: the
        # arrays' data plus CPython's per-object overhead (~112 B per small
        # array, ~32 B per boxed number, ~200 B per JumpRecord).
        nx, nd = system.n_state, settings.tableau.dense.shape[1]
        self.memory = 0
        self.step_bytes = 8 * nx * (1 + nd) + system.n_modes + 3 * 112 + 4 * 32
        self.jump_bytes = 200 + (2 * 112 if settings.recording.dense else 0)
        self.sample_bytes = 8 * nx + 112 + 2 * 32

    # -- modes ------------------------------------------------------------
    def determine_modes(self) -> None:
        """Lock each switching function's mode to its sign (its slope's when on zero)."""
        if self.sys.n_modes == 0:
            return
        tol = self.set.events.switch_tol
        m = self.mode.copy()
        for _ in range(4):  # switching functions may depend on the mode itself
            ind = np.asarray(self.cs.indicators[self.phase](self.t, self.x, m, self.p)).reshape(-1)[self.ng:]
            rate = np.asarray(self.cs.switch_rates[self.phase](self.t, self.x, m, self.p)).reshape(-1)
            self.stats.function_calls += 2
            new = np.where(np.abs(ind) > tol, np.sign(ind), np.sign(rate))
            new = np.where(new == 0, m, new)
            if np.array_equal(new, m):
                break
            m = new
        self.mode = m

    # -- jumps ------------------------------------------------------------
    def apply_jump(self, fired: list[int], bracket: float) -> bool:
        """Apply the jump maps of ``fired`` (ascending); False if an event storm began."""
        before = self.x.copy()
        x = self.x
        for k in sorted(fired):
            x = np.asarray(self.cs.jump(k)(self.t, x, self.p)).reshape(-1)
            self.stats.function_calls += 1
        self.x = x
        self.j += 1
        # what the jump changed (x_hat_i, f_i of the firing agents), not the state before and after it
        where, values = changes(before, x) if self.set.recording.dense else (None, None)
        self.jumps.append(JumpRecord(self.t, self.j, tuple(sorted(fired)), where, values, bracket))
        self.stats.jumps += 1
        self.stats.guard_firings += len(fired)
        self.memory += self.jump_bytes + 8 * len(fired) + (16 * where.size if where is not None else 0)
        self.recent.append(self.t)
        while self.recent and self.recent[0] < self.t - self.set.events.storm_window:
            self.recent.popleft()
        return len(self.recent) <= self.storm_events

    def guards_now(self) -> np.ndarray:
        self.stats.function_calls += 1
        return np.asarray(self.cs.guard_fns[self.phase](self.t, self.x, self.p)).reshape(-1)

    # -- steps ------------------------------------------------------------
    def error_norm(self, y1: np.ndarray, err: np.ndarray) -> float:
        scale = self.set.steps.atol + self.set.steps.rtol * np.maximum(np.abs(self.x), np.abs(y1))
        n = y1.size
        if self.set.tableau.error_norm is ErrorNorm.RMS:
            return float(np.linalg.norm(err[:, 0] / scale) / math.sqrt(n))
        e5 = np.linalg.norm(err[:, 0] / scale) ** 2
        e3 = np.linalg.norm(err[:, 1] / scale) ** 2
        if e5 == 0.0 and e3 == 0.0:
            return 0.0
        return float(e5 / math.sqrt((e5 + 0.01 * e3) * n))

    def initial_step(self) -> float:
        """Hairer-Norsett-Wanner starting step (as in scipy's select_initial_step)."""
        if self.set.steps.first_step is not None:
            return self.set.steps.first_step
        f = self.cs.rhs[self.phase]
        f0 = np.asarray(f(self.t, self.x, self.mode, self.p)).reshape(-1)
        scale = self.set.steps.atol + self.set.steps.rtol * np.abs(self.x)
        d0 = np.linalg.norm(self.x / scale) / math.sqrt(self.x.size)
        d1 = np.linalg.norm(f0 / scale) / math.sqrt(self.x.size)
        h0 = 1e-6 if d0 < 1e-5 or d1 < 1e-5 else 0.01 * d0 / d1
        h0 = min(h0, self.sys.t_final - self.t)
        f1 = np.asarray(f(self.t + h0, self.x + h0 * f0, self.mode, self.p)).reshape(-1)
        d2 = np.linalg.norm((f1 - f0) / scale) / math.sqrt(self.x.size) / h0
        self.stats.function_calls += 2
        if d1 <= 1e-15 and d2 <= 1e-15:
            h1 = max(1e-6, h0 * 1e-3)
        else:
            h1 = (0.01 / max(d1, d2)) ** (1.0 / (self.set.tableau.order + 1))
        return min(100 * h0, h1, self.max_step)

    def next_time_event(self) -> float:
        """The next time event not yet processed (``t_final`` last)."""
        return self.time_events[self.tev_idx]

    def record(self, h: float, G: np.ndarray) -> None:
        _sample(self, h, G)
        if not self.set.recording.dense:
            return
        r = self.rec
        self.memory += self.step_bytes
        r["t0"].append(self.t)
        r["h"].append(h)
        r["y0"].append(self.x.copy())
        r["G"].append(G.copy())
        r["j"].append(self.j)
        r["phase"].append(self.phase)
        r["mode"].append(self.mode.astype(np.int8))


def _sample(run: "_Run", h: float, G: np.ndarray) -> None:
    """Grid samples ``k * sample_dt`` inside ``[t, t + h)`` from the step's dense output."""
    dt = run.set.recording.sample_dt
    if not dt:
        return
    while run.next_sample * dt < run.t + h:
        ts = run.next_sample * dt
        if ts >= run.t:
            run.samples["t"].append(ts)
            run.samples["j"].append(run.j)
            run.samples["x"].append(_dense(run.x, G, (ts - run.t) / h if h > 0 else 0.0))
            run.memory += run.sample_bytes
        run.next_sample += 1


def time_events(system: HybridSystem) -> list[float]:
    """Phase starts, extra time events and ``t_final``, in order (``t_final`` last)."""
    tev = {p.start for p in system.phases[1:]} | set(system.time_events) | {system.t_final}
    return sorted(te for te in tev if system.t0 < te <= system.t_final)


def _dense(y0: np.ndarray, G: np.ndarray, theta: float) -> np.ndarray:
    return y0 + G @ (theta ** np.arange(1, G.shape[1] + 1))


class _Locator:
    """Finds the earliest stop inside an accepted step."""

    def __init__(self, run: _Run, t: float, h: float, y0: np.ndarray, G: np.ndarray, S: np.ndarray) -> None:
        self.run, self.t, self.h, self.y0, self.G, self.S = run, t, h, y0, G, S

    def crossed_mask(self, samples: np.ndarray) -> np.ndarray:
        """Which ``(indicator, sample)`` entries of ``samples`` (n_ind x M) are past zero."""
        ng, run = self.run.ng, self.run
        guard = samples[:ng] <= 0.0
        sw = run.mode[:, None] * samples[ng:] < -run.set.events.switch_tol
        return np.concatenate([guard, sw])

    def indicator(self, idx: int) -> Callable[[float], float]:
        """Scalar function of theta whose sign change (to <= 0) is the crossing.

        For a switching function ``s_k`` locked to sign ``m_k`` this is
        ``m_k s_k + switch_tol``, so that regula falsi aims at the crossing
        itself and not at the zero of ``s_k`` just before it.
        """
        run = self.run
        sign, shift = self._shift(idx)

        # Every indicator, guards included, is the model's Function on the
        # dense-output state: the state the stop uses, so a guard is <= 0 at
        # the reported event exactly as the root finder saw it.
        def value(th: float) -> float:
            run.stats.function_calls += 1
            y = _dense(self.y0, self.G, th)
            v = float(np.asarray(run.cs.indicators[run.phase](self.t + th * self.h, y, run.mode, run.p))[idx, 0])
            return sign * v + shift
        return value

    def _shift(self, idx: int) -> tuple[float, float]:
        if idx < self.run.ng:
            return 1.0, 0.0
        return float(self.run.mode[idx - self.run.ng]), self.run.set.events.switch_tol

    def sampled(self, idx: int, m: int) -> float:
        sign, shift = self._shift(idx)
        return sign * float(self.S[idx, m]) + shift

    def earliest(self) -> tuple[float, float] | None:
        """``(theta_stop, bracket_seconds)`` of the earliest crossing, or None."""
        crossed = self.crossed_mask(self.S)  # (n_ind, M)
        any_c = crossed.any(axis=1)
        if not any_c.any():
            return None
        first = np.where(any_c, crossed.argmax(axis=1), crossed.shape[1])
        mstar = int(first.min())
        lo0 = 0.0 if mstar == 0 else float(self.run.cs.thetas[mstar - 1])
        best = None
        for idx in np.nonzero(first == mstar)[0]:
            best = self._refine(int(idx), lo0, mstar, float(self.run.cs.thetas[mstar]),
                                self.sampled(int(idx), mstar), best)
        # The interpolant need not be monotone between samples: an indicator can
        # pass zero before the stop and turn back before the next sample.  Any
        # indicator already past zero at the stop crossed earlier: refine it too.
        for _ in range(self.S.shape[0]):
            values = self._shifted_all(best[0])
            late = [i for i in range(values.size) if i != best[2] and _PRED[i < self.run.ng](values[i])]
            if not late:
                break
            for idx in late:
                best = self._refine(idx, lo0, mstar, best[0], float(values[idx]), best)
        return best[0], best[1]

    def _refine(self, idx: int, lo: float, mstar: int, hi: float, f_hi: float, best):
        """Bracket indicator ``idx`` on ``[lo, hi]``; keep the earlier of it and ``best``."""
        fun = self.indicator(idx)
        pred = _PRED[idx < self.run.ng]
        if best is not None and hi > best[0] and not pred(fun(best[0])):
            return best  # not crossed yet where the current best stops: it comes later
        f_lo = self.sampled(idx, mstar - 1) if mstar > 0 else fun(0.0)
        lo, hi, it = bracket_sign_change(fun, lo, hi, f_lo, f_hi, self.run.set.events.root_tol / self.h, pred)
        self.run.stats.root_iterations += it
        if best is None or hi < best[0]:
            return hi, (hi - lo) * self.h, idx
        return best

    def _shifted_all(self, th: float) -> np.ndarray:
        """All indicators at ``th`` in the shifted form ``crossed`` is tested on."""
        run = self.run
        run.stats.function_calls += 1
        y = _dense(self.y0, self.G, th)
        v = np.asarray(run.cs.indicators[run.phase](self.t + th * self.h, y, run.mode, run.p)).reshape(-1)
        v[run.ng:] = run.mode * v[run.ng:] + run.set.events.switch_tol
        return v


def _at_or_below_zero(v: float) -> bool:
    return v <= 0.0


def _below_zero(v: float) -> bool:
    return v < 0.0


#: "crossed" for a switching function (False) and for a guard (True).
_PRED = {True: _at_or_below_zero, False: _below_zero}


def simulate(system: HybridSystem, settings: SolverSettings | None = None, *,
             progress: Callable[[float], None] | None = None) -> HybridSolution:
    """Simulate a hybrid system from its initial state to ``t_final``.

    Parameters
    ----------
    system : HybridSystem
    settings : SolverSettings, optional
    progress : callable, optional
        Called with the current time every ``settings.recording.progress_every`` steps.

    Returns
    -------
    HybridSolution
        Dense output of every accepted step, jump records, stats and the
        termination cause (a storm or an underflow ends the run early instead
        of hanging).
    """
    settings = settings or SolverSettings()
    if settings.backend is Backend.ASYNC:
        raise ValueError("the asynchronous integrator works on a scenario: use "
                         "etdac.integrators.async_dac.simulate_async(scenario, settings)")
    if resolve_backend(settings.backend, system, settings.tableau) is Backend.NATIVE:
        cs = compile_system(system, settings.tableau, settings.events.n_samples)
        return native.native_model(cs).run(system, settings, np.array(time_events(system)), progress)
    run = _Run(system, settings, progress)
    wall0 = time.perf_counter()
    run.determine_modes()
    h = run.initial_step()
    # SIGINT inside a CasADi call surfaces as SystemError, not KeyboardInterrupt;
    # so, as in the C loops, signals only record themselves and the loop polls.
    with native.Poll() as poll:
        termination = _loop(run, h, poll)
    if termination is None:  # the signal's handler returned instead of raising: no result
        raise Interrupted("the Python event loop was stopped by a signal; the run is incomplete")
    run.stats.wall_time = time.perf_counter() - wall0
    return _solution(run, termination)


def _loop(run: _Run, h: float, poll: native.Poll) -> Termination | None:
    """Flow, locate, jump, restart until a termination; None once a signal is pending."""
    s, sysm = run.set, run.sys
    prev_rejected = False
    n_attempts = 0
    while True:
        if poll.pending:
            return None  # Poll's exit delivers the signal (KeyboardInterrupt for SIGINT)
        while run.tev_idx < len(run.time_events) and run.t >= run.next_time_event():
            _reach_time_event(run, run.next_time_event())
        if run.t >= sysm.t_final:
            return _finish(run)
        g = run.guards_now()
        if np.any(g <= 0.0):  # already on (or past) a guard: jump without flowing
            if not run.apply_jump(list(np.nonzero(g <= 0.0)[0]), 0.0):
                return Termination.EVENT_STORM
            run.determine_modes()
            continue
        t_ev = run.next_time_event()
        h = min(h, run.max_step, t_ev - run.t)
        if h <= 16 * np.spacing(max(abs(run.t), 1.0)):
            if t_ev - run.t <= 16 * np.spacing(max(abs(run.t), 1.0)):
                run.t = t_ev  # within round-off of a time event: land on it
                continue
            return Termination.STEP_SIZE_UNDERFLOW
        n_attempts += 1
        if n_attempts > s.budgets.max_steps:
            return Termination.MAX_STEPS
        if run.memory > s.budgets.result_bytes:
            return Termination.MEMORY_BUDGET
        out = run.cs.steps[run.phase](run.t, run.x, run.mode, h, run.p)
        run.stats.function_calls += 1
        run.stats.flow_evaluations += s.tableau.n_all_stages
        y1 = np.asarray(out[0]).reshape(-1)
        err = np.asarray(out[1])
        if not np.all(np.isfinite(y1)):
            err_norm = math.inf
        else:
            err_norm = run.error_norm(y1, err)
        if err_norm > 1.0:
            run.stats.rejected_steps += 1
            h *= max(_MIN_FACTOR, _SAFETY * err_norm ** run.exponent) if math.isfinite(err_norm) else _MIN_FACTOR
            prev_rejected = True
            continue
        factor = _MAX_FACTOR if err_norm == 0 else min(_MAX_FACTOR, _SAFETY * err_norm ** run.exponent)
        if prev_rejected:
            factor = min(1.0, factor)
        prev_rejected = False
        run.stats.steps += 1
        G = np.asarray(out[2])
        S = np.asarray(out[3])
        stop = _Locator(run, run.t, h, run.x, G, S).earliest()
        run.last_step, run.last_x0 = None, run.x
        if stop is None:
            run.record(h, G)
            # Land bit-exactly on a time event the step was clipped to.
            run.t, run.x = (t_ev if run.t + h >= t_ev else run.t + h), y1
            run.last_step = (h, G)
        else:
            theta, bracket = stop
            if not _stop_inside(run, h, G, theta, bracket):
                return Termination.EVENT_STORM
        if run.progress is not None and run.stats.steps % s.recording.progress_every == 0:
            run.progress(run.t)
        h *= factor


def _finish(run: _Run) -> Termination:
    """At ``t_final``: fire the guards that reach zero there (within the simultaneity window)."""
    g = run.guards_now()
    fired = g <= 0.0
    if run.last_step is not None:
        h, G = run.last_step
        x_w = _dense(run.last_x0, G, 1.0 + run.set.events.simultaneity / h)
        run.stats.function_calls += 1
        fired |= np.asarray(run.cs.guard_fns[run.phase](run.t + run.set.events.simultaneity, x_w, run.p)).reshape(-1) <= 0.0
    if np.any(fired):
        run.apply_jump(list(np.nonzero(fired)[0]), 0.0)
    return Termination.REACHED_T_FINAL


def _reach_time_event(run: _Run, t_ev: float) -> None:
    """Process a time event reached exactly: a phase switch re-locks the modes."""
    run.t = t_ev
    run.tev_idx += 1
    run.stats.time_event_stops += 1
    new_phase = run.sys.phase_at(t_ev)
    if t_ev < run.sys.t_final:
        run.phase = new_phase
        run.determine_modes()


def _stop_inside(run: _Run, h: float, G: np.ndarray, theta: float, bracket: float) -> bool:
    """Truncate the step at ``theta``, then fire guards or flip modes there."""
    hs = theta * h
    Gs = G * theta ** np.arange(1, G.shape[1] + 1)
    run.record(hs, Gs)
    x_s = _dense(run.x, G, theta)
    t_s = min(run.t + hs, run.next_time_event())
    # Guards crossing within the simultaneity window fire together.
    th_w = theta + run.set.events.simultaneity / h  # may extrapolate past the step by <= the window
    x_w = _dense(run.x, G, th_w)
    run.t, run.x = t_s, x_s
    g_s = run.guards_now()
    run.stats.function_calls += 1
    g_w = np.asarray(run.cs.guard_fns[run.phase](t_s + (th_w - theta) * h, x_w, run.p)).reshape(-1)
    fired = list(np.nonzero((g_s <= 0.0) | (g_w <= 0.0))[0])
    run.stats.max_root_bracket = max(run.stats.max_root_bracket, bracket)
    if fired:
        if not run.apply_jump(fired, bracket):
            return False
    else:
        run.stats.switch_stops += 1
    run.determine_modes()
    return True


def _solution(run: _Run, termination: Termination) -> HybridSolution:
    r = run.rec
    nx = run.sys.n_state
    d = run.set.tableau.dense.shape[1]
    as_arr = {
        "t0": np.array(r["t0"], dtype=float),
        "h": np.array(r["h"], dtype=float),
        "y0": np.array(r["y0"], dtype=float).reshape(-1, nx),
        "G": np.array(r["G"], dtype=float).reshape(-1, nx, d),
        "j": np.array(r["j"], dtype=np.int64),
        "phase": np.array(r["phase"], dtype=np.int64),
        "mode": np.array(r["mode"], dtype=np.int8).reshape(len(r["t0"]), run.sys.n_modes),
    }
    smp = run.samples
    jumps = tuple(run.jumps)
    if not run.set.recording.dense:
        counts = [len(r.guards) for r in jumps]
        jumps = EventLog(np.array([r.t for r in jumps], dtype=float), np.array([r.bracket for r in jumps], dtype=float),
                         np.concatenate([[0], np.cumsum(counts)]).astype(np.int64),
                         np.array([g for r in jumps for g in r.guards], dtype=np.int64))
    return HybridSolution(
        **as_arr, jumps=jumps, t_start=run.sys.t0, t_end=float(run.t),
        samples_t=np.array(smp["t"], dtype=float), samples_j=np.array(smp["j"], dtype=np.int64),
        samples_x=np.array(smp["x"], dtype=float).reshape(-1, nx),
        x_start=run.sys.x0.copy(), x_end=run.x.copy(), termination=termination, stats=run.stats,
        settings=run.set, state_names=run.sys.state_names, guard_names=run.sys.guard_names,
        p=run.p.copy(), p_names=run.sys.p_names)
