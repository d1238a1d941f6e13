"""Table 1's "no global information", checked symbolically: what each agent's expressions read.

A distributed law needs no global information when agent ``i`` can evaluate
its own part of the hybrid system -- the flow of its own states, its guard,
its jump map and its switching functions -- from

* its own states (``z_i``, ``f_i``, ``x_hat_i`` and the gains ``c_ij``,
  ``c_hat_ij`` of the directed pairs ``(i, j)`` it owns, :class:`StateLayout`),
* the broadcast values ``x_hat_j`` of its neighbours ``j``,
* its own mode entries (the locks of ``|e_i|`` and ``min(eta_i, 0)``),
* its own parameters and those of its edges (``fbar[i]``, the literals
  ``r[i].c[k]`` of its reference, ``sigma[i-j]``, ``nu[i-j]``,
  ``a[k][i-j]``), and
* the scalar design constants every agent shares (``gamma``, ``mu1``,
  ``mu2`` for the paper's law): numbers fixed identically on every agent
  before deployment, which carry no information about the network (unlike
  ``lambda2``, ``n`` or the maximum degree, which can only be known by
  someone who sees the whole graph).

:func:`locality` reads this off the CasADi expressions of a built closed loop
by structural sparsity (:func:`casadi.jacobian_sparsity`) -- no evaluation, no
numbers -- with respect to the state ``x``, the modes ``m`` and the parameters
``p``.  Time ``t`` is read by everyone (each agent's clock; the paper's
``mu(t)`` and ``r_i(t)`` assume a common time origin) and is not checked.
:func:`rule_locality` checks the other half of the claim, that the rules a
mechanism puts on its parameters name no global quantity.

What a structural analysis sees: the expression graph CasADi holds.  SX
simplifies some expressions when they are *built* (``x * 0``, ``x - x``,
``x / x - 1``, even ``sin(x)**2 + cos(x)**2 - 1`` become ``0``), so a
dependency cancelled that way is gone and is, correctly, not reported.  One
that vanishes by an identity SX does not apply (``(x + 1)**2 - x**2 - 2 x -
1``), or only for some values (a coefficient that is a parameter, whose value
may be 0), is still in the graph and is reported, as is one through an
operation of zero derivative (``floor``, a comparison): the analysis errs
towards "non-local", so a "local" verdict holds for every parameter value.
See docs/locality.md.
"""

from __future__ import annotations

import enum
import re
from collections.abc import Collection, Iterable, Mapping
from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..model.closed_loop import ClosedLoop, build_closed_loop
from ..model.layout import StateLayout
from ..model.system import HybridSystem

__all__ = ["DESIGN_CONSTANTS", "GLOBAL_QUANTITIES", "Locality", "LocalityResult", "Offence", "Part",
           "locality", "rule_locality", "system_locality"]

#: The paper's scalar design constants (eqs. (2), (3)), shared by every agent.
DESIGN_CONSTANTS = ("gamma", "mu1", "mu2")

#: Names of quantities only an observer of the whole network can know, with what each is.
GLOBAL_QUANTITIES: Mapping[str, str] = {
    "lambda2": "the algebraic connectivity lambda_2 of the graph",
    "lambda_2": "the algebraic connectivity lambda_2 of the graph",
    "λ₂": "the algebraic connectivity lambda_2 of the graph",
    "λ2": "the algebraic connectivity lambda_2 of the graph",
    "lambda_max": "the largest Laplacian eigenvalue of the graph",
    "n": "the number of agents",
    "N": "the number of agents",
    "n_agents": "the number of agents",
    "dmax": "the maximum degree of the graph",
    "d_max": "the maximum degree of the graph",
    "max_degree": "the maximum degree of the graph",
    "n_edges": "the number of edges of the graph",
}


class Locality(enum.Enum):
    """Verdict of the analysis."""

    LOCAL = "local"
    NONLOCAL = "nonlocal"


class Part(enum.Enum):
    """Which piece of a mechanism an offending dependency sits in."""

    FLOW = "flow"
    GUARD = "guard"
    JUMP = "jump"
    SWITCH = "switching function"
    RULE = "parameter rule"


@dataclass(frozen=True)
class Offence:
    """One offending dependency.

    Parameters
    ----------
    part : Part
    agent : int or None
        The agent (0-based) whose expression it is; None for a parameter rule.
    target : str
        The row that reads it: the state whose flow or reset it is (``"f[1]"``),
        the switching function (``"eta[2]"``), the rule's text; ``""`` for a guard.
    phase : str
        The flow phase's label for flows and switching functions, else ``""``.
    symbol : str
        What is read (``"z[5]"``, ``"sigma[5-6]"``, ``"lambda2"``).
    why : str
        Whose it is (``"agent 5's state"``).
    writes : bool
        True when a jump *changes* ``symbol`` rather than reading it.
    """

    part: Part
    agent: int | None
    target: str
    phase: str
    symbol: str
    why: str
    writes: bool = False

    def __post_init__(self) -> None:
        if not isinstance(self.part, Part):
            raise TypeError(f"part must be a Part, got {self.part!r}")
        if (self.agent is None) != (self.part is Part.RULE):
            raise ValueError("an offence names its agent exactly when it is not in a parameter rule")
        if self.writes and self.part is not Part.JUMP:
            raise ValueError("only a jump writes")

    def __str__(self) -> str:
        if self.part is Part.RULE:
            return f"parameter rule {self.target!r} names {self.symbol} ({self.why})"
        who = f"agent {self.agent + 1}'s {self.part.value}"
        if self.part is Part.SWITCH:
            who += f" {self.target}"
        elif self.target and not self.writes:
            who += f" of {self.target}"
        if self.phase:
            who += f" in {self.phase}"
        return f"{who} {'writes' if self.writes else 'reads'} {self.symbol} ({self.why})"


@dataclass(frozen=True)
class LocalityResult:
    """What :func:`locality` or :func:`rule_locality` found.

    Parameters
    ----------
    verdict : Locality
        LOCAL exactly when ``offences`` is empty.
    offences : tuple of Offence
        Every offending dependency, by agent (rules last).
    evidence : str
        One line: ``"local"``, or the first offence and how many more there are.
    """

    verdict: Locality
    offences: tuple
    evidence: str

    def __post_init__(self) -> None:
        if not isinstance(self.verdict, Locality):
            raise TypeError(f"verdict must be a Locality, got {self.verdict!r}")
        if any(not isinstance(o, Offence) for o in self.offences):
            raise TypeError("offences must be Offence objects")
        if (self.verdict is Locality.LOCAL) != (not self.offences):
            raise ValueError("the verdict is LOCAL exactly when there is no offence")
        if self.evidence != _evidence(self.offences):
            raise ValueError("evidence must summarise the offences (use LocalityResult.of)")

    @classmethod
    def of(cls, offences: Iterable[Offence]) -> "LocalityResult":
        """The result of ``offences`` (duplicates dropped, agents in order, rules last)."""
        unique = sorted(set(offences), key=lambda o: (o.agent is None, o.agent or 0, o.part.value, o.phase,
                                                       o.target, not o.writes, o.symbol, o.why))
        verdict = Locality.NONLOCAL if unique else Locality.LOCAL
        return cls(verdict, tuple(unique), _evidence(unique))

    def combined(self, other: "LocalityResult") -> "LocalityResult":
        """Both analyses at once (a mechanism's expressions and its parameter rules)."""
        return LocalityResult.of(self.offences + other.offences)

    @property
    def per_agent(self) -> dict:
        """Offences as sentences per agent, numbered from 1 as in the paper (rules are not an agent's)."""
        out: dict = {}
        for o in self.offences:
            if o.agent is not None:
                out.setdefault(o.agent + 1, []).append(str(o))
        return {k: tuple(v) for k, v in out.items()}

    def to_json(self) -> dict:
        return {"verdict": self.verdict.value, "evidence": self.evidence, "offences": [str(o) for o in self.offences]}


def _evidence(offences) -> str:
    if not offences:
        return "local"
    more = len(offences) - 1
    return str(offences[0]) + (f" (and {more} more offending dependenc{'y' if more == 1 else 'ies'})" if more else "")


# --------------------------------------------------------------------------
# Ownership: who each entry of x, m and p belongs to (the one place it is decided)
# --------------------------------------------------------------------------
class _Kind(enum.Enum):
    AGENT = "agent"    # one agent's (a per-agent entry, a state, a mode)
    EDGE = "edge"      # both ends of an undirected edge own it (sigma, nu, a_ij)
    SCALAR = "scalar"  # one value for the whole network


@dataclass(frozen=True)
class _Owner:
    kind: _Kind
    agents: tuple  # 0-based: one agent, the two ends of an edge, or () for a scalar


# "base[...]...": the owner is the last bracket of the first dotted component:
# fbar[3] -> agent 3, sigma[2-7] -> edge 2-7, r[1].c[2] -> agent 1, a[1][2-7] -> edge 2-7 (a[k] is the phase)
_LABEL = re.compile(r"^(?P<base>[^\[\].]+)(?P<brackets>(\[[^\]]*\])*)(\..*)?$")
_AGENT_INDEX = re.compile(r"^(\d+)$")
_EDGE_INDEX = re.compile(r"^(\d+)-(\d+)$")
_PAIR_INDEX = re.compile(r"^(\d+),(\d+)$")


def _label_owner(label: str, n: int, edges: Collection) -> _Owner:
    """Owner of an entry from its label (agents numbered from 1, as :mod:`..model.pvector` writes them).

    ``name`` is a scalar, ``name[i]`` agent i's, ``name[i-j]`` edge ``{i, j}``'s,
    ``name[i,j]`` (a directed pair) agent i's; see :data:`_LABEL` for nested labels.
    """
    match = _LABEL.match(label)
    if match is None:
        raise ValueError(f"cannot tell whose entry {label!r} is: expected name, name[i], name[i-j] or name[i,j]")
    brackets = re.findall(r"\[([^\]]*)\]", match["brackets"])
    if not brackets:
        return _Owner(_Kind.SCALAR, ())
    last = brackets[-1]
    if (m := _AGENT_INDEX.match(last)) or (m := _PAIR_INDEX.match(last)):
        i = int(m[1]) - 1
        if not 0 <= i < n:
            raise ValueError(f"{label!r} names agent {i + 1}, but there are {n} agents")
        return _Owner(_Kind.AGENT, (i,))
    if m := _EDGE_INDEX.match(last):
        e = (int(m[1]) - 1, int(m[2]) - 1)
        if e not in edges:
            raise ValueError(f"{label!r} names edge {last}, which is not an edge of the layout")
        return _Owner(_Kind.EDGE, e)
    raise ValueError(f"cannot tell whose entry {label!r} is: its index [{last}] is not i, i-j or i,j")


@dataclass(frozen=True, eq=False)
class _Ownership:
    """Owner of every column of ``(x, m, p)``, and the neighbours of every agent."""

    n: int
    state: np.ndarray       # owning agent per state
    broadcast: np.ndarray   # True for the entries of x_hat
    mode: np.ndarray        # owning agent per mode entry
    params: tuple           # _Owner per entry of p
    x_names: tuple
    m_names: tuple
    locks: tuple            # per mode entry: which kink it locks, for the evidence
    p_names: tuple
    neighbours: tuple       # per layout phase: per agent, frozenset of neighbours
    any_neighbours: tuple   # per agent: neighbours in any phase

    @classmethod
    def of(cls, system: HybridSystem, layout: StateLayout) -> "_Ownership":
        n, nx = layout.n_agents, system.n_state
        if nx < layout.size:
            raise ValueError(f"the system has {nx} states, fewer than its layout's {layout.size}")
        if nx > layout.size and not system.state_names:
            raise ValueError("the states beyond the layout's have no names (HybridSystem.state_names): "
                             "their owners are unknown")
        x_names = system.state_names or layout.names()
        state = np.full(nx, -1)
        agents = np.arange(n)
        for part in (layout.z, layout.f, layout.x_hat):
            state[part] = agents
        for part in (layout.c, layout.c_hat):
            state[part] = layout.pair_array[:, 0]   # the pair (i, j) is agent i's copy
        for k in range(layout.size, nx):            # states a mechanism adds beyond the layout's five
            owner = _label_owner(x_names[k], n, layout.edges)
            if owner.kind is not _Kind.AGENT:
                raise ValueError(f"state {x_names[k]!r} must belong to one agent (name[i] or name[i,j])")
            state[k] = owner.agents[0]
        broadcast = np.zeros(nx, dtype=bool)
        broadcast[layout.x_hat] = True
        nm = system.n_modes
        if nm % n:
            raise ValueError(f"{nm} mode entries: expected blocks of one entry per agent ({n} agents)")
        mode = np.arange(nm) % n    # m[b n + i] is agent i's lock of its b-th kink (|e_i|, min(eta_i, 0))
        m_names = tuple(f"m[{k + 1}]" for k in range(nm))
        locks = tuple(f", the lock of {system.switch_names[k]}" if system.switch_names else "" for k in range(nm))
        if system.n_params and not system.p_names:
            raise ValueError("the parameters have no names (HybridSystem.p_names): their owners are unknown")
        p_names = tuple(system.p_names)
        edges = set(layout.edges)
        params = tuple(_label_owner(name, n, edges) for name in p_names)
        per_phase = []
        for a in layout.adjacency:
            nb = [set() for _ in range(n)]
            for (i, j), a_ij in zip(layout.pairs, a):
                if a_ij:
                    nb[i].add(j)
            per_phase.append(tuple(frozenset(s) for s in nb))
        any_nb = tuple(frozenset().union(*(ph[i] for ph in per_phase)) for i in range(n))
        return cls(n, state, broadcast, mode, params, tuple(x_names), m_names, locks, p_names, tuple(per_phase),
                   any_nb)

    def offence(self, col: int, i: int, nbrs: frozenset, shared: Collection, scope: str):
        """``(symbol, why)`` when column ``col`` of ``(x, m, p)`` is not agent ``i``'s to read, else None."""
        nx, nm = len(self.state), len(self.mode)
        if col < nx:
            o = int(self.state[col])
            if o == i or (self.broadcast[col] and o in nbrs):
                return None
            if self.broadcast[col]:
                return self.x_names[col], f"agent {o + 1}'s broadcast value; not a neighbour of agent {i + 1}{scope}"
            return self.x_names[col], f"agent {o + 1}'s state"
        if col < nx + nm:
            o = int(self.mode[col - nx])
            return None if o == i else (self.m_names[col - nx], f"agent {o + 1}'s mode{self.locks[col - nx]}")
        k = col - nx - nm
        owner, name = self.params[k], self.p_names[k]
        if owner.kind is _Kind.AGENT:
            o = owner.agents[0]
            return None if o == i else (name, f"a parameter of agent {o + 1}")
        if owner.kind is _Kind.EDGE:
            a, b = owner.agents
            return None if i in owner.agents else (name, f"a parameter of edge {a + 1}-{b + 1}, not agent {i + 1}'s")
        if name in GLOBAL_QUANTITIES:
            return name, f"a global quantity: {GLOBAL_QUANTITIES[name]}"
        if name in shared:
            return None
        return name, "a scalar that is not one of the shared design constants " + ", ".join(shared)


# --------------------------------------------------------------------------
# The analysis
# --------------------------------------------------------------------------
def locality(closed_loop: ClosedLoop, *, shared: Collection[str] = DESIGN_CONSTANTS) -> LocalityResult:
    """Whether every agent's part of the closed loop reads local information only (Table 1).

    Parameters
    ----------
    closed_loop : ClosedLoop
        A built closed loop (:func:`etdac.model.closed_loop.build_closed_loop`).
        With a ``[graph] superset`` it is rebuilt first from
        ``closed_loop.scenario.without_superset()``: the superset build
        computes the ``(j, i)`` gain copy's flow from the ``(i, j)`` copy
        (``_weighted_terms``), an implementation shortcut that reads agent
        ``i``'s state in agent ``j``'s flow although the law does not.
    shared : collection of str, optional
        The scalar parameters that are design constants every agent holds
        (default :data:`DESIGN_CONSTANTS`); a mechanism with scalar constants
        of its own (a period ``h``) passes them.  A name of
        :data:`GLOBAL_QUANTITIES` is never local, even when listed here.

    Returns
    -------
    LocalityResult

    Notes
    -----
    Checked per agent ``i``, by :func:`system_locality`: each phase's flow rows
    of ``i``'s states (eqs. (2), (5), (8), (9) for the paper's law), ``i``'s
    guard (eq. (7)), the rows ``i``'s jump map changes (what it writes, and
    what the new values read) and ``i``'s switching functions.
    """
    if closed_loop.layout.weighted:
        closed_loop = build_closed_loop(closed_loop.scenario.without_superset())
    return system_locality(closed_loop.system, closed_loop.layout, shared=shared)


def system_locality(system: HybridSystem, layout: StateLayout, *,
                    shared: Collection[str] = DESIGN_CONSTANTS) -> LocalityResult:
    """:func:`locality` of a hybrid system as it is (no superset is dropped).

    Parameters
    ----------
    system : HybridSystem
        One guard and one jump map per agent, agent ``k``'s being entry ``k`` (or none);
        mode entries in blocks of one per agent (entry ``k`` is agent ``k mod n``'s).
    layout : StateLayout
        Owner of every state (the pair ``(i, j)``'s gains are agent ``i``'s)
        and the neighbours of each phase (:attr:`StateLayout.adjacency`).
    shared : collection of str, optional
        As for :func:`locality`.

    Returns
    -------
    LocalityResult

    Notes
    -----
    The neighbours allowed in a flow or switching function are those of the
    topology phase it belongs to; a guard and a jump map hold in every phase,
    so they may read the broadcast value of a neighbour of any phase.
    """
    n = layout.n_agents
    if system.n_guards not in (0, n):   # none: a law without events (continuous communication)
        raise ValueError(f"{system.n_guards} guards for {n} agents: expected one per agent, or none")
    own = _Ownership.of(system, layout)
    shared = tuple(shared)
    syms = ca.vertcat(system.x, system.m, system.p)
    found: list[Offence] = []

    def scan(expr: ca.SX, rows_agent, part: Part, targets, phase: str, nbrs_of, scope: str) -> None:
        rows, cols = ca.jacobian_sparsity(expr, syms).get_triplet()
        for r, c in zip(rows, cols):
            i = rows_agent(r)
            bad = own.offence(c, i, nbrs_of(i), shared, scope)
            if bad is not None:
                found.append(Offence(part, i, targets(r), phase, *bad))

    state_owner = lambda r: int(own.state[r])  # noqa: E731
    for ph in system.phases:
        k = layout.phase_at(ph.start)
        scope = f" in topology phase {k + 1}"
        label = ph.label or f"the phase from t = {ph.start:g} s"
        scan(ph.rhs, state_owner, Part.FLOW, lambda r: own.x_names[r], label, lambda i: own.neighbours[k][i], scope)
        if ph.switches is not None and system.n_modes:
            names = system.switch_names or own.m_names
            scan(ph.switches, lambda r: int(own.mode[r]), Part.SWITCH, lambda r: names[r], label,
                 lambda i: own.neighbours[k][i], scope)
    anywhere = lambda i: own.any_neighbours[i]  # noqa: E731
    scan(system.guards, lambda r: r, Part.GUARD, lambda r: "", "", anywhere, " in any phase")
    for i, jump in enumerate(system.jumps):
        changed = _changed_rows(jump, system.x)
        for r in changed:
            if own.state[r] != i:
                found.append(Offence(Part.JUMP, i, own.x_names[r], "", own.x_names[r],
                                     f"agent {int(own.state[r]) + 1}'s state", writes=True))
        if changed:
            scan(jump[changed], lambda r: i, Part.JUMP, lambda r: own.x_names[changed[r]], "", anywhere,
                 " in any phase")
    return LocalityResult.of(found)


def _changed_rows(jump: ca.SX, x: ca.SX) -> list:
    """Rows of a jump map that are not the identity ``x_k -> x_k`` (what the reset changes).

    ``x_k - x_k`` is built as the constant 0, which :func:`casadi.sparsify`
    drops: the rows left are those whose new value is anything else (an
    identity CasADi cannot see, such as ``(x_k + 1) - 1``, counts as a change).
    """
    return sorted(set(ca.sparsify(jump - x).sparsity().row()))


# --------------------------------------------------------------------------
# Parameter rules
# --------------------------------------------------------------------------
# A name a rule references: a parameter's base name, then optionally its index,
# as the paper writes it (fbar_i, sigma_ij) or as p_names do (fbar[i], sigma[i-j]).
# A subscript is agent letters (i, j, k, l; one or two) or digits, so c_hat is a name, not c indexed by "hat".
_RULE_NAME = re.compile(r"^(?P<base>.+?)(?:_(?P<sub>[ijkl]{1,2}|\d+)|\[(?P<idx>[^\]]*)\])?$")
#: Indices that mean "this agent" or "this agent's edge" in a rule written for agent i.
_OWN_INDICES = frozenset({"i", "ij", "ji", "i-j", "j-i", "i,j", "j,i"})


def rule_locality(rules: Iterable[tuple[str, Iterable[str]]]) -> LocalityResult:
    """Whether a mechanism's parameter rules name no global quantity (Table 1, "no global information").

    Parameters
    ----------
    rules : iterable of (str, iterable of str)
        Each rule as ``(text, names)``: its text (``"alpha_i >= beta_i"``,
        shown in the evidence) and every name it references, as a mechanism's
        rule parser found them.  The contract for a rule written for agent
        ``i``: a name is a parameter's base name (``fbar``, this agent's or
        the shared constant), optionally indexed by ``i`` or its edge ``ij``
        (``fbar_i``, ``fbar[i]``, ``sigma_ij``, ``sigma[i-j]``).  Any other
        index (``fbar_j``, ``fbar[3]``, ``sigma_jk``) is another agent's or
        edge's parameter.

    Returns
    -------
    LocalityResult
        NONLOCAL with one offence per name that is in
        :data:`GLOBAL_QUANTITIES` (``lambda2``, ``n``, ``n_agents``,
        ``dmax``, ``max_degree``, ``n_edges``, ...) or is indexed by another
        agent.

    Notes
    -----
    A rule is checked before deployment, by whoever sets the parameters; one
    that needs ``lambda2`` (as designs with a threshold ``1 / lambda2`` do)
    makes that person know the whole graph, which Table 1 calls global
    information.  The paper's own rules (``0 < alpha_i <= 1``, ``beta_i >=
    1``, ...) name each agent's own parameters only.
    """
    found = []
    for rule in rules:
        if not (isinstance(rule, tuple) and len(rule) == 2 and isinstance(rule[0], str)):
            raise TypeError(f"a rule is (text, names), got {rule!r}")
        text, names = rule
        if isinstance(names, str):
            raise TypeError(f"the names of rule {text!r} must be a collection of str, not one str")
        for name in names:
            if not isinstance(name, str) or not name:
                raise TypeError(f"rule {text!r} references {name!r}: expected a non-empty str")
            why = _rule_name_offence(name)
            if why is not None:
                found.append(Offence(Part.RULE, None, text, "", name, why))
    return LocalityResult.of(found)


def _rule_name_offence(name: str) -> str | None:
    """Why ``name`` in an agent's rule is global information, or None when it is the agent's own."""
    if name in GLOBAL_QUANTITIES:
        return f"a global quantity: {GLOBAL_QUANTITIES[name]}"
    match = _RULE_NAME.match(name)   # matches every non-empty name
    index = match["sub"] or match["idx"]   # d_i, agent i's own degree, is local: only whole names are global
    if index is not None and index not in _OWN_INDICES:
        return f"another agent's or edge's parameter (index {index}, not i or ij)"
    return None
