"""Generated scenarios for scale studies: many agents, paper-like settings.

:func:`generate_scenario` returns a scenario *mapping* in the file schema of
``scenarios/paper.toml`` (agents and edges numbered from 1), so that
:func:`~etdac.model.scenario.scenario_from_dict` validates and resolves it and
``etdac scenario generate`` can write it as TOML.

What is generated
-----------------
* Parameters of the paper's Section IV for every agent and edge:
  :math:`\\gamma = 1`, :math:`\\mu_1 = 1`, :math:`\\mu_2 = 0.01`,
  :math:`\\bar f_i = 10`, :math:`\\delta_i = 1`, :math:`\\alpha_i = 0.01`,
  :math:`\\beta_i = 100`, :math:`\\sigma_{ij} = \\nu_{ij} = 5`.
* References like the paper's (whose agent ``i`` has :math:`a_i = i`,
  :math:`b_i = 0.1 i` for ``i = 1..8``): :math:`r_i = a_i \\sin(b_i t)` for odd
  ``i`` and :math:`a_i \\cos(b_i t)` for even ``i`` (numbered from 1), with
  :math:`a_i` uniform in ``[1, 8]`` and :math:`b_i` uniform in ``[0.1, 0.8]``,
  written with ``repr`` floats so the file is exact.  ``[bounds]`` gets
  :math:`\\epsilon_1 = \\max a_i`, :math:`\\epsilon_2 = \\max a_i b_i`.
* Initial values as in the paper's scenario file: :math:`z_i(0)` uniform in
  ``[-5, 5]``, :math:`c_{ij}(0)` uniform in ``[60, 80]`` (both drawn by the
  scenario loader from ``default_rng(seed)``), :math:`\\hat c_{ij}(0) = 50`.
* One topology phase from ``t = 0``, of one of the :class:`GraphKind` s.

Reproducibility
---------------
Everything is a function of the arguments.  The references are drawn from
``numpy.random.default_rng([seed, 1])`` (all ``a`` in agent order, then all
``b``), the points of a random geometric graph from
``default_rng([seed, 2])``; both streams are independent of the one the
scenario loader uses for ``z`` and ``c`` (``default_rng(seed)``).
"""

from __future__ import annotations

import dataclasses

import enum
import math
import numbers
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from .errors import InputError

if TYPE_CHECKING:  # SciPy is imported where the random geometric graph needs it (0.3 s)
    from scipy.spatial import cKDTree

__all__ = ["GraphKind", "GeneratorSpec", "RandomGeometricGraph", "generate_scenario", "ring_lattice_edges",
           "random_geometric_edges", "rgg_radius", "MAX_AGENTS", "MAX_EDGES", "PAPER_PARAMETERS"]

Edge = tuple[int, int]

#: Largest ``n_agents`` accepted.  The scenario loader samples every reference
#: on a 2001-point grid (Assumption 2), 16 kB per agent, and the global closed
#: loop is one CasADi expression graph: beyond this neither is sensible.
MAX_AGENTS = 100_000

#: Largest number of edges (``n_agents * degree / 2``) generated, checked before any is built:
#: the state has four entries per edge (c and c_hat, both directions) and 20 000 agents of
#: degree 19 998 (2e8 edges) took 3 GB before failing.
MAX_EDGES = 500_000

#: Section IV of the paper, the same for every agent and edge.
PAPER_PARAMETERS: dict[str, float] = {
    "gamma": 1.0, "mu1": 1.0, "mu2": 0.01, "fbar": 10.0, "delta": 1.0,
    "alpha": 0.01, "beta": 100.0, "sigma": 5.0, "nu": 5.0,
}

#: Amplitude and frequency ranges of the references: the paper's first eight
#: agents span a_i = 1..8 and b_i = 0.1..0.8.
AMPLITUDE_RANGE = (1.0, 8.0)
FREQUENCY_RANGE = (0.1, 0.8)

# Tags of the generator's own random streams (default_rng([seed, tag])).
_REFERENCE_STREAM, _POINT_STREAM = 1, 2
# Components up to this size find their nearest outside point with one
# k-nearest query on the global tree (k = size + 1 always reaches outside);
# larger ones query a tree of the other points instead, so the cost stays
# O(n log n) per large component rather than O(size^2).
_SMALL_COMPONENT = 64


class GraphKind(enum.Enum):
    """Communication graph of a generated scenario."""

    #: agent i linked to its degree/2 nearest neighbours on each side of a ring
    #: (Watts-Strogatz lattice without rewiring): every degree is exactly ``degree``.
    RING_LATTICE = "ring-lattice"
    #: points uniform in the unit square, linked when closer than a radius chosen
    #: for an expected degree ``degree`` away from the boundary, then connected.
    RANDOM_GEOMETRIC = "random-geometric"


def _integer(value: object, field: str, minimum: int, maximum: int | None = None) -> int:
    if not isinstance(value, numbers.Integral) or isinstance(value, (bool, np.bool_)):
        raise InputError(field, f"expected a whole number, got {type(value).__name__} {value!r}",
                         f"give an integer >= {minimum}")
    if value < minimum or (maximum is not None and value > maximum):
        upper = f" and <= {maximum}" if maximum is not None else ""
        raise InputError(field, f"{value} is out of range", f"give an integer >= {minimum}{upper}")
    return int(value)


@dataclass(frozen=True)
class GeneratorSpec:
    """Validated arguments of :func:`generate_scenario`.

    Parameters
    ----------
    n_agents : int
        Number of agents, ``2 <= n_agents <= MAX_AGENTS``.
    graph : GraphKind
    degree : int
        Target average degree, ``1 <= degree < n_agents``; even and ``>= 2``
        for :attr:`GraphKind.RING_LATTICE`.
    seed : int
        ``>= 0``; also the scenario's ``seed`` (its ``z``, ``c`` draws).
    t_final : float
        Horizon in seconds, finite and ``> 0``.
    name : str
        One printable line of at most 100 characters.

    Raises
    ------
    InputError
        Field named after the argument (``n_agents``, ``degree``, ...).
    """

    n_agents: int
    graph: GraphKind
    degree: int
    seed: int
    t_final: float
    name: str

    def __post_init__(self) -> None:
        _integer(self.n_agents, "n_agents", 2, MAX_AGENTS)
        if not isinstance(self.graph, GraphKind):
            choices = ", ".join(g.value for g in GraphKind)
            raise InputError("graph", f"expected a GraphKind, got {self.graph!r}", f"use one of {choices}")
        _integer(self.seed, "seed", 0)
        self._check_degree()
        t = self.t_final
        if not isinstance(t, numbers.Real) or isinstance(t, bool) or not (math.isfinite(t) and t > 0):
            raise InputError("t_final", f"{t!r} is not a finite number > 0", "give a horizon in seconds, e.g. 20.0")
        if not isinstance(self.name, str) or not self.name.strip() or len(self.name) > 100 \
                or not self.name.isprintable():
            raise InputError("name", f"{self.name!r} is not one printable line of 1-100 characters", "shorten it")

    def _check_degree(self) -> None:
        degree = _integer(self.degree, "degree", 1)
        if degree >= self.n_agents:
            raise InputError("degree", f"degree {degree} is not below the number of agents {self.n_agents}",
                             f"use a degree of at most {self.n_agents - 1}")
        if self.graph is GraphKind.RING_LATTICE and (degree % 2 or degree < 2):
            raise InputError("degree", f"a ring lattice needs an even degree >= 2, got {degree}",
                             "use an even degree such as 6, or the random-geometric graph")
        edges = self.n_agents * degree // 2
        if edges > MAX_EDGES:
            raise InputError("degree", f"{self.n_agents} agents of degree {degree} are about {edges} edges, more than "
                             f"the {MAX_EDGES} generated at most",
                             f"use a degree of at most {2 * MAX_EDGES // self.n_agents} for {self.n_agents} agents")


# --------------------------------------------------------------------------
# Graphs (0-based edges (i, j), i < j, sorted)
# --------------------------------------------------------------------------
def ring_lattice_edges(n: int, degree: int) -> list[Edge]:
    """Ring lattice: agent ``i`` linked to ``i +- 1, ..., i +- degree/2`` (mod ``n``).

    Parameters
    ----------
    n : int
    degree : int
        Even, ``2 <= degree < n``.

    Returns
    -------
    list of (int, int)
        ``n * degree / 2`` distinct edges: every agent has degree exactly
        ``degree`` (distinct because ``degree / 2 < n / 2``).
    """
    i = np.arange(n)
    pairs = [np.stack([i, (i + k) % n], axis=1) for k in range(1, degree // 2 + 1)]
    return _sorted_edges(np.concatenate(pairs))


def _sorted_edges(pairs: np.ndarray) -> list[Edge]:
    lo, hi = np.minimum(pairs[:, 0], pairs[:, 1]), np.maximum(pairs[:, 0], pairs[:, 1])
    unique = np.unique(np.stack([lo, hi], axis=1), axis=0)
    return [(int(a), int(b)) for a, b in unique]


def rgg_radius(n: int, degree: float) -> float:
    """Radius giving expected degree ``degree`` to a point away from the boundary.

    A point farther than ``r`` from the square's edges has each of the other
    ``n - 1`` points within ``r`` with probability :math:`\\pi r^2`, so
    :math:`r = \\sqrt{d / (\\pi (n - 1))}`.  Points near the boundary see less
    of the disc, so the average degree comes out slightly lower.
    """
    return math.sqrt(degree / (math.pi * (n - 1)))


@dataclass(frozen=True)
class RandomGeometricGraph:
    """A connected random geometric graph and how it was made connected.

    Attributes
    ----------
    edges : list of (int, int)
        0-based, sorted, the repair links included.
    radius : float
    repair_links : int
        Links added to connect the components of the plain geometric graph.
    components_before : int
        Components of the plain geometric graph.
    """

    edges: list
    radius: float
    repair_links: int
    components_before: int


def random_geometric_edges(n: int, degree: float, seed: int) -> RandomGeometricGraph:
    """Random geometric graph in the unit square, made connected deterministically.

    Parameters
    ----------
    n : int
    degree : float
        Target expected degree (see :func:`rgg_radius`).
    seed : int
        Points come from ``default_rng([seed, 2])``.

    Returns
    -------
    RandomGeometricGraph

    Notes
    -----
    Connection: in rounds, every component but the largest gets the shortest
    link from one of its points to a point of another component (ties broken
    by point order); components are recomputed after each round.  Each round
    at least halves the number of components other than the largest.
    """
    from scipy.spatial import cKDTree
    points = np.random.default_rng([seed, _POINT_STREAM]).uniform(0.0, 1.0, size=(n, 2))
    radius = rgg_radius(n, degree)
    tree = cKDTree(points)
    pairs = tree.query_pairs(radius, output_type="ndarray")
    n_comp, _ = _components(n, pairs)
    repairs = _connect(points, tree, pairs)
    edges = _sorted_edges(np.concatenate([pairs.reshape(-1, 2), repairs]).astype(np.int64))
    return RandomGeometricGraph(edges, radius, len(repairs), n_comp)


def _components(n: int, pairs: np.ndarray) -> tuple[int, np.ndarray]:
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    pairs = pairs.reshape(-1, 2)
    adj = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    return connected_components(adj, directed=False)


def _connect(points: np.ndarray, tree: cKDTree, pairs: np.ndarray) -> np.ndarray:
    """Repair links that make the graph of ``pairs`` connected (see random_geometric_edges)."""
    n = len(points)
    added: list[Edge] = []
    while True:
        current = np.concatenate([pairs.reshape(-1, 2), np.array(added, dtype=np.int64).reshape(-1, 2)])
        n_comp, labels = _components(n, current)
        if n_comp == 1:
            return np.array(added, dtype=np.int64).reshape(-1, 2)
        sizes = np.bincount(labels)
        largest = int(np.argmax(sizes))  # argmax: the first of equal sizes, deterministic
        for comp in range(n_comp):
            if comp != largest:
                added.append(_nearest_outside(points, tree, labels, comp))


def _nearest_outside(points: np.ndarray, tree: cKDTree, labels: np.ndarray, comp: int) -> Edge:
    """Shortest link ``(i, j)`` from component ``comp`` to a point outside it."""
    inside = np.flatnonzero(labels == comp)
    if len(inside) <= _SMALL_COMPONENT:
        # the size+1 nearest neighbours of a point include at least one outside point
        dist, idx = tree.query(points[inside], k=len(inside) + 1)
        outside = labels[idx] != comp
        dist = np.where(outside, dist, np.inf)
        first = np.argmax(outside, axis=1)
        best_d, best_j = dist[np.arange(len(inside)), first], idx[np.arange(len(inside)), first]
    else:
        from scipy.spatial import cKDTree
        others = np.flatnonzero(labels != comp)
        best_d, pos = cKDTree(points[others]).query(points[inside], k=1)
        best_j = others[pos]
    k = int(np.argmin(best_d))
    i, j = int(inside[k]), int(best_j[k])
    return (min(i, j), max(i, j))


# --------------------------------------------------------------------------
# The scenario mapping
# --------------------------------------------------------------------------
def _references(n: int, seed: int) -> tuple[list[str], float, float]:
    """Formulas ``a*sin(b*t)`` (odd agents) / ``a*cos(b*t)`` (even), and eps1, eps2."""
    rng = np.random.default_rng([seed, _REFERENCE_STREAM])
    a = rng.uniform(*AMPLITUDE_RANGE, size=n)
    b = rng.uniform(*FREQUENCY_RANGE, size=n)
    # agent numbers start at 1, so index 0 (agent 1) is odd: sin
    formulas = [f"{float(a[k])!r}*{'sin' if k % 2 == 0 else 'cos'}({float(b[k])!r}*t)" for k in range(n)]
    return formulas, float(a.max()), float((a * b).max())


def _graph(spec: GeneratorSpec) -> tuple[list[Edge], list[str]]:
    """Edges of the requested graph and the notes that describe it."""
    n, d = spec.n_agents, spec.degree
    if spec.graph is GraphKind.RING_LATTICE:
        edges = ring_lattice_edges(n, d)
        return edges, [f"Ring lattice: agent i is linked to agents i+-1, ..., i+-{d // 2} (mod {n}); "
                       f"every agent has degree {d}."]
    rgg = random_geometric_edges(n, d, spec.seed)
    avg = 2 * len(rgg.edges) / n
    return rgg.edges, [
        f"Random geometric graph: {n} points uniform in the unit square from numpy default_rng([seed, 2]), "
        f"linked when closer than r = sqrt({d}/(pi*(n-1))) = {rgg.radius!r} (expected degree {d} away from the "
        f"boundary; boundary effects lower the average).",
        f"The geometric graph had {rgg.components_before} component(s); it was made connected deterministically "
        f"by adding {rgg.repair_links} link(s): in rounds, every component but the largest gets the shortest link "
        f"to a point of another component. Average degree {avg:.4f}.",
    ]


def generate_scenario(n_agents: int, *, graph: GraphKind = GraphKind.RING_LATTICE, degree: int = 6,
                      seed: int = 0, t_final: float = 20.0, name: str | None = None) -> dict[str, Any]:
    """A paper-like scenario with ``n_agents`` agents on a generated graph.

    Parameters
    ----------
    n_agents : int
        ``2 <= n_agents <= MAX_AGENTS``.
    graph : GraphKind, optional
        :attr:`GraphKind.RING_LATTICE` (default) or :attr:`GraphKind.RANDOM_GEOMETRIC`.
    degree : int, optional
        Average degree (exact for the ring lattice, which needs it even), ``< n_agents``.
    seed : int, optional
        Seed of every random choice (references, points, ``z(0)``, ``c(0)``).
    t_final : float, optional
        Horizon in seconds (default 20, as the paper).
    name : str, optional
        Default ``"<graph>-n<N>-d<degree>-s<seed>"``.

    Returns
    -------
    dict
        A scenario in the file schema (1-based agents); pass it to
        :func:`~etdac.model.scenario.scenario_from_dict`.  Its ``notes`` say
        how it was generated and what is not the paper's.

    Raises
    ------
    InputError
        A bad argument; the field is the argument's name.

    Examples
    --------
    >>> from etdac.model.scenario import scenario_from_dict
    >>> sc = scenario_from_dict(generate_scenario(10))
    >>> sc.n_agents, len(sc.edges)
    (10, 30)
    """
    graph_label = graph.value if isinstance(graph, GraphKind) else str(graph)
    spec = GeneratorSpec(n_agents, graph, degree, seed, t_final, name if name is not None else "generated")
    edges, graph_notes = _graph(spec)
    if name is None:  # the name states the degree the graph has, not the one asked for (geometric graphs differ)
        spec = dataclasses.replace(spec, name=f"{graph_label}-n{n_agents}-d{_degree_label(n_agents, edges)}-s{seed}")
    formulas, eps1, eps2 = _references(spec.n_agents, spec.seed)
    return {
        "name": spec.name,
        "agents": spec.n_agents,
        "t_final": float(spec.t_final),
        "seed": spec.seed,
        "notes": _notes(spec) + graph_notes,
        "parameters": dict(PAPER_PARAMETERS),
        "references": {"r": formulas},
        "initial": {"z": {"uniform": [-5.0, 5.0]}, "c": {"uniform": [60.0, 80.0]}, "c_hat": 50.0},
        "bounds": {"eps1": eps1, "eps2": eps2},
        "topology": [{"from": 0.0, "edges": [[i + 1, j + 1] for i, j in edges]}],
    }


def _degree_label(n_agents: int, edges) -> str:
    """The realised average degree ``2|E|/n`` for a name: ``6``, or ``5.2`` when not whole."""
    avg = 2 * len(edges) / n_agents
    return f"{avg:.0f}" if abs(avg - round(avg)) < 0.05 else f"{avg:.1f}"


def _notes(spec: GeneratorSpec) -> list[str]:
    return [
        f"Generated by etdac.model.generate.generate_scenario(n_agents={spec.n_agents}, "
        f"graph={spec.graph.value!r}, degree={spec.degree}, seed={spec.seed}, t_final={float(spec.t_final)!r}); "
        "not a scenario of the paper.",
        "Parameters as in the paper's Section IV for every agent and edge.",
        "r_i = a_i*sin(b_i*t) for odd i and a_i*cos(b_i*t) for even i, a_i uniform in [1, 8] and b_i uniform in "
        "[0.1, 0.8] from numpy default_rng([seed, 1]) (the paper's agents 1..8 have a_i = i, b_i = 0.1*i).",
        "z_i(0) uniform in [-5, 5] (ours, as in the paper scenario file), c_ij(0) uniform in [60, 80] and "
        "c_hat_ij(0) = 50 (Section IV-A); eps1 = max a_i, eps2 = max a_i*b_i (Assumption 2).",
    ]
