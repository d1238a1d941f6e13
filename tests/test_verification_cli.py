"""``etdac verify``: JSON schema, exit codes 0/3/2, JUnit, run folders and events.csv."""

from __future__ import annotations

import argparse
import json
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from etdac import cli_verify
from etdac.integrators.hybrid import SolverSettings
from etdac.model.scenario import paper_scenario

T_FINAL = 0.3


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="etdac")
    cli_verify.add_parser(parser.add_subparsers(dest="command", required=True))
    return cli_verify.run(parser.parse_args(argv))


@pytest.fixture(scope="module")
def toml(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("scenario") / "paper_short.toml"
    path.write_text(paper_scenario().with_t_final(T_FINAL).to_toml(), encoding="utf-8")
    return path


@pytest.fixture()
def folder(tmp_path) -> Path:
    """A run folder as `etdac simulate` leaves it."""
    from etdac.run import run_scenario, write_outputs
    out = tmp_path / "run"
    write_outputs(run_scenario(paper_scenario().with_t_final(T_FINAL), SolverSettings()), out, wall_time=1.0)
    return out


def test_toml_target_writes_json_and_junit(toml, tmp_path, capsys):
    out, junit = tmp_path / "v", tmp_path / "j" / "verify.xml"
    assert main(["verify", str(toml), "--out", str(out), "--junit", str(junit)]) == 0
    data = json.loads((out / "verification.json").read_text())
    assert set(data) >= {"checks", "constants", "table2", "scenario"}
    ids = [c["id"] for c in data["checks"]]
    assert {"thm1.flow_inequality", "thm2.min_interval_bound", "thm1.invariants", "proof.eq25"} <= set(ids)
    for c in data["checks"]:
        assert set(c) >= {"id", "claim", "equation", "status", "margin", "where", "points"}
        assert c["status"] in ("pass", "fail", "inconclusive")
    assert len(data["table2"]) == 8 and {"low", "min", "total"} <= set(data["table2"][0])
    assert "connected" in data["constants"]["note"]
    assert data["scenario"]["t_final"] == T_FINAL
    root = ET.parse(junit).getroot()
    assert [c.get("name") for c in root.findall("testcase")] == ids
    printed = capsys.readouterr().out
    assert "thm2.min_interval_bound" in printed and "Table 2" in printed
    assert not list(out.glob(".*.tmp"))


def test_required_check_failing_gives_3(toml, tmp_path, capsys):
    assert main(["verify", str(toml), "--out", str(tmp_path), "--require", "thm1.jump_nonincrease"]) == 3
    assert "thm1.jump_nonincrease" in capsys.readouterr().err
    assert (tmp_path / "verification.json").exists()
    assert main(["verify", str(toml), "--out", str(tmp_path), "--require-min-interval", "1.0"]) == 3
    assert main(["verify", str(toml), "--out", str(tmp_path), "--require-min-interval", "1e-4"]) == 0


def test_junit_agrees_with_the_exit_code(toml, tmp_path, capsys):
    """A CI that reads the JUnit file must see what the exit code says (issue 11, item 6)."""
    def junit(extra):
        path = tmp_path / "j.xml"
        code = main(["verify", str(toml), "--out", str(tmp_path), "--junit", str(path), *extra])
        root = ET.parse(path).getroot()
        cases = {c.get("name"): c for c in root.findall("testcase")}
        return code, root, cases
    code, root, cases = junit([])
    statuses = {n: {p.get("name"): p.get("value") for p in c.iter("property")}["status"] for n, c in cases.items()}
    assert "fail" in statuses.values()  # the paper run has failing, non-required checks (jumps of V)
    assert code == 0 and root.get("failures") == "0"
    for n, c in cases.items():
        if statuses[n] != "pass":
            assert c.find("skipped").get("message").startswith("not required: ")
    code, root, cases = junit(["--require", "thm1.jump_nonincrease"])
    assert code == 3 and root.get("failures") == "1"
    assert cases["thm1.jump_nonincrease"].find("failure") is not None


@pytest.mark.parametrize("argv, field", [
    (["verify", "nowhere.toml"], "nowhere.toml"),
    (["verify", "{toml}", "--require", "thm9.bogus"], "--require"),
    (["verify", "{toml}", "--require-min-interval", "-1"], "--require-min-interval"),
])
def test_bad_input_gives_2_and_writes_nothing(toml, tmp_path, capsys, argv, field):
    argv = [a.replace("{toml}", str(toml)) for a in argv] + ["--out", str(tmp_path / "v")]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and field in err and "Traceback" not in err
    assert not (tmp_path / "v").exists()


def test_folder_target_resimulates_and_checks_events(folder, capsys):
    assert main(["verify", str(folder)]) == 0
    assert json.loads((folder / "verification.json").read_text())["checks"]


def test_folder_with_edited_events_is_bad_input(folder, capsys):
    lines = (folder / "events.csv").read_text().splitlines()
    agent, t = lines[12].split(",")
    lines[12] = f"{agent},{float(t) + 1e-15!r}"
    (folder / "events.csv").write_text("\n".join(lines) + "\n")
    assert main(["verify", str(folder)]) == 2  # the manifest no longer matches
    assert "events.csv" in capsys.readouterr().err
    from etdac.model.runfolder import finish_run
    finish_run(folder)  # a forger who also rewrote the manifest: re-simulation still catches it
    assert main(["verify", str(folder)]) == 2
    err = capsys.readouterr().err
    assert "events.csv" in err and "row 13" in err
    assert not (folder / "verification.json").exists()


def test_folder_without_summary_is_bad_input(tmp_path, capsys):
    assert main(["verify", str(tmp_path)]) == 2
    assert "manifest.json" in capsys.readouterr().err


def test_toml_with_t_final_streams_and_writes_windows(toml, tmp_path, capsys):
    out = tmp_path / "v"
    assert main(["verify", str(toml), "--t-final", "0.6", "--window-s", "0.1", "--out", str(out)]) == 0
    data = json.loads((out / "verification.json").read_text())
    assert data["run"]["t_end"] == pytest.approx(0.6) and data["run"]["pieces"] >= 1
    assert len(data["windows"]["rows"]) == 6 and data["windows"]["width_s"] == 0.1
    assert "thm2.uniform_over_time" in [c["id"] for c in data["checks"]]
    import numpy as np
    with np.load(out / "windows.npz") as z:
        assert z["xt_max"].shape == (6, 8)
    assert main(["verify", str(toml), "--t-final", "-1", "--out", str(out)]) == 2


def test_simulate_verify_with_event_record(tmp_path, capsys):
    from etdac.cli import main as etdac_main
    out = tmp_path / "s"
    code = etdac_main(["simulate", "--t-final", "0.4", "--record", "events", "--sample-dt", "0.05", "--verify",
                       "--window-s", "0.1", "--out", str(out), "--quiet"])
    assert code == 0
    names = {p.name for p in out.iterdir()}
    assert {"events.csv", "summary.json", "trajectory.npz", "verification.json", "windows.npz"} <= names
    rep = json.loads((out / "verification.json").read_text())
    n_events = len((out / "events.csv").read_text().splitlines()) - 1 - 8       # header, t = 0 broadcasts
    assert rep["run"]["jumps"] <= n_events and sum(r["total"] for r in rep["table2"]) == n_events


def _readme_ci_line() -> str:
    """The README's CI line: the literal ``etdac verify ... --junit`` command (not a synopsis with ``[...]``)."""
    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text(encoding="utf-8")
    lines = [ln.strip() for ln in readme.splitlines() if ln.strip().startswith("etdac verify ") and "--junit" in ln
             and not set("[]|<>") & set(ln)]
    assert lines, "README.md has no `etdac verify ... --junit` CI line"
    return lines[0]


def test_readme_ci_line_keeps_the_default_required_checks(tmp_path, monkeypatch, capsys):
    """The README's CI line, run exactly as written on the default paper run (issue 20, item 3).

    ``--require`` adds to the default required checks: Theorem 2's bound, the
    invariants and run.complete stay required, and the JUnit's failures are
    exactly the required checks that did not pass, > 0 exactly when verify exits 3.
    """
    import shlex
    from etdac.cli import main as etdac
    from etdac.verification import DEFAULT_REQUIRED
    line = _readme_ci_line()
    argv = shlex.split(line)[1:]
    folder = argv[1]
    assert "--require" in argv and {"thm2.min_interval_bound", "thm1.invariants", "run.complete"} <= set(DEFAULT_REQUIRED)
    monkeypatch.chdir(tmp_path)
    assert etdac(["simulate", "--out", folder]) == 0           # the run the line verifies: `etdac simulate --out DIR`
    capsys.readouterr()
    code = etdac(argv)
    junit = Path(argv[argv.index("--junit") + 1])
    root = ET.parse(junit).getroot()
    props = {c.get("name"): {p.get("name"): p.get("value") for p in c.iter("property")}
             for c in root.findall("testcase")}
    added = [argv[k + 1] for k, a in enumerate(argv) if a == "--require"] + ["user.min_interval"]
    for cid in (*DEFAULT_REQUIRED, *added):
        assert props[cid]["required"] == "true", cid
    required = [n for n, p in props.items() if p["required"] == "true"]
    assert sorted(required) == sorted(set(DEFAULT_REQUIRED) | set(added))
    failed = [n for n in required if props[n]["status"] != "pass"]
    assert int(root.get("failures")) == len(failed) == len(root.findall("testcase/failure"))
    assert code == (3 if failed else 0)
    printed = capsys.readouterr()
    if failed:
        assert all(n in printed.err for n in failed)
    else:
        assert "required checks passed: " in printed.out and all(n in printed.out for n in required)


def test_require_only_replaces_the_defaults(toml, tmp_path, capsys):
    path = tmp_path / "j.xml"
    assert main(["verify", str(toml), "--out", str(tmp_path), "--junit", str(path),
                 "--require-only", "thm1.flow_inequality"]) == 0
    req = {c.get("name"): {p.get("name"): p.get("value") for p in c.iter("property")}["required"]
           for c in ET.parse(path).getroot().findall("testcase")}
    assert [n for n, v in req.items() if v == "true"] == ["thm1.flow_inequality"]
    assert main(["verify", str(toml), "--out", str(tmp_path), "--require-only", "thm9.bogus"]) == 2
    assert "--require-only" in capsys.readouterr().err


def test_a_run_that_ended_early_exits_3_naming_the_reason(tmp_path, capsys):
    """A run stopped by a budget passes every check on [0, t_end]; run.complete (required by default) fails."""
    from etdac.cli import main as etdac
    out = tmp_path / "short"
    assert etdac(["simulate", "--t-final", str(T_FINAL), "--max-steps", "300", "--out", str(out)]) == 1
    capsys.readouterr()
    path = tmp_path / "j.xml"
    assert main(["verify", str(out), "--junit", str(path), "--require-only", "thm1.invariants"]) == 0
    assert main(["verify", str(out), "--junit", str(path)]) == 3
    err = capsys.readouterr().err
    assert "run.complete" in err and "step budget" in err and f"t_final = {T_FINAL:g} s" in err
    data = json.loads((out / "verification.json").read_text())
    rc = next(c for c in data["checks"] if c["id"] == "run.complete")
    assert rc["status"] == "fail" and rc["margin"] == pytest.approx(data["run"]["t_end"] - T_FINAL)
    assert data["run"]["t_end"] < T_FINAL
    failures = ET.parse(path).getroot().findall("testcase/failure")
    assert [f.get("message").split()[0] for f in failures] == ["run.complete"]


def test_scenario_too_large_to_compile_is_verified_by_the_async_kernel(toml, tmp_path, monkeypatch, capsys):
    """verify SCENARIO.toml takes simulate's loop: a model above the compile limit runs the asynchronous
    kernel and its event-log checks, without building the global closed loop (minutes for 200 agents)."""
    import etdac.integrators.auto as auto
    import etdac.model.closed_loop as closed_loop
    monkeypatch.setattr(auto, "NATIVE_MAX_INSTRUCTIONS", 1000)    # the paper's 8 agents count as large here
    def refuse(*_):
        raise AssertionError("the global closed loop was built")
    monkeypatch.setattr(closed_loop, "build_closed_loop", refuse)
    out = tmp_path / "v"
    code = main(["verify", str(toml), "--out", str(out)])
    cap = capsys.readouterr()
    assert "asynchronous per-agent integrator" in cap.err
    data = json.loads((out / "verification.json").read_text())
    status = {c["id"]: c["status"] for c in data["checks"]}
    assert status["run.complete"] == "pass" and data["run"]["t_end"] == pytest.approx(T_FINAL)
    # Theorem 2's bound needs the sups of |e_i| along every interval: not judged from grid samples, so the
    # default required checks are inconclusive and verify says so with exit 3 instead of passing
    assert status["thm2.min_interval_bound"] == "inconclusive" and code == 3
    assert "thm2.min_interval_bound" in cap.err
