"""Named slices of the closed loop's state vector.

The state is ``x = (z, c, c_hat, f, x_hat)``.  Gains are stored per *directed*
pair, ``c_ij`` and ``c_ji`` separately, as each agent integrates its own copy in
a distributed implementation; their equality is then a property the
simulation must show (Section III-C), not one built into the storage.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class StateLayout:
    """Where each quantity lives in the state vector.

    Parameters
    ----------
    n_agents : int
    edges : tuple of (int, int)
        Undirected edges (0-based, ``i < j``) that exist in any topology phase.

    Notes
    -----
    Directed pair ``2 e`` is ``(i, j)`` and ``2 e + 1`` is ``(j, i)`` for the
    ``e``-th undirected edge ``(i, j)``.
    """

    n_agents: int
    edges: tuple

    def __post_init__(self) -> None:
        if self.n_agents < 1:
            raise ValueError("a layout needs at least one agent")

    @property
    def n_edges(self) -> int:
        return len(self.edges)

    @property
    def pairs(self) -> tuple:
        """Directed pairs in storage order."""
        out = []
        for i, j in self.edges:
            out += [(i, j), (j, i)]
        return tuple(out)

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
