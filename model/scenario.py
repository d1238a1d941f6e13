"""Scenarios: the agents, gains, references, initial values and topology.

A scenario is read from TOML (:func:`load_scenario`) or from a mapping of the
same shape (:func:`scenario_from_dict`), checked against the schema and the
paper's assumptions, and resolved into an immutable :class:`Scenario` in
which every random initial value has been drawn.  The schema is read by
:mod:`.parse` (building blocks in :mod:`.schema`); the paper's rules live in
:mod:`.rules` and are applied once, when these dataclasses are built.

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

import dataclasses
import functools
import hashlib
import json
import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass
from importlib import resources
from os import PathLike
from pathlib import Path
from typing import Any

from . import toml_write
from .errors import InputError, ScenarioError
from .expressions import Expression
from .layout import StateLayout
from .mechanism import Mechanism
from .mechanisms import XU_DYNAMIC
from .mechanisms import to_table as mechanism_table
from .readfile import MAX_SCENARIO_BYTES, inline_mechanism_file, read_bounded as _read_bounded  # noqa: F401
from .parse import AGENT_PARAMS, BOUND_KEYS, EDGE_PARAMS, SCALAR_PARAMS, parse
from .rules import apply_rule, check_initial_gains, check_references, check_values
from .schema import (Edge, active_edges, check_edges_tuple, check_start, check_superset, describe, edge_label,
                     final_time, integer, is_number, name_of, number, union)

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
        if not is_number(self.start) or not math.isfinite(self.start) or self.start < 0:
            raise ScenarioError("topology.from", f"phase start {self.start!r} is not a finite number >= 0")
        check_edges_tuple(self.edges, "topology.edges")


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
        for key in SCALAR_PARAMS:
            apply_rule(key, number(getattr(self, key), f"parameters.{key}"), f"parameters.{key}")
        n_agents = len(self.fbar) if isinstance(self.fbar, tuple) else None
        for key in AGENT_PARAMS:
            check_values(key, getattr(self, key), f"parameters.{key}", n_agents)
        n_edges = len(self.sigma) if isinstance(self.sigma, tuple) else None
        for key in EDGE_PARAMS:
            check_values(key, getattr(self, key), f"parameters.{key}", n_edges)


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
        for key in BOUND_KEYS:
            value = getattr(self, key)
            if value is not None:
                apply_rule(key, number(value, f"bounds.{key}"), f"bounds.{key}")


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
    superset : tuple of (int, int) or None
        The declared superset of edges (``[graph] superset``), equal to
        ``edges``: the weights :math:`a_{ij}` of each phase are then inputs
        of the compiled model, so any graph inside it runs on one library
        (docs/graph-as-data.md).  None: the phases' edges are built in.
    mechanism : Mechanism
        The triggering mechanism (``[mechanism]``, :mod:`.mechanisms`); default
        the paper's ``xu-dynamic``, eqs. (5)-(9).
    mechanism_values : tuple of (str, tuple of float)
        Its parameters' values (``[mechanism.parameters]``, defaults filled in).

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
    superset: tuple[Edge, ...] | None = None
    mechanism: Mechanism = XU_DYNAMIC
    mechanism_values: tuple = ()

    def __post_init__(self) -> None:
        if not isinstance(self.mechanism, Mechanism):
            raise ScenarioError("mechanism", f"expected a Mechanism, got {describe(self.mechanism)}")
        _check_header(self)
        _check_phases(self)
        _check_sizes(self)
        check_initial_gains(self.edges, self.c0, self.c_hat0)

    @functools.cached_property
    def layout(self) -> StateLayout:
        """The state layout and the derived network data (pairs, ``a_ij``, components, phases).

        The one owner of these: the closed loop, the integrators, verification
        and reports all read them here.
        """
        return StateLayout(self.n_agents, self.edges, tuple(p.start for p in self.phases),
                           tuple(p.edges for p in self.phases), weighted=self.superset is not None)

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
        if not is_number(t) or math.isnan(t) or t < 0:
            raise ValueError(f"phase_at needs a time t >= 0, got {t!r}")
        return self.layout.phase_at(t)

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
        return self.layout.components(k)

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
                **{key: list(getattr(p, key)) for key in AGENT_PARAMS},
                **{key: dict(zip(labels, getattr(p, key))) for key in EDGE_PARAMS},
            },
            "references": {"r": [r.source for r in self.references]},
            "initial": {"z": list(self.z0), "c": dict(zip(labels, self.c0)), "c_hat": dict(zip(labels, self.c_hat0))},
        }
        bounds = {key: getattr(self.bounds, key) for key in BOUND_KEYS if getattr(self.bounds, key) is not None}
        if bounds:
            data["bounds"] = bounds
        data["topology"] = [{"from": ph.start, "edges": [[i + 1, j + 1] for i, j in ph.edges]} for ph in self.phases]
        if self.superset is not None:
            data["graph"] = {"superset": [[i + 1, j + 1] for i, j in self.superset]}
        mech = mechanism_table(self.mechanism, dict(self.mechanism_values))
        if mech is not None:
            data["mechanism"] = mech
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
        t_final = final_time(t_final, "t_final")
        phases = tuple(p for p in self.phases if p.start < t_final)
        # a superset is kept whole: it is the compiled model's structure, whatever the phases use
        return self._restricted(t_final, phases, self.superset)

    def with_edges(self, phase_edges) -> Scenario:
        """Other active edges per phase (``phase_edges``: one list of 0-based pairs per phase), in the superset.

        Phase starts, gains, initial values (as drawn), references and ``t_final`` are kept, and so is
        the :func:`~.pvector.structure_key`: this scenario's closed loop and library.  ScenarioError on no
        superset, a wrong number of phases, or an edge outside the superset (``topology[k].edges``).
        """
        active = active_edges(phase_edges, self.superset, len(self.phases))
        phases = tuple(TopologyPhase(ph.start, edges) for ph, edges in zip(self.phases, active))
        return dataclasses.replace(self, phases=phases)

    def without_superset(self) -> Scenario:
        """The same run as a per-graph structure: ``edges`` the phases' union, per-edge values restricted to it."""
        return self._restricted(self.t_final, self.phases, None)

    def _restricted(self, t_final: float, phases: tuple, superset) -> Scenario:
        """This scenario on ``phases`` with ``edges`` = ``superset`` or, without one, the phases' union."""
        edges = superset if superset is not None else union([p.edges for p in phases])
        position = {e: k for k, e in enumerate(self.edges)}  # not edges.index: quadratic for 10^4 agents
        keep = [position[e] for e in edges]
        p = self.parameters
        parameters = Parameters(
            p.gamma, p.mu1, p.mu2, p.fbar, p.delta, p.alpha, p.beta,
            tuple(p.sigma[k] for k in keep), tuple(p.nu[k] for k in keep),
        )
        return Scenario(
            self.name, self.n_agents, t_final, self.seed, parameters, self.references, self.z0, edges,
            tuple(self.c0[k] for k in keep), tuple(self.c_hat0[k] for k in keep), phases, self.bounds, self.notes,
            superset, self.mechanism, self.mechanism_values,
        )


# --------------------------------------------------------------------------
# Consistency checks of a Scenario (for direct construction and with_t_final)
# --------------------------------------------------------------------------
def _check_header(s: Scenario) -> None:
    name_of(s.name)
    integer(s.n_agents, "agents", 1)
    final_time(s.t_final, "t_final")
    integer(s.seed, "seed", 0)
    if not isinstance(s.parameters, Parameters):
        raise ScenarioError("parameters", f"expected Parameters, got {describe(s.parameters)}")
    if not isinstance(s.bounds, Bounds):
        raise ScenarioError("bounds", f"expected Bounds, got {describe(s.bounds)}")
    if not isinstance(s.notes, tuple) or not all(isinstance(note, str) for note in s.notes):
        raise ScenarioError("notes", "expected a tuple of strings")


def _check_phases(s: Scenario) -> None:
    if not isinstance(s.phases, tuple) or not s.phases or not all(isinstance(p, TopologyPhase) for p in s.phases):
        raise ScenarioError("topology", "expected a non-empty tuple of TopologyPhase")
    previous = None
    for k, phase in enumerate(s.phases, 1):
        check_start(phase.start, f"topology[{k}].from", previous, s.t_final)
        previous = phase.start
        if any(j >= s.n_agents for _, j in phase.edges):
            raise ScenarioError(f"topology[{k}].edges", f"names an agent beyond the {s.n_agents} agents")
    check_edges_tuple(s.edges, "edges")
    if s.superset is None and s.edges != union([p.edges for p in s.phases]):
        raise ScenarioError("edges", "must be the sorted union of the edges of all phases")
    if s.superset is not None:
        check_superset(s.superset, s.edges, [p.edges for p in s.phases], s.n_agents)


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
        raise ScenarioError(field, f"expected a tuple of {size} numbers, got {describe(values)}")
    for k, value in enumerate(values, 1):
        number(value, f"{field}[{k}]")


def _build(parsed) -> Scenario:
    """The dataclasses from parsed values; a broken rule is reported with the file's field name."""
    f = dict(parsed.fields)
    try:
        f["parameters"] = Parameters(**f["parameters"])
        f["bounds"] = Bounds(**f["bounds"])
        f["phases"] = tuple(TopologyPhase(start, edges) for start, edges in f["phases"])
        scenario = Scenario(**f)
    except ScenarioError as err:
        field = parsed.names.get(err.field, err.field)
        raise ScenarioError(field, err.problem, err.fix) from None
    check_references(scenario.references, scenario.t_final, scenario.bounds)
    return scenario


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
        return _build(parse(data))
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
    return scenario_from_dict(read_scenario_file(path), source=str(path))


def read_scenario_file(path: str | PathLike[str], kind: str = "scenario") -> dict[str, Any]:
    """The mapping of a TOML scenario file, not yet validated (see :func:`load_scenario`).

    Also the reader of the other TOML inputs (``kind``: "sweep"), so that
    every file a user names gets the same guards: a regular file, at most
    MAX_SCENARIO_BYTES, UTF-8, valid TOML; errors are :class:`ScenarioError`
    naming the path.
    """
    where = str(path)
    try:
        text = _read_bounded(Path(path), where).decode("utf-8")
    except FileNotFoundError:
        raise ScenarioError(where, "file not found", "check the path") from None
    except IsADirectoryError:
        raise ScenarioError(where, f"is a directory, not a {kind} file", "give the path of a .toml file") from None
    except OSError as err:
        raise ScenarioError(where, f"cannot be read: {err.strerror or err}", "check the file's permissions") from None
    except UnicodeDecodeError as err:
        raise ScenarioError(where, f"is not UTF-8 text (byte {err.start})", "save the file as UTF-8") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ScenarioError(where, f"is not valid TOML: {' '.join(str(err).split())}", "fix the syntax") from None
    if kind == "scenario":
        inline_mechanism_file(data, Path(path).parent)
    return data


def paper_scenario_data() -> dict[str, Any]:
    """The mapping of ``etdac/data/paper.toml`` (a fresh copy; see :func:`paper_scenario`)."""
    text = resources.files("etdac").joinpath("data", "paper.toml").read_text(encoding="utf-8")
    return tomllib.loads(text)


@functools.cache
def paper_scenario() -> Scenario:
    """The paper's Section IV scenario (``etdac/data/paper.toml``).

    Returns
    -------
    Scenario
        Cached; scenarios are immutable.
    """
    return scenario_from_dict(paper_scenario_data(), source="etdac/data/paper.toml")
