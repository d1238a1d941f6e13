"""The `etdac simulate` command: files, their contents, exit codes, bad input."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

from etdac.integrators.hybrid import SolverSettings
from etdac.model.scenario import paper_scenario, scenario_from_dict

T_SHORT = 0.15


def _run(args: list[str]) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "etdac.cli", *args], capture_output=True, text=True, timeout=600)


@pytest.fixture(scope="module")
def paper_run(tmp_path_factory) -> tuple[Path, subprocess.CompletedProcess]:
    out = tmp_path_factory.mktemp("run") / "paper"
    proc = _run(["simulate", "--out", str(out), "--t-final", str(T_SHORT), "--quiet"])
    return out, proc


def test_simulate_writes_the_run_files_and_the_dense_solution(paper_run):
    out, proc = paper_run
    assert proc.returncode == 0, proc.stderr
    assert sorted(p.name for p in out.iterdir()) == ["events.csv", "manifest.json", "solution.json", "solution.npz",
                                                     "summary.json", "trajectory.npz"]
    manifest = json.loads((out / "manifest.json").read_text())
    assert sorted(manifest["files"]) == ["events.csv", "solution.json", "solution.npz", "summary.json",
                                         "trajectory.npz"]


def test_events_csv_has_initial_broadcasts_and_repr_times(paper_run):
    out, _ = paper_run
    with open(out / "events.csv", newline="") as fh:
        rows = list(csv.reader(fh))
    assert rows[0] == ["agent", "time"]
    body = [(int(a), t) for a, t in rows[1:]]
    n = paper_scenario().n_agents
    assert body[:n] == [(i, "0.0") for i in range(1, n + 1)]
    times = [float(t) for _, t in body]
    assert times == sorted(times)
    # repr precision: the text round-trips to the same double
    assert all(repr(float(t)) == t for _, t in body)
    assert all(1 <= a <= n for a, _ in body)


def test_summary_agrees_with_events_csv(paper_run):
    out, _ = paper_run
    summ = json.loads((out / "summary.json").read_text())
    with open(out / "events.csv", newline="") as fh:
        rows = [(int(a), float(t)) for a, t in list(csv.reader(fh))[1:]]
    for entry in summ["agents"]:
        times = np.array([t for a, t in rows if a == entry["agent"]])
        gaps = np.diff(times)
        assert entry["events"] == gaps.size
        if gaps.size:
            assert entry["min_interval"] == pytest.approx(gaps.min(), rel=0, abs=1e-15)
            assert entry["mean_interval"] == pytest.approx(gaps.mean(), rel=1e-12)
            assert entry["min_interval"] > 0
    assert summ["termination"] == "REACHED_T_FINAL"
    # the resolved scenario reproduces the run's scenario exactly
    sc = scenario_from_dict(summ["scenario"])
    assert sc == paper_scenario().with_t_final(T_SHORT)
    assert summ["scenario_hash"] == sc.content_hash()
    assert summ["solver"]["steps"]["rtol"] == 1e-12 and summ["stats"]["jumps"] == len(rows) - sc.n_agents
    assert {"etdac", "casadi", "numpy", "scipy", "python"} <= set(summ["versions"])


@pytest.fixture(scope="module")
def paper_run_full(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("run") / "paper-full"
    proc = _run(["simulate", "--out", str(out), "--t-final", str(T_SHORT), "--quiet", "--trajectory", "full"])
    assert proc.returncode == 0, proc.stderr
    return out


REPORT_KEYS = {"t", "j", "phase", "x", "xtilde", "rbar", "r", "c", "c_hat", "f", "pairs", "event_agent", "event_time"}


def test_default_trajectory_is_the_report_subset_of_the_full_one(paper_run, paper_run_full):
    """The default keeps the report's arrays on the grid and at both sides of every jump, nothing else."""
    out, _ = paper_run
    small, full = np.load(out / "trajectory.npz"), np.load(paper_run_full / "trajectory.npz")
    assert set(small.files) == REPORT_KEYS and set(full.files) == REPORT_KEYS | {"z", "x_hat", "e", "eta", "u"}
    assert json.loads((out / "summary.json").read_text())["trajectory"] == "report"
    t, tf = small["t"], full["t"]
    assert 0 < t.size < tf.size
    # every default sample is a sample of the full file, with the same values (same deterministic run)
    key = lambda z: list(zip(z["t"].tolist(), z["j"].tolist()))  # noqa: E731
    where = {k: i for i, k in enumerate(key(full))}
    idx = np.array([where[k] for k in key(small)])
    for name in REPORT_KEYS - {"pairs", "event_agent", "event_time"}:
        np.testing.assert_array_equal(small[name], full[name][idx], err_msg=name)
    # the grid: every multiple of the default 1 ms inside the run
    grid = np.arange(0.0, T_SHORT, 1e-3)
    assert np.all(np.min(np.abs(t[:, None] - grid[None, :]), axis=0) < 1e-15)
    # both sides of every jump: the triggering agent's f at its fbar after it, at (about) zero before it
    ev_t, ev_a = small["event_time"][8:], small["event_agent"][8:] - 1
    for tk, a in zip(ev_t[:50], ev_a[:50]):
        at = np.nonzero(t == tk)[0]
        assert at.size >= 2
        assert abs(small["f"][at[0], a]) < 1e-9 and small["f"][at[-1], a] == 10.0


def test_trajectory_samples_are_consistent(paper_run_full):
    z = np.load(paper_run_full / "trajectory.npz")
    sc = paper_scenario()
    t = z["t"]
    assert np.all(np.diff(t) >= 0) and t[0] == 0.0 and t[-1] == pytest.approx(T_SHORT, abs=0)
    # x = z + r and e = x_hat - x, sample by sample (eqs. 1 and 4)
    np.testing.assert_allclose(z["x"], z["z"] + z["r"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(z["e"], z["x_hat"] - z["x"], rtol=0, atol=1e-12)
    r_expected = np.stack([ref(t) for ref in sc.references], axis=1)
    np.testing.assert_allclose(z["r"], r_expected, rtol=0, atol=1e-12)
    # one component before 6 s: x_tilde is relative to the average of all references
    np.testing.assert_allclose(z["xtilde"], z["x"] - r_expected.mean(axis=1, keepdims=True), atol=1e-12)
    # f_i >= 0 holds up to the event location: the left limit at an event is
    # f at the bracket's right end, at most root_tol seconds past the zero.
    slope = np.abs(np.minimum(z["eta"], 0)).max() + 1.0  # |df/dt| <= |min(eta, 0)| + delta
    assert np.all(z["f"] >= -slope * SolverSettings().events.root_tol) and np.all(z["f"] <= 10.0 + 1e-12)
    ev_t, ev_a = z["event_time"], z["event_agent"]
    assert ev_t.size == ev_a.size and np.all(ev_t[: sc.n_agents] == 0.0)


_IMPORT_PROBE = """
import sys
from etdac.cli import main
try:
    rc = main(sys.argv[1:])
except SystemExit as e:
    rc = e.code
heavy = ("sympy", "networkx", "scipy.sparse", "scipy.spatial", "matplotlib", "jinja2")
print("casadi" in sys.modules)
print(",".join(h for h in heavy if any(m == h or m.startswith(h + ".") for m in sys.modules)))
sys.exit(rc)
"""


@pytest.mark.parametrize("argv", [["--help"], ["simulate", "--help"],
                                  ["simulate", "--out", "OUT", "--quiet", "--t-final", "0.02", "--record", "events"]])
def test_start_up_imports_only_what_the_command_needs(argv, tmp_path):
    """``--help`` loads no CasADi; ``simulate`` no SymPy, networkx, SciPy's sparse/spatial, matplotlib or jinja2."""
    args = [str(tmp_path / "out") if a == "OUT" else a for a in argv]
    proc = subprocess.run([sys.executable, "-c", _IMPORT_PROBE, *args], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    casadi_loaded, heavy = proc.stdout.splitlines()[-2:]
    assert heavy == ""
    assert casadi_loaded == str("--help" not in argv)


def test_table2_printed(paper_run):
    _, proc = paper_run
    lines = proc.stdout.splitlines()
    head = next(i for i, l in enumerate(lines) if l.startswith("agent"))
    assert "total_i" in lines[head] and "min_i" in lines[head]
    assert [int(l.split()[0]) for l in lines[head + 1: head + 9]] == list(range(1, 9))


BAD = {
    "bad_expression": ("references.r", lambda d: d["references"].__setitem__("r", ["sin(t"] + d["references"]["r"][1:])),
    "injection": ("references.r", lambda d: d["references"].__setitem__(
        "r", ["__import__('os').system('touch /tmp/etdac_pwned')"] + d["references"]["r"][1:])),
    "unknown_key": ("frobnicate", lambda d: d.__setitem__("frobnicate", 1)),
    "asymmetric_sigma": ("sigma", lambda d: d["parameters"].__setitem__(
        "sigma", {**{k: 5.0 for k in _edge_keys(d)}, "2-1": 4.0})),
    "missing_value": ("delta", lambda d: d["parameters"].__setitem__("delta", [1.0] * 7)),
    "c_below_c_hat": ("c", lambda d: d["initial"].__setitem__("c", 40.0)),
    "delta_nonpositive": ("delta", lambda d: d["parameters"].__setitem__("delta", 0.0)),
    "edge_to_missing_agent": ("topology", lambda d: d["topology"][0]["edges"].append([8, 9])),
}


def _edge_keys(d: dict) -> list[str]:
    keys = set()
    for ph in d["topology"]:
        for i, j in ph["edges"]:
            keys.add(f"{min(i, j)}-{max(i, j)}")
    return sorted(keys)


def _to_toml(d: dict) -> str:
    sc_text = []
    for k, v in d.items():
        if not isinstance(v, (dict, list)) or (isinstance(v, list) and not (v and isinstance(v[0], dict))):
            sc_text.append(f"{k} = {json.dumps(v)}")
    for k, v in d.items():
        if isinstance(v, dict):
            sc_text.append(f"[{k}]")
            for kk, vv in v.items():
                if isinstance(vv, dict):
                    inner = ", ".join(f"{json.dumps(a)} = {json.dumps(b)}" for a, b in vv.items())
                    sc_text.append(f"{kk} = {{ {inner} }}")
                else:
                    sc_text.append(f"{kk} = {json.dumps(vv)}")
    for ph in d.get("topology", []):
        sc_text.append("[[topology]]")
        sc_text.append(f"from = {json.dumps(ph['from'])}")
        sc_text.append(f"edges = {json.dumps(ph['edges'])}")
    return "\n".join(sc_text) + "\n"


@pytest.mark.parametrize("case", sorted(BAD))
def test_malformed_scenarios_exit_2_with_one_line_and_no_output(case, tmp_path):
    field, mutate = BAD[case]
    base = tomllib.loads((Path(__file__).parent.parent / "scenarios" / "paper.toml").read_text())
    mutate(base)
    path = tmp_path / "bad.toml"
    path.write_text(_to_toml(base))
    tomllib.loads(path.read_text())  # the file itself is valid TOML: the error is in its content
    out = tmp_path / "out"
    proc = _run(["simulate", str(path), "--out", str(out)])
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert field in lines[0] and "Traceback" not in proc.stderr
    assert not out.exists()
    assert not Path("/tmp/etdac_pwned").exists()


def test_bad_options_exit_2(tmp_path):
    proc = _run(["simulate", "--out", str(tmp_path / "o"), "--t-final", "-1"])
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "o").exists()
    proc = _run(["simulate", str(tmp_path / "missing.toml"), "--out", str(tmp_path / "o")])
    assert proc.returncode == 2 and "missing.toml" in proc.stderr
    (tmp_path / "file").write_text("x")
    proc = _run(["simulate", "--out", str(tmp_path / "file"), "--t-final", "0.01"])
    assert proc.returncode == 2 and "--out" in proc.stderr


def test_async_backend_gives_the_same_broadcasts_and_verify_replays_it(paper_run, tmp_path):
    out_async = tmp_path / "async"
    proc = _run(["simulate", "--out", str(out_async), "--t-final", str(T_SHORT), "--backend", "async", "--quiet"])
    assert proc.returncode == 0, proc.stderr

    def rows(folder):
        with open(folder / "events.csv", newline="") as fh:
            return [(int(a), float(t)) for a, t in list(csv.reader(fh))[1:]]
    ref, got = rows(paper_run[0]), rows(out_async)
    # same broadcasts in the same order; times as close as two integrators at
    # rtol 1e-12 get over this horizon (docs/simulator.md: event-time sensitivity)
    assert [a for a, _ in got] == [a for a, _ in ref]
    assert max(abs(t1 - t2) for (_, t1), (_, t2) in zip(got, ref)) < 1e-9
    # verify replays it with the asynchronous integrator (events.csv reproduced bit for bit): the checks that
    # need V at the step nodes are not run, so the default required ones are not passed (exit 3), as with
    # simulate --backend async --verify
    proc = _run(["verify", str(out_async)])
    assert proc.returncode == 3, proc.stderr
    assert "solution: replayed by the asynchronous integrator" in proc.stdout
    report = json.loads((out_async / "verification.json").read_text())
    status = {c["id"]: c["status"] for c in report["checks"]}
    assert report["run"]["source"] == "replay-async" and status["thm1.invariants"] == "inconclusive"
    assert all(c["details"].get("not_run") for c in report["checks"] if c["id"] == "thm1.flow_inequality")


def test_async_run_builds_no_global_closed_loop(monkeypatch):
    """The per-agent integrator works from the scenario; the global CasADi loop (seconds for 10^3 agents) is never built."""
    import etdac.run as run_mod
    from etdac.integrators.settings import Backend, Record, Recording

    def refuse(*args, **kwargs):
        raise AssertionError("build_closed_loop called for an async run")
    monkeypatch.setattr(run_mod, "build_closed_loop", refuse)
    sc = paper_scenario().with_t_final(0.05)
    run = run_mod.run_scenario(sc, SolverSettings(backend=Backend.ASYNC,
                                                  recording=Recording(Record.EVENTS, sample_dt=0.01)))
    assert run.closed_loop is None and run.solution.termination.success
    summ = run_mod.summary(run, 0.0)
    assert summ["components"] == [[list(range(1, 9))]]
    traj = run_mod.trajectory(run)
    assert traj["x"].shape == (traj["t"].size, 8) and np.all(np.isfinite(traj["xtilde"]))
