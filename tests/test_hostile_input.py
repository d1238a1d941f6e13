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
from cli_checks import one_line


_one_line = one_line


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
    from etdac.model import readfile
    monkeypatch.setattr(readfile, "MAX_SCENARIO_BYTES", 4096)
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


# --------------------------------------------------------------------------
# item 9: bad input that was reported as an internal error, and validation gaps
# --------------------------------------------------------------------------
def _paper_toml() -> str:
    from importlib import resources
    return resources.files("etdac").joinpath("data", "paper.toml").read_text(encoding="utf-8")


def _without_bounds(text: str) -> str:
    i = text.index("\n[bounds]")
    return text[:i] + text[text.index("\n[", i + 3):]


def _simulate_file(tmp_path, capsys, text: str, *extra) -> str:
    from etdac.cli import main
    (tmp_path / "s.toml").write_text(text)
    assert main(["simulate", str(tmp_path / "s.toml"), "--out", str(tmp_path / "o"), "--quiet", *extra]) == 2
    assert not (tmp_path / "o").exists()
    return _one_line(capsys.readouterr().err)


@pytest.mark.parametrize("formula", ["1*sin(0.1*t) + 0*" + "9" * 400, "9" * 400 + "*0 + sin(t)", "-" + "9" * 13])
def test_a_huge_integer_literal_is_bad_input(tmp_path, capsys, formula):
    # before: internal error: OverflowError: int too large to convert to float
    line = _simulate_file(tmp_path, capsys, _paper_toml().replace('"1*sin(0.1*t)"', f'"{formula}"'))
    assert "references.r[1]" in line and "exceeds 1e+12" in line


@pytest.mark.parametrize("argv, option", [(["--rtol", "10"], "--rtol"), (["--max-steps", "9999999999999"], "--max-steps"),
                                          (["--record", "events", "--sample-dt", "1e13"], "--sample-dt"),
                                          (["--sample-dt", "1e13"], "--sample-dt")])
def test_settings_out_of_range_on_the_command_line_are_bad_input(tmp_path, capsys, argv, option):
    # before: internal error: ValueError: solver setting rtol must be a number in (0, 1], got 10.0
    from etdac.cli import main
    assert main(["simulate", "--t-final", "0.01", "--out", str(tmp_path / "o"), "--quiet", *argv]) == 2
    line = _one_line(capsys.readouterr().err)
    assert line.startswith(f"etdac: error: {option}: must be")
    assert not (tmp_path / "o").exists()


def test_a_phase_within_round_off_of_the_previous_one_is_refused(tmp_path, capsys):
    # before: accepted; the run stopped at t = 1e-15 s with "step size underflow" after 0 steps
    line = _simulate_file(tmp_path, capsys, _paper_toml().replace("from = 6.0", "from = 1e-15"))
    assert "topology[2].from" in line and "shorter than" in line


def test_a_short_phase_above_the_minimum_runs_to_t_final(tmp_path):
    """The stated minimum is enough: a phase of a few times it is integrated through (the guard of the rule)."""
    from etdac.model.scenario import scenario_from_dict
    from etdac.model.schema import MIN_PHASE
    from etdac.run import run_scenario
    import tomllib
    data = tomllib.loads(_paper_toml().replace("from = 6.0", "from = 0.01"))
    data["t_final"] = 0.02
    data["topology"].insert(1, dict(data["topology"][1], **{"from": 0.01 - 4 * MIN_PHASE}))
    data["topology"][1]["edges"] = data["topology"][0]["edges"]
    sol = run_scenario(scenario_from_dict(data)).solution
    assert sol.termination.success and sol.t_end == 0.02


# singular points between the 0.01 s samples of the grid check (each passed it before)
@pytest.mark.parametrize("formula, near", [("1/(t-1.2345678)", 1.2345678), ("tan(t/4)", 2 * 3.141592653589793),
                                           ("sqrt(abs(t-3.0001234))", 3.0001234),
                                           ("where(t < 6, 1/(t-3.0001234), 1)", 3.0001234),
                                           ("log(abs(t-2.7182818))", 2.7182818)])
def test_a_singularity_between_the_samples_is_found(tmp_path, capsys, formula, near):
    # before: the grid missed the pole (or the singular derivative) and the run ended in step size underflow
    line = _simulate_file(tmp_path, capsys, _without_bounds(_paper_toml()).replace('"1*sin(0.1*t)"', f'"{formula}"'))
    assert "references.r[1]" in line and "unbounded near t = " in line
    t = float(line.split("unbounded near t = ")[1].split(" s")[0])
    assert t == pytest.approx(near, abs=1e-9)


@pytest.mark.parametrize("formula", ["1/(2+sin(t))", "where(t < 6, 1/(t-7), 1)", "where(t > 1e-6, sin(t)/t, 1)",
                                     "atan2(sin(t), cos(t)+2)", "1/(sin(t)**2+cos(t)**2)", "sqrt(t+1)", "abs(t-3)",
                                     "min(t, 3)*tanh(t-2)"])
def test_bounded_references_are_proven_bounded(formula):
    """No false alarm on bounded formulas, including ones whose plain interval extension over a wide cell is not."""
    from etdac.model.expressions import parse_expression
    from etdac.model.intervals import first_unbounded
    assert first_unbounded([parse_expression(formula)], 20.0) is None


def test_the_interval_enclosure_contains_the_sampled_values():
    """Enclosure property (what makes the check a proof): every sample of r and dr/dt lies in its cell's interval."""
    import numpy as np

    from etdac.model import intervals
    from etdac.model.expressions import parse_expression
    for formula in ("3*sin(0.7*t) + cos(t)**2", "exp(-t)*sinh(t/3)", "1/(2+sin(t))", "atan2(sin(t), cos(t)+2)",
                    "max(sin(t), t/10) - abs(t-4)**3", "where(t < 6, t**2, 36*cos(t-6))"):
        e = parse_expression(formula)
        edges = np.linspace(0.0, 10.0, 65)
        jet = intervals._eval(e.tree, intervals._Jet((edges[None, :-1], edges[None, 1:]), (np.ones(1), np.ones(1))),
                              iter(np.array(e.constants, dtype=float).reshape(-1, 1, 1)))
        t = np.linspace(edges[:-1], edges[1:], 50)  # 50 points in every cell
        h = 1e-6
        r, dr = e(t), (e(t + h) - e(t - h)) / (2 * h)
        for (lo, hi), vals, tol in ((jet.v, r, 1e-12), (jet.d, dr, 1e-5)):
            lo, hi = np.broadcast_to(lo, (1, 64))[0], np.broadcast_to(hi, (1, 64))[0]
            assert np.all(vals >= lo - tol) and np.all(vals <= hi + tol), formula


# --------------------------------------------------------------------------
# item 9: the machine's state (full disk, read-only folder) is one line naming the file, exit 2
# --------------------------------------------------------------------------
def _mount(args: list[str]) -> bool:
    import subprocess
    return subprocess.run(["mount", *args], capture_output=True).returncode == 0


def _umount(path: Path) -> None:
    import subprocess
    subprocess.run(["umount", str(path)], check=True)


def test_a_full_disk_names_the_file_and_exits_2(tmp_path, capsys):
    # before: internal error: OSError: [Errno 28] No space left on device (no file named)
    from etdac.cli import main
    disk = tmp_path / "disk"
    disk.mkdir()
    if not _mount(["-t", "tmpfs", "-o", "size=64k", "tmpfs", str(disk)]):
        pytest.skip("cannot mount a tmpfs here (needs CAP_SYS_ADMIN)")
    try:
        assert main(["simulate", "--t-final", "0.2", "--out", str(disk / "run"), "--quiet"]) == 2
        line = _one_line(capsys.readouterr().err)
        assert "No space left on device" in line and str(disk / "run") in line and ".npz" in line
        assert not [p for p in (disk / "run").rglob("*") if p.name.endswith(".tmp")]
    finally:
        _umount(disk)


def test_a_write_error_without_a_file_name_gets_the_name(tmp_path, capsys, monkeypatch):
    """The same without a mount: write() reports ENOSPC with no file name, as the kernel does."""
    import errno

    from etdac import run
    from etdac.cli import main

    def full(path, data):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
    monkeypatch.setattr(run, "_atomic_write", full)
    assert main(["simulate", "--t-final", "0.05", "--out", str(tmp_path / "run"), "--quiet"]) == 2
    line = _one_line(capsys.readouterr().err)
    assert f"'{tmp_path / 'run' / 'trajectory.npz'}': No space left on device" in line


def test_report_into_a_read_only_folder_is_bad_input(tmp_path, capsys):
    # before: internal error: OSError: [Errno 30] Read-only file system
    from etdac.cli import main
    folder = tmp_path / "run"
    assert main(["simulate", "--t-final", "0.05", "--out", str(folder), "--quiet"]) == 0
    capsys.readouterr()
    if not (_mount(["--bind", str(folder), str(folder)])):
        pytest.skip("cannot bind-mount here (needs CAP_SYS_ADMIN)")
    try:
        if not _mount(["-o", "remount,bind,ro", str(folder)]):
            pytest.skip("cannot remount read-only here")
        assert main(["report", str(folder), "--tex-only"]) == 2
        line = _one_line(capsys.readouterr().err)
        assert "Read-only file system" in line and str(folder) in line
    finally:
        _umount(folder)


# --------------------------------------------------------------------------
# item 9: tampered files written by etdac
# --------------------------------------------------------------------------
def test_a_verification_location_with_a_one_number_edge_is_not_a_crash(tmp_path, capsys):
    # before: internal error: IndexError: tuple index out of range (report read where.edge[1])
    import json

    from etdac.cli import main
    from etdac.model.runfolder import add_derived
    folder = tmp_path / "run"
    assert main(["simulate", "--t-final", "0.05", "--out", str(folder), "--quiet", "--verify"]) in (0, 3)
    capsys.readouterr()
    v = json.loads((folder / "verification.json").read_text())
    for check in v["checks"]:
        if isinstance(check.get("where"), dict):
            check["where"]["edge"] = [5]
    (folder / "verification.json").write_text(json.dumps(v))
    add_derived(folder, [folder / "verification.json"])  # vouched for, as an attacker can
    assert main(["report", str(folder), "--tex-only", "--out", str(tmp_path / "r.pdf")]) == 0
    # the report says the verification is unusable instead of trusting or crashing on it
    assert "not a valid verification report" in (tmp_path / "r.tex").read_text()
    assert "location edge must be a pair" in (tmp_path / "r.tex").read_text()


def _sweep_folder(tmp_path) -> Path:
    import math

    from etdac.sweep.spec import sweep_from_dict
    from etdac.sweep.store import ResultStore
    sw = sweep_from_dict({"name": "tiny", "base": "paper", "t_final": 0.05, "seeds": 1,
                          "axes": {"fbar": [10.0, 20.0]}, "run": {"sample_dt": 0.005}})
    store = ResultStore(tmp_path / "sweep")
    store.prepare(sw, "")
    for r in sw.runs:
        store.add({"key": r.key, "point": r.point, "seed": r.seed, "status": "ok", "termination": "T_FINAL",
                   "message": "", "total_i": [1, 2], "min_i": [0.1, math.nan], "broadcasts_per_agent_s": 3.0}, every=1)
    return tmp_path / "sweep"


@pytest.mark.parametrize("edit, field", [
    (lambda m: m["runs"][0].update(key=5), "runs[1]"),
    (lambda m: m["axes"][0].update(sampled=True, lo="a", hi=1.0), "axes[1]"),
    (lambda m: m.update(seeds="abc"), "seeds"),
    (lambda m: m.update(notes=[1, 2]), "notes"),
    (lambda m: m["axes"].append("fbar"), "axes[2]"),
])
def test_a_tampered_sweep_json_is_bad_input(tmp_path, capsys, edit, field):
    # before: internal error: ArrowTypeError (a key that is no string) or ValueError (lo = "a")
    import json

    from etdac.cli import main
    folder = _sweep_folder(tmp_path)
    meta = json.loads((folder / "sweep.json").read_text())
    edit(meta)
    (folder / "sweep.json").write_text(json.dumps(meta))
    assert main(["sweep", "report", str(folder)]) == 2
    line = _one_line(capsys.readouterr().err)
    assert f"sweep.json: {field}" in line


def test_a_sweep_json_that_is_a_device_is_refused(tmp_path, capsys, deadline):
    from etdac.cli import main
    folder = _sweep_folder(tmp_path)
    (folder / "sweep.json").unlink()
    (folder / "sweep.json").symlink_to("/dev/zero")
    with deadline(20):
        assert main(["sweep", "report", str(folder)]) == 2
    assert "regular file" in _one_line(capsys.readouterr().err)


def test_generate_bounds_the_edges_before_building_them(tmp_path, capsys, deadline):
    # before: MemoryError after 3 GB (2e8 edges of a 20 000-agent graph of degree 19 998)
    from etdac.cli import main
    from etdac.model.generate import MAX_EDGES
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    for graph in ("ring-lattice", "random-geometric"):
        with deadline(20):
            assert main(["scenario", "generate", "--agents", "20000", "--degree", "19998", "--graph", graph,
                         "--out", str(tmp_path / "g.toml")]) == 2
        line = _one_line(capsys.readouterr().err)
        assert "--degree" in line and f"the {MAX_EDGES} generated at most" in line
    assert resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before < 100_000  # kB
    assert not (tmp_path / "g.toml").exists()
