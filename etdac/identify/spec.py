"""Identify files: which networks (and unknowns) to try against which Table 2, checked up front.

An identify file (TOML, see ``scenarios/identify-fig2.toml``)::

    name = "identify-fig2"
    base = "paper-rings.toml"          # the scenario every candidate starts from (or "paper")

    [candidates]
    groups = [[1, 2, 3, 4], [5, 6, 7, 8]]  # every connected labelled graph on each group, all combinations
    superset = [[1, 2], ...]               # optional: the pairs a group graph may use (default: all pairs)
    force = [[1, 2]]                       # optional: edges every candidate has
    [[candidates.phases]]                  # the phases of every candidate: group graphs + these edges
    from = 0.0
    extra = [[2, 7], [4, 5]]
    [[candidates.phases]]
    from = 6.0
    extra = []

    [unknowns]
    t_final = [12.0, 20.0]             # s; each value is Table 2 on a prefix of one run to the largest
    z = [[-5.0, 5.0]]                  # ranges of z_i(0): each range is its own runs

    [target]                           # the paper's Table 2, agents in order
    total = {values = [950, ...], unit = "count"}
    min = {values = [35, ...], unit = "1e-4 s"}
    low = {values = [16, ...], unit = "1e-4 s"}

    [distance]
    weights = {total = 1.0, min = 1.0, low = 1.0}

    [seeds]
    rounds = [2, 4, 8]                 # successive halving: seeds per candidate in each round
    keep = 0.25                        # the best fraction of candidates goes on to the next round

Every candidate's scenario is resolved here (the first one through the full
scenario validation), so a bad file is reported before anything runs.
"""

from __future__ import annotations

import copy
import hashlib
import itertools
import json
import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

from ..integrators.settings import Backend, Record, Recording, SolverSettings, StepControl
from ..model.errors import InputError
from ..model.scenario import scenario_from_dict
from ..sweep.spec import SweepError, _base_dict, _describe, _integer, _name, _number, _table
from .distance import ROWS, UNIT_SECONDS, Distance, Target
from .graphs import MAX_PAIRS, all_pairs, connected_graphs
from .worker import identify_code

#: The loop every candidate runs on.  The asynchronous kernel takes the graph as data (one library for all
#: candidates); when the compiled loop does (docs/graph-as-data.md), this line becomes Backend.NATIVE -- with a
#: recording that keeps the states at the jumps (the compiled loop's Record.EVENTS keeps none, and low_i from
#: the grid alone is too large: up to 2.1x with a 1e-2 s grid, 1.2x with 1e-3 s, on the rings; docs/identify.md).
BACKEND = Backend.ASYNC
#: What a row holds; part of every run key.
ROW_VERSION = 1
_TOP = ("name", "base", "candidates", "unknowns", "target", "distance", "seeds", "solver", "run", "notes")
_TOP_REQUIRED = ("name", "candidates", "target")
_CAND = ("groups", "superset", "force", "phases")
_UNK = ("t_final", "z")
_SEEDS = ("rounds", "keep")
_SOLVER = ("rtol", "atol")
_RUN = ("retries", "sample_dt")
MAX_CANDIDATES = 100_000


@dataclass(frozen=True)
class Candidate:
    """One network (and z(0) range) to try; ``cid`` is stable: the group graphs' masks and the z range."""

    cid: str
    point: int
    masks: tuple            # per group: bit k = pair k of the group's allowed pairs
    group_edges: tuple      # per group: its edges, 1-based pairs
    phase_edges: tuple      # per phase: (from, edges)
    z: tuple                # (lo, hi)


@dataclass(frozen=True)
class IdentifyRun:
    """One candidate on one seed, ready to ship to a worker (plain data)."""

    key: str
    point: int
    seed: int
    cid: str
    scenario: dict
    solver: dict
    horizons: tuple
    code: str
    values: tuple = ()


@dataclass(frozen=True)
class Identify:
    """A validated identify file with its candidates."""

    name: str
    source: str
    base: dict
    groups: tuple
    pairs: tuple            # per group: the allowed pairs, in mask-bit order
    phases: tuple           # ((from, extra edges), ...)
    candidates: tuple
    horizons: tuple
    target: Target
    distance: Distance
    rounds: tuple
    keep: float
    solver: SolverSettings
    retries: int
    notes: tuple = ()
    base_edges: tuple | None = None   # the base scenario's group graphs (e.g. the rings), to rank them

    def scenario_dict(self, cand: Candidate, seed: int, t_final: float | None = None) -> dict:
        """The scenario of ``cand`` on ``seed`` in file form (horizon ``t_final``, default the largest)."""
        d = copy.deepcopy(self.base)
        d["topology"] = [{"from": f, "edges": [list(e) for e in edges]} for f, edges in cand.phase_edges]
        d.setdefault("initial", {})["z"] = {"uniform": list(cand.z)}
        d["seed"] = seed
        d["t_final"] = max(self.horizons) if t_final is None else t_final
        return d

    def run(self, cand: Candidate, seed: int) -> IdentifyRun:
        """The run of ``cand`` on ``seed``."""
        sc = scenario_from_dict(self.scenario_dict(cand, seed))
        text = json.dumps({"scenario": sc.content_hash(), "solver": self.solver.as_dict(), "row": ROW_VERSION,
                           "horizons": list(self.horizons), "code": identify_code(), "what": "identify"},
                          sort_keys=True, separators=(",", ":"), allow_nan=False)
        key = hashlib.sha256(text.encode("ascii")).hexdigest()[:24]
        return IdentifyRun(key, cand.point, seed, cand.cid, sc.to_dict(), self.solver.as_dict(), self.horizons,
                           identify_code())


def _edge(v: object, field: str, n: int) -> tuple:
    if not (isinstance(v, list) and len(v) == 2):
        raise SweepError(field, f"expected an edge [i, j], got {_describe(v)}", "write e.g. [1, 2]")
    a, b = (_agent(x, f"{field}[{k + 1}]", n) for k, x in enumerate(v))
    if a == b:
        raise SweepError(field, f"is a self-loop [{a}, {b}]", "join two different agents")
    return (min(a, b), max(a, b))


def _agent(v: object, field: str, n: int) -> int:
    if not isinstance(v, int) or isinstance(v, bool) or not 1 <= v <= n:
        raise SweepError(field, f"unknown agent {_describe(v)}; the base scenario has agents 1..{n}",
                         f"use agents 1..{n}")
    return int(v)


def _edges(v: object, field: str, n: int) -> tuple:
    if not isinstance(v, list):
        raise SweepError(field, f"expected a list of edges, got {_describe(v)}", "write e.g. [[1, 2], [2, 3]]")
    out = tuple(_edge(e, f"{field}[{k + 1}]", n) for k, e in enumerate(v))
    if len(set(out)) != len(out):
        raise SweepError(field, "repeats an edge", "list each edge once")
    return out


def _groups(c: Mapping, n: int) -> tuple:
    g = c["groups"]
    if not (isinstance(g, list) and g):
        raise SweepError("candidates.groups", f"expected a list of agent lists, got {_describe(g)}",
                         "write e.g. groups = [[1, 2, 3, 4], [5, 6, 7, 8]]")
    out, seen = [], set()
    for k, grp in enumerate(g):
        f = f"candidates.groups[{k + 1}]"
        if not (isinstance(grp, list) and grp):
            raise SweepError(f, f"expected a non-empty list of agents, got {_describe(grp)}", "write e.g. [1, 2, 3, 4]")
        agents = tuple(_agent(a, f"{f}[{m + 1}]", n) for m, a in enumerate(grp))
        for a in agents:
            if a in seen:
                raise SweepError(f, f"agent {a} is in two groups (or twice in one)", "put each agent in one group")
            seen.add(a)
        out.append(tuple(sorted(agents)))
    return tuple(out)


def _candidates(c: Mapping, n: int, base_phases: list) -> tuple:
    groups = _groups(c, n)
    superset = _edges(c["superset"], "candidates.superset", n) if "superset" in c else None
    force = _edges(c.get("force", []), "candidates.force", n)
    pairs = []
    for grp in groups:
        allowed = tuple(p for p in all_pairs(grp) if superset is None or p in superset)
        if len(allowed) > MAX_PAIRS:
            raise SweepError("candidates.groups", f"a group with {len(allowed)} allowed pairs has too many graphs "
                             "to enumerate", f"use groups of at most 7 agents or a superset of <= {MAX_PAIRS} pairs")
        pairs.append(allowed)
    inside = {p for ps in pairs for p in ps}
    for k, e in enumerate(force):
        if e not in inside:
            raise SweepError(f"candidates.force[{k + 1}]", f"edge {list(e)} is outside the superset of the groups' pairs",
                             "force only pairs inside one group that the superset allows")
    ph = c.get("phases", base_phases)
    if not (isinstance(ph, list) and ph):
        raise SweepError("candidates.phases", f"expected a list of phases, got {_describe(ph)}",
                         "add [[candidates.phases]] tables with from and extra")
    phases, last = [], -math.inf
    for k, p in enumerate(ph):
        f = f"candidates.phases[{k + 1}]"
        t = _table(p, f, ("from", "extra"), ("from",))
        start = _number(t["from"], f"{f}.from")
        if not start > last:
            raise SweepError(f"{f}.from", f"{start:g} s does not follow the previous phase", "list phases in time order")
        last = start
        phases.append((start, _edges(t.get("extra", []), f"{f}.extra", n)))
    return groups, tuple(pairs), force, tuple(phases)


def _target(t: Mapping, n: int) -> Target:
    rows = {}
    for row in ROWS:
        f = f"target.{row}"
        if row not in t:
            raise SweepError(f, "is missing", "give the paper's Table 2 row with values and unit")
        spec = _table(t[row], f, ("values", "unit"), ("values", "unit"))
        vals = spec["values"]
        if not isinstance(vals, list) or len(vals) != n:
            got = len(vals) if isinstance(vals, list) else _describe(vals)
            raise SweepError(f"{f}.values", f"expected {n} values (one per agent), got {got}", f"give {n} numbers")
        unit = spec["unit"]
        allowed = ("count",) if row == "total" else tuple(UNIT_SECONDS)
        if unit not in allowed:
            raise SweepError(f"{f}.unit", f"expected one of {', '.join(allowed)}, got {_describe(unit)}", "fix the unit")
        scale = 1.0 if row == "total" else UNIT_SECONDS[unit]
        xs = tuple(_number(v, f"{f}.values[{k + 1}]") * scale for k, v in enumerate(vals))
        if any(x <= 0 for x in xs):
            raise SweepError(f"{f}.values", "has a value <= 0 (the distance compares logarithms)", "give positive values")
        rows[row] = xs
    return Target(rows["total"], rows["min"], rows["low"])


def _distance(t: Mapping) -> Distance:
    w = _table(t.get("weights", {}), "distance.weights", ROWS)
    weights = {}
    for row in ROWS:
        v = _number(w.get(row, 1.0), f"distance.weights.{row}")
        if v < 0:
            raise SweepError(f"distance.weights.{row}", f"is negative ({v:g})", "give a weight >= 0")
        weights[row] = v
    if not sum(weights.values()) > 0:
        raise SweepError("distance.weights", "are all zero", "give at least one positive weight")
    return Distance(tuple(weights[r] for r in ROWS))


def _group_edges_of(base: dict, groups: tuple) -> tuple | None:
    """The base scenario's first-phase edges inside each group (the assumed graph), or None."""
    topo = base.get("topology")
    if not (isinstance(topo, list) and topo and isinstance(topo[0], Mapping)):
        return None
    edges = {(min(e), max(e)) for e in topo[0].get("edges", []) if isinstance(e, list) and len(e) == 2}
    return tuple(tuple(sorted(e for e in edges if e[0] in g and e[1] in g)) for g in groups)


def _paper_law(base: dict, n: int) -> None:
    """Refuse a base scenario whose mechanism is not the paper's law: the target is the paper's Table 2,
    the totals, minima and low_i (eq. 33) of that law, so a fit of another mechanism to it measures nothing."""
    if base.get("mechanism") is None:
        return
    from ..model.mechanisms import resolve
    try:
        mech = resolve(base["mechanism"], max(n, 1))[0]
    except InputError as err:
        raise SweepError(f"base: {err.field}", err.problem, err.fix) from None
    if not mech.is_paper:
        raise SweepError("base", f"the base scenario's mechanism is {mech.id}: identify fits the paper's Table 2, "
                         "which its law (xu-dynamic) produced", "drop [mechanism] from the base scenario")


def identify_from_dict(data: object, *, source: str = "<dict>", path: Path | None = None,
                       max_candidates: int | None = None, seeds: int | None = None) -> Identify:
    """Validate an identify mapping and enumerate its candidates (the first ``max_candidates``).

    ``seeds``: every candidate on that many seeds, no halving (``--seeds``).
    """
    top = _table(data, "", _TOP, _TOP_REQUIRED)
    name = _name(top["name"])
    base = _base_dict(top.get("base", "paper"), path)
    n = base.get("agents") if isinstance(base.get("agents"), int) else 0
    _paper_law(base, n)
    if n < 1:
        raise SweepError("base", "the base scenario has no agents", "give a valid scenario")
    c = _table(top["candidates"], "candidates", _CAND, ("groups",))
    base_phases = [{"from": float(p.get("from", 0.0)), "extra": []} for p in base.get("topology", [])
                   if isinstance(p, Mapping)]
    groups, pairs, force, phases = _candidates(c, n, base_phases)
    unk = _table(top.get("unknowns", {}), "unknowns", _UNK)
    horizons = unk.get("t_final", [float(base.get("t_final", 20.0))])
    if not (isinstance(horizons, list) and horizons):
        raise SweepError("unknowns.t_final", f"expected a list of horizons, got {_describe(horizons)}", "write [12.0, 20.0]")
    horizons = tuple(sorted({_number(h, f"unknowns.t_final[{k + 1}]") for k, h in enumerate(horizons)}))
    if not phases[-1][0] < horizons[0] <= 1e4:
        raise SweepError("unknowns.t_final", f"{horizons[0]:g} s is not after the last phase ({phases[-1][0]:g} s) "
                         "or above 1e4 s", "give horizons after the last topology switch")
    zr = unk.get("z", [base.get("initial", {}).get("z", {}).get("uniform", [-5.0, 5.0])])
    if not (isinstance(zr, list) and zr):
        raise SweepError("unknowns.z", f"expected a list of ranges, got {_describe(zr)}", "write [[-5.0, 5.0]]")
    zs = []
    for k, r in enumerate(zr):
        if not (isinstance(r, list) and len(r) == 2):
            raise SweepError(f"unknowns.z[{k + 1}]", f"expected [lo, hi], got {_describe(r)}", "write [-5.0, 5.0]")
        lo, hi = (_number(x, f"unknowns.z[{k + 1}][{m + 1}]") for m, x in enumerate(r))
        if not lo < hi:
            raise SweepError(f"unknowns.z[{k + 1}]", f"low end {lo:g} is not below high end {hi:g}", "write [lo, hi]")
        zs.append((lo, hi))
    target = _target(_table(top["target"], "target", ROWS), n)
    distance = _distance(_table(top.get("distance", {}), "distance", ("weights",)))
    st = _table(top.get("seeds", {}), "seeds", _SEEDS)
    rounds = st.get("rounds", [2, 4, 8])
    if not (isinstance(rounds, list) and rounds):
        raise SweepError("seeds.rounds", f"expected a list of seed counts, got {_describe(rounds)}", "write [2, 4, 8]")
    rounds = tuple(_integer(r, f"seeds.rounds[{k + 1}]", 1, 10_000) for k, r in enumerate(rounds))
    if any(b <= a for a, b in zip(rounds, rounds[1:])):
        raise SweepError("seeds.rounds", "must increase from round to round", "write e.g. [2, 4, 8]")
    keep = _number(st.get("keep", 0.25), "seeds.keep")
    if not 0 < keep <= 1:
        raise SweepError("seeds.keep", f"{keep:g} is not a fraction in (0, 1]", "write e.g. 0.25")
    if seeds is not None:
        rounds = (_integer(seeds, "--seeds", 1, 10_000),)
    sv = _table(top.get("solver", {}), "solver", _SOLVER)
    run_t = _table(top.get("run", {}), "run", _RUN)
    retries = _integer(run_t.get("retries", 2), "run.retries", 0, 10)
    sample_dt = _number(run_t.get("sample_dt", 1e-3), "run.sample_dt")
    if not 0 < sample_dt <= horizons[0] / 10:
        raise SweepError("run.sample_dt", f"{sample_dt:g} s is out of range", f"use (0, {horizons[0] / 10:g}] s")
    try:
        steps = StepControl(**{k: _number(sv[k], f"solver.{k}") for k in _SOLVER if k in sv})
        solver = SolverSettings(backend=BACKEND, steps=steps, recording=Recording(Record.EVENTS, sample_dt=sample_dt))
    except ValueError as err:
        raise SweepError("solver", str(err), "use positive tolerances <= 1") from None
    notes = top.get("notes", [])
    if not (isinstance(notes, list) and all(isinstance(s, str) and len(s) <= 2000 for s in notes)):
        raise SweepError("notes", "expected a list of strings", "write notes = [\"...\"]")

    per_group = [list(connected_graphs(g, p, [e for e in force if e in p])) for g, p in zip(groups, pairs)]
    total = math.prod(len(x) for x in per_group) * len(zs)
    if total == 0:
        raise SweepError("candidates", "the candidate space is empty: a group has no connected graph on its allowed "
                         "pairs", "widen candidates.superset or drop candidates.force")
    limit = total if max_candidates is None else min(total, max_candidates)
    if limit > MAX_CANDIDATES:
        raise SweepError("candidates", f"{limit} candidates exceed the limit of {MAX_CANDIDATES}",
                         "use --max-candidates or a smaller superset")
    cands = []
    for k, (combo, z) in enumerate(itertools.product(itertools.product(*per_group), zs)):
        if k >= limit:
            break
        masks = tuple(m for m, _ in combo)
        gedges = tuple(e for _, e in combo)
        inner = sorted({e for es in gedges for e in es})
        ph = tuple((f, tuple(sorted(set(inner) | set(extra)))) for f, extra in phases)
        width = [max(1, (len(p) + 3) // 4) for p in pairs]
        cid = "-".join(f"{m:0{w}x}" for m, w in zip(masks, width)) + f"_z{z[0]:g}:{z[1]:g}"
        cands.append(Candidate(cid, k, masks, gedges, ph, z))
    ident = Identify(name, source, base, groups, pairs, phases, tuple(cands), horizons, target, distance, rounds,
                     keep, solver, retries, tuple(notes), _group_edges_of(base, groups))
    try:
        ident.run(cands[0], 0)  # the full scenario rules (parameters, bounds) on the first candidate
    except InputError as err:
        raise SweepError(f"candidate {cands[0].cid}: {err.field}", err.problem, err.fix) from None
    return ident


def load_identify(path: str | Path, **kw) -> Identify:
    """Read, validate and enumerate an identify TOML file (errors name the file and the field)."""
    where = Path(path)
    try:
        data = tomllib.loads(where.read_bytes().decode("utf-8"))
    except FileNotFoundError:
        raise SweepError(str(where), "file not found", "check the path") from None
    except IsADirectoryError:
        raise SweepError(str(where), "is a directory, not an identify file", "give a .toml file") from None
    except OSError as err:
        raise SweepError(str(where), f"cannot be read: {err.strerror or err}", "check permissions") from None
    except UnicodeDecodeError as err:
        raise SweepError(str(where), f"is not UTF-8 text (byte {err.start})", "save it as UTF-8") from None
    except tomllib.TOMLDecodeError as err:
        raise SweepError(str(where), f"is not valid TOML: {' '.join(str(err).split())}", "fix the syntax") from None
    try:
        return identify_from_dict(data, source=str(where), path=where, **kw)
    except SweepError as err:
        if err.field.startswith(str(where)):
            raise
        raise SweepError(f"{where}: {err.field}", err.problem, err.fix) from None
