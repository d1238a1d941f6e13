"""Table 1's "no global information" (issue 18 item 5): the structural locality analysis.

The paper's law reads, per agent, only its own states, its neighbours'
broadcast values and its own and its edges' parameters (eqs. (1)-(9)); a law
changed by hand to read one more thing is flagged with exactly that thing.
Neighbour sets are computed here from the scenario's topology phases, not
from the layout the analysis reads.
"""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from etdac.model.closed_loop import build_closed_loop
from etdac.model.rules import RULES
from etdac.model.scenario import load_scenario, paper_scenario_data, scenario_from_dict
from etdac.verification.locality import (Locality, LocalityResult, Offence, Part, locality, rule_locality,
                                         system_locality)

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def paper():
    return build_closed_loop(load_scenario(ROOT / "scenarios" / "paper.toml"))


@pytest.fixture(scope="module")
def rings():
    return build_closed_loop(load_scenario(ROOT / "scenarios" / "paper-rings.toml"))


def neighbours(scenario, phase=None) -> list:
    """Neighbours (0-based) of each agent in one topology phase, or in any phase (None)."""
    phases = scenario.phases if phase is None else [scenario.phases[phase]]
    out = [set() for _ in range(scenario.n_agents)]
    for ph in phases:
        for i, j in ph.edges:
            out[i].add(j)
            out[j].add(i)
    return out


def state(cl, name: str) -> ca.SX:
    return cl.system.x[cl.system.state_names.index(name)]


def param(cl, name: str) -> ca.SX:
    return cl.system.p[cl.system.p_names.index(name)]


def with_system(cl, **changes):
    return dataclasses.replace(cl, system=dataclasses.replace(cl.system, **changes))


def with_guard(cl, agent: int, extra: ca.SX):
    """``cl`` with ``extra`` added to the guard of ``agent`` (0-based)."""
    g = ca.SX(cl.system.guards)
    g[agent] = g[agent] + extra
    return with_system(cl, guards=g)


def with_flow(cl, phase: int, row: str, extra: ca.SX):
    """``cl`` with ``extra`` added to the flow of state ``row`` in ``phase`` (0-based)."""
    ph = cl.system.phases[phase]
    rhs = ca.SX(ph.rhs)
    k = cl.system.state_names.index(row)
    rhs[k] = rhs[k] + extra
    phases = list(cl.system.phases)
    phases[phase] = dataclasses.replace(ph, rhs=rhs)
    return with_system(cl, phases=tuple(phases))


def with_jump(cl, agent: int, row: str, value: ca.SX):
    """``cl`` whose jump of ``agent`` sets state ``row`` to ``value``."""
    J = ca.SX(cl.system.jumps[agent])
    J[cl.system.state_names.index(row)] = value
    jumps = list(cl.system.jumps)
    jumps[agent] = J
    return with_system(cl, jumps=tuple(jumps))


def only(result: LocalityResult) -> str:
    assert result.verdict is Locality.NONLOCAL
    assert len(result.offences) == 1, [str(o) for o in result.offences]
    assert result.evidence == str(result.offences[0])
    return str(result.offences[0])


# --------------------------------------------------------------------------
# The paper's law is local
# --------------------------------------------------------------------------
@pytest.mark.parametrize("which", ["paper", "rings"])
def test_the_papers_law_is_local(which, request):
    cl = request.getfixturevalue(which)
    assert len(cl.scenario.phases) == 2
    result = locality(cl)
    assert result.verdict is Locality.LOCAL
    assert result.offences == () and result.evidence == "local" and result.per_agent == {}


def test_the_papers_rules_name_no_global_quantity():
    rules = [(r.condition, tuple(re.findall(r"[A-Za-z_][A-Za-z0-9_]*", r.condition))) for r in RULES.values()]
    assert any("alpha_i" in names for _, names in rules)  # the names are the paper's, indexed by i
    assert rule_locality(rules).verdict is Locality.LOCAL


# --------------------------------------------------------------------------
# A deliberately non-local law is flagged with exactly its offending dependency
# --------------------------------------------------------------------------
def test_a_guard_reading_a_non_neighbours_state_is_flagged(paper):
    assert 4 not in neighbours(paper.scenario)[0]   # agents 1 and 5 are never linked
    result = locality(with_guard(paper, 0, state(paper, "z[5]")))
    assert only(result) == "agent 1's guard reads z[5] (agent 5's state)"
    o = result.offences[0]
    assert (o.part, o.agent, o.symbol, o.writes) == (Part.GUARD, 0, "z[5]", False)
    assert result.per_agent == {1: (str(o),)}


def test_a_neighbours_state_other_than_its_broadcast_is_not_local(paper):
    # agent 2 is agent 1's neighbour: its x_hat is broadcast, its z and f are not
    assert 1 in neighbours(paper.scenario)[0]
    assert locality(with_guard(paper, 0, state(paper, "x_hat[2]"))).verdict is Locality.LOCAL
    assert only(locality(with_guard(paper, 0, state(paper, "f[2]")))) == "agent 1's guard reads f[2] (agent 2's state)"
    assert only(locality(with_guard(paper, 0, state(paper, "c[2,1]")))) == \
        "agent 1's guard reads c[2,1] (agent 2's state)"
    assert locality(with_guard(paper, 0, state(paper, "c[1,2]") * state(paper, "c_hat[1,3]"))).verdict \
        is Locality.LOCAL   # agent 1's own copies of its gains


def test_broadcast_values_are_allowed_exactly_from_neighbours(paper):
    """Every guard against every broadcast value: local iff the two agents are linked in some phase (or equal)."""
    sc = paper.scenario
    nb = neighbours(sc)
    for i in range(sc.n_agents):
        for j in range(sc.n_agents):
            result = locality(with_guard(paper, i, state(paper, f"x_hat[{j + 1}]")))
            if j == i or j in nb[i]:
                assert result.verdict is Locality.LOCAL, (i, j)
            else:
                assert only(result) == (f"agent {i + 1}'s guard reads x_hat[{j + 1}] (agent {j + 1}'s broadcast "
                                        f"value; not a neighbour of agent {i + 1} in any phase)")


def test_neighbours_come_from_the_scenarios_graph(paper, rings):
    # agent 4 is agent 1's neighbour on the rings (1-2-3-4-1), not on the identified graph
    assert 3 in neighbours(rings.scenario)[0] and 3 not in neighbours(paper.scenario)[0]
    assert locality(with_guard(rings, 0, state(rings, "x_hat[4]"))).verdict is Locality.LOCAL
    assert locality(with_guard(paper, 0, state(paper, "x_hat[4]"))).verdict is Locality.NONLOCAL


def test_a_flow_reading_a_neighbours_broadcast_counts_in_its_own_phase_only(paper):
    # the link 2-7 works in phase 1 only (the paper: "only during the first 6 s")
    assert 6 in neighbours(paper.scenario, 0)[1] and 6 not in neighbours(paper.scenario, 1)[1]
    xh7 = state(paper, "x_hat[7]")
    assert locality(with_flow(paper, 0, "z[2]", xh7)).verdict is Locality.LOCAL
    label = paper.system.phases[1].label
    assert only(locality(with_flow(paper, 1, "z[2]", xh7))) == (
        f"agent 2's flow of z[2] in {label} reads x_hat[7] (agent 7's broadcast value; "
        "not a neighbour of agent 2 in topology phase 2)")
    # a guard holds in every phase: a neighbour of some phase is enough
    assert locality(with_guard(paper, 1, xh7)).verdict is Locality.LOCAL


def test_a_flow_reading_another_agents_internal_variable_is_flagged(paper):
    label = paper.system.phases[0].label
    result = locality(with_flow(paper, 0, "f[1]", state(paper, "f[4]")))
    assert only(result) == f"agent 1's flow of f[1] in {label} reads f[4] (agent 4's state)"
    # a gain's flow is its owner's: c[2,1] belongs to agent 2
    result = locality(with_flow(paper, 0, "c[2,1]", state(paper, "c[1,2]")))
    assert only(result) == f"agent 2's flow of c[2,1] in {label} reads c[1,2] (agent 1's state)"


def test_a_jump_reading_a_non_neighbours_broadcast_is_flagged(paper):
    J = paper.system.jumps[0]
    row = paper.system.state_names.index("x_hat[1]")
    neighbour = with_jump(paper, 0, "x_hat[1]", J[row] + 0.5 * state(paper, "x_hat[3]"))
    assert locality(neighbour).verdict is Locality.LOCAL
    far = with_jump(paper, 0, "x_hat[1]", J[row] + 0.5 * state(paper, "x_hat[6]"))
    assert only(locality(far)) == ("agent 1's jump of x_hat[1] reads x_hat[6] (agent 6's broadcast value; "
                                   "not a neighbour of agent 1 in any phase)")


def test_a_jump_that_resets_another_agent_is_flagged(paper):
    result = locality(with_jump(paper, 0, "f[4]", param(paper, "fbar[4]")))
    assert [str(o) for o in result.offences] == [
        "agent 1's jump writes f[4] (agent 4's state)",
        "agent 1's jump of f[4] reads fbar[4] (a parameter of agent 4)",
    ]
    assert [o.writes for o in result.offences] == [True, False]
    assert result.evidence == "agent 1's jump writes f[4] (agent 4's state) (and 1 more offending dependency)"


def test_parameters_of_own_edges_are_local_others_are_not(paper):
    assert locality(with_guard(paper, 0, param(paper, "sigma[1-2]") + param(paper, "r[1].c[2]"))).verdict \
        is Locality.LOCAL
    assert only(locality(with_guard(paper, 0, param(paper, "sigma[5-6]")))) == \
        "agent 1's guard reads sigma[5-6] (a parameter of edge 5-6, not agent 1's)"
    assert only(locality(with_guard(paper, 0, param(paper, "r[2].c[1]")))) == \
        "agent 1's guard reads r[2].c[1] (a parameter of agent 2)"
    assert locality(with_guard(paper, 0, param(paper, "gamma") * param(paper, "mu2"))).verdict is Locality.LOCAL


def with_scalar(cl, name: str, value: float):
    """``cl`` with one more scalar parameter ``name``, added to agent 1's guard."""
    s = cl.system
    extra = ca.SX.sym(name)
    changed = with_system(cl, p=ca.vertcat(s.p, extra), p_value=np.append(s.p_value, value),
                          p_names=s.p_names + (name,))
    return with_guard(changed, 0, extra)


def test_a_global_scalar_is_flagged_and_unknown_scalars_need_declaring(paper):
    assert only(locality(with_scalar(paper, "lambda2", 0.3))) == \
        "agent 1's guard reads lambda2 (a global quantity: the algebraic connectivity lambda_2 of the graph)"
    # a global quantity stays global even when declared a design constant
    assert locality(with_scalar(paper, "n_agents", 8.0), shared=("gamma", "n_agents")).verdict is Locality.NONLOCAL
    h = with_scalar(paper, "h", 0.1)
    assert only(locality(h)) == \
        "agent 1's guard reads h (a scalar that is not one of the shared design constants gamma, mu1, mu2)"
    assert locality(h, shared=("gamma", "mu1", "mu2", "h")).verdict is Locality.LOCAL


def test_a_switching_function_reading_another_agents_mode_is_flagged(paper):
    s, n = paper.system, paper.scenario.n_agents
    ph = s.phases[0]
    sw = ca.SX(ph.switches)
    sw[n + 2] = sw[n + 2] * s.m[3]   # eta_3's switching function, times agent 4's lock of |e_4|
    changed = with_system(paper, phases=(dataclasses.replace(ph, switches=sw),) + s.phases[1:])
    assert only(locality(changed)) == \
        f"agent 3's switching function eta[3] in {ph.label} reads m[4] (agent 4's mode, the lock of e[4])"


def with_internal_variable(cl, reads_from: int):
    """``cl`` with one more state per agent, ``chi[i]``, whose flow reads ``chi[reads_from(i)]`` (Girard's form).

    ``chi_i' = -chi_i + e_i^2 - chi_k`` with ``k = reads_from(i)``; the jump of agent i resets ``chi_i`` to 0.
    """
    s, n = cl.system, cl.scenario.n_agents
    chi = ca.SX.sym("chi", n)
    x = ca.vertcat(s.x, chi)
    e = s.phases[0].switches[:n]
    flow = ca.vertcat(*[-chi[i] + e[i] ** 2 - chi[reads_from(i)] for i in range(n)])
    phases = tuple(dataclasses.replace(ph, rhs=ca.vertcat(ph.rhs, flow)) for ph in s.phases)
    jumps = []
    for i, J in enumerate(s.jumps):
        reset = ca.SX(chi)
        reset[i] = 0
        jumps.append(ca.vertcat(J, reset))
    return with_system(cl, x=x, phases=phases, jumps=tuple(jumps), x0=np.append(s.x0, np.zeros(n)),
                       state_names=s.state_names + tuple(f"chi[{i + 1}]" for i in range(n)))


def test_states_a_mechanism_adds_belong_to_the_agent_their_name_gives(paper):
    n = paper.scenario.n_agents
    assert locality(with_internal_variable(paper, lambda i: i)).verdict is Locality.LOCAL
    result = locality(with_internal_variable(paper, lambda i: (i + 1) % n))
    assert len(result.offences) == n * len(paper.system.phases)
    label = paper.system.phases[0].label
    assert result.per_agent[1][0] == f"agent 1's flow of chi[1] in {label} reads chi[2] (agent 2's state)"
    assert result.per_agent[n][0] == f"agent {n}'s flow of chi[{n}] in {label} reads chi[1] (agent 1's state)"


def test_a_law_without_events_is_analysed_by_its_flow(paper):
    # no guards and no jumps (continuous communication): the flows and switching functions remain
    quiet = with_system(paper, guards=ca.SX(0, 1), jumps=(), guard_names=())
    assert locality(quiet).verdict is Locality.LOCAL
    label = quiet.system.phases[0].label
    assert only(locality(with_flow(quiet, 0, "z[1]", state(quiet, "z[2]")))) == \
        f"agent 1's flow of z[1] in {label} reads z[2] (agent 2's state)"
    with pytest.raises(ValueError, match="3 guards for 8 agents"):
        locality(with_system(paper, guards=paper.system.guards[:3], jumps=paper.system.jumps[:3], guard_names=()))


# --------------------------------------------------------------------------
# What a structural analysis sees
# --------------------------------------------------------------------------
def test_the_analysis_is_structural(paper):
    z5 = state(paper, "z[5]")
    # CasADi simplifies these when it builds them: the dependency is not in the expression graph
    cancelled = [0 * z5, z5 - z5, z5 / z5 - 1, ca.sin(z5) ** 2 + ca.cos(z5) ** 2 - 1]
    for expr in cancelled:
        assert ca.is_equal(expr, ca.SX(0))
        assert locality(with_guard(paper, 0, expr)).verdict is Locality.LOCAL
    # ... what is zero only by an identity SX does not apply, or only for a value, is a dependency
    delta1 = param(paper, "delta[1]")
    kept = [(z5 + 1) ** 2 - z5 ** 2 - 2 * z5 - 1, (delta1 - delta1 ** 2 / delta1) * z5,
            ca.floor(z5) * 0.5, ca.if_else(z5 > 0, 1, 2)]   # the last two: zero derivative almost everywhere
    for expr in kept:
        assert only(locality(with_guard(paper, 0, expr))) == "agent 1's guard reads z[5] (agent 5's state)"
    # no value enters: the verdict holds whatever p is
    zeroed = with_system(paper, p_value=np.zeros_like(paper.system.p_value))
    assert locality(zeroed).verdict is Locality.LOCAL
    assert locality(with_guard(zeroed, 0, param(paper, "sigma[5-6]") * z5)).verdict is Locality.NONLOCAL


# --------------------------------------------------------------------------
# A superset build is analysed as its per-graph build
# --------------------------------------------------------------------------
def test_a_superset_is_dropped_first():
    d = paper_scenario_data()
    d["graph"] = {"superset": "all-pairs"}
    cl = build_closed_loop(scenario_from_dict(d))
    assert cl.layout.weighted
    raw = system_locality(cl.system, cl.layout)
    # the superset build computes the (j, i) copy's flow from the (i, j) copy (closed_loop._weighted_terms)
    label = cl.system.phases[0].label
    assert f"agent 2's flow of c[2,1] in {label} reads c[1,2] (agent 1's state)" in map(str, raw.offences)
    assert locality(cl).verdict is Locality.LOCAL


# --------------------------------------------------------------------------
# Parameter rules
# --------------------------------------------------------------------------
def test_a_rule_naming_a_global_quantity_is_flagged():
    result = rule_locality([("fbar_i > 0", ("fbar_i",)), ("eps_i < 1/lambda2", ("eps_i", "lambda2"))])
    assert only(result) == ("parameter rule 'eps_i < 1/lambda2' names lambda2 "
                            "(a global quantity: the algebraic connectivity lambda_2 of the graph)")
    for name, what in [("n", "the number of agents"), ("n_agents", "the number of agents"),
                       ("dmax", "the maximum degree of the graph"), ("max_degree", "the maximum degree of the graph"),
                       ("n_edges", "the number of edges of the graph")]:
        assert only(rule_locality([(f"h <= 1/{name}", ("h", name))])) == \
            f"parameter rule 'h <= 1/{name}' names {name} (a global quantity: {what})"
    assert rule_locality([("alpha >= beta", ("alpha", "beta"))]).verdict is Locality.LOCAL


def test_a_rule_naming_another_agents_parameter_is_flagged():
    own = [("alpha_i >= beta_i", ("alpha_i", "beta_i")), ("sigma_ij = sigma_ji", ("sigma_ij", "sigma_ji")),
           ("c_hat_ij(0) >= 1", ("c_hat_ij",)), ("fbar[i] > delta[i]", ("fbar[i]", "delta[i]")),
           ("mu1 > 0", ("mu1",)), ("h_i <= 1/d_i", ("h_i", "d_i"))]   # d_i, agent i's own degree, is local
    assert rule_locality(own).verdict is Locality.LOCAL
    for name in ("fbar_j", "fbar[3]", "sigma_jk", "sigma[2-7]"):
        result = rule_locality([(f"alpha_i < {name}", ("alpha_i", name))])
        assert result.offences[0].symbol == name and len(result.offences) == 1
        assert "another agent's or edge's parameter" in result.evidence


def test_expression_and_rule_results_combine(paper):
    expr = locality(with_guard(paper, 0, state(paper, "z[5]")))
    rules = rule_locality([("h < 1/lambda2", ("h", "lambda2"))])
    both = expr.combined(rules)
    assert both.verdict is Locality.NONLOCAL
    assert [o.part for o in both.offences] == [Part.GUARD, Part.RULE]   # agents first, rules last
    assert both.evidence.endswith("(and 1 more offending dependency)")
    assert locality(paper).combined(rule_locality([])).verdict is Locality.LOCAL


def test_results_are_validated():
    o = Offence(Part.GUARD, 0, "", "", "z[5]", "agent 5's state")
    with pytest.raises(ValueError):
        LocalityResult(Locality.LOCAL, (o,), "local")
    with pytest.raises(ValueError):
        LocalityResult(Locality.NONLOCAL, (o,), "something else")
    with pytest.raises(ValueError):
        Offence(Part.RULE, 0, "x > 0", "", "x", "?")
    with pytest.raises(TypeError):
        rule_locality([("fbar > 0", "fbar")])   # names must be a collection, not one string
