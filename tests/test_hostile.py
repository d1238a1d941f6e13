"""Hostile inputs and tampered files (issue 12; signals and event storms: test_faults.py).

Each test reproduces one attack or accident that used to crash, run foreign
code or lose results, and checks what happens now.  Code-execution tests plant
payloads that only ``touch`` a marker file, and assert the marker is absent.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from etdac.integrators import cache, native
from etdac.integrators.settings import SolverSettings

T_RUN = 0.05


def _cli(args: list[str], cwd: Path | None = None, env: dict | None = None, timeout: float = 300):
    return subprocess.run([sys.executable, "-m", "etdac.cli", *args], capture_output=True, text=True,
                          timeout=timeout, cwd=cwd, env=env)


def _one_line(stderr: str) -> str:
    lines = [ln for ln in stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, stderr
    assert "Traceback" not in stderr
    return lines[0]


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("hostile") / "run"
    proc = _cli(["simulate", "--out", str(out), "--t-final", str(T_RUN), "--quiet"])
    assert proc.returncode == 0, proc.stderr
    return out


def _tampered(run_dir: Path, tmp_path: Path, edit) -> Path:
    """A copy of ``run_dir`` whose summary.json went through ``edit(dict)``, with a matching manifest.

    (The manifest guards against accidents, not an attacker, who can rewrite it too.)
    """
    from etdac.model.runfolder import finish_run
    dst = tmp_path / "tampered"
    dst.mkdir()
    for f in run_dir.iterdir():
        (dst / f.name).write_bytes(f.read_bytes())
    summ = json.loads((dst / "summary.json").read_text())
    edit(summ)
    (dst / "summary.json").write_text(json.dumps(summ))
    finish_run(dst)
    return dst


# --------------------------------------------------------------------------
# 1. numbers read back from disk are range-checked before they reach C
# --------------------------------------------------------------------------
@pytest.mark.parametrize("key, value", [("storm_events", 2**61), ("storm_events", 10**12), ("n_samples", 10**6),
                                        ("max_steps", 2**70), ("rtol", 1e308), ("storm_events", True),
                                        ("sample_dt", 1e-320), ("max_step", "1"), ("progress_every", 0)])
def test_solver_settings_reject_out_of_range_values(key, value):
    d = SolverSettings().as_dict()
    _set_setting(d, key, value)
    with pytest.raises(ValueError, match=key):
        SolverSettings.from_dict(d)


def _set_setting(solver: dict, key: str, value) -> None:
    """Set ``key`` in the group table of the nested settings form that holds it."""
    group = next(g for g in solver.values() if isinstance(g, dict) and key in g)
    group[key] = value


@pytest.mark.parametrize("edit, words", [
    (lambda d: d.update(schema=1), "schema 1"), (lambda d: d.pop("schema"), "flat form"),
    (lambda d: d.update(steps=[1e-12]), "steps must be a table"),
    (lambda d: d["events"].update(rtol=1e-9), "unknown solver settings in events: rtol"),
    (lambda d: d.update(rtol=1e-9), "unknown solver settings: rtol"),
    (lambda d: d["recording"].update(record="all"), "record must be one of dense, events"),
    (lambda d: d.update(backend=3), "backend must be one of")])
def test_solver_settings_refuse_other_forms(edit, words):
    d = SolverSettings().as_dict()
    edit(d)
    with pytest.raises(ValueError, match=words):
        SolverSettings.from_dict(d)


def _old_format(folder: Path) -> None:
    m = json.loads((folder / "manifest.json").read_text())
    assert m["format"] == "etdac-run/2"
    (folder / "manifest.json").write_text(json.dumps({**m, "format": "etdac-run/1"}))


@pytest.mark.parametrize("old_folder, words", [(True, "run folder format etdac-run/1; this version reads etdac-run/2"),
                                               (False, "flat form of an older etdac")])
def test_runs_of_older_versions_are_refused_in_one_line(run_dir, tmp_path, capsys, old_folder, words):
    """A format-1 folder (flat settings) by its version; flat settings in a format-2 folder by their form."""
    from etdac.cli import main
    flat = {k: v for g in SolverSettings().as_dict().values() if isinstance(g, dict) for k, v in g.items()}
    folder = _tampered(run_dir, tmp_path, lambda s: s.__setitem__("solver", {**flat, "tableau": "DP5"}))
    if old_folder:
        _old_format(folder)
    before = sorted(p.name for p in folder.iterdir())
    for cmd in (["verify", str(folder)], ["report", str(folder), "--tex-only"], ["plot", str(folder), "x"]):
        assert main(cmd) == 2, cmd
        line = _one_line(capsys.readouterr().err)
        assert words in line and "simulate again" in line, line
    assert sorted(p.name for p in folder.iterdir()) == before


def test_verify_of_a_tampered_summary_is_bad_input_not_a_crash(run_dir, tmp_path):
    # before: free(): invalid next size (rc 134); in a subprocess, since that kills the process
    folder = _tampered(run_dir, tmp_path, lambda s: _set_setting(s["solver"], "storm_events", 2**61))
    proc = _cli(["verify", str(folder)], timeout=120)
    assert proc.returncode == 2, proc.stderr
    assert "storm_events" in _one_line(proc.stderr)


@pytest.mark.parametrize("key, value", [("storm_events", 10**12), ("n_samples", 10**6), ("max_steps", -1)])
def test_verify_of_tampered_settings_gives_2(run_dir, tmp_path, capsys, key, value):
    # before: a segfault (rc 139) for 10**12, a hang for n_samples = 10**6
    from etdac.cli import main
    folder = _tampered(run_dir, tmp_path, lambda s: _set_setting(s["solver"], key, value))
    assert main(["verify", str(folder)]) == 2
    assert key in _one_line(capsys.readouterr().err)


def test_compiled_loop_refuses_settings_that_bypass_validation(paper_scenario_short):
    """Defence in depth: C checks the size it allocates from even if Python's check is bypassed."""
    if native.compiler() is None:
        pytest.skip("no C compiler")
    code = textwrap.dedent("""
        import numpy as np
        from etdac.integrators.compiled import compile_system
        from etdac.integrators.hybrid import time_events
        from etdac.integrators.native import native_model
        from etdac.integrators.settings import SolverSettings
        from etdac.model.closed_loop import build_closed_loop
        from etdac.model.scenario import paper_scenario
        cl = build_closed_loop(paper_scenario().with_t_final(0.01))
        s = SolverSettings()
        object.__setattr__(s.events, "storm_events", 2**61)
        try:
            native_model(compile_system(cl.system, s.tableau, s.events.n_samples)).run(cl.system, s, np.array(time_events(cl.system)))
        except (MemoryError, ValueError) as err:
            print("refused:", err)
    """)
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert "refused" in proc.stdout


# --------------------------------------------------------------------------
# 2. the compile cache runs only libraries this user built
# --------------------------------------------------------------------------
PROBE = "long long etdac_probe(void) { return 42; }\n"
PAYLOAD = textwrap.dedent("""
    #include <stdlib.h>
    __attribute__((constructor)) static void planted(void) { system("touch '{marker}'"); }
    long long etdac_probe(void) { return 666; }
""")


def _cache(monkeypatch, folder: Path) -> Path:
    monkeypatch.setenv("ETDAC_CACHE", str(folder))
    monkeypatch.setattr(cache, "_FALLBACK", [])
    return folder


def _probe_path(folder: Path) -> Path:
    """Where build_library keeps PROBE in ``folder`` (a predictable name: it comes from public source)."""
    saved = os.environ.get("ETDAC_CACHE")
    os.environ["ETDAC_CACHE"] = str(folder.parent / "naming")
    try:
        so = native.build_library(PROBE, "probe", ["-O0"])
    finally:
        if saved is None:
            del os.environ["ETDAC_CACHE"]
        else:
            os.environ["ETDAC_CACHE"] = saved
    return folder / so.name


def _plant(so: Path, marker: Path) -> None:
    src = so.with_suffix(".planted.c")
    src.write_text(PAYLOAD.replace("{marker}", str(marker)))
    subprocess.run([native.compiler(), "-shared", "-fPIC", str(src), "-o", str(so)], check=True)
    src.unlink()


needs_cc = pytest.mark.skipif(native.compiler() is None, reason="no C compiler")


@needs_cc
def test_planted_library_in_the_cache_is_not_loaded(tmp_path, monkeypatch):
    cache = _cache(monkeypatch, tmp_path / "cache")
    cache.mkdir(mode=0o700)
    marker = tmp_path / "PWNED"
    so = _probe_path(cache)
    _plant(so, marker)  # a predictable name: the digest comes from public source
    built = native.build_library(PROBE, "probe", ["-O0"])
    assert built == so  # the planted file was where etdac looks
    lib = native.load_library(built)
    lib.etdac_probe.restype = native.ctypes.c_longlong
    assert lib.etdac_probe() == 42
    assert not marker.exists()


@needs_cc
def test_shared_cache_folder_is_not_trusted(tmp_path, monkeypatch):
    """A world-writable (e.g. pre-created by someone else) cache folder: a fresh private one is used."""
    cache = _cache(monkeypatch, tmp_path / "shared")
    cache.mkdir()
    cache.chmod(0o777)
    marker = tmp_path / "PWNED"
    so = _probe_path(cache)
    _plant(so, marker)
    (so.with_suffix(".sha256")).write_text(native._file_digest(os.open(so, os.O_RDONLY)) + "\n")
    with pytest.warns(RuntimeWarning, match="writable only by you"):
        built = native.build_library(PROBE, "probe", ["-O0"])
    assert built.parent != cache
    mode = built.parent.stat().st_mode & 0o777
    assert mode == 0o700 and built.parent.stat().st_uid == os.getuid()
    native.load_library(built)
    assert not marker.exists()


@needs_cc
def test_symlinked_cache_folder_is_not_trusted(tmp_path, monkeypatch):
    real = tmp_path / "elsewhere"
    real.mkdir(mode=0o700)
    link = _cache(monkeypatch, tmp_path / "link")
    link.symlink_to(real)
    with pytest.warns(RuntimeWarning):
        assert native.private_cache_dir() != link


@needs_cc
@pytest.mark.parametrize("damage", ["truncate", "garbage"])
def test_corrupt_cache_entry_is_rebuilt(tmp_path, monkeypatch, damage):
    # before: a truncated entry crashed every later run with SIGBUS, garbage gave "invalid ELF header" forever
    cache = _cache(monkeypatch, tmp_path / "cache")
    so = native.build_library(PROBE, "probe", ["-O0"])
    good = so.read_bytes()
    so.write_bytes(good[: len(good) // 2] if damage == "truncate" else b"\x7fELF" + b"\0" * 200)
    code = ("from etdac.integrators import native; import ctypes; "
            f"lib = native.load_library(native.build_library({PROBE!r}, 'probe', ['-O0'])); "
            "lib.etdac_probe.restype = ctypes.c_longlong; print(lib.etdac_probe())")
    env = dict(os.environ, ETDAC_CACHE=str(cache))
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, env=env)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "42"
    assert so.read_bytes() == good  # rebuilt, byte for byte (relative names, private folder)


# --------------------------------------------------------------------------
# 3. file names never become latexmk options; TeX never runs shell commands
# --------------------------------------------------------------------------
needs_tex = pytest.mark.skipif(not __import__("shutil").which("latexmk"), reason="no latexmk")


@pytest.fixture
def fast_figures(monkeypatch):
    """The report's figures replaced by one tiny PDF: these tests are about files, not plots."""
    import io

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from etdac.reports import build
    from etdac.reports.context import FigureRef
    from etdac.reports.latex import Tex
    fig = plt.figure(figsize=(1, 1))
    buf = io.BytesIO()
    fig.savefig(buf, format="pdf")
    plt.close(fig)

    def fake(inputs, folder, window):
        refs = []
        for name in ("topology", "references", "estimates", "errors", "gains", "triggering"):
            (folder / f"{name}.pdf").write_bytes(buf.getvalue())
            refs.append(FigureRef(f"{name}.pdf", Tex("x"), f"fig:{name}", 0.3))
        return refs
    monkeypatch.setattr(build, "write_figures", fake)


@needs_tex
def test_report_out_name_is_not_a_latexmk_option(run_dir, tmp_path, monkeypatch, fast_figures):
    from etdac.cli import main
    out_dir = tmp_path / "x"
    out_dir.mkdir()
    monkeypatch.chdir(tmp_path)
    assert main(["report", str(run_dir), "--out", str(out_dir / "-pdflatex=cd ..;touch P;.pdf")]) == 0
    assert not (tmp_path / "P").exists() and not (out_dir / "P").exists()
    assert (out_dir / "-pdflatex=cd ..;touch P;.pdf").read_bytes().startswith(b"%PDF")


@needs_tex
def test_tex_runs_without_shell_escape_even_when_the_environment_enables_it(tmp_path):
    from etdac.reports import DocumentTarget, Outcome, build_document
    marker = tmp_path / "marker"

    def compose(figdir):
        return ("\\documentclass{article}\\begin{document}\\immediate\\write18{touch " + str(marker)
                + "}x\\end{document}\n"), []
    # texmf.cnf's switch, as an env var: the document builder's -no-shell-escape wins
    res = build_document(DocumentTarget(tmp_path / "doc.pdf"), compose, environ=dict(os.environ, shell_escape="t"))
    assert res.outcome is Outcome.PDF and (tmp_path / "doc.pdf").read_bytes().startswith(b"%PDF")
    assert not marker.exists()


# --------------------------------------------------------------------------
# 4. a scenario name never chooses a folder outside the output root
# --------------------------------------------------------------------------
def test_folder_name_is_one_harmless_component():
    from etdac.run import folder_name
    assert folder_name("paper") == "paper"
    for hostile in ("/abs/path", "../../x", "..", ".hidden", "-rf", "a/../../b", "x\\..\\y", "é"):
        name = folder_name(hostile, "stem")
        assert "/" not in name and "\\" not in name and not name.startswith((".", "-")) and name, (hostile, name)
    assert folder_name("..", "my-file") == "my-file"


@pytest.mark.parametrize("name", ["/abs/path", "../../x"])
def test_scenario_name_cannot_escape_the_output_root(tmp_path, monkeypatch, name):
    from etdac.cli import main
    from etdac.model.scenario import paper_scenario, scenario_from_dict
    d = paper_scenario().with_t_final(T_RUN).to_dict()
    d["name"] = name
    work = tmp_path / "a" / "b"
    work.mkdir(parents=True)
    (work / "s.toml").write_text(scenario_from_dict(d).to_toml())
    monkeypatch.chdir(work)
    main(["verify", "s.toml", "--require", "thm1.invariants"])
    written = sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("verification.json"))
    assert len(written) == 1 and written[0].parts[:3] == ("a", "b", "out"), written
    assert not Path("/abs/path").exists()


# --------------------------------------------------------------------------
# 5. report replaces only what it wrote itself
# --------------------------------------------------------------------------
def _report(run: Path, out: Path) -> int:
    from etdac.cli import main
    return main(["report", str(run), "--out", str(out), "--tex-only"])


def test_report_refuses_to_overwrite_user_files(run_dir, tmp_path, capsys, fast_figures):
    # before: doc/thesis.tex was overwritten and doc/thesis-figures/ (with myfig.png) deleted
    doc = tmp_path / "doc"
    (doc / "thesis-figures").mkdir(parents=True)
    (doc / "thesis.tex").write_text("my thesis")
    (doc / "thesis-figures" / "myfig.png").write_bytes(b"mine")
    assert _report(run_dir, doc / "thesis.pdf") == 2
    assert "thesis" in _one_line(capsys.readouterr().err)
    assert (doc / "thesis.tex").read_text() == "my thesis"
    assert (doc / "thesis-figures" / "myfig.png").read_bytes() == b"mine"
    assert sorted(p.name for p in doc.iterdir()) == ["thesis-figures", "thesis.tex"]


def test_report_replaces_its_own_output_but_not_a_file_added_to_it(run_dir, tmp_path, capsys, fast_figures):
    out = tmp_path / "r.pdf"
    assert _report(run_dir, out) == 0
    first = out.with_suffix(".tex").read_text()
    assert _report(run_dir, out) == 0  # its own files: replaced
    assert out.with_suffix(".tex").read_text() == first
    (tmp_path / "r-figures" / "mine.png").write_bytes(b"mine")
    capsys.readouterr()
    assert _report(run_dir, out) == 2
    assert "mine.png" in _one_line(capsys.readouterr().err)
    assert (tmp_path / "r-figures" / "mine.png").read_bytes() == b"mine"
    (tmp_path / "r-figures" / "mine.png").unlink()
    out.with_suffix(".tex").write_text(first + "% my edit\n")  # an edited .tex is the user's now
    assert _report(run_dir, out) == 2
    assert out.with_suffix(".tex").read_text().endswith("% my edit\n")


# --------------------------------------------------------------------------
# 6. a run folder is one consistent result
# --------------------------------------------------------------------------
@pytest.fixture(scope="module")
def short_run():
    from etdac.model.scenario import paper_scenario
    from etdac.run import run_scenario
    return run_scenario(paper_scenario().with_t_final(T_RUN))


def test_new_run_removes_results_derived_from_the_old_one(short_run, tmp_path, fast_figures):
    from etdac.cli import main
    from etdac.run import write_outputs
    folder = tmp_path / "run"
    write_outputs(short_run, folder, 1.0)
    assert main(["verify", str(folder), "--require", "thm1.invariants"]) == 0
    assert _report(folder, folder / "report.pdf") == 0
    (folder / "notes.txt").write_text("mine")
    derived = ["verification.json", "report.tex", "report-figures"]
    assert all((folder / n).exists() for n in derived)
    write_outputs(short_run, folder, 1.0)  # before: the old verification was reported as this run's
    assert not any((folder / n).exists() for n in derived)
    assert (folder / "notes.txt").read_text() == "mine"


def test_verification_of_an_older_run_is_not_reported(short_run, tmp_path):
    from etdac.reports import load_run
    from etdac.run import write_outputs
    folder = tmp_path / "run"
    write_outputs(short_run, folder, 1.0)
    from etdac.cli import main
    assert main(["verify", str(folder), "--require", "thm1.invariants"]) == 0
    keep = (folder / "verification.json").read_bytes()
    assert load_run(folder).verification is not None
    write_outputs(short_run, folder, 1.0)
    (folder / "verification.json").write_bytes(keep)  # put back: same scenario, but another run
    inputs = load_run(folder)
    assert inputs.verification is None and "another run" in inputs.verification_problem


def test_interrupted_write_leaves_a_folder_that_is_refused(short_run, tmp_path, monkeypatch, capsys, fast_figures):
    # before: Ctrl-C left a new trajectory.npz beside the old summary.json and report used the mix (rc 0)
    from etdac import run as run_mod
    from etdac.model import runfolder
    folder = tmp_path / "run"
    run_mod.write_outputs(short_run, folder, 1.0)
    real = runfolder.atomic_write

    def interrupted(path, data):
        if path.name == "events.csv":
            raise KeyboardInterrupt
        real(path, data)
    monkeypatch.setattr(run_mod, "atomic_write", interrupted)
    with pytest.raises(KeyboardInterrupt):
        run_mod.write_outputs(short_run, folder, 1.0)
    monkeypatch.undo()
    assert not list(folder.glob(".*.tmp"))
    capsys.readouterr()
    assert _report(folder, folder / "report.pdf") == 2
    assert "manifest.json" in _one_line(capsys.readouterr().err)


def test_mixed_folder_is_refused(run_dir, tmp_path, capsys, fast_figures):
    from etdac.cli import main
    from etdac.model.scenario import paper_scenario
    from etdac.run import run_scenario, write_outputs
    other = tmp_path / "other"
    write_outputs(run_scenario(paper_scenario().with_t_final(0.04)), other, 1.0)
    mixed = tmp_path / "mixed"
    mixed.mkdir()
    for f in run_dir.iterdir():
        (mixed / f.name).write_bytes(f.read_bytes())
    (mixed / "trajectory.npz").write_bytes((other / "trajectory.npz").read_bytes())
    assert _report(mixed, tmp_path / "r.pdf") == 2
    assert "trajectory.npz" in _one_line(capsys.readouterr().err)
    assert main(["verify", str(mixed)]) == 2
    assert "trajectory.npz" in _one_line(capsys.readouterr().err)


# --------------------------------------------------------------------------
# 7. what can be checked is checked before integrating (signals and storms: test_faults.py)
# --------------------------------------------------------------------------
@pytest.mark.parametrize("argv", [["--sample-dt", "1e-9"], ["--out", "{file}/sub"], ["--out", "/proc/etdac-x"],
                                  ["--max-memory", "1e99"], ["--max-steps", "0"]])
def test_bad_output_options_fail_before_the_simulation(tmp_path, capsys, deadline, argv):
    # before: each failed only after the simulation had finished, losing it
    from etdac.cli import main
    (tmp_path / "file").write_text("x")
    argv = [a.replace("{file}", str(tmp_path / "file")) for a in argv]
    if "--out" not in argv:
        argv += ["--out", str(tmp_path / "run")]
    with deadline(20):  # simulating 1000 s would take minutes
        with pytest.raises(SystemExit) if argv[0].startswith("--max") else _nothing():
            assert main(["simulate", "--t-final", "1000", "--quiet", *argv]) == 2
    _one_line(capsys.readouterr().err)
    assert not (tmp_path / "run").exists()


class _nothing:
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False


# --------------------------------------------------------------------------
# 8. exit codes: bad input is 2 and one line, whatever the file holds
# --------------------------------------------------------------------------
_PAPER_TOML = (Path(__file__).parents[1] / "scenarios" / "paper-rings.toml").read_text()  # its lines are pinned below


@pytest.mark.parametrize("old, new, field", [
    ("gamma = 1.0 ", "gamma = " + "9" * 450 + " ", "gamma"),
    ("z = { uniform = [-5.0, 5.0] }", "z = { uniform = [-1e308, 1e308] }", "initial.z"),
    ("t_final = 20.0", "t_final = 5e-324", "t_final"),
    ("gamma = 1.0 ", "gamma = 1e308 ", "gamma"),
    ("z = { uniform = [-5.0, 5.0] }", "z = 1e300", "initial.z"),
])
def test_absurd_numbers_are_bad_input(tmp_path, capsys, old, new, field):
    # before: rc 1 with OverflowError, IndexError or KeyError hiding the cause
    from etdac.cli import main
    assert old in _PAPER_TOML
    (tmp_path / "s.toml").write_text(_PAPER_TOML.replace(old, new, 1))
    assert main(["simulate", str(tmp_path / "s.toml"), "--out", str(tmp_path / "o"), "--quiet"]) == 2
    assert field in _one_line(capsys.readouterr().err)
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("kind", ["fifo", "/dev/zero"])
def test_scenario_path_must_be_a_regular_file(tmp_path, capsys, deadline, kind):
    # before: a FIFO hung, /dev/zero exhausted memory
    from etdac.cli import main
    path = tmp_path / "fifo" if kind == "fifo" else Path(kind)
    if kind == "fifo":
        os.mkfifo(path)
    with deadline(10):
        assert main(["simulate", str(path), "--out", str(tmp_path / "o"), "--quiet"]) == 2
    assert "regular file" in _one_line(capsys.readouterr().err)


def _forged(run_dir: Path, tmp_path: Path, name: str, data: bytes) -> Path:
    """A copy of ``run_dir`` with ``name`` replaced and a manifest that matches (a folder from elsewhere)."""
    from etdac.model.runfolder import finish_run
    dst = tmp_path / "forged"
    dst.mkdir()
    for f in run_dir.iterdir():
        (dst / f.name).write_bytes(f.read_bytes())
    (dst / name).write_bytes(data)
    finish_run(dst)
    return dst


def _npz_with(run_dir: Path, **changes) -> bytes:
    import io

    import numpy as np
    with np.load(run_dir / "trajectory.npz") as d:
        arrays = {k: d[k] for k in d.files}
    arrays.update(changes)
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


@pytest.mark.parametrize("case", ["truncated npz", "nan in x", "x too short", "agent 99", "bad summary"])
def test_inconsistent_run_files_are_bad_input_for_report(run_dir, tmp_path, capsys, case):
    # before: tracebacks (rc 1), or a silent report drawn from NaN data
    import numpy as np
    with np.load(run_dir / "trajectory.npz") as d:
        x, ea = d["x"], d["event_agent"]
    if case == "truncated npz":
        folder = _forged(run_dir, tmp_path, "trajectory.npz", (run_dir / "trajectory.npz").read_bytes()[:5000])
    elif case == "bad summary":
        summ = json.loads((run_dir / "summary.json").read_text())
        summ["agents"] = summ["agents"][:3]
        folder = _forged(run_dir, tmp_path, "summary.json", json.dumps(summ).encode())
    else:
        change = {"nan in x": {"x": np.where(x > 0, np.nan, x)}, "x too short": {"x": x[:-1]},
                  "agent 99": {"event_agent": np.where(ea == 1, 99, ea)}}[case]
        folder = _forged(run_dir, tmp_path, "trajectory.npz", _npz_with(run_dir, **change))
    assert _report(folder, tmp_path / "r.pdf") == 2
    assert "forged" in _one_line(capsys.readouterr().err)
    assert not (tmp_path / "r.tex").exists()


def test_truncated_events_csv_is_bad_input_for_verify(run_dir, tmp_path, capsys):
    from etdac.cli import main
    text = (run_dir / "events.csv").read_bytes()
    folder = _forged(run_dir, tmp_path, "events.csv", text[: len(text) // 2] + b"\xff\xfe")
    assert main(["verify", str(folder)]) == 2
    assert "events.csv" in _one_line(capsys.readouterr().err)


def test_text_starting_with_a_bracket_is_not_an_optional_argument():
    from etdac.reports.latex import escape
    assert escape("[x] y") == "{[}x{]} y"
    assert escape("\u2603").startswith("{[}")  # the placeholder of an unknown character too


@needs_tex
def test_note_starting_with_a_bracket_builds(tmp_path, fast_figures):
    # before: "[unclosed" after \item broke the PDF build
    from etdac.model.scenario import paper_scenario, scenario_from_dict
    from etdac.run import run_scenario, write_outputs
    d = paper_scenario().with_t_final(0.02).to_dict()
    d["notes"] = ["[unclosed note", "[x] a bracketed label"]
    folder = tmp_path / "run"
    write_outputs(run_scenario(scenario_from_dict(d)), folder, 1.0)
    from etdac.cli import main
    assert main(["report", str(folder)]) == 0
    assert (folder / "report.pdf").read_bytes().startswith(b"%PDF")
    assert r"\item {[}unclosed note" in (folder / "report.tex").read_text()
