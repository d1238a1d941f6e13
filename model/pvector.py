"""The numeric parameters of the closed loop as one vector ``p``.

Every CasADi Function of the closed loop takes ``p`` as an input (as do-mpc's
``rhs_fun(x, u, z, tvp, p)`` and diffrax's ``args`` do), so the expressions,
and the C generated from them, depend on the scenario's *structure* only:
the agents, the phases' edges, the shapes of the reference formulas.  Changing
a value (a gain, a reference's amplitude, a random draw of the seed) changes
``p``, not the code, and never calls the C compiler.

Layout of ``p`` (``n`` agents, ``m`` undirected edges of ``Scenario.edges``)::

    gamma, mu1, mu2                      eqs. (2), (3)
    fbar[n], delta[n], alpha[n], beta[n] eqs. (5), (6)
    sigma[m], nu[m]                      eqs. (8), (9)
    the literals of r_1(t), ..., r_n(t)  in the order Expression.constants lists them
    a generic mechanism's parameters     in its declared order, 1 or n entries each (model/mechanism.py)
    a[n_phases * m]                      eqs. (3), (6), (8): a_ij of each phase, phase by phase,
                                         only when the scenario declares a superset (then the
                                         m edges are the superset's; docs/graph-as-data.md)
"""

from __future__ import annotations

import functools
import hashlib
import json
from dataclasses import dataclass

import numpy as np

from .schema import edge_label

_SCALARS = ("gamma", "mu1", "mu2")
_AGENT = ("fbar", "delta", "alpha", "beta")
_EDGE = ("sigma", "nu")


@dataclass(frozen=True)
class ParameterLayout:
    """Where each parameter lives in ``p``.

    Parameters
    ----------
    n_agents, n_edges : int
    ref_constants : tuple of int
        Number of literals of each agent's reference formula.
    weight_phases : int
        Phases whose edge weights ``a_ij`` are entries of ``p`` (all of them
        with a superset, else 0: the weights are then built into the expressions).
    """

    n_agents: int
    n_edges: int
    ref_constants: tuple
    weight_phases: int = 0
    mechanism: tuple = ()   # (name, size) of each mechanism parameter

    @classmethod
    def of(cls, scenario) -> "ParameterLayout":
        weights = len(scenario.phases) if scenario.superset is not None else 0
        mech = tuple((k, len(v)) for k, v in scenario.mechanism_values)
        return cls(scenario.n_agents, len(scenario.edges), tuple(len(r.constants) for r in scenario.references),
                   weights, mech)

    @functools.cached_property
    def _slices(self) -> dict:
        out, at = {}, 0
        for key in _SCALARS:
            out[key], at = slice(at, at + 1), at + 1
        for key, size in [(k, self.n_agents) for k in _AGENT] + [(k, self.n_edges) for k in _EDGE]:
            out[key], at = slice(at, at + size), at + size
        for i, size in enumerate(self.ref_constants):
            out[i], at = slice(at, at + size), at + size
        for key, size in self.mechanism:
            out[("mechanism", key)], at = slice(at, at + size), at + size
        out["a"], at = slice(at, at + self.weight_phases * self.n_edges), at + self.weight_phases * self.n_edges
        out["size"] = at
        return out

    @property
    def size(self) -> int:
        return self._slices["size"]

    def slice(self, key: str) -> slice:
        """Entries of ``key`` (``"gamma"``, ..., ``"nu"``, ``"a"``)."""
        return self._slices[key]

    def weights(self, k: int) -> slice:
        """Entries holding ``a_ij`` of phase ``k`` (0-based), one per edge (needs ``weight_phases > k``)."""
        if not 0 <= k < self.weight_phases:
            raise IndexError(f"phase {k} has no weights in p ({self.weight_phases} weighted phases)")
        start = self._slices["a"].start + k * self.n_edges
        return slice(start, start + self.n_edges)

    def mechanism_parameter(self, name: str) -> slice:
        """Entries holding the mechanism parameter ``name`` (1 or ``n_agents`` of them)."""
        return self._slices[("mechanism", name)]

    def reference(self, i: int) -> slice:
        """Entries holding the literals of agent ``i``'s reference (0-based)."""
        return self._slices[i]

    def names(self, edges) -> tuple:
        """A label per entry: ``gamma``, ``fbar[3]``, ``sigma[2-7]``, ``r[1].c[2]`` (agents from 1)."""
        out = list(_SCALARS)
        for key in _AGENT:
            out += [f"{key}[{i + 1}]" for i in range(self.n_agents)]
        for key in _EDGE:
            out += [f"{key}[{edge_label(e)}]" for e in edges]
        for i, size in enumerate(self.ref_constants):
            out += [f"r[{i + 1}].c[{k + 1}]" for k in range(size)]
        for key, size in self.mechanism:
            out += [key] if size == 1 and self.n_agents > 1 else [f"{key}[{i + 1}]" for i in range(size)]
        for k in range(self.weight_phases):
            out += [f"a[{k + 1}][{edge_label(e)}]" for e in edges]
        return tuple(out)

    def values(self, scenario) -> np.ndarray:
        """``p`` of ``scenario`` (which must have this layout)."""
        if ParameterLayout.of(scenario) != self:
            raise ValueError("the scenario's structure does not match this parameter layout")
        par = scenario.parameters
        parts = [[par.gamma, par.mu1, par.mu2]] + [getattr(par, k) for k in _AGENT + _EDGE]
        parts += [r.constants for r in scenario.references]
        parts += [v for _, v in scenario.mechanism_values]
        if self.weight_phases:
            # a_ij per phase and undirected edge: the even (i, j) columns of the per-pair adjacency
            parts.append(scenario.layout.adjacency[:, 0::2].reshape(-1))
        return np.array([v for part in parts for v in part], dtype=float)

    def symbols(self):
        """A column of ``size`` CasADi symbols named ``p`` (CasADi imported here: the layout needs none)."""
        import casadi as ca
        return ca.SX.sym("p", self.size)


def structure_key(scenario) -> str:
    """Hex SHA-256 of what the closed loop's expressions depend on, and nothing else.

    The agents, the undirected edges, each phase's edges, each reference's
    shape (:attr:`Expression.shape`) and, for any mechanism but the paper's,
    the mechanism (:attr:`~.mechanism.Mechanism.digest`).  Two scenarios with equal keys have the
    same CasADi expressions in ``(t, x, m, p)``, hence the same generated C.
    Values -- gains, literals, initial states, phase start times, ``t_final``,
    the seed -- are not in it.  With a declared superset the phases' edges are
    values too (``a_ij`` in ``p``): the key holds the superset and the number
    of phases instead, so every graph inside the superset shares one build.
    """
    if scenario.superset is not None:
        data = {"agents": scenario.n_agents, "superset": [list(e) for e in scenario.superset],
                "n_phases": len(scenario.phases), "references": [r.shape for r in scenario.references]}
    else:
        data = {"agents": scenario.n_agents, "edges": [list(e) for e in scenario.edges],
                "phases": [[list(e) for e in ph.edges] for ph in scenario.phases],
                "references": [r.shape for r in scenario.references]}
    if not scenario.mechanism.is_paper:
        # the paper's law keeps the key it always had (compiled libraries stay valid)
        data["mechanism"] = scenario.mechanism.digest
        data["mechanism_sizes"] = [[k, len(v)] for k, v in scenario.mechanism_values]
    return hashlib.sha256(json.dumps(data, sort_keys=True, separators=(",", ":")).encode()).hexdigest()
