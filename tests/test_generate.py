"""The scenario generator (``etdac.model.generate``) and ``etdac scenario generate``."""

from __future__ import annotations

import argparse
import contextlib
import io
import math
import subprocess
import sys
import time

import networkx as nx
import numpy as np
import pytest

from etdac.model.errors import InputError
from etdac.model.generate import GraphKind, generate_scenario, random_geometric_edges, rgg_radius
from etdac.model.scenario import load_scenario, scenario_from_dict

RING, RGG = GraphKind.RING_LATTICE, GraphKind.RANDOM_GEOMETRIC


def _graph(sc) -> nx.Graph:
    g = nx.Graph()
    g.add_nodes_from(range(sc.n_agents))
    g.add_edges_from(sc.phases[0].edges)
    return g


def _edges(data: dict) -> list:
    return data["topology"][0]["edges"]


@pytest.mark.parametrize("graph", list(GraphKind))
def test_generated_scenarios_validate_with_agents_from_one(graph):
    data = generate_scenario(30, graph=graph, seed=3, t_final=2.0)
    sc = scenario_from_dict(data)
    assert sc.n_agents == 30 and sc.t_final == 2.0 and len(sc.phases) == 1
    flat = [a for pair in _edges(data) for a in pair]
    assert min(flat) == 1 and max(flat) <= 30
    assert sc.parameters.gamma == 1.0 and set(sc.parameters.beta) == {100.0} and set(sc.parameters.nu) == {5.0}
    assert all(60.0 <= c <= 80.0 for c in sc.c0) and set(sc.c_hat0) == {50.0}
    assert all(-5.0 <= z <= 5.0 for z in sc.z0)
    assert data["references"]["r"][0].split("*")[1].startswith("sin")
    assert data["references"]["r"][1].split("*")[1].startswith("cos")
    assert any("not a scenario of the paper" in note for note in sc.notes)


def test_references_are_exact_repr_floats_in_the_paper_ranges():
    refs = generate_scenario(200)["references"]["r"]
    for k, formula in enumerate(refs):
        a_text, rest = formula.split("*", 1)
        b_text = rest[4:].split("*")[0]
        a, b = float(a_text), float(b_text)
        assert repr(a) == a_text and repr(b) == b_text
        assert 1.0 <= a <= 8.0 and 0.1 <= b <= 0.8
        assert rest.startswith("sin(" if k % 2 == 0 else "cos(")


def test_ring_lattice_has_degree_exactly_six_and_is_connected():
    sc = scenario_from_dict(generate_scenario(1000, graph=RING, degree=6))
    g = _graph(sc)
    assert {d for _, d in g.degree()} == {6}
    assert 2 * g.number_of_edges() / sc.n_agents == 6.0
    assert nx.is_connected(g)
    assert g.has_edge(0, 999) and g.has_edge(0, 3) and not g.has_edge(0, 4)


def _expected_rgg_degree(n: int, degree: float) -> float:
    # Two uniform points of the unit square are within r (r <= 1) with
    # probability pi r^2 - 8/3 r^3 + r^4/2 (the disc clipped by the boundary),
    # so the expected average degree is (n - 1) times that.
    r = rgg_radius(n, degree)
    return (n - 1) * (math.pi * r**2 - 8.0 / 3.0 * r**3 + r**4 / 2.0)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_random_geometric_is_connected_with_average_degree_near_six(seed):
    n = 1000
    data = generate_scenario(n, graph=RGG, degree=6, seed=seed)
    g = _graph(scenario_from_dict(data))
    assert nx.is_connected(g)
    average = 2 * g.number_of_edges() / n
    expected = _expected_rgg_degree(n, 6)  # 5.78: the boundary lowers it by about 4 %
    # The edge count is nearly Poisson (mean ~2900, sd ~54), so the average
    # degree has sd ~0.11; repair links add 2/n each (a handful).  0.5 is ~4.5 sd.
    assert abs(average - expected) < 0.5, (average, expected)
    assert 5.0 < average < 6.5


def test_connection_repair_joins_many_components_deterministically():
    # degree 1 is far below the percolation threshold: hundreds of components
    first = random_geometric_edges(500, 1, seed=7)
    again = random_geometric_edges(500, 1, seed=7)
    assert first.components_before > 50 and first.repair_links >= first.components_before - 1
    assert first.edges == again.edges
    g = nx.Graph(first.edges)
    assert g.number_of_nodes() == 500 and nx.is_connected(g)


def test_ten_thousand_agents_generate_fast():
    t0 = time.perf_counter()
    rgg = generate_scenario(10_000, graph=RGG)
    ring = generate_scenario(10_000, graph=RING)
    assert time.perf_counter() - t0 < 3.0  # ~0.2 s here; the brief asks < 1 s per graph
    assert len(_edges(ring)) == 30_000 and 5.5 < 2 * len(_edges(rgg)) / 10_000 < 6.2


@pytest.mark.parametrize("graph", list(GraphKind))
def test_same_seed_same_scenario_other_seed_differs(graph):
    a, b = generate_scenario(60, graph=graph, seed=5), generate_scenario(60, graph=graph, seed=5)
    other = generate_scenario(60, graph=graph, seed=6)
    assert a == b and scenario_from_dict(a) == scenario_from_dict(b)
    assert a["references"] != other["references"]
    assert scenario_from_dict(a).z0 != scenario_from_dict(other).z0
    if graph is RGG:
        assert _edges(a) != _edges(other)


@pytest.mark.parametrize("kwargs, field", [
    ({"n_agents": 1}, "n_agents"),
    ({"n_agents": 10, "degree": 5}, "degree"),
    ({"n_agents": 10, "degree": 10}, "degree"),
    ({"n_agents": 10, "graph": RGG, "degree": 12}, "degree"),
    ({"n_agents": 10, "degree": 0}, "degree"),
    ({"n_agents": 10, "seed": -1}, "seed"),
    ({"n_agents": 10, "t_final": 0.0}, "t_final"),
    ({"n_agents": 10, "t_final": float("inf")}, "t_final"),
    ({"n_agents": 10, "graph": "ring-lattice"}, "graph"),
    ({"n_agents": 2.5}, "n_agents"),
    ({"n_agents": 10, "name": "two\nlines"}, "name"),
])
def test_bad_arguments_raise_input_error_naming_the_field(kwargs, field):
    with pytest.raises(InputError) as info:
        generate_scenario(**kwargs)
    assert info.value.field == field and info.value.fix


def test_odd_degree_is_fine_for_random_geometric():
    assert nx.is_connected(_graph(scenario_from_dict(generate_scenario(50, graph=RGG, degree=5))))


# --------------------------------------------------------------------------
# The command line
# --------------------------------------------------------------------------
def _registered() -> bool:
    from etdac import cli
    parser = cli.build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return "scenario" in sub.choices


def _cli(args: list[str]) -> tuple[int, str]:
    """Exit code and stderr of ``etdac ARGS``: the real CLI once it registers
    ``scenario``, else our parser and the CLI's error mapping in-process."""
    if _registered():
        proc = subprocess.run([sys.executable, "-m", "etdac.cli", *args], capture_output=True, text=True,
                              timeout=120)
        return proc.returncode, proc.stderr
    from etdac import cli, cli_scenario
    parser = cli._Parser(prog="etdac")
    cli_scenario.add_parser(parser.add_subparsers(dest="command", required=True, parser_class=cli._Parser))
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        try:
            ns = parser.parse_args(args)
            code = ns.func(ns)
        except SystemExit as exc:
            code = exc.code
        except InputError as exc:  # what cli.main does
            print(f"etdac: error: {exc}", file=sys.stderr)
            code = cli.EXIT_INPUT
    return code, err.getvalue()


@pytest.mark.parametrize("graph", ["ring-lattice", "random-geometric"])
def test_cli_writes_a_file_that_loads_back_equal(tmp_path, graph):
    out = tmp_path / "sub" / "gen.toml"
    code, err = _cli(["scenario", "generate", "--agents", "40", "--graph", graph, "--seed", "4",
                      "--t-final", "3", "--out", str(out)])
    assert code == 0, err
    loaded = load_scenario(out)
    assert loaded == scenario_from_dict(generate_scenario(40, graph=GraphKind(graph), seed=4, t_final=3.0))
    assert sorted(p.name for p in out.parent.iterdir()) == ["gen.toml"]  # no temporary left


@pytest.mark.parametrize("extra, needle", [
    (["--agents", "1"], "--agents"),
    (["--agents", "10", "--degree", "5"], "--degree"),
    (["--agents", "ten"], "--agents"),
    (["--agents", "10", "--graph", "star"], "--graph"),
])
def test_cli_bad_input_exits_2_with_one_line(tmp_path, extra, needle):
    out = tmp_path / "bad.toml"
    code, err = _cli(["scenario", "generate", *extra, "--out", str(out)])
    assert code == 2
    assert len(err.strip().splitlines()) == 1 and needle in err
    assert not out.exists()


def test_cli_refuses_a_folder_as_out(tmp_path):
    code, err = _cli(["scenario", "generate", "--agents", "10", "--out", str(tmp_path)])
    assert code == 2 and "--out" in err and len(err.strip().splitlines()) == 1


def test_written_file_is_deterministic(tmp_path):
    a, b = tmp_path / "a.toml", tmp_path / "b.toml"
    for out in (a, b):
        assert _cli(["scenario", "generate", "--agents", "25", "--graph", "random-geometric", "--out", str(out)])[0] == 0
    assert a.read_text() == b.read_text()
    np.testing.assert_array_equal(load_scenario(a).z0, load_scenario(b).z0)
