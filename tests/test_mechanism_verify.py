"""Verification, CLI and sweep of runs whose triggering mechanism is not the paper's law.

The checks of the paper's V and bound (33) are "not applicable" with the
mechanism's reason; ``thm1.invariants`` is what holds for every mechanism
plus the mechanism's declared invariants, evaluated where the paper's are
(dense nodes, both sides of jumps, grid samples).  A declared invariant that
the dynamics break must fail at the point where it is most violated.
"""

from __future__ import annotations

import argparse
import json
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
from mechanism_reference import PERIODIC_BODY

from etdac import cli_verify
from etdac.integrators.hybrid import SolverSettings, simulate
from etdac.integrators.settings import Record
from etdac.model.closed_loop import build_closed_loop
from etdac.model.mechanisms import builtins
from etdac.model.scenario import load_scenario, paper_scenario
from etdac.model.variants import with_overrides
from etdac.verification import DEFAULT_REQUIRED, ScenarioLoop, Status, VerificationReport, VerifySettings, verify
from etdac.verification.ids import CHECK_IDS, PROOF_STEP_IDS
from etdac.verification.stream import verify_stream

T_FINAL = 1.0
H = 0.02                      # periodic's default period [s]
#: The checks about the paper's V and its bound (33): they apply to xu-dynamic only.
PAPER_ONLY = {"thm1.flow_inequality", "thm1.jump_nonincrease", "thm1.integrated_bound", "thm2.min_interval_bound",
              *PROOF_STEP_IDS}

BROKEN = ('id = "periodic-broken"\nsummary = "periodic, declaring an invariant its dynamics break"\n'
          + PERIODIC_BODY + '[[invariants]]\nlabel = "tau_i >= h_i/2 (false)"\nexpression = "tau - 0.5*h"\n')


def _mechanism(name: str, t_final: float = T_FINAL):
    return with_overrides(paper_scenario().with_t_final(t_final), {"mechanism.name": name})


def _broken(tmp: Path, t_final: float = T_FINAL):
    (tmp / "broken.toml").write_text(BROKEN, encoding="utf-8")
    path = tmp / "scenario.toml"
    path.write_text(paper_scenario().with_t_final(t_final).to_toml() + '\n[mechanism]\nfile = "broken.toml"\n',
                    encoding="utf-8")
    return load_scenario(path)


def _dense(sc) -> VerificationReport:
    return verify_stream(build_closed_loop(sc), SolverSettings(), VerifySettings(window_s=0.25))


def _events(sc) -> VerificationReport:
    cl = build_closed_loop(sc)
    sol = simulate(cl.system, SolverSettings().with_recording(Record.EVENTS, 1e-3))
    return verify(sol, ScenarioLoop(sc), window_s=0.25)


@pytest.fixture(scope="module")
def periodic() -> VerificationReport:
    return _dense(_mechanism("periodic"))


def test_periodic_statuses(periodic):
    """Exactly the paper-only checks are not applicable, each with the mechanism's reason; the invariants pass."""
    mech = builtins()["periodic"]
    na = {c.id for c in periodic.checks if c.status is Status.NOT_APPLICABLE}
    assert na == PAPER_ONLY
    assert {cid for cid in CHECK_IDS if mech.not_applicable(cid)} >= na
    for c in periodic.checks:
        if c.status is Status.NOT_APPLICABLE:
            assert c.reason == mech.not_applicable(c.id) and c.points == 0 and c.margin is None
    inv = periodic.get("thm1.invariants")
    assert inv.status is Status.PASS and inv.points > 0
    labels = {d["label"] for d in inv.details["links"]}
    assert {"c_ij = c_ji", "c_ij >= c_hat_ij", "c_hat_ij >= 1", "sum_i u_i = 0 on the component"} <= labels
    assert any("min(tau, h - tau)" in lb for lb in labels)
    # every agent broadcasts every h: n intervals of exactly h per agent (to the root tolerance)
    mins = np.array([r.min for r in periodic.table2])
    assert np.allclose(mins, H, rtol=0, atol=1e-9)
    assert periodic.get("run.complete").status is Status.PASS
    assert periodic.applicable(DEFAULT_REQUIRED) == ("thm1.invariants", "run.complete")


def test_paper_law_has_no_not_applicable():
    """The paper's law is judged by every check (the report is the same as before mechanisms existed)."""
    mech = builtins()["xu-dynamic"]
    assert all(mech.not_applicable(cid) == "" for cid in CHECK_IDS)


def test_broken_invariant_fails_at_its_worst_point(tmp_path):
    """tau - h/2 >= 0 is false: tau_i runs down from h to 0 before each reset. The worst point is where tau = 0,
    i.e. at a broadcast (a multiple of h), with margin -h/2."""
    rep = _dense(_broken(tmp_path))
    inv = rep.get("thm1.invariants")
    assert inv.status is Status.FAIL
    assert inv.margin == pytest.approx(-0.5 * H, abs=1e-9)
    w = inv.where
    assert "tau - 0.5*h" in w.step and w.agent is not None
    assert abs(w.t / H - round(w.t / H)) < 1e-6 and round(w.t / H) >= 1
    bad = next(d for d in inv.details["links"] if "tau - 0.5*h" in d["label"])
    assert bad["violating_points"] > 0
    # the other invariants hold on the same run
    assert all(d["violating_points"] == 0 for d in inv.details["links"] if d is not bad)


def test_event_log_run_checks_the_invariants_on_the_grid(tmp_path):
    """Without dense output the invariants are evaluated at the grid samples: periodic's pass, the broken one
    fails with tau at a sample no larger than one grid step after a reset."""
    rep = _events(_mechanism("periodic"))
    inv = rep.get("thm1.invariants")
    assert inv.status is Status.PASS and inv.points >= int(T_FINAL / 1e-3)
    assert {c.id for c in rep.checks if c.status is Status.NOT_APPLICABLE} == PAPER_ONLY
    assert rep.windows.source == "grid"
    broken = _events(_broken(tmp_path)).get("thm1.invariants")
    assert broken.status is Status.FAIL
    assert -0.5 * H - 1e-9 <= broken.margin <= -0.5 * H + 1e-3 + 1e-9


def test_fixed_gain_keeps_the_gains(tmp_path):
    """fixed-gain: c and c_hat are checked constant at every point; the gains' limit does not apply."""
    rep = _dense(_mechanism("fixed-gain", 0.3))
    inv = rep.get("thm1.invariants")
    assert inv.status is Status.PASS
    labels = {d["label"] for d in inv.details["links"]}
    assert {"c_ij = c_ij(0) (fixed gains)", "c_hat_ij = c_hat_ij(0) (fixed gains)"} <= labels
    assert "c_ij >= c_hat_ij" not in labels
    assert rep.get("thm1.gain_convergence").status is Status.NOT_APPLICABLE


def test_json_and_junit(periodic):
    back = VerificationReport.from_json(periodic.to_json())
    assert [(c.id, c.status, c.reason) for c in back.checks] == [(c.id, c.status, c.reason) for c in periodic.checks]
    root = ET.fromstring(periodic.to_junit(required=periodic.applicable(DEFAULT_REQUIRED)))
    assert root.get("failures") == "0"
    for case in root.iter("testcase"):
        c = periodic.get(case.get("name"))
        skipped = case.find("skipped")
        if c.status is Status.NOT_APPLICABLE:
            assert skipped is not None and skipped.get("message") == f"not applicable: {c.reason}"
            assert case.find("failure") is None
    # requiring everything: a not-applicable check is still skipped, never a failure
    root = ET.fromstring(periodic.to_junit())
    assert all(case.find("failure") is None for case in root.iter("testcase")
               if periodic.get(case.get("name")).status is Status.NOT_APPLICABLE)
    assert "not applicable: " in periodic.table() and "low_i [ms]" not in periodic.table()


def _cli(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="etdac")
    cli_verify.add_parser(parser.add_subparsers(dest="command", required=True))
    return cli_verify.run(parser.parse_args(["verify", *argv]))


@pytest.fixture(scope="module")
def toml(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("scenario") / "short.toml"
    path.write_text(paper_scenario().with_t_final(0.3).to_toml(), encoding="utf-8")
    return path


def test_cli_requires_only_what_applies(toml, tmp_path, capsys):
    out = tmp_path / "ok"
    code = _cli([str(toml), "--set", 'mechanism.name="periodic"', "--out", str(out), "--junit", str(tmp_path / "j.xml")])
    assert code == 0
    data = json.loads((out / "verification.json").read_text())
    assert {c["id"] for c in data["checks"] if c["status"] == "not-applicable"} == PAPER_ONLY
    assert "required checks passed: thm1.invariants, run.complete" in capsys.readouterr().out
    bad = tmp_path / "bad"
    code = _cli([str(toml), "--set", 'mechanism.name="periodic"', "--out", str(bad), "--require",
                 "thm2.min_interval_bound"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "thm2.min_interval_bound does not apply" in err[0]
    assert not bad.exists()


def test_mechanisms_command(capsys):
    from etdac.cli import main
    assert main(["mechanisms", "--json"]) == 0
    listed = json.loads(capsys.readouterr().out)["mechanisms"]
    assert [m["id"] for m in listed] == list(builtins())
    assert sum(m["default"] for m in listed) == 1 and listed[0]["id"] == "xu-dynamic"
    for m, spec in zip(listed, builtins().values()):
        assert [(p["name"], p["unit"], p["default"]) for p in m["parameters"]] == \
            [(p.name, p.unit, p.default) for p in spec.parameters]
        assert all(p["unit"] for p in m["parameters"])
        assert m["equations"] == spec.equations
    assert main(["mechanisms"]) == 0
    text = capsys.readouterr().out
    assert "parameter h [s], agent, default 0.02 s, h > 0" in text


def test_mechanisms_command_checks_a_file(tmp_path, capsys):
    from etdac.cli import main
    good = tmp_path / "good.toml"
    good.write_text(BROKEN, encoding="utf-8")
    assert main(["mechanisms", str(good)]) == 0
    assert "periodic-broken" in capsys.readouterr().out
    bad = tmp_path / "bad.toml"
    bad.write_text(BROKEN.replace('flow = "-1"', 'flow = "-1 + nope"'), encoding="utf-8")
    assert main(["mechanisms", str(bad)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "states.tau.flow" in err[0] and "bad.toml" in err[0] and "nope" in err[0]


def test_sweep_over_a_mechanism_parameter(tmp_path):
    from etdac.sweep.spec import SweepError, sweep_from_dict
    base = tmp_path / "periodic.toml"
    base.write_text(paper_scenario().to_toml() + '\n[mechanism]\nname = "periodic"\n', encoding="utf-8")
    data = {"name": "h", "base": "periodic.toml", "t_final": 2.0, "seeds": 1,
            "axes": {"mechanism": {"parameters": {"h": [0.01, 0.04]}}}}
    sw = sweep_from_dict(data, path=tmp_path / "sweep.toml")
    got = [run.scenario["mechanism"] for run in sw.runs]
    assert [g["name"] for g in got] == ["periodic", "periodic"]
    assert [set(np.atleast_1d(g["parameters"]["h"])) for g in got] == [{0.01}, {0.04}]   # h per agent
    with pytest.raises(SweepError, match="not a parameter of the base scenario's mechanism periodic"):
        sweep_from_dict(dict(data, axes={"mechanism.parameters.eps": [0.1]}), path=tmp_path / "sweep.toml")
    with pytest.raises(SweepError, match="h"):     # the mechanism's rule h > 0, at the point that breaks it
        sweep_from_dict(dict(data, axes={"mechanism.parameters.h": [0.01, -1.0]}), path=tmp_path / "sweep.toml")


def test_identify_refuses_another_mechanism(tmp_path):
    import tomllib
    from etdac.identify.spec import identify_from_dict
    from etdac.sweep.spec import SweepError
    spec = tomllib.loads((Path(__file__).parents[1] / "scenarios" / "identify-fig2.toml").read_text(encoding="utf-8"))
    base = tmp_path / "periodic.toml"
    base.write_text(paper_scenario().to_toml() + '\n[mechanism]\nname = "periodic"\n', encoding="utf-8")
    with pytest.raises(SweepError, match="identify fits the paper's Table 2"):
        identify_from_dict(dict(spec, base="periodic.toml"), path=tmp_path / "id.toml")


def test_first_page_says_not_applicable(periodic):
    """Page 1: Theorem 1's and 2's bounds are not applicable to periodic, with the reason; its limits are judged
    on their own checks, and the declared invariants are named as what was checked instead."""
    from etdac.reports import verdicts as V
    lines = V.verdict_lines([V.EvidenceRun(periodic, "1")], ["tab:checks"])
    by = {tv["verdict"].theorem: tv for tv in lines}
    claims = {cv.claim.name + str(cv.claim.theorem): cv.verdict for tv in by.values() for cv in tv["verdict"].claims}
    assert claims["bound1"] is V.Verdict.NOT_APPLICABLE and claims["bound2"] is V.Verdict.NOT_APPLICABLE
    assert claims["limits1"] is not V.Verdict.NOT_APPLICABLE
    reason = builtins()["periodic"].not_applicable("thm2.min_interval_bound")
    assert any(reason in c for c in by[2]["claims"])
    assert any("not applicable" in c and "Checked instead" in c and "invariants" in c for c in by[1]["claims"])
    assert "not applicable" in by[1]["theorem"] and "not applicable" in by[2]["theorem"]


def test_another_mechanism_is_a_difference_from_the_paper():
    """Table 2 is compared with the paper's only for the paper's law: another mechanism blocks the comparison."""
    from etdac.reports.paper_diff import paper_differences
    assert paper_differences(paper_scenario()) == ()
    diffs = {d.key: d for d in paper_differences(_mechanism("periodic", 12.0))}
    assert diffs["mechanism"].value == "periodic" and diffs["mechanism"].paper == "xu-dynamic"
    assert diffs["mechanism"].blocks_comparison
    assert diffs["mechanism.parameters.h"].value == "0.02"
