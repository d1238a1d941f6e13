"""The paper's closed loop (eqs. 1-9): model against hand-written equations,
simulator against an independent integrator, and the scheme's invariants."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest

from etdac.integrators.baselines import NumpyClosedLoop, scipy_event_restart
from etdac.integrators.hybrid import SolverSettings, simulate
from etdac.model.closed_loop import build_closed_loop
from etdac.model.scenario import paper_scenario


EPS = np.finfo(float).eps
DEFAULT = SolverSettings()

# Section IV-A of the paper, typed in here (not read from the scenario file).
PAPER = dict(gamma=1.0, mu1=1.0, mu2=0.01, fbar=10.0, delta=1.0, alpha=0.01, beta=100.0, sigma=5.0, nu=5.0)


def paper_reference(i: int, t: float) -> float:
    """r_i = a_i sin(b_i t) (odd i), a_i cos(b_i t) (even i), a_i = i, b_i = 0.1 i; i from 1.

    ``b_i`` is ``i / 10``, the double nearest to the file's literal (``0.7``); ``0.1 * i`` is one ulp
    off for i = 3, 7, and at t ~ 20 that shifts r_i by ~1e-14, which beta * sum c * |e_i| turns into
    ~1e-10 in df_i/dt, above the flow test's rounding bound.
    """
    return i * (math.sin if i % 2 else math.cos)(i / 10 * t)


def test_scenario_matches_section_iv():
    sc = paper_scenario()
    p = sc.parameters
    assert (p.gamma, p.mu1, p.mu2) == (PAPER["gamma"], PAPER["mu1"], PAPER["mu2"])
    for key in ("fbar", "delta", "alpha", "beta"):
        assert set(getattr(p, key)) == {PAPER[key]}
    assert set(p.sigma) == {PAPER["sigma"]} and set(p.nu) == {PAPER["nu"]}
    for i in range(8):
        for t in (0.0, 0.37, 6.0, 19.5):
            assert float(sc.references[i](t)) == pytest.approx(paper_reference(i + 1, t), rel=1e-14, abs=1e-14)
    assert all(60.0 <= c <= 80.0 for c in sc.c0) and set(sc.c_hat0) == {50.0}


# --------------------------------------------------------------------------
# (a) the flow map against the paper's equations
# --------------------------------------------------------------------------

def hand_flow(sc, phase: int, t: float, y: np.ndarray):
    """Eqs. (2), (3), (5), (6), (8), (9) agent by agent, with |.|-sum scales for rounding bounds."""
    n, edges = sc.n_agents, list(sc.edges)
    active = set(sc.phases[phase].edges)
    ne = len(edges)
    z = y[:n]
    c = y[n:n + 2 * ne]
    ch = y[n + 2 * ne:n + 4 * ne]
    f = y[n + 4 * ne:n + 4 * ne + n]
    xh = y[n + 4 * ne + n:]
    del f  # f does not enter the flow
    mu = PAPER["mu1"] * math.exp(-PAPER["mu2"] * t)
    r = np.array([paper_reference(i + 1, t) for i in range(n)])
    x = z + r  # eq. (1)
    e = xh - x  # eq. (4)
    # directed pair index p of (i, j): 2 k for edges[k] = (i, j), 2 k + 1 for (j, i)
    pair = {}
    for k, (i, j) in enumerate(edges):
        pair[(i, j)], pair[(j, i)] = 2 * k, 2 * k + 1
    zdot, zs = np.zeros(n), np.zeros(n)
    fdot, fs = np.zeros(n), np.zeros(n)
    cdot, cs = np.zeros(2 * ne), np.zeros(2 * ne)
    chdot, chs = np.zeros(2 * ne), np.zeros(2 * ne)
    for i in range(n):
        u, us, direct, gain = 0.0, 0.0, 0.0, 0.0
        for j in range(n):
            if (i, j) not in pair:
                continue
            p = pair[(i, j)]
            a_ij = 1.0 if (min(i, j), max(i, j)) in active else 0.0
            d = xh[i] - xh[j]
            term = a_ij * c[p] * d / (abs(d) + mu)
            u -= term  # eq. (3)
            us += abs(term)
            q = a_ij * d * d / (abs(d) + mu)
            direct += q
            gain += a_ij * c[p]
            cdot[p] = q - PAPER["sigma"] * (c[p] - ch[p])  # eq. (8)
            cs[p] = q + PAPER["sigma"] * (abs(c[p]) + abs(ch[p]))
            chdot[p] = PAPER["nu"] * (c[p] - ch[p])  # eq. (9)
            chs[p] = PAPER["nu"] * (abs(c[p]) + abs(ch[p]))
        zdot[i] = -PAPER["gamma"] * z[i] + u  # eq. (2)
        zs[i] = PAPER["gamma"] * abs(z[i]) + us
        eta = PAPER["alpha"] * direct - PAPER["beta"] * gain * abs(e[i])  # eq. (6)
        fdot[i] = min(eta, 0.0) - PAPER["delta"]  # eq. (5)
        fs[i] = PAPER["alpha"] * direct + PAPER["beta"] * gain * (abs(xh[i]) + abs(x[i])) + PAPER["delta"]
    value = np.concatenate([zdot, cdot, chdot, fdot, np.zeros(n)])
    scale = np.concatenate([zs, cs, chs, fs, np.zeros(n)])
    return value, scale


def random_states(sc, rng, count):
    n, ne = sc.n_agents, len(sc.edges)
    out = []
    for _ in range(count):
        z = rng.uniform(-5, 5, n)
        c = rng.uniform(1, 100, 2 * ne)  # directed copies deliberately unequal
        ch = rng.uniform(1, 100, 2 * ne)
        f = rng.uniform(0, 10, n)
        xh = rng.uniform(-10, 10, n)
        # a few agents with e = 0 exactly and pairs with equal broadcasts (kinks)
        t = float(rng.uniform(0, 20))
        r = np.array([paper_reference(i + 1, t) for i in range(n)])
        xh[0] = z[0] + r[0]
        xh[3] = xh[2]
        out.append((t, np.concatenate([z, c, ch, f, xh])))
    return out


@pytest.fixture(scope="module")
def model():
    sc = paper_scenario()
    return sc, build_closed_loop(sc)


def test_true_flow_equals_paper_equations(model):
    sc, cl = model
    np_loop = NumpyClosedLoop(sc)
    rng = np.random.default_rng(12345)
    for t, y in random_states(sc, rng, 40):
        for k in range(len(sc.phases)):
            want, scale = hand_flow(sc, k, t, y)
            # A few operations per term and <= 8 terms per sum: 32 eps times the
            # sum of |terms| bounds the rounding of any evaluation order.
            tol = 32 * EPS * (scale + np.abs(want))
            got = np.asarray(cl.flows[k](t, y, cl.p_value)).reshape(-1)
            assert np.all(np.abs(got - want) <= tol), (k, np.abs(got - want).max())
            other = np_loop.rhs(t, y, k)
            assert np.all(np.abs(other - want) <= tol)


def test_mode_locked_flow_equals_true_flow_with_modes_from_signs(model):
    sc, cl = model
    n = sc.n_agents
    sysm = cl.system
    # the system's expressions take the parameters as an input p (values in p_value)
    rhs = [ca.Function("r", [sysm.t, sysm.x, sysm.m, sysm.p], [p.rhs]) for p in sysm.phases]
    sw = [ca.Function("s", [sysm.t, sysm.x, sysm.m, sysm.p], [p.switches]) for p in sysm.phases]
    rng = np.random.default_rng(7)
    flips_matter = 0
    for t, y in random_states(sc, rng, 40):
        for k in range(len(sc.phases)):
            want, scale = hand_flow(sc, k, t, y)
            tol = 32 * EPS * (scale + np.abs(want))
            out = cl.evaluate_outputs(k, [t], y[None, :])
            e, eta = out["e"][0], out["eta"][0]
            m = np.concatenate([np.where(e >= 0, 1.0, -1.0), np.where(eta >= 0, 1.0, -1.0)])
            # The switching functions are (e, eta) with |e| -> m_e e: the true eta.
            s = np.asarray(sw[k](t, y, m, sysm.p_value)).reshape(-1)
            np.testing.assert_allclose(s[:n], e, rtol=0, atol=0)
            np.testing.assert_allclose(s[n:], eta, rtol=0, atol=float(tol[-2 * n:-n].max()))
            got = np.asarray(rhs[k](t, y, m, sysm.p_value)).reshape(-1)
            assert np.all(np.abs(got - want) <= tol)
            # A wrong eta-mode for an agent with eta < 0 changes its f-rate: the
            # comparison above is not vacuous.
            neg = np.flatnonzero(eta < -1.0)
            if neg.size:
                m2 = m.copy()
                m2[n + neg[0]] = 1.0
                bad = np.asarray(rhs[k](t, y, m2, sysm.p_value)).reshape(-1)
                f_index = sc.n_agents + 4 * len(sc.edges) + neg[0]
                assert abs(bad[f_index] - want[f_index]) > 0.5
                flips_matter += 1
    assert flips_matter > 0


# --------------------------------------------------------------------------
# (b) against the independent scipy event-restart integrator
# --------------------------------------------------------------------------

def _events(sol):
    return [(float(r.t), tuple(int(g) for g in r.guards)) for r in sol.jumps]


def test_agrees_with_scipy_event_restart(paper_short, scipy_short):
    """Identical event sequences and event times within 1e-8 s over 0.2 s.

    Both solvers run at rtol = atol = 1e-12, so each event time carries an
    error of ~1e-12 s from the local errors; the closed loop then amplifies
    event-time perturbations roughly 100x per 0.1 s early on (measured: two
    solves at rtol 1e-12 and 1e-13 differ by ~1e-10 s at t ~ 0.1 s and ~1e-8 s
    at t ~ 0.25 s), which is why the horizon is 0.2 s: there the issue's
    1e-8 s demand is met with margin by two correct integrators, while a
    modelling or event-location error (a missed or reordered event, a wrong
    event time by > 1e-8 s) is not.
    """
    ours = _events(paper_short.solution)
    ref = scipy_short.jumps
    assert paper_short.solution.termination.success
    assert [ag for _, ag in ours] == [tuple(ag) for _, ag in ref]
    assert len(ours) > 100  # the horizon contains a real event sequence
    dt = np.abs(np.array([t for t, _ in ours]) - np.array([t for t, _ in ref]))
    assert dt.max() <= 1e-8


@pytest.mark.slow
def test_agrees_with_tighter_scipy_over_longer_horizon():
    """0.3 s against scipy at rtol = atol = 1e-13 (~7 s for scipy).

    Past 0.2 s the ~100x-per-0.1 s amplification of event-time perturbations
    (see the 0.2 s test) makes the 1e-8 s demand of the issue a tight one: the
    reference is therefore run one decade tighter than our default settings,
    so that its own event-time errors are not what the comparison measures.
    """
    sc = paper_scenario().with_t_final(0.3)
    cl = build_closed_loop(sc)
    sol = simulate(cl.system)
    ref = scipy_event_restart(sc, rtol=1e-13, atol=1e-13)
    ours = _events(sol)
    assert [ag for _, ag in ours] == [tuple(ag) for _, ag in ref.jumps]
    dt = np.abs(np.array([t for t, _ in ours]) - np.array([t for t, _ in ref.jumps]))
    assert dt.max() <= 1e-8


# --------------------------------------------------------------------------
# (c) invariants along the run
# --------------------------------------------------------------------------
PER_STEP = 4


@pytest.fixture(scope="module")
def samples(paper_short):
    sol, cl = paper_short.solution, paper_short.closed_loop
    ts, js, xs = sol.sample(per_step=PER_STEP)
    phase = np.repeat(sol.phase, PER_STEP + 2)
    flow = np.empty_like(xs)
    outs = {}
    for k in np.unique(phase):
        sel = phase == k
        flow[sel] = np.asarray(cl.flows[k].map(int(sel.sum()))(ts[sel][None, :], xs[sel].T, cl.p_value)).T
        o = cl.evaluate_outputs(int(k), ts[sel], xs[sel])
        for key, v in o.items():
            outs.setdefault(key, np.empty((xs.shape[0], v.shape[1])))[sel] = v
    return ts, js, xs, phase, flow, outs


def test_directed_gains_stay_symmetric(paper_short, samples):
    lay = paper_short.closed_loop.layout
    _, _, xs, *_ = samples
    for sl in (lay.c, lay.c_hat):
        v = xs[:, sl]
        # q_ij = q_ji and c_ij(0) = c_ji(0): both copies obey the same ODE; only
        # evaluation order could differ, a few ulp.
        np.testing.assert_allclose(v[:, 0::2], v[:, 1::2], rtol=4 * EPS, atol=0)


def test_gain_ordering_c_above_chat_above_one(paper_short, samples):
    sc, lay = paper_short.scenario, paper_short.closed_loop.layout
    ts, _, xs, *_ = samples
    c, ch = xs[:, lay.c], xs[:, lay.c_hat]
    c0, ch0 = np.repeat(sc.c0, 2), np.repeat(sc.c_hat0, 2)
    sig_nu = np.repeat(np.asarray(sc.parameters.sigma) + np.asarray(sc.parameters.nu), 2)
    # d(c - c_hat)/dt = q - (sigma + nu)(c - c_hat) with q >= 0, so by comparison
    # c - c_hat >= (c0 - c_hat0) exp(-(sigma + nu) t); c_hat' = nu (c - c_hat) >= 0
    # so c_hat >= c_hat0 >= 1.  Global error: < 1000 steps x (rtol |c| + atol)
    # with |c| < 100 is < 1e-7.
    tol = 1e-7
    assert np.all(c - ch >= (c0 - ch0) * np.exp(-sig_nu * ts[:, None]) - tol)
    assert np.all(ch >= ch0 - tol) and np.all(ch >= 1.0)
    # and c_hat is nondecreasing along hybrid time (c, c_hat never jump)
    assert np.all(np.diff(ch, axis=0) >= -tol)


def test_triggering_function_bounds_and_decrease(paper_short, samples):
    sc, lay = paper_short.scenario, paper_short.closed_loop.layout
    ts, js, xs, phase, flow, _ = samples
    f, fdot = xs[:, lay.f], flow[:, lay.f]
    fbar, delta = np.asarray(sc.parameters.fbar), np.asarray(sc.parameters.delta)
    # f' = min(eta, 0) - delta <= -delta (eq. 5), exactly up to one rounding.
    assert np.all(fdot <= -delta * (1 - 4 * EPS))
    # 0 <= f <= fbar: f starts at fbar after each jump and decreases; the only
    # negative values are at the located event (bracket right end), at most
    # |f'| * root_tol below zero.
    assert np.all(f <= fbar * (1 + 4 * EPS))
    assert np.all(f >= -np.abs(fdot) * DEFAULT.events.root_tol - 8 * EPS * fbar)
    # Within each step the dense output of f is nonincreasing.
    per = PER_STEP + 2
    fs = f.reshape(-1, per, f.shape[1])
    assert np.all(np.diff(fs, axis=1) <= 8 * EPS * fbar)


def test_inputs_sum_to_zero_on_each_component(paper_short, samples):
    cl, lay = paper_short.closed_loop, paper_short.closed_loop.layout
    ts, js, xs, phase, flow, outs = samples
    u = outs["u"]
    for k in np.unique(phase):
        sel = phase == k
        for comp in cl.components[int(k)]:
            # sum_i u_i = -sum_(i,j) (c_ij - c_ji) d_ij / (|d_ij| + mu) = 0 as
            # c_ij = c_ji; each term is below c_ij in size.
            tol = 16 * EPS * xs[sel][:, lay.c].sum(axis=1)
            assert np.all(np.abs(u[sel][:, list(comp)].sum(axis=1)) <= tol)


def test_broadcast_state_constant_within_steps(paper_short):
    sol, lay = paper_short.solution, paper_short.closed_loop.layout
    assert np.all(sol.G[:, lay.x_hat, :] == 0.0)
    same_j = sol.j[1:] == sol.j[:-1]
    np.testing.assert_array_equal(sol.y0[1:][same_j][:, lay.x_hat], sol.y0[:-1][same_j][:, lay.x_hat])


def test_jump_records_follow_the_trigger_and_reset(paper_short):
    sc, cl, sol = paper_short.scenario, paper_short.closed_loop, paper_short.solution
    lay = cl.layout
    fbar = np.asarray(sc.parameters.fbar)
    assert sol.jumps
    from etdac.integrators.jumpstates import jump_states
    for r, x_before, x_after in zip(sol.jumps, *jump_states(sol)):
        fired = np.array([int(g) for g in r.guards])
        others = np.setdiff1d(np.arange(sc.n_agents), fired)
        k = sc.phase_at(r.t)
        fb, fa = x_before[lay.f], x_after[lay.f]
        fdot = np.asarray(cl.flows[k](r.t, x_before, cl.p_value)).reshape(-1)[lay.f]
        # eq. (7): the located agent has f <= 0, at most |f'| * bracket below;
        # co-firing agents reach 0 within the simultaneity window; the others
        # have not triggered.
        if r.t < sol.t_end:  # at t_final firings come from the window only
            assert fb[fired].min() <= 0.0
            assert fb[fired].min() >= -np.abs(fdot[fired]).max() * r.bracket - 8 * EPS * fbar.max()
        assert np.all(fb[fired] <= np.abs(fdot[fired]) * DEFAULT.events.simultaneity)
        assert np.all(fb[others] > 0.0)
        # eq. (5) reset and the broadcast: f_i = fbar_i, e_i = 0; nothing else moves.
        np.testing.assert_array_equal(fa[fired], fbar[fired])
        e_after = cl.evaluate_outputs(k, [r.t], x_after[None, :])["e"][0]
        x_now = cl.evaluate_outputs(k, [r.t], x_after[None, :])["x"][0]
        # x_hat_i = z_i + r_i(t) rounded, against z_i of the state rebuilt from the dense output (an ulp of z_i)
        scale = np.abs(x_now[fired]) + np.abs(x_after[lay.z][fired])
        assert np.all(np.abs(e_after[fired]) <= 4 * EPS * scale)
        mask = np.ones(lay.size, bool)
        mask[lay.f.start + fired] = False
        mask[lay.x_hat.start + fired] = False
        np.testing.assert_array_equal(x_after[mask], x_before[mask])
        assert set(r.where.tolist()) == set((lay.f.start + fired).tolist()) | set((lay.x_hat.start + fired).tolist())
    # Every agent broadcasts at t = 0: e(0) = 0 (no jump record is needed).
    e0 = cl.evaluate_outputs(0, [0.0], sol.x_start[None, :])["e"][0]
    assert np.all(e0 == 0.0)


# --------------------------------------------------------------------------
# (d) V' from CasADi against a finite difference along the dense output
# --------------------------------------------------------------------------

def test_lyapunov_derivative_matches_finite_difference(paper_short):
    cl, sol = paper_short.closed_loop, paper_short.solution
    k = 0
    lyap = cl.lyapunov(k)
    ncomp = len(cl.components[k])
    th1, th2 = np.full(ncomp, 2.0), np.full(ncomp, 55.0)
    # |dV/dx| |F| + |dV/dt| as the scale of V' (no cancellation allowance needed).
    V_sx = lyap(cl.t, cl.xs, cl.p_value, th1, th2)[0]
    grad = ca.Function("g", [cl.t, cl.xs], [ca.jacobian(V_sx, cl.xs), ca.jacobian(V_sx, cl.t)])
    steps = np.flatnonzero((sol.phase == k) & (sol.h > 1e-5))
    assert steps.size > 20
    for s in steps[:: max(1, steps.size // 25)]:
        h = sol.h[s]
        tm = sol.t0[s] + 0.5 * h
        dth = 1e-3  # delta = 1e-3 h inside the step: no kink (the step is one mode)
        Vp = float(lyap(tm + dth * h, sol.evaluate_step(s, 0.5 + dth), cl.p_value, th1, th2)[0])
        Vm = float(lyap(tm - dth * h, sol.evaluate_step(s, 0.5 - dth), cl.p_value, th1, th2)[0])
        fd = (Vp - Vm) / (2 * dth * h)
        x = sol.evaluate_step(s, 0.5)
        out = lyap(tm, x, cl.p_value, th1, th2)
        V, Vdot = float(out[0]), float(out[1])
        gx, gt = grad(tm, x)
        F = np.asarray(cl.flows[k](tm, x, cl.p_value)).reshape(-1)
        scale = float(np.abs(np.asarray(gx)).reshape(-1) @ np.abs(F) + abs(float(gt)))
        # Error budget of fd - V': (i) the dense output's derivative differs from
        # the flow by ~ local error / h <= 1e-12 |x| / h  (relative 1e-7 for
        # h >= 1e-5); (ii) central-difference truncation (delta/h)^2 ~ 1e-6
        # relative on the degree-7 dense polynomial; (iii) rounding eps |V| / delta.
        tol = 1e-5 * scale + 1e-12 * np.abs(x).max() / h * scale + 4 * EPS * abs(V) / (dth * h)
        assert abs(fd - Vdot) <= tol, (s, fd, Vdot, scale)


# --------------------------------------------------------------------------
# (e) the topology switch
# --------------------------------------------------------------------------

def test_topology_switch_lands_on_t6():
    # ~0.6 s on the native backend (default where a C compiler exists), ~12 s
    # on the Python loop.
    sc = paper_scenario().with_t_final(6.2)
    cl = build_closed_loop(sc)
    sol = simulate(cl.system)
    assert sol.termination.success
    first = np.flatnonzero(sol.phase == 1)
    assert first.size
    s = int(first[0])
    assert sol.t0[s] == 6.0  # bit-exact start of the second topology
    assert abs(sol.t0[s - 1] + sol.h[s - 1] - 6.0) <= np.spacing(6.0)
    assert np.all(sol.phase[: s] == 0)
    assert np.all(sol.t0[sol.phase == 0] + sol.h[sol.phase == 0] <= 6.0 + np.spacing(6.0))
    # After the switch the two rings are separate systems: sum u = 0 on each.
    ts, _, xs = sol.sample(per_step=2)
    ph = np.repeat(sol.phase, 4)
    u = cl.evaluate_outputs(1, ts[ph == 1], xs[ph == 1])["u"]
    for comp in cl.components[1]:
        assert np.all(np.abs(u[:, list(comp)].sum(axis=1)) <= 16 * EPS * xs[ph == 1][:, cl.layout.c].sum(axis=1))
    assert len(cl.components[1]) == 2
