"""Scenarios: the agents, gains, references, initial values and topology.

A scenario is read from TOML (:func:`load_scenario`) or from a mapping of the
same shape (:func:`scenario_from_dict`), checked against the schema and the
paper's assumptions, and resolved into an immutable :class:`Scenario` in
which every random initial value has been drawn.

Conventions
-----------
* Files number agents, edges, list entries and ``[[topology]]`` phases from 1;
  the :class:`Scenario` numbers agents from 0 and stores edges as ``(i, j)``
  with ``i < j``.  Error messages use the file's numbering, e.g.
  ``parameters.delta[3]`` or ``initial.c["2-7"]``.
* ``Scenario.edges`` lists every pair that is an edge in *any* phase, sorted;
  per-edge quantities (``sigma``, ``nu``, ``c0``, ``c_hat0``) follow that order.
  An edge absent from the active phase has :math:`a_{ij} = 0`.
* Random draws come from one ``numpy.random.default_rng(seed)`` in a fixed
  order: ``z`` (agent order), then ``c`` (edge order), then ``c_hat`` (edge
  order).  Only ``{uniform = [lo, hi]}`` specifications draw, so an explicit
  ``z`` shifts the stream used by ``c``.
"""

from __future__ import annotations

import bisect
import difflib
import functools
import hashlib
import json
import math
import numbers
import re
import tomllib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from importlib import resources
from os import PathLike
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from .errors import InputError, ScenarioError
from .expressions import Expression, parse_expression
from . import toml_write
from .graph import components

__all__ = [
    "TopologyPhase",
    "Parameters",
    "Bounds",
    "Scenario",
    "edge_label",
    "load_scenario",
    "scenario_from_dict",
    "paper_scenario",
]

Edge = tuple[int, int]

_TOP_KEYS = ("name", "agents", "t_final", "seed", "parameters", "references", "initial", "topology", "bounds", "notes")
_TOP_REQUIRED = _TOP_KEYS[:8]
_SCALAR_PARAMS = ("gamma", "mu1", "mu2")
_AGENT_PARAMS = ("fbar", "delta", "alpha", "beta")
_EDGE_PARAMS = ("sigma", "nu")
_PARAM_KEYS = _SCALAR_PARAMS + _AGENT_PARAMS + _EDGE_PARAMS
_INITIAL_KEYS = ("z", "c", "c_hat")
_BOUND_KEYS = ("eps1", "eps2")
_PHASE_KEYS = ("from", "edges")
_EDGE_KEY = re.compile(r"([0-9]+)-([0-9]+)")
_MAX_NAME = 100
# grid on which references are sampled for Assumption 2 (finite, within eps1/eps2)
_GRID_POINTS = 2001
_GRID_BUDGET = 2_000_000
_BOUND_RTOL = 1e-9


# --------------------------------------------------------------------------
# The paper's assumptions, one rule per quantity
# --------------------------------------------------------------------------
@dataclass(frozen=True)
class _Rule:
    holds: Callable[[float], bool]
    condition: str
    source: str
    fix: str


_RULES: Mapping[str, _Rule] = {
    "gamma": _Rule(lambda v: v > 0, "gamma > 0", "eq. (2)", "use a positive gamma, e.g. 1.0"),
    "mu1": _Rule(lambda v: v > 0, "mu1 > 0", "eq. (3)", "use a positive mu1, e.g. 1.0"),
    "mu2": _Rule(lambda v: v > 0, "mu2 > 0", "eq. (3)", "use a positive mu2, e.g. 0.01"),
    "fbar": _Rule(lambda v: v > 0, "fbar_i > 0", "eq. (5)", "use a positive fbar, e.g. 10.0"),
    "delta": _Rule(lambda v: v > 0, "delta_i > 0", "eq. (5)", "use a positive delta, e.g. 1.0"),
    "alpha": _Rule(lambda v: 0 < v <= 1, "0 < alpha_i <= 1", "eq. (6)", "choose alpha in (0, 1], e.g. 0.01"),
    "beta": _Rule(lambda v: v >= 1, "beta_i >= 1", "eq. (6)", "choose beta >= 1, e.g. 100.0"),
    "sigma": _Rule(lambda v: v > 0, "sigma_ij > 0", "eq. (8)", "use a positive sigma, e.g. 5.0"),
    "nu": _Rule(lambda v: v > 0, "nu_ij > 0", "eq. (9)", "use a positive nu, e.g. 5.0"),
    "c": _Rule(lambda v: v >= 1, "c_ij(0) >= 1", "Section III-C", "use initial gains c >= 1"),
    "c_hat": _Rule(lambda v: v >= 1, "c_hat_ij(0) >= 1", "Section III-C", "use initial compensations c_hat >= 1"),
    "eps1": _Rule(lambda v: v > 0, "eps1 > 0", "Assumption 2", "use a positive bound or drop it"),
    "eps2": _Rule(lambda v: v > 0, "eps2 > 0", "Assumption 2", "use a positive bound or drop it"),
}

_SYMMETRY: Mapping[str, str] = {
    "sigma": "sigma_ij = sigma_ji (eq. (8))",
    "nu": "nu_ij = nu_ji (eq. (9))",
    "c": "c_ij(0) = c_ji(0) (Section III-C)",
    "c_hat": "c_hat_ij(0) = c_hat_ji(0) (Section III-C)",
}


def _apply_rule(key: str, value: float, field: str) -> None:
    rule = _RULES[key]
    if not rule.holds(value):
        problem = f"{key} = {value:g} breaks the paper's assumption {rule.condition} ({rule.source})"
        raise ScenarioError(field, problem, rule.fix)


# --------------------------------------------------------------------------
# Small schema helpers
# --------------------------------------------------------------------------
def edge_label(edge: Edge) -> str:
    """File form of a 0-based edge.

    Parameters
    ----------
    edge : tuple of int
        ``(i, j)`` with ``i < j``, 0-based.

    Returns
    -------
    str
        ``"i-j"`` numbered from 1, e.g. ``(1, 6) -> "2-7"``.
    """
    return f"{edge[0] + 1}-{edge[1] + 1}"


def _join(field: str, key: object) -> str:
    # keys come from the user; repr keeps a key with a newline on one line
    shown = key if isinstance(key, str) and key.isprintable() and key else repr(key)
    return f"{field}.{shown}" if field else shown


def _edge_field(field: str, key: object) -> str:
    return f"{field}[{json.dumps(key) if isinstance(key, str) else repr(key)}]"


def _describe(value: object) -> str:
    text = repr(value)
    text = text if len(text) <= 30 else text[:27] + "..."
    return f"{type(value).__name__} {text}"


def _is_number(value: object) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_))


def _is_list(value: object) -> bool:
    return isinstance(value, (list, tuple))


def _number(value: object, field: str, expected: str = "a number") -> float:
    if not _is_number(value):
        raise ScenarioError(field, f"expected {expected}, got {_describe(value)}", "write a plain number such as 1.0")
    number = float(value)
    if not math.isfinite(number):
        raise ScenarioError(field, f"{number} is not a finite number", "use a finite value")
    return number


def _integer(value: object, field: str, minimum: int) -> int:
    if not isinstance(value, numbers.Integral) or isinstance(value, (bool, np.bool_)):
        raise ScenarioError(field, f"expected an integer, got {_describe(value)}", f"write a whole number >= {minimum}")
    if value < minimum:
        raise ScenarioError(field, f"{value} is below {minimum}", f"write a whole number >= {minimum}")
    return int(value)


def _table(value: object, field: str, allowed: Sequence[str], required: Sequence[str] = ()) -> Mapping:
    if not isinstance(value, Mapping):
        where = field or "scenario"
        raise ScenarioError(where, f"expected a table, got {_describe(value)}", "see scenarios/paper.toml")
    for key in value:
        if key not in allowed:
            close = difflib.get_close_matches(str(key), allowed, n=1)
            hint = f" (did you mean '{close[0]}'?)" if close else ""
            raise ScenarioError(
                _join(field, key),
                f"unknown key {key!r}{hint}; allowed keys: {', '.join(allowed)}",
                "remove or rename it",
            )
    for key in required:
        if key not in value:
            rule = _RULES.get(key)
            need = f"; the paper needs {rule.condition} ({rule.source})" if rule else ""
            raise ScenarioError(_join(field, key), f"is missing{need}", f"add {key} = ... (see scenarios/paper.toml)")
    return value


def _list(value: object, field: str, expected: str) -> Sequence:
    if not _is_list(value):
        raise ScenarioError(field, f"expected {expected}, got {_describe(value)}", "see scenarios/paper.toml")
    return value


# --------------------------------------------------------------------------
# Dataclasses
# --------------------------------------------------------------------------
def _is_index_pair(pair: object) -> bool:
    return (
        isinstance(pair, tuple)
        and len(pair) == 2
        and all(isinstance(a, int) and not isinstance(a, bool) for a in pair)
    )


def _check_edges_tuple(edges: object, field: str) -> None:
    if not isinstance(edges, tuple):
        raise ScenarioError(field, f"expected a tuple of 0-based (i, j) pairs, got {_describe(edges)}")
    for pair in edges:
        if not _is_index_pair(pair) or not 0 <= pair[0] < pair[1]:
            raise ScenarioError(field, f"edge {pair!r} is not a 0-based pair (i, j) with 0 <= i < j")
    if list(edges) != sorted(set(edges)):
        raise ScenarioError(field, "edges must be sorted and distinct")


@dataclass(frozen=True)
class TopologyPhase:
    """One piece of the piecewise-constant graph, active from ``start`` on.

    Parameters
    ----------
    start : float
        Time at which the phase becomes active (right-continuous).
    edges : tuple of (int, int)
        0-based undirected edges ``(i, j)``, ``i < j``, sorted.

    Notes
    -----
    Gives :math:`a_{ij}(t)` in eqs. (3), (6) and (8).
    """

    start: float
    edges: tuple[Edge, ...]

    def __post_init__(self) -> None:
        if not _is_number(self.start) or not math.isfinite(self.start) or self.start < 0:
            raise ScenarioError("topology.from", f"phase start {self.start!r} is not a finite number >= 0")
        _check_edges_tuple(self.edges, "topology.edges")


def _check_value(key: str, value: object, field: str) -> None:
    _apply_rule(key, _number(value, field), field)


def _check_values(key: str, values: object, field: str, size: int | None) -> None:
    if not isinstance(values, tuple):
        raise ScenarioError(field, f"expected a tuple of numbers, got {_describe(values)}")
    if size is not None and len(values) != size:
        raise ScenarioError(field, f"has {len(values)} entries, expected {size}")
    for k, value in enumerate(values, 1):
        _check_value(key, value, f"{field}[{k}]")


@dataclass(frozen=True)
class Parameters:
    """Design constants of eqs. (2)-(9).

    Parameters
    ----------
    gamma, mu1, mu2 : float
        :math:`\\gamma` (eq. 2) and :math:`\\mu(t)=\\mu_1 e^{-\\mu_2 t}` (eq. 3).
    fbar, delta, alpha, beta : tuple of float
        Per agent: :math:`\\bar f_i, \\delta_i` (eq. 5), :math:`\\alpha_i, \\beta_i` (eq. 6).
    sigma, nu : tuple of float
        Per entry of ``Scenario.edges``: :math:`\\sigma_{ij}` (eq. 8), :math:`\\nu_{ij}` (eq. 9).

    Notes
    -----
    Checks :math:`\\gamma, \\mu_1, \\mu_2 > 0`, :math:`\\bar f_i, \\delta_i > 0`,
    :math:`0 < \\alpha_i \\le 1`, :math:`\\beta_i \\ge 1`, :math:`\\sigma_{ij}, \\nu_{ij} > 0`.
    Field names here count edges by their position in ``Scenario.edges``.
    """

    gamma: float
    mu1: float
    mu2: float
    fbar: tuple[float, ...]
    delta: tuple[float, ...]
    alpha: tuple[float, ...]
    beta: tuple[float, ...]
    sigma: tuple[float, ...]
    nu: tuple[float, ...]

    def __post_init__(self) -> None:
        for key in _SCALAR_PARAMS:
            _check_value(key, getattr(self, key), f"parameters.{key}")
        n_agents = len(self.fbar) if isinstance(self.fbar, tuple) else None
        for key in _AGENT_PARAMS:
            _check_values(key, getattr(self, key), f"parameters.{key}", n_agents)
        n_edges = len(self.sigma) if isinstance(self.sigma, tuple) else None
        for key in _EDGE_PARAMS:
            _check_values(key, getattr(self, key), f"parameters.{key}", n_edges)


@dataclass(frozen=True)
class Bounds:
    """Optional constants :math:`\\epsilon_1, \\epsilon_2` of Assumption 2.

    Parameters
    ----------
    eps1 : float or None
        Bound on :math:`|r_i(t)|`.
    eps2 : float or None
        Bound on :math:`|\\dot r_i(t)|`.
    """

    eps1: float | None = None
    eps2: float | None = None

    def __post_init__(self) -> None:
        for key in _BOUND_KEYS:
            value = getattr(self, key)
            if value is not None:
                _check_value(key, value, f"bounds.{key}")


@dataclass(frozen=True)
class Scenario:
    """A fully resolved scenario (all random draws done).

    Parameters
    ----------
    name : str
        Short single-line name.
    n_agents : int
        Number of agents :math:`n`.
    t_final : float
        End of the simulation.
    seed : int
        Seed of the random initial values.
    parameters : Parameters
        Design constants.
    references : tuple of Expression
        :math:`r_i(t)`, one per agent.
    z0 : tuple of float
        :math:`z_i(0)`, one per agent.
    edges : tuple of (int, int)
        Every 0-based pair that is an edge in any phase, sorted.
    c0, c_hat0 : tuple of float
        :math:`c_{ij}(0)`, :math:`\\hat c_{ij}(0)`, one per entry of ``edges``.
    phases : tuple of TopologyPhase
        Starting at 0.0, strictly increasing, all before ``t_final``.
    bounds : Bounds
        Optional :math:`\\epsilon_1, \\epsilon_2` of Assumption 2.
    notes : tuple of str
        Free text that reports repeat (e.g. what we had to assume).

    Notes
    -----
    Section III-C needs :math:`c_{ij}(0) \\ge \\hat c_{ij}(0) \\ge 1`; a
    disconnected phase is allowed although it breaks Assumption 1 (the
    paper's own Section IV does so after 6 s).
    """

    name: str
    n_agents: int
    t_final: float
    seed: int
    parameters: Parameters
    references: tuple[Expression, ...]
    z0: tuple[float, ...]
    edges: tuple[Edge, ...]
    c0: tuple[float, ...]
    c_hat0: tuple[float, ...]
    phases: tuple[TopologyPhase, ...]
    bounds: Bounds = Bounds()
    notes: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        _check_header(self)
        _check_phases(self)
        _check_sizes(self)
        _check_initial_gains(self)

    # -- topology -----------------------------------------------------------
    def phase_at(self, t: float) -> int:
        """Index of the phase active at ``t``.

        Parameters
        ----------
        t : float
            Time, ``>= 0``; times after ``t_final`` give the last phase.

        Returns
        -------
        int
            Phases are right-continuous: one starting at 6.0 is active at 6.0.

        Raises
        ------
        ValueError
            If ``t`` is negative or not a number.
        """
        if not _is_number(t) or math.isnan(t) or t < 0:
            raise ValueError(f"phase_at needs a time t >= 0, got {t!r}")
        return bisect.bisect_right([p.start for p in self.phases], float(t)) - 1

    def phase_interval(self, k: int) -> tuple[float, float]:
        """Time interval of phase ``k``.

        Parameters
        ----------
        k : int
            Phase index (0-based).

        Returns
        -------
        tuple of float
            ``(start, end)`` of the half-open ``[start, end)``; the last
            phase ends at ``t_final``.
        """
        if not 0 <= k < len(self.phases):
            raise IndexError(f"phase {k} does not exist; there are {len(self.phases)} phases")
        end = self.phases[k + 1].start if k + 1 < len(self.phases) else self.t_final
        return self.phases[k].start, end

    def phase_components(self, k: int) -> tuple[tuple[int, ...], ...]:
        """Connected components of phase ``k``'s graph.

        Parameters
        ----------
        k : int
            Phase index (0-based).

        Returns
        -------
        tuple of tuple of int
            0-based agents, each component sorted, ordered by smallest agent.

        Notes
        -----
        More than one component means Assumption 1 fails in that phase and
        each component tracks its own average (Section IV after 6 s).
        """
        return components(self.n_agents, self.phases[k].edges)

    def phase_edge_mask(self, k: int) -> tuple[bool, ...]:
        """Which entries of ``edges`` are links of phase ``k``.

        Parameters
        ----------
        k : int
            Phase index (0-based).

        Returns
        -------
        tuple of bool
            One per entry of ``edges``: :math:`a_{ij} = 1` in phase ``k``.

        Notes
        -----
        :math:`a_{ij}` multiplies the coupling terms of eqs. (3), (6), (8).
        """
        active = set(self.phases[k].edges)
        return tuple(edge in active for edge in self.edges)

    # -- serialisation ------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """The scenario as resolved, in file form.

        Returns
        -------
        dict
            1-based, ``z``/``c``/``c_hat`` as explicit numbers, per-agent
            lists and per-edge tables ``{"i-j": value}``; JSON- and
            TOML-serialisable.  ``scenario_from_dict(s.to_dict()) == s``.
        """
        labels = [edge_label(e) for e in self.edges]
        p = self.parameters
        data: dict[str, Any] = {
            "name": self.name,
            "agents": self.n_agents,
            "t_final": self.t_final,
            "seed": self.seed,
            "notes": list(self.notes),
            "parameters": {
                "gamma": p.gamma, "mu1": p.mu1, "mu2": p.mu2,
                **{key: list(getattr(p, key)) for key in _AGENT_PARAMS},
                **{key: dict(zip(labels, getattr(p, key))) for key in _EDGE_PARAMS},
            },
            "references": {"r": [r.source for r in self.references]},
            "initial": {"z": list(self.z0), "c": dict(zip(labels, self.c0)), "c_hat": dict(zip(labels, self.c_hat0))},
        }
        bounds = {key: getattr(self.bounds, key) for key in _BOUND_KEYS if getattr(self.bounds, key) is not None}
        if bounds:
            data["bounds"] = bounds
        data["topology"] = [{"from": ph.start, "edges": [[i + 1, j + 1] for i, j in ph.edges]} for ph in self.phases]
        return data

    def to_toml(self) -> str:
        """:meth:`to_dict` as TOML text.

        Returns
        -------
        str
            A scenario file that :func:`load_scenario` reads back to an equal
            :class:`Scenario` (floats are written with ``repr``).
        """
        return toml_write.dumps(self.to_dict())

    def content_hash(self) -> str:
        """Fingerprint of the resolved scenario.

        Returns
        -------
        str
            Hex SHA-256 of :meth:`to_dict` as JSON with sorted keys, no
            whitespace and ASCII escapes.
        """
        text = json.dumps(self.to_dict(), sort_keys=True, separators=(",", ":"), ensure_ascii=True, allow_nan=False)
        return hashlib.sha256(text.encode("ascii")).hexdigest()

    def with_t_final(self, t_final: float) -> Scenario:
        """The same scenario ending at ``t_final``.

        Phases starting at or after ``t_final`` are dropped.  Gains and
        initial values keep their (already drawn) values; an edge that only
        the dropped phases use is dropped with its gains, so that
        ``Scenario.edges`` stays the union of the phases' edges.

        Raises
        ------
        ScenarioError
            If ``t_final`` is not a finite number > 0.
        """
        t_final = _t_final(t_final, "t_final")
        phases = tuple(p for p in self.phases if p.start < t_final)
        edges = _union(phases)
        keep = [self.edges.index(e) for e in edges]
        p = self.parameters
        parameters = Parameters(
            p.gamma, p.mu1, p.mu2, p.fbar, p.delta, p.alpha, p.beta,
            tuple(p.sigma[k] for k in keep), tuple(p.nu[k] for k in keep),
        )
        return Scenario(
            self.name, self.n_agents, t_final, self.seed, parameters, self.references, self.z0, edges,
            tuple(self.c0[k] for k in keep), tuple(self.c_hat0[k] for k in keep), phases, self.bounds, self.notes,
        )


# --------------------------------------------------------------------------
# Consistency checks of a Scenario (for direct construction and with_t_final)
# --------------------------------------------------------------------------
def _check_header(s: Scenario) -> None:
    _name(s.name)
    _integer(s.n_agents, "agents", 1)
    _t_final(s.t_final, "t_final")
    _integer(s.seed, "seed", 0)
    if not isinstance(s.parameters, Parameters):
        raise ScenarioError("parameters", f"expected Parameters, got {_describe(s.parameters)}")
    if not isinstance(s.bounds, Bounds):
        raise ScenarioError("bounds", f"expected Bounds, got {_describe(s.bounds)}")
    if not isinstance(s.notes, tuple) or not all(isinstance(note, str) for note in s.notes):
        raise ScenarioError("notes", "expected a tuple of strings")


def _check_phases(s: Scenario) -> None:
    if not isinstance(s.phases, tuple) or not s.phases or not all(isinstance(p, TopologyPhase) for p in s.phases):
        raise ScenarioError("topology", "expected a non-empty tuple of TopologyPhase")
    previous = None
    for k, phase in enumerate(s.phases, 1):
        _check_start(phase.start, f"topology[{k}].from", previous, s.t_final)
        previous = phase.start
        if any(j >= s.n_agents for _, j in phase.edges):
            raise ScenarioError(f"topology[{k}].edges", f"names an agent beyond the {s.n_agents} agents")
    _check_edges_tuple(s.edges, "edges")
    if s.edges != _union(s.phases):
        raise ScenarioError("edges", "must be the sorted union of the edges of all phases")


def _check_sizes(s: Scenario) -> None:
    p = s.parameters
    if len(p.fbar) != s.n_agents:
        raise ScenarioError("parameters.fbar", f"has {len(p.fbar)} entries, expected one per agent ({s.n_agents})")
    if len(p.sigma) != len(s.edges):
        raise ScenarioError("parameters.sigma", f"has {len(p.sigma)} entries, expected one per edge ({len(s.edges)})")
    refs = s.references
    if not isinstance(refs, tuple) or len(refs) != s.n_agents or not all(isinstance(r, Expression) for r in refs):
        raise ScenarioError("references.r", f"expected a tuple of {s.n_agents} Expression objects, one per agent")
    _check_floats(s.z0, "initial.z", s.n_agents)
    _check_floats(s.c0, "initial.c", len(s.edges))
    _check_floats(s.c_hat0, "initial.c_hat", len(s.edges))


def _check_floats(values: object, field: str, size: int) -> None:
    if not isinstance(values, tuple) or len(values) != size:
        raise ScenarioError(field, f"expected a tuple of {size} numbers, got {_describe(values)}")
    for k, value in enumerate(values, 1):
        _number(value, f"{field}[{k}]")


def _check_initial_gains(s: Scenario) -> None:
    for edge, c, c_hat in zip(s.edges, s.c0, s.c_hat0):
        label = json.dumps(edge_label(edge))
        _apply_rule("c_hat", c_hat, f"initial.c_hat[{label}]")
        if c < c_hat:
            raise ScenarioError(
                f"initial.c[{label}]",
                f"c(0) = {c:g} is below c_hat(0) = {c_hat:g}; the paper needs c_ij(0) >= c_hat_ij(0) (Section III-C)",
                "raise c or lower c_hat on this edge",
            )


# --------------------------------------------------------------------------
# Parsing: header, topology
# --------------------------------------------------------------------------
def _name(value: object) -> str:
    if not isinstance(value, str) or not value.strip():
        raise ScenarioError("name", f"expected a non-empty string, got {_describe(value)}", 'write e.g. name = "paper"')
    if len(value) > _MAX_NAME or not value.isprintable():
        raise ScenarioError("name", f"must be one printable line of at most {_MAX_NAME} characters", "shorten it")
    return value


def _t_final(value: object, field: str) -> float:
    t_final = _number(value, field)
    if t_final <= 0:
        raise ScenarioError(field, f"t_final = {t_final:g} is not positive", "use a simulation end time > 0, e.g. 20.0")
    return t_final


def _check_start(start: float, field: str, previous: float | None, t_final: float) -> None:
    if previous is None and start != 0.0:
        problem = f"the first phase starts at {start:g}, not 0.0; the graph must be defined from t = 0"
        raise ScenarioError(field, problem, "set from = 0.0")
    if previous is not None and start <= previous:
        problem = f"from = {start:g} does not come after the previous phase's from = {previous:g}"
        raise ScenarioError(field, problem, "list phases in strictly increasing from")
    if start >= t_final:
        problem = f"from = {start:g} is not before t_final = {t_final:g}"
        raise ScenarioError(field, problem, "drop the phase or raise t_final")


def _agent(value: object, field: str, n: int) -> int:
    agent = _integer(value, field, 1)
    if agent > n:
        problem = f"agent {agent} does not exist (agents are 1..{n})"
        raise ScenarioError(field, problem, f"use agents 1..{n} or raise agents")
    return agent - 1


def _phase_edges(value: object, field: str, n: int) -> tuple[Edge, ...]:
    seen: dict[Edge, str] = {}
    for m, pair in enumerate(_list(value, field, "a list of [i, j] pairs"), 1):
        item = f"{field}[{m}]"
        if not _is_list(pair) or len(pair) != 2:
            raise ScenarioError(item, f"expected a pair [i, j] of agents, got {_describe(pair)}", "write e.g. [1, 2]")
        i, j = _agent(pair[0], f"{item}[1]", n), _agent(pair[1], f"{item}[2]", n)
        if i == j:
            problem = f"[{i + 1}, {j + 1}] is a self-loop; the paper has a_ii = 0 (Section II-B)"
            raise ScenarioError(item, problem, "join two distinct agents")
        edge = (min(i, j), max(i, j))
        if edge in seen:
            problem = (
                f"[{i + 1}, {j + 1}] repeats {seen[edge]}; "
                "the graph is undirected (Assumption 1), so [i, j] and [j, i] are one link"
            )
            raise ScenarioError(item, problem, "list each link once")
        seen[edge] = item
    return tuple(sorted(seen))


def _phases(value: object, n: int, t_final: float) -> tuple[TopologyPhase, ...]:
    items = _list(value, "topology", "a list of [[topology]] tables")
    if not items:
        problem = "has no phases; the paper needs a communication graph (Section II-B)"
        raise ScenarioError("topology", problem, "add a [[topology]] table with from = 0.0")
    phases: list[TopologyPhase] = []
    for k, item in enumerate(items, 1):
        field = f"topology[{k}]"
        table = _table(item, field, _PHASE_KEYS, _PHASE_KEYS)
        start = _number(table["from"], f"{field}.from")
        _check_start(start, f"{field}.from", phases[-1].start if phases else None, t_final)
        phases.append(TopologyPhase(start, _phase_edges(table["edges"], f"{field}.edges", n)))
    return tuple(phases)


def _union(phases: Sequence[TopologyPhase]) -> tuple[Edge, ...]:
    return tuple(sorted({edge for phase in phases for edge in phase.edges}))


# --------------------------------------------------------------------------
# Parsing: per-agent and per-edge values
# --------------------------------------------------------------------------
def _agent_values(value: object, field: str, n: int, key: str | None) -> tuple[float, ...]:
    if not _is_list(value):
        number = _number(value, field, f"a number or a list of {n} numbers")
        if key:
            _apply_rule(key, number, field)
        return (number,) * n
    if len(value) != n:
        problem = f"has {len(value)} entries but there are {n} agents"
        raise ScenarioError(field, problem, f"give {n} numbers, or one number for all agents")
    numbers_ = tuple(_number(item, f"{field}[{k}]") for k, item in enumerate(value, 1))
    for k, number in enumerate(numbers_, 1):
        if key:
            _apply_rule(key, number, f"{field}[{k}]")
    return numbers_


def _edge_key(key: object, field: str, n: int) -> Edge:
    match = _EDGE_KEY.fullmatch(key) if isinstance(key, str) else None
    if match is None:
        raise ScenarioError(field, f"key {key!r} is not an edge written \"i-j\"", 'write e.g. "1-2" = 5.0')
    i, j = int(match[1]), int(match[2])
    for agent in (i, j):
        if not 1 <= agent <= n:
            raise ScenarioError(field, f"agent {agent} does not exist (agents are 1..{n})", f"use agents 1..{n}")
    if i == j:
        problem = f"{key} is a self-loop; the paper has a_ii = 0 (Section II-B)"
        raise ScenarioError(field, problem, "join two distinct agents")
    return (min(i, j) - 1, max(i, j) - 1)


_PerEdge = tuple[tuple[float, ...], tuple[str, ...]]


def _edge_table(value: Mapping, field: str, edges: Sequence[Edge], n: int, key: str) -> _PerEdge:
    found: dict[Edge, tuple[float, str]] = {}
    for entry, item in value.items():
        item_field = _edge_field(field, entry)
        edge = _edge_key(entry, item_field, n)
        if edge in found:
            first = found[edge][1]
            problem = f"edge {edge_label(edge)} is given twice (also as {first}); the paper needs {_SYMMETRY[key]}"
            raise ScenarioError(item_field, problem, "give each undirected edge once")
        if edge not in edges:
            problem = f"{entry} is not an edge of any [[topology]] phase"
            raise ScenarioError(item_field, problem, "remove it or add the edge to a phase")
        number = _number(item, item_field)
        _apply_rule(key, number, item_field)
        found[edge] = (number, item_field)
    missing = [edge_label(e) for e in edges if e not in found]
    if missing:
        shown = ", ".join(missing[:8]) + (", ..." if len(missing) > 8 else "")
        problem = f"has no value for edge(s) {shown}"
        raise ScenarioError(field, problem, "give every edge exactly once, or one number for all edges")
    return tuple(found[e][0] for e in edges), tuple(found[e][1] for e in edges)


def _edge_values(value: object, field: str, edges: Sequence[Edge], n: int, key: str) -> _PerEdge:
    """Values per edge and the field naming each (for later messages)."""
    if isinstance(value, Mapping):
        return _edge_table(value, field, edges, n, key)
    number = _number(value, field, 'a number or a per-edge table {"1-2" = ...}')
    _apply_rule(key, number, field)
    return (number,) * len(edges), (field,) * len(edges)


def _parameters(value: object, n: int, edges: Sequence[Edge]) -> Parameters:
    table = _table(value, "parameters", _PARAM_KEYS, _PARAM_KEYS)
    scalars = {}
    for key in _SCALAR_PARAMS:
        scalars[key] = _number(table[key], f"parameters.{key}")
        _apply_rule(key, scalars[key], f"parameters.{key}")
    per_agent = {key: _agent_values(table[key], f"parameters.{key}", n, key) for key in _AGENT_PARAMS}
    per_edge = {key: _edge_values(table[key], f"parameters.{key}", edges, n, key)[0] for key in _EDGE_PARAMS}
    return Parameters(**scalars, **per_agent, **per_edge)


# --------------------------------------------------------------------------
# Parsing: initial values (random draws) and c(0) >= c_hat(0) >= 1
# --------------------------------------------------------------------------
@dataclass(frozen=True)
class _Uniform:
    lo: float
    hi: float
    field: str


@dataclass(frozen=True)
class _Fixed:
    values: tuple[float, ...]
    fields: tuple[str, ...]


def _uniform(value: Mapping, field: str, key: str | None) -> _Uniform:
    _table(value, field, ("uniform",), ("uniform",))
    item = f"{field}.uniform"
    pair = value["uniform"]
    if not _is_list(pair) or len(pair) != 2:
        raise ScenarioError(item, f"expected [low, high], got {_describe(pair)}", "write e.g. uniform = [60.0, 80.0]")
    lo, hi = _number(pair[0], f"{item}[1]"), _number(pair[1], f"{item}[2]")
    if lo > hi:
        raise ScenarioError(item, f"low end {lo:g} exceeds high end {hi:g}", "write [low, high] with low <= high")
    if key:
        # hi >= lo, so the low end decides whether every draw meets the rule
        _apply_rule(key, lo, item)
    return _Uniform(lo, hi, item)


def _z_spec(value: object, n: int) -> _Uniform | _Fixed:
    if isinstance(value, Mapping):
        return _uniform(value, "initial.z", None)
    values = _agent_values(value, "initial.z", n, None)
    return _Fixed(values, tuple(f"initial.z[{k}]" for k in range(1, n + 1)))


def _gain_spec(value: object, key: str, edges: Sequence[Edge], n: int) -> _Uniform | _Fixed:
    field = f"initial.{key}"
    if isinstance(value, Mapping) and "uniform" in value:
        return _uniform(value, field, key)
    return _Fixed(*_edge_values(value, field, edges, n, key))


def _check_gain_ranges(c: _Uniform | _Fixed, c_hat: _Uniform | _Fixed, edges: Sequence[Edge]) -> None:
    """Reject specs under which some edge could get c(0) < c_hat(0) (Section III-C)."""
    need = "the paper needs c_ij(0) >= c_hat_ij(0) (Section III-C)"
    for k, edge in enumerate(edges):
        c_low = c.lo if isinstance(c, _Uniform) else c.values[k]
        c_hat_high = c_hat.hi if isinstance(c_hat, _Uniform) else c_hat.values[k]
        if c_low >= c_hat_high:
            continue
        where = f"on edge {edge_label(edge)}"
        if isinstance(c, _Uniform):
            problem = f"low end {c_low:g} is below c_hat(0) = {c_hat_high:g} {where}; {need}"
            raise ScenarioError(c.field, problem, "raise the low end of c or lower c_hat")
        if isinstance(c_hat, _Uniform):
            problem = f"high end {c_hat_high:g} exceeds c(0) = {c_low:g} {where}; {need}"
            raise ScenarioError(c_hat.field, problem, "lower the high end of c_hat or raise c")
        problem = f"c(0) = {c_low:g} is below c_hat(0) = {c_hat_high:g} {where}; {need}"
        raise ScenarioError(c.fields[k], problem, "raise c or lower c_hat")


def _draw(spec: _Uniform | _Fixed, size: int, rng: np.random.Generator) -> tuple[float, ...]:
    if isinstance(spec, _Fixed):
        return spec.values
    return tuple(float(x) for x in rng.uniform(spec.lo, spec.hi, size=size))


def _initial(value: object, n: int, edges: Sequence[Edge], seed: int) -> tuple[tuple[float, ...], ...]:
    """Resolve z(0), c(0), c_hat(0); draws in the fixed order z, c, c_hat."""
    table = _table(value, "initial", _INITIAL_KEYS, _INITIAL_KEYS)
    z = _z_spec(table["z"], n)
    c = _gain_spec(table["c"], "c", edges, n)
    c_hat = _gain_spec(table["c_hat"], "c_hat", edges, n)
    _check_gain_ranges(c, c_hat, edges)
    rng = np.random.default_rng(seed)
    return _draw(z, n, rng), _draw(c, len(edges), rng), _draw(c_hat, len(edges), rng)


# --------------------------------------------------------------------------
# Parsing: references, bounds, notes (Assumption 2)
# --------------------------------------------------------------------------
def _references(value: object, n: int) -> tuple[Expression, ...]:
    table = _table(value, "references", ("r",), ("r",))
    formulas = _list(table["r"], "references.r", f"a list of {n} formulas in t")
    if len(formulas) != n:
        problem = f"has {len(formulas)} formulas but there are {n} agents"
        raise ScenarioError("references.r", problem, "give exactly one reference r_i(t) per agent")
    return tuple(parse_expression(f, field=f"references.r[{k}]") for k, f in enumerate(formulas, 1))


def _bounds(value: object) -> Bounds:
    table = _table(value, "bounds", _BOUND_KEYS)
    found = {}
    for key in _BOUND_KEYS:
        if key in table:
            found[key] = _number(table[key], f"bounds.{key}")
            _apply_rule(key, found[key], f"bounds.{key}")
    return Bounds(**found)


def _notes(value: object) -> tuple[str, ...]:
    items = _list(value, "notes", "a list of strings")
    for k, note in enumerate(items, 1):
        if not isinstance(note, str):
            raise ScenarioError(f"notes[{k}]", f"expected a string, got {_describe(note)}", 'quote it: "..."')
    return tuple(items)


def _sample_references(references: Sequence[Expression], t_final: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """r_i and dr_i/dt on a grid, through the CasADi form the closed loop uses.

    The grid has ``_GRID_POINTS`` points, fewer for thousands of references
    (at most ``_GRID_BUDGET`` samples in all, at least 201 points): the check
    is a sanity check of Assumption 2, not a proof, and must not dominate the
    loading of a large generated scenario.  CasADi writes straight into NumPy
    buffers, as converting a large DM costs more than evaluating it.
    """
    n = len(references)
    points = int(max(201, min(_GRID_POINTS, _GRID_BUDGET // max(n, 1))))
    t = ca.SX.sym("t")
    r = ca.vertcat(*(e.to_casadi(t) for e in references))
    grid = np.linspace(0.0, t_final, points)
    sampler = ca.Function("r", [t], [r, ca.jacobian(r, t)]).map(points)
    buf, evaluate = sampler.buffer()
    arg = np.ascontiguousarray(grid[np.newaxis, :])
    values, rates = np.zeros((points, n)), np.zeros((points, n))  # column-major (n x points)
    buf.set_arg(0, memoryview(arg))
    buf.set_res(0, memoryview(values))
    buf.set_res(1, memoryview(rates))
    evaluate()
    return grid, values.T, rates.T


def _check_sampled(
    samples: np.ndarray, grid: np.ndarray, label: Callable[[object], str], bound: float | None, bound_key: str
) -> None:
    """Samples must be finite and, when a bound is given, within it (Assumption 2)."""
    for i, row in enumerate(samples, 1):
        bad = np.flatnonzero(~np.isfinite(row))
        if bad.size:
            problem = f"{label(i)} is {row[bad[0]]} at t = {grid[bad[0]]:g}; Assumption 2 needs it bounded"
            raise ScenarioError(f"references.r[{i}]", problem, "remove the singularity from [0, t_final]")
    if bound is None:
        return
    peak = np.abs(samples).max(axis=1)
    worst = int(np.argmax(peak))
    if peak[worst] > bound * (1 + _BOUND_RTOL):
        t_peak = grid[int(np.argmax(np.abs(samples[worst])))]
        raise ScenarioError(
            f"bounds.{bound_key}",
            f"|{label(worst + 1)}| reaches {peak[worst]:.6g} at t = {t_peak:g}, above {bound_key} = {bound:g}; "
            f"Assumption 2 needs sup_i |{label('i')}| <= {bound_key}",
            f"set {bound_key} >= {peak[worst]:.6g} or drop it",
        )


def _check_references(references: Sequence[Expression], t_final: float, bounds: Bounds) -> None:
    grid, values, rates = _sample_references(references, t_final)
    _check_sampled(values, grid, lambda i: f"r_{i}", bounds.eps1, "eps1")
    _check_sampled(rates, grid, lambda i: f"dr_{i}/dt", bounds.eps2, "eps2")


# --------------------------------------------------------------------------
# Entry points
# --------------------------------------------------------------------------
def _build(data: object) -> Scenario:
    top = _table(data, "", _TOP_KEYS, _TOP_REQUIRED)
    name = _name(top["name"])
    n = _integer(top["agents"], "agents", 1)
    t_final = _t_final(top["t_final"], "t_final")
    seed = _integer(top["seed"], "seed", 0)
    phases = _phases(top["topology"], n, t_final)
    edges = _union(phases)
    # references first: their count bounds n by the file's size before scalars are expanded to n entries
    references = _references(top["references"], n)
    parameters = _parameters(top["parameters"], n, edges)
    bounds = _bounds(top.get("bounds", {}))
    notes = _notes(top.get("notes", []))
    z0, c0, c_hat0 = _initial(top["initial"], n, edges, seed)
    _check_references(references, t_final, bounds)
    return Scenario(name, n, t_final, seed, parameters, references, z0, edges, c0, c_hat0, phases, bounds, notes)


def scenario_from_dict(data: Mapping, *, source: str = "<dict>") -> Scenario:
    """Validate a scenario mapping (the TOML schema) and resolve it.

    Parameters
    ----------
    data : Mapping
        Same shape as a scenario file (1-based agents, see ``scenarios/paper.toml``).
    source : str, optional
        Where ``data`` came from; prefixed to the field of error messages
        unless it is the default ``"<dict>"``.

    Returns
    -------
    Scenario

    Raises
    ------
    ScenarioError
        Schema violations and broken assumptions of the paper: eqs. (2), (3),
        (5), (6), (8), (9), Section III-C, Assumption 2.
    ExpressionError
        A reference formula outside the allowed grammar.

    Notes
    -----
    Random initial values are drawn from ``numpy.random.default_rng(seed)``
    in the order ``z`` (agents), ``c`` (edges), ``c_hat`` (edges).
    """
    try:
        return _build(data)
    except InputError as err:
        if source == "<dict>":
            raise
        raise type(err)(f"{source}: {err.field}", err.problem, err.fix) from None


def load_scenario(path: str | PathLike[str]) -> Scenario:
    """Read, validate and resolve a TOML scenario file.

    Parameters
    ----------
    path : str or os.PathLike
        The ``.toml`` file.

    Returns
    -------
    Scenario

    Raises
    ------
    ScenarioError
        Missing or unreadable file, not UTF-8, TOML syntax error (field: the
        path), or any error of :func:`scenario_from_dict` (field prefixed
        with the path).
    ExpressionError
        A reference formula outside the allowed grammar.
    """
    where = str(path)
    try:
        text = Path(path).read_bytes().decode("utf-8")
    except FileNotFoundError:
        raise ScenarioError(where, "file not found", "check the path") from None
    except IsADirectoryError:
        raise ScenarioError(where, "is a directory, not a scenario file", "give the path of a .toml file") from None
    except OSError as err:
        raise ScenarioError(where, f"cannot be read: {err.strerror or err}", "check the file's permissions") from None
    except UnicodeDecodeError as err:
        raise ScenarioError(where, f"is not UTF-8 text (byte {err.start})", "save the file as UTF-8") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ScenarioError(where, f"is not valid TOML: {' '.join(str(err).split())}", "fix the syntax") from None
    return scenario_from_dict(data, source=where)


@functools.cache
def paper_scenario() -> Scenario:
    """The paper's Section IV scenario (``etdac/data/paper.toml``).

    Returns
    -------
    Scenario
        Cached; scenarios are immutable.
    """
    text = resources.files("etdac").joinpath("data", "paper.toml").read_text(encoding="utf-8")
    return scenario_from_dict(tomllib.loads(text), source="etdac/data/paper.toml")
