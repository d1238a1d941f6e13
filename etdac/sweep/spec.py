"""Sweep files: schema, validation, design of experiments, resolved runs and their keys.

A sweep file (TOML, see ``scenarios/sweep-fbar-delta.toml``) names a base
scenario, axes over its parameters, a number of seeds and the solver
settings.  :func:`load_sweep` checks everything and resolves every run up
front (each one through :func:`etdac.model.scenario.scenario_from_dict`, so a
point that breaks one of the paper's assumptions is reported before anything
runs or is written).

Axes
----
* ``name = [v1, v2, ...]``: explicit values (a grid axis); a value is a number
  (every agent or edge) or a list with one number per agent (``fbar``,
  ``delta``, ``alpha``, ``beta``).
* ``name = {range = [lo, hi], scale = "linear" | "log"}``: a sampled axis.
  All sampled axes together form one quasi-random design of ``samples``
  points (``[design] method = "sobol" | "lhs"``, scrambled, ``seed``), drawn
  with :mod:`scipy.stats.qmc` on the unit cube and mapped to the ranges.

The runs are the product grid x design x seeds.  Axis names are the
scenario's parameters (``gamma mu1 mu2 fbar delta alpha beta sigma nu``) and
the ends of the random initial values' ranges (``z.lo z.hi c.lo c.hi c_hat.lo
c_hat.hi``: the base must draw that quantity, ``{uniform = [lo, hi]}``) and
the parameters of the base scenario's mechanism (``mechanism.parameters.h``
for a base with ``[mechanism] name = "periodic"``; a list is per agent).
"""

from __future__ import annotations

import copy
import difflib
import enum
import hashlib
import itertools
import json
import math
import numbers
import tomllib
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from ..integrators.settings import Backend, EventRules, Record, Recording, SolverSettings, StepControl
from ..integrators.tableau import TABLEAUS
from ..model.errors import InputError
from ..model.errors import ScenarioError
from ..model.scenario import Scenario, read_scenario_file, scenario_from_dict
from .codeid import code_digest

__all__ = ["SweepError", "Axis", "RunSpec", "Sweep", "load_sweep", "sweep_from_dict", "run_key"]

PARAMETER_AXES = ("gamma", "mu1", "mu2", "fbar", "delta", "alpha", "beta", "sigma", "nu")
AGENT_AXES = ("fbar", "delta", "alpha", "beta")
RANGE_AXES = ("z.lo", "z.hi", "c.lo", "c.hi", "c_hat.lo", "c_hat.hi")
_TOP_KEYS = ("name", "base", "t_final", "seeds", "verify", "axes", "design", "solver", "run", "notes")
_TOP_REQUIRED = ("name", "axes", "seeds")
_DESIGN_KEYS = ("method", "samples", "seed")
_SOLVER_KEYS = ("method", "rtol", "atol", "backend", "max_step", "storm_events", "storm_window")
_RUN_KEYS = ("retries", "sample_dt", "error_window", "window_s")
_AXIS_KEYS = ("range", "scale")
#: a sweep beyond this many runs is almost certainly a typo (and would not fit one Parquet table comfortably)
MAX_RUNS = 200_000
MAX_SEEDS = 100_000


class SweepError(InputError):
    """A sweep file breaks the schema, or one of its points breaks a scenario rule."""


def _describe(value: object) -> str:
    text = repr(value)
    return f"{type(value).__name__} {text if len(text) <= 30 else text[:27] + '...'}"


def _is_number(v: object) -> bool:
    return isinstance(v, numbers.Real) and not isinstance(v, bool)


def _number(v: object, field: str) -> float:
    if not _is_number(v) or not math.isfinite(float(v)):
        raise SweepError(field, f"expected a finite number, got {_describe(v)}", "write a plain number such as 1.0")
    return float(v)


def _integer(v: object, field: str, lo: int, hi: int) -> int:
    if not isinstance(v, numbers.Integral) or isinstance(v, bool) or not lo <= v <= hi:
        raise SweepError(field, f"expected an integer in [{lo}, {hi}], got {_describe(v)}", f"write a whole number >= {lo}")
    return int(v)


def _table(v: object, field: str, allowed: Sequence[str], required: Sequence[str] = ()) -> Mapping:
    if not isinstance(v, Mapping):
        raise SweepError(field or "sweep", f"expected a table, got {_describe(v)}", "see scenarios/sweep-fbar-delta.toml")
    for key in v:
        if key not in allowed:
            close = difflib.get_close_matches(str(key), allowed, n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise SweepError(f"{field}.{key}" if field else str(key), f"unknown key{hint}; allowed: {', '.join(allowed)}",
                             "remove or rename it")
    for key in required:
        if key not in v:
            raise SweepError(f"{field}.{key}" if field else key, "is missing", "see scenarios/sweep-fbar-delta.toml")
    return v


# --------------------------------------------------------------------------
# Axes and the design
# --------------------------------------------------------------------------
class Scale(enum.Enum):
    """Spacing of a sampled axis."""

    LINEAR = "linear"
    LOG = "log"


@dataclass(frozen=True)
class Axis:
    """One swept quantity: explicit ``values`` (grid) or a sampled ``lo..hi`` range."""

    name: str
    values: tuple | None = None        # grid: numbers or per-agent tuples
    lo: float | None = None            # sampled
    hi: float | None = None
    scale: Scale = Scale.LINEAR

    @property
    def sampled(self) -> bool:
        return self.values is None

    def from_unit(self, u: np.ndarray) -> np.ndarray:
        """Map points of [0, 1) to the range (geometric for ``log``)."""
        if self.scale == Scale.LOG:
            return np.exp(np.log(self.lo) + u * (np.log(self.hi) - np.log(self.lo)))
        return self.lo + u * (self.hi - self.lo)


#: Axes over a mechanism's parameters: ``mechanism.parameters.NAME`` (the base scenario's [mechanism] has NAME).
MECHANISM_AXIS = "mechanism.parameters."


def _mechanism_axes(axes: object, base: dict, n: int) -> dict:
    """The axes table with ``mechanism.parameters.NAME`` flattened (TOML reads the unquoted dotted key as nested
    tables) and each such NAME checked against the base scenario's mechanism."""
    if not isinstance(axes, dict):
        return axes
    out = {k: v for k, v in axes.items() if k != "mechanism"}
    nested = axes.get("mechanism")
    if nested is not None:
        params = nested.get("parameters") if isinstance(nested, dict) and set(nested) == {"parameters"} else None
        if not isinstance(params, dict):
            raise SweepError("axes.mechanism", "only the mechanism's parameters can be swept",
                             "write mechanism.parameters.NAME = [v1, v2] (the mechanism is the base scenario's)")
        out.update({MECHANISM_AXIS + k: v for k, v in params.items()})
    names = [k for k in out if isinstance(k, str) and k.startswith(MECHANISM_AXIS)]
    if names:
        from ..model.mechanisms import resolve
        try:
            mech = resolve(base.get("mechanism"), max(n, 1))[0]
        except InputError as err:
            raise SweepError(f"base: {err.field}", err.problem, err.fix) from None
        known = [p.name for p in mech.parameters]
        for k in names:
            if k[len(MECHANISM_AXIS):] not in known:
                raise SweepError(f"axes.{k}", f"is not a parameter of the base scenario's mechanism {mech.id}",
                                 f"use one of: {', '.join(known)}" if known else
                                 "give the base scenario a [mechanism] with parameters (etdac mechanisms lists them)")
    return out


def _grid_value(v: object, field: str, name: str, n: int) -> float | tuple:
    if isinstance(v, list):
        if name not in AGENT_AXES and not name.startswith(MECHANISM_AXIS):
            raise SweepError(field, f"a list value is per agent, and {name} is not a per-agent parameter",
                             "give one number")
        if len(v) != n:
            raise SweepError(field, f"expected {n} values (one per agent), got {len(v)}", f"give {n} numbers")
        return tuple(_number(x, f"{field}[{k + 1}]") for k, x in enumerate(v))
    return _number(v, field)


def _axis(name: object, spec: object, n: int) -> Axis:
    field = f"axes.{name}"
    if name not in PARAMETER_AXES + RANGE_AXES and not str(name).startswith(MECHANISM_AXIS):
        close = difflib.get_close_matches(str(name), PARAMETER_AXES + RANGE_AXES, n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise SweepError(field, f"not a sweepable quantity{hint}; allowed: {', '.join(PARAMETER_AXES + RANGE_AXES)}",
                         "rename the axis")
    if isinstance(spec, list):
        if not spec:
            raise SweepError(field, "has no values", "give at least one value")
        values = tuple(_grid_value(v, f"{field}[{k + 1}]", name, n) for k, v in enumerate(spec))
        if len(set(values)) != len(values):
            raise SweepError(field, "repeats a value (the runs would be duplicates)", "list each value once")
        return Axis(name, values=values)
    t = _table(spec, field, _AXIS_KEYS, ("range",))
    rng = t["range"]
    if not isinstance(rng, list) or len(rng) != 2:
        raise SweepError(f"{field}.range", f"expected [low, high], got {_describe(rng)}", "write e.g. range = [1.0, 10.0]")
    lo, hi = _number(rng[0], f"{field}.range[1]"), _number(rng[1], f"{field}.range[2]")
    if not lo < hi:
        raise SweepError(f"{field}.range", f"low end {lo:g} is not below high end {hi:g}", "write [low, high], low < high")
    text = t.get("scale", "linear")
    if text not in ("linear", "log"):
        raise SweepError(f"{field}.scale", f"expected 'linear' or 'log', got {_describe(text)}", "choose one of them")
    scale = Scale(text)
    if scale == Scale.LOG and lo <= 0:
        raise SweepError(f"{field}.range", f"a log scale needs a positive range, got low end {lo:g}", "use scale = 'linear'")
    return Axis(name, lo=lo, hi=hi, scale=scale)


def unit_design(method: str, dims: int, samples: int, seed: int) -> np.ndarray:
    """``samples`` points of [0, 1)^dims: scrambled Sobol or Latin hypercube (:mod:`scipy.stats.qmc`)."""
    from scipy.stats import qmc
    if method == "lhs":
        return qmc.LatinHypercube(d=dims, seed=seed).random(samples)
    sampler = qmc.Sobol(d=dims, scramble=True, seed=seed)
    with warnings.catch_warnings():
        # scipy warns that a non-power-of-2 count loses Sobol's balance; the first n points remain a valid design
        warnings.filterwarnings("ignore", message=".*balance properties.*", category=UserWarning)
        return sampler.random(samples)


# --------------------------------------------------------------------------
# Resolved runs
# --------------------------------------------------------------------------
@dataclass(frozen=True)
class RunSpec:
    """One run of a sweep, ready to ship to a worker (plain data, no CasADi objects).

    ``scenario`` is the resolved scenario in file form (``Scenario.to_dict()``,
    random draws included), so a worker rebuilds exactly this closed loop.
    ``code`` is the client's :func:`.codeid.code_digest`, part of ``key``: a
    worker running other code (an external cluster started from another
    checkout) refuses the run instead of filing its row under this key.
    """

    key: str
    point: int                 # index of the parameter point (grid x design), from 0
    seed: int
    values: tuple              # ((axis name, value), ...); per-agent values as tuples
    scenario: dict
    solver: dict
    verify: bool
    sample_dt: float
    error_window: float
    window_s: float = 10.0
    code: str = ""


#: What a row holds; part of every key, so a table written with other columns (before the window-trend
#: columns, or with dense verification) is recomputed rather than mixed with new rows.
ROW_VERSION = 2


def run_key(scenario: Scenario, solver: SolverSettings, verify: bool, error_window: float,
            window_s: float = 10.0) -> str:
    """Key of a run: SHA-256 of the resolved scenario, the solver settings, what is measured and etdac's code.

    The code is etdac's version and the digest of its row-determining source (:func:`.codeid.code_digest`):
    a sweep folder rerun after the code changed recomputes its rows instead of mixing old and new.
    """
    from .. import __version__
    text = json.dumps({"scenario": scenario.content_hash(), "solver": solver.as_dict(), "verify": bool(verify),
                       "error_window": error_window, "window_s": window_s, "row": ROW_VERSION,
                       "etdac": __version__, "code": code_digest()},
                      sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(text.encode("ascii")).hexdigest()[:24]


@dataclass(frozen=True)
class Sweep:
    """A validated sweep file and all its runs."""

    name: str
    source: str
    axes: tuple
    seeds: tuple
    solver: SolverSettings
    verify: bool
    retries: int
    runs: tuple
    notes: tuple = ()

    @property
    def axis_names(self) -> tuple:
        return tuple(a.name for a in self.axes)


def _name(name: object) -> str:
    """The file's ``name``: printable, 1-100 characters (it names folders and report titles)."""
    if not isinstance(name, str) or not 0 < len(name) <= 100 or any(not ch.isprintable() for ch in name):
        raise SweepError("name", f"expected a printable name of 1-100 characters, got {_describe(name)}", "rename it")
    return name


def _base_dict(base: object, where: Path | None) -> dict:
    if base == "paper" or base is None:
        text = resources.files("etdac").joinpath("data", "paper.toml").read_text(encoding="utf-8")
        return tomllib.loads(text)
    if not isinstance(base, str):
        raise SweepError("base", f"expected 'paper' or a path, got {_describe(base)}", "write base = \"paper\"")
    path = Path(base) if where is None or Path(base).is_absolute() else where.parent / base
    try:  # the scenario loader's reader: a regular file of bounded size (not /dev/zero, not a FIFO)
        return read_scenario_file(path)
    except ScenarioError as err:
        if not path.exists():
            raise SweepError("base", f"scenario file {str(path)!r} not found", "give a path relative to the sweep file") from None
        raise SweepError("base", f"scenario file {str(path)!r}: {err.problem}", err.fix or "give a valid scenario TOML") from None


def _apply(base: dict, name: str, value) -> None:
    """Set one axis value in a (copied) scenario mapping."""
    if name in PARAMETER_AXES:
        base.setdefault("parameters", {})[name] = list(value) if isinstance(value, tuple) else value
        return
    if name.startswith(MECHANISM_AXIS):   # the scenario's --set path (it makes [mechanism.parameters])
        from ..model.variants import apply_overrides
        new, _ = apply_overrides(base, {name: list(value) if isinstance(value, tuple) else value})
        base.clear()
        base.update(new)
        return
    qty, end = name.split(".")
    spec = base.get("initial", {}).get(qty)
    if not (isinstance(spec, Mapping) and "uniform" in spec):
        raise SweepError(f"axes.{name}", f"the base scenario does not draw initial.{qty} at random",
                         f"make initial.{qty} = {{uniform = [lo, hi]}} in the base scenario")
    lo, hi = list(spec["uniform"])
    base["initial"][qty] = {"uniform": [value, hi] if end == "lo" else [lo, value]}


def _solver(t: Mapping, verify: bool, sample_dt: float) -> SolverSettings:
    kw: dict = {}  # the sweep file's flat keys, sorted into their groups below
    method = t.get("method", "DP5")
    if method not in TABLEAUS:
        raise SweepError("solver.method", f"unknown method {method!r}", f"choose one of {', '.join(TABLEAUS)}")
    for key in ("rtol", "atol", "max_step", "storm_window"):
        if key in t:
            kw[key] = _number(t[key], f"solver.{key}")
            if not 0 < kw[key] <= (1.0 if key in ("rtol", "atol") else 1e9):
                raise SweepError(f"solver.{key}", f"{kw[key]:g} is out of range", "use a positive value (tolerances <= 1)")
    if "storm_events" in t:
        kw["storm_events"] = _integer(t["storm_events"], "solver.storm_events", 1, 10**9)
    backend = t.get("backend", "auto")
    if backend not in ("auto", "native", "python"):
        raise SweepError("solver.backend", f"expected 'auto', 'native' or 'python', got {_describe(backend)}",
                         "the sweep needs the global loop (async keeps no grid samples)")
    # events only, verified or not: a verified run is verified while it is simulated (streaming)
    record = Record.EVENTS
    try:
        steps = StepControl(**{k: kw[k] for k in ("rtol", "atol", "max_step") if k in kw})
        events = EventRules(**{k: kw[k] for k in ("storm_window", "storm_events") if k in kw})
        return SolverSettings(tableau=TABLEAUS[method], backend=Backend(backend), steps=steps, events=events,
                              recording=Recording(record, sample_dt=sample_dt))
    except ValueError as err:
        raise SweepError("solver", str(err), "see SolverSettings") from None


def _seeds(v: object) -> tuple:
    if isinstance(v, list):
        if not v:
            raise SweepError("seeds", "is empty", "give a count or a list of seeds")
        seeds = tuple(_integer(s, f"seeds[{k + 1}]", 0, 2**63 - 1) for k, s in enumerate(v))
        if len(set(seeds)) != len(seeds):
            raise SweepError("seeds", "repeats a seed", "list each seed once")
        return seeds
    return tuple(range(_integer(v, "seeds", 1, MAX_SEEDS)))


def sweep_from_dict(data: object, *, source: str = "<dict>", path: Path | None = None) -> Sweep:
    """Validate a sweep mapping and resolve all its runs.

    Raises
    ------
    SweepError
        Schema violations; any point's scenario error, with the point's values.
    """
    top = _table(data, "", _TOP_KEYS, _TOP_REQUIRED)
    name = _name(top["name"])
    base = _base_dict(top.get("base", "paper"), path)
    n = base.get("agents") if isinstance(base.get("agents"), int) else 0
    raw_axes = _mechanism_axes(top["axes"], base, n)
    axes_t = _table(raw_axes, "axes", PARAMETER_AXES + RANGE_AXES + tuple(
        k for k in (raw_axes if isinstance(raw_axes, dict) else ()) if str(k).startswith(MECHANISM_AXIS)))
    if not axes_t:
        raise SweepError("axes", "has no axis", "add e.g. fbar = [5.0, 10.0]")
    axes = tuple(_axis(k, v, n) for k, v in axes_t.items())
    design = _table(top.get("design", {}), "design", _DESIGN_KEYS)
    sampled = [a for a in axes if a.sampled]
    method = design.get("method", "sobol")
    if method not in ("sobol", "lhs"):
        raise SweepError("design.method", f"expected 'sobol' or 'lhs', got {_describe(method)}", "choose one of them")
    if sampled and "samples" not in design:
        raise SweepError("design.samples", f"is missing; the sampled axes {', '.join(a.name for a in sampled)} need it",
                         "add [design] samples = 16")
    samples = _integer(design.get("samples", 1), "design.samples", 1, MAX_RUNS)
    dseed = _integer(design.get("seed", 0), "design.seed", 0, 2**63 - 1)
    seeds = _seeds(top["seeds"])
    verify = top.get("verify", False)
    if not isinstance(verify, bool):
        raise SweepError("verify", f"expected true or false, got {_describe(verify)}", "write verify = true")
    run_t = _table(top.get("run", {}), "run", _RUN_KEYS)
    retries = _integer(run_t.get("retries", 2), "run.retries", 0, 10)
    t_final = _number(top.get("t_final", base.get("t_final", 1.0)), "t_final")
    if not 0 < t_final <= 1e6:
        raise SweepError("t_final", f"{t_final:g} is out of range", "use a horizon in (0, 1e6] s")
    sample_dt = _number(run_t.get("sample_dt", min(0.01, t_final / 100)), "run.sample_dt")
    ew = _number(run_t.get("error_window", 0.1), "run.error_window")
    if not 0 < sample_dt <= t_final / 10:
        raise SweepError("run.sample_dt", f"{sample_dt:g} s is out of range", f"use a grid in (0, {t_final / 10:g}] s")
    if not 0 < ew <= 1:
        raise SweepError("run.error_window", f"{ew:g} is not a fraction in (0, 1]", "e.g. 0.1 (the last 10 % of the horizon)")
    window_s = _number(run_t.get("window_s", min(10.0, t_final)), "run.window_s")  # VerifySettings: 10 s
    if not 0 < window_s <= t_final:
        raise SweepError("run.window_s", f"{window_s:g} s is out of range",
                         f"use a window of the trend columns in (0, {t_final:g}] s (default 10 s, at most t_final)")
    if t_final / window_s > 100_000:
        raise SweepError("run.window_s", f"{window_s:g} s gives more than 100000 windows", "use longer windows")
    solver = _solver(_table(top.get("solver", {}), "solver", _SOLVER_KEYS), verify, sample_dt)
    notes = top.get("notes", [])
    if not (isinstance(notes, list) and all(isinstance(s, str) and len(s) <= 2000 for s in notes)):
        raise SweepError("notes", "expected a list of strings", "write notes = [\"...\"]")

    # the count first, from the axis lengths: 8 axes of 20 values are 2.6e10 tuples, never to be built
    total = math.prod(len(a.values) for a in axes if not a.sampled) * (samples if sampled else 1) * len(seeds)
    if total > MAX_RUNS:
        raise SweepError("axes", f"{total} runs exceed the limit of {MAX_RUNS}", "split the sweep")
    grid = list(itertools.product(*[a.values for a in axes if not a.sampled]))
    design_pts = unit_design(method, len(sampled), samples, dseed) if sampled else np.zeros((1, 0))
    mapped = [tuple(a.from_unit(design_pts[:, k]).tolist()) for k, a in enumerate(sampled)]
    names = [a.name for a in axes if not a.sampled] + [a.name for a in sampled]
    runs, point = [], 0
    for g in grid:
        for m in range(design_pts.shape[0]):
            values = tuple(zip(names, tuple(g) + tuple(col[m] for col in mapped)))
            for seed in seeds:
                runs.append(_resolve(base, values, seed, t_final, solver, verify, sample_dt, ew, point, source,
                                     window_s))
            point += 1
    keys = [r.key for r in runs]
    if len(set(keys)) != len(keys):
        raise SweepError("axes", "two runs resolve to the same scenario (duplicate key)", "remove the duplicate values")
    return Sweep(name, source, axes, seeds, solver, verify, retries, tuple(runs), tuple(notes))


def _format_values(values: tuple) -> str:
    return ", ".join(f"{k}={v!r}" for k, v in values)


def _resolve(base, values, seed, t_final, solver, verify, sample_dt, ew, point, source, window_s) -> RunSpec:
    d = copy.deepcopy(base)
    for name, v in values:
        _apply(d, name, v)
    d["seed"] = seed
    try:
        # the base's own horizon first, then cut: phases beyond t_final are dropped as `--t-final` does
        sc = scenario_from_dict(d).with_t_final(t_final)
    except InputError as err:
        raise SweepError(f"{source}: point {_format_values(values)}, seed {seed}: {err.field}", err.problem,
                         err.fix or "change the axis values") from None
    return RunSpec(run_key(sc, solver, verify, ew, window_s), point, seed, values, sc.to_dict(), solver.as_dict(),
                   verify, sample_dt, ew, window_s, code_digest())


def load_sweep(path: str | Path) -> Sweep:
    """Read, validate and resolve a sweep TOML file (errors name the file and the field)."""
    where = Path(path)
    try:  # the scenario loader's reader: a regular file of bounded size (not /dev/zero, not a FIFO)
        data = read_scenario_file(where, kind="sweep")
    except ScenarioError as err:
        raise SweepError(err.field, err.problem, err.fix) from None
    try:
        return sweep_from_dict(data, source=str(where), path=where)
    except SweepError as err:
        if err.field.startswith(str(where)):
            raise
        raise SweepError(f"{where}: {err.field}", err.problem, err.fix) from None
