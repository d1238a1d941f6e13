"""Asynchronous, event-driven integration of the closed loop, in compiled code.

Between events every ``x_hat`` is constant, so eqs. (2), (3), (5), (6), (8),
(9) split into one local ODE per agent: agent ``i`` owns
``y_i = (z_i, f_i, c_ij.., c_hat_ij..)`` over its stored directed pairs
``(i, j)`` (size ``2 + 2 deg_i``), and ``dy_i/dt`` depends only on ``t``,
``y_i``, ``x_hat_i`` and the ``x_hat_j`` of its active neighbours.  Each agent
takes its own adaptive Dormand-Prince 5(4) steps with dense output; an indexed
min-heap (in C) holds every agent's next action -- a located guard crossing
(``f_i`` reaching 0), a located mode switch, or the end of its current step --
and a broadcast of agent ``k`` at ``T`` restarts only ``k`` and its active
neighbours from their dense output at ``T``.  The cost of an event is then
``O(deg^2)`` (``deg + 1`` restarted agents, each a step of ``O(deg)`` work)
plus ``O(log n)`` for the heap, independent of ``n``.

Event semantics are those of :func:`etdac.integrators.hybrid.simulate`, per
agent: the indicators ``f_i``, ``e_i``, ``eta_i`` (locked forms
``m e_i`` and ``(1 - m)/2 eta_i``) sampled at ``n_samples`` points of each
step, Anderson-Bjorck bracketing to ``root_tol`` with the stop at the right
end of the bracket, a mode switch where ``m s < -switch_tol``, modes from the
sign or (``|s| <= switch_tol``) the slope, every guard ``<= 0`` at the stop
or at ``stop + simultaneity`` firing in the same jump (ascending), topology
switches and ``t_final`` as time events onto which every agent steps exactly
(all agents restart there).  An agent restarted mid-step resumes with at
most the step size it had (a truncated step is no evidence that a larger one
is accurate; growing it cost ~2 rejections per event).  Differences from the global loop (all below
the tolerances; see :func:`simulate_async`) come from the step sequence: each
agent's error control sees only its own state.

The C kernel (``async_dac.c``) is generic -- the model is passed as arrays --
so it is compiled once per machine (cached by a hash of its source) and not
per scenario.  References must be sums of ``A*sin(B*t + P)``,
``A*cos(B*t + P)`` and constants (the paper's family); anything else raises
:class:`UnsupportedReference`.
"""

from __future__ import annotations

import ctypes
import dataclasses
import math
import os
import time
from dataclasses import dataclass
from importlib import resources
from typing import TYPE_CHECKING

import numpy as np

from ..model import expressions as ex
from .codes import termination_of
from .native import Poll, build_library, copy_array, load_library
from .settings import Backend, Record, SolverSettings
from .solution import EventLog, HybridSolution, SolverStats
from .tableau import DP5

if TYPE_CHECKING:
    from ..model.scenario import Scenario

#: ``record_states=None`` records what each jump changed (the firing agents' f_i and x_hat_i, O(1) per
#: firing) up to this many agents; beyond it only the event log.
RECORD_STATES_MAX_AGENTS = 200


#: How a restarted neighbour gets its state at the event time T.
_RESTART = {"dense": 0, "step": 1}


class UnsupportedReference(ValueError):
    """A reference outside the family the compiled kernel evaluates."""


@dataclass
class AsyncStats(SolverStats):
    """:class:`SolverStats` of the asynchronous integrator.

    Counts are per agent: ``steps`` and ``rejected_steps`` are local DP5 steps
    (of one agent's ``2 + 2 deg`` states), ``flow_evaluations`` local
    right-hand sides, ``restarts`` agents restarted at jumps (the fired ones
    and their active neighbours).
    """

    restarts: int = 0

    @property
    def steps_per_event(self) -> float:
        """Accepted local steps per jump (the cost per event, as a count)."""
        return self.steps / max(self.jumps, 1)


# --------------------------------------------------------------------------
# References: match sums of A*sin(B*t + P), A*cos(B*t + P) and constants
# --------------------------------------------------------------------------
_SIN, _COS, _CONST = 0, 1, 2


def _const(node) -> float | None:
    if isinstance(node, ex.Const):
        return float(node.value)
    if isinstance(node, ex.NamedConst):
        return {"pi": math.pi, "e": math.e}.get(node.name)
    if isinstance(node, ex.Neg):
        v = _const(node.operand)
        return None if v is None else -v
    if isinstance(node, ex.BinOp):
        a, b = _const(node.left), _const(node.right)
        if a is None or b is None:
            return None
        if node.op == "/" and b == 0:
            return None
        return {"+": a + b, "-": a - b, "*": a * b, "/": a / b if b else 0.0}[node.op]
    if isinstance(node, ex.Pow):
        v = _const(node.base)
        return None if v is None else float(v ** node.exponent)
    return None


def _affine(node) -> tuple[float, float] | None:
    """``(B, P)`` with ``node = B t + P``, or None."""
    c = _const(node)
    if c is not None:
        return 0.0, c
    if isinstance(node, ex.Time):
        return 1.0, 0.0
    if isinstance(node, ex.Neg):
        v = _affine(node.operand)
        return None if v is None else (-v[0], -v[1])
    if isinstance(node, ex.BinOp):
        if node.op in "+-":
            a, b = _affine(node.left), _affine(node.right)
            if a is None or b is None:
                return None
            s = 1.0 if node.op == "+" else -1.0
            return a[0] + s * b[0], a[1] + s * b[1]
        if node.op == "*":
            ca_, cb = _const(node.left), _const(node.right)
            if ca_ is not None:
                v = _affine(node.right)
                return None if v is None else (ca_ * v[0], ca_ * v[1])
            if cb is not None:
                v = _affine(node.left)
                return None if v is None else (cb * v[0], cb * v[1])
        if node.op == "/":
            cb = _const(node.right)
            v = _affine(node.left)
            if cb and v is not None:
                return v[0] / cb, v[1] / cb
    return None


def _terms(node) -> list | None:
    c = _const(node)
    if c is not None:
        return [(_CONST, c, 0.0, 0.0)]
    if isinstance(node, ex.Call) and node.func in ("sin", "cos") and len(node.args) == 1:
        arg = _affine(node.args[0])
        if arg is None:
            return None
        return [(_SIN if node.func == "sin" else _COS, 1.0, arg[0], arg[1])]
    if isinstance(node, ex.Neg):
        v = _terms(node.operand)
        return None if v is None else [(k, -A, B, P) for k, A, B, P in v]
    if isinstance(node, ex.BinOp):
        if node.op in "+-":
            a, b = _terms(node.left), _terms(node.right)
            if a is None or b is None:
                return None
            s = 1.0 if node.op == "+" else -1.0
            return a + [(k, s * A, B, P) for k, A, B, P in b]
        if node.op == "*":
            ca_, cb = _const(node.left), _const(node.right)
            if ca_ is not None:
                v = _terms(node.right)
                return None if v is None else [(k, ca_ * A, B, P) for k, A, B, P in v]
            if cb is not None:
                v = _terms(node.left)
                return None if v is None else [(k, cb * A, B, P) for k, A, B, P in v]
        if node.op == "/":
            cb = _const(node.right)
            v = _terms(node.left)
            if cb and v is not None:
                return [(k, A / cb, B, P) for k, A, B, P in v]
    return None


def reference_terms(expr: ex.Expression) -> list:
    """``[(kind, A, B, P), ...]`` with ``r(t) = sum A sin|cos(B t + P)`` (+ constants).

    Raises
    ------
    UnsupportedReference
        ``expr`` is not such a sum (the compiled kernel has no general
        expression evaluator; use :func:`etdac.integrators.hybrid.simulate`).
    """
    out = _terms(expr.tree)
    if out is None:
        raise UnsupportedReference(
            f"reference {expr.source!r} is not a sum of A*sin(B*t + P), A*cos(B*t + P) and constants; "
            "the asynchronous integrator supports only that family (use etdac.integrators.hybrid.simulate)")
    return out


# --------------------------------------------------------------------------
# The C interface
# --------------------------------------------------------------------------
_D, _L = ctypes.POINTER(ctypes.c_double), ctypes.POINTER(ctypes.c_longlong)


class _AModel(ctypes.Structure):
    _fields_ = [("n", ctypes.c_longlong), ("nph", ctypes.c_longlong), ("npair", ctypes.c_longlong),
                ("n_tev", ctypes.c_longlong), ("phase_start", _D), ("tev", _D), ("poff", _L),
                ("alpha", _D), ("beta", _D), ("delta", _D), ("fbar", _D),
                ("gamma", ctypes.c_double), ("mu1", ctypes.c_double), ("mu2", ctypes.c_double),
                ("nb", _L), ("gpair", _L), ("sigma", _D), ("nu", _D),
                ("active", ctypes.POINTER(ctypes.c_ubyte)),
                ("roff", _L), ("rkind", _L), ("rA", _D), ("rB", _D), ("rP", _D),
                ("z0", _D), ("c0", _D), ("ch0", _D), ("xh0", _D),
                ("gx_c", ctypes.c_longlong), ("gx_ch", ctypes.c_longlong), ("gx_f", ctypes.c_longlong),
                ("gx_xh", ctypes.c_longlong), ("gx_size", ctypes.c_longlong),
                ("tab_a", _D), ("tab_c", _D), ("tab_e", _D), ("tab_P", _D),
                ("order", ctypes.c_longlong), ("error_order", ctypes.c_longlong)]


class _ASettings(ctypes.Structure):
    _fields_ = [(n, ctypes.c_double) for n in ("rtol", "atol", "root_tol", "simultaneity", "switch_tol",
                                                 "max_step", "first_step")] + [
        ("max_steps", ctypes.c_longlong), ("storm_window", ctypes.c_double),
        ("storm_events", ctypes.c_longlong), ("n_samples", ctypes.c_longlong),
        ("record_states", ctypes.c_longlong), ("restart_step", ctypes.c_longlong),
        ("restart_h", ctypes.c_longlong), ("sample_dt", ctypes.c_double), ("max_memory", ctypes.c_double)]


_STAT_FIELDS = ("steps", "rejected_steps", "flow_evaluations", "function_calls", "jumps", "guard_firings",
                "switch_stops", "time_event_stops", "root_iterations", "restarts")


class _AStats(ctypes.Structure):
    _fields_ = [(n, ctypes.c_longlong) for n in _STAT_FIELDS] + [("max_root_bracket", ctypes.c_double)]


class _AResult(ctypes.Structure):
    _fields_ = [("n_jumps", ctypes.c_longlong), ("cap_jumps", ctypes.c_longlong),
                ("n_fired", ctypes.c_longlong), ("cap_fired", ctypes.c_longlong),
                ("jt", _D), ("jbracket", _D), ("jf", _D), ("jxh", _D),
                ("jstart", _L), ("jcount", _L), ("fired", _L),
                ("t_end", ctypes.c_double), ("x_end", _D), ("termination", ctypes.c_int),
                ("stats", _AStats),
                ("n_samples", ctypes.c_longlong), ("cap_samples", ctypes.c_longlong),
                ("st", _D), ("sx", _D), ("sj", _L)]


def _cflags() -> list[str]:
    return (os.environ.get("ETDAC_ASYNC_CFLAGS") or "-O2").split()


_LIB = None


def _library() -> ctypes.CDLL:
    """The compiled kernel, built once per machine and cached by a hash of its source."""
    global _LIB
    if _LIB is not None:
        return _LIB
    source = resources.files("etdac.integrators").joinpath("async_dac.c").read_text()
    so = build_library(source, "etdac_async", _cflags())
    lib = load_library(so)
    lib.etdac_async_sizes.restype = ctypes.c_longlong
    lib.etdac_async_sizes.argtypes = [ctypes.c_longlong]
    for k, T in enumerate((_AModel, _ASettings, _AResult)):
        if lib.etdac_async_sizes(k) != ctypes.sizeof(T):
            raise RuntimeError(f"async kernel layout mismatch for {T.__name__} (clear {so.parent})")
    lib.etdac_async_simulate.restype = ctypes.c_int
    lib.etdac_async_free.restype = None
    _LIB = lib
    return lib


# --------------------------------------------------------------------------
# Model arrays
# --------------------------------------------------------------------------
class _ModelArrays:
    """The scenario as the flat arrays ``AModel`` points into (kept alive here)."""

    def __init__(self, sc: Scenario, settings: SolverSettings) -> None:
        if settings.tableau is not DP5:
            raise ValueError("the asynchronous integrator implements DP5 only (SolverSettings.tableau = DP5)")
        n = sc.n_agents
        lay = sc.layout
        self.layout = lay
        par = sc.parameters
        pairs = lay.pair_array
        owner = pairs[:, 0]
        order = np.argsort(owner, kind="stable")  # owned pairs, agent-major, storage order within
        self.gpair = np.ascontiguousarray(order, dtype=np.int64)
        self.nb = np.ascontiguousarray(pairs[order, 1], dtype=np.int64)
        counts = np.bincount(owner, minlength=n)
        self.poff = np.ascontiguousarray(np.concatenate([[0], np.cumsum(counts)]), dtype=np.int64)
        self.sigma = np.ascontiguousarray(lay.per_pair(par.sigma)[order])
        self.nu = np.ascontiguousarray(lay.per_pair(par.nu)[order])
        self.active = np.ascontiguousarray(lay.adjacency[:, order], dtype=np.uint8)
        self.phase_start = np.ascontiguousarray([p.start for p in sc.phases], dtype=float)
        tev = sorted({p.start for p in sc.phases[1:]} | {float(sc.t_final)})
        self.tev = np.ascontiguousarray([t for t in tev if self.phase_start[0] < t <= sc.t_final], dtype=float)
        terms = [reference_terms(r) for r in sc.references]
        self.roff = np.ascontiguousarray(np.concatenate([[0], np.cumsum([len(t) for t in terms])]), dtype=np.int64)
        flat = [x for t in terms for x in t]
        self.rkind = np.ascontiguousarray([x[0] for x in flat], dtype=np.int64)
        self.rA, self.rB, self.rP = (np.ascontiguousarray([x[k] for x in flat], dtype=float) for k in (1, 2, 3))
        c0, ch0 = lay.per_pair(sc.c0), lay.per_pair(sc.c_hat0)
        self.c0, self.ch0 = np.ascontiguousarray(c0[order]), np.ascontiguousarray(ch0[order])
        self.z0 = np.ascontiguousarray(sc.z0, dtype=float)
        t0 = float(self.phase_start[0])
        r0 = np.array([float(r(t0)) for r in sc.references])
        self.xh0 = np.ascontiguousarray(self.z0 + r0)  # every agent broadcasts at t = 0
        self.alpha, self.beta, self.delta, self.fbar = (
            np.ascontiguousarray(getattr(par, k), dtype=float) for k in ("alpha", "beta", "delta", "fbar"))
        tab = DP5
        self.tab_a = np.ascontiguousarray(tab.a, dtype=float)
        self.tab_c = np.ascontiguousarray(tab.c, dtype=float)
        self.tab_e = np.ascontiguousarray(tab.errors[0], dtype=float)
        self.tab_P = np.ascontiguousarray(tab.dense, dtype=float)
        if self.tab_a.shape != (7, 7) or self.tab_P.shape != (7, 4):
            raise ValueError("unexpected DP5 tableau shape")
        d = lambda a: a.ctypes.data_as(_D)  # noqa: E731
        ll = lambda a: a.ctypes.data_as(_L)  # noqa: E731
        self.struct = _AModel(
            n, len(sc.phases), pairs.shape[0], self.tev.size, d(self.phase_start), d(self.tev), ll(self.poff),
            d(self.alpha), d(self.beta), d(self.delta), d(self.fbar), par.gamma, par.mu1, par.mu2,
            ll(self.nb), ll(self.gpair), d(self.sigma), d(self.nu),
            self.active.ctypes.data_as(ctypes.POINTER(ctypes.c_ubyte)),
            ll(self.roff), ll(self.rkind), d(self.rA), d(self.rB), d(self.rP),
            d(self.z0), d(self.c0), d(self.ch0), d(self.xh0),
            lay.c.start, lay.c_hat.start, lay.f.start, lay.x_hat.start, lay.size,
            d(self.tab_a), d(self.tab_c), d(self.tab_e), d(self.tab_P), tab.order, tab.error_order)


def mechanism_unsupported(scenario: Scenario) -> str | None:
    """Why this kernel cannot run ``scenario``'s mechanism (None for the paper's law).

    Its per-agent C model (``async_local.h``) is the paper's law; other
    mechanisms run on the global loops, which compile any mechanism's
    expressions.
    """
    if scenario.mechanism.is_paper:
        return None
    return f"mechanism {scenario.mechanism.id}: the asynchronous kernel implements only the paper's law (xu-dynamic)"


def simulate_async(scenario: Scenario, settings: SolverSettings | None = None, *,
                   record_states: bool | None = None, restart: str = "step", progress=None) -> HybridSolution:
    """Simulate ``scenario`` with one adaptive integrator per agent.

    Parameters
    ----------
    scenario : Scenario
        References must be sums of ``A*sin(B*t + P)``, ``A*cos(B*t + P)`` and
        constants (else :class:`UnsupportedReference`).
    settings : SolverSettings, optional
        ``rtol``, ``atol`` (per agent, RMS norm over its own state), ``root_tol``,
        ``simultaneity``, ``switch_tol``, ``n_samples``, ``max_step``,
        ``first_step``, ``max_steps`` (total local step attempts),
        ``storm_window``/``storm_events`` as in :func:`~.hybrid.simulate`;
        ``tableau`` must be DP5; ``backend`` and ``progress_every`` are ignored;
        ``sample_dt`` records every agent's state on the grid ``k * sample_dt``
        (from each agent's own dense output, as accurate as its steps) in
        ``samples_t``/``samples_j``/``samples_x``, at ``O(n)`` per sample.
    record_states : bool, optional
        Store what every jump changed: the firing agents' ``f_i`` and
        ``x_hat_i`` after it, at their :class:`~etdac.model.layout.StateLayout`
        indices (:attr:`~.solution.EventLog.where`), ``O(1)`` per firing; None
        (default) up to :data:`RECORD_STATES_MAX_AGENTS` agents.  There is no
        global dense output to rebuild the states on both sides from.
    restart : {"step", "dense"}
        How an agent interrupted mid-step by a jump gets its state at the jump
        time ``T``: ``"step"`` (default) by one fresh DP5 step from its step
        start to ``T`` (5th order, 7 local flow evaluations), ``"dense"`` from
        the 4th-order dense output, as the global loop does.  The global
        loop's steps are short (every agent's step is cut at every agent's
        event), so its dense output is accurate; the asynchronous steps are
        longer, and on the ring tests restarting from the dense output
        made event times about 5x less accurate than the global loop's.
    progress : callable, optional
        Called with the simulated time every few thousand actions.

    Returns
    -------
    HybridSolution
        ``jumps`` (``t``, ``j``, ``guards`` ascending, ``bracket``, states as
        above), ``stats`` (:class:`AsyncStats`, counts per agent-step),
        ``termination``, ``t_end`` and ``x_end`` (layout order).  There is no
        global dense output: the step arrays (``t0``, ``h``, ``y0``, ``G``, ...)
        are empty, since every agent has its own step sequence.

    Notes
    -----
    Differences from :func:`etdac.integrators.hybrid.simulate`, all at the
    level of the tolerances:

    * each agent's step sizes come from its own error estimate, and its steps
      are not cut at other agents' stops, so the trajectories differ by
      ``O(rtol)`` (event times agree to the accuracy the integrators have);
    * at a stop, only the agents it restarts (the one that stops; at a jump the
      fired agents and their active neighbours) have their modes re-locked; the
      global loop re-locks every agent, which can differ only for a switching
      function then within ``switch_tol`` of zero (the locked and the true
      flows then differ by ``O(switch_tol)``);
    * the simultaneity window and "guard already <= 0" check at a stop look at
      the agents whose next action is within ``simultaneity + 4 root_tol`` of
      it (a guard cannot be <= 0 earlier than its located crossing, as
      ``df_i/dt <= -delta_i < 0``), not at every agent;
    * at ``t_final`` the window extrapolates each agent's own last step when
      that step was not truncated (the global loop: the last global step).
    """
    if not scenario.mechanism.is_paper:
        from ..model.errors import InputError
        raise InputError("--backend", f"async: {mechanism_unsupported(scenario)}", "use --backend auto or native")
    settings = settings or SolverSettings()
    if restart not in _RESTART:
        raise ValueError(f"restart must be one of {', '.join(_RESTART)}, got {restart!r}")
    sc = scenario
    if record_states is None:
        record_states = sc.n_agents <= RECORD_STATES_MAX_AGENTS
    arrays = _ModelArrays(sc, settings)
    lay = arrays.layout
    lib = _library()
    st, ev = settings.steps, settings.events
    s = _ASettings(st.rtol, st.atol, ev.root_tol, ev.simultaneity, ev.switch_tol,
                   st.step_limit(arrays.phase_start[0], sc.t_final), st.first_step or 0.0,
                   settings.budgets.max_steps, ev.storm_window, ev.storm_limit(sc.n_agents), ev.n_samples,
                   int(bool(record_states)), _RESTART[restart], 1, settings.recording.sample_dt or 0.0,
                   float(settings.budgets.result_bytes))
    x_end = np.zeros(lay.size)
    res = _AResult()
    res.x_end = x_end.ctypes.data_as(_D)
    w0 = time.perf_counter()
    try:
        with Poll(progress) as poll:  # progress every few thousand actions; SIGINT/SIGTERM stop the kernel
            lib.etdac_async_simulate(ctypes.byref(arrays.struct), ctypes.byref(s), ctypes.byref(res),
                                     poll.c_callback)
        wall = time.perf_counter() - w0
        return _solution(res, sc, lay, settings, wall, x_end, bool(record_states))
    finally:
        lib.etdac_async_free(ctypes.byref(res))


def _solution(res, sc, lay, settings, wall, x_end, record_states) -> HybridSolution:
    termination = termination_of(res.termination, "the asynchronous integrator")
    K, nx = res.n_jumps, lay.size

    arr = copy_array
    fired = arr(res.fired, (res.n_fired,), np.int64)
    jstart, jcount = arr(res.jstart, (K,), np.int64), arr(res.jcount, (K,), np.int64)
    jt, jbr = arr(res.jt, (K,)), arr(res.jbracket, (K,))
    jumps = EventLog(jt, jbr, np.append(jstart, res.n_fired).astype(np.int64), fired)  # arrays, not K records
    if record_states:   # per jump: the firing agents' f_i, then their x_hat_i (ascending state indices)
        F = res.n_fired
        jf, jxh = arr(res.jf, (F,)), arr(res.jxh, (F,))
        owner = np.repeat(np.arange(K), jcount)
        pos, part = np.tile(np.arange(F), 2), np.repeat([0, 1], F)
        order = np.lexsort((pos, part, np.concatenate([owner, owner])))
        where = np.concatenate([lay.f.start + fired, lay.x_hat.start + fired])[order]
        values = np.concatenate([jf, jxh])[order]
        jumps = dataclasses.replace(jumps, where=where.astype(np.int64), values=values,
                                    value_offsets=2 * jumps.offsets)
    st = res.stats
    stats = AsyncStats(**{f: int(getattr(st, f)) for f in _STAT_FIELDS})
    stats.max_root_bracket = float(st.max_root_bracket)
    stats.wall_time = wall
    d = DP5.dense.shape[1]
    # no global dense output: the solution says so, and verification reads it from here
    info = dataclasses.replace(settings, backend=Backend.ASYNC).with_recording(Record.EVENTS)
    M = res.n_samples
    return HybridSolution(
        t0=np.zeros(0), h=np.zeros(0), y0=np.zeros((0, nx)), G=np.zeros((0, nx, d)),
        j=np.zeros(0, np.int64), phase=np.zeros(0, np.int64), mode=np.zeros((0, 2 * sc.n_agents), np.int8),
        jumps=jumps, t_start=float(sc.phases[0].start), t_end=float(res.t_end),
        x_start=lay.pack(sc.z0, sc.c0, sc.c_hat0, sc.parameters.fbar,
                         np.asarray(sc.z0) + np.array([float(r(sc.phases[0].start)) for r in sc.references])),
        x_end=x_end, termination=termination, stats=stats, settings=info,
        state_names=lay.names(), guard_names=tuple(f"agent {i + 1}" for i in range(sc.n_agents)),
        samples_t=arr(res.st, (M,)), samples_j=arr(res.sj, (M,), np.int64), samples_x=arr(res.sx, (M, nx)))

# --------------------------------------------------------------------------
# The kernel's local model, one agent at a time (for the equivalence tests)
# --------------------------------------------------------------------------
def local_state_index(scenario: Scenario, agent: int) -> np.ndarray:
    """Where agent ``agent``'s local state ``(z_i, f_i, c_iq.., c_hat_iq..)`` sits in the global state."""
    lay = scenario.layout
    owned = [q for q, (i, _) in enumerate(lay.pairs) if i == agent]  # storage order, as the kernel's
    return np.array([lay.z.start + agent, lay.f.start + agent] + [lay.c.start + q for q in owned]
                    + [lay.c_hat.start + q for q in owned], dtype=np.int64)


def local_model(scenario: Scenario, phase: int, agent: int, t: float, x: np.ndarray, mode) -> dict:
    """What the kernel computes for ``agent`` at the global state ``x`` (layout order), in ``phase``.

    ``mode`` is the agent's ``(m_e, m_eta)``.  Returns ``flow`` (of the local
    state, :func:`local_state_index` order, mode-locked), ``indicators``
    (``f_i``, ``e_i``, locked ``eta_i``), ``rates`` (of ``e_i`` and ``eta_i``
    along the locked flow) and ``jump`` (``x_hat_i``, ``f_i`` after a broadcast
    at ``t``): every function the kernel integrates, so that each can be
    compared with the CasADi closed loop.
    """
    arrays = _ModelArrays(scenario, SolverSettings())
    lib = _library()
    lib.etdac_async_local.restype = ctypes.c_int
    x = np.asarray(x, dtype=float)
    y = np.ascontiguousarray(x[local_state_index(scenario, agent)])
    xh = np.ascontiguousarray(x[scenario.layout.x_hat])
    m = np.ascontiguousarray(mode, dtype=float)
    dy, ind, rate, jump = np.zeros(y.size), np.zeros(3), np.zeros(2), np.zeros(2)
    d = lambda a: a.ctypes.data_as(_D)  # noqa: E731
    status = lib.etdac_async_local(ctypes.byref(arrays.struct), ctypes.c_longlong(phase), ctypes.c_longlong(agent),
                                   ctypes.c_double(t), d(y), d(xh), d(m), d(dy), d(ind), d(rate), d(jump))
    if status != 0:
        raise MemoryError("the asynchronous kernel could not allocate its buffers")
    return {"flow": dy, "indicators": ind, "rates": rate, "jump": jump}
