"""Sweeps: file validation, design of experiments, run keys, the result table, resume, error rows, statistics."""

from __future__ import annotations

import dataclasses
import math
import os
from pathlib import Path

import numpy as np
import pytest

from etdac.cli import main
from etdac.sweep.analysis import CLAIMS, Columns, pareto_mask, t_interval, tradeoff
from etdac.sweep.spec import SweepError, load_sweep, sweep_from_dict, unit_design
from etdac.sweep.store import ResultStore, read_table, write_csv

TINY = {"name": "tiny", "base": "paper", "t_final": 0.05, "seeds": 2,
        "axes": {"fbar": [10.0, 20.0]}, "solver": {"backend": "python"}, "run": {"sample_dt": 0.005}}


def _sweep(**changes):
    d = {**TINY, **changes}
    return sweep_from_dict(d)


# -- validation -------------------------------------------------------------------
@pytest.mark.parametrize("change, field, words", [
    ({"axes": {"fbarr": [1.0]}}, "axes.fbarr", "did you mean 'fbar'"),
    ({"axes": {"delta": [1.0, -1.0]}}, "parameters.delta", "delta_i > 0"),
    ({"axes": {"beta": {"range": [0.5, 10.0], "scale": "log"}}, "design": {"samples": 4}}, "beta", "beta_i >= 1"),
    ({"axes": {"fbar": {"range": [1.0, 10.0]}}}, "design.samples", "is missing"),
    ({"axes": {"fbar": {"range": [-1.0, 10.0], "scale": "log"}}, "design": {"samples": 4}}, "axes.fbar.range", "positive"),
    ({"axes": {"fbar": [1.0, 1.0]}}, "axes.fbar", "repeats"),
    ({"axes": {"gamma": [[1.0] * 8]}}, "axes.gamma[1]", "not a per-agent"),
    ({"axes": {"fbar": [[1.0] * 3]}}, "axes.fbar[1]", "8 values"),
    ({"axes": {"c_hat.lo": [2.0]}}, "axes.c_hat.lo", "does not draw"),
    ({"axes": {"c.lo": [10.0]}}, "initial.c", "c_ij(0) >= c_hat_ij(0)"),
    ({"seeds": 0}, "seeds", "integer in"),
    ({"seeds": [1, 1]}, "seeds", "repeats"),
    ({"solver": {"backend": "async"}}, "solver.backend", "global loop"),
    ({"solver": {"rtol": 5.0}}, "solver.rtol", "out of range"),
    ({"verify": "yes"}, "verify", "true or false"),
    ({"colour": 1}, "colour", "unknown key"),
    ({"run": {"window_s": 0.0}}, "run.window_s", "out of range"),
    ({"run": {"window_s": 1.0}}, "run.window_s", "out of range"),   # longer than the 0.05 s horizon
])
def test_invalid_sweeps_name_the_field(change, field, words):
    with pytest.raises(SweepError) as exc:
        _sweep(**change)
    assert field in exc.value.field and words in str(exc.value)


def test_cli_rejects_a_bad_sweep_with_one_line_exit_2_and_writes_nothing(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "x"\nseeds = 1\n[axes]\ndelta = [0.0]\n')
    out = tmp_path / "out"
    assert main(["sweep", str(bad), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "delta_i > 0" in err[0] and "bad.toml" in err[0]
    assert not out.exists()
    bad.write_text("name = ")
    assert main(["sweep", str(bad), "--out", str(out)]) == 2
    assert "not valid TOML" in capsys.readouterr().err and not out.exists()
    assert main(["sweep", str(tmp_path / "ok.toml"), "--out", str(out), "--scheduler", "http://x"]) == 2
    assert not out.exists()


# -- design and keys -------------------------------------------------------------
@pytest.mark.parametrize("method", ["sobol", "lhs"])
def test_designs_stratify_every_axis(method):
    """LHS: exactly one point in each of the n strata of every axis; scrambled Sobol at n = 2^k: the same."""
    u = unit_design(method, 3, 16, seed=7)
    assert u.shape == (16, 3) and np.all((u >= 0) & (u < 1))
    for d in range(3):
        assert sorted(np.floor(u[:, d] * 16).astype(int)) == list(range(16))


def test_sampled_axes_map_to_their_ranges_and_log_scale_is_geometric():
    sw = _sweep(axes={"beta": {"range": [10.0, 1000.0], "scale": "log"}, "fbar": {"range": [5.0, 6.0]}},
                design={"samples": 8, "method": "lhs", "seed": 3}, seeds=1)
    beta = np.array([dict(r.values)["beta"] for r in sw.runs])
    fbar = np.array([dict(r.values)["fbar"] for r in sw.runs])
    assert np.all((beta >= 10) & (beta <= 1000)) and np.all((fbar >= 5) & (fbar <= 6))
    # LHS in log space: one point per decade-third, i.e. log10(beta) stratified on [1, 3]
    assert sorted(np.floor((np.log10(beta) - 1) / 2 * 8).astype(int)) == list(range(8))
    assert sw.runs[0].scenario["parameters"]["beta"] == [dict(sw.runs[0].values)["beta"]] * 8


def test_keys_are_stable_and_change_with_what_the_run_computes():
    a, b = _sweep(), _sweep()
    assert [r.key for r in a.runs] == [r.key for r in b.runs] and len({r.key for r in a.runs}) == 4
    assert {r.key for r in _sweep(solver={"backend": "python", "rtol": 1e-10}).runs}.isdisjoint(r.key for r in a.runs)
    assert {r.key for r in _sweep(verify=True).runs}.isdisjoint(r.key for r in a.runs)
    # the windows of the trend columns are part of what a row measures
    assert {r.key for r in _sweep(run={"sample_dt": 0.005, "window_s": 0.01}).runs}.isdisjoint(r.key for r in a.runs)
    # the same resolved scenario reached through a different file gives the same key
    same = _sweep(axes={"fbar": [20.0, 10.0]})
    assert {r.key for r in same.runs} == {r.key for r in a.runs}
    # a seed changes the random initial values, hence the key; the values are the ones scenario_from_dict draws
    z = [r.scenario["initial"]["z"] for r in a.runs[:2]]
    assert z[0] != z[1] and all(-5 <= v <= 5 for v in z[0] + z[1])


def test_keys_and_specs_carry_the_digest_of_the_source_that_computes_a_row(tmp_path, monkeypatch):
    from etdac.sweep import codeid, spec, worker
    a = _sweep()
    assert all(r.code == codeid.code_digest() for r in a.runs)
    # other code (a changed loop or check) gives other keys, so a rerun recomputes instead of reusing old rows
    monkeypatch.setattr(spec, "code_digest", lambda: "0" * 24)
    assert {r.key for r in _sweep().runs}.isdisjoint(r.key for r in a.runs)
    # a worker running other code than the client refuses the run before integrating
    with pytest.raises(RuntimeError, match="other etdac code"):
        worker.execute(dataclasses.replace(a.runs[0], code="f" * 24))


def test_code_digest_follows_every_source_file_and_only_those(tmp_path, monkeypatch):
    from etdac.sweep import codeid
    folders = {}
    for package in codeid._PACKAGES:
        folders[package] = tmp_path / package
        folders[package].mkdir()
        for name in ("a.py", "k.c", "k.h", "notes.txt"):
            (folders[package] / name).write_text(f"{package} {name}\n")
    monkeypatch.setattr(codeid, "_folder", folders.__getitem__)

    def digest():
        codeid.code_digest.cache_clear()
        return codeid.code_digest()

    try:
        d0 = digest()
        (folders["etdac.verification"] / "notes.txt").write_text("not source\n")
        assert digest() == d0
        for package, name in (("etdac.integrators", "k.h"), ("etdac.model", "k.c"), ("etdac.sweep", "a.py")):
            path = folders[package] / name
            old = path.read_text()
            path.write_text(old + " ")
            assert digest() != d0, (package, name)
            path.write_text(old)
            assert digest() == d0
        # a file moved between packages is another code base
        (folders["etdac.model"] / "a.py").rename(folders["etdac"] / "b.py")
        assert digest() != d0
    finally:
        codeid.code_digest.cache_clear()


def test_initial_range_axes_move_the_draws():
    sw = _sweep(axes={"z.hi": [-4.0]}, seeds=3)
    for r in sw.runs:
        assert all(-5.0 <= v <= -4.0 for v in r.scenario["initial"]["z"])


# -- the table ---------------------------------------------------------------------
def _fake_row(spec, status="ok", **extra):
    return {"key": spec.key, "point": spec.point, "seed": spec.seed, "status": status, "termination": "T_FINAL",
            "message": "", "total_i": [1, 2], "min_i": [0.1, math.nan], "broadcasts_per_agent_s": 3.0, **extra}


def test_store_parts_dedup_and_csv(tmp_path):
    sw = _sweep()
    store = ResultStore(tmp_path)
    store.prepare(sw, "")
    store.add(_fake_row(sw.runs[0]), every=1)
    store.add(_fake_row(sw.runs[1], status="error", termination="ERROR", message="boom"), every=100)
    assert store.keys() == {sw.runs[0].key}  # the second row is still buffered
    store.flush()
    store.add(_fake_row(sw.runs[1]), every=1)  # the retried run succeeds: its ok row wins
    assert len(store.part_files()) == 3
    store.compact()
    assert len(store.part_files()) == 1
    t = read_table(tmp_path)
    assert t.column("key").to_pylist() == [sw.runs[0].key, sw.runs[1].key]
    assert t.column("status").to_pylist() == ["ok", "ok"]
    assert t.column("min_i").to_pylist()[0] == [0.1, None]
    write_csv(t, tmp_path / "r.csv")
    lines = (tmp_path / "r.csv").read_text().splitlines()
    assert "total_i_1" in lines[0] and "min_i_2" in lines[0] and len(lines) == 3


def test_store_refuses_another_sweeps_folder(tmp_path):
    ResultStore(tmp_path).prepare(_sweep(), "")
    with pytest.raises(Exception, match="holds the sweep"):
        ResultStore(tmp_path).prepare(_sweep(name="other"), "")


# -- statistics --------------------------------------------------------------------
def test_t_interval_matches_the_textbook_formula():
    x = np.array([1.0, 2.0, 4.0, 7.0])
    m, h, n = t_interval(x)
    assert (m, n) == (3.5, 4) and h == pytest.approx(3.182446305284263 * x.std(ddof=1) / 2)


def test_pareto_mask_of_a_known_set():
    cost = np.array([[1, 5], [2, 2], [5, 1], [3, 3], [2, 6], [np.nan, 0]])
    assert pareto_mask(cost).tolist() == [True, True, True, False, False, False]


def test_tradeoff_recovers_known_elasticities_and_signs():
    """y = fbar^0.5 delta^-0.3 * lognormal noise: the fit finds the exponents within its CI; verdicts follow."""
    rng = np.random.default_rng(1)
    f, d = np.meshgrid([5.0, 10, 20, 40], [0.25, 0.5, 1, 2, 4])
    f, d = np.repeat(f.ravel(), 6), np.repeat(d.ravel(), 6)
    mi = f ** 0.5 * d ** -0.3 * np.exp(0.05 * rng.standard_normal(f.size))
    err = f ** 0.0 * d ** 0.2 * np.exp(0.05 * rng.standard_normal(f.size))
    c = Columns({"fbar": f, "delta": d}, np.zeros(f.size, int), np.zeros(f.size),
                {"min_interval": mi, "err_final_max": err, "broadcasts_per_agent_s": mi}, {})
    eff = {(e.response, e.parameter): e for e in tradeoff(c)}
    assert len(eff) == len(CLAIMS)
    e = eff[("min_interval", "fbar")]
    assert abs(e.slope - 0.5) < e.half_width < 0.05 and e.verdict == "confirmed"
    assert eff[("min_interval", "delta")].verdict == "confirmed"
    assert eff[("err_final_max", "delta")].verdict == "contradicted"       # the made-up data says the opposite
    assert eff[("err_final_max", "fbar")].verdict == "inconclusive"        # no effect: the CI contains 0
    # the window-trend responses are missing here (no run had judged windows): not measured, not guessed
    assert eff[("trend_xt_max_slope_per_s", "fbar")].verdict == "not measured"


def test_tradeoff_of_the_window_trend_is_linear_in_the_slope():
    """slope = -2e-3 + 1e-3 log(fbar) + N(0, 1e-4): negative and positive values, fitted as they are (no log);
    b = 1e-3 per unit of log(fbar), i.e. +0.69e-3 /s per doubling; delta has no effect."""
    rng = np.random.default_rng(2)
    f, d = np.meshgrid([5.0, 10, 20, 40], [0.25, 1, 4])
    f, d = np.repeat(f.ravel(), 5), np.repeat(d.ravel(), 5)
    slope = -2e-3 + 1e-3 * np.log(f) + 1e-4 * rng.standard_normal(f.size)
    assert (slope < 0).any() and (slope > 0).any()
    ones = np.ones(f.size)
    c = Columns({"fbar": f, "delta": d}, np.zeros(f.size, int), np.zeros(f.size),
                {"min_interval": ones, "err_final_max": ones, "trend_xt_max_slope_per_s": slope}, {})
    eff = {(e.response, e.parameter): e for e in tradeoff(c)}
    e = eff[("trend_xt_max_slope_per_s", "fbar")]
    assert e.scale == "linear" and abs(e.slope - 1e-3) < e.half_width < 1e-4 and e.verdict == "confirmed"
    assert e.change_per_doubling == pytest.approx(e.slope * math.log(2))
    assert eff[("trend_xt_max_slope_per_s", "delta")].verdict == "inconclusive"


@pytest.mark.skipif(not __import__("etdac.integrators.native", fromlist=["x"]).compiler(), reason="needs gcc")
def test_trend_columns_say_what_the_windows_of_the_run_say():
    """The trend columns of a 12 s paper run (1 s windows), recomputed by hand from the run itself: the slope
    is scipy's Theil-Sen slope of max_i |x~_i| over the grid samples of each window starting at or after
    6 s (the link failure) + 1 s, and the final-window rate is the broadcasts of the event log in [11, 12) s
    per agent per second."""
    from scipy.stats import theilslopes
    from etdac.integrators.settings import SolverSettings
    from etdac.model.scenario import scenario_from_dict
    from etdac.run import run_scenario
    from etdac.sweep.worker import trend_columns, window_evidence
    sw = sweep_from_dict({**TINY, "t_final": 12.0, "seeds": 1, "axes": {"fbar": [10.0]}, "solver": {},
                          "run": {"sample_dt": 0.01, "window_s": 1.0}})
    spec = sw.runs[0]
    sc = scenario_from_dict(spec.scenario)
    run = run_scenario(sc, SolverSettings.from_dict(spec.solver))
    row = trend_columns(window_evidence(run, spec.window_s))
    sol, cl = run.solution, run.closed_loop
    t, X = sol.samples_t, sol.samples_x.reshape(sol.samples_t.size, -1)
    xt = np.zeros((t.size, sc.n_agents))
    phase = np.array([sc.phase_at(v) for v in t])
    for k in np.unique(phase):
        xt[phase == k] = cl.evaluate_outputs(int(k), t[phase == k], X[phase == k])["xtilde"]
    starts = np.arange(7.0, 12.0)
    wmax = [np.abs(xt[(t >= a) & (t < a + 1)]).max() for a in starts]
    ref = theilslopes(wmax, starts + 0.5, alpha=0.95)
    assert (row["windows_judged"], row["window_s"], row["windows_source"]) == (5, 1.0, "grid")
    assert row["trend_xt_max_slope_per_s"] == pytest.approx(ref.slope, rel=1e-9)
    assert (row["trend_xt_max_slope_lo_per_s"], row["trend_xt_max_slope_hi_per_s"]) == pytest.approx(
        (ref.low_slope, ref.high_slope), rel=1e-9)
    assert row["xt_max_final_window"] == pytest.approx(wmax[-1], rel=1e-12)
    ev = np.concatenate([sol.event_times(i) for i in range(sc.n_agents)])
    assert row["rate_final_window_per_agent_s"] == pytest.approx(((ev >= 11) & (ev < 12)).sum() / sc.n_agents)
    # 12 s is far below the 2/mu2 = 200 s the limit rule needs to fail: never fail
    assert {row[f"verdict_{c}"] for c in ("thm1_convergence", "thm1_gain_convergence",
                                           "thm2_uniform_over_time")} <= {"pass", "inconclusive"}


# -- end to end on a LocalCluster --------------------------------------------------
def test_sweep_on_a_local_cluster_resumes_and_records_error_rows(tmp_path, monkeypatch):
    """Two worker processes: every run gets a row equal to the in-process result; a rerun computes nothing;
    a lost part is recomputed alone; a run that raises is retried and then recorded as an error row."""
    from etdac.sweep.execute import dask_client, run_sweep
    from etdac.sweep.worker import execute
    monkeypatch.setenv("ETDAC_CACHE", os.environ.get("ETDAC_CACHE", str(tmp_path / "cache")))
    sw = _sweep()
    broken = dataclasses.replace(sw.runs[0], key="0" * 24, scenario={**sw.runs[0].scenario, "agents": 0})
    sw_err = dataclasses.replace(sw, runs=sw.runs + (broken,), retries=1)
    out = tmp_path / "out"
    with dask_client(None, 2, sw_err.retries) as client:
        _cluster_phases(sw, sw_err, out, client, execute, run_sweep)
    assert client.status == "closed"


def _cluster_phases(sw, sw_err, out, client, execute, run_sweep):
    res = run_sweep(sw_err, "", out, client=client, log=lambda *_: None)
    assert (res.total, res.computed, res.errors) == (5, 5, 1)
    rows = {r["key"]: r for r in read_table(out).to_pylist()}
    assert rows["0" * 24]["status"] == "error" and "agents" in rows["0" * 24]["message"]
    local = execute(sw.runs[1])
    remote = rows[sw.runs[1].key]
    assert remote["status"] == "ok" and remote["worker_pid"] != os.getpid()
    for col in ("total_i", "min_i", "err_final_max", "broadcasts_per_agent_s", "jumps"):
        assert remote[col] == local[col]
    assert remote["p_fbar"] == dict(sw.runs[1].values)["fbar"]
    # every measured column carries its unit in the Parquet schema
    import pyarrow.parquet as pq
    schema = pq.read_schema(ResultStore(out).part_files()[0])
    for col, unit in (("trend_xt_max_slope_per_s", b"reference units per s"), ("min_interval", b"s"),
                      ("rate_final_window_per_agent_s", b"1/s (broadcasts per agent per s)")):
        assert schema.field(col).metadata[b"unit"] == unit
    assert remote["verdict_thm1_convergence"] == "inconclusive" and remote["windows_judged"] == 0
    # rerun: nothing to compute
    again = run_sweep(sw_err, "", out, client=client, log=lambda *_: None)
    assert (again.computed, again.skipped) == (0, 5)
    # lose the table's rows of two runs (rewrite it without them): exactly those are recomputed
    import pyarrow.parquet as pq
    (part,) = ResultStore(out).part_files()
    t = pq.read_table(part)
    keep = [k for k, key in enumerate(t.column("key").to_pylist()) if key not in {sw.runs[2].key, sw.runs[3].key}]
    pq.write_table(t.take(keep), part)
    third = run_sweep(sw_err, "", out, client=client, log=lambda *_: None)
    assert third.computed == 2 and {r["key"] for r in read_table(out).to_pylist()} == {r.key for r in sw_err.runs}
    # the report of the table: figures and the trade-off table (fbar swept, delta not)
    from etdac.sweep.report import build_sweep_report
    rep = build_sweep_report(out, tex_only=True)
    assert rep.pdf is None and all(f.stat().st_size > 0 for f in rep.figures)
    tex = rep.tex.read_text()
    assert "not swept" in tex and "a larger fbar raises the smallest inter-event interval" in tex
    (out / "sweep-report-figures" / "mine.png").write_text("user file")
    with pytest.raises(Exception, match="was not written by this report builder"):
        build_sweep_report(out, tex_only=True)


@pytest.mark.parametrize("backend", ["python", "auto"])
def test_verified_row_carries_table2_and_theorem2_holds(backend):
    """With verify = true a row has low_i of Table 2 and every check; Theorem 2: min_i >= low_i for every agent.
    auto (the compiled loop): verified while simulated, segment by segment (streaming, the windows at the step
    nodes); python: the dense run verified whole."""
    from etdac.integrators.native import compiler
    from etdac.sweep.worker import execute
    if backend == "auto" and compiler() is None:
        pytest.skip("needs gcc")
    sw = _sweep(verify=True, seeds=1, axes={"fbar": [10.0]}, solver={"backend": backend})
    row = execute(sw.runs[0])
    assert row["windows_source"] == "nodes" and row["backend"] == ("python" if backend == "python" else "native")
    assert row["verified"] and row["check_thm2_min_interval_bound_status"] == "pass"
    low, mins, total = np.array(row["low_i"]), np.array(row["min_i"]), np.array(row["total_i"])
    assert np.all(low > 0) and np.all(mins >= low)
    # low_i <= fbar_i/delta_i (eta_bar >= 0) and the rates are the counts over the horizon
    assert np.all(low <= 10.0 / 1.0)
    assert row["broadcasts_per_agent_s"] == pytest.approx(total.mean() / 0.05)
    assert 0 < row["err_final_rms"] <= row["err_final_max"]


def test_verified_row_is_the_streaming_verification_of_etdac_verify():
    """verify = true on the compiled loop: the row's statuses and margins are those of the streaming pass of
    `etdac verify SCENARIO.toml` (1 s segments, nothing dense kept), bit for bit, over a 2.5 s horizon that
    crosses two segment boundaries; Theorem 2 holds per agent (min_i >= low_i)."""
    from etdac.integrators.native import compiler
    if compiler() is None:
        pytest.skip("needs gcc")
    from etdac.integrators.settings import SolverSettings
    from etdac.model.scenario import scenario_from_dict
    from etdac.streaming import simulate_verified
    from etdac.sweep.worker import execute
    from etdac.verification import VerifySettings
    sw = _sweep(verify=True, seeds=1, t_final=2.5, axes={"fbar": [10.0]}, solver={},
                run={"sample_dt": 0.01, "window_s": 0.5})
    spec = sw.runs[0]
    row = execute(spec)
    run, rep = simulate_verified(scenario_from_dict(spec.scenario), SolverSettings.from_dict(spec.solver),
                                 VerifySettings(window_s=0.5))
    assert not run.solution.has_dense and rep.run.pieces == 3
    for c in rep.checks:
        cid = c.id.replace(".", "_")
        assert row[f"check_{cid}_status"] == c.status.value, cid
        assert (row[f"check_{cid}_margin"] == c.margin) or (c.margin is None and math.isnan(row[f"check_{cid}_margin"]))
    assert row["total_i"] == [len(run.solution.event_times(i)) for i in range(8)]
    assert np.all(np.array(row["min_i"]) >= np.array(row["low_i"]))
