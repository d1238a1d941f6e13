"""The graph as run-time data: a declared superset makes the phases' a_ij entries of p.

Checked here: the file form and its errors; that the structure key (hence the
symbolic model and the compiled library) ignores the active edges; that the
mathematics of an inactive pair is that of eqs. (3), (6), (8), (9) with
a_ij = 0 (no input, no triggering term, no direct adaptation; the
sigma-modification of its own gains only); that a superset run gives the
events of the per-graph build of the same graph; that components, lambda_2,
V and the proof's constants follow the active edges; and that three graphs
run on one compiled library with no compiler call for the second and third, and that every check
of Theorems 1 and 2 gives the per-graph run's verdict.
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import casadi as ca
import networkx as nx
import numpy as np
import pytest

from conftest import SHORT_T
from etdac.integrators import native
from etdac.integrators.hybrid import Backend, SolverSettings, simulate
from etdac.model.closed_loop import build_closed_loop
from etdac.model.errors import ScenarioError
from etdac.model.pvector import ParameterLayout, structure_key
from etdac.model.scenario import paper_scenario_data, scenario_from_dict
from etdac.verification.constants import proof_constants

RINGS = [(0, 1), (1, 2), (2, 3), (0, 3), (4, 5), (5, 6), (6, 7), (4, 7)]
CROSS = [(1, 6), (3, 4)]
#: Three graphs on the paper's two subgroups (0-based), each with the cross links in phase 1 only.
GRAPHS = {
    "rings": RINGS,
    "complete": [(i, j) for g in (range(4), range(4, 8)) for i in g for j in g if i < j],
    "paths_and_star": [(0, 1), (1, 2), (2, 3), (4, 5), (4, 6), (4, 7)],
}


def superset_data(t_switch: float = 0.1) -> dict:
    """The paper's file with ``[graph] superset = "all-pairs"`` and the link failure moved to ``t_switch``."""
    d = paper_scenario_data()
    d["graph"] = {"superset": "all-pairs"}
    d["topology"][1]["from"] = t_switch
    return d


def phases_of(graph) -> list:
    return [list(graph) + CROSS, list(graph)]


@pytest.fixture(scope="module")
def base():
    return scenario_from_dict(superset_data()).with_t_final(SHORT_T)


def test_all_pairs_and_explicit_supersets_are_read():
    sc = scenario_from_dict(superset_data())
    assert sc.superset == sc.edges == tuple((i, j) for i in range(8) for j in range(i + 1, 8))
    d = superset_data()
    used = sorted({tuple(sorted(e)) for ph in d["topology"] for e in ph["edges"]})   # the phases' edges, 1-based
    assert (1, 5) not in used
    d["graph"] = {"superset": [list(e) for e in used] + [[1, 5]]}
    sc = scenario_from_dict(d)
    assert len(sc.edges) == len(used) + 1 and (0, 4) in sc.edges and (0, 4) not in sc.phases[0].edges
    assert scenario_from_dict(sc.to_dict()) == sc       # the file form keeps the superset
    plain = scenario_from_dict(paper_scenario_data())
    assert plain.superset is None and ParameterLayout.of(plain).weight_phases == 0


@pytest.mark.parametrize("graph, field", [
    ({"superset": [[1, 2], [2, 3]]}, "topology[1].edges"),       # the phases' edges are not inside it
    ({"superset": "every-pair"}, "graph.superset"),
    ({"superset": [[1, 9]]}, "graph.superset[1][2]"),
    ({"superset": "all-pairs", "extra": 1}, "graph.extra"),
])
def test_bad_supersets_name_the_field(graph, field):
    d = superset_data()
    d["graph"] = graph
    with pytest.raises(ScenarioError) as err:
        scenario_from_dict(d)
    assert err.value.field == field


def test_with_edges_keeps_the_structure_and_the_draws(base):
    variant = base.with_edges(phases_of(GRAPHS["complete"]))
    assert variant.phases[0].edges == tuple(sorted(GRAPHS["complete"] + CROSS))
    assert (variant.c0, variant.z0, variant.edges) == (base.c0, base.z0, base.edges)
    assert structure_key(variant) == structure_key(base)
    assert build_closed_loop(variant).system.phases[0].rhs is build_closed_loop(base).system.phases[0].rhs
    # the superset and the number of phases are the structure
    assert structure_key(variant.with_t_final(0.05)) != structure_key(base)    # one phase left
    assert structure_key(variant.without_superset()) != structure_key(base)
    with pytest.raises(ScenarioError) as err:
        base.with_edges([[(0, 1)], [(0, 8)]])
    assert err.value.field == "topology[2].edges"
    with pytest.raises(ScenarioError) as err:
        base.with_edges([[(0, 1)]])
    assert err.value.field == "topology"
    with pytest.raises(ScenarioError) as err:
        base.without_superset().with_edges(phases_of(RINGS))
    assert err.value.field == "graph.superset"


def test_inactive_pairs_feed_nothing_and_keep_only_their_sigma_modification(base):
    """Eqs. (3), (6), (8), (9) with a_ij = 0, from the expressions themselves (exact derivatives)."""
    sc = base.with_edges(phases_of(GRAPHS["paths_and_star"]))
    cl = build_closed_loop(sc)
    lay, sysm = cl.layout, cl.system
    rng = np.random.default_rng(3)
    # one gain value per edge for both directions, as every trajectory has (c_ij(0) = c_ji(0), equal flows)
    m_edges = len(sc.edges)
    x = lay.pack(rng.uniform(-3, 3, 8), rng.uniform(60, 80, m_edges), rng.uniform(1, 50, m_edges),
                 rng.uniform(0, 10, 8), rng.uniform(-3, 3, 8))
    m = rng.choice([-1.0, 1.0], sysm.n_modes)
    for k in range(len(sc.phases)):
        active = lay.adjacency[k].astype(bool)
        inactive = np.flatnonzero(~active)
        assert inactive.size == 2 * (len(sc.edges) - len(sc.phases[k].edges))
        gains = np.concatenate([lay.c.start + inactive, lay.c_hat.start + inactive])
        rhs = sysm.phases[k].rhs
        F = ca.Function("F", [sysm.t, sysm.x, sysm.m, sysm.p], [rhs, ca.jacobian(rhs, sysm.x),
                                                               ca.jacobian(sysm.phases[k].switches, sysm.x)])
        f, J, S = (np.asarray(v) for v in F(0.05, x, m, sysm.p_value))
        f = f.ravel()
        others = np.setdiff1d(np.arange(lay.size), gains)
        # nothing but the inactive gains themselves depends on them: not z, f, u, eta, nor another gain
        assert np.all(J[np.ix_(others, gains)] == 0.0) and np.all(S[:, gains] == 0.0)
        sigma, nu = lay.per_pair(sc.parameters.sigma), lay.per_pair(sc.parameters.nu)
        gap = x[lay.c][inactive] - x[lay.c_hat][inactive]
        np.testing.assert_allclose(f[lay.c.start + inactive], -sigma[inactive] * gap, rtol=4e-16, atol=0)
        np.testing.assert_allclose(f[lay.c_hat.start + inactive], nu[inactive] * gap, rtol=4e-16, atol=0)


def _states(exact, superset, rng) -> tuple:
    """A state of the per-graph build and the same state in the superset model, whose gains of pairs the
    per-graph build lacks are random (one value per edge for both directions, as on every trajectory)."""
    le, ls = exact.layout, superset.layout
    z, f, xh = rng.uniform(-3, 3, 8), rng.uniform(0, 10, 8), rng.uniform(-3, 3, 8)
    c, ch = rng.uniform(60, 80, len(le.edges)), rng.uniform(1, 50, len(le.edges))
    cs, chs = rng.uniform(60, 80, len(ls.edges)), rng.uniform(1, 50, len(ls.edges))
    where = {e: k for k, e in enumerate(ls.edges)}
    for k, e in enumerate(le.edges):
        cs[where[e]], chs[where[e]] = c[k], ch[k]
    return le.pack(z, c, ch, f, xh), ls.pack(z, cs, chs, f, xh)


@pytest.mark.parametrize("name", list(GRAPHS))
def test_components_lambda2_and_V_follow_the_active_edges(base, name):
    sc = base.with_edges(phases_of(GRAPHS[name]))
    exact = sc.without_superset()
    cs, ce = build_closed_loop(sc), build_closed_loop(exact)
    for k, ph in enumerate(sc.phases):
        g = nx.Graph(ph.edges)
        g.add_nodes_from(range(8))
        assert cs.components[k] == tuple(sorted(tuple(sorted(c)) for c in nx.connected_components(g)))
    consts, reference = proof_constants(sc, cs.components), proof_constants(exact, ce.components)
    for k, phase in enumerate(consts):
        for cc, ref in zip(phase, reference[k]):
            sub = nx.Graph([e for e in sc.phases[k].edges if e[0] in cc.agents and e[1] in cc.agents])
            assert cc.lambda2 == pytest.approx(nx.algebraic_connectivity(sub, method="lanczos", tol=1e-12), abs=1e-9)
            assert (cc.agents, cc.lambda2, cc.theta1, cc.theta2, cc.mu_bar1) == (
                ref.agents, ref.lambda2, ref.theta1, ref.theta2, ref.mu_bar1)
    rng = np.random.default_rng(5)
    for k in range(len(sc.phases)):
        th = [np.array([c.theta1 for c in consts[k]]), np.array([c.theta2 for c in consts[k]])]
        for _ in range(3):   # V and its derivative do not see the inactive pairs' gains
            x_exact, x_sup = _states(ce, cs, rng)
            ve = [np.asarray(v).ravel() for v in ce.lyapunov(k)(0.05, x_exact, ce.p_value, *th)]
            vs = [np.asarray(v).ravel() for v in cs.lyapunov(k)(0.05, x_sup, cs.p_value, *th)]
            for a, b in zip(vs, ve):
                np.testing.assert_allclose(a, b, rtol=1e-13, atol=1e-12)


def _events(sc, backend: Backend):
    log = simulate(build_closed_loop(sc).system, SolverSettings(backend=backend)).jumps
    return np.array([j.t for j in log]), [j.guards for j in log]


@pytest.mark.parametrize("name", list(GRAPHS))
def test_superset_run_gives_the_per_graph_events(base, name):
    """Same guards in the same order, times within 1e-8 s up to SHORT_T (conftest: what two solves of one
    closed loop at rtol 1e-12 can be asked to share).  The step sequences differ (the error norm runs over
    the superset's extra gains), so equality to round-off is not to be expected."""
    sc = base.with_edges(phases_of(GRAPHS[name]))
    t_sup, g_sup = _events(sc, Backend.PYTHON)
    t_ex, g_ex = _events(sc.without_superset(), Backend.PYTHON)
    assert g_sup == g_ex and len(g_sup) > 3 * sc.n_agents
    assert np.max(np.abs(t_sup - t_ex)) < 1e-8
    assert any(t > sc.phases[1].start for t in t_sup)   # both phases were run


@pytest.mark.skipif(native.compiler() is None, reason="needs a C compiler")
def test_three_graphs_run_on_one_compiled_library(tmp_path):
    """Empty cache: the first graph builds the superset's library, the second and third call no compiler."""
    log, cc = tmp_path / "cc.log", tmp_path / "cc"
    cc.write_text(f"#!/bin/sh\necho \"$@\" >> '{log}'\nexec '{native.compiler()}' \"$@\"\n")
    cc.chmod(0o755)
    env = dict(os.environ, CC=str(cc), ETDAC_CACHE=str(tmp_path / "cache"), ETDAC_CFLAGS="-O0")
    script = textwrap.dedent(f"""
        import sys, pathlib
        sys.path.insert(0, {str(os.path.dirname(__file__))!r})
        from test_graph_data import GRAPHS, phases_of, superset_data
        from etdac.integrators.hybrid import Backend, SolverSettings, simulate
        from etdac.model.closed_loop import build_closed_loop
        from etdac.model.scenario import scenario_from_dict
        base = scenario_from_dict(superset_data(0.01)).with_t_final(0.02)
        log = pathlib.Path(sys.argv[1])
        for name in sys.argv[2:]:
            sol = simulate(build_closed_loop(base.with_edges(phases_of(GRAPHS[name]))).system,
                           SolverSettings(backend=Backend.NATIVE))
            assert sol.termination.success and len(sol.jumps) >= 8, sol.termination
            print(name, log.read_text().count(chr(10)) if log.exists() else 0)
    """)
    counts = []
    for names in (["rings"], ["complete", "paths_and_star"]):   # a second process: the cached build
        proc = subprocess.run([sys.executable, "-c", script, str(log), *names], env=env, capture_output=True,
                              text=True, timeout=900)
        assert proc.returncode == 0, proc.stderr[-2000:]
        counts += [int(line.split()[1]) for line in proc.stdout.split("\n") if line.strip()]
    assert counts == [1, 1, 1], counts
    assert len([p for p in (tmp_path / "cache").iterdir() if p.suffix == ".so"]) == 1


def test_report_names_the_superset_and_its_unused_edges(base):
    from etdac.reports.context import _superset_note
    assert _superset_note(base.without_superset()) is None
    note = _superset_note(base.with_edges(phases_of(GRAPHS["paths_and_star"])))
    assert "superset of 28 edges" in note and "superset's 20 edges that no phase uses" in note


def test_superset_run_is_judged_like_the_per_graph_run(base, monkeypatch):
    """Every check of Theorems 1 and 2 gives the same verdict on the superset run as on the per-graph
    run of the same graph; margins agree as the trajectories do (event times within 1e-8 s of 0.2 s,
    so 1e-6 relative leaves room for the different sample points of the two step sequences)."""
    from etdac.integrators.settings import Record, Recording
    from etdac.verification import verify
    monkeypatch.setenv("ETDAC_VERIFY_KERNEL", "casadi")   # the VM: no compiler for two kernels
    sc = base.with_edges(phases_of(GRAPHS["paths_and_star"]))
    reports = []
    for s in (sc, sc.without_superset()):
        cl = build_closed_loop(s)
        sol = simulate(cl.system, SolverSettings(backend=Backend.PYTHON, recording=Recording(Record.DENSE)))
        reports.append(verify(sol, cl))
    sup, exact = reports
    assert [c.id for c in sup.checks] == [c.id for c in exact.checks]
    for a, b in zip(sup.checks, exact.checks):
        assert a.status == b.status, a.id
        assert (a.margin is None) == (b.margin is None), a.id
        if a.margin is not None:
            assert abs(a.margin - b.margin) <= 1e-6 * max(1.0, abs(b.margin)), (a.id, a.margin, b.margin)
