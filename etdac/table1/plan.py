"""The runs of ``etdac table1``: every mechanism on every seed, and the initialization Monte Carlo.

Per mechanism (a built-in of :func:`etdac.model.mechanisms.builtins`):

* ``main`` runs, one per seed ``s = 0 .. seeds-1``: the scenario with
  ``seed = s`` (its random ``z(0)``, ``c(0)`` drawn again, as a file with
  that seed would) to ``t_final``.  ``zero_error``, ``uniform_miet`` and the
  measured columns are taken from them.
* the initialization Monte Carlo on the shorter horizon ``init_t_final``:
  ``init-default`` runs (the scenario's own draws, seeds as above) give the
  reference band; ``init-draws`` draws ``k`` of
  ``z(0) ~ U[-Z, Z]^n`` (:data:`Z_RANGE`, ten times the paper's range),
  ``c_hat_ij(0)`` log-uniform on ``[1, 100]`` and
  ``c_ij(0) = c_hat_ij(0) * 10^U[0, 1]`` (so ``c(0) >= c_hat(0) >= 1``,
  Section III-C), each run four times: ``z(0)`` as drawn (``sum_i z_i(0) !=
  0``) and projected onto ``sum_i z_i(0) = 0`` (:func:`zero_sum`), each with
  the scenario's own gains (only ``z(0)`` changes) and with the drawn ones.  The draws
  come from ``numpy.random.default_rng((INIT_ENTROPY, k))``: the same draws
  for every mechanism (common random numbers), so mechanisms are compared on
  equal initial values.

Every run keeps the event log and grid samples every :data:`SAMPLE_DT` s (the
windowed evidence of :mod:`etdac.verification.windows`) and ends as an event
storm when more than :data:`STORM_EVENTS` jumps fall within
:data:`STORM_WINDOW` s: a mean jump spacing below 1 us, thousands of times
shorter than any interval the other mechanisms show, which ends the ``static``
trigger's Zeno-like storm in well under a second of computing instead of
filling the memory budget with ~10^7 broadcasts.
"""

from __future__ import annotations

import enum
import hashlib
import json
import math
from dataclasses import dataclass

import numpy as np

from ..integrators.settings import EventRules, Record, Recording, SolverSettings
from ..model.errors import InputError
from ..model.mechanisms import builtins

#: Window length W [s] of the windowed evidence and the limit rules (verification's default).
WINDOW_S = 10.0
#: Grid of the samples that give max |x_tilde| per window [s].
SAMPLE_DT = 0.01
#: The storm rule of every table1 run: more than STORM_EVENTS jumps within STORM_WINDOW s.
STORM_WINDOW, STORM_EVENTS = 1e-3, 1000
#: zero_error is judged only on runs at least this long [s] (2 / mu2 of the paper; the issue's T >= 200 s).
ZERO_ERROR_MIN_T = 200.0
#: Defaults of the initialization Monte Carlo: horizon [s] and draws per kind.
INIT_T_FINAL, INIT_DRAWS = 60.0, 3
#: z_i(0) ~ U[-Z_RANGE, Z_RANGE] [x]; c_hat(0) log-uniform on C_HAT_RANGE; c(0)/c_hat(0) log-uniform on [1, C_RATIO].
Z_RANGE, C_HAT_RANGE, C_RATIO = 50.0, (1.0, 100.0), 10.0
#: Entropy of the initialization draws (fixed: a rerun draws the same values).
INIT_ENTROPY = 18_005
#: What a row holds; part of every key.
ROW_VERSION = 1


class Kind(enum.Enum):
    """What a run is for."""

    MAIN = "main"                       # a seed to t_final: zero_error, uniform_miet, the measured columns
    INIT_DEFAULT = "init-default"       # the scenario's own initialization on the Monte Carlo horizon
    INIT_Z_NONZERO = "init-z-sum-nonzero"   # z(0) drawn (sum_i z_i(0) != 0), the scenario's c(0), c_hat(0)
    INIT_Z_ZERO = "init-z-sum-zero"         # the same z(0) projected onto sum_i z_i(0) = 0
    INIT_NONZERO = "init-sum-nonzero"       # z(0), c(0), c_hat(0) drawn: sum_i z_i(0) != 0
    INIT_ZERO = "init-sum-zero"             # the same draw with z(0) projected onto sum_i z_i(0) = 0


#: The kinds of the Monte Carlo draws, and what each draws.
DRAW_KINDS = {Kind.INIT_Z_NONZERO: "z(0) drawn, sum z(0) != 0, the scenario's gains",
              Kind.INIT_Z_ZERO: "z(0) drawn and projected, sum z(0) = 0, the scenario's gains",
              Kind.INIT_NONZERO: "z(0), c(0), c_hat(0) drawn, sum z(0) != 0",
              Kind.INIT_ZERO: "z(0), c(0), c_hat(0) drawn, z(0) projected, sum z(0) = 0"}


@dataclass(frozen=True)
class Table1Run:
    """One run, ready to ship to a worker (plain data; ``values`` is the sweep store's axis columns: none)."""

    key: str
    point: int
    seed: int
    mechanism: str
    kind: str
    draw: int
    scenario: dict
    solver: dict
    window_s: float
    code: str
    values: tuple = ()


@dataclass(frozen=True)
class Table1Plan:
    """Everything ``etdac table1`` runs, resolved and validated before anything is written."""

    name: str
    source: str
    mechanisms: tuple
    seeds: int
    t_final: float
    init_t_final: float
    init_draws: int
    solver: SolverSettings
    runs: tuple
    n_agents: int

    def of(self, mechanism: str, kind: Kind) -> list:
        return [r for r in self.runs if r.mechanism == mechanism and r.kind == kind.value]


def solver_settings() -> SolverSettings:
    """The solver settings of every table1 run: defaults, the event log with grid samples, the storm rule."""
    return SolverSettings(events=EventRules(storm_window=STORM_WINDOW, storm_events=STORM_EVENTS),
                          recording=Recording(Record.EVENTS, sample_dt=SAMPLE_DT))


def zero_sum(z) -> np.ndarray:
    """``z`` projected onto ``sum_i z_i = 0`` (orthogonally: ``z - mean(z)``), to round-off.

    The mean is taken with :func:`math.fsum` and the residual of the first
    subtraction is removed once more, so the sum is at the level of one
    rounding of the entries, not of n.
    """
    z = np.asarray(z, dtype=float)
    p = z - math.fsum(z) / z.size
    return p - math.fsum(p) / z.size


def init_draw(k: int, n_agents: int, n_edges: int) -> tuple:
    """Draw ``k`` of the initialization Monte Carlo: ``(z(0), c(0), c_hat(0))`` (see the module docstring)."""
    rng = np.random.default_rng((INIT_ENTROPY, k))
    z = rng.uniform(-Z_RANGE, Z_RANGE, n_agents)
    lo, hi = np.log(C_HAT_RANGE[0]), np.log(C_HAT_RANGE[1])
    c_hat = np.exp(rng.uniform(lo, hi, n_edges))
    c = c_hat * np.exp(rng.uniform(0.0, np.log(C_RATIO), n_edges))
    return z, np.maximum(c, c_hat), c_hat


def mechanism_ids(text: str | None) -> tuple:
    """``--mechanisms ID,...`` -> ids (default: every built-in); InputError naming an unknown one."""
    table = builtins()
    if text is None:
        return tuple(table)
    ids = tuple(x.strip() for x in text.split(","))
    for x in ids:
        if x not in table:
            raise InputError("--mechanisms", f"{x!r} is not a built-in mechanism",
                             f"use ids from: {', '.join(table)} (etdac mechanisms lists them)")
    if len(set(ids)) != len(ids):
        raise InputError("--mechanisms", "names a mechanism twice", "list each id once")
    return ids


def _key(sc, solver: dict, mechanism: str, kind: Kind, code: str) -> str:
    text = json.dumps({"scenario": sc.content_hash(), "solver": solver, "row": ROW_VERSION, "mechanism": mechanism,
                       "kind": kind.value, "window_s": WINDOW_S, "code": code, "what": "table1"},
                      sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(text.encode("ascii")).hexdigest()[:24]


def make_plan(data: dict, source: str, mechanisms: tuple, seeds: int, t_final: float, init_t_final: float,
              init_draws: int, code: str) -> Table1Plan:
    """Resolve every run (each scenario through the scenario rules: a bad one is refused before any run).

    ``data`` is the scenario file's mapping (not yet validated); ``code`` the workers' source digest.
    """
    from ..model.variants import scenario_with_sets, with_overrides
    solver = solver_settings()
    sd = solver.as_dict()
    runs, n = [], 0
    for m, mech in enumerate(mechanisms):
        base = [scenario_with_sets(data, [f"seed={s}", f'mechanism.name="{mech}"'], source=source)
                for s in range(seeds)]
        n = base[0].n_agents
        cases = [(Kind.MAIN, s, s, sc.with_t_final(t_final)) for s, sc in enumerate(base)]
        cases += [(Kind.INIT_DEFAULT, s, s, sc.with_t_final(init_t_final)) for s, sc in enumerate(base)]
        short = base[0].with_t_final(init_t_final)
        labels = list(short.to_dict()["initial"]["c"])
        for k in range(init_draws):
            z, c, c_hat = init_draw(k, n, len(labels))
            gains = {"initial.c": dict(zip(labels, c.tolist())), "initial.c_hat": dict(zip(labels, c_hat.tolist()))}
            for kind, zk, gk in ((Kind.INIT_Z_NONZERO, z, {}), (Kind.INIT_Z_ZERO, zero_sum(z), {}),
                                 (Kind.INIT_NONZERO, z, gains), (Kind.INIT_ZERO, zero_sum(z), gains)):
                cases.append((kind, k, k, with_overrides(short, {"initial.z": zk.tolist(), **gk})))
        for kind, seed, draw, sc in cases:
            point = m * len(Kind) + list(Kind).index(kind)
            runs.append(Table1Run(_key(sc, sd, mech, kind, code), point, seed, mech, kind.value, draw, sc.to_dict(),
                                  sd, WINDOW_S, code))
    return Table1Plan("table1", source, tuple(mechanisms), seeds, float(t_final), float(init_t_final), init_draws,
                      solver, tuple(runs), n)
