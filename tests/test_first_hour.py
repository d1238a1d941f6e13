"""A user's first hour: the backend AUTO picks and says, async runs record what they keep, --set, paper SCENARIO."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from etdac.integrators import native
from etdac.integrators.auto import choose_backend
from etdac.integrators.hybrid import Backend, Record, SolverSettings
from etdac.model.closed_loop import build_closed_loop
from etdac.model.errors import InputError
from etdac.model.generate import generate_scenario
from etdac.model.scenario import paper_scenario, paper_scenario_data, scenario_from_dict
from etdac.model.variants import scenario_with_sets, with_overrides

needs_cc = pytest.mark.skipif(native.compiler() is None, reason="needs a C compiler")


def _run(args: list[str]) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "etdac.cli", *args], capture_output=True, text=True, timeout=600)


@pytest.fixture(scope="module")
def ring40():
    sc = scenario_from_dict(generate_scenario(40, degree=4, t_final=0.05))
    return sc, build_closed_loop(sc).system


def _ring40_file(folder) -> str:
    scen = folder / "g.toml"
    assert _run(["scenario", "generate", "--agents", "40", "--degree", "4", "--t-final", "0.05",
                 "--out", str(scen)]).returncode == 0
    return scen


# -- item 1: AUTO --------------------------------------------------------------
@needs_cc
def test_auto_small_model_is_the_compiled_loop_with_dense_output():
    sc = paper_scenario()
    ch = choose_backend(sc, build_closed_loop(sc).system, SolverSettings(), dense=None)
    assert (ch.backend, ch.record, ch.notice) == (Backend.NATIVE, Record.DENSE, None)
    assert "compiled" in ch.reason


@needs_cc
def test_auto_large_network_is_async_when_dense_output_is_not_needed(ring40):
    sc, system = ring40
    ch = choose_backend(sc, system, SolverSettings(), dense=None)
    assert (ch.backend, ch.record) == (Backend.ASYNC, Record.EVENTS)
    assert "too large" in ch.reason and ch.notice is None


@needs_cc
def test_auto_large_network_needing_dense_output_falls_back_with_a_notice(ring40):
    sc, system = ring40
    ch = choose_backend(sc, system, SolverSettings(), dense=True)
    assert (ch.backend, ch.record) == (Backend.PYTHON, Record.DENSE)
    assert "--record events" in ch.notice and "async" in ch.notice


@needs_cc
def test_auto_large_network_with_unsupported_references_says_why(ring40):
    sc, system = ring40
    data = sc.to_dict()
    data["references"]["r"] = ["exp(-t)"] * sc.n_agents
    sc2 = scenario_from_dict(data)
    ch = choose_backend(sc2, system, SolverSettings(), dense=None)
    assert ch.backend is Backend.PYTHON and "cannot run this" in ch.notice and "exp(-t)" in ch.notice


def test_auto_without_a_compiler_is_python_with_a_notice(monkeypatch):
    monkeypatch.setattr(native, "compiler", lambda: None)
    sc = paper_scenario()
    ch = choose_backend(sc, build_closed_loop(sc).system, SolverSettings(), dense=None)
    assert ch.backend is Backend.PYTHON and "gcc" in ch.notice


def test_async_cannot_keep_dense_output():
    sc = paper_scenario()
    with pytest.raises(InputError, match="dense output"):
        choose_backend(sc, build_closed_loop(sc).system, SolverSettings(backend=Backend.ASYNC), dense=True)


# -- item 2: async runs record their samples and say what they kept ------------
@needs_cc
def test_simulate_large_network_runs_async_with_grid_samples(tmp_path):
    scen = _ring40_file(tmp_path)
    out = tmp_path / "run"
    proc = _run(["simulate", str(scen), "--out", str(out), "--sample-dt", "0.01"])
    assert proc.returncode == 0, proc.stderr
    assert "backend: asynchronous" in proc.stdout
    solver = json.loads((out / "summary.json").read_text())["solver"]
    assert (solver["backend"], solver["recording"]["record"], solver["recording"]["sample_dt"]) == ("async", "events", 0.01)
    with np.load(out / "trajectory.npz") as tr:
        t, x = tr["t"], tr["x"]
    # the grid 0, 0.01, ..., 0.04 and the final state at 0.05
    np.testing.assert_allclose(t, [0, 0.01, 0.02, 0.03, 0.04, 0.05], atol=1e-15)
    assert x.shape == (6, 40) and np.all(np.ptp(x, axis=0) > 0)


# -- item 8: --set ---------------------------------------------------------------
def test_set_overrides_are_validated_like_the_file():
    sc = scenario_with_sets(paper_scenario_data(), ["parameters.fbar=5", "seed=3"])
    base = paper_scenario()
    assert sc.parameters.fbar == (5.0,) * 8 and sc.seed == 3
    assert sc.z0 != base.z0  # a new seed draws z(0) again, as the file would
    with pytest.raises(InputError, match="parameters.delta"):
        scenario_with_sets(paper_scenario_data(), ["parameters.delta=-1"])
    with pytest.raises(InputError, match="KEY=VALUE"):
        scenario_with_sets(paper_scenario_data(), ["parameters.fbar"])
    with pytest.raises(InputError, match="not a table"):
        scenario_with_sets(paper_scenario_data(), ["nosuch.key=1"])


def test_overriding_t_final_drops_later_phases():
    base = paper_scenario()
    short = with_overrides(base, {"t_final": 2, "parameters.beta": 50})
    assert short.t_final == 2 and len(short.phases) == 1 and short.parameters.beta == (50.0,) * 8
    assert short.z0 == base.z0  # a resolved scenario keeps its draws
    assert with_overrides(base, {"t_final": 2}) == base.with_t_final(2)


def test_simulate_set_reaches_the_run_and_bad_values_exit_2(tmp_path):
    out = tmp_path / "r"
    proc = _run(["simulate", "--out", str(out), "--t-final", "0.02", "--quiet", "--set", "parameters.fbar=12"])
    assert proc.returncode == 0, proc.stderr
    assert json.loads((out / "summary.json").read_text())["scenario"]["parameters"]["fbar"] == [12.0] * 8
    bad = _run(["simulate", "--out", str(tmp_path / "b"), "--quiet", "--set", "parameters.fbar=-1"])
    assert bad.returncode == 2 and "fbar" in bad.stderr and len(bad.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "b").exists()
    folder = _run(["verify", str(out), "--set", "seed=2"])
    assert folder.returncode == 2 and "--set" in folder.stderr


@needs_cc
def test_report_on_an_async_run_says_what_is_missing_and_refuses_without_samples(tmp_path):
    from etdac.reports.build import Outcome, ReportRequest, build_report
    scen = _ring40_file(tmp_path)
    out = tmp_path / "run"
    assert _run(["simulate", str(scen), "--out", str(out), "--sample-dt", "0.005", "--quiet"]).returncode == 0
    res = build_report(ReportRequest(out, tmp_path / "r.pdf", tex_only=True), environ={"PATH": "/nonexistent"})
    tex = res.tex.read_text()
    assert res.outcome is Outcome.TEX_ONLY
    assert "asynchronous per-agent integrator" in tex and "dense output" in tex  # in the checks and figures
    # not verified yet, and told what verify DIR does for it (a replay; the node checks are not run)
    assert r"\textbf{Not verified.}" in tex and "etdac verify DIR" in tex and "asynchronous integrator" in tex
    from etdac.reports.inputs import load_run
    from etdac.reports.build import check_drawable
    check_drawable(load_run(out))
    # an event-log-only run with no grid samples: nothing to draw, exit 2 with the fix
    bare = tmp_path / "bare"
    assert _run(["simulate", str(scen), "--out", str(bare), "--backend", "async", "--quiet",
                 "--sample-dt", "1"]).returncode == 0
    proc = _run(["report", str(bare), "--tex-only"])
    assert proc.returncode == 2 and "--sample-dt" in proc.stderr and not (bare / "report.tex").exists()


def test_large_networks_get_capped_legends_and_an_adjacency_drawing():
    from etdac.reports import figures as F
    t = np.linspace(0, 1, 50)
    n = 40
    x = np.sin(np.outer(t, np.arange(1, n + 1)))
    rbar = np.repeat(x.mean(axis=1, keepdims=True), n, axis=1)
    legend = F.estimates_figure(t, x, rbar).figure.axes[0].get_legend()
    labels = [tx.get_text() for tx in legend.get_texts()]
    assert len(labels) <= F.MAX_LEGEND and labels[0] == f"{n} agents (one colour each)"
    assert any("bar r" in lab for lab in labels)  # the averages keep their entries
    edges = [(i, i % n + 1) for i in range(1, n + 1)]
    plot = F.topology_figure(n, [(0.0, 1.0, edges)])
    (s,) = plot.series  # one point per directed link, at (j, i)
    assert s.key == ("adjacency", 1) and len(s.x) == 2 * n
    assert set(zip(s.y.astype(int), s.x.astype(int))) == {(i, j) for i, j in edges} | {(j, i) for i, j in edges}


# -- items 8-10: plot, compare, load_run, repr, generated names ---------------------
@pytest.fixture(scope="module")
def two_runs(tmp_path_factory):
    base = tmp_path_factory.mktemp("two")
    a, b = base / "a", base / "b"
    for out, extra in ((a, []), (b, ["--set", "parameters.fbar=9"])):
        proc = _run(["simulate", "--out", str(out), "--t-final", "0.1", "--quiet", *extra])
        assert proc.returncode == 0, proc.stderr
    return a, b


def test_load_run_gives_typed_objects(two_runs):
    from etdac import load_run
    from etdac.integrators.solution import Termination
    from etdac.model.scenario import Scenario
    run = load_run(two_runs[0])
    summ = json.loads((two_runs[0] / "summary.json").read_text())
    assert isinstance(run.scenario, Scenario) and run.scenario == paper_scenario().with_t_final(0.1)
    assert run.summary.termination is Termination.REACHED_T_FINAL and run.summary.solver.backend in Backend
    assert [a.events for a in run.summary.agents] == [a["events"] for a in summ["agents"]]
    assert run.summary.agents[0].min_interval == summ["agents"][0]["min_interval"]  # seconds, unchanged
    w = run.trajectory.window(0.05, 0.06)
    assert w["t"].min() >= 0.05 and w["t"].max() <= 0.06 and w["x"].shape[1] == 8
    assert run.verification is None and "not verified" in repr(run)


def test_hybrid_solution_repr_is_short():
    from etdac.run import run_scenario
    sol = run_scenario(paper_scenario().with_t_final(0.05)).solution
    text = repr(sol)
    assert len(text) < 250 and f"{len(sol.jumps)} jumps" in text and "dense output" in text
    assert str(sol) == text


def test_compare_reports_differences_and_sameness(two_runs):
    from etdac import load_run
    from etdac.cli_plot import compare_runs
    a, b = (load_run(p) for p in two_runs)
    same = compare_runs(a, a)
    assert same[0] == "same scenario"
    assert any(line.startswith("  x ") and "max |diff| = 0.000e+00" in line for line in same)
    diff = compare_runs(a, b)
    assert diff[0] == "different scenarios: parameters.fbar"
    total = next(line for line in diff if line.startswith("total")).split()
    assert int(total[1]) == sum(x.events for x in a.summary.agents)
    assert int(total[2]) == sum(x.events for x in b.summary.agents)
    assert int(total[3]) == int(total[2]) - int(total[1])


def test_plot_writes_an_image_and_checks_its_input(two_runs, tmp_path):
    out = tmp_path / "q.png"
    proc = _run(["plot", str(two_runs[0]), "x", "f", "events", "--agents", "1", "3", "--window", "0.02", "0.08",
                 "--out", str(out)])
    assert proc.returncode == 0, proc.stderr
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    for bad, field in ((["--agents", "9"], "--agents"), (["--window", "5", "6"], "--window"),
                       (["--out", str(tmp_path / "q.txt")], "--out")):
        proc = _run(["plot", str(two_runs[0]), "x", *bad])
        assert proc.returncode == 2 and field in proc.stderr
    assert _run(["plot", str(two_runs[0]), "nosuch"]).returncode == 2


def test_generated_name_states_the_real_average_degree():
    from etdac.model.generate import GraphKind
    data = generate_scenario(50, graph=GraphKind.RANDOM_GEOMETRIC, degree=6)
    avg = 2 * len(scenario_from_dict(data).edges) / 50
    label = data["name"].split("-d")[1].split("-s")[0]
    assert abs(float(label) - avg) <= 0.05
    assert generate_scenario(20, degree=4)["name"] == "ring-lattice-n20-d4-s0"


# -- items 4-5: stages and units ----------------------------------------------------
class _Tty:
    def __init__(self, tty: bool) -> None:
        self.text, self.tty = "", tty

    def write(self, s: str) -> None:
        self.text += s

    def flush(self) -> None:
        pass

    def isatty(self) -> bool:
        return self.tty


def test_stages_bar_ends_at_100_percent_only_when_t_final_is_reached(monkeypatch):
    from etdac.progress import Stages, interactive
    monkeypatch.delenv("CI", raising=False)
    assert interactive(False, _Tty(True)) and not interactive(True, _Tty(True)) and not interactive(False, _Tty(False))
    out = _Tty(True)
    st = Stages(True, out)
    with st.simulation(0.0, 20.0) as progress:
        progress(18.995)   # the solver's last report before the end
        progress(20.0)     # the caller reports t_end
    with st.stage("write"):
        pass
    assert "100.0 % of t_final = 20 s" in out.text and "write" in out.text
    early = _Tty(True)
    with Stages(True, early).simulation(0.0, 20.0) as progress:
        progress(6.0)      # a run that stopped at 6 s (event storm) does not claim 100 %
    assert "100.0 %" not in early.text and " 30.0 %" in early.text
    quiet = _Tty(False)
    st = Stages(False, quiet)
    with st.simulation(0.0, 1.0) as progress:
        progress(1.0)
    with st.stage("verify"):
        pass
    assert quiet.text == "" and set(st.times) == {"simulate", "verify"}
    assert st.line().startswith("stages: simulate ") and st.line().endswith(" s wall)")


def test_simulate_and_verify_print_min_i_in_the_same_unit(tmp_path):
    out = tmp_path / "r"
    sim = _run(["simulate", "--out", str(out), "--t-final", "0.1", "--quiet"])
    assert sim.returncode == 0, sim.stderr
    ver = _run(["verify", str(out)])
    assert ver.returncode == 0, ver.stderr
    assert "min_i [ms]" in sim.stdout and "min_i [ms]" in ver.stdout
    summ = json.loads((out / "summary.json").read_text())
    first = summ["agents"][0]["min_interval"] * 1e3
    sim_row = next(line.split() for line in sim.stdout.splitlines() if line.split()[:1] == ["1"])
    ver_rows = ver.stdout.split("Table 2 (intervals in ms)")[1].splitlines()
    ver_row = next(line.split() for line in ver_rows if line.split()[:1] == ["1"])
    assert float(sim_row[2]) == pytest.approx(first, abs=1e-4) and float(ver_row[2]) == pytest.approx(first, abs=1e-4)


def test_figures_zoom_past_the_transient_only_when_it_hides_the_rest():
    from etdac.reports import figures as F
    t = np.linspace(0.0, 20.0, 4001)
    resid = 0.1 * np.sin(np.outer(t, [1.0, 2.0]))
    spike = resid + 7.0 * np.exp(-20.0 * t)[:, None] * np.array([1.0, -1.0])  # the t = 0 transient of Fig. 5
    plot = F.errors_figure(t, spike)
    ax = plot.figure.axes[0]
    lo, hi = ax.get_ylim()
    # zoomed: the transient (7) is cut off and the 0.1 residual fills most of the axis, the rest being the
    # corner kept free for the inset, under which no trace runs (its labels once covered the traces)
    assert dict(plot.facts)["zoomed"] == 1.0 and hi - lo < 0.5 and 0.2 / (hi - lo) > 0.4
    from matplotlib.patches import Rectangle
    patch = next(p for p in ax.patches if isinstance(p, Rectangle) and p.zorder == 6)   # the inset's backing
    x0, y0, w, h = patch.get_x(), patch.get_y(), patch.get_width(), patch.get_height()
    u, v = (t - 0.0) / 20.0, (resid - lo) / (hi - lo)
    under = (u[:, None] >= x0) & (u[:, None] <= x0 + w) & (v >= y0) & (v <= y0 + h) & (t[:, None] >= 0.5)
    assert not under.any()
    assert dict(F.errors_figure(t, resid).facts)["zoomed"] == 0.0  # nothing hidden: no zoom, no inset
