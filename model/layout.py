"""The closed loop's state vector and the network data derived from the scenario.

The state is ``x = (z, c, c_hat, f, x_hat)``.  Gains are stored per *directed*
pair, ``c_ij`` and ``c_ji`` separately, as each agent integrates its own copy in
a distributed implementation; their equality is then a property the
simulation must show (Section III-C), not one built into the storage.

:class:`StateLayout` is the one owner of everything derived from the topology:
the directed pairs, ``a_ij`` per phase and pair, per-pair copies of per-edge
parameters, the connected components of each phase and the phase active at a
time.  The closed loop, the integrators, verification and reports ask it
instead of recomputing these.
"""

from __future__ import annotations

import bisect
import functools
from dataclasses import dataclass

import numpy as np

from .graph import components as _components


def phase_index(starts, t: float) -> int:
    """Index of the piece active at ``t`` of a right-continuous piecewise function.

    ``starts`` are the pieces' start times, strictly increasing; times before
    the first start give piece 0.  The one implementation of this rule in
    Python (the C loops receive the starts and apply the same rule).
    """
    return max(bisect.bisect_right(starts, float(t)) - 1, 0)


@dataclass(frozen=True)
class StateLayout:
    """Where each quantity lives in the state vector.

    Parameters
    ----------
    n_agents : int
    edges : tuple of (int, int)
        Undirected edges (0-based, ``i < j``) that exist in any topology phase.
    phase_starts : tuple of float
        Start times of the topology phases (strictly increasing).
    phase_edges : tuple of tuple of (int, int), optional
        The edges of each phase (a subset of ``edges``); default: every edge
        in the single phase.
    weighted : bool, optional
        True when ``edges`` is a declared superset whose weights ``a_ij`` are
        inputs of the compiled model (:mod:`.pvector`); :attr:`adjacency`
        still holds the values of this layout's phases (the active edges).

    Notes
    -----
    Directed pair ``2 e`` is ``(i, j)`` and ``2 e + 1`` is ``(j, i)`` for the
    ``e``-th undirected edge ``(i, j)``.
    """

    n_agents: int
    edges: tuple
    phase_starts: tuple = (0.0,)
    phase_edges: tuple | None = None
    weighted: bool = False

    def __post_init__(self) -> None:
        if self.n_agents < 1:
            raise ValueError("a layout needs at least one agent")
        if self.phase_edges is None:
            object.__setattr__(self, "phase_edges", (tuple(self.edges),) * len(self.phase_starts))
        if len(self.phase_edges) != len(self.phase_starts):
            raise ValueError("one edge list is needed per phase start")
        known = set(self.edges)
        if any(e not in known for ph in self.phase_edges for e in ph):
            raise ValueError("every edge of a phase must be one of the layout's edges")

    @property
    def n_edges(self) -> int:
        return len(self.edges)

    @property
    def n_phases(self) -> int:
        return len(self.phase_starts)

    @functools.cached_property
    def pairs(self) -> tuple:
        """Directed pairs in storage order."""
        out = []
        for i, j in self.edges:
            out += [(i, j), (j, i)]
        return tuple(out)

    @functools.cached_property
    def pair_array(self) -> np.ndarray:
        """``pairs`` as an integer array of shape ``(2 n_edges, 2)``: owner ``i``, neighbour ``j``."""
        out = np.array(self.pairs, dtype=np.int64).reshape(-1, 2)
        out.flags.writeable = False
        return out

    @functools.cached_property
    def adjacency(self) -> np.ndarray:
        """:math:`a_{ij}` per phase and directed pair, shape ``(n_phases, 2 n_edges)`` (eqs. (3), (6), (8))."""
        index = {e: k for k, e in enumerate(self.edges)}
        a = np.zeros((self.n_phases, 2 * self.n_edges))
        for k, edges in enumerate(self.phase_edges):
            for e in edges:
                a[k, 2 * index[e]] = a[k, 2 * index[e] + 1] = 1.0
        a.flags.writeable = False
        return a

    def per_pair(self, per_edge) -> np.ndarray:
        """A per-edge quantity (``sigma``, ``nu``, ``c0``) on both directed pairs of each edge."""
        return np.repeat(np.asarray(per_edge, dtype=float), 2)

    def components(self, k: int) -> tuple:
        """Connected components of phase ``k`` (0-based agents, sorted, by smallest agent)."""
        return self._components[k]

    def component_pairs(self, k: int, component) -> tuple:
        """Directed pairs (indices into :attr:`pairs`) of phase ``k`` inside ``component``.

        Those whose gains enter ``V_3`` (eq. 13c) and the proof's sums on the
        component: every stored pair with both ends in it, or, when the edges
        are a superset (``weighted``), only the pairs active in phase ``k``,
        so that a superset run is judged on its own graph.
        """
        members = set(component)
        a = self.adjacency[k]
        return tuple(q for q, (i, j) in enumerate(self.pairs)
                     if i in members and j in members and (not self.weighted or a[q]))

    @functools.cached_property
    def _components(self) -> tuple:
        return tuple(_components(self.n_agents, edges) for edges in self.phase_edges)

    def phase_at(self, t: float) -> int:
        """Index of the topology phase active at ``t`` (phases are right-continuous)."""
        return phase_index(self.phase_starts, t)

    @property
    def z(self) -> slice:
        return slice(0, self.n_agents)

    @property
    def c(self) -> slice:
        return slice(self.n_agents, self.n_agents + 2 * self.n_edges)

    @property
    def c_hat(self) -> slice:
        s = self.c.stop
        return slice(s, s + 2 * self.n_edges)

    @property
    def f(self) -> slice:
        s = self.c_hat.stop
        return slice(s, s + self.n_agents)

    @property
    def x_hat(self) -> slice:
        s = self.f.stop
        return slice(s, s + self.n_agents)

    @property
    def size(self) -> int:
        return self.x_hat.stop

    def names(self) -> tuple:
        """State labels with agents numbered from 1, as in the paper."""
        n = self.n_agents
        pair = [f"{i + 1},{j + 1}" for i, j in self.pairs]
        return tuple([f"z[{i + 1}]" for i in range(n)] + [f"c[{p}]" for p in pair]
                     + [f"c_hat[{p}]" for p in pair] + [f"f[{i + 1}]" for i in range(n)]
                     + [f"x_hat[{i + 1}]" for i in range(n)])

    def pack(self, z, c_und, c_hat_und, f, x_hat) -> np.ndarray:
        """State from per-agent values and per-*undirected*-edge gains (copied to both directions)."""
        x = np.empty(self.size)
        x[self.z] = z
        x[self.c] = np.repeat(np.asarray(c_und, dtype=float), 2)
        x[self.c_hat] = np.repeat(np.asarray(c_hat_und, dtype=float), 2)
        x[self.f] = f
        x[self.x_hat] = x_hat
        return x

    def unpack(self, x: np.ndarray) -> dict:
        """Views of ``x`` (last axis is the state) by name."""
        return {k: x[..., getattr(self, k)] for k in ("z", "c", "c_hat", "f", "x_hat")}
