"""The sums appearing in Appendix A, per component, as CasADi expressions of ``(t, x, p, theta1, theta2, k)``.

Every double sum ``sum_i sum_j a_ij (...)`` of the paper runs over the
directed pairs stored in the state (``StateLayout.pairs``) whose two ends lie
in the component, with ``a_ij`` the link's state in the phase.  The terms are
symbolic: :mod:`.proof` combines them into the links of eqs. (16)-(26) and
:mod:`.kernel` generates C that evaluates every link at every sample point
and reduces it on the fly (one implementation of the mathematics, evaluated
in C, or in CasADi's virtual machine without a compiler).  The parameters
are the closed loop's symbols ``p`` and the component's ``eps_bar``,
``mu_bar1`` are inputs ``k`` too, so the kernel depends on the structure only
(other values build no C).
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from .constants import component_laplacian


@dataclass(frozen=True, eq=False)
class ComponentTerms:
    """The terms of eqs. (16)-(26) on one component (scalar SX expressions).

    Names follow the paper: ``B = sum_ij beta_i a_ij c_ij |e_i|``,
    ``Q(w) = sum_ij w_ij a_ij |dx_hat|^2 / (|dx_hat| + mu)``, ``Sd = sum_ij a_ij |dx_hat|``.
    ``theta1``, ``theta2``, ``eps_bar``, ``mu_bar1`` are the component's symbols (inputs of the kernel).
    """

    phase: int
    agents: tuple
    gamma: ca.SX
    theta1: ca.SX
    theta2: ca.SX
    eps_bar: ca.SX
    mu_bar1: ca.SX
    sum_xt2: ca.SX     # ||x_tilde||^2
    B: ca.SX           # sum beta_i a c |e_i|                    (17)-(20)
    e_ratio: ca.SX     # 1/2 sum a c (e_i - e_j) dxh/(|dxh|+mu)  (17) LHS
    c_abs_de: ca.SX    # 1/2 sum a c |e_i - e_j|
    c_split: ca.SX     # 1/2 sum a c |e_i| + 1/2 sum a c |e_j|
    xtu: ca.SX         # x_tilde^T u
    xt_ratio: ca.SX    # -sum a c x_tilde_i dxh/(|dxh|+mu)
    dxt_ratio: ca.SX   # -1/2 sum a c (x_tilde_i - x_tilde_j) dxh/(|dxh|+mu)
    Qc: ca.SX          # 1/2 sum a c q
    Q1: ca.SX          # sum a q
    Qalpha: ca.SX      # sum alpha_i a q
    Qc_theta: ca.SX    # 1/2 sum a (c - theta2) q
    sig_cross: ca.SX   # -1/2 sum sigma (c - th2)(c - ch) + 1/2 sum sigma (ch - th2)(c - ch)
    sig_sq: ca.SX      # 1/2 sum sigma (c - ch)^2
    abs_de: ca.SX      # sum a |e_i - e_j|
    Sd: ca.SX          # sum a |dxh|
    mu_part: ca.SX     # sum a mu |dxh| / (|dxh| + mu)
    y_abs_dxt: ca.SX   # sum a |y_i| |x_tilde_i - x_tilde_j|
    xMw: ca.SX         # x_tilde^T M (gamma r + rdot)
    xLy: ca.SX         # x_tilde^T L y
    # Magnitudes of the summands of the identities in (18) and (20): round-off
    # of a sum is bounded by eps times the sum of |summands|, which can be far
    # larger than |lhs| + |rhs| when large gains make the sums cancel.
    ratio_abs: ca.SX   # sum a c (|x_tilde_i| + |x_tilde_j|) |dxh|/(|dxh|+mu)
    xMw_abs: ca.SX     # |x_tilde|^T (|w| + mean |w|), w = gamma r + rdot
    xLy_abs: ca.SX     # |x_tilde|^T |L| |y|
    y_norm: ca.SX      # ||y||, y = L^+ (gamma r + rdot)
    sum_eta: ca.SX
    sum_fdot: ca.SX
    sum_min_eta_delta: ca.SX  # sum (min(eta, 0) - delta)
    mu_bar_t: ca.SX    # mu_bar1 exp(-mu2 t)
    V: ca.SX
    Vdot: ca.SX
    V1dot: ca.SX
    V2dot: ca.SX
    V3dot: ca.SX

    @property
    def k1(self) -> ca.SX:
        """``1 + 2 eps_bar``."""
        return 1.0 + 2.0 * self.eps_bar


class Params:
    """The closed loop's parameter symbols ``p`` by name (per-pair copies of the per-edge ones)."""

    def __init__(self, cl) -> None:
        pl, p = cl.p_layout, cl.p
        at = lambda key: p[pl.slice(key)]  # noqa: E731
        self.gamma, self.mu1, self.mu2 = at("gamma")[0], at("mu1")[0], at("mu2")[0]
        self.fbar, self.delta, self.alpha, self.beta = at("fbar"), at("delta"), at("alpha"), at("beta")
        # pair 2e and 2e+1 are the two directions of edge e (StateLayout)
        sigma, nu = at("sigma"), at("nu")
        self.sigma = [sigma[q // 2] for q in range(2 * cl.layout.n_edges)]
        self.nu = [nu[q // 2] for q in range(2 * cl.layout.n_edges)]


def _sum(v) -> ca.SX:
    return ca.sum1(ca.vertcat(*v)) if len(v) else ca.SX(0)


def component_terms(cl, phase: int, k: int, out: dict, der: dict, th1: ca.SX, th2: ca.SX, eps_bar: ca.SX,
                    mu_bar1: ca.SX) -> ComponentTerms:
    """The sums of Appendix A on component ``k`` of ``phase``.

    Parameters
    ----------
    cl : ClosedLoop
    phase, k : int
        The phase and the index of the component within it.
    out, der : dict of SX
        ``ClosedLoop.outputs`` and :data:`.derivatives.DER_NAMES` of the phase as expressions of
        ``(t, x, p)`` (and of the phase's theta symbols).
    th1, th2, eps_bar, mu_bar1 : SX
        The component's ``theta1``, ``theta2`` and its constants ``eps_bar``, ``mu_bar1`` (below eqs. 13, 25).
    """
    sc, lay = cl.scenario, cl.layout
    par = Params(cl)
    comp = list(cl.components[phase][k])
    P = lay.component_pairs(phase, comp)
    a = lay.adjacency[phase]
    sigma, beta, alpha = par.sigma, par.beta, par.alpha
    xh, xc, xch = cl.xs[lay.x_hat], cl.xs[lay.c], cl.xs[lay.c_hat]
    mu = out["mu"][0]
    e, xt, u = out["e"], out["xtilde"], out["u"]
    L = component_laplacian(tuple(comp), sc.phases[phase].edges)
    w = ca.vertcat(*[par.gamma * out["r"][i] + out["rdot"][i] for i in comp])
    y = ca.mtimes(ca.DM(np.linalg.pinv(L)), w)
    Ly = ca.mtimes(ca.DM(L), y)
    absL = ca.DM(np.abs(L))
    pos = {g: m for m, g in enumerate(comp)}
    terms = {name: [] for name in ("B", "e_ratio", "c_abs_de", "c_split", "xt_ratio", "dxt_ratio", "Qc", "Q1",
                                   "Qalpha", "Qc_theta", "sig_cross", "sig_sq", "abs_de", "Sd", "mu_part",
                                   "y_abs_dxt", "ratio_abs")}
    for p in P:
        i, j = lay.pairs[p]
        c, ch, ap = xc[p], xch[p], float(a[p])
        d = xh[i] - xh[j]
        den = ca.fabs(d) + mu
        ratio, q = d / den, d ** 2 / den
        ac = ap * c
        de = e[i] - e[j]
        add = lambda name, v: terms[name].append(v)  # noqa: E731
        add("B", beta[i] * ac * ca.fabs(e[i]))
        add("e_ratio", 0.5 * ac * de * ratio)
        add("c_abs_de", 0.5 * ac * ca.fabs(de))
        add("c_split", 0.5 * ac * ca.fabs(e[i]) + 0.5 * ac * ca.fabs(e[j]))
        add("xt_ratio", -(ac * xt[i] * ratio))
        add("dxt_ratio", -0.5 * ac * (xt[i] - xt[j]) * ratio)
        add("Qc", 0.5 * ac * q)
        add("Q1", ap * q)
        add("Qalpha", alpha[i] * ap * q)
        add("Qc_theta", 0.5 * ap * (c - th2) * q)
        add("sig_cross", -0.5 * sigma[p] * (c - th2) * (c - ch) + 0.5 * sigma[p] * (ch - th2) * (c - ch))
        add("sig_sq", 0.5 * sigma[p] * (c - ch) ** 2)
        add("abs_de", ap * ca.fabs(de))
        add("Sd", ap * ca.fabs(d))
        add("mu_part", ap * mu * ca.fabs(d) / den)
        add("y_abs_dxt", ap * ca.fabs(y[pos[i]]) * ca.fabs(xt[i] - xt[j]))
        add("ratio_abs", ac * (ca.fabs(xt[i]) + ca.fabs(xt[j])) * ca.fabs(ratio))
    xtc = ca.vertcat(*[xt[i] for i in comp])
    wbar = ca.sum1(w) / len(comp)
    absw = ca.fabs(w)
    eta = [out["eta"][i] for i in comp]
    return ComponentTerms(
        phase=phase, agents=tuple(comp), gamma=par.gamma, theta1=th1, theta2=th2, eps_bar=eps_bar,
        mu_bar1=mu_bar1,
        sum_xt2=ca.sumsqr(xtc), xtu=_sum([xt[i] * u[i] for i in comp]),
        **{name: _sum(v) for name, v in terms.items()},
        xMw=ca.dot(xtc, w - wbar), xLy=ca.dot(xtc, Ly),
        xMw_abs=ca.dot(ca.fabs(xtc), absw + ca.sum1(absw) / len(comp)),
        xLy_abs=ca.dot(ca.fabs(xtc), ca.mtimes(absL, ca.fabs(y))),
        y_norm=ca.norm_2(y),
        sum_eta=_sum(eta), sum_fdot=_sum([der["fdot"][i] for i in comp]),
        sum_min_eta_delta=_sum([ca.fmin(v, 0) - par.delta[i] for v, i in zip(eta, comp)]),
        mu_bar_t=mu_bar1 * ca.exp(-par.mu2 * cl.t),
        V=der["V"][k], Vdot=der["Vdot"][k], V1dot=der["V1dot"][k], V2dot=der["V2dot"][k],
        V3dot=der["V3dot"][k])
