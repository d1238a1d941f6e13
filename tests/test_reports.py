"""etdac.reports: figures on their data, escaping, reproducible .tex, the PDF's contents, the CLI."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from etdac.model.errors import InputError
from etdac.model.runfolder import add_derived
from etdac.reports import figures as F
from etdac.reports.build import Outcome, ReportRequest, build_report
from etdac.reports.context import PAPER_TABLE2
from etdac.reports.inputs import TimeWindow, load_run
from etdac.reports.latex import Tex, escape

HAVE_TEX = shutil.which("latexmk") is not None and shutil.which("pdflatex") is not None
needs_tex = pytest.mark.skipif(not HAVE_TEX, reason="latexmk/pdflatex not on PATH (apt-get install "
                               "texlive-latex-base texlive-latex-recommended texlive-science texlive-pictures latexmk)")
NASTY = "a_b%c&d#e$f{g}h\\i^j~k"


def _simulate(folder: Path, scenario) -> Path:
    from etdac.run import run_scenario, write_outputs
    run = run_scenario(scenario)
    write_outputs(run, folder, wall_time=1.0)
    return folder


@pytest.fixture(scope="session")
def paper_run(tmp_path_factory) -> Path:
    """A 0.3 s run of the paper scenario (a folder as etdac simulate writes it)."""
    from etdac.model.scenario import paper_scenario
    return _simulate(tmp_path_factory.mktemp("paper") / "run", paper_scenario().with_t_final(0.3))


@pytest.fixture(scope="session")
def nasty_run(tmp_path_factory) -> Path:
    """A 3-agent scenario whose name, notes and references are full of LaTeX specials."""
    from etdac.model.scenario import scenario_from_dict
    data = {
        "name": NASTY, "agents": 3, "t_final": 0.1, "seed": 1,
        "notes": [NASTY + " <= 5 | \"q\" \u2264 \u03bc \u2603"],
        "parameters": {"gamma": 1.0, "mu1": 1.0, "mu2": 0.01, "fbar": [10.0, 9.0, 8.0], "delta": 1.0,
                       "alpha": 0.01, "beta": 100.0, "sigma": 5.0, "nu": 5.0},
        "references": {"r": ["where(t < 0.05, 1, 2)", "t**2 - 1", "max(sin(t), 0.5*t)"]},
        "initial": {"z": [0.0, 1.0, -1.0], "c": 70.0, "c_hat": 50.0},
        "topology": [{"from": 0.0, "edges": [[1, 2], [2, 3]]}, {"from": 0.05, "edges": [[1, 2], [2, 3], [1, 3]]}],
    }
    return _simulate(tmp_path_factory.mktemp("nasty") / "run", scenario_from_dict(data))


def _tex(folder: Path, out: Path, env: dict | None = None, window=(11.0, 12.0)) -> str:
    env = {"PATH": "/nonexistent", **(env or {})}  # no TeX on this PATH: the .tex only
    res = build_report(ReportRequest(folder, out, tex_only=True, window=TimeWindow(*window)), environ=env)
    assert res.outcome is Outcome.TEX_ONLY
    return res.tex.read_text(encoding="utf-8")


# --------------------------------------------------------------------------
# figures: the plotted data
# --------------------------------------------------------------------------
def test_lines_equal_input_columns():
    t = np.linspace(0, 1, 200)
    r = np.column_stack([np.sin(t * k) for k in (1, 2, 3, 4)])
    rbar = np.column_stack([r[:, :2].mean(1)] * 2 + [r[:, 2:].mean(1)] * 2)
    plot = F.references_figure(t, r, rbar)
    for i in range(4):
        s = plot.find(("r", i + 1))
        assert np.array_equal(s.x, t) and np.array_equal(s.y, r[:, i])
    averages = [s for s in plot.series if s.key[0] == "rbar"]
    assert [s.key[2:] for s in averages] == [(1, 2), (3, 4)]
    assert np.array_equal(averages[1].y, rbar[:, 2])


def test_thinning_keeps_extremes_and_both_sides_of_a_jump():
    t = np.linspace(0, 10, 100_001)
    t = np.insert(t, 50_000, t[50_000])  # a jump: two samples at one time
    y = np.sin(7 * t)
    y[50_001:] += 3.0
    idx = F.thin_indices(t, y[:, None])
    assert idx.size < 10_000
    assert y[idx].max() == y.max() and y[idx].min() == y.min()
    assert {50_000, 50_001} <= set(idx.tolist())


def test_triggering_figure_marks_exactly_the_events_in_the_window():
    t = np.linspace(10, 13, 3001)
    f = np.tile(np.linspace(10, 0, 3001)[:, None], (1, 8))
    agents = np.array([1, 2, 2, 2, 4, 4, 5, 7, 7, 2])
    times = np.array([11.5, 10.99, 11.0, 11.7, 12.0, 12.01, 11.2, 10.0, 11.999, 11.3])
    plot = F.triggering_figure(t, f, agents, times, (11.0, 12.0))
    got = dict(plot.events)
    assert list(got) == [2, 4, 5, 7]
    assert got[2].tolist() == [11.0, 11.3, 11.7]
    assert got[4].tolist() == [12.0] and got[5].tolist() == [11.2] and got[7].tolist() == [11.999]
    s = plot.find(("f", 4))
    assert s.x.min() >= 11.0 and s.x.max() <= 12.0 and np.array_equal(s.y, f[(t >= 11) & (t <= 12), 3])
    assert F.default_agents(3) == (1, 2, 3)


def test_gains_one_line_per_edge_and_symmetry_measured():
    t = np.linspace(0, 1, 50)
    pairs = np.array([[1, 2], [2, 1], [2, 3], [3, 2]])
    c = np.column_stack([70 - t, 70 - t, 60 + t, 60 + t + 1e-3])
    plot = F.gains_figure(t, c, c - 10, pairs)
    assert sorted(s.key for s in plot.series) == [("c", 1, 2), ("c", 2, 3), ("c_hat", 1, 2), ("c_hat", 2, 3)]
    assert np.array_equal(plot.find(("c", 2, 3)).y, c[:, 2])
    assert dict(plot.facts)["c_asymmetry"] == pytest.approx(1e-3)


def test_topology_figure_draws_each_phase_edges():
    phases = [(0.0, 6.0, [(1, 2), (2, 3), (3, 4), (1, 4), (2, 4)]), (6.0, 20.0, [(1, 2), (3, 4)])]
    plot = F.topology_figure(4, phases)
    for k, (_, _, edges) in enumerate(phases, 1):
        active = {s.key[2:4] for s in plot.series if s.key[1] == k and s.key[4]}
        assert active == {tuple(sorted(e)) for e in edges}


def test_figures_are_byte_reproducible(tmp_path):
    t = np.linspace(0, 1, 100)
    a, b = tmp_path / "a.pdf", tmp_path / "b.pdf"
    F.save_pdf(F.errors_figure(t, np.column_stack([t, -t])).figure, a)
    F.save_pdf(F.errors_figure(t, np.column_stack([t, -t])).figure, b)
    assert a.read_bytes() == b.read_bytes() and b"CreationDate" not in a.read_bytes()


# --------------------------------------------------------------------------
# latex: escaping and the rendered .tex
# --------------------------------------------------------------------------
def test_escape_specials():
    assert escape(NASTY) == (r"a\_b\%c\&d\#e\$f\{g\}h\textbackslash{}i\textasciicircum{}j\textasciitilde{}k")
    assert escape("x\ny") == "x y" and "\\leq" in escape("\u2264") and "U+2603" in escape("\u2603")


def test_template_escapes_every_untrusted_value():
    from etdac.reports.latex import environment
    env = environment()
    assert env.from_string(r"\VAR{x}").render(x="50%") == r"50\%"
    assert env.from_string(r"\VAR{x}").render(x=Tex(r"\alpha")) == r"\alpha"


def test_tex_renders_and_is_reproducible(paper_run, tmp_path):
    env = {"SOURCE_DATE_EPOCH": "1700000000"}
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    a = _tex(paper_run, tmp_path / "a" / "report.pdf", env)
    b = _tex(paper_run, tmp_path / "b" / "report.pdf", env)
    assert a == b
    assert "2023-11-14" in a  # SOURCE_DATE_EPOCH 1700000000
    assert a.count(r"\begin{figure}") == 6 and r"\tag{9}" in a
    assert "our reconstruction" in a and "Not verified." in a
    figs = sorted(p.name for p in (tmp_path / "a" / "report-figures").iterdir() if p.name != ".etdac-report.json")
    assert figs == sorted(["topology.pdf", "references.pdf", "estimates.pdf", "errors.pdf", "gains.pdf",
                           "triggering.pdf"])
    assert (tmp_path / "a" / "report-figures" / "gains.pdf").read_bytes() == \
        (tmp_path / "b" / "report-figures" / "gains.pdf").read_bytes()
    # the requested 11-12 s window is past a 0.3 s horizon: the caption says so
    assert "lies beyond the run's horizon" in a


def test_source_date_epoch_wins(paper_run, tmp_path):
    (tmp_path / "x").mkdir()
    tex = _tex(paper_run, tmp_path / "x" / "r.pdf", {"SOURCE_DATE_EPOCH": "0"})
    assert r"\date{1970-01-01}" in tex


def test_nasty_strings_are_escaped(nasty_run, tmp_path):
    tex = _tex(nasty_run, tmp_path / "report.pdf", window=(0.02, 0.08))
    assert escape(NASTY) in tex and NASTY not in tex
    assert r"\begin{cases}" in tex  # where(...) typeset by sympy as Piecewise
    assert "our reconstruction" not in tex and "this run & paper" not in tex


def _typed_report(scenario: dict):
    from etdac.verification.report import Table2Row, VerificationReport
    from etdac.verification.result import CheckResult, Location, Status
    checks = (
        CheckResult("thm1.flow_inequality", "50% & more: dV/dt <= -gamma ||x_tilde||^2", "(26)", Status.PASS,
                    -1e-14, Location(t=0.1, j=3, agent=2), 5, {"rtol": 1e-9, "atol": 0.0}),
        CheckResult("thm1.jump_nonincrease", "c", "(33)", Status.FAIL, -2.0, Location(t=1.0), 1,
                    {"rtol": 1e-9, "atol": 0.0}, reason="it #fails"),
    )
    table2 = tuple(Table2Row(a, 1.234e-4 * a, 3e-4, 10, 10.0, 1.0, 1.0, 1.0, None) for a in range(1, 9))
    return VerificationReport(checks, (), table2, scenario)


def test_verification_is_read_through_the_typed_report(paper_run, tmp_path):
    run = tmp_path / "run"
    shutil.copytree(paper_run, run)
    summary = json.loads((run / "summary.json").read_text())
    (run / "verification.json").write_text(_typed_report(summary["scenario"]).to_json())
    add_derived(run, [run / "verification.json"])  # as etdac verify records it
    tex = _tex(run, run / "report.pdf")
    assert r"50\% \& more" in tex and r"\tilde x" in tex  # escaped prose, typeset mathematics
    assert "1 fails" in tex and r"it \#fails" in tex
    assert "pass, within tolerance" in tex and r"\margin{-1.00e-14}" in tex and "$10^{-9}$ rel." in tex
    assert "0.123 & 1.6" in tex and "0.987 & 1.5" in tex  # low_i in ms next to the paper's (1e-4 s / 10)
    # a malformed report is not walked for what it might contain: the report says why it is not verified
    bad = json.loads((run / "verification.json").read_text())
    bad["checks"][0]["id"] = "thm_x.a_b"
    (run / "verification.json").write_text(json.dumps(bad))
    add_derived(run, [run / "verification.json"])
    tex = _tex(run, run / "report.pdf")
    assert "Not verified" in tex and "unknown check id" in tex and "50\\%" not in tex


@pytest.mark.parametrize("field, value, problem", [
    (("checks", 0, "tolerance", "rtol"), "1e-9", "tolerance rtol"),
    (("checks", 0, "tolerance", "rule"), 3, "tolerance rule"),
    (("checks", 1, "details", "windows_judged"), [0, "1"], "windows_judged"),
    (("run", "steps"), -1, "run steps"),
    (("run", "extra"), 1, "unknown fields"),
])
def test_typed_fields_of_verification_json_are_checked_on_reading(paper_run, tmp_path, field, value, problem):
    """What the report reads through the typed accessors (rtol, atol, rule, judged windows, run) is checked once,
    when verification.json is read: a wrong type makes the report say 'not verified' and why."""
    run = tmp_path / "run"
    shutil.copytree(paper_run, run)
    summary = json.loads((run / "summary.json").read_text())
    doc = _typed_report(summary["scenario"]).to_dict()
    target = doc
    for key in field[:-1]:
        target = target[key]
    target[field[-1]] = value
    (run / "verification.json").write_text(json.dumps(doc))
    add_derived(run, [run / "verification.json"])
    inputs = load_run(run)
    assert inputs.verification is None and problem in inputs.verification_problem


def test_reports_read_verification_only_through_typed_fields():
    """No module of reports/ walks the dict fields of a verification report (details, tolerance; .get or [...]
    on run or settings) or its JSON form (to_dict): they use the typed accessors (rtol, atol, rule,
    judged_windows, RunCoverage's fields)."""
    import ast
    import etdac.reports
    offenders = []
    for path in sorted(Path(etdac.reports.__file__).parent.glob("*.py")):
        tree = ast.parse(path.read_text(encoding="utf-8"))
        for node in ast.walk(tree):
            inner = None
            if isinstance(node, ast.Attribute) and node.attr == "get":
                inner = node.value
            elif isinstance(node, ast.Subscript):
                inner = node.value
            if isinstance(inner, ast.Attribute) and inner.attr in ("details", "tolerance", "run", "settings"):
                offenders.append(f"{path.name}:{node.lineno} .{inner.attr}")
            if isinstance(node, ast.Attribute) and node.attr in ("to_dict", "details", "tolerance"):
                offenders.append(f"{path.name}:{node.lineno} .{node.attr}")   # dict fields: use the accessors
    assert offenders == []


def test_report_validates_the_scenario_of_summary_json_once(paper_run, tmp_path, monkeypatch):
    """etdac report DIR: the scenario is parsed, built and its rules checked once (issue 8), also with a
    verification report beside it."""
    from etdac.model import scenario as S
    from etdac.verify_run import verify_folder
    from etdac.streaming import write_verification
    run = tmp_path / "run"
    shutil.copytree(paper_run, run)
    add_derived(run, write_verification(run, verify_folder(run)[0]))
    calls = {"parse": 0, "build": 0, "post_init": 0, "references": 0}

    def counting(name, fn):
        def wrapper(*args, **kwargs):
            calls[name] += 1
            return fn(*args, **kwargs)
        return wrapper
    monkeypatch.setattr(S, "parse", counting("parse", S.parse))
    monkeypatch.setattr(S, "_build", counting("build", S._build))
    monkeypatch.setattr(S, "check_references", counting("references", S.check_references))
    monkeypatch.setattr(S.Scenario, "__post_init__", counting("post_init", S.Scenario.__post_init__))
    tex = _tex(run, run / "report.pdf")
    assert "Not verified" not in tex
    assert calls == {"parse": 1, "build": 1, "post_init": 1, "references": 1}


def test_bad_inputs_raise_input_error(tmp_path, paper_run):
    with pytest.raises(InputError, match="not a run folder"):
        load_run(tmp_path / "missing")
    with pytest.raises(InputError, match="manifest.json"):
        load_run(tmp_path)
    for window in ((2.0, 1.0), (-1.0, 1.0), (0.0, float("nan"))):
        with pytest.raises(InputError, match="--window"):
            TimeWindow(*window)
    with pytest.raises(InputError, match=".pdf"):
        ReportRequest(paper_run, tmp_path / "report.txt")
    assert TimeWindow(11, 12).clipped(20.0) == (TimeWindow(11, 12), False)
    assert TimeWindow(11, 12).clipped(0.3) == (TimeWindow(0.0, 0.3), True)


def test_without_tex_writes_tex_and_names_packages(paper_run, tmp_path):
    res = build_report(ReportRequest(paper_run, tmp_path / "report.pdf"), environ={"PATH": "/nonexistent"})
    assert res.outcome is Outcome.NO_TEX and res.pdf is None and res.tex.exists()
    assert "texlive-latex-base" in res.message and "latexmk" in res.message and "\n" not in res.message
    assert not (tmp_path / "report.pdf").exists()
    assert not any(p.name.startswith(".etdac-report") for p in tmp_path.iterdir())


def test_cli_exit_codes(paper_run, tmp_path, capsys, monkeypatch):
    from etdac.cli import main
    assert main(["report", str(tmp_path / "missing")]) == 2
    assert main(["report", str(paper_run), "--window", "3", "2"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 2 and "--window" in err
    assert not list(tmp_path.iterdir())
    monkeypatch.setenv("PATH", "/nonexistent")
    out = tmp_path / "r.pdf"
    assert main(["report", str(paper_run), "--out", str(out), "--tex-only"]) == 0
    assert main(["report", str(paper_run), "--out", str(out)]) == 2
    assert "texlive-science" in capsys.readouterr().err and out.with_suffix(".tex").exists()


# --------------------------------------------------------------------------
# PDF (needs TeX)
# --------------------------------------------------------------------------
def _pdftext(pdf: Path) -> str:
    return subprocess.run(["pdftotext", "-layout", str(pdf), "-"], capture_output=True, text=True, check=True).stdout


@pytest.mark.latex
@needs_tex
def test_pdf_has_figures_tables_and_table2_numbers(paper_run, tmp_path):
    res = build_report(ReportRequest(paper_run, tmp_path / "report.pdf"))
    assert res.outcome is Outcome.PDF and res.pdf.exists()
    text = _pdftext(res.pdf)
    figures = sorted({int(n) for n in re.findall(r"^\s*Figure (\d+):", text, re.M)})
    tables = sorted({int(n) for n in re.findall(r"^\s*Table (\d+):", text, re.M)})
    own = sorted({int(n) for n in re.findall(r"Table A(\d+):", text)})
    assert figures == [2, 3, 4, 5, 6, 7]  # the paper's numbers: Fig. 2 (graphs) to Fig. 7 (f_i)
    assert tables == [2]  # the paper's Table 2; the report's own are A1.. (scalars, agents, edges, solver)
    assert own == [1, 2, 3, 4]
    summary = json.loads((paper_run / "summary.json").read_text())
    rows = {}
    for line in text.splitlines():
        cells = line.split()
        if len(cells) == 7 and cells[0].isdigit() and all(re.fullmatch(r"[0-9.]+|–|--", c) for c in cells):
            rows[int(cells[0])] = cells
    assert sorted(rows) == list(range(1, 9))
    for a in summary["agents"]:
        cells = rows[a["agent"]]
        assert cells[3] == f"{a['min_interval'] * 1e3:.3f}" and cells[5] == str(a["events"])  # ms
        k = a["agent"] - 1
        assert cells[2:7:2] == [f"{PAPER_TABLE2['low'][k] / 10:.1f}", f"{PAPER_TABLE2['min'][k] / 10:.1f}",
                                str(PAPER_TABLE2["total"][k])]
    pages = subprocess.run(["pdfinfo", str(res.pdf)], capture_output=True, text=True, check=True).stdout
    assert int(re.search(r"Pages:\s+(\d+)", pages).group(1)) >= 5


@pytest.mark.latex
@needs_tex
def test_nasty_scenario_compiles(nasty_run, tmp_path):
    res = build_report(ReportRequest(nasty_run, tmp_path / "nasty.pdf", window=TimeWindow(0.0, 0.1)))
    assert res.outcome is Outcome.PDF
    text = _pdftext(res.pdf)
    assert "%c&d#e$f{g}h\\i^j~k" in text  # (OT1 typewriter draws the underscore as a rule)


@pytest.fixture(scope="session")
def verified_run(tmp_path_factory):
    """The 0.3 s paper run with its verification, as `etdac paper` leaves it."""
    from etdac.model.scenario import paper_scenario
    from etdac.run import run_scenario, write_outputs
    from etdac.verification import verify
    folder = tmp_path_factory.mktemp("verified") / "run"
    run = run_scenario(paper_scenario().with_t_final(0.3))
    write_outputs(run, folder, wall_time=1.0)
    (folder / "verification.json").write_text(verify(run.solution, run.closed_loop).to_json())
    add_derived(folder, [folder / "verification.json"])
    return folder


@pytest.mark.latex
@needs_tex
def test_report_has_no_overfull_boxes(verified_run, tmp_path):
    """Every table and formula fits the text width: the LaTeX log has no overfull box warning."""
    res = build_report(ReportRequest(verified_run, tmp_path / "report.pdf", tex_only=True))
    proc = subprocess.run(["latexmk", "-pdf", "-interaction=nonstopmode", "-halt-on-error", res.tex.name],
                          cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-2000:]
    log = (tmp_path / "report.log").read_text(encoding="latin-1")
    assert "Table A4: Checks" in _pdftext(tmp_path / "report.pdf")  # the check tables are there
    overfull = [line for line in log.splitlines() if line.startswith("Overfull")]
    assert overfull == []


@pytest.mark.latex
@needs_tex
def test_pdflatex_passes_repeat_until_cross_references_settle(tmp_path):
    """The builder's own pass rule: page references moved by a table of contents that only appears from the
    second pass and runs over two pages (so the third pass moves them again), a forward reference and a
    longtable resolve to their final values (no "??"); a document whose cross-references never settle
    is an error after MAX_PASSES passes, not a PDF."""
    from etdac.reports import DocumentTarget, Outcome, build_document
    from etdac.reports.document import MAX_PASSES, ReportBuildError
    n = 70   # 70 contents lines: more than a page
    body = "".join(f"\\section{{S{k}}}\\label{{s{k}}} Text {k}.\n" for k in range(1, n + 1))
    tex = ("\\documentclass{article}\\usepackage{longtable}\\begin{document}\\tableofcontents\\newpage\n"
           f"Forward: section \\ref{{s{n}}} on page \\pageref{{s{n}}}.\n"
           "\\begin{longtable}{ll}a & bbbbbbbbbbbbbbbbbbbb\\\\\\end{longtable}\n" + body + "\\end{document}\n")
    res = build_document(DocumentTarget(tmp_path / "doc.pdf"), lambda figdir: (tex, []))
    assert res.outcome is Outcome.PDF
    text = " ".join(_pdftext(tmp_path / "doc.pdf").split())
    assert "??" not in text
    # the page the last section is on, read from the PDF itself: its heading's page
    pages = _pdftext(tmp_path / "doc.pdf").split("\f")
    on = next(k + 1 for k, p in enumerate(pages) if f"{n} S{n}" in " ".join(p.split()) and "Text" in p)
    assert on >= 3 and f"section {n} on page {on}." in text
    # never settles: each pass writes one more than it read
    restless = ("\\documentclass{article}\\makeatletter\\providecommand\\passes{0}\\begin{document}"
                "\\newcount\\n\\n=\\passes\\advance\\n by 1"
                "\\immediate\\write\\@auxout{\\gdef\\string\\passes{\\the\\n}}x\\end{document}\n")
    with pytest.raises(ReportBuildError, match=f"did not settle in {MAX_PASSES}"):
        build_document(DocumentTarget(tmp_path / "restless.pdf"), lambda figdir: (restless, []))
    assert not (tmp_path / "restless.pdf").exists()
