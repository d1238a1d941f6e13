"""Hostile or absurd input that used to hang, exhaust memory or end as an internal error (issue 19).

Each test reproduces one report of issue 19 (items 6 and 9) and checks the
outcome the brief promises: one line on stderr naming the field, exit code 2,
nothing written -- or a run that works.  Sweep files: item 6; the rest: item 9.
"""

from __future__ import annotations

import os
import resource
from pathlib import Path

import pytest


def _one_line(stderr: str) -> str:
    lines = [ln for ln in stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, stderr
    assert "Traceback" not in stderr and "internal error" not in stderr
    return lines[0]


def _sweep_toml(base: str | None = None, axes: str = "fbar = [5.0, 10.0]") -> str:
    head = 'name = "hostile"\nseeds = 1\nt_final = 0.5\n' + (f'base = "{base}"\n' if base else "")
    return head + "[axes]\n" + axes + "\n"


# --------------------------------------------------------------------------
# item 6: sweep files get the scenario reader's guards
# --------------------------------------------------------------------------
@pytest.mark.parametrize("kind", ["fifo", "/dev/zero", "symlink to /dev/zero"])
@pytest.mark.parametrize("where", ["sweep file", "base"])
def test_sweep_file_and_its_base_must_be_regular_files(tmp_path, capsys, deadline, kind, where):
    # before: /dev/zero grew to 23 GB until the kernel killed it; a FIFO hung
    from etdac.cli import main
    if kind == "fifo":
        target = tmp_path / "fifo"
        os.mkfifo(target)
    elif kind == "/dev/zero":
        target = Path("/dev/zero")
    else:
        target = tmp_path / "link.toml"
        target.symlink_to("/dev/zero")
    if where == "sweep file":
        path = target
    else:
        path = tmp_path / "sweep.toml"
        path.write_text(_sweep_toml(base=str(target)))
    with deadline(20):
        assert main(["sweep", str(path), "--out", str(tmp_path / "o"), "--quiet"]) == 2
    line = _one_line(capsys.readouterr().err)
    assert "regular file" in line and (where == "sweep file" or "base" in line)
    assert not (tmp_path / "o").exists()


def test_a_sweep_file_over_the_size_limit_is_refused_before_it_is_read_whole(tmp_path, capsys, monkeypatch):
    from etdac.cli import main
    from etdac.model import scenario
    monkeypatch.setattr(scenario, "MAX_SCENARIO_BYTES", 4096)
    path = tmp_path / "big.toml"
    path.write_text(_sweep_toml() + "notes = [\"" + "x" * 5000 + "\"]\n")
    assert main(["sweep", str(path), "--out", str(tmp_path / "o"), "--quiet"]) == 2
    assert "larger than" in _one_line(capsys.readouterr().err)


def test_the_run_count_is_checked_before_the_grid_is_built(tmp_path, capsys, deadline):
    # before: 8 axes x 20 values (1 KB of TOML) built list(itertools.product(...)): MemoryError after 20 s
    from etdac.cli import main
    from etdac.sweep.spec import MAX_RUNS
    names = ["gamma", "mu1", "mu2", "sigma", "nu", "fbar", "delta", "beta"]
    axes = "\n".join(f"{n} = [{', '.join(str(1.0 + 0.01 * k) for k in range(20))}]" for n in names)
    path = tmp_path / "sweep.toml"
    path.write_text(_sweep_toml(axes=axes))
    assert len(path.read_bytes()) < 2000
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    with deadline(20):
        assert main(["sweep", str(path), "--out", str(tmp_path / "o"), "--quiet"]) == 2
    grown_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before
    line = _one_line(capsys.readouterr().err)
    assert f"{20 ** 8} runs exceed the limit of {MAX_RUNS}" in line
    assert grown_kb < 100_000  # kilobytes: nothing of the 2.6e10-point grid was built


def test_the_early_count_is_the_number_of_runs_built(tmp_path):
    """The early count is the count of the runs that are then built (grid x design x seeds)."""
    from etdac.sweep.spec import load_sweep
    path = tmp_path / "sweep.toml"
    path.write_text('name = "ok"\nseeds = 2\nt_final = 0.5\n[axes]\nfbar = [5.0, 10.0]\n'
                    'gamma = {range = [0.5, 2.0]}\n[design]\nsamples = 3\n')
    sweep = load_sweep(path)
    assert len(sweep.runs) == 2 * 3 * 2
