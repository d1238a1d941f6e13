"""etdac table1 (issue 18 item 5): the initialization draws, the verdict rules, the locality column, bad input,
and a short end-to-end run checked against what the mechanisms imply (periodic: a broadcast every h)."""

from __future__ import annotations

import dataclasses
import json
import math
import os
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from etdac.cli import main
from etdac.model.closed_loop import build_closed_loop
from etdac.model.expressions import parse_condition
from etdac.model.mechanisms import builtin
from etdac.model.scenario import paper_scenario, paper_scenario_data
from etdac.model.variants import with_overrides
from etdac.table1.judge import PROPERTIES, Verdict, initialization, no_global_information, uniform_miet, zero_error
from etdac.table1.plan import C_HAT_RANGE, C_RATIO, Z_RANGE, Kind, init_draw, make_plan, zero_sum

VOCABULARY = {v.value for v in Verdict}
MEASURED = ("broadcasts_per_agent_per_s_first_window", "broadcasts_per_agent_per_s_last_window",
            "final_window_max_abs_xtilde_x", "min_interval_ms")


# -- the initialization Monte Carlo -------------------------------------------------------------------------
@pytest.mark.parametrize("k", range(6))
def test_the_projection_sums_to_zero_to_round_off_and_is_orthogonal(k):
    rng = np.random.default_rng(k)
    z = rng.uniform(-10.0 ** k, 10.0 ** k, 3 + 5 * k) + 7.0 ** k       # offsets large against the spread
    p = zero_sum(z)
    scale = np.abs(z).max()
    assert abs(math.fsum(p)) <= 4 * np.finfo(float).eps * scale       # one rounding of an entry, not n of them
    shift = z - p                                                      # z - P z = mean(z) * 1: orthogonal
    assert np.allclose(shift, math.fsum(z) / z.size, rtol=1e-14, atol=4 * np.finfo(float).eps * scale)
    assert np.allclose(zero_sum(p), p, rtol=0, atol=4 * np.finfo(float).eps * scale)   # a projection


def test_the_draws_keep_the_papers_gain_order_and_their_ranges():
    for k in range(20):
        z, c, c_hat = init_draw(k, 8, 8)
        assert np.all(np.abs(z) <= Z_RANGE) and abs(z.sum()) > 0
        assert np.all(c >= c_hat) and np.all(c_hat >= C_HAT_RANGE[0]) and np.all(c_hat <= C_HAT_RANGE[1])
        assert np.all(c <= C_RATIO * c_hat * (1 + 1e-15))
    assert not np.array_equal(init_draw(0, 8, 8)[0], init_draw(1, 8, 8)[0])
    assert all(np.array_equal(a, b) for a, b in zip(init_draw(3, 8, 8), init_draw(3, 8, 8)))   # rerun: same draw


def test_the_plan_runs_each_draw_as_drawn_and_projected_with_the_same_gains():
    plan = make_plan(paper_scenario_data(), "paper", ("xu-dynamic",), 2, 30.0, 20.0, 2, "test")
    runs = {(r.kind, r.draw): r for r in plan.runs}
    assert sorted(k for k, _ in runs) == sorted(k.value for k in Kind for _ in range(2))
    default = runs[(Kind.INIT_DEFAULT.value, 0)].scenario["initial"]
    for d in range(2):
        za = np.array(runs[(Kind.INIT_NONZERO.value, d)].scenario["initial"]["z"])
        assert abs(za.sum()) > 1.0
        for nonzero, zero in ((Kind.INIT_Z_NONZERO, Kind.INIT_Z_ZERO), (Kind.INIT_NONZERO, Kind.INIT_ZERO)):
            a, b = runs[(nonzero.value, d)].scenario, runs[(zero.value, d)].scenario
            zb = np.array(b["initial"]["z"])
            np.testing.assert_array_equal(np.array(a["initial"]["z"]), za)      # one z(0) per draw
            assert abs(math.fsum(zb)) <= 4 * np.finfo(float).eps * np.abs(za).max()
            np.testing.assert_array_equal(zb, zero_sum(za))
            assert a["initial"]["c"] == b["initial"]["c"] and a["initial"]["c_hat"] == b["initial"]["c_hat"]
            assert a["t_final"] == b["t_final"] == 20.0
        z_only = runs[(Kind.INIT_Z_NONZERO.value, d)].scenario["initial"]
        assert z_only["c"] == default["c"] and z_only["c_hat"] == default["c_hat"]   # only z(0) changes
        drawn = runs[(Kind.INIT_NONZERO.value, d)].scenario["initial"]
        assert all(drawn["c"][e] >= drawn["c_hat"][e] >= 1 for e in drawn["c"]) and drawn["c"] != default["c"]
    assert [runs[(Kind.MAIN.value, s)].scenario["t_final"] for s in range(2)] == [30.0, 30.0]
    main_z = [runs[(Kind.MAIN.value, s)].scenario["initial"]["z"] for s in range(2)]
    assert main_z[0] != main_z[1]                   # seeds redraw the scenario's own z(0)
    assert len({r.key for r in plan.runs}) == len(plan.runs)


# -- the verdict rules on constructed rows ------------------------------------------------------------------
def _row(kind, xt_final, status="ok", termination="REACHED_T_FINAL", seed=0, conv="pass", uot="pass",
         intervals=(0.02, 0.02, 0.02, 0.02, 0.02)):
    k = len(intervals)
    return {"kind": kind, "seed": seed, "draw": seed, "status": status, "termination": termination, "message": "",
            "t_end": 10.0 * k, "broadcasts": 100, "tail_jumps": 0, "tail_span_s": 0.0, "z0_sum": 1.0, "c0_min": 60.0,
            "c_hat0_min": 50.0, "w_start": [10.0 * i for i in range(k)], "w_covered": [10.0] * k,
            "w_xt_max": [5.0] * (k - 1) + [xt_final], "w_min_interval": list(intervals), "w_rate": [50.0] * k,
            "w_judged": list(range(1, k)), "conv_status": conv, "conv_reason": "" if conv == "pass" else "why",
            "uot_status": uot, "uot_reason": "" if uot == "pass" else "why"}


def test_initialization_holds_within_twice_the_defaults_worst_and_is_contradicted_beyond():
    refs = [_row("init-default", 0.10), _row("init-default", 0.20, seed=1)]
    inside = [_row("init-sum-nonzero", 0.39), _row("init-sum-zero", 0.05)]
    v = initialization(refs, inside, 50.0)
    assert v.verdict is Verdict.HOLDS and "0.4 x" in v.evidence          # band 2 x 0.2
    v = initialization(refs, inside + [_row("init-sum-zero", 0.41, seed=3)], 50.0)
    assert v.verdict is Verdict.CONTRADICTED and "init-sum-zero draw 3" in v.evidence
    early = _row("init-sum-zero", 0.01, status="ended_early", termination="EVENT_STORM")
    assert initialization(refs, inside + [early], 50.0).verdict is Verdict.INCONCLUSIVE


def test_zero_error_needs_200_s_and_any_failing_seed_contradicts():
    rows = [_row("main", 1e-3), _row("main", 1e-3, seed=1)]
    assert zero_error(rows, 250.0).verdict is Verdict.HOLDS
    assert zero_error([rows[0], _row("main", 1.0, seed=1, conv="fail")], 250.0).verdict is Verdict.CONTRADICTED
    assert zero_error([rows[0], _row("main", 1.0, seed=1, conv="inconclusive")], 250.0).verdict is Verdict.INCONCLUSIVE
    short = zero_error(rows, 199.0)
    assert short.verdict is Verdict.INCONCLUSIVE and "200 s" in short.evidence


def test_uniform_miet_an_event_storm_contradicts_and_continuous_has_no_intervals():
    xu, cont = builtin("xu-dynamic"), builtin("continuous")
    rows = [_row("main", 0.1), _row("main", 0.1, seed=1, intervals=(0.02, 0.01, 0.005, 0.003, 0.002))]
    v = uniform_miet(rows, xu)
    assert v.verdict is Verdict.HOLDS and "global minimum interval 2 ms" in v.evidence
    storm = _row("main", 0.1, status="ended_early", termination="EVENT_STORM", intervals=(1e-8,))
    v = uniform_miet([rows[0], storm], xu)
    assert v.verdict is Verdict.CONTRADICTED and "1e-05 ms" in v.evidence
    v = uniform_miet(rows, cont)
    assert v.verdict is Verdict.NOT_APPLICABLE and "no events" in v.evidence


# -- the locality column ---------------------------------------------------------------------------------------
def test_the_locality_column_is_local_for_the_paper_and_names_a_non_local_dependency():
    cl = build_closed_loop(paper_scenario())
    v = no_global_information(cl, builtin("xu-dynamic"))
    assert v.verdict is Verdict.HOLDS and v.evidence.startswith("local")
    g = ca.SX(cl.system.guards)
    g[0] = g[0] + cl.system.x[cl.system.state_names.index("z[5]")]    # agent 1 reads agent 5's z: not a neighbour
    bad = dataclasses.replace(cl, system=dataclasses.replace(cl.system, guards=g))
    v = no_global_information(bad, builtin("xu-dynamic"))
    assert v.verdict is Verdict.CONTRADICTED and v.evidence == "agent 1's guard reads z[5] (agent 5's state)"


def test_a_parameter_rule_naming_lambda2_is_not_local():
    thr = builtin("threshold")
    cl = build_closed_loop(with_overrides(paper_scenario(), {"mechanism.name": "threshold"}))
    assert no_global_information(cl, thr).verdict is Verdict.HOLDS
    rule = parse_condition("eps < 1/lambda2", field="rule", names=("eps", "lambda2"))
    eps = dataclasses.replace(thr.parameters[0], rules=(*thr.parameters[0].rules, rule))
    v = no_global_information(cl, dataclasses.replace(thr, parameters=(eps,)))
    assert v.verdict is Verdict.CONTRADICTED and "lambda2" in v.evidence and "eps < 1/lambda2" in v.evidence


# -- bad input: one line, exit 2, nothing written -----------------------------------------------------------------
def _exit_code(argv) -> int:
    try:
        return main(argv)
    except SystemExit as stop:          # argparse refuses an option's value itself
        return int(stop.code)


@pytest.mark.parametrize("args, field", [(["--mechanisms", "xu-dynamic,nope"], "--mechanisms"),
                                         (["--seeds", "0"], "--seeds"), (["--t-final", "-1"], "--t-final"),
                                         (["--t-final", "30", "--init-t-final", "40"], "--init-t-final"),
                                         (["--scheduler", "localhost"], "--scheduler")])
def test_bad_options_exit_2_with_one_line_and_write_nothing(tmp_path, capsys, args, field):
    out = tmp_path / "t1"
    assert _exit_code(["table1", "--out", str(out), *args]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and field in err
    assert not out.exists()


def test_a_non_empty_folder_is_refused_without_force(tmp_path, capsys):
    out = tmp_path / "t1"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    assert main(["table1", "--out", str(out), "--mechanisms", "periodic"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--force" in err
    assert sorted(os.listdir(out)) == ["keep.txt"]


def test_a_bad_scenario_file_is_refused_before_anything_is_written(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    paper = Path(__file__).resolve().parents[1] / "scenarios" / "paper.toml"
    bad.write_text(paper.read_text().replace("gamma = 1.0", "gamma = -1.0"))
    out = tmp_path / "t1"
    assert main(["table1", str(bad), "--out", str(out), "--mechanisms", "periodic"]) == 2
    assert "gamma" in capsys.readouterr().err and not out.exists()


# -- a short run end to end --------------------------------------------------------------------------------------
@pytest.mark.slow
def test_a_short_run_writes_the_issues_form_and_measures_periodic_exactly(tmp_path):
    out = tmp_path / "t1"
    code = main(["table1", "--out", str(out), "--t-final", "40", "--init-t-final", "20", "--init-draws", "1",
                 "--seeds", "1", "--mechanisms", "xu-dynamic,periodic", "--workers", "2", "--quiet"])
    assert code == 0
    doc = json.loads((out / "table1.json").read_text())
    assert list(doc) == ["mechanisms"] and [e["id"] for e in doc["mechanisms"]] == ["xu-dynamic", "periodic"]
    for e in doc["mechanisms"]:
        assert set(e) == {"id", "properties", "measured"} and list(e["properties"]) == list(PROPERTIES)
        for p in e["properties"].values():
            assert set(p) == {"verdict", "evidence"} and p["verdict"] in VOCABULARY and p["evidence"]
        assert set(MEASURED) <= set(e["measured"])
        z = e["properties"]["zero_error"]
        assert z["verdict"] == "inconclusive" and "shorter than the 200 s" in z["evidence"]   # T = 40 s < 200 s
    xu, per = doc["mechanisms"]
    assert xu["properties"]["no_global_information"]["verdict"] == "holds"
    assert xu["properties"]["no_global_information"]["evidence"].startswith("local")
    # periodic, h = 20 ms: every agent broadcasts at k h, so a full 10 s window holds exactly 500 broadcasts
    # per agent (the first window 499: the broadcast at t = 0 is the initial one), and every interval is h
    h = builtin("periodic").parameter("h").default
    m = per["measured"]
    assert m["broadcasts_per_agent_per_s_last_window"] == pytest.approx(1 / h, rel=1e-12)
    assert m["broadcasts_per_agent_per_s_first_window"] == pytest.approx((10 / h - 1) / 10, rel=1e-12)
    assert m["min_interval_ms"] == pytest.approx(h * 1e3, rel=1e-9)
    assert m["final_window_max_abs_xtilde_x"] > 0
    assert (out / "table1.pdf").read_bytes()[:5] == b"%PDF-"
    meta = json.loads((out / "table1-run.json").read_text())
    assert meta["runs"] == meta["computed"] == 2 * (1 + 1 + 4) and meta["errors"] == 0
