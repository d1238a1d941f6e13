"""The closed loop of eqs. (1)-(9) as CasADi expressions.

Built once from a :class:`~etdac.model.scenario.Scenario`; everything numeric
downstream (integration, verification, plots) calls the cached Functions here.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import casadi as ca
import numpy as np

from .layout import StateLayout
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # the scenario is only read here
    from .scenario import Scenario
from .system import FlowPhase, HybridSystem

#: Named outputs of :attr:`ClosedLoop.outputs`, in order.
OUTPUT_NAMES = ("x", "xtilde", "rbar", "r", "rdot", "e", "u", "eta", "q", "mu")


@dataclass(frozen=True, eq=False)
class _Terms:
    """Per-phase expressions shared by the flow, the outputs and V."""

    x: ca.SX       # estimates x_i = z_i + r_i                       (eq. 1)
    e: ca.SX       # measurement errors e_i = x_hat_i - x_i          (eq. 4)
    q: ca.SX       # a_ij |dx_hat|^2 / (|dx_hat| + mu), directed      (eqs. 6, 8)
    u: ca.SX       # inputs                                          (eq. 3)
    eta: ca.SX     # internal triggering variables, true |e|         (eq. 6)
    eta_locked: ca.SX  # the same with |e_i| -> m_e,i e_i
    cdot: ca.SX    # (eq. 8)
    chatdot: ca.SX  # (eq. 9)


@dataclass(frozen=True, eq=False)
class ClosedLoop:
    """The closed loop of one scenario.

    Attributes
    ----------
    scenario : Scenario
    layout : StateLayout
    system : HybridSystem
        Mode-locked flow per topology phase, guards ``f_i``, jump maps
        ``x_hat_i <- x_i, f_i <- fbar_i``, switching functions ``(e, eta)``.
    t, xs : casadi.SX
        Time and state symbols the expressions are written in.
    flows : tuple of casadi.Function
        The true (non-locked) flow map per phase, ``(t, x) -> dx/dt``.
    outputs : tuple of casadi.Function
        Per phase, ``(t, state) ->`` the named outputs :data:`OUTPUT_NAMES`.
    components : tuple of tuple of tuple of int
        Connected components of each phase (0-based agents).
    """

    scenario: Scenario
    layout: StateLayout
    system: HybridSystem
    t: ca.SX
    xs: ca.SX
    flows: tuple
    outputs: tuple
    components: tuple
    _flow_exprs: tuple

    def lyapunov(self, phase: int) -> ca.Function:
        """V and its derivative along the flow, per component of ``phase``.

        Returns a Function ``(t, x, theta1, theta2) -> (V, Vdot, V1, V2, V3)``,
        each a vector with one entry per component, ``theta1``/``theta2`` one
        entry per component.

        Notes
        -----
        Eqs. (12)-(13) of the paper, per connected component ``C`` (the proof
        assumes a connected graph; after a link failure each component is its
        own system with its own average)::

            V1 = 1/2 sum_{i in C} xtilde_i^2,   V2 = theta1 sum_{i in C} f_i,
            V3 = 1/4 sum_{i,j in C} (c_ij - theta2)^2 + sigma_ij/nu_ij (c_hat_ij - theta2)^2

        where the double sum runs over the stored directed gains with both ends
        in ``C``.  ``Vdot = jtimes(V, x, F) + dV/dt`` with ``F`` the true flow
        map, never a finite difference.
        """
        return self._lyapunov(phase)

    @functools.lru_cache(maxsize=None)
    def _lyapunov(self, phase: int) -> ca.Function:
        comps = self.components[phase]
        th1, th2 = ca.SX.sym("theta1", len(comps)), ca.SX.sym("theta2", len(comps))
        lay, par = self.layout, self.scenario.parameters
        xt = self.outputs_expr(phase)["xtilde"]
        c, ch, f = self.xs[lay.c], self.xs[lay.c_hat], self.xs[lay.f]
        ratio = lay.per_pair(par.sigma) / lay.per_pair(par.nu)
        V1, V2, V3 = [], [], []
        for k, comp in enumerate(comps):
            members = set(comp)
            V1.append(0.5 * ca.sumsqr(ca.vertcat(*[xt[i] for i in comp])))
            V2.append(th1[k] * ca.sum1(ca.vertcat(*[f[i] for i in comp])))
            v3 = ca.SX(0)
            for p, (i, j) in enumerate(lay.pairs):
                if i in members and j in members:
                    v3 += 0.25 * ((c[p] - th2[k]) ** 2 + ratio[p] * (ch[p] - th2[k]) ** 2)
            V3.append(v3)
        V1, V2, V3 = ca.vertcat(*V1), ca.vertcat(*V2), ca.vertcat(*V3)
        V = V1 + V2 + V3
        Vdot = ca.jtimes(V, self.xs, self._flow_exprs[phase]) + ca.jacobian(V, self.t)
        return ca.Function(f"lyapunov_{phase}", [self.t, self.xs, th1, th2], [V, Vdot, V1, V2, V3],
                           ["t", "x", "theta1", "theta2"], ["V", "Vdot", "V1", "V2", "V3"])

    def outputs_expr(self, phase: int) -> dict:
        """The named outputs of ``phase`` as SX expressions of ``(t, x)``."""
        f = self.outputs[phase]
        vals = f.call({"t": self.t, "state": self.xs})
        return {k: vals[k] for k in OUTPUT_NAMES}

    def evaluate_outputs(self, phase: int, t: np.ndarray, X: np.ndarray) -> dict:
        """Named outputs at many points ``(t[k], X[k])`` of one phase, in one call."""
        t = np.asarray(t, dtype=float).reshape(-1)
        X = np.asarray(X, dtype=float).reshape(t.size, -1)
        if t.size == 0:
            return {k: np.zeros((0, int(self.outputs[phase].size1_out(k)))) for k in OUTPUT_NAMES}
        res = self.outputs[phase].map(t.size)(t[None, :], X.T)
        return {k: np.asarray(res[i]).T for i, k in enumerate(OUTPUT_NAMES)}


def _terms(sc: Scenario, lay: StateLayout, t: ca.SX, xs: ca.SX, me: ca.SX, adjacency: np.ndarray) -> _Terms:
    par = sc.parameters
    n = sc.n_agents
    z, c, ch, xh = xs[lay.z], xs[lay.c], xs[lay.c_hat], xs[lay.x_hat]
    mu = par.mu1 * ca.exp(-par.mu2 * t)
    r = ca.vertcat(*[ref.to_casadi(t) for ref in sc.references])
    x = z + r
    e = xh - x
    sigma, nu = lay.per_pair(par.sigma), lay.per_pair(par.nu)
    q, u_terms, adapt = [], [[] for _ in range(n)], [[] for _ in range(n)]
    for p, (i, j) in enumerate(lay.pairs):
        a = float(adjacency[p])
        d = xh[i] - xh[j]
        qp = a * d ** 2 / (ca.fabs(d) + mu)
        q.append(qp)
        if a:
            u_terms[i].append(-c[p] * d / (ca.fabs(d) + mu))
            adapt[i].append((qp, c[p]))
    q = ca.vertcat(*q) if q else ca.SX(0, 1)
    u = ca.vertcat(*[sum(ts, ca.SX(0)) for ts in u_terms])
    eta, eta_l = [], []
    for i in range(n):
        direct = sum((qp for qp, _ in adapt[i]), ca.SX(0))
        gain = sum((cp for _, cp in adapt[i]), ca.SX(0))
        eta.append(par.alpha[i] * direct - par.beta[i] * gain * ca.fabs(e[i]))
        eta_l.append(par.alpha[i] * direct - par.beta[i] * gain * me[i] * e[i])
    cdot = q - sigma * (c - ch)
    chatdot = nu * (c - ch)
    return _Terms(x, e, q, u, ca.vertcat(*eta), ca.vertcat(*eta_l), cdot, chatdot)


def _flow(sc: Scenario, tm: _Terms, xs: ca.SX, lay: StateLayout, locked_min: ca.SX | None) -> ca.SX:
    """Eqs. (2), (5), (8), (9) stacked; ``x_hat`` is constant between events."""
    par = sc.parameters
    z = xs[lay.z]
    zdot = -par.gamma * z + tm.u
    eta = tm.eta if locked_min is None else tm.eta_locked
    mins = ca.fmin(eta, 0) if locked_min is None else locked_min
    fdot = mins - ca.DM(par.delta)
    return ca.vertcat(zdot, tm.cdot, tm.chatdot, fdot, ca.SX.zeros(sc.n_agents))


def _rbar(sc: Scenario, r: ca.SX, comps: tuple) -> ca.SX:
    out = [None] * sc.n_agents
    for comp in comps:
        avg = ca.sum1(ca.vertcat(*[r[i] for i in comp])) / len(comp)
        for i in comp:
            out[i] = avg
    return ca.vertcat(*out)


def build_closed_loop(scenario: Scenario) -> ClosedLoop:
    """Build the closed loop of eqs. (1)-(9) for ``scenario``.

    Notes
    -----
    Flow (between events, ``x_hat`` constant): eqs. (2), (3), (5), (6), (8),
    (9).  Guards: ``f_i`` (eq. 7, an event when ``f_i <= 0``).  Jump of agent
    ``i``: ``x_hat_i <- x_i(t)`` (so ``e_i <- 0``) and ``f_i <- fbar_i`` (eq. 5).
    The kinks of ``|e_i|`` and ``min{eta_i, 0}`` are switching functions, so
    the integrator steps onto them rather than across.
    """
    sc = scenario
    n = sc.n_agents
    lay = sc.layout
    t = ca.SX.sym("t")
    xs = ca.SX.sym("x", lay.size)
    m = ca.SX.sym("m", 2 * n)
    me, meta = m[:n], m[n:]
    r = ca.vertcat(*[ref.to_casadi(t) for ref in sc.references])
    rdot = ca.jacobian(r, t)
    phases, flows, outputs, comps_all, flow_exprs = [], [], [], [], []
    for k, ph in enumerate(sc.phases):
        tm = _terms(sc, lay, t, xs, me, lay.adjacency[k])
        locked = (1 - meta) / 2 * tm.eta_locked
        phases.append(FlowPhase(float(ph.start), _flow(sc, tm, xs, lay, locked),
                                ca.vertcat(tm.e, tm.eta_locked), f"phase {k + 1} (t >= {ph.start:g} s)"))
        true_flow = _flow(sc, tm, xs, lay, None)
        flow_exprs.append(true_flow)
        flows.append(ca.Function(f"flow_{k}", [t, xs], [true_flow], ["t", "x"], ["dxdt"]))
        comps = lay.components(k)
        comps_all.append(comps)
        rbar = _rbar(sc, r, comps)
        mu = sc.parameters.mu1 * ca.exp(-sc.parameters.mu2 * t)
        outputs.append(ca.Function(
            f"outputs_{k}", [t, xs],
            [tm.x, tm.x - rbar, rbar, r, rdot, tm.e, tm.u, tm.eta, tm.q, mu],
            ["t", "state"], list(OUTPUT_NAMES)))
    guards = xs[lay.f]
    x_now = xs[lay.z] + r
    jumps = []
    for i in range(n):
        xp = ca.SX(xs)
        xp[lay.x_hat.start + i] = x_now[i]
        xp[lay.f.start + i] = sc.parameters.fbar[i]
        jumps.append(xp)
    system = HybridSystem(
        name=sc.name, t=t, x=xs, m=m, phases=tuple(phases), guards=guards, jumps=tuple(jumps),
        x0=lay.pack(sc.z0, sc.c0, sc.c_hat0, sc.parameters.fbar, np.asarray(sc.z0) + _r0(sc)),
        t_final=float(sc.t_final), state_names=lay.names(),
        guard_names=tuple(f"agent {i + 1}" for i in range(n)),
        switch_names=tuple([f"e[{i + 1}]" for i in range(n)] + [f"eta[{i + 1}]" for i in range(n)]))
    return ClosedLoop(sc, lay, system, t, xs, tuple(flows), tuple(outputs), tuple(comps_all), tuple(flow_exprs))


def _r0(sc: Scenario) -> np.ndarray:
    """References at t = 0, so that x_hat(0) = x(0): every agent broadcasts at t = 0."""
    t = ca.SX.sym("t")
    r = ca.vertcat(*[ref.to_casadi(t) for ref in sc.references])
    return np.asarray(ca.Function("r0", [t], [r])(0.0)).reshape(-1)
