"""The sums appearing in Appendix A, per component and sample point.

Every double sum ``sum_i sum_j a_ij (...)`` of the paper runs over the
directed pairs stored in the state (``StateLayout.pairs``) whose two ends lie
in the component, with ``a_ij`` the link's state in the phase.  Everything
is vectorised over the sample points (rows).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .constants import component_laplacian


@dataclass(frozen=True, eq=False)
class ComponentTerms:
    """Per-point values (shape (N,)) of the terms of eqs. (16)-(26) on one component.

    Names follow the paper: ``B = sum_ij beta_i a_ij c_ij |e_i|``,
    ``Q(w) = sum_ij w_ij a_ij |dx_hat|^2 / (|dx_hat| + mu)``, ``Sd = sum_ij a_ij |dx_hat|``.
    """

    phase: int
    agents: tuple
    t: np.ndarray
    j: np.ndarray
    const: object           # ComponentConstants
    gamma: float
    sum_xt2: np.ndarray     # ||x_tilde||^2
    B: np.ndarray           # sum beta_i a c |e_i|                    (17)-(20)
    e_ratio: np.ndarray     # 1/2 sum a c (e_i - e_j) dxh/(|dxh|+mu)  (17) LHS
    c_abs_de: np.ndarray    # 1/2 sum a c |e_i - e_j|
    c_split: np.ndarray     # 1/2 sum a c |e_i| + 1/2 sum a c |e_j|
    c_ei: np.ndarray        # sum a c |e_i| (no beta)
    xtu: np.ndarray         # x_tilde^T u
    xt_ratio: np.ndarray    # -sum a c x_tilde_i dxh/(|dxh|+mu)
    dxt_ratio: np.ndarray   # -1/2 sum a c (x_tilde_i - x_tilde_j) dxh/(|dxh|+mu)
    Qc: np.ndarray          # 1/2 sum a c q
    Q1: np.ndarray          # sum a q
    Qalpha: np.ndarray      # sum alpha_i a q
    Qc_theta: np.ndarray    # 1/2 sum a (c - theta2) q
    sig_cross: np.ndarray   # -1/2 sum sigma (c - th2)(c - ch) + 1/2 sum sigma (ch - th2)(c - ch)
    sig_sq: np.ndarray      # 1/2 sum sigma (c - ch)^2
    abs_de: np.ndarray      # sum a |e_i - e_j|
    Sd: np.ndarray          # sum a |dxh|
    mu_part: np.ndarray     # sum a mu |dxh| / (|dxh| + mu)
    y_abs_dxt: np.ndarray   # sum a |y_i| |x_tilde_i - x_tilde_j|
    xMw: np.ndarray         # x_tilde^T M (gamma r + rdot)
    xLy: np.ndarray         # x_tilde^T L y
    # Magnitudes of the summands of the identities in (18) and (20): round-off
    # of a sum is bounded by eps times the sum of |summands|, which can be far
    # larger than |lhs| + |rhs| when large gains make the sums cancel.
    ratio_abs: np.ndarray   # sum a c (|x_tilde_i| + |x_tilde_j|) |dxh|/(|dxh|+mu)
    xMw_abs: np.ndarray     # |x_tilde|^T (|w| + mean |w|), w = gamma r + rdot
    xLy_abs: np.ndarray     # |x_tilde|^T |L| |y|
    y_norm: np.ndarray      # ||y||, y = L^+ (gamma r + rdot)
    sum_eta: np.ndarray
    sum_fdot: np.ndarray
    sum_min_eta_delta: np.ndarray  # sum (min(eta, 0) - delta)
    mu_bar_t: np.ndarray    # mu_bar1 exp(-mu2 t)
    V: np.ndarray
    Vdot: np.ndarray
    V1dot: np.ndarray
    V2dot: np.ndarray
    V3dot: np.ndarray

    @property
    def k1(self) -> float:
        """``1 + 2 eps_bar``."""
        return 1.0 + 2.0 * self.const.eps_bar


def component_terms(cl, ps, k: int, const) -> ComponentTerms:
    """The sums of Appendix A on component ``k`` of phase ``ps.phase`` at every sample point."""
    sc, lay = cl.scenario, cl.layout
    par = sc.parameters
    comp = list(const.agents)
    members = set(comp)
    P = [p for p, (i, j) in enumerate(lay.pairs) if i in members and j in members]
    I, J = lay.pair_array[P, 0], lay.pair_array[P, 1]
    a = lay.adjacency[ps.phase, P]
    sigma = lay.per_pair(par.sigma)[P]
    beta, alpha = np.asarray(par.beta), np.asarray(par.alpha)
    th2 = const.theta2
    xh = ps.x[:, lay.x_hat]
    c = ps.x[:, lay.c][:, P]
    ch = ps.x[:, lay.c_hat][:, P]
    mu = ps.out["mu"][:, 0]
    e, xt, u = ps.out["e"], ps.out["xtilde"], ps.out["u"]
    d = xh[:, I] - xh[:, J]
    den = np.abs(d) + mu[:, None]
    ratio, q = d / den, d ** 2 / den
    ac = a * c
    de = e[:, I] - e[:, J]
    w = par.gamma * ps.out["r"][:, comp] + ps.out["rdot"][:, comp]
    L = component_laplacian(tuple(comp), sc.phases[ps.phase].edges)
    y = w @ np.linalg.pinv(L).T
    xtc = xt[:, comp]
    eta = ps.out["eta"][:, comp]
    kcomp = [tuple(cc) for cc in cl.components[ps.phase]].index(tuple(comp))
    return ComponentTerms(
        phase=ps.phase, agents=tuple(comp), t=ps.t, j=ps.j, const=const, gamma=par.gamma,
        sum_xt2=(xtc ** 2).sum(1),
        B=(beta[I] * ac * np.abs(e[:, I])).sum(1),
        e_ratio=0.5 * (ac * de * ratio).sum(1),
        c_abs_de=0.5 * (ac * np.abs(de)).sum(1),
        c_split=0.5 * (ac * np.abs(e[:, I])).sum(1) + 0.5 * (ac * np.abs(e[:, J])).sum(1),
        c_ei=(ac * np.abs(e[:, I])).sum(1),
        xtu=(xtc * u[:, comp]).sum(1),
        xt_ratio=-(ac * xt[:, I] * ratio).sum(1),
        dxt_ratio=-0.5 * (ac * (xt[:, I] - xt[:, J]) * ratio).sum(1),
        Qc=0.5 * (ac * q).sum(1), Q1=(a * q).sum(1), Qalpha=(alpha[I] * a * q).sum(1),
        Qc_theta=0.5 * (a * (c - th2) * q).sum(1),
        sig_cross=(-0.5 * sigma * (c - th2) * (c - ch) + 0.5 * sigma * (ch - th2) * (c - ch)).sum(1),
        sig_sq=0.5 * (sigma * (c - ch) ** 2).sum(1),
        abs_de=(a * np.abs(de)).sum(1), Sd=(a * np.abs(d)).sum(1),
        mu_part=(a * mu[:, None] * np.abs(d) / den).sum(1),
        y_abs_dxt=_y_abs_dxt(y, xt, comp, I, J, a),
        xMw=(xtc * (w - w.mean(1, keepdims=True))).sum(1),
        xLy=(xtc * (y @ L.T)).sum(1),
        ratio_abs=(ac * (np.abs(xt[:, I]) + np.abs(xt[:, J])) * np.abs(ratio)).sum(1),
        xMw_abs=(np.abs(xtc) * (np.abs(w) + np.abs(w).mean(1, keepdims=True))).sum(1),
        xLy_abs=(np.abs(xtc) * (np.abs(y) @ np.abs(L).T)).sum(1),
        y_norm=np.linalg.norm(y, axis=1),
        sum_eta=eta.sum(1), sum_fdot=ps.der["fdot"][:, comp].sum(1),
        sum_min_eta_delta=(np.minimum(eta, 0) - np.asarray(par.delta)[comp]).sum(1),
        mu_bar_t=const.mu_bar1 * np.exp(-par.mu2 * ps.t),
        V=ps.der["V"][:, kcomp], Vdot=ps.der["Vdot"][:, kcomp], V1dot=ps.der["V1dot"][:, kcomp],
        V2dot=ps.der["V2dot"][:, kcomp], V3dot=ps.der["V3dot"][:, kcomp])


def _y_abs_dxt(y, xt, comp, I, J, a) -> np.ndarray:
    """``sum_ij a_ij |y_i| |x_tilde_i - x_tilde_j|`` with ``y`` indexed by position in ``comp``."""
    pos = {g: k for k, g in enumerate(comp)}
    yi = np.abs(y[:, [pos[i] for i in I]]) if len(I) else np.zeros((y.shape[0], 0))
    return (a * yi * np.abs(xt[:, I] - xt[:, J])).sum(1)
