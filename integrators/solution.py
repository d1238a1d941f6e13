"""Typed results of a hybrid simulation on hybrid time ``(t, j)``."""

from __future__ import annotations

import contextlib
import enum
import hashlib
import hmac
import json
import math
import os
import tempfile
import zipfile
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..model.errors import InputError
from ..model.npzread import member_start
from .jumps import EventLog, JumpRecord, event_log  # noqa: F401 - re-exported: the solution's jump types
from .settings import Record, SolverSettings


class Termination(enum.Enum):
    """Why a run ended.  Only ``REACHED_T_FINAL`` is a complete run."""

    REACHED_T_FINAL = "reached t_final"
    EVENT_STORM = "event storm: too many jumps in a short time window (Zeno-like behaviour)"
    STEP_SIZE_UNDERFLOW = "step size underflow: the error control asked for a step below round-off"
    MAX_STEPS = "step budget exhausted: the allowed step attempts were made (raise it with --max-steps)"
    MEMORY_BUDGET = ("memory budget exhausted: the recorded result would exceed a quarter of the memory budget "
                     "(raise it with --max-memory SIZE, e.g. 8G)")

    @property
    def success(self) -> bool:
        return self is Termination.REACHED_T_FINAL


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
    settings : SolverSettings
        The solver settings that produced the solution (the asynchronous
        kernel's name ``Backend.ASYNC`` and ``Record.EVENTS``).
    state_names, guard_names : tuple of str
    samples_t, samples_j, samples_x : ndarray
        Grid samples (``SolverSettings.recording.sample_dt``), empty when not asked for.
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
    settings: SolverSettings = field(default_factory=SolverSettings)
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
        backend = self.settings.backend.value
        return (f"HybridSolution(t in [{self.t_start:g}, {self.t_end:g}] s, {len(self.jumps)} jumps, "
                f"{self.n_steps} steps, {len(self.state_names) or self.x_end.size} states, {kept}, "
                f"backend={backend}, termination={self.termination.name})")

    __str__ = __repr__

    def save(self, directory) -> dict:
        """Write this solution as ``directory/solution.npz`` + ``directory/solution.json``.

        The npz holds every array (steps, jumps as an event log plus what
        each changed, grid samples, ``p``); the JSON sidecar holds the schema version
        (:data:`SCHEMA_VERSION`), the counts that fix every array's shape,
        the scalars, stats, settings and names, and the npz's SHA-256.  Both
        are written atomically, the sidecar last.  For runs that keep their
        dense output; long runs keep the event log and use
        :func:`etdac.integrators.replay.replay` instead.  Returns the
        SHA-256 of both files by name.
        """
        return save_solution(self, directory)

    @classmethod
    def load(cls, directory) -> "HybridSolution":
        """Read a solution written by :meth:`save`; everything is checked, as for any file from disk.

        Raises
        ------
        SolutionFileError
            (an ``InputError``: exit code 2 in the CLI) for a missing or
            unreadable file, another schema version, an npz that does not
            match its recorded SHA-256 (corruption, tampering), arrays that
            are missing, extra or of the wrong dtype or shape, non-finite
            values, or broken invariants (ascending times and hybrid indices,
            modes of +-1, jump offsets and guard indices in range).  The npz
            is read with ``allow_pickle=False``.
        """
        return load_solution(directory)

    @property
    def has_dense(self) -> bool:
        """Whether every step's dense output was kept (``Record.DENSE``)."""
        return self.settings.recording.record is Record.DENSE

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


# --------------------------------------------------------------------------
# Saving and loading: solution.npz + solution.json (schema version, counts)
# --------------------------------------------------------------------------
#: Version of the ``solution.json`` / ``solution.npz`` pair :meth:`HybridSolution.save` writes.
#: 2: the settings in the sidecar are the nested form of :meth:`SolverSettings.as_dict`.
#: 3: a jump keeps what it changed (``jump_where``, ``jump_values``, ``jump_value_offsets``), not the
#: whole state before and after it (version 2's ``jump_x_before``/``jump_x_after``; refused).
SCHEMA_VERSION = 3
SOLUTION_NPZ, SOLUTION_JSON = "solution.npz", "solution.json"
_SCHEMA = "etdac.HybridSolution"
_COUNTS = ("steps", "state", "degree", "modes", "jumps", "fired", "samples", "params", "guards", "changed")
_MAX_COUNT = 2 ** 40


class SolutionFileError(InputError):
    """A saved solution that is missing, malformed or inconsistent (it is untrusted input)."""


def _bad(path, problem: str) -> SolutionFileError:
    return SolutionFileError(str(path), problem, "simulate again to rewrite it")


def _array_specs(n: dict, jump_changes: bool) -> dict:
    """Name -> (dtype, shape) of every array of a saved solution, from the sidecar's counts."""
    N, nx, d, nm, K, F, M, P = (n[k] for k in _COUNTS[:-2])
    f, i, b = np.float64, np.int64, np.int8
    specs = {"t0": (f, (N,)), "h": (f, (N,)), "y0": (f, (N, nx)), "G": (f, (N, nx, d)),
             "j": (i, (N,)), "phase": (i, (N,)), "mode": (b, (N, nm)),
             "x_start": (f, (nx,)), "x_end": (f, (nx,)), "p": (f, (P,)),
             "samples_t": (f, (M,)), "samples_j": (i, (M,)), "samples_x": (f, (M, nx)),
             "jump_t": (f, (K,)), "jump_bracket": (f, (K,)), "jump_offsets": (i, (K + 1,)), "jump_guards": (i, (F,))}
    if jump_changes:
        V = n["changed"]
        specs.update(jump_where=(i, (V,)), jump_values=(f, (V,)), jump_value_offsets=(i, (K + 1,)))
    return specs


class _HashingWriter:
    """A write-only stream that hashes what it passes on.

    It has no ``tell``/``seek``, so ``zipfile`` writes the npz in one forward
    pass (sizes in data descriptors instead of seeking back to the headers) and
    the digest is of exactly the bytes written, with no second read of the file.
    """

    def __init__(self, fh) -> None:
        self.fh, self.hash = fh, hashlib.sha256()

    def write(self, data) -> int:
        self.hash.update(data)
        return self.fh.write(data)

    def flush(self) -> None:
        self.fh.flush()


def _atomic(path: Path, write) -> str:
    """Write ``path`` via ``write(stream)`` on a temporary file in the same folder and a rename; its SHA-256."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            stream = _HashingWriter(fh)
            write(stream)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp creates 0600; results are meant to be shared
        os.replace(tmp, path)
        return stream.hash.hexdigest()
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def _jump_arrays(jumps) -> dict:
    log = event_log(jumps)
    out = {"jump_t": log.t, "jump_bracket": log.bracket, "jump_offsets": log.offsets, "jump_guards": log.guards}
    if log.value_offsets is not None:
        out.update(jump_where=log.where, jump_values=log.values, jump_value_offsets=log.value_offsets)
    return out


def _arrays(sol: "HybridSolution") -> dict:
    arrays = {k: np.ascontiguousarray(getattr(sol, k)) for k in
              ("t0", "h", "y0", "G", "j", "phase", "mode", "x_start", "x_end", "p", "samples_t", "samples_j")}
    arrays["samples_x"] = np.asarray(sol.samples_x, dtype=float).reshape(-1, sol.x_start.size)
    arrays.update(_jump_arrays(sol.jumps))
    return arrays


def solution_nbytes(sol: "HybridSolution") -> int:
    """Bytes of the arrays :meth:`HybridSolution.save` writes (``solution.npz`` is this plus ~1 kB of headers).

    The dense output dominates: ``8 (d + 1) n`` bytes per step for ``n``
    states and a degree-``d`` interpolant (the 20 s paper run: 37 954 steps,
    n = 64, d = 4, 97 MB of the 100 MB).
    """
    arrays = _arrays(sol)
    return int(sum(a.nbytes for a in arrays.values()))


def _write_npz(stream, arrays: dict) -> None:
    """``arrays`` as an uncompressed npz (what ``np.savez`` writes; ``np.load`` reads it) in one forward pass."""
    with zipfile.ZipFile(stream, "w", compression=zipfile.ZIP_STORED, allowZip64=True) as zf:
        for name, value in arrays.items():
            with zf.open(f"{name}.npy", "w", force_zip64=True) as fh:
                np.lib.format.write_array(fh, value, allow_pickle=False)


def save_solution(sol: "HybridSolution", directory) -> dict:
    """Write ``sol`` as ``directory/solution.npz`` and ``directory/solution.json`` (see :meth:`HybridSolution.save`).

    Returns the SHA-256 of both files by name (a run folder's manifest records
    them without reading the files again).  The npz is written uncompressed
    straight to its temporary file (numpy writes arrays in 16 MB chunks), so
    saving needs no second copy of the solution in memory.
    """
    out = Path(directory)
    arrays = _arrays(sol)
    counts = {"steps": sol.n_steps, "state": int(sol.x_start.size), "degree": int(sol.G.shape[2]),
              "modes": int(sol.mode.shape[1]), "jumps": len(sol.jumps), "fired": int(arrays["jump_guards"].size),
              "samples": int(arrays["samples_t"].size), "params": int(arrays["p"].size),
              "guards": len(sol.guard_names), "changed": int(arrays["jump_where"].size) if "jump_where" in arrays else 0}
    digest = _atomic(out / SOLUTION_NPZ, lambda stream: _write_npz(stream, arrays))
    meta = {"schema": _SCHEMA, "version": SCHEMA_VERSION, "counts": counts,
            "jump_changes": "jump_where" in arrays, "t_start": sol.t_start, "t_end": sol.t_end,
            "termination": sol.termination.name, "stats": sol.stats.as_dict(), "settings": sol.settings.as_dict(),
            "state_names": list(sol.state_names), "guard_names": list(sol.guard_names),
            "p_names": list(sol.p_names), "npz_sha256": digest}
    text = json.dumps(meta, indent=1, allow_nan=False, default=float) + "\n"
    # the sidecar last: it names the npz's digest
    return {SOLUTION_NPZ: digest, SOLUTION_JSON: _atomic(out / SOLUTION_JSON, lambda fh: fh.write(text.encode()))}


def _meta(path: Path) -> dict:
    try:
        with open(path, "rb") as fh:   # the size first: a huge (or endless) file is not read
            if os.fstat(fh.fileno()).st_size > 64 << 20:
                raise _bad(path, "is larger than 64 MB")
            raw = fh.read(64 << 20)
        meta = json.loads(raw.decode("utf-8"))
    except FileNotFoundError:
        raise _bad(path, "is missing") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise _bad(path, f"cannot be read as JSON ({err})") from None
    if not isinstance(meta, dict) or meta.get("schema") != _SCHEMA:
        raise _bad(path, f"is not an {_SCHEMA} sidecar")
    if meta.get("version") != SCHEMA_VERSION:
        raise _bad(path, f"has schema version {meta.get('version')!r}; this etdac reads version {SCHEMA_VERSION}")
    counts = meta.get("counts")
    if not isinstance(counts, dict) or set(counts) != set(_COUNTS) or not all(
            isinstance(v, int) and not isinstance(v, bool) and 0 <= v <= _MAX_COUNT for v in counts.values()):
        raise _bad(path, f"counts must be {', '.join(_COUNTS)}, each an integer >= 0")
    for key, kind in (("t_start", float), ("t_end", float), ("jump_changes", bool), ("stats", dict),
                      ("settings", dict), ("state_names", list), ("guard_names", list), ("p_names", list),
                      ("termination", str), ("npz_sha256", str)):
        value = meta.get(key)
        ok = isinstance(value, kind) or (kind is float and isinstance(value, int) and not isinstance(value, bool))
        if not ok or (kind is float and not math.isfinite(value)):
            raise _bad(path, f"field {key!r} must be a finite {kind.__name__}")
    if meta["termination"] not in Termination.__members__:
        raise _bad(path, f"termination {meta['termination']!r} is not one of {', '.join(Termination.__members__)}")
    for key, n in (("state_names", counts["state"]), ("guard_names", counts["guards"]), ("p_names", counts["params"])):
        if not all(isinstance(v, str) for v in meta[key]) or len(meta[key]) not in (n, 0):
            raise _bad(path, f"{key} must be {n} strings (or none)")
    known = SolverStats().__dict__
    stats = meta["stats"]
    if set(stats) - set(known) or not all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                          and math.isfinite(v) and v >= 0 for v in stats.values()):
        raise _bad(path, "stats must be the known counters, each a finite number >= 0")
    try:
        meta["settings"] = SolverSettings.from_dict(meta["settings"])
    except ValueError as err:
        raise _bad(path, f"settings: {err}") from None
    return meta


def _check_arrays(path: Path, a: dict, n: dict) -> None:
    """The invariants of a solution that its consumers rely on."""
    def need(ok: bool, problem: str) -> None:
        if not ok:
            raise _bad(path, problem)
    for k in ("t0", "h", "y0", "G", "x_start", "x_end", "p", "samples_t", "samples_x", "jump_t", "jump_bracket"):
        need(bool(np.all(np.isfinite(a[k]))), f"array {k} has non-finite entries")
    need(bool(np.all(a["h"] >= 0)) and bool(np.all(np.diff(a["t0"]) >= 0)), "steps must have h >= 0 and ascending t0")
    need(bool(np.all(np.diff(a["j"]) >= 0)) and bool(np.all(a["j"] >= 0)), "hybrid indices j must ascend from 0")
    need(bool(np.all(a["phase"] >= 0)), "phase indices must be >= 0")
    need(bool(np.all(np.abs(a["mode"]) == 1)), "modes must be -1 or +1")
    off = a["jump_offsets"]
    need(off[0] == 0 and off[-1] == n["fired"] and bool(np.all(np.diff(off) >= 1)),
         "jump offsets must start at 0, ascend by >= 1 and end at the number of firings")
    need(bool(np.all((a["jump_guards"] >= 0) & (a["jump_guards"] < max(n["guards"], 1)))),
         "fired guards must be guard indices")
    need(bool(np.all(np.diff(a["jump_t"]) >= 0)) and bool(np.all(a["jump_bracket"] >= 0)),
         "jump times must ascend and brackets be >= 0")
    if "jump_where" in a:
        vo = a["jump_value_offsets"]
        need(vo[0] == 0 and vo[-1] == n["changed"] and bool(np.all(np.diff(vo) >= 0)),
             "jump value offsets must start at 0, ascend and end at the number of changed entries")
        need(bool(np.all((a["jump_where"] >= 0) & (a["jump_where"] < max(n["state"], 1)))),
             "changed entries of a jump must be state indices")
        need(bool(np.all(np.isfinite(a["jump_values"]))), "array jump_values has non-finite entries")


def _read_members(path: Path, fh, specs: dict) -> dict:
    """The arrays of an npz whose SHA-256 was checked: each member stored (not deflated), with the ``.npy``
    header its array needs, read straight from the file at its offset.

    The sidecar's counts fix every array's dtype and shape; a member whose
    header claims another one (a huge shape would exhaust memory), that is
    deflated (it could expand without bound), whose size does not match its
    header or that claims more bytes than the file holds is refused before
    anything is allocated.  Reading at the offsets (``np.fromfile``, one
    copy) instead of through ``zipfile`` (a CRC per chunk and a second copy)
    halves the load time; the digest already vouches for every byte.
    """
    fmt = np.lib.format
    length = os.fstat(fh.fileno()).st_size   # what the file really holds: no size may claim more
    with zipfile.ZipFile(fh) as zf:
        infos = {i.filename: i for i in zf.infolist()}
    names = {k[:-4] for k in infos if k.endswith(".npy")}
    if names != set(specs) or len(infos) != len(specs):
        raise _bad(path, f"holds arrays {sorted(infos)}, expected {sorted(specs)}")
    arrays = {}
    for k, (dtype, shape) in specs.items():
        info = infos[f"{k}.npy"]
        if info.compress_type != zipfile.ZIP_STORED:
            raise _bad(path, f"array {k} is compressed; etdac writes solutions uncompressed")
        start = member_start(fh, info)
        if start is None:
            raise _bad(path, f"array {k} has no local zip header")
        if info.compress_size != info.file_size or start + info.file_size > length:
            raise _bad(path, f"array {k} claims {info.file_size} bytes, more than the file holds ({length} bytes)")
        fh.seek(start)
        version = fmt.read_magic(fh)
        read = fmt.read_array_header_1_0 if version == (1, 0) else fmt.read_array_header_2_0
        got_shape, fortran, got_dtype = read(fh, max_header_size=10000)
        header = fh.tell() - start
        nbytes = int(np.dtype(dtype).itemsize * math.prod(shape))
        if got_dtype != np.dtype(dtype) or tuple(got_shape) != shape or fortran or info.file_size != header + nbytes:
            raise _bad(path, f"array {k} is {got_dtype}{tuple(got_shape)}, expected {np.dtype(dtype)}{shape}")
        a = np.fromfile(fh, dtype=dtype, count=math.prod(shape))
        if a.size != math.prod(shape):
            raise _bad(path, f"array {k} is truncated")
        arrays[k] = a.reshape(shape)
    return arrays


def load_solution(directory) -> "HybridSolution":
    """Read a solution written by :meth:`HybridSolution.save`, checking every field (see there)."""
    d = Path(directory)
    meta = _meta(d / SOLUTION_JSON)
    n = meta["counts"]
    path = d / SOLUTION_NPZ
    specs = _array_specs(n, meta["jump_changes"])
    try:
        # one open file: the bytes that are hashed are the bytes that are read
        with open(path, "rb") as fh:
            if not hmac.compare_digest(hashlib.file_digest(fh, "sha256").hexdigest(), meta["npz_sha256"]):
                raise _bad(path, f"does not match the SHA-256 recorded in {SOLUTION_JSON}")
            arrays = _read_members(path, fh, specs)
    except FileNotFoundError:
        raise _bad(path, "is missing") from None
    except SolutionFileError:
        raise
    except (ValueError, OSError, EOFError, zipfile.BadZipFile, zlib.error) as err:
        raise _bad(path, f"is not a readable npz ({type(err).__name__}: {err})") from None
    for k, (dtype, shape) in specs.items():
        if arrays[k].dtype != dtype or arrays[k].shape != shape:
            raise _bad(path, f"array {k} is {arrays[k].dtype}{arrays[k].shape}, expected {np.dtype(dtype)}{shape}")
    _check_arrays(path, arrays, n)
    log = EventLog(arrays["jump_t"], arrays["jump_bracket"], arrays["jump_offsets"], arrays["jump_guards"])
    jumps = log
    if meta["jump_changes"]:
        w, v = arrays["jump_where"], arrays["jump_values"]
        # from plain lists: building the records through EventLog.__getitem__ costs 3x as much
        t, br, off, g, vo = (arrays[k].tolist() for k in ("jump_t", "jump_bracket", "jump_offsets", "jump_guards",
                                                            "jump_value_offsets"))
        jumps = tuple(JumpRecord(t[k], k + 1, tuple(g[off[k]:off[k + 1]]), w[vo[k]:vo[k + 1]], v[vo[k]:vo[k + 1]],
                                 br[k]) for k in range(len(t)))
    stats = SolverStats(**meta["stats"])
    return HybridSolution(
        t0=arrays["t0"], h=arrays["h"], y0=arrays["y0"], G=arrays["G"], j=arrays["j"], phase=arrays["phase"],
        mode=arrays["mode"], jumps=jumps, t_start=float(meta["t_start"]), t_end=float(meta["t_end"]),
        x_start=arrays["x_start"], x_end=arrays["x_end"], termination=Termination[meta["termination"]],
        stats=stats, settings=meta["settings"], state_names=tuple(meta["state_names"]),
        guard_names=tuple(meta["guard_names"]), samples_t=arrays["samples_t"], samples_j=arrays["samples_j"],
        samples_x=arrays["samples_x"], p=arrays["p"], p_names=tuple(meta["p_names"]))
