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
