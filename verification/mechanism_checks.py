"""The checks of a run whose mechanism is not the paper's law (``Mechanism.not_applicable``).

Theorems 1 and 2 and the proof's steps are statements about the paper's V
(eqs. 12-13) and its dynamic trigger (eqs. 5-7); for any other mechanism they
are reported as *not applicable*, with the reason, and the paper's check
kernel is never built.  What is checked instead, pointwise at the same
points (the Gauss-Lobatto nodes of every step, both sides of every jump, or
the grid samples of an event-log run), is ``thm1.invariants`` reduced to what
holds for every mechanism with the paper's input and estimator:

* ``c_ij = c_ji``, ``c_hat_ij = c_hat_ji`` (eqs. 8-9 are symmetric, the gains
  are stored per directed pair);
* with adaptive gains ``c_ij >= c_hat_ij >= 1`` (eq. 9 with ``c_hat(0) >= 1``),
  with fixed gains ``c_ij = c_ij(0)``, ``c_hat_ij = c_hat_ij(0)``;
* ``sum_i u_i = 0`` on each component during flows (eq. 3 is antisymmetric);
* each of the mechanism's declared invariants ``expression_i >= 0``, its
  names bound exactly as the closed loop binds them
  (:meth:`~etdac.model.closed_loop.ClosedLoop.mechanism_names`), allowed
  ``|d expression_i/dt| x max(root_tol, bracket)`` below 0 for the event
  location (the rule of the paper's ``f_i >= 0``).

``dc_hat_ij/dt >= 0`` (adaptive gains) feeds ``thm1.gain_convergence`` as for
the paper's law.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from .invariants import gain_links, monotone_links
from .links import LinkSpec, kernel_function
from .result import CheckResult, Link, LinkKind, Status

#: How the event-location allowance of a declared invariant is computed (reported with the result).
DECLARED_ATOL_RULE = ("a declared invariant g_i >= 0 may be |dg_i/dt| x max(root_tol, the jump's root bracket) "
                      "below 0 at a reported event time (the bracket's right end)")


def not_applicable(cid: str, claim: str, equation: str, reason: str) -> CheckResult:
    """A check whose claim is not a statement about the run's mechanism, with the reason."""
    return CheckResult(cid, claim, equation, Status.NOT_APPLICABLE, None, None, 0, {}, {"not_applicable": True},
                       reason)


def _gains(mech) -> bool:
    from ..model.mechanism import Gains
    return mech.gains is Gains.ADAPTIVE


def _state_links(cl, phase: int | None, names: list, flow) -> list:
    """Links on the state (gains) and the declared invariants, at the points of ``phase`` or (None) at jumps."""
    lay, xs, mech = cl.layout, cl.xs, cl.scenario.mechanism
    links = gain_links(lay, xs, phase, ordered=_gains(mech))
    for inv in mech.invariants:
        for i in range(lay.n_agents):
            g = ca.SX(inv.expression.to_casadi(cl.t, variables=names[i]))
            rate = ca.jtimes(g, xs, flow) + ca.jacobian(g, cl.t)
            links.append(LinkSpec(f"{inv.label} (declared: {inv.expression.source} >= 0)", g, ca.fabs(g), phase,
                                  agent=i, extra=ca.fabs(rate)))
    return links


def phase_functions(cl, k: int) -> tuple:
    """The flow and jump Functions of phase ``k`` for a mechanism other than the paper's law.

    Same arguments and exports as the paper's (:func:`.kernel.phase_functions`) minus V: ``xtilde``
    and ``e`` per point, the links of ``thm1.invariants`` and (adaptive gains) ``monotone``.
    """
    ncomp = len(cl.components[k])
    ins = [ca.SX.sym("theta1", ncomp), ca.SX.sym("theta2", ncomp), ca.SX.sym("consts", 2 * ncomp)]
    out = cl.outputs_expr(k)
    names = cl.mechanism_names(k)
    flow = cl._sym.flows[k]
    specs = [("thm1.invariants", s) for s in _state_links(cl, k, names, flow)]
    u = out["u"]
    for comp in cl.components[k]:
        uc = ca.vertcat(*[u[i] for i in comp])
        specs.append(("thm1.invariants", LinkSpec("sum_i u_i = 0 on the component", -ca.fabs(ca.sum1(uc)),
                                                  ca.sum1(ca.fabs(uc)), k, tuple(comp), kind=LinkKind.EQUALITY)))
    if _gains(cl.scenario.mechanism):
        specs += [("monotone", s) for s in monotone_links(cl, k, {"chatdot": flow[cl.layout.c_hat]})]
    fl = kernel_function(f"mk_flow_{k}", cl, ins, [("xtilde", out["xtilde"]), ("e", out["e"])], specs)
    jump = kernel_function(f"mk_jump_{k}", cl, ins, [],
                     [("thm1.invariants", s) for s in _state_links(cl, None, names, flow)])
    return fl, jump


def fixed_gain_links(cl, t, j, X, tol) -> list:
    """``c_ij = c_ij(0)``, ``c_hat_ij = c_hat_ij(0)`` at the points (fixed gains: eqs. 8-9 switched off).

    Checked on the states themselves, not on the flow (whose gain rows are the constant 0): what the
    integrator and the jump maps did to the gains."""
    from ..model.mechanism import Gains
    if cl.scenario.mechanism.gains is not Gains.FIXED or not np.size(t):
        return []
    lay, x0 = cl.layout, np.asarray(cl.system.x0, dtype=float)
    out = []
    for name, sl in (("c", lay.c), ("c_hat", lay.c_hat)):
        now, first = X[:, sl], x0[sl][None, :]
        edge = np.arange(now.shape[1])
        out.append(Link(f"{name}_ij = {name}_ij(0) (fixed gains)", -np.abs(now - first), np.abs(now) + np.abs(first),
                        t, j, edge=edge, pairs=lay.pairs, tolerance=tol, kind=LinkKind.EQUALITY))
    return out


def invariants_claim(mech) -> str:
    """What ``thm1.invariants`` claims for ``mech``."""
    gains = "c_ij >= c_hat_ij >= 1" if _gains(mech) else "c_ij = c_ij(0), c_hat_ij = c_hat_ij(0) (fixed gains)"
    declared = "".join(f", {inv.label}" for inv in mech.invariants)
    return f"c_ij = c_ji, c_hat_ij = c_hat_ji, {gains}, sum_i u_i = 0 on each component{declared}"
