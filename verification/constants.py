"""Constants of the proof of Theorem 1, per connected component of each phase.

The paper's proof assumes a connected graph (Assumption 1).  After a link
failure each connected component is its own system with its own average
``r_bar``, Lyapunov function ``V`` and constants; this module computes them
component by component.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..model.graph import algebraic_connectivity, component_edges, laplacian

#: Grid points over [0, t_final] when eps1/eps2 have to be estimated.
ESTIMATE_GRID = 20001

CONNECTIVITY_NOTE = (
    "The paper's proof assumes a connected graph (Assumption 1). In a disconnected phase each "
    "connected component is treated as its own system, with its own average, V and constants "
    "(n_k, lambda2, eps_bar, theta1, theta2, mu_bar1 of that component).")


class BoundSource(enum.Enum):
    """Where eps1 / eps2 come from."""

    SCENARIO = "scenario"     # [bounds] of the scenario file (Assumption 2 as stated by the user)
    ESTIMATED = "estimated"   # sup on a dense grid over [0, t_final]: a lower estimate of the true sup


@dataclass(frozen=True)
class ComponentConstants:
    """Constants of one connected component of one topology phase.

    Parameters
    ----------
    phase : int
        0-based topology phase.
    agents : tuple of int
        0-based agents of the component.
    lambda2 : float
        Second-smallest eigenvalue of the component's Laplacian (0 for a single agent).
    eps1, eps2 : float
        Bounds on ``|r_i|`` and ``|dr_i/dt|`` over the component's agents.
    eps1_source, eps2_source : BoundSource
    eps_bar, theta1, theta2, mu_bar1 : float
        ``eps_bar = sqrt(n_k)/lambda2 (gamma eps1 + eps2)``, the ``theta`` used in V, ``mu_bar1 = eps_bar n_k^2 mu1``.
    theta_admissible : bool
        ``theta1 >= 1 + 2 eps_bar`` and ``theta2 >= 2 + 6 eps_bar`` (the proof's requirement).
    applicable : bool
        False for a single-agent component (lambda2 = 0), see ``note``.
    note : str

    Notes
    -----
    Definitions below eq. (13c) and in eq. (25) of the paper.
    """

    phase: int
    agents: tuple
    lambda2: float
    eps1: float
    eps2: float
    eps1_source: BoundSource
    eps2_source: BoundSource
    eps_bar: float
    theta1: float
    theta2: float
    mu_bar1: float
    theta_admissible: bool
    applicable: bool
    note: str = ""

    def __post_init__(self) -> None:
        if not self.agents:
            raise ValueError("a component needs at least one agent")
        for name in ("lambda2", "eps1", "eps2", "eps_bar", "theta1", "theta2", "mu_bar1"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"component constant {name} must be finite and >= 0, got {v!r}")
        if self.applicable != (len(self.agents) > 1):
            raise ValueError("exactly the components of more than one agent are applicable")

    @property
    def n(self) -> int:
        return len(self.agents)

    def to_dict(self) -> dict:
        return {"phase": self.phase + 1, "agents": [a + 1 for a in self.agents], "n_k": self.n,
                "lambda2": self.lambda2, "eps1": self.eps1, "eps1_source": self.eps1_source.value,
                "eps2": self.eps2, "eps2_source": self.eps2_source.value, "eps_bar": self.eps_bar,
                "theta1": self.theta1, "theta2": self.theta2, "theta_min": [1 + 2 * self.eps_bar, 2 + 6 * self.eps_bar],
                "theta_admissible": self.theta_admissible, "mu_bar1": self.mu_bar1,
                "applicable": self.applicable, "note": self.note}

    @classmethod
    def from_dict(cls, d) -> "ComponentConstants":
        """Inverse of :meth:`to_dict` (1-based phase and agents in JSON); ``ValueError`` when malformed."""
        if not isinstance(d, dict):
            raise ValueError("a component's constants must be an object")
        try:
            agents = tuple(int(a) - 1 for a in d["agents"])
            return cls(int(d["phase"]) - 1, agents, float(d["lambda2"]), float(d["eps1"]), float(d["eps2"]),
                       BoundSource(d["eps1_source"]), BoundSource(d["eps2_source"]), float(d["eps_bar"]),
                       float(d["theta1"]), float(d["theta2"]), float(d["mu_bar1"]), bool(d["theta_admissible"]),
                       bool(d["applicable"]), str(d.get("note", "")))
        except (KeyError, TypeError) as err:
            raise ValueError(f"component constants: missing or malformed field {err}") from None


def component_laplacian(agents: tuple, edges) -> np.ndarray:
    """Laplacian of the subgraph on ``agents`` (in their order) with the given undirected edges."""
    index = {a: k for k, a in enumerate(agents)}
    local = [(index[i], index[j]) for i, j in component_edges(agents, edges)]
    return laplacian(len(agents), local)


def reference_sups(scenario) -> tuple[np.ndarray, np.ndarray]:
    """Per agent ``sup |r_i|`` and ``sup |dr_i/dt|`` on a dense grid over ``[0, t_final]``.

    ``dr/dt`` comes from CasADi differentiation of the same expressions the
    closed loop uses, never from finite differences.
    """
    t = ca.SX.sym("t")
    r = ca.vertcat(*[ref.to_casadi(t) for ref in scenario.references])
    grid = np.linspace(0.0, float(scenario.t_final), ESTIMATE_GRID)
    fn = ca.Function("r_rdot", [t], [r, ca.jacobian(r, t)]).map(grid.size)
    values, rates = fn(grid[None, :])
    return np.abs(np.asarray(values)).max(axis=1), np.abs(np.asarray(rates)).max(axis=1)


def _check_theta(name: str, value: float | None) -> None:
    if value is not None and not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be a finite number > 0, got {value!r}")


def proof_constants(scenario, components: tuple, *, theta1: float | None = None,
                    theta2: float | None = None) -> tuple:
    """Constants of every component of every phase.

    Parameters
    ----------
    scenario : Scenario
    components : tuple
        Per phase, the components (0-based agents), as ``ClosedLoop.components``.
    theta1, theta2 : float, optional
        Override the smallest admissible values ``1 + 2 eps_bar``, ``2 + 6 eps_bar``
        (applied to every component; an inadmissible value is recorded, not refused,
        so that the proof's steps can be seen to fail).

    Returns
    -------
    tuple of tuple of ComponentConstants
        Indexed ``[phase][component]``.

    Notes
    -----
    ``eps_bar = sqrt(n_k)/lambda2 (gamma eps1 + eps2)`` (below eq. 13c),
    ``mu_bar1 = eps_bar n_k^2 mu1`` (below eq. 25).  A single agent has
    ``lambda2 = 0`` and no ``eps_bar`` in the paper's sense; since ``M = 0``
    for one agent, the term of eq. (20) vanishes and ``eps_bar = 0`` is used.
    """
    _check_theta("theta1", theta1)
    _check_theta("theta2", theta2)
    sup_r, sup_rdot = reference_sups(scenario) if _needs_estimate(scenario) else (None, None)
    out = []
    for k, comps in enumerate(components):
        edges = scenario.phases[k].edges
        out.append(tuple(_one(scenario, k, comp, edges, sup_r, sup_rdot, theta1, theta2) for comp in comps))
    return tuple(out)


def _needs_estimate(scenario) -> bool:
    return scenario.bounds.eps1 is None or scenario.bounds.eps2 is None


def _eps(given: float | None, sups: np.ndarray | None, comp: tuple) -> tuple[float, BoundSource]:
    if given is not None:
        return float(given), BoundSource.SCENARIO
    return float(np.max(sups[list(comp)])), BoundSource.ESTIMATED


def _one(scenario, phase: int, comp: tuple, edges, sup_r, sup_rdot, theta1, theta2) -> ComponentConstants:
    par = scenario.parameters
    eps1, src1 = _eps(scenario.bounds.eps1, sup_r, comp)
    eps2, src2 = _eps(scenario.bounds.eps2, sup_rdot, comp)
    n = len(comp)
    if n == 1:
        lam2, eps_bar = 0.0, 0.0
        note = ("single agent: lambda2 = 0, so Lemma 1 and eps_bar = sqrt(n)/lambda2 (gamma eps1 + eps2) "
                "do not apply; M = 0 for one agent, the term of eq. (20) vanishes and eps_bar = 0 is used "
                "(the bound is vacuous: u_i = 0 and x_tilde_i = z_i)")
    else:
        index = {a: i for i, a in enumerate(comp)}
        local = [(index[i], index[j]) for i, j in component_edges(comp, edges)]
        lam2 = algebraic_connectivity(n, local)
        eps_bar = math.sqrt(n) / lam2 * (par.gamma * eps1 + eps2)
        note = ""
    if src1 is BoundSource.ESTIMATED or src2 is BoundSource.ESTIMATED:
        note = (note + "; " if note else "") + "eps estimated on a grid of [0, t_final] (a lower estimate of the sup)"
    th1 = 1 + 2 * eps_bar if theta1 is None else float(theta1)
    th2 = 2 + 6 * eps_bar if theta2 is None else float(theta2)
    admissible = th1 >= 1 + 2 * eps_bar and th2 >= 2 + 6 * eps_bar
    return ComponentConstants(phase, tuple(comp), lam2, eps1, eps2, src1, src2, eps_bar, th1, th2,
                              eps_bar * n ** 2 * par.mu1, admissible, n > 1, note)
