"""Run folders with planted links, aliases and special files (issue 19, items 1, 2 and 4).

Each test plants the attack in ``tmp_path`` with marker files standing in
for the victim, runs the command and checks: one line, exit code 2 (or the
command works), no traceback, and the marker untouched.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

import pytest
from cli_checks import one_line

T_RUN = 0.05


_one_line = one_line


@pytest.fixture(scope="module")
def short_run():
    from etdac.model.scenario import paper_scenario
    from etdac.run import run_scenario
    return run_scenario(paper_scenario().with_t_final(T_RUN))


def _edit_manifest(folder: Path, edit) -> None:
    """Rewrite ``folder/manifest.json`` through ``edit(dict)`` (a forger can write the manifest too)."""
    m = json.loads((folder / "manifest.json").read_text())
    edit(m)
    (folder / "manifest.json").write_text(json.dumps(m))


def _simulate(out: Path, *extra: str) -> int:
    from etdac.cli import main
    return main(["simulate", "--out", str(out), "--t-final", str(T_RUN), "--quiet", *extra])


# --------------------------------------------------------------------------
# item 1: a derived entry through `up -> ../..` deleted a file outside the folder
# --------------------------------------------------------------------------
@pytest.mark.parametrize("table", ["derived", "files"])
@pytest.mark.parametrize("relative", [True, False])
def test_simulate_deletes_nothing_through_a_linked_folder(short_run, tmp_path, capsys, table, relative):
    # before: simulate --out deleted ../../thesis.tex, exit 0
    from etdac.cli import main
    from etdac.run import write_outputs
    home = tmp_path / "home"
    run = home / "a" / "run"
    write_outputs(short_run, run, 1.0)
    victim = home / "thesis.tex"
    victim.write_text("the user's thesis")
    os.symlink("../.." if relative else str(home), run / "up")
    digest = hashlib.sha256(victim.read_bytes()).hexdigest()
    _edit_manifest(run, lambda m: m[table].update({"up/thesis.tex": digest}))
    if table == "files":   # the manifest vouches for a file behind a link: verify refuses it
        assert main(["verify", str(run)]) == 2
        line = _one_line(capsys.readouterr().err)
        assert "up/thesis.tex" in line and "link" in line
    assert _simulate(run, "--force") == 0
    assert victim.read_text() == "the user's thesis"
    assert (run / "up").is_symlink()   # the planted link itself is not ours either: left alone
    capsys.readouterr()
    assert main(["verify", str(run), "--require", "thm1.invariants"]) == 0   # the new run is whole


def test_begin_run_removes_derived_files_inside_the_folder_only(short_run, tmp_path):
    # the same mechanism still removes what etdac derived (a real sub-folder is not a link)
    from etdac.model.runfolder import add_derived, begin_run
    from etdac.run import write_outputs
    run = tmp_path / "run"
    write_outputs(short_run, run, 1.0)
    (run / "sub").mkdir()
    (run / "sub" / "figure.pdf").write_bytes(b"%PDF derived")
    add_derived(run, [run / "sub" / "figure.pdf"])
    begin_run(run)
    assert not (run / "sub").exists()


# --------------------------------------------------------------------------
# item 2: paper --out DIR followed DIR/long_horizon -> ../victim
# --------------------------------------------------------------------------
def _paper(out: Path, *extra: str) -> int:
    from etdac.cli import main
    return main(["paper", "--out", str(out), "--t-final", str(T_RUN), "--tex-only", "--quiet", *extra])


def test_paper_writes_nothing_through_a_planted_long_horizon_link(tmp_path, capsys, deadline):
    # before: paper overwrote victim/summary.json, events.csv, verification.json and created files there
    victim = tmp_path / "victim"
    victim.mkdir()
    mine = {n: f"mine: {n}" for n in ("summary.json", "events.csv", "verification.json", "windows.npz")}
    for n, text in mine.items():
        (victim / n).write_text(text)
    out = tmp_path / "paper"
    out.mkdir()
    os.symlink("../victim", out / "long_horizon")
    with deadline(30):   # refused before anything is simulated
        assert _paper(out, "--long-horizon", "1") == 2
    line = _one_line(capsys.readouterr().err)
    assert "long_horizon" in line and "symbolic link" in line
    assert {p.name: p.read_text() for p in victim.iterdir()} == mine
    assert sorted(p.name for p in out.iterdir()) == ["long_horizon"]


def test_paper_keeps_a_users_files_in_long_horizon(tmp_path, capsys):
    # before: paper unlinked long_horizon/verification.json and windows.npz without a hash check
    out = tmp_path / "paper"
    (out / "long_horizon").mkdir(parents=True)
    for n in ("verification.json", "windows.npz"):
        (out / "long_horizon" / n).write_text(f"mine: {n}")
    assert _paper(out, "--long-horizon", "0") == 0
    for n in ("verification.json", "windows.npz"):
        assert (out / "long_horizon" / n).read_text() == f"mine: {n}"
    assert r"\section{Long horizon}" not in (out / "report.tex").read_text()   # and it is not reported


# --------------------------------------------------------------------------
# item 4: manifest entries through /proc, special files, aliases
# --------------------------------------------------------------------------
def _plant_proc(run: Path) -> str:
    os.symlink("/proc/self", run / "p")
    _edit_manifest(run, lambda m: m["files"].update({"p/pagemap": "0" * 64}))
    return "p/pagemap"


def _plant_manifest_link(run: Path) -> str:
    os.replace(run / "manifest.json", run / "real-manifest.json")
    os.symlink("/proc/self/pagemap", run / "manifest.json")
    return "manifest.json"


def _plant_fifo(run: Path) -> str:
    (run / "events.csv").unlink()
    os.mkfifo(run / "events.csv")
    return "events.csv"


def _plant_aliases(run: Path) -> str:
    digest = hashlib.sha256((run / "summary.json").read_bytes()).hexdigest()
    # 4 096 distinct spellings (12 tokens, each "./" or "/": a prefix-free code), each ~30 characters
    aliases = {"." + "".join("./" if k >> b & 1 else "/" for b in range(12)) + "summary.json" for k in range(4096)}
    assert len(aliases) == 4096
    _edit_manifest(run, lambda m: m["files"].update(dict.fromkeys(aliases, digest)))
    return "summary.json"


@pytest.mark.parametrize("plant", [_plant_proc, _plant_manifest_link, _plant_fifo, _plant_aliases])
def test_hashing_never_hangs_on_links_special_files_or_aliases(short_run, tmp_path, capsys, deadline, plant):
    # before: verify hashed /proc/self/pagemap forever; a FIFO blocked the open; 4 096 aliases of
    # solution.npz took verify from 2 s to 39 s; report and simulate --out took the same path
    from etdac.cli import main
    from etdac.run import write_outputs
    run = tmp_path / "run"
    write_outputs(short_run, run, 1.0)
    name = plant(run)
    with deadline(60):
        assert main(["verify", str(run)]) == 2
        assert name in _one_line(capsys.readouterr().err)
        assert main(["report", str(run), "--tex-only"]) == 2
        assert name in _one_line(capsys.readouterr().err)
        assert _simulate(run, "--force") == 0   # a new run replaces the broken one (--force: it might be a run)
    capsys.readouterr()
    assert main(["verify", str(run), "--require", "thm1.invariants"]) == 0


def test_manifest_names_are_plain_and_unique():
    from etdac.model.safefs import canonical
    for good in ("summary.json", "long_horizon/verification.json", "report-figures/.etdac-report.json"):
        assert canonical(good) == good
    for bad in ("", ".", "./summary.json", ".//summary.json", "a//b", "a/./b", "../x", "a/..", "/etc/passwd",
                "a\\b", "x\0y", "a/" * 70 + "b", 3, None):
        assert canonical(bad) is None, bad
