"""Pointwise checks of each step of Appendix A, eqs. (17)-(26), as symbolic links.

Each equation of the proof is a chain ``A (=|<=) B (=|<=) C ...``; every
link of a chain is one :class:`~.links.LinkSpec` whose slack and scale are
CasADi expressions of ``(t, x, theta1, theta2)``; :mod:`.kernel` evaluates
them at every sample point.  Equalities are checked as ``|lhs - rhs| <=
tol``.  Derivatives of V and its parts come from ``jtimes`` along the true
flow (see :mod:`.samples`), never from finite differences.
"""

from __future__ import annotations

import casadi as ca

from .links import LinkSpec
from .result import LinkKind
from .terms import ComponentTerms


def _scale(*terms) -> ca.SX:
    return sum((ca.fabs(x) for x in terms[1:]), ca.fabs(terms[0]))


def _le(T: ComponentTerms, label: str, value, bound, *extra) -> LinkSpec:
    return LinkSpec(label, bound - value, _scale(value, bound, *extra), phase=T.phase, component=T.agents)


def _eq(T: ComponentTerms, label: str, lhs, rhs, *extra) -> LinkSpec:
    return LinkSpec(label, -ca.fabs(lhs - rhs), _scale(lhs, rhs, *extra), phase=T.phase, component=T.agents,
                    kind=LinkKind.EQUALITY)


def eq17(T: ComponentTerms) -> list:
    return [
        _le(T, "(17) 1/2 sum a c (e_i-e_j) r_ij <= 1/2 sum a c |e_i-e_j|", T.e_ratio, T.c_abs_de),
        _le(T, "(17) 1/2 sum a c |e_i-e_j| <= 1/2 sum a c |e_i| + 1/2 sum a c |e_j|", T.c_abs_de, T.c_split),
        _le(T, "(17) 1/2 sum a c |e_i| + 1/2 sum a c |e_j| <= sum beta_i a c |e_i|", T.c_split, T.B),
    ]


def eq18(T: ComponentTerms) -> list:
    return [
        _eq(T, "(18) x~'u = -sum a c x~_i r_ij", T.xtu, T.xt_ratio, T.ratio_abs),
        _eq(T, "(18) -sum a c x~_i r_ij = -1/2 sum a c (x~_i-x~_j) r_ij (uses c_ij = c_ji)",
            T.xt_ratio, T.dxt_ratio, T.ratio_abs),
        _eq(T, "(18) = -1/2 sum a c q_ij + 1/2 sum a c (e_i-e_j) r_ij", T.dxt_ratio, -T.Qc + T.e_ratio,
            T.Qc, T.c_abs_de, T.ratio_abs),
        _le(T, "(18) x~'u <= -1/2 sum a c q_ij + sum beta a c |e_i|", T.xtu, -T.Qc + T.B, T.Qc, T.B),
    ]


def eq19(T: ComponentTerms) -> list:
    return [_le(T, "(19) sum a |e_i-e_j| <= 2 sum beta a c |e_i|", T.abs_de, 2 * T.B)]


def eq20(T: ComponentTerms) -> list:
    eb = T.eps_bar
    return [
        _eq(T, "(20) x~'M(gamma r + rdot) = x~'L y (M = L L^+, Lemma 1)", T.xMw, T.xLy, T.xMw_abs, T.xLy_abs),
        _le(T, "(20) y'L x~ <= sum a |y_i||x~_i-x~_j|", T.xLy, T.y_abs_dxt),
        _le(T, "(20) ||y|| <= eps_bar (Assumption 2, ||L^+|| = 1/lambda2)", T.y_norm, eb),
        _le(T, "(20) sum a |y_i||x~_i-x~_j| <= eps_bar sum a (|dxh| + |e_i-e_j|)", T.y_abs_dxt,
            eb * (T.Sd + T.abs_de)),
        _le(T, "(20) eps_bar sum a (|dxh| + |e_i-e_j|) <= eps_bar sum a |dxh| + 2 eps_bar B",
            eb * (T.Sd + T.abs_de), eb * T.Sd + 2 * eb * T.B),
    ]


def eq21(T: ComponentTerms) -> list:
    g, eb = T.gamma, T.eps_bar
    rhs16 = -g * T.sum_xt2 + T.xtu + T.xMw
    rhs21 = -g * T.sum_xt2 + T.k1 * T.B - T.Qc + eb * T.Sd
    return [
        _eq(T, "(16) dV1/dt (jtimes) = -gamma ||x~||^2 + x~'u + x~'M(gamma r + rdot)", T.V1dot, rhs16,
            g * T.sum_xt2, T.xtu, T.xMw),
        _le(T, "(21) dV1/dt <= -gamma||x~||^2 + (1+2eps_bar) B - 1/2 sum a c q + eps_bar sum a |dxh|",
            T.V1dot, rhs21, g * T.sum_xt2, T.k1 * T.B, T.Qc, eb * T.Sd),
    ]


def eq22(T: ComponentTerms) -> list:
    th1 = T.theta1
    return [
        _eq(T, "(22) dV2/dt (jtimes) = theta1 sum fdot_i", T.V2dot, th1 * T.sum_fdot),
        _le(T, "(22) theta1 sum fdot <= (1+2eps_bar) sum fdot (fdot <= 0, theta1 >= 1+2eps_bar)",
            th1 * T.sum_fdot, T.k1 * T.sum_fdot),
        _eq(T, "(22) sum fdot = sum (min(eta,0) - delta) (eq. 5)", T.sum_fdot, T.sum_min_eta_delta),
        _le(T, "(22) (1+2eps_bar) sum (min(eta,0) - delta) <= (1+2eps_bar) sum eta",
            T.k1 * T.sum_min_eta_delta, T.k1 * T.sum_eta),
    ]


def eq23(T: ComponentTerms) -> list:
    first = T.Qc_theta + T.sig_cross
    return [
        _eq(T, "(23) dV3/dt (jtimes) = 1/2 sum a (c-theta2) q - 1/2 sum sigma (c-theta2)(c-ch) "
            "+ 1/2 sum sigma (ch-theta2)(c-ch)", T.V3dot, first, T.Qc_theta, T.sig_cross),
        _eq(T, "(23) = 1/2 sum a (c-theta2) q - 1/2 sum sigma (c-ch)^2", first, T.Qc_theta - T.sig_sq,
            T.Qc_theta, T.sig_cross, T.sig_sq),
        _le(T, "(23) <= 1/2 sum a (c-theta2) q", T.Qc_theta - T.sig_sq, T.Qc_theta, T.sig_sq),
    ]


def _rhs24(T: ComponentTerms):
    eb, th2 = T.eps_bar, T.theta2
    terms = (-T.gamma * T.sum_xt2, T.k1 * T.sum_eta, -th2 / 2 * T.Q1, eb * T.Sd, T.k1 * T.B)
    return sum(terms), terms


def eq24(T: ComponentTerms) -> list:
    rhs, terms = _rhs24(T)
    return [_le(T, "(24) dV/dt <= -gamma||x~||^2 + (1+2eps_bar) sum eta - theta2/2 sum a q "
                "+ eps_bar sum a|dxh| + (1+2eps_bar) B", T.Vdot, rhs, *terms)]


def eq25(T: ComponentTerms) -> list:
    eb, th2 = T.eps_bar, T.theta2
    lhs = -th2 / 2 * T.Q1 + eb * T.Sd
    mid = -T.k1 * T.Q1 + eb * T.mu_part
    end = -T.k1 * T.Qalpha + T.mu_bar_t
    return [
        _le(T, "(25) -theta2/2 sum a q + eps_bar sum a|dxh| <= -(1+2eps_bar) sum a q + eps_bar sum a mu|dxh|/(|dxh|+mu)"
            " (theta2 >= 2+6 eps_bar)", lhs, mid, th2 / 2 * T.Q1, eb * T.Sd, T.k1 * T.Q1, eb * T.mu_part),
        _le(T, "(25) eps_bar sum a mu|dxh|/(|dxh|+mu) <= mu_bar1 exp(-mu2 t) (sum_ij a_ij <= n^2)",
            eb * T.mu_part, T.mu_bar_t),
        _le(T, "(25) ... <= -(1+2eps_bar) sum alpha_i a q + mu_bar1 exp(-mu2 t) (alpha_i <= 1)", mid, end,
            T.k1 * T.Q1, eb * T.mu_part, T.k1 * T.Qalpha, T.mu_bar_t),
    ]


def eq26(T: ComponentTerms) -> list:
    """V̇ <= -gamma||x~||^2 + mu_bar1 e^{-mu2 t}, and the identity of eq. (6) that closes eq. (26)."""
    bound = -T.gamma * T.sum_xt2 + T.mu_bar_t
    ident = T.k1 * (T.sum_eta - T.Qalpha + T.B)
    return [
        _le(T, "(26) dV/dt <= -gamma||x~||^2 + mu_bar1 exp(-mu2 t)", T.Vdot, bound,
            T.gamma * T.sum_xt2, T.mu_bar_t),
        _eq(T, "(26) (1+2eps_bar)(sum eta - sum alpha a q + B) = 0 (definition (6))", ident, 0 * ident,
            T.k1 * T.sum_eta, T.k1 * T.Qalpha, T.k1 * T.B),
    ]


#: id -> (claim, equation, link builder)
PROOF_STEPS = {
    "proof.eq17": ("the coupling of measurement errors is bounded by sum beta_i a_ij c_ij |e_i|", "(17)", eq17),
    "proof.eq18": ("x_tilde' u <= -1/2 sum a c q_ij + sum beta a c |e_i| (via c_ij = c_ji and e = x_hat - x)", "(18)", eq18),
    "proof.eq19": ("sum a_ij |e_i - e_j| <= 2 sum beta_i a_ij c_ij |e_i|", "(19)", eq19),
    "proof.eq20": ("x_tilde' M (gamma r + rdot) <= eps_bar sum a |dx_hat| + 2 eps_bar B, with ||y|| <= eps_bar", "(20)", eq20),
    "proof.eq21": ("dV1/dt along the flow (eq. 16) obeys the bound (21)", "(16), (21)", eq21),
    "proof.eq22": ("dV2/dt <= (1+2 eps_bar) sum eta_i", "(22)", eq22),
    "proof.eq23": ("dV3/dt = 1/2 sum a (c-theta2) q - 1/2 sum sigma (c-ch)^2 <= 1/2 sum a (c-theta2) q", "(23)", eq23),
    "proof.eq24": ("dV/dt obeys the combined bound (24)", "(24)", eq24),
    "proof.eq25": ("the consensus terms are bounded as in (25) with mu_bar1 = eps_bar n^2 mu1", "(25)", eq25),
}
