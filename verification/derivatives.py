"""V and its parts' derivatives along the true flow, as one CasADi Function per phase.

What the proof steps (17)-(25) and the flow inequality (26) are judged on:
``V = V1 + V2 + V3`` of eqs. (12)-(13) and ``dV_k/dt`` along the true
(non-mode-locked) flow map, by automatic differentiation.  Used by the CasADi
evaluation (:mod:`.samples`) and by the generated C kernel (:mod:`.kernel`),
so both evaluate the same expressions.
"""

from __future__ import annotations

import casadi as ca

#: The outputs of :func:`derivatives_function`, in order.
DER_NAMES = ("V", "Vdot", "V1", "V1dot", "V2dot", "V3dot", "fdot", "chatdot")


def derivatives_function(cl, phase: int) -> ca.Function:
    """``(t, x, p, theta1, theta2) ->`` V, its parts' derivatives along the true flow, fdot, chatdot.

    Derivatives are ``jtimes(V_k, x, F) + dV_k/dt`` with ``F`` the true
    (non-mode-locked) flow map of eqs. (2), (5), (8), (9); never finite
    differences.  ``p`` is an input, so the Function (and the C generated from
    it) is built once per structure, whatever the values.
    """
    return cl.derived(("verify", phase), lambda: _derivatives(cl, phase))


def _derivatives(cl, phase: int) -> ca.Function:
    lay = cl.layout
    ncomp = len(cl.components[phase])
    th1, th2 = ca.SX.sym("theta1", ncomp), ca.SX.sym("theta2", ncomp)
    V, Vdot, V1, V2, V3 = cl.lyapunov(phase)(cl.t, cl.xs, cl.p, th1, th2)
    F = cl.flows[phase](cl.t, cl.xs, cl.p)

    def ddt(expr):
        return ca.jtimes(expr, cl.xs, F) + ca.jacobian(expr, cl.t)

    return ca.Function(f"verify_{phase}", [cl.t, cl.xs, cl.p, th1, th2],
                       [V, Vdot, V1, ddt(V1), ddt(V2), ddt(V3), F[lay.f], F[lay.c_hat]],
                       ["t", "x", "p", "theta1", "theta2"], list(DER_NAMES))
