"""etdac.verification: constants, every check on a passing and a failing case, the report."""

from __future__ import annotations

import copy
import dataclasses
import json
import math
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from etdac.integrators.hybrid import simulate
from etdac.model.closed_loop import build_closed_loop
from etdac.model.scenario import Bounds, paper_scenario, scenario_from_dict
from etdac.verification import Status, Tolerance, VerifySettings, verify
from etdac.verification.constants import BoundSource, proof_constants
from etdac.verification.context import build_context
from etdac.verification.samples import lobatto
from etdac.verification.theorem1 import jump_nonincrease

PROOF_IDS = tuple(f"proof.eq{k}" for k in range(17, 26))


# -- helpers -----------------------------------------------------------------
def small(n: int, edges, t_final: float = 1.0, bounds: dict | None = None, phases=None) -> dict:
    data = {
        "name": "small", "agents": n, "t_final": t_final, "seed": 1,
        "parameters": {"gamma": 1.0, "mu1": 1.0, "mu2": 0.01, "fbar": 10.0, "delta": 1.0, "alpha": 0.01,
                       "beta": 100.0, "sigma": 5.0, "nu": 5.0},
        "references": {"r": [f"{i + 1}*sin(0.{i + 1}*t)" for i in range(n)]},
        "initial": {"z": [float(i) for i in range(n)], "c": 60.0, "c_hat": 50.0},
        "topology": phases or [{"from": 0.0, "edges": [list(e) for e in edges]}],
    }
    if bounds:
        data["bounds"] = bounds
    return data


def perturbed(sc, **params):
    """``sc`` with parameters that break an assumption (bypassing validation on purpose)."""
    p = copy.copy(sc.parameters)
    for k, v in params.items():
        object.__setattr__(p, k, v)
    out = copy.copy(sc)
    object.__setattr__(out, "parameters", p)
    return out


def with_bounds(sc, eps1, eps2):
    out = copy.copy(sc)
    object.__setattr__(out, "bounds", Bounds(eps1, eps2))
    return out


def run(sc, x0_edit=None, **options):
    cl = build_closed_loop(sc)
    system = cl.system
    if x0_edit is not None:
        x0 = system.x0.copy()
        x0_edit(cl.layout, x0)
        system = dataclasses.replace(system, x0=x0)
    sol = simulate(system)
    return sol, cl, verify(sol, cl, **options)


def status(report, cid) -> Status:
    return report.get(cid).status


@pytest.fixture(scope="module")
def paper():
    sc = paper_scenario().with_t_final(0.3)
    return run(sc)


@pytest.fixture(scope="module")
def short():
    return paper_scenario().with_t_final(0.1)


# -- constants -----------------------------------------------------------------
@pytest.mark.parametrize("n", [3, 5, 8])
def test_lambda2_of_path_and_ring(n):
    path = scenario_from_dict(small(n, [(i, i + 1) for i in range(1, n)], bounds={"eps1": 9.0, "eps2": 7.0}))
    ring = scenario_from_dict(small(n, [(i, i % n + 1) for i in range(1, n + 1)], bounds={"eps1": 9.0, "eps2": 7.0}))
    for sc, want in ((path, 2 * (1 - math.cos(math.pi / n))), (ring, 2 * (1 - math.cos(2 * math.pi / n)))):
        (c,), = proof_constants(sc, ((tuple(range(n)),),))
        assert c.lambda2 == pytest.approx(want, rel=1e-12)
        eps_bar = math.sqrt(n) / want * (1.0 * 9.0 + 7.0)
        assert c.eps_bar == pytest.approx(eps_bar, rel=1e-12)
        assert (c.theta1, c.theta2) == pytest.approx((1 + 2 * eps_bar, 2 + 6 * eps_bar), rel=1e-12)
        assert c.mu_bar1 == pytest.approx(eps_bar * n ** 2 * 1.0, rel=1e-12)
        assert c.eps1_source is BoundSource.SCENARIO and c.theta_admissible and c.applicable


def test_constants_per_component_estimated_and_singleton():
    phases = [{"from": 0.0, "edges": [[1, 2], [2, 3]]}, {"from": 0.5, "edges": [[1, 2]]}]
    sc = scenario_from_dict(small(3, None, phases=phases))
    cl = build_closed_loop(sc)
    consts = proof_constants(sc, cl.components)
    pair, single = consts[1]
    assert pair.agents == (0, 1) and pair.lambda2 == pytest.approx(2.0)
    # eps estimated over the component's own agents: |r_1| <= 1, |r_2| <= 2 on [0, 1]
    assert pair.eps1_source is BoundSource.ESTIMATED and "estimated" in pair.note
    t = np.linspace(0, 1, 20001)
    assert pair.eps1 == pytest.approx(np.abs(2 * np.sin(0.2 * t)).max(), rel=1e-12)
    assert pair.eps2 == pytest.approx(np.abs(0.4 * np.cos(0.2 * t)).max(), rel=1e-12)
    assert single.agents == (2,) and single.lambda2 == 0.0 and not single.applicable
    assert single.eps_bar == 0.0 and single.mu_bar1 == 0.0 and "lambda2 = 0" in single.note
    report = verify(simulate(cl.system), cl)
    assert status(report, "thm1.flow_inequality") is Status.PASS
    assert "connected" in report.notes[0]


def test_theta_override_recorded_not_refused(short):
    (c,), = proof_constants(short, ((tuple(range(8)),),), theta1=1.0)
    assert c.theta1 == 1.0 and not c.theta_admissible
    with pytest.raises(ValueError, match="theta2"):
        proof_constants(short, ((tuple(range(8)),),), theta2=-1.0)


def test_lobatto_integrates_polynomials_exactly():
    x, w = lobatto(5)
    assert x[0] == 0.0 and x[-1] == 1.0
    for k in range(8):
        assert (w * x ** k).sum() == pytest.approx(1 / (k + 1), rel=1e-13)


# -- the paper scenario, short horizon --------------------------------------------
def test_paper_statuses(paper):
    _, _, rep = paper
    for cid in ("thm1.flow_inequality", "thm1.integrated_bound", "thm1.invariants", "thm2.min_interval_bound",
                *PROOF_IDS):
        assert status(rep, cid) is Status.PASS, rep.get(cid).reason
        assert rep.get(cid).points > 0
    for cid in ("thm1.convergence", "thm1.gain_convergence"):
        assert status(rep, cid) is Status.INCONCLUSIVE and "too short" in rep.get(cid).reason


def test_jumps_increase_V_by_theta1_fbar(paper):
    sol, _, rep = paper
    r = rep.get("thm1.jump_nonincrease")
    assert r.status is Status.FAIL and r.points == sum(len(j.guards) > 0 for j in sol.jumps)
    th1 = rep.constants[0][0].theta1
    dV = np.array([e["dV"] for e in r.details["events"]])
    n_fired = np.array([len(e["agents"]) for e in r.details["events"]])
    np.testing.assert_allclose(dV, th1 * 10.0 * n_fired, rtol=1e-6)
    assert r.margin == pytest.approx(-dV.max())


def test_jump_nonincrease_passes_on_hand_made_jumps(paper):
    sol, cl, _ = paper
    ctx = build_context(sol, cl, VerifySettings())
    J = ctx.jumps
    down = dataclasses.replace(J, V_after=J.V_before - 1.0)
    r = jump_nonincrease(dataclasses.replace(ctx, jumps=down))
    assert r.status is Status.PASS and r.margin == pytest.approx(1.0)


def test_vdot_matches_finite_difference_of_V(paper):
    sol, cl, rep = paper
    lyap = cl.lyapunov(0)
    c = rep.constants[0][0]
    s = int(np.argmax(sol.h))
    h = 1e-6 * sol.h[s]
    for theta in (0.25, 0.5, 0.75):
        t = sol.t0[s] + theta * sol.h[s]
        x = sol.evaluate_step(s, theta)
        xp, xm = sol.evaluate_step(s, theta + h / sol.h[s]), sol.evaluate_step(s, theta - h / sol.h[s])
        Vp = float(lyap(t + h, xp, cl.p_value, c.theta1, c.theta2)[0])
        Vm = float(lyap(t - h, xm, cl.p_value, c.theta1, c.theta2)[0])
        Vdot = float(lyap(t, x, cl.p_value, c.theta1, c.theta2)[1])
        assert (Vp - Vm) / (2 * h) == pytest.approx(Vdot, rel=1e-5)


def test_table2_rows(paper):
    sol, _, rep = paper
    assert len(rep.table2) == 8
    for row in rep.table2:
        times = np.concatenate([[0.0], sol.event_times(row.agent - 1)])
        assert row.total == times.size - 1
        assert row.min == pytest.approx(np.diff(times).min())
        assert 0 < row.low <= row.min <= row.upper == 10.0
        assert row.low == pytest.approx(10.0 / (row.eta_bar + 1.0))


def test_min_interval_bound_fails_on_a_shortened_interval(paper):
    sol, cl, _ = paper
    first = sol.jumps[0]
    early = dataclasses.replace(first, t=1e-6)
    rep = verify(dataclasses.replace(sol, jumps=(early,) + sol.jumps[1:]), cl)
    r = rep.get("thm2.min_interval_bound")
    assert r.status is Status.FAIL and r.margin < 0 and r.where.agent == first.guards[0] + 1


def test_user_min_interval(paper):
    sol, cl, _ = paper
    assert status(verify(sol, cl, min_interval=1e-4), "user.min_interval") is Status.PASS
    r = verify(sol, cl, min_interval=1.0).get("user.min_interval")
    assert r.status is Status.FAIL and r.margin < 0


# -- failing cases: each built to break one assumption of the proof -------------------
@pytest.mark.parametrize("case, failing, passing", [
    ("beta", ("proof.eq17", "proof.eq19"), ()),
    ("alpha", ("proof.eq25",), ("proof.eq24",)),
    ("sigma", ("proof.eq23",), ("proof.eq22",)),
    ("bounds", ("proof.eq20", "proof.eq21"), ("proof.eq22", "proof.eq23")),
    ("theta1", ("proof.eq22",), ("proof.eq21", "proof.eq23")),
    ("theta2", ("proof.eq25",), ("proof.eq24",)),
])
def test_proof_steps_fail_when_an_assumption_breaks(short, case, failing, passing):
    options, sc = {}, short
    if case == "beta":
        sc = perturbed(short, beta=(1e-3,) * 8)        # beta_i >= 1 broken
    elif case == "alpha":
        sc = perturbed(short, alpha=(2.0,) * 8)        # alpha_i <= 1 broken
    elif case == "sigma":
        sc = perturbed(short, sigma=(-1.0,) * len(short.edges))  # sigma_ij > 0 broken
    elif case == "bounds":
        sc = with_bounds(short, 1e-3, 1e-3)            # Assumption 2 understated
    else:
        options = {case: 1.0}                          # theta below 1 + 2 eps_bar / 2 + 6 eps_bar
    _, _, rep = run(sc, **options)
    for cid in failing:
        r = rep.get(cid)
        assert r.status is Status.FAIL and r.margin < 0 and r.reason, cid
    for cid in passing:
        assert status(rep, cid) is Status.PASS, cid


def test_flow_inequality_and_integrated_bound_fail():
    sc = with_bounds(paper_scenario().with_t_final(0.3), 1e-3, 1e-3)

    def equal_gains(lay, x0):
        x0[lay.c] = 50.0
        x0[lay.c_hat] = 50.0
    _, _, rep = run(sc, equal_gains, theta2=1.0)
    for cid in ("thm1.flow_inequality", "thm1.integrated_bound", "proof.eq24"):
        r = rep.get(cid)
        assert r.status is Status.FAIL and r.margin < 0, cid
        assert r.where.t is not None and r.where.component == tuple(range(1, 9))


def test_invariants_and_eq18_fail_on_asymmetric_gains(short):
    def asym(lay, x0):
        x0[lay.c.start] += 5.0                        # c_12 != c_21
    _, _, rep = run(short, asym)
    r = rep.get("thm1.invariants")
    assert r.status is Status.FAIL and r.where.edge == (1, 2) and "c_ij = c_ji" in r.reason
    assert status(rep, "proof.eq18") is Status.FAIL


def test_gain_convergence_fails_when_c_below_c_hat(short):
    def below(lay, x0):
        x0[lay.c] = 40.0
        x0[lay.c_hat] = 50.0
    _, _, rep = run(short, below)
    r = rep.get("thm1.gain_convergence")
    assert r.status is Status.FAIL and r.margin < 0 and "decreases" in r.reason
    assert status(rep, "thm1.invariants") is Status.FAIL


# -- the report ----------------------------------------------------------------------
def test_require_and_serialisations(paper):
    _, _, rep = paper
    rep.require("thm2.min_interval_bound", "thm1.invariants")
    with pytest.raises(AssertionError, match=r"thm1.jump_nonincrease fail: margin -[0-9.e+]+ at t="):
        rep.require("thm1.jump_nonincrease")
    with pytest.raises(KeyError, match="no check"):
        rep.require("thm9.nothing")
    data = json.loads(rep.to_json())
    assert set(data) >= {"checks", "constants", "table2", "scenario"}
    for c in data["checks"]:
        assert set(c) >= {"id", "claim", "equation", "status", "margin", "where", "points"}
    assert [c["id"] for c in data["checks"]][:3] == ["thm1.flow_inequality", "thm1.jump_nonincrease",
                                                      "thm1.integrated_bound"]
    root = ET.fromstring(rep.to_junit())
    cases = root.findall("testcase")
    assert len(cases) == len(rep.checks)
    assert sum(c.find("failure") is not None for c in cases) == int(root.get("failures")) >= 1
    text = rep.table()
    assert all(cid in text for cid in rep.ids) and "Table 2" in text


def test_report_json_round_trip_and_rejects_malformed(paper):
    from etdac.verification import CHECK_IDS, VerificationReport
    _, _, rep = paper
    back = VerificationReport.from_json(rep.to_json())
    assert back.to_json() == rep.to_json()
    assert back.ids == rep.ids and set(back.ids) <= set(CHECK_IDS)
    assert back.get("thm1.jump_nonincrease").where == rep.get("thm1.jump_nonincrease").where
    assert back.table2 == rep.table2 and back.constants == rep.constants
    old = json.loads(rep.to_json())
    del old["schema"]                                   # version 1 documents are read too
    assert VerificationReport.from_dict(old).ids == rep.ids
    bad = json.loads(rep.to_json())
    bad["checks"][2]["status"] = "maybe"
    with pytest.raises(ValueError, match=r"checks\[2\].*status"):
        VerificationReport.from_dict(bad)
    bad["checks"][2] = {**old["checks"][2], "id": "thm9.nothing"}
    with pytest.raises(ValueError, match="unknown check id"):
        VerificationReport.from_dict(bad)
    with pytest.raises(ValueError, match="not valid JSON"):
        VerificationReport.from_json("{")


def test_settings_validated():
    with pytest.raises(ValueError, match="nodes"):
        VerifySettings(nodes=1)
    with pytest.raises(ValueError, match="rtol"):
        Tolerance(rtol=-1.0)


@pytest.mark.slow
def test_full_paper_run():
    sc = paper_scenario()
    sol, cl, rep = run(sc)
    assert len(rep.table2) == 8 and all(r.min is not None and r.total > 100 for r in rep.table2)
    assert len(rep.constants) == 2 and [c.agents for c in rep.constants[1]] == [(0, 1, 2, 3), (4, 5, 6, 7)]
    for cid in ("thm1.flow_inequality", "thm2.min_interval_bound", *PROOF_IDS):
        assert status(rep, cid) is Status.PASS, rep.get(cid).reason
    assert status(rep, "thm1.jump_nonincrease") is Status.FAIL
