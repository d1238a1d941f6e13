"""The paper's assumptions on a scenario, each written once.

Every rule on a number (``gamma > 0``, ``0 < alpha_i <= 1``, ``c_ij(0) >=
c_hat_ij(0) >= 1``, ...) is one entry of :data:`RULES`, with the equation it
comes from and how to fix a value that breaks it.  The dataclasses of
:mod:`.scenario` apply them when they are built (the one place a value is
checked); the parser only translates the field named in an error into the
file's own spelling.  Assumption 2 (bounded references and derivatives) is
:func:`check_references`, run once when a file is read: sampled against the
bounds eps1/eps2, and proven by interval arithmetic (:mod:`.intervals`) so
that a pole between two samples is found too.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import casadi as ca
import numpy as np

from .errors import ScenarioError
from .expressions import Expression
from .intervals import first_unbounded
from .schema import describe, edge_label, number

__all__ = ["RULES", "SYMMETRY", "apply_rule", "check_values", "check_initial_gains", "check_references"]

# grid on which references are sampled for Assumption 2 (finite, within eps1/eps2)
_GRID_POINTS = 2001
_GRID_BUDGET = 2_000_000
_BOUND_RTOL = 1e-9


@dataclass(frozen=True)
class Rule:
    """One assumption of the paper on one quantity."""

    holds: Callable[[float], bool]
    condition: str
    source: str
    fix: str




RULES: Mapping[str, Rule] = {
    "gamma": Rule(lambda v: v > 0, "gamma > 0", "eq. (2)", "use a positive gamma, e.g. 1.0"),
    "mu1": Rule(lambda v: v > 0, "mu1 > 0", "eq. (3)", "use a positive mu1, e.g. 1.0"),
    "mu2": Rule(lambda v: v > 0, "mu2 > 0", "eq. (3)", "use a positive mu2, e.g. 0.01"),
    "fbar": Rule(lambda v: v > 0, "fbar_i > 0", "eq. (5)", "use a positive fbar, e.g. 10.0"),
    "delta": Rule(lambda v: v > 0, "delta_i > 0", "eq. (5)", "use a positive delta, e.g. 1.0"),
    "alpha": Rule(lambda v: 0 < v <= 1, "0 < alpha_i <= 1", "eq. (6)", "choose alpha in (0, 1], e.g. 0.01"),
    "beta": Rule(lambda v: v >= 1, "beta_i >= 1", "eq. (6)", "choose beta >= 1, e.g. 100.0"),
    "sigma": Rule(lambda v: v > 0, "sigma_ij > 0", "eq. (8)", "use a positive sigma, e.g. 5.0"),
    "nu": Rule(lambda v: v > 0, "nu_ij > 0", "eq. (9)", "use a positive nu, e.g. 5.0"),
    "c": Rule(lambda v: v >= 1, "c_ij(0) >= 1", "Section III-C", "use initial gains c >= 1"),
    "c_hat": Rule(lambda v: v >= 1, "c_hat_ij(0) >= 1", "Section III-C", "use initial compensations c_hat >= 1"),
    "eps1": Rule(lambda v: v > 0, "eps1 > 0", "Assumption 2", "use a positive bound or drop it"),
    "eps2": Rule(lambda v: v > 0, "eps2 > 0", "Assumption 2", "use a positive bound or drop it"),
}

SYMMETRY: Mapping[str, str] = {
    "sigma": "sigma_ij = sigma_ji (eq. (8))",
    "nu": "nu_ij = nu_ji (eq. (9))",
    "c": "c_ij(0) = c_ji(0) (Section III-C)",
    "c_hat": "c_hat_ij(0) = c_hat_ji(0) (Section III-C)",
}


def apply_rule(key: str, value: float, field: str) -> None:
    rule = RULES[key]
    if not rule.holds(value):
        problem = f"{key} = {value:g} breaks the paper's assumption {rule.condition} ({rule.source})"
        raise ScenarioError(field, problem, rule.fix)


def check_values(key: str, values: object, field: str, size: int | None) -> None:
    """Rule ``key`` on every entry of a tuple of numbers (``field[k]``, from 1)."""
    if not isinstance(values, tuple):
        raise ScenarioError(field, f"expected a tuple of numbers, got {describe(values)}")
    if size is not None and len(values) != size:
        raise ScenarioError(field, f"has {len(values)} entries, expected {size}")
    for k, value in enumerate(values, 1):
        apply_rule(key, number(value, f"{field}[{k}]"), f"{field}[{k}]")


def check_initial_gains(edges: Sequence, c0: Sequence[float], c_hat0: Sequence[float]) -> None:
    """``c_ij(0) >= c_hat_ij(0) >= 1`` on every edge (Section III-C); fields ``initial.c["i-j"]``."""
    for edge, c, c_hat in zip(edges, c0, c_hat0):
        label = f'"{edge_label(edge)}"'  # the JSON form of "i-j" (json.dumps per edge costs 0.1 s at 10^4 agents)
        apply_rule("c_hat", c_hat, f"initial.c_hat[{label}]")
        if c < c_hat:
            raise ScenarioError(
                f"initial.c[{label}]",
                f"c(0) = {c:g} is below c_hat(0) = {c_hat:g} on edge {edge_label(edge)}; "
                "the paper needs c_ij(0) >= c_hat_ij(0) (Section III-C)",
                "raise c or lower c_hat on this edge",
            )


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


def check_references(references: Sequence[Expression], t_final: float, bounds) -> None:
    grid, values, rates = _sample_references(references, t_final)
    _check_sampled(values, grid, lambda i: f"r_{i}", bounds.eps1, "eps1")
    _check_sampled(rates, grid, lambda i: f"dr_{i}/dt", bounds.eps2, "eps2")
    found = first_unbounded(references, t_final)
    if found is not None:
        i, lo, hi = found
        raise ScenarioError(
            f"references.r[{i + 1}]",
            f"r_{i + 1} = {references[i].source} or its derivative is unbounded near t = {0.5 * (lo + hi):.10g} s "
            f"(interval arithmetic finds no finite bound on a cell of {hi - lo:.2g} s there); Assumption 2 needs "
            "r_i and dr_i/dt bounded on [0, t_final]",
            "remove the singularity from [0, t_final]")
