"""The closed loop of eqs. (1)-(9) as CasADi expressions.

The expressions are written in ``(t, x, m, p)``: the numeric parameters (gains
and the references' literals, :mod:`.pvector`) are the input ``p``, so they
depend on the scenario's structure only and are built once per structure and
process (:func:`structure_key`), Functions included.  A :class:`ClosedLoop`
pairs them with one scenario's values ``p_value``: its :class:`HybridSystem`
carries them for the integrators, and its analysis Functions (``flows``,
``outputs``, ``lyapunov``, for verification and plots) take ``p`` as an input
like the system's, so code generated from them (the verification kernel) is
also built once per structure.
"""

from __future__ import annotations

import collections
import dataclasses
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import casadi as ca
import numpy as np

from . import generic_law
from .layout import StateLayout
from .mechanism import Gains, Law, Trigger
from .pvector import ParameterLayout, structure_key
from .system import FlowPhase, HybridSystem

if TYPE_CHECKING:  # the scenario is only read here
    from .scenario import Scenario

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
    t, xs, p : casadi.SX
        Time, state and parameter symbols the expressions are written in
        (``p`` is ``system.p``; this scenario's values are :attr:`p_value`).
    flows : tuple of casadi.Function
        The true (non-locked) flow map per phase, ``(t, x, p) -> dx/dt``.
    outputs : tuple of casadi.Function
        Per phase, ``(t, state, p) ->`` the named outputs :data:`OUTPUT_NAMES`.
    components : tuple of tuple of tuple of int
        Connected components of each phase (0-based agents).
    p_layout : ParameterLayout
        Where each parameter sits in ``system.p_value``.
    """

    scenario: Scenario
    layout: StateLayout
    system: HybridSystem
    t: ca.SX
    xs: ca.SX
    p: ca.SX
    flows: tuple
    outputs: tuple
    components: tuple
    p_layout: ParameterLayout
    _sym: "_Symbolic"
    _outputs: tuple     # per phase: the named outputs as SX, OUTPUT_NAMES order (per active graph)

    @property
    def p_value(self) -> np.ndarray:
        """This scenario's parameter values, the ``p`` input of every Function (:attr:`p_layout` order)."""
        return self.system.p_value

    def lyapunov(self, phase: int) -> ca.Function:
        """V and its derivative along the flow, per component of ``phase``.

        Returns a Function ``(t, x, p, theta1, theta2) -> (V, Vdot, V1, V2,
        V3)``, each a vector with one entry per component, ``theta1``/``theta2``
        one entry per component; built once per structure.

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
        return self.derived(("lyapunov", phase),
                            lambda: _lyapunov(self._sym, self.layout, self.components[phase], phase, self._outputs[phase]))

    def derived(self, key, build):
        """``build()``, kept with this structure's expressions under ``key``: built once per structure.

        For the Functions later layers derive from the closed loop (they take
        ``p`` as an input, so every scenario of the structure shares them).
        """
        cache = self._sym.derived
        if self.layout.weighted:
            # with a superset the active edges are values, but what is derived here is per component
            # (V, the proof's sums, the check kernel): it is kept per active graph of the structure
            key = (key, self.layout.phase_edges)
        if key not in cache:
            cache[key] = build()
        return cache[key]

    def mechanism_names(self, phase: int) -> list:
        """Per agent, what the mechanism's names (``e``, ``q``, its state, its parameters) stand for in
        ``phase``, as SX of ``(t, x, p)``: the substitution the closed loop itself was built with."""
        s = self._sym
        return _agent_names(self.scenario, self.layout, phase, s.terms[phase], s.t, s.xs, s.mu, s.params)

    def outputs_expr(self, phase: int) -> dict:
        """The named outputs of ``phase`` as SX expressions of ``(t, x, p)``."""
        return dict(zip(OUTPUT_NAMES, self._outputs[phase]))

    def evaluate_outputs(self, phase: int, t: np.ndarray, X: np.ndarray) -> dict:
        """Named outputs at many points ``(t[k], X[k])`` of one phase, at :attr:`p_value`, in one call."""
        t = np.asarray(t, dtype=float).reshape(-1)
        X = np.asarray(X, dtype=float).reshape(t.size, -1)
        if t.size == 0:
            return {k: np.zeros((0, int(self.outputs[phase].size1_out(k)))) for k in OUTPUT_NAMES}
        res = self.outputs[phase].map(t.size)(t[None, :], X.T, self.p_value)  # p: one column, broadcast
        return {k: np.asarray(res[i]).T for i, k in enumerate(OUTPUT_NAMES)}


def _lyapunov(sym: "_Symbolic", lay: StateLayout, comps: tuple, phase: int, outputs: tuple) -> ca.Function:
    """The Function of :meth:`ClosedLoop.lyapunov`, in the structure's symbols ``(t, x, p)``."""
    th1, th2 = ca.SX.sym("theta1", len(comps)), ca.SX.sym("theta2", len(comps))
    xs = sym.xs
    xt = outputs[OUTPUT_NAMES.index("xtilde")]
    c, ch, f = xs[lay.c], xs[lay.c_hat], xs[lay.f]
    ratio = sym.params.sigma / sym.params.nu if lay.n_edges else ca.SX(0, 1)
    V1, V2, V3 = [], [], []
    for k, comp in enumerate(comps):
        V1.append(0.5 * ca.sumsqr(ca.vertcat(*[xt[i] for i in comp])))
        V2.append(th1[k] * ca.sum1(ca.vertcat(*[f[i] for i in comp])))
        v3 = ca.SX(0)
        for q in lay.component_pairs(phase, comp):
            v3 += 0.25 * ((c[q] - th2[k]) ** 2 + ratio[q] * (ch[q] - th2[k]) ** 2)
        V3.append(v3)
    V1, V2, V3 = ca.vertcat(*V1), ca.vertcat(*V2), ca.vertcat(*V3)
    V = V1 + V2 + V3
    Vdot = ca.jtimes(V, xs, sym.flows[phase]) + ca.jacobian(V, sym.t)
    return ca.Function(f"lyapunov_{phase}", [sym.t, xs, sym.p, th1, th2], [V, Vdot, V1, V2, V3],
                       ["t", "x", "p", "theta1", "theta2"], ["V", "Vdot", "V1", "V2", "V3"])


class _Params:
    """The parameter symbols, split by name (per-pair copies of sigma and nu)."""

    def __init__(self, pl: ParameterLayout, lay: StateLayout, p: ca.SX) -> None:
        self.p = p
        self.gamma, self.mu1, self.mu2 = (p[pl.slice(k)] for k in ("gamma", "mu1", "mu2"))
        self.fbar, self.delta, self.alpha, self.beta = (p[pl.slice(k)] for k in ("fbar", "delta", "alpha", "beta"))
        # pair 2e and 2e+1 are the two directions of edge e (StateLayout)
        self.sigma = ca.vertcat(*[p[pl.slice("sigma").start + k // 2] for k in range(2 * lay.n_edges)])
        self.nu = ca.vertcat(*[p[pl.slice("nu").start + k // 2] for k in range(2 * lay.n_edges)])
        self.refs = [[p[j] for j in range(pl.reference(i).start, pl.reference(i).stop)]
                     for i in range(lay.n_agents)]
        # a_ij per phase and undirected edge, when the graph is data (a superset); else built in
        self.a = [p[pl.weights(k)] for k in range(pl.weight_phases)]
        # a generic mechanism's parameters (model/mechanism.py), 1 or n entries each
        self.mech = {}
        for key, _ in pl.mechanism:
            sl = pl.mechanism_parameter(key)
            self.mech[key] = [p[j] for j in range(sl.start, sl.stop)]


def _references(sc: Scenario, t: ca.SX, P: _Params) -> ca.SX:
    return ca.vertcat(*[ref.to_casadi(t, P.refs[i]) for i, ref in enumerate(sc.references)])


def _terms(sc: Scenario, lay: StateLayout, t: ca.SX, xs: ca.SX, me: ca.SX, adjacency: np.ndarray,
           P: _Params) -> _Terms:
    """The terms with ``a_ij`` built in: only the phase's edges appear (no superset)."""
    n = sc.n_agents
    z, c, ch, xh = xs[lay.z], xs[lay.c], xs[lay.c_hat], xs[lay.x_hat]
    mu = P.mu1 * ca.exp(-P.mu2 * t)
    x = z + _references(sc, t, P)
    e = xh - x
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
        eta.append(P.alpha[i] * direct - P.beta[i] * gain * ca.fabs(e[i]))
        eta_l.append(P.alpha[i] * direct - P.beta[i] * gain * me[i] * e[i])
    if lay.n_edges:
        cdot = q - P.sigma * (c - ch)
        chatdot = P.nu * (c - ch)
    else:
        cdot = chatdot = ca.SX(0, 1)
    return _Terms(x, e, q, u, ca.vertcat(*eta), ca.vertcat(*eta_l), cdot, chatdot)


def _weighted_terms(sc: Scenario, lay: StateLayout, t: ca.SX, xs: ca.SX, me: ca.SX, a: ca.SX, P: _Params) -> _Terms:
    """The terms with ``a_ij`` (one symbol per superset edge) as inputs, eqs. (3), (6), (8).

    Written per undirected edge ``(i, j)``: ``d = x_hat_i - x_hat_j``, its ratio
    ``d / (|d| + mu)`` and ``q = a d^2 / (|d| + mu)`` are shared by both
    directions (``q_ij = q_ji``; the ratio changes sign), so a superset edge
    costs one division, not two.  An inactive edge (``a = 0``) gives ``q = 0``
    and no input or triggering term; its gains still follow the
    sigma-modification of eqs. (8), (9), which feeds nothing else.

    Both directed copies of an edge's gains are stored (the layout is the
    per-graph build's), but their flows are computed once, from the ``(i, j)``
    copy: ``c_ij(0) = c_ji(0)`` (one value per edge) and the flows are equal,
    so the copies are equal -- bit for bit in the per-graph build too, where
    ``q_ij`` and ``q_ji`` are the same operations on ``d`` and ``-d``.  The
    step then needs no stage values of the ``(j, i)`` copies (the superset's
    per-step cost, benchmarks/bench_superset.py).  The cost: symmetry of the
    gains (``thm1.invariants``) holds here by construction, not as a result.
    """
    n = sc.n_agents
    z, c, ch, xh = xs[lay.z], xs[lay.c], xs[lay.c_hat], xs[lay.x_hat]
    mu = P.mu1 * ca.exp(-P.mu2 * t)
    x = z + _references(sc, t, P)
    e = xh - x
    q, cdot, chatdot = [], [], []
    u, direct, gain = [ca.SX(0)] * n, [ca.SX(0)] * n, [ca.SX(0)] * n
    for k, (i, j) in enumerate(lay.edges):
        d = xh[i] - xh[j]
        ratio = d / (ca.fabs(d) + mu)
        qe = a[k] * (d * ratio)
        ac = a[k] * c[2 * k]   # pair 2k is (i, j); c_ji = c_ij, see above
        u[i], u[j] = u[i] - ac * ratio, u[j] + ac * ratio
        direct[i], direct[j] = direct[i] + qe, direct[j] + qe
        gain[i], gain[j] = gain[i] + ac, gain[j] + ac
        gap = c[2 * k] - ch[2 * k]
        cd, chd = qe - P.sigma[2 * k] * gap, P.nu[2 * k] * gap
        q, cdot, chatdot = q + [qe, qe], cdot + [cd, cd], chatdot + [chd, chd]
    q = ca.vertcat(*q) if q else ca.SX(0, 1)
    eta = ca.vertcat(*[P.alpha[i] * direct[i] - P.beta[i] * gain[i] * ca.fabs(e[i]) for i in range(n)])
    eta_l = ca.vertcat(*[P.alpha[i] * direct[i] - P.beta[i] * gain[i] * me[i] * e[i] for i in range(n)])
    cdot = ca.vertcat(*cdot) if cdot else ca.SX(0, 1)
    chatdot = ca.vertcat(*chatdot) if chatdot else ca.SX(0, 1)
    return _Terms(x, e, q, ca.vertcat(*u), eta, eta_l, cdot, chatdot)


def _flow(sc: Scenario, tm: _Terms, xs: ca.SX, lay: StateLayout, locked_min: ca.SX | None, P: _Params) -> ca.SX:
    """Eqs. (2), (5), (8), (9) stacked; ``x_hat`` is constant between events."""
    z = xs[lay.z]
    zdot = -P.gamma * z + tm.u
    eta = tm.eta if locked_min is None else tm.eta_locked
    mins = ca.fmin(eta, 0) if locked_min is None else locked_min
    fdot = mins - P.delta
    return ca.vertcat(zdot, tm.cdot, tm.chatdot, fdot, ca.SX.zeros(sc.n_agents))


def _rbar(n: int, r: ca.SX, comps: tuple) -> ca.SX:
    out = [None] * n
    for comp in comps:
        avg = ca.sum1(ca.vertcat(*[r[i] for i in comp])) / len(comp)
        for i in comp:
            out[i] = avg
    return ca.vertcat(*out)


@dataclass(frozen=True, eq=False)
class _Symbolic:
    """The closed loop of one structure, in ``(t, x, m, p)``; shared by all scenarios of that structure."""

    t: ca.SX
    xs: ca.SX
    m: ca.SX
    p: ca.SX
    params: _Params     # p split by name
    locked: tuple       # per phase: mode-locked flow
    switches: tuple     # per phase: (e, eta locked)
    flows: tuple        # per phase: the true flow
    terms: tuple        # per phase: the _Terms the outputs are made of
    r: ca.SX
    rdot: ca.SX
    mu: ca.SX
    guards: ca.SX
    jumps: tuple
    flow_fns: tuple     # per phase: Function (t, x, p) -> dx/dt of the true flow
    phase_guards: tuple  # per phase: the guards when they read the phase's edges (else None entries)
    #: per phases' components: (outputs, Functions (t, state, p) -> OUTPUT_NAMES) of each phase;
    #: one entry per structure without a superset, one per set of components with one
    outputs: dict = field(default_factory=dict)
    #: Functions derived from these expressions by later layers (V, its derivatives,
    #: dr/dt, the verification kernel), built on first use and kept per structure.
    derived: dict = field(default_factory=dict)


#: Symbolic closed loops of the structures built in this process (a sweep
#: builds each structure once, whatever the number of parameter values).
_STRUCTURES: collections.OrderedDict = collections.OrderedDict()
_STRUCTURES_MAX = 8


def _symbolic(sc: Scenario, pl: ParameterLayout) -> _Symbolic:
    key = structure_key(sc)
    if key in _STRUCTURES:
        _STRUCTURES.move_to_end(key)
        return _STRUCTURES[key]
    n, lay, mech = sc.n_agents, sc.layout, sc.mechanism
    # only the paper's dynamic trigger has kinks in its flow (|e_i|, min{eta_i, 0}) to lock modes on
    locking = mech.law is Law.PAPER and mech.trigger is Trigger.DYNAMIC
    t, xs, m, p = ca.SX.sym("t"), ca.SX.sym("x", lay.size), ca.SX.sym("m", 2 * n if locking else 0), pl.symbols()
    P = _Params(pl, lay, p)
    me, meta = (m[:n], m[n:]) if locking else (ca.SX.zeros(n), None)
    r = _references(sc, t, P)
    rdot = ca.jacobian(r, t)
    mu = P.mu1 * ca.exp(-P.mu2 * t)
    locked, switches, flows, terms, pguards, names0 = [], [], [], [], [], None
    for k in range(len(sc.phases)):
        if lay.weighted:
            tm = _weighted_terms(sc, lay, t, xs, me, P.a[k], P)
        else:
            tm = _terms(sc, lay, t, xs, me, lay.adjacency[k], P)
        if mech.gains is Gains.FIXED:
            tm = dataclasses.replace(tm, cdot=ca.SX.zeros(tm.cdot.shape), chatdot=ca.SX.zeros(tm.chatdot.shape))
        terms.append(tm)
        if locking:
            locked.append(_flow(sc, tm, xs, lay, (1 - meta) / 2 * tm.eta_locked, P))
            switches.append(ca.vertcat(tm.e, tm.eta_locked))
            flows.append(_flow(sc, tm, xs, lay, None, P))
            pguards.append(None)
            continue
        names = _agent_names(sc, lay, k, tm, t, xs, mu, P)
        names0 = names0 or names
        zdot = -P.gamma * xs[lay.z] + tm.u
        if mech.law is Law.GENERIC:
            fdot, g = generic_law.state_flow(mech, names, t, n), generic_law.guards(mech, names, t, n)
        else:  # the static trigger: broadcast when eta_i <= 0; the f_i slot is unused
            fdot, g = ca.SX.zeros(n), tm.eta
        flow = ca.vertcat(zdot, tm.cdot, tm.chatdot, fdot, generic_law.x_hat_flow(mech, zdot, rdot, n))
        locked.append(flow)
        flows.append(flow)
        switches.append(None)
        pguards.append(g)
    x_now = xs[lay.z] + r
    if locking:
        jumps = []
        for i in range(n):
            xp = ca.SX(xs)
            xp[lay.x_hat.start + i] = x_now[i]
            xp[lay.f.start + i] = P.fbar[i]
            jumps.append(xp)
        guards = xs[lay.f]
    else:
        jumps = generic_law.jumps(mech, names0, xs, x_now, lay, t)
        guards = pguards[0]
    flow_fns = tuple(ca.Function(f"flow_{k}", [t, xs, p], [flows[k]], ["t", "x", "p"], ["dxdt"])
                     for k in range(len(flows)))
    sym = _Symbolic(t, xs, m, p, P, tuple(locked), tuple(switches), tuple(flows), tuple(terms), r, rdot, mu,
                    guards, tuple(jumps), flow_fns, tuple(pguards))
    _STRUCTURES[key] = sym
    while len(_STRUCTURES) > _STRUCTURES_MAX:
        _STRUCTURES.popitem(last=False)
    return sym


def _agent_names(sc: Scenario, lay: StateLayout, k: int, tm: _Terms, t: ca.SX, xs: ca.SX, mu: ca.SX,
                 P: _Params) -> list:
    """Per agent, the bindings of a mechanism's names in phase ``k`` (:func:`.generic_law.agent_names`)."""
    a_pairs = [P.a[k][q // 2] for q in range(2 * lay.n_edges)] if lay.weighted else lay.adjacency[k]
    return [generic_law.agent_names(i, xs, lay, tm, t, mu, a_pairs, P, sc.mechanism) for i in range(sc.n_agents)]


def build_closed_loop(scenario: Scenario) -> ClosedLoop:
    """Build the closed loop of eqs. (1)-(9) for ``scenario``.

    Notes
    -----
    Flow (between events, ``x_hat`` constant): eqs. (2), (3), (5), (6), (8),
    (9).  Guards: ``f_i`` (eq. 7, an event when ``f_i <= 0``).  Jump of agent
    ``i``: ``x_hat_i <- x_i(t)`` (so ``e_i <- 0``) and ``f_i <- fbar_i`` (eq. 5).
    The kinks of ``|e_i|`` and ``min{eta_i, 0}`` are switching functions, so
    the integrator steps onto them rather than across.  The expressions take
    the parameters as the input ``p`` (:mod:`.pvector`) and are shared by every
    scenario of the same :func:`~.pvector.structure_key`; this closed loop's
    ``system.p_value`` holds ``scenario``'s values.
    """
    sc = scenario
    n, lay = sc.n_agents, sc.layout
    pl = ParameterLayout.of(sc)
    pv = pl.values(sc)
    sym = _symbolic(sc, pl)
    t, xs, p = sym.t, sym.xs, sym.p
    phases = tuple(FlowPhase(float(ph.start), sym.locked[k], sym.switches[k], f"phase {k + 1} (t >= {ph.start:g} s)",
                             sym.phase_guards[k]) for k, ph in enumerate(sc.phases))
    mech = sc.mechanism
    names, f0 = lay.names(), sc.parameters.fbar
    if mech.law is Law.GENERIC:
        f0 = generic_law.initial_state(mech, dict(sc.mechanism_values), n)
        label = mech.state.name if mech.state is not None else "unused"
        names = tuple(f"{label}[{s[2:]}" if s.startswith("f[") else s for s in names)
    switch_names = (tuple([f"e[{i + 1}]" for i in range(n)] + [f"eta[{i + 1}]" for i in range(n)])
                    if sym.m.numel() else ())
    system = HybridSystem(
        name=sc.name, t=t, x=xs, m=sym.m, phases=phases, guards=sym.guards, jumps=sym.jumps,
        x0=lay.pack(sc.z0, sc.c0, sc.c_hat0, f0, np.asarray(sc.z0) + _r0(sc)),
        t_final=float(sc.t_final), state_names=names,
        guard_names=tuple(f"agent {i + 1}" for i in range(n)),
        switch_names=switch_names,
        p=p, p_value=pv, p_names=pl.names(sc.edges), structure=structure_key(sc))
    comps = tuple(lay.components(k) for k in range(len(sc.phases)))
    outputs, output_fns = _outputs(sym, comps)
    return ClosedLoop(sc, lay, system, t, xs, p, sym.flow_fns, output_fns, comps, pl, sym, outputs)


def _outputs(sym: _Symbolic, comps: tuple) -> tuple:
    """The named outputs of each phase and their Functions, for the phases' components ``comps``.

    ``rbar`` (hence ``xtilde``) averages over each component, which a superset
    leaves to the active edges: kept per set of components.
    """
    if comps not in sym.outputs:
        n, (t, xs, p) = sym.guards.numel(), (sym.t, sym.xs, sym.p)
        outs = []
        for k, tm in enumerate(sym.terms):
            rbar = _rbar(n, sym.r, comps[k])
            outs.append((tm.x, tm.x - rbar, rbar, sym.r, sym.rdot, tm.e, tm.u, tm.eta, tm.q, sym.mu))
        fns = tuple(ca.Function(f"outputs_{k}", [t, xs, p], list(o), ["t", "state", "p"], list(OUTPUT_NAMES))
                    for k, o in enumerate(outs))
        sym.outputs[comps] = (tuple(outs), fns)
    return sym.outputs[comps]


def _r0(sc: Scenario) -> np.ndarray:
    """References at t = 0, so that x_hat(0) = x(0): every agent broadcasts at t = 0."""
    t = ca.SX.sym("t")
    r = ca.vertcat(*[ref.to_casadi(t) for ref in sc.references])
    return np.asarray(ca.Function("r0", [t], [r])(0.0)).reshape(-1)
