"""Scenario files: the paper's scenario, resolution, round trips and validation."""

from __future__ import annotations

import copy
import dataclasses
import json
import math
import re
import tomllib
from pathlib import Path

import numpy as np
import pytest

from etdac.model.errors import ExpressionError, ScenarioError
from etdac.model.scenario import (
    Bounds,
    Parameters,
    Scenario,
    TopologyPhase,
    edge_label,
    load_scenario,
    paper_scenario,
    scenario_from_dict,
)

ROOT = Path(__file__).resolve().parents[1]
PAPER_FILES = (ROOT / "etdac" / "data" / "paper.toml", ROOT / "scenarios" / "paper.toml")
#: The rings we assumed for Fig. 2 before the network was identified from Table 2 (docs/identify.md).
RINGS_FILE = ROOT / "scenarios" / "paper-rings.toml"


def rings_scenario() -> Scenario:
    return load_scenario(RINGS_FILE)


def paper_dict() -> dict:
    return tomllib.loads(PAPER_FILES[0].read_text(encoding="utf-8"))


def small_dict() -> dict:
    """Four agents on a path 1-2-3-4; link 2-3 fails at t = 5."""
    return {
        "name": "small",
        "agents": 4,
        "t_final": 10.0,
        "seed": 1,
        "parameters": {
            "gamma": 1.0, "mu1": 1.0, "mu2": 0.01, "fbar": 10.0, "delta": 1.0,
            "alpha": 0.01, "beta": 100.0, "sigma": 5.0, "nu": 5.0,
        },
        "references": {"r": ["sin(t)", "cos(t)", "2", "t/10"]},
        "initial": {"z": [0.0, 1.0, -1.0, 2.0], "c": 60.0, "c_hat": 50.0},
        "topology": [
            {"from": 0.0, "edges": [[1, 2], [2, 3], [3, 4]]},
            {"from": 5.0, "edges": [[1, 2], [3, 4]]},
        ],
    }


def rejects(data, field: str, problem: str = "", error=ScenarioError):
    """``data`` must raise ``error`` whose one-line message starts with ``field``."""
    pattern = "^" + re.escape(field) + ": " + (".*" + problem if problem else "")
    with pytest.raises(error, match=pattern) as info:
        scenario_from_dict(data)
    assert "\n" not in str(info.value)
    assert info.value.field == field
    return info.value


def mutated(base, path, value, *, delete=False):
    data = copy.deepcopy(base)
    target = data
    for key in path[:-1]:
        target = target[key]
    if delete:
        del target[path[-1]]
    else:
        target[path[-1]] = value
    return data


# -- the paper's scenario ---------------------------------------------------------
@pytest.mark.parametrize("which", ["identified", "rings"])
def test_paper_scenario_matches_section_iv(which):
    s = paper_scenario() if which == "identified" else rings_scenario()
    assert (s.name, s.n_agents, s.seed) == ({"identified": "paper", "rings": "paper-rings"}[which], 8, 0)
    p = s.parameters
    assert (p.gamma, p.mu1, p.mu2) == (1.0, 1.0, 0.01)
    assert p.fbar == (10.0,) * 8 and p.delta == (1.0,) * 8
    assert p.alpha == (0.01,) * 8 and p.beta == (100.0,) * 8
    ne = len(s.edges)
    assert p.sigma == (5.0,) * ne and p.nu == (5.0,) * ne
    assert len(s.phases) == 2
    assert [ph.start for ph in s.phases] == [0.0, 6.0]
    assert s.phase_components(0) == (tuple(range(8)),)
    assert s.phase_components(1) == ((0, 1, 2, 3), (4, 5, 6, 7))
    assert set(s.phases[0].edges) - set(s.phases[1].edges) == {(1, 6), (3, 4)}  # links 2-7 and 4-5
    assert all(-5 <= z <= 5 for z in s.z0)
    assert all(60 <= c <= 80 for c in s.c0) and s.c_hat0 == (50.0,) * ne
    assert (s.bounds.eps1, s.bounds.eps2) == (8.0, 6.4)


def test_rings_are_the_former_default_and_differ_from_the_identified_one_only_in_network_and_horizon():
    r, s = rings_scenario(), paper_scenario()
    assert r.t_final == 20.0 and len(r.edges) == 10
    assert r.phases[1].edges == ((0, 1), (0, 3), (1, 2), (2, 3), (4, 5), (4, 7), (5, 6), (6, 7))
    assert r.parameters.gamma == s.parameters.gamma and r.parameters.fbar == s.parameters.fbar
    assert r.references == s.references and r.z0 == s.z0 and r.bounds == s.bounds
    assert r.phases[1].edges != s.phases[1].edges


def test_paper_references_are_i_sin_or_cos_of_0_1_i_t():
    s = paper_scenario()
    ts = np.linspace(0.0, 20.0, 201)
    for i, r in enumerate(s.references, 1):
        wave = np.sin if i % 2 else np.cos
        np.testing.assert_allclose(r(ts), i * wave(0.1 * i * ts), rtol=1e-12, atol=1e-12)


def test_paper_notes_state_the_identified_topology_and_z_range():
    notes = " ".join(paper_scenario().notes)
    assert "Fig. 2" in notes and "identified" in notes and "identify-fig2" in notes and "2-7" in notes
    assert "distance" in notes and "[-5, 5] is ours" in notes
    rings = " ".join(rings_scenario().notes)
    assert "1-2-3-4-1" in rings and "5-6-7-8-5" in rings and "2-7" in rings
    text = PAPER_FILES[0].read_text(encoding="utf-8")
    comments = "\n".join(line for line in text.splitlines() if line.lstrip().startswith("#"))
    assert "Fig. 2" in comments and "missing" in comments and "[-5, 5]" in comments


def test_both_paper_files_are_identical_and_load_the_same():
    assert PAPER_FILES[0].read_bytes() == PAPER_FILES[1].read_bytes()
    assert load_scenario(PAPER_FILES[1]) == paper_scenario()


def test_phase_at_is_right_continuous():
    s = paper_scenario()
    assert [s.phase_at(t) for t in (0.0, 5.999999, 6.0, 6.5, s.t_final, 100.0)] == [0, 0, 1, 1, 1, 1]
    for bad in (-1e-9, math.nan):
        with pytest.raises(ValueError):
            s.phase_at(bad)
    assert s.phase_interval(0) == (0.0, 6.0) and s.phase_interval(1) == (6.0, s.t_final)
    with pytest.raises(IndexError):
        s.phase_interval(2)


def test_layout_adjacency_marks_active_links_on_both_directed_pairs():
    s = paper_scenario()
    a = s.layout.adjacency  # (phase, directed pair): a_ij of eqs. (3), (6), (8)
    assert a.shape == (2, 2 * len(s.edges)) and np.all(a[0] == 1.0)
    assert np.array_equal(a[:, 0::2], a[:, 1::2])  # a_ij = a_ji
    inactive = [edge_label(e) for e, on in zip(s.edges, a[1, 0::2]) if not on]
    assert inactive == ["2-7", "4-5"]
    assert s.layout.components(1) == ((0, 1, 2, 3), (4, 5, 6, 7))
    assert [s.layout.phase_at(t) for t in (0.0, 5.999999, 6.0, 20.0)] == [0, 0, 1, 1]


# -- random draws ---------------------------------------------------------------------
def test_draws_follow_the_documented_order():
    s = paper_scenario()
    rng = np.random.default_rng(0)
    np.testing.assert_array_equal(s.z0, rng.uniform(-5.0, 5.0, size=8))
    np.testing.assert_array_equal(s.c0, rng.uniform(60.0, 80.0, size=len(s.edges)))


def test_explicit_z_leaves_the_stream_to_c():
    data = paper_dict()
    data["initial"]["z"] = [0.0] * 8
    s = scenario_from_dict(data)
    np.testing.assert_array_equal(s.c0, np.random.default_rng(0).uniform(60.0, 80.0, size=len(s.edges)))


def test_same_seed_same_draws_different_seed_different_draws():
    a, b = scenario_from_dict(paper_dict()), scenario_from_dict(paper_dict())
    assert a == b and a.z0 == b.z0 and a.c0 == b.c0
    c = scenario_from_dict(mutated(paper_dict(), ["seed"], 1))
    assert c.z0 != a.z0 and c.c0 != a.c0
    assert a.content_hash() == b.content_hash() != c.content_hash()


def test_uniform_c_hat_is_drawn_after_c():
    data = mutated(paper_dict(), ["initial", "c_hat"], {"uniform": [10.0, 50.0]})
    s = scenario_from_dict(data)
    rng = np.random.default_rng(0)
    rng.uniform(size=8 + len(s.edges))   # z, then c
    np.testing.assert_array_equal(s.c_hat0, rng.uniform(10.0, 50.0, size=len(s.edges)))


def test_degenerate_uniform_range_is_constant():
    s = scenario_from_dict(mutated(small_dict(), ["initial", "z"], {"uniform": [2.0, 2.0]}))
    assert s.z0 == (2.0,) * 4


# -- equivalent forms ---------------------------------------------------------------
def test_scalar_list_and_table_forms_are_equivalent():
    base = scenario_from_dict(small_dict())
    data = small_dict()
    data["parameters"]["delta"] = [1.0, 1.0, 1.0, 1.0]
    data["parameters"]["sigma"] = {"2-1": 5.0, "2-3": 5.0, "4-3": 5}  # either order, int accepted
    data["initial"]["c"] = {"1-2": 60.0, "3-2": 60.0, "3-4": 60.0}
    data["parameters"]["gamma"] = 1
    assert scenario_from_dict(data) == base


def test_per_edge_values_follow_sorted_edge_order():
    data = mutated(small_dict(), ["parameters", "nu"], {"3-4": 3.0, "1-2": 1.0, "3-2": 2.0})
    s = scenario_from_dict(data)
    assert s.edges == ((0, 1), (1, 2), (2, 3)) and s.parameters.nu == (1.0, 2.0, 3.0)


def test_scalar_z_and_edges_in_either_order():
    data = mutated(small_dict(), ["initial", "z"], 0.5)
    data["topology"][0]["edges"] = [[2, 1], [3, 2], [4, 3]]
    s = scenario_from_dict(data)
    assert s.z0 == (0.5,) * 4 and s.phases[0].edges == ((0, 1), (1, 2), (2, 3))


def test_disconnected_phase_and_isolated_agent_are_allowed():
    data = small_dict()
    data["topology"][1]["edges"] = [[1, 2]]
    s = scenario_from_dict(data)
    assert s.phase_components(1) == ((0, 1), (2,), (3,))


def test_single_agent_without_edges():
    data = small_dict()
    data.update(agents=1)
    data["references"]["r"] = ["sin(t)"]
    data["initial"] = {"z": [1.0], "c": {}, "c_hat": 50.0}
    data["parameters"]["sigma"] = {}
    data["topology"] = [{"from": 0.0, "edges": []}]
    s = scenario_from_dict(data)
    assert s.edges == () and s.c0 == () and s.parameters.sigma == ()
    assert scenario_from_dict(s.to_dict()) == s
    assert tomllib.loads(s.to_toml()) == json.loads(json.dumps(s.to_dict()))


# -- round trips --------------------------------------------------------------------
@pytest.mark.parametrize("make", [paper_scenario, lambda: scenario_from_dict(small_dict())], ids=["paper", "small"])
def test_to_dict_round_trips_exactly(make, tmp_path):
    s = make()
    assert scenario_from_dict(s.to_dict()) == s
    assert scenario_from_dict(json.loads(json.dumps(s.to_dict()))) == s
    text = s.to_toml()
    assert scenario_from_dict(tomllib.loads(text)) == s
    path = tmp_path / "resolved.toml"
    path.write_text(text, encoding="utf-8")
    again = load_scenario(path)
    assert again == s and again.content_hash() == s.content_hash()


def test_to_dict_is_in_file_form():
    d = rings_scenario().to_dict()
    assert d["agents"] == 8 and d["topology"][1] == {
        "from": 6.0, "edges": [[1, 2], [1, 4], [2, 3], [3, 4], [5, 6], [5, 8], [6, 7], [7, 8]],
    }
    assert d["parameters"]["sigma"]["2-7"] == 5.0 and len(d["parameters"]["sigma"]) == 10
    assert d["initial"]["c_hat"] == {label: 50.0 for label in d["parameters"]["sigma"]}
    assert len(d["initial"]["z"]) == 8 and d["parameters"]["fbar"] == [10.0] * 8
    assert d["references"]["r"][1] == "2*cos(0.2*t)"


def test_toml_writer_escapes_strings():
    data = small_dict()
    data["notes"] = ['quote " backslash \\ tab \t newline \n unicode ≤ \x7f', ""]
    s = scenario_from_dict(data)
    assert scenario_from_dict(tomllib.loads(s.to_toml())) == s


def test_content_hash_is_sha256_of_the_resolved_scenario():
    s = paper_scenario()
    assert re.fullmatch(r"[0-9a-f]{64}", s.content_hash())
    assert dataclasses.replace(s, notes=()).content_hash() != s.content_hash()


# -- with_t_final ----------------------------------------------------------------
def test_with_t_final_drops_later_phases_and_keeps_values():
    s = paper_scenario()
    short = s.with_t_final(5.0)
    assert short.t_final == 5.0 and len(short.phases) == 1
    assert short.edges == s.edges and short.c0 == s.c0 and short.z0 == s.z0
    assert short.parameters == s.parameters and short.references == s.references
    assert len(s.with_t_final(6.0).phases) == 1  # a phase starting at t_final is dropped
    assert len(s.with_t_final(6.5).phases) == 2
    assert s.with_t_final(50.0).phase_interval(1) == (6.0, 50.0)
    assert scenario_from_dict(short.to_dict()) == short
    assert short.content_hash() != s.content_hash()


def test_with_t_final_drops_edges_only_later_phases_use():
    data = small_dict()
    data["topology"][1]["edges"] = [[1, 2], [1, 4]]
    data["parameters"]["sigma"] = {"1-2": 1.0, "2-3": 2.0, "3-4": 3.0, "1-4": 4.0}
    s = scenario_from_dict(data)
    short = s.with_t_final(4.0)
    assert short.edges == ((0, 1), (1, 2), (2, 3)) and short.parameters.sigma == (1.0, 2.0, 3.0)
    assert short.c0 == s.c0[:3]
    assert scenario_from_dict(short.to_dict()) == short


@pytest.mark.parametrize("t_final", [0.0, -1.0, math.inf, math.nan, "5", True])
def test_with_t_final_rejects_bad_times(t_final):
    with pytest.raises(ScenarioError, match="^t_final: "):
        paper_scenario().with_t_final(t_final)


# -- direct construction is checked too ---------------------------------------------
def test_dataclasses_are_frozen_and_validated():
    s = paper_scenario()
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.t_final = 1.0  # type: ignore[misc]
    first = re.escape(edge_label(s.edges[0]))
    with pytest.raises(ScenarioError, match=rf'^initial\.c\["{first}"\]: c\(0\) = 40 is below c_hat\(0\) = 50'):
        dataclasses.replace(s, c0=(40.0,) + s.c0[1:])
    with pytest.raises(ScenarioError, match=r"^parameters\.alpha\[2\]: .*0 < alpha_i <= 1"):
        dataclasses.replace(s.parameters, alpha=(0.5, 2.0) + (0.5,) * 6)
    with pytest.raises(ScenarioError, match=r"^edges: "):
        dataclasses.replace(s, edges=s.edges[:-1])
    with pytest.raises(ScenarioError, match=r"^topology\[2\]\.from: "):
        dataclasses.replace(s, phases=(s.phases[0], TopologyPhase(0.0, ())))
    with pytest.raises(ScenarioError, match=r"^bounds\.eps1: "):
        Bounds(eps1=-1.0)
    with pytest.raises(ScenarioError, match=r"^topology\.edges: "):
        TopologyPhase(0.0, ((1, 0),))
    assert isinstance(s.parameters, Parameters) and isinstance(s, Scenario)


# -- validation: one test per rule ----------------------------------------------
ASSUMPTIONS = [
    (["parameters", "gamma"], 0.0, "parameters.gamma", r"gamma > 0 \(eq\. \(2\)\)"),
    (["parameters", "mu1"], -1.0, "parameters.mu1", r"mu1 > 0 \(eq\. \(3\)\)"),
    (["parameters", "mu2"], 0.0, "parameters.mu2", r"mu2 > 0 \(eq\. \(3\)\)"),
    (["parameters", "fbar"], 0.0, "parameters.fbar", r"fbar_i > 0 \(eq\. \(5\)\)"),
    (["parameters", "delta"], [1.0, 1.0, -1.0, 1.0], "parameters.delta[3]", r"delta_i > 0 \(eq\. \(5\)\)"),
    (["parameters", "alpha"], 0.0, "parameters.alpha", r"0 < alpha_i <= 1 \(eq\. \(6\)\)"),
    (["parameters", "alpha"], [0.5, 1.0, 1.5, 0.5], "parameters.alpha[3]", r"0 < alpha_i <= 1"),
    (["parameters", "beta"], 0.99, "parameters.beta", r"beta_i >= 1 \(eq\. \(6\)\)"),
    (["parameters", "sigma"], 0.0, "parameters.sigma", r"sigma_ij > 0 \(eq\. \(8\)\)"),
    (["parameters", "sigma"], {"1-2": 1.0, "2-3": 0.0, "3-4": 1.0}, 'parameters.sigma["2-3"]', r"sigma_ij > 0"),
    (["parameters", "nu"], -5.0, "parameters.nu", r"nu_ij > 0 \(eq\. \(9\)\)"),
    (["initial", "c_hat"], 0.5, "initial.c_hat", r"c_hat_ij\(0\) >= 1 \(Section III-C\)"),
    (["initial", "c_hat"], {"uniform": [0.5, 2.0]}, "initial.c_hat.uniform", r"c_hat_ij\(0\) >= 1"),
    (["initial", "c"], {"uniform": [0.5, 80.0]}, "initial.c.uniform", r"c_ij\(0\) >= 1"),
    (["initial", "c"], 40.0, "initial.c", r"c\(0\) = 40 is below c_hat\(0\) = 50 on edge 1-2; the paper needs c_ij\(0\) >= c_hat_ij\(0\)"),
    (["initial", "c"], {"1-2": 60.0, "2-3": 49.0, "3-4": 60.0}, 'initial.c["2-3"]', r"below c_hat\(0\) = 50 on edge 2-3"),
    (["initial", "c"], {"uniform": [40.0, 80.0]}, "initial.c.uniform", r"low end 40 is below c_hat\(0\) = 50 .*Section III-C"),
    (["initial", "c_hat"], {"uniform": [50.0, 70.0]}, "initial.c_hat.uniform", r"high end 70 exceeds c\(0\) = 60"),
]


@pytest.mark.parametrize(("path", "value", "field", "problem"), ASSUMPTIONS, ids=[a[2] + "=" + str(a[1]) for a in ASSUMPTIONS])
def test_rejects_values_that_break_the_papers_assumptions(path, value, field, problem):
    err = rejects(mutated(small_dict(), path, value), field, problem)
    assert "breaks" in str(err) or "needs" in str(err)


def test_names_agent_in_paper_file_numbering():
    data = paper_dict()
    data["parameters"]["delta"] = [1.0, 1.0, 0.0, 1.0, 1.0, 1.0, 1.0, 1.0]
    rejects(data, "parameters.delta[3]", r"delta = 0 breaks the paper's assumption delta_i > 0 \(eq\. \(5\)\)")


def test_uniform_c_range_is_checked_against_every_c_hat():
    data = mutated(small_dict(), ["initial", "c"], {"uniform": [55.0, 80.0]})
    data["initial"]["c_hat"] = {"1-2": 50.0, "2-3": 56.0, "3-4": 50.0}
    rejects(data, "initial.c.uniform", "low end 55 is below c_hat\\(0\\) = 56 on edge 2-3")


SCHEMA = [
    # header
    (["agents"], 0, "agents", "is below 1"),
    (["agents"], 2.5, "agents", "expected an integer"),
    (["agents"], True, "agents", "expected an integer"),
    (["seed"], -1, "seed", "is below 0"),
    (["seed"], 1.0, "seed", "expected an integer"),
    (["t_final"], 0.0, "t_final", "not positive"),
    (["t_final"], math.inf, "t_final", "not a finite number"),
    (["t_final"], math.nan, "t_final", "not a finite number"),
    (["t_final"], "20", "t_final", "expected a number"),
    (["name"], "", "name", "non-empty string"),
    (["name"], "two\nlines", "name", "one printable line"),
    (["notes"], "text", "notes", "expected a list of strings"),
    (["notes"], ["ok", 3], "notes[2]", "expected a string"),
    # numbers
    (["parameters", "gamma"], True, "parameters.gamma", "expected a number, got bool"),
    (["parameters", "mu2"], math.nan, "parameters.mu2", "not a finite number"),
    (["parameters", "fbar"], "10", "parameters.fbar", "expected a number or a list of 4 numbers"),
    (["parameters", "delta"], [1.0, 1.0, 1.0], "parameters.delta", "has 3 entries but there are 4 agents"),
    (["parameters", "beta"], [100.0, None, 100.0, 100.0], "parameters.beta[2]", "expected a number"),
    # per-edge tables
    (["parameters", "sigma"], {"1-2": 5.0, "2-3": 5.0}, "parameters.sigma", r"no value for edge\(s\) 3-4"),
    (["parameters", "sigma"], {"1-2": 5.0, "2-3": 5.0, "3-4": 5.0, "1-3": 5.0}, 'parameters.sigma["1-3"]', "not an edge of any"),
    (["parameters", "nu"], {"1-2": 5.0, "2-1": 5.0, "2-3": 5.0, "3-4": 5.0}, 'parameters.nu["2-1"]', r"given twice .*nu_ij = nu_ji"),
    (["parameters", "nu"], {"1_2": 5.0}, 'parameters.nu["1_2"]', "not an edge written"),
    (["parameters", "nu"], {"1-9": 5.0}, 'parameters.nu["1-9"]', r"agent 9 does not exist \(agents are 1..4\)"),
    (["parameters", "nu"], {"2-2": 5.0}, 'parameters.nu["2-2"]', "self-loop"),
    (["initial", "c"], {"1-2": 60.0, "2-1": 60.0}, 'initial.c["2-1"]', r"c_ij\(0\) = c_ji\(0\)"),
    (["initial", "c"], [60.0, 60.0, 60.0], "initial.c", "expected a number or a per-edge table"),
    # uniform specs
    (["initial", "z"], {"uniform": [5.0, -5.0]}, "initial.z.uniform", "low end 5 exceeds high end -5"),
    (["initial", "z"], {"uniform": [5.0]}, "initial.z.uniform", r"expected \[low, high\]"),
    (["initial", "z"], {"uniform": [0.0, 1.0], "normal": 1}, "initial.z.normal", "unknown key 'normal'.*allowed keys: uniform"),
    (["initial", "c"], {"uniform": [60.0, 80.0], "seed": 1}, "initial.c.seed", "unknown key"),
    (["initial", "z"], [0.0, 1.0], "initial.z", "has 2 entries but there are 4 agents"),
    # references
    (["references", "r"], ["sin(t)", "cos(t)", "1"], "references.r", "has 3 formulas but there are 4 agents"),
    (["references", "r"], "sin(t)", "references.r", "expected a list of 4 formulas"),
    (["references", "r"], ["sin(t)", "1/t", "1", "1"], "references.r[2]", r"r_2 is inf at t = 0; Assumption 2"),
    (["references", "r"], ["sin(t)", "sqrt(t)", "1", "1"], "references.r[2]", r"dr_2/dt is inf at t = 0; Assumption 2"),
    (["references", "r"], ["sin(t)", "log(t - 20)", "1", "1"], "references.r[2]", "r_2 is nan"),
    # bounds
    (["bounds"], {"eps1": 0.5}, "bounds.eps1", r"\|r_3\| reaches 2 at t = 0, above eps1 = 0.5; Assumption 2"),
    (["bounds"], {"eps2": 0.5}, "bounds.eps2", r"\|dr_1/dt\| reaches 1 .*sup_i \|dr_i/dt\| <= eps2"),
    (["bounds"], {"eps1": -1.0}, "bounds.eps1", r"eps1 > 0 \(Assumption 2\)"),
    (["bounds"], {"eps3": 1.0}, "bounds.eps3", "allowed keys: eps1, eps2"),
    (["bounds"], 3.0, "bounds", "expected a table"),
    # unknown / missing keys
    (["gama"], 1.0, "gama", "unknown key 'gama'.*allowed keys: name, agents"),
    (["parameters", "gama"], 1.0, "parameters.gama", r"did you mean 'gamma'\?.*allowed keys: gamma, mu1, mu2"),
    (["initial", "z_hat"], 1.0, "initial.z_hat", "allowed keys: z, c, c_hat"),
    (["references", "s"], [], "references.s", "allowed keys: r"),
    (["parameters"], 1.0, "parameters", "expected a table"),
]


@pytest.mark.parametrize(("path", "value", "field", "problem"), SCHEMA, ids=[s[2] + "=" + repr(s[1])[:20] for s in SCHEMA])
def test_rejects_schema_violations(path, value, field, problem):
    rejects(mutated(small_dict(), path, value), field, problem)


MISSING = [
    (["name"], "name"),
    (["topology"], "topology"),
    (["parameters", "gamma"], "parameters.gamma"),
    (["parameters", "sigma"], "parameters.sigma"),
    (["initial", "c"], "initial.c"),
    (["references", "r"], "references.r"),
    (["topology", 0, "edges"], "topology[1].edges"),
    (["topology", 1, "from"], "topology[2].from"),
]


@pytest.mark.parametrize(("path", "field"), MISSING, ids=[m[1] for m in MISSING])
def test_rejects_missing_keys(path, field):
    err = rejects(mutated(small_dict(), path, None, delete=True), field, "is missing")
    if field == "parameters.gamma":
        assert "gamma > 0 (eq. (2))" in str(err)


def _with_topology(topology, **extra):
    data = small_dict()
    data["topology"] = topology
    data.update(extra)
    return data


TOPOLOGY = [
    ([], "topology", "has no phases"),
    ({"from": 0.0}, "topology", "expected a list"),
    ([{"from": 1.0, "edges": [[1, 2]]}], "topology[1].from", r"the first phase starts at 1, not 0\.0"),
    ([{"from": 0.0, "edges": [[1, 2]]}, {"from": 0.0, "edges": []}], "topology[2].from", "does not come after"),
    (
        [{"from": 0.0, "edges": [[1, 2]]}, {"from": 5.0, "edges": []}, {"from": 3.0, "edges": []}],
        "topology[3].from", "from = 3 does not come after the previous phase's from = 5",
    ),
    ([{"from": 0.0, "edges": [[1, 2]]}, {"from": 10.0, "edges": []}], "topology[2].from", "from = 10 is not before t_final = 10"),
    ([{"from": 0.0, "edges": [[1, 2], [2, 5]]}], "topology[1].edges[2][2]", r"agent 5 does not exist \(agents are 1..4\)"),
    ([{"from": 0.0, "edges": [[0, 2]]}], "topology[1].edges[1][1]", "is below 1"),
    ([{"from": 0.0, "edges": [[1, 2.0]]}], "topology[1].edges[1][2]", "expected an integer"),
    ([{"from": 0.0, "edges": [[1, True]]}], "topology[1].edges[1][2]", "expected an integer"),
    ([{"from": 0.0, "edges": [[3, 3]]}], "topology[1].edges[1]", r"self-loop; the paper has a_ii = 0"),
    ([{"from": 0.0, "edges": [[1, 2, 3]]}], "topology[1].edges[1]", r"expected a pair \[i, j\]"),
    ([{"from": 0.0, "edges": [[1, 2], [2, 1]]}], "topology[1].edges[2]", r"\[2, 1\] repeats topology\[1\]\.edges\[1\]; the graph is undirected \(Assumption 1\)"),
    ([{"from": 0.0, "edges": [[1, 2], [1, 2]]}], "topology[1].edges[2]", "repeats"),
    ([{"from": 0.0, "edges": "1-2"}], "topology[1].edges", r"expected a list of \[i, j\] pairs"),
    ([{"from": 0.0, "edges": [], "until": 3.0}], "topology[1].until", "allowed keys: from, edges"),
    ([{"from": "0", "edges": []}], "topology[1].from", "expected a number"),
]


@pytest.mark.parametrize(("topology", "field", "problem"), TOPOLOGY, ids=[t[1] + ":" + t[2][:20] for t in TOPOLOGY])
def test_rejects_bad_topologies(topology, field, problem):
    data = _with_topology(topology)
    # keep per-edge quantities scalar so only the topology can be at fault
    rejects(data, field, problem)


def test_keys_with_newlines_stay_on_one_line():
    err = rejects(mutated(small_dict(), ["parameters", "bad\nkey"], 1.0), "parameters.'bad\\nkey'", "unknown key")
    assert err.field == "parameters.'bad\\nkey'"


def test_huge_agent_count_fails_on_the_references_without_expanding_scalars():
    rejects(mutated(small_dict(), ["agents"], 10**12), "references.r", "has 4 formulas but there are 1000000000000 agents")


def test_rejects_non_mapping_top_level():
    with pytest.raises(ScenarioError, match="^scenario: expected a table"):
        scenario_from_dict([1, 2])  # type: ignore[arg-type]


def test_bad_reference_grammar_is_an_expression_error_naming_the_agent():
    data = mutated(small_dict(), ["references", "r"], ["sin(t)", "cos(t)", "__import__('os')", "1"])
    rejects(data, "references.r[3]", "function '__import__' is not allowed", error=ExpressionError)
    data["references"]["r"][2] = 3.0
    rejects(data, "references.r[3]", "expected a string formula", error=ExpressionError)


def test_source_is_prefixed_to_the_field():
    data = mutated(small_dict(), ["parameters", "alpha"], 2.0)
    with pytest.raises(ScenarioError, match=r"^mine\.toml: parameters\.alpha: alpha = 2 breaks"):
        scenario_from_dict(data, source="mine.toml")


# -- files -------------------------------------------------------------------------
def test_load_scenario_reports_file_problems(tmp_path):
    missing = tmp_path / "nope.toml"
    with pytest.raises(ScenarioError, match=f"^{re.escape(str(missing))}: file not found"):
        load_scenario(missing)
    with pytest.raises(ScenarioError, match="is a directory"):
        load_scenario(tmp_path)
    broken = tmp_path / "broken.toml"
    broken.write_text("name = \"x\"\nagents = = 3\n", encoding="utf-8")
    with pytest.raises(ScenarioError, match=f"^{re.escape(str(broken))}: is not valid TOML: .*line") as info:
        load_scenario(broken)
    assert "\n" not in str(info.value)
    latin = tmp_path / "latin.toml"
    latin.write_bytes(b'name = "caf\xe9"\n')
    with pytest.raises(ScenarioError, match="is not UTF-8"):
        load_scenario(latin)


def test_load_scenario_prefixes_the_path_to_field_errors(tmp_path):
    text = PAPER_FILES[0].read_text(encoding="utf-8").replace("alpha = 0.01", "alpha = 1.5")
    path = tmp_path / "bad.toml"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(ScenarioError, match=re.escape(f"{path}: parameters.alpha: alpha = 1.5 breaks")):
        load_scenario(path)
