"""The event loop in compiled code: CasADi-generated C plus ``native_loop.c``.

The Python loop in :mod:`.hybrid` makes several CasADi calls per stop, each
costing tens of microseconds.  Here the same functions are generated as C by
``casadi.CodeGenerator`` and driven by a C transcription of the same
algorithm, compiled once with the machine's C compiler and cached by a content
hash of the source, so a second run of the same model loads in milliseconds.
"""

from __future__ import annotations

import ctypes
import dataclasses
import functools
import hashlib
import os
import signal
import tempfile
import threading
import time
from importlib import resources
from pathlib import Path

import casadi as ca
import numpy as np

# the compile cache lives in .cache; these names are re-exported (the verification kernel builds through them)
from .cache import (_authentic, _file_digest, build_library, cache_dir, cached_library,  # noqa: F401
                    compiler, expand_includes, load_library, obtain_library, private_cache_dir, read_alias,
                    write_alias)
from .codes import termination_of
from .compiled import CompiledSystem
from .solution import EventLog, HybridSolution, JumpRecord, SolverStats
from .tableau import ErrorNorm


class _Settings(ctypes.Structure):
    _fields_ = [(n, ctypes.c_double) for n in ("rtol", "atol", "root_tol", "simultaneity", "switch_tol",
                                                 "max_step", "first_step")] + [
        ("max_steps", ctypes.c_longlong), ("storm_window", ctypes.c_double),
        ("storm_events", ctypes.c_longlong), ("store_dense", ctypes.c_int),
        ("progress_every", ctypes.c_longlong), ("sample_dt", ctypes.c_double), ("max_memory", ctypes.c_double),
        ("chunk_dt", ctypes.c_double), ("halt", ctypes.POINTER(ctypes.c_int))]


class _Stats(ctypes.Structure):
    _fields_ = [(n, ctypes.c_longlong) for n in ("steps", "rejected_steps", "flow_evaluations",
                                                   "function_calls", "jumps", "guard_firings",
                                                   "switch_stops", "time_event_stops", "root_iterations")] + [
        ("max_root_bracket", ctypes.c_double)]


def _result_type(nx: int) -> type:
    D, L = ctypes.POINTER(ctypes.c_double), ctypes.POINTER(ctypes.c_longlong)

    class _Result(ctypes.Structure):
        _fields_ = [("n_steps", ctypes.c_longlong), ("cap_steps", ctypes.c_longlong),
                    ("t0", D), ("h", D), ("y0", D), ("G", D), ("j", L), ("phase", L),
                    ("mode", ctypes.POINTER(ctypes.c_byte)),
                    ("n_jumps", ctypes.c_longlong), ("cap_jumps", ctypes.c_longlong),
                    ("n_fired", ctypes.c_longlong), ("cap_fired", ctypes.c_longlong),
                    ("n_vals", ctypes.c_longlong), ("cap_vals", ctypes.c_longlong),
                    ("jt", D), ("jbracket", D), ("jvals", D),
                    ("jstart", L), ("jcount", L), ("fired", L), ("jvstart", L), ("jwhere", L),
                    ("t_end", ctypes.c_double), ("x_end", ctypes.c_double * max(nx, 1)),
                    ("termination", ctypes.c_int), ("stats", _Stats),
                    ("n_samples", ctypes.c_longlong), ("cap_samples", ctypes.c_longlong),
                    ("st", D), ("sx", D), ("sj", L)]
    return _Result


_PROGRESS = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_double, ctypes.c_int)


class RunStopped(Exception):
    """The chunks' consumer stopped the run (:func:`.segments.simulate_segments` closed early)."""


class Poll:
    """The callback of the C loops: reports progress and lets SIGINT/SIGTERM stop the loop.

    An exception cannot cross a ctypes callback (it is printed and ignored),
    and Python runs a pending signal handler at the callback's entry, before
    any ``try`` in it.  So while C runs (``with Poll(...) as poll:``) SIGINT
    and SIGTERM only record themselves; the C loop calls this every few
    thousand passes and stops when a signal is pending; on leaving the block
    the previous handlers are restored and the signal is delivered to them
    (KeyboardInterrupt for SIGINT), as if it had arrived just then.  A signal
    that is ignored (``SIG_IGN``: a job started in the background of a script
    ignores SIGINT) stays ignored: no handler is installed over it.
    """

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self, progress=None, on_chunk=None, stop: ctypes.c_int | None = None) -> None:
        self.progress, self.error, self.pending = progress, None, []
        self.on_chunk, self.stop = on_chunk, stop
        self.c_callback = _PROGRESS(self)
        self._old: dict = {}

    def __call__(self, t: float, kind: int) -> int:
        if self.stop is not None and self.stop.value and self.error is None:
            self.error = RunStopped()   # the consumer of the chunks has gone (simulate_segments)
        if self.pending or self.error is not None:
            return 1
        try:
            if kind == 2:
                self.on_chunk(t)
            elif kind and self.progress is not None:
                self.progress(t)
        except Exception as err:  # noqa: BLE001 - re-raised once C has returned
            self.error = err
            return 1
        return 0

    def _record(self, signum, frame) -> None:
        self.pending.append(signum)

    def __enter__(self) -> "Poll":
        if threading.current_thread() is threading.main_thread():  # only there can handlers be set
            # None: a handler set outside Python, which could not be restored
            self._old = {sig: signal.signal(sig, self._record) for sig in self.SIGNALS
                         if signal.getsignal(sig) not in (signal.SIG_IGN, None)}
        return self

    def __exit__(self, *exc) -> None:
        for sig, handler in self._old.items():
            signal.signal(sig, handler)
        if self.pending and exc[0] is None:
            signal.raise_signal(self.pending[0])  # now to the restored handler
        if self.error is not None and exc[0] is None:
            raise self.error


class NativeModel:
    """A compiled event loop for one :class:`CompiledSystem`.

    A warm start (the structure's library built before) goes through the
    warm-start alias (:func:`structure_digest`) and builds no CasADi Function;
    otherwise the library is found, or built, under its content key.
    """

    def __init__(self, cs: CompiledSystem) -> None:
        self.cs = cs
        self.Result = _result_type(cs.system.n_state)
        digest = structure_digest(cs)
        warm = read_alias("etdac", digest, MAX_ALIAS_INSTRUCTIONS) if digest is not None else None
        self.lib = None
        if warm is not None:
            try:
                self.so_path, self.lib = warm[0], self._attach(warm[0])
            except (RuntimeError, OSError):  # refused (not authentic, not this layout): only a miss
                self.lib = None
        if self.lib is None:
            self.so_path = self._obtain(cs)
            self.lib = self._attach(self.so_path)
            if digest is not None:
                write_alias("etdac", digest, self.so_path, cs.steps[0].n_instructions())

    @staticmethod
    def _obtain(cs: CompiledSystem) -> Path:
        """The library under its content key: found in the cache, or generated and compiled."""
        fns = _functions(cs)
        head, loop = _header(cs), _loop_text()
        # The library's name hashes what determines its content (the serialised
        # Functions, the loop and the flag policy: the flags follow from the
        # source, hence from the key, unless $ETDAC_CFLAGS sets them), so a
        # cached build is found without running CasADi's code generator
        # (0.1-0.3 s per run on the paper model).
        key = "\0".join([ca.__version__, os.environ.get("ETDAC_CFLAGS", ""), _LOOP_CFLAGS_POLICY, head,
                         _expanded_loop()] + [f.serialize() for f in fns])
        def make() -> tuple[str, list[str]]:  # only when no authentic build exists, under the build lock
            source = _source(fns, head, loop)
            return source, _loop_cflags(len(source))
        return obtain_library("etdac", key, make)

    def _attach(self, so: Path) -> ctypes.CDLL:
        """Load ``so`` (authenticated by :func:`load_library`) and check its result layout is this model's."""
        lib = load_library(so)
        lib.etdac_result_size.restype = ctypes.c_longlong
        if lib.etdac_result_size() != ctypes.sizeof(self.Result):
            raise RuntimeError("native result layout mismatch (rebuild the cache)")
        lib.etdac_simulate.restype = ctypes.c_int
        lib.etdac_free.restype = None
        return lib

    def run(self, system, settings, time_events: np.ndarray, progress=None, start=None, *,
            chunk_dt: float = 0.0, on_chunk=None, stop: ctypes.c_int | None = None) -> HybridSolution:
        """Simulate ``system`` (of this model's structure) with ``settings``; see :func:`.hybrid.simulate`.

        The values (``x0``, ``p_value``, phase starts, time events) are arguments of the compiled loop, so
        one library runs every system of the structure.  ``start = (t, x)`` starts at ``t`` from ``x`` (as
        after a time event: modes re-determined, guards at or below zero fired).  ``chunk_dt > 0`` streams:
        every ``chunk_dt`` s of simulated time the loop hands what it recorded since the last chunk to
        ``on_chunk(piece)`` (hybrid index continued) and empties its tables; the rest is returned.  The cut
        is between loop passes, never in a step: the steps and events are the one-piece run's, bit for bit.
        ``stop`` (a ``ctypes.c_int``), set non-zero by another thread, ends the run with :class:`RunStopped`;
        the loop then polls it instead of calling back, so it never waits for the interpreter lock to poll.
        """
        if system.structure != self.cs.system.structure or (not system.structure and system is not self.cs.system):
            raise ValueError("the system's structure differs from the compiled model's")
        if not (chunk_dt >= 0 and np.isfinite(chunk_dt)) or (chunk_dt > 0) != (on_chunk is not None):
            raise ValueError(f"chunk_dt must be a finite number of seconds >= 0 given with on_chunk, got {chunk_dt!r}")
        sysm = system
        st, ev, rec = settings.steps, settings.events, settings.recording
        s = _Settings(st.rtol, st.atol, ev.root_tol, ev.simultaneity, ev.switch_tol, settings.step_limit(sysm),
                      st.first_step or 0.0, settings.budgets.max_steps, ev.storm_window,
                      ev.storm_limit(sysm.n_guards), int(rec.dense), rec.progress_every, rec.sample_dt or 0.0,
                      float(settings.budgets.result_bytes), float(chunk_dt),
                      None if stop is None else ctypes.pointer(stop))
        res = self.Result()
        t_start, x0 = (sysm.t0, sysm.x0) if start is None else start
        x0 = np.ascontiguousarray(x0, dtype=float)
        pv = np.ascontiguousarray(np.append(sysm.p_value, 0.0), dtype=float)  # never a NULL pointer
        # the loop starts at phase_starts[0] in the phase of its time: a run started later
        # gives the phases already begun its start time (indices unchanged)
        starts = np.ascontiguousarray([max(p.start, t_start) for p in sysm.phases], dtype=float)
        tev = np.ascontiguousarray(time_events, dtype=float)
        dptr = lambda a: a.ctypes.data_as(ctypes.POINTER(ctypes.c_double))  # noqa: E731
        # what the chunks handed out so far cover: the next piece starts where the last one ended
        at = {"t": float(t_start), "x": x0, "j": 0, "stats": SolverStats(), "wall": time.perf_counter()}

        def piece() -> HybridSolution:
            now = time.perf_counter()
            sol = self._solution(sysm, res, settings, now - at["wall"], at["t"], at["x"], at["j"],
                                 as_arrays=on_chunk is not None)
            total = sol.stats
            sol = dataclasses.replace(sol, stats=_since(total, at["stats"]))
            at.update(t=sol.t_end, x=sol.x_end, j=at["j"] + len(sol.jumps), stats=total, wall=now)
            return sol

        try:
            with Poll(progress, (lambda t: on_chunk(piece())) if on_chunk else None, stop) as poll:
                self.lib.etdac_simulate(dptr(x0), dptr(pv), dptr(starts), ctypes.c_longlong(starts.size), dptr(tev),
                                        ctypes.c_longlong(tev.size), ctypes.byref(s), ctypes.byref(res),
                                        poll.c_callback)
            if stop is not None and stop.value:
                raise RunStopped()
            return piece()
        finally:
            self.lib.etdac_free(ctypes.byref(res))

    def _solution(self, sysm, res, settings, wall: float, t_start: float, x_start: np.ndarray,
                  j0: int = 0, as_arrays: bool = False) -> HybridSolution:
        """What the loop recorded as a solution; ``as_arrays``: a streamed segment's jumps as an EventLog (the
        readers' form: one JumpRecord per jump, 3 us each in this thread that holds the interpreter lock, is
        what a stored dense run keeps)."""
        termination = termination_of(res.termination, "the native event loop")
        nx, nm, d = sysm.n_state, sysm.n_modes, settings.tableau.dense.shape[1]
        N, K = res.n_steps, res.n_jumps

        arr = copy_array
        fired = arr(res.fired, (res.n_fired,), np.int64)
        jstart, jcount = arr(res.jstart, (K,), np.int64), arr(res.jcount, (K,), np.int64)
        jt, jbr = arr(res.jt, (K,)), arr(res.jbracket, (K,))
        offsets = np.append(jstart, res.n_fired).astype(np.int64)
        if not settings.recording.dense:
            jumps = EventLog(jt, jbr, offsets, fired)
        else:
            # what each jump changed (jumpstates.jump_states rebuilds both sides from the dense output)
            V = res.n_vals
            vals, where = arr(res.jvals, (V,)), arr(res.jwhere, (V,), np.int64)
            vo = np.append(arr(res.jvstart, (K,), np.int64), V)
            if as_arrays:
                jumps = EventLog(jt, jbr, offsets, fired, where, vals, vo, np.arange(j0 + 1, j0 + K + 1))
            else:
                vo = vo.tolist()
                jumps = tuple(JumpRecord(float(jt[k]), j0 + k + 1,
                                         tuple(int(g) for g in fired[jstart[k]:jstart[k] + jcount[k]]),
                                         where[vo[k]:vo[k + 1]], vals[vo[k]:vo[k + 1]], float(jbr[k]))
                              for k in range(K))
        M = res.n_samples
        st = res.stats
        stats = SolverStats(**{f: getattr(st, f) for f, _ in _Stats._fields_})
        stats.max_root_bracket = float(st.max_root_bracket)
        stats.wall_time = wall
        return HybridSolution(
            t0=arr(res.t0, (N,)), h=arr(res.h, (N,)), y0=arr(res.y0, (N, nx)), G=arr(res.G, (N, nx, d)),
            j=arr(res.j, (N,), np.int64), phase=arr(res.phase, (N,), np.int64),
            mode=arr(res.mode, (N, nm), np.int8), jumps=jumps, t_start=float(t_start), t_end=float(res.t_end),
            x_start=np.array(x_start, dtype=float), x_end=np.array(res.x_end[:nx]), termination=termination,
            stats=stats, settings=settings, state_names=sysm.state_names, guard_names=sysm.guard_names,
            samples_t=arr(res.st, (M,)), samples_j=arr(res.sj, (M,), np.int64), samples_x=arr(res.sx, (M, nx)),
            p=sysm.p_value.copy(), p_names=sysm.p_names)


def _since(total: SolverStats, before: SolverStats) -> SolverStats:
    """The counters of one chunk: ``total`` less ``before`` (the largest root bracket is the run's so far)."""
    out = SolverStats(**total.as_dict())
    for k, v in before.as_dict().items():
        if k not in ("max_root_bracket", "wall_time"):
            setattr(out, k, getattr(out, k) - v)
    return out


def copy_array(ptr, shape: tuple, dtype=float) -> np.ndarray:
    """A NumPy copy of a C buffer of ``prod(shape)`` elements (which C frees afterwards)."""
    n = int(np.prod(shape))
    if n == 0:
        return np.zeros(shape, dtype=dtype)
    out = np.empty(shape, dtype=dtype)
    if ctypes.sizeof(ptr._type_) != out.itemsize:
        return np.ctypeslib.as_array(ptr, shape=(n,)).astype(dtype, copy=True).reshape(shape)
    # memmove, not np.ctypeslib.as_array: that builds (and caches forever) one ctypes array type per
    # distinct length, which grows without bound when a long run is simulated segment by segment
    ctypes.memmove(out.ctypes.data, ptr, out.nbytes)
    return out


_MODELS: dict = {}


def native_model(cs: CompiledSystem) -> NativeModel:
    """The compiled loop of ``cs``, built on first use and kept for the process."""
    key = id(cs)
    if key not in _MODELS or _MODELS[key].cs is not cs:
        _MODELS[key] = NativeModel(cs)
    return _MODELS[key]


#: Range an alias's step size must lie in (the largest model ever compiled was ~3 x 10^5 instructions).
MAX_ALIAS_INSTRUCTIONS = 10**9


def step_instructions(cs: CompiledSystem) -> int:
    """Phase 0's step Function's size in CasADi instructions (what AUTO compares with its limit).

    Read from the warm-start alias when the library of ``cs`` was built
    before (no Function built); otherwise measured on the step Function.
    """
    digest = structure_digest(cs)
    warm = read_alias("etdac", digest, MAX_ALIAS_INSTRUCTIONS) if digest is not None else None
    return warm[1] if warm is not None else cs.steps[0].n_instructions()


#: The packages whose code shapes the loop's Functions: the model layer writes the expressions
#: (closed loop, laws, mechanisms, references, the parameter layout), the integrator layer turns
#: them into Functions (compiled, tableau, this module).  Whole packages, not a list of modules:
#: a list goes stale silently when code moves between modules, and a change elsewhere in them
#: costs one run the content key (the library itself is content-keyed: gcc does not run again).
#: The verification layer is not among them: its kernel is a library of its own, under its own key.
_SHAPING_PACKAGES = ("etdac.model", "etdac.integrators")


def _process_start() -> float | None:
    """When this process started (seconds since the epoch, from ``/proc``), or None where that is not known."""
    try:
        ticks = int(Path("/proc/self/stat").read_text().rsplit(")", 1)[1].split()[19])
        boot = next(int(line.split()[1]) for line in Path("/proc/stat").read_text().splitlines()
                    if line.startswith("btime "))
        return boot + ticks / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError, StopIteration):
        return None


@functools.cache
def _code_digest() -> str | None:
    """SHA-256 of the names and sources of the ``.py`` files of :data:`_SHAPING_PACKAGES` (~0.4 MB, ~3 ms).

    Once per process.  None (no warm start in this process) when a file
    changed after the process started, or the start is not known: the
    modules it imported may then be older than the files, and an alias
    written from them would give the next process a library of old code.
    """
    start = _process_start()
    if start is None:
        return None
    h = hashlib.sha256()
    for pkg in _SHAPING_PACKAGES:
        for entry in sorted((e for e in resources.files(pkg).iterdir() if e.name.endswith(".py")),
                            key=lambda e: e.name):
            if Path(str(entry)).stat().st_mtime >= start - 1.0:  # 1 s: the start is known to a clock tick
                return None
            data = entry.read_bytes()
            h.update(f"{pkg}/{entry.name}\0{len(data)}\0".encode())
            h.update(data)
    return h.hexdigest()


@functools.cache
def _loop_text() -> str:
    """``native_loop.c`` as shipped (its headers are inserted by :func:`expand_includes`)."""
    return resources.files("etdac.integrators").joinpath("native_loop.c").read_text()


@functools.cache
def _expanded_loop() -> str:
    """``native_loop.c`` with its headers inserted: what both keys hash (once per process, ~6 ms)."""
    return expand_includes(_loop_text())


def _floats(a) -> str:
    arr = np.asarray(a, dtype=float)
    return f"{arr.shape}:{arr.tobytes().hex()}"


def structure_digest(cs: CompiledSystem) -> str | None:
    """The warm-start key of ``cs``'s library: SHA-256 of what its content key is a function of.

    The content key (:meth:`NativeModel._obtain`) hashes the serialised
    Functions, which needs every Function built (0.2 s on the paper model).
    They are determined by the system's expressions, hence by its
    :attr:`~.system.HybridSystem.structure` and the code that writes them
    (:func:`_code_digest`), and by the tableau and ``n_samples``; the rest of
    the content key (CasADi's version, ``$ETDAC_CFLAGS``, the flag policy, the
    sizes and dispatch tables, the loop) is hashed here as it is there.  None
    for a system without a structure key, or when the code's digest is not
    known (:func:`_code_digest`): then only the content key is used.
    """
    sysm, tab = cs.system, cs.tableau
    code = _code_digest() if sysm.structure else None
    if code is None:
        return None
    parts = ["etdac warm-start key 1", sysm.structure, tab.name, str(tab.order), str(tab.error_order),
             str(tab.n_stages), tab.error_norm.value, str(tab.dense_order), _floats(tab.a), _floats(tab.c),
             *(_floats(e) for e in tab.errors), _floats(tab.dense), str(cs.n_samples), ca.__version__,
             np.__version__, os.environ.get("ETDAC_CFLAGS", ""), _LOOP_CFLAGS_POLICY, _header(cs),
             _expanded_loop(), code]
    return hashlib.sha256("\0".join(parts).encode()).hexdigest()


def _dense_fn(f: ca.Function, name: str) -> ca.Function:
    """The same Function with every output densified (generated C writes nonzeros only)."""
    ins = f.sx_in()
    outs = [ca.densify(o) for o in f.call(ins)]
    return ca.Function(name, ins, outs)


def _functions(cs: CompiledSystem) -> list[ca.Function]:
    """The Functions the loop calls, densified, under the names ``native_loop.c`` expects."""
    sysm = cs.system
    fns = []
    for k in range(len(sysm.phases)):
        # the step without its indicator samples: the loop samples lazily, up to the first crossing
        ins = cs.steps[k].sx_in()
        step = ca.Function(f"m_step_{k}", ins, [ca.densify(o) for o in cs.steps[k].call(ins)[:3]])
        every, ones = cs.dense_indicators(k)
        fns += [step, _dense_fn(cs.indicators[k], f"m_ind_{k}"),
                _dense_fn(cs.switch_rates[k], f"m_rate_{k}"), _dense_fn(cs.rhs[k], f"m_rhs_{k}"),
                _dense_fn(every, f"m_dind_{k}")]
        fns += [_dense_fn(f, f"m_dind_{k}_{i}") for i, f in enumerate(ones)]
    fns += [_dense_fn(g, f"m_guards_{k}") for k, g in enumerate(cs.guard_fns)]
    J = ca.horzcat(*sysm.jumps) if sysm.jumps else ca.SX(sysm.n_state, 0)
    fns.append(ca.Function("m_jumps", [sysm.t, sysm.x, sysm.p], [ca.densify(J)]))
    return fns


def _header(cs: CompiledSystem) -> str:
    """The sizes ``native_loop.c`` is compiled with, then (after a NUL) its per-phase dispatch tables."""
    sysm, tab = cs.system, cs.tableau
    nph = len(sysm.phases)
    defs = {
        "NX": sysm.n_state, "NG": sysm.n_guards, "NM": sysm.n_modes, "NP": sysm.n_params, "NPH": nph,
        "ND": tab.dense.shape[1], "NS": cs.n_samples, "NERR": len(tab.errors),
        "ERRNORM_DOP853": int(tab.error_norm is ErrorNorm.DOP853), "ORDER": tab.order,
        "ERROR_ORDER": tab.error_order, "N_ALL_STAGES": tab.n_all_stages,
    }
    head = "".join(f"#define {k} {v}\n" for k, v in defs.items())

    def table(kind: str, prefix: str) -> str:
        names = ", ".join(f"{prefix}_{k}" for k in range(nph))
        works = ", ".join(f"{prefix}_{k}_work" for k in range(nph))
        return (f"static int (*{kind}[])(const double**, double**, long long*, double*, int) = {{{names}}};\n"
                f"static int (*{kind}_WORK[])(long long*, long long*, long long*, long long*) = {{{works}}};\n")
    ni = sysm.n_guards + sysm.n_modes
    ones = ", ".join(f"m_dind_{k}_{i}" for k in range(nph) for i in range(ni)) or "0"
    one_works = ", ".join(f"m_dind_{k}_{i}_work" for k in range(nph) for i in range(ni)) or "0"
    tables = (table("STEP", "m_step") + table("IND", "m_ind") + table("RATE", "m_rate") + table("RHS", "m_rhs")
              + table("DIND", "m_dind")
              + "/* IND1[k * (NG + NM) + i]: indicator i of phase k alone on the dense output */\n"
              f"static int (*IND1[])(const double**, double**, long long*, double*, int) = {{{ones}}};\n"
              f"static int (*IND1_WORK[])(long long*, long long*, long long*, long long*) = {{{one_works}}};\n"
              + table("GUARD", "m_guards")
              + "#define JUMPS m_jumps\n#define JUMPS_WORK m_jumps_work\n")
    return head + "\0" + tables


def _source(fns: list[ca.Function], header: str, loop: str) -> str:
    """CasADi-generated C of ``fns`` between the defines and the dispatch tables, then the loop."""
    head, tables = header.split("\0")
    with tempfile.TemporaryDirectory() as tmp:
        cg = ca.CodeGenerator("model.c", {"with_header": False, "casadi_real": "double",
                                          "casadi_int": "long long"})
        for f in fns:
            cg.add(f)
        cg.generate(tmp + os.sep)
        gen = Path(tmp, "model.c").read_text()
    return head + gen + "\n" + tables + "\n" + loop


#: Generated sources above this size are compiled at -O0: gcc's optimiser is
#: superlinear on these long straight-line functions (100 agents: > 15 min at
#: -O1, ~60 s at -O0), while the paper model (0.6 MB with DP5) builds in ~8 s at -O1.
OPTIMISE_MAX_SOURCE = 1_600_000


#: Added to every default flag set.  CasADi's generated helpers (``casadi_fabs``, ``casadi_sq``,
#: ``casadi_fmin``, hundreds of calls per point of the verification kernel) are global functions, and
#: in position-independent code gcc may not inline a global function that another library could
#: interpose: each stayed a call through the PLT, even at -O2.  Nothing in these libraries is meant
#: to be interposed.  Measured on the paper's kernel (the flow Function of the first topology phase,
#: real step states, loaded by ctypes as etdac does, 8 alternating runs): 1.88 us/point at -O1 (the
#: old policy), 1.76 at -O2, 1.66 at -O1 with this flag, 1.19 at -O2 with it.  Inlining changes no
#: result (no fast-math).
NO_INTERPOSITION = "-fno-semantic-interposition"
#: Also in every default flag set: no fused multiply-add unless the source asks for one.  x86-64
#: without ``-march`` has no FMA instruction, but gcc's default ``-ffp-contract=fast`` fuses
#: ``a * b + c`` wherever the target has one (aarch64), and the newly inlined helpers give it more
#: such pairs: the loop's events and the kernel's margins must not depend on the machine's kind.
NO_CONTRACTION = "-ffp-contract=off"

#: Changes whenever :func:`_cflags` chooses differently, so cached builds are not reused across policies.
_CFLAGS_POLICY = f"-O1 up to {OPTIMISE_MAX_SOURCE} bytes, else -O0; {NO_INTERPOSITION} {NO_CONTRACTION}"


def _cflags(source_size: int = 0) -> list[str]:
    """``$ETDAC_CFLAGS``, else ``-O1``, or ``-O0`` for a source above OPTIMISE_MAX_SOURCE (with
    :data:`NO_INTERPOSITION`, :data:`NO_CONTRACTION`): the flags of a source beyond
    LOOP_O2_MAX_SOURCE (:func:`_loop_cflags`)."""
    if os.environ.get("ETDAC_CFLAGS"):
        return os.environ["ETDAC_CFLAGS"].split()
    return ["-O1" if source_size <= OPTIMISE_MAX_SOURCE else "-O0", NO_INTERPOSITION, NO_CONTRACTION]


#: Sources up to this size are compiled at -O2 (measured on the paper model, 0.7 MB with DP5,
#: warm loop on 100 s: 1.2 s of CPU against 1.45 s at -O1; the build 4.6 s of CPU against 3.3 s;
#: the paper's verification kernel, 0.19 MB, builds in 2.2 s at -O2 against 2.0 s at -O1).
#: Beyond it -O2's build time grows faster than the source (DOP853 paper model, 1.4 MB: 17 s
#: against 7 s at -O1), so :func:`_cflags` decides.  No ``-march``: a cached library must run on
#: every machine of the same kind, not only on the CPU that built it.
LOOP_O2_MAX_SOURCE = 1_000_000

_LOOP_CFLAGS_POLICY = f"-O2 up to {LOOP_O2_MAX_SOURCE} bytes, then {_CFLAGS_POLICY}"


def _loop_cflags(source_size: int) -> list[str]:
    """Flags of the compiled loop and of the verification kernel: ``$ETDAC_CFLAGS``, else -O2 (with
    :data:`NO_INTERPOSITION`, :data:`NO_CONTRACTION`) up to LOOP_O2_MAX_SOURCE, else :func:`_cflags`."""
    if not os.environ.get("ETDAC_CFLAGS") and source_size <= LOOP_O2_MAX_SOURCE:
        return ["-O2", NO_INTERPOSITION, NO_CONTRACTION]
    return _cflags(source_size)



