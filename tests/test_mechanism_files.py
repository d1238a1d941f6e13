"""Bad mechanism files at the command line: one line naming the field, exit code 2, nothing written.

A mechanism file is untrusted input (model/mechanism_file.py): every case
below is a scenario whose ``[mechanism] file`` is bad, given to ``etdac
simulate SCENARIO --out DIR``.  The error must name the field of the file
that is wrong (as ``mechanism.file (PATH).FIELD``), and nothing may be
written: DIR does not exist afterwards.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from mechanism_reference import PERIODIC_BODY, small

from etdac.cli import main
from etdac.model.toml_write import dumps

GOOD_PERIODIC = '\nid = "my-periodic"\n' + PERIODIC_BODY

#: (case, the file's text, text the error line must contain: the field, and what is wrong)
CASES = [
    ("unknown-symbol", GOOD_PERIODIC.replace('guard = "tau"', 'guard = "tau - y"'), ("guard", "'y'")),
    ("guard-is-a-list", GOOD_PERIODIC.replace('guard = "tau"', 'guard = ["tau", "tau"]'), ("guard", "list")),
    ("guard-reads-another-agent", GOOD_PERIODIC.replace('guard = "tau"', 'guard = "tau[2]"'), ("guard",)),
    ("state-without-flow", GOOD_PERIODIC.replace('flow = "-1"\n', ""), ("states.tau.flow", "missing")),
    ("reset-of-undeclared-state", GOOD_PERIODIC.replace('tau = "h"\n', 'tau = "h"\nsigma = "0"\n'),
     ("reset.sigma", "not a declared state")),
    ("default-nan", GOOD_PERIODIC.replace("default = 0.02", "default = nan"), ("parameters.h.default", "finite")),
    ("default-inf", GOOD_PERIODIC.replace("default = 0.02", "default = inf"), ("parameters.h.default", "finite")),
    ("default-1e999", GOOD_PERIODIC.replace("default = 0.02", "default = 1e999"), ("parameters.h.default", "finite")),
    ("literal-1e999", GOOD_PERIODIC.replace('flow = "-1"', 'flow = "-1e999"'), ("states.tau.flow",)),
    ("rule-not-a-comparison", GOOD_PERIODIC.replace('rules = ["h > 0"]', 'rules = ["h + 1"]'),
     ("parameters.h.rules[1]", "comparison")),
    ("two-states", GOOD_PERIODIC + '[states.chi]\nunit = "s"\ninitial = "0"\nflow = "0"\n', ("states", "at most one")),
    ("parameter-lambda2", GOOD_PERIODIC + '[parameters.lambda2]\nunit = "1/s"\ndefault = 1.0\n',
     ("parameters.lambda2", "global information")),
    ("parameter-n", GOOD_PERIODIC + '[parameters.n]\nunit = "-"\ndefault = 8\n', ("parameters.n", "global information")),
    ("reset-reads-q", GOOD_PERIODIC.replace('tau = "h"', 'tau = "h + q"'), ("reset.tau", "q")),
    ("default-breaks-rule", GOOD_PERIODIC.replace("default = 0.02", "default = -1.0"), ("parameters.h.default", "h > 0")),
    ("not-toml", "id = \n", ("mech.toml", "TOML")),
    ("missing-file", None, ("mech.toml", "not found")),
]


def _scenario(tmp_path: Path, text: str | None) -> Path:
    data = small(3, 0.05, [0.0, 1.0, 2.0])
    data["mechanism"] = {"file": "mech.toml"}
    scenario = tmp_path / "scenario.toml"
    scenario.write_text(dumps(data), encoding="utf-8")
    if text is not None:
        (tmp_path / "mech.toml").write_text(text, encoding="utf-8")
    return scenario


def test_the_good_file_runs(tmp_path, capsys):
    """The file the cases spoil runs (so each case fails for its own defect), and writes its folder."""
    scenario, out = _scenario(tmp_path, GOOD_PERIODIC), tmp_path / "out"
    assert main(["simulate", str(scenario), "--out", str(out), "--quiet"]) == 0, capsys.readouterr().err
    assert (out / "events.csv").is_file()


@pytest.mark.parametrize("case, text, needles", CASES, ids=[c[0] for c in CASES])
def test_bad_mechanism_file_is_one_line_exit_2_nothing_written(tmp_path, capsys, case, text, needles):
    scenario, out = _scenario(tmp_path, text), tmp_path / "out"
    code = main(["simulate", str(scenario), "--out", str(out), "--quiet"])
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert code == 2, err
    assert len(lines) == 1 and lines[0].startswith("etdac: error: "), err
    assert "mechanism.file (mech.toml)" in lines[0]          # the file the user wrote, then its field
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(["scenario.toml"] + ["mech.toml"] * (text is not None))


def test_bad_mechanism_file_exit_code_of_the_process(tmp_path):
    """The same through a real process: its exit status is 2 and stderr is the one line."""
    scenario, out = _scenario(tmp_path, CASES[0][1]), tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "etdac.cli", "simulate", str(scenario), "--out", str(out), "--quiet"],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1 and "guard" in proc.stderr
    assert not out.exists()


def test_async_backend_refuses_other_mechanisms(tmp_path, capsys):
    """The asynchronous kernel runs only the paper's law: asked for another mechanism, one line naming --backend."""
    out = tmp_path / "out"
    code = main(["simulate", "--set", 'mechanism.name="periodic"', "--backend", "async", "--t-final", "0.05",
                 "--out", str(out), "--quiet"])
    lines = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and "--backend" in lines[0] and "periodic" in lines[0], lines
    assert not out.exists()


def test_set_mechanism_file_is_relative_to_the_scenario_file(tmp_path, capsys, monkeypatch):
    """``SCENARIO --set mechanism.file=PATH``: PATH is read next to the scenario, as the file's own ``file =`` is."""
    folder = tmp_path / "scenarios"
    folder.mkdir()
    scenario = _scenario(folder, GOOD_PERIODIC)
    scenario.write_text(scenario.read_text(encoding="utf-8").replace('file = "mech.toml"', 'name = "threshold"'),
                        encoding="utf-8")
    monkeypatch.chdir(tmp_path)                     # mech.toml is not in the working directory
    out = tmp_path / "out"
    code = main(["simulate", str(scenario), "--set", 'mechanism.file="mech.toml"', "--out", str(out), "--quiet"])
    assert code == 0, capsys.readouterr().err
    import json
    assert json.loads((out / "summary.json").read_text())["scenario"]["mechanism"]["definition"]["id"] == "my-periodic"
