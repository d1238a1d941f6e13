"""The report's first page, its comparison with the paper's Table 2 and the tables of large networks.

* The per-theorem verdicts follow the checks' statuses (reports built with known statuses; a
  property over every assignment of statuses).
* The generated PDF has no unresolved reference ("??"), with and without a long run.
* A scenario whose parameters are not the paper's is not compared with the paper's Table 2.
* A large network's per-edge and per-agent tables list the worst 20 rows, chosen as stated.
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from etdac.reports import verdicts as V
from etdac.reports.build import Outcome, ReportRequest, build_report
from etdac.verification.ids import CHECK_IDS
from etdac.verification.report import VerificationReport
from etdac.verification.result import CheckResult, Status

HAVE_TEX = shutil.which("latexmk") is not None and shutil.which("pdflatex") is not None
needs_tex = pytest.mark.skipif(not HAVE_TEX, reason="latexmk/pdflatex not on PATH")
CLAIM_IDS = sorted({cid for c in V.CLAIMS for cid in c.checks})


def _report(statuses: dict) -> VerificationReport:
    checks = tuple(CheckResult(cid, "claim", "(0)", s, 0.0, None, 1, {}, reason="" if s is Status.PASS else "why")
                   for cid, s in statuses.items())
    return VerificationReport(checks, (), (), {})


def _paper_like() -> tuple[V.EvidenceRun, V.EvidenceRun]:
    """What the paper scenario gives: V jumps and (27) fails at 20 s; the limits and uniformity fail at 300 s."""
    short = {cid: Status.PASS for cid in CLAIM_IDS}
    short.update({"thm1.jump_nonincrease": Status.FAIL, "thm1.integrated_bound": Status.FAIL,
                  "thm1.convergence": Status.INCONCLUSIVE, "thm1.gain_convergence": Status.INCONCLUSIVE,
                  "thm2.uniform_over_time": Status.INCONCLUSIVE})
    long = dict(short, **{"thm1.convergence": Status.FAIL, "thm1.gain_convergence": Status.FAIL,
                          "thm2.uniform_over_time": Status.FAIL})
    return V.EvidenceRun(_report(short), "20"), V.EvidenceRun(_report(long), "300")


def test_paper_like_statuses_give_the_two_lines_a_reviewer_needs():
    lines = V.verdict_lines(_paper_like(), ["tab:checks", "tab:limits", "tab:table2"])
    t1, t2 = (v["theorem"] for v in lines)
    assert "Theorem~1 contradicted" in t1 and "$V$ jumps at events" in t1 and "(27) fails" in t1
    assert "the limits fail over 300 s" in t1 and "20" not in t1.split("limits")[1]
    assert "Theorem~2's bound holds, but it is not uniform in time over 300 s" in t2
    assert [v["verdict"].verdict for v in lines] == [V.Verdict.CONTRADICTED, V.Verdict.CONTRADICTED]
    # every claim line points to the table holding its evidence, by page
    claims = [c for v in lines for c in v["claims"]]
    assert len(claims) == 4 and all(r"\pageref{" in c for c in claims)
    assert r"\pageref{tab:limits}" in claims[1] and r"\pageref{tab:table2}" in claims[2]
    # without the long run's table, the limits point to the checks table instead of a missing label
    lines = V.verdict_lines(_paper_like()[:1], ["tab:checks", "tab:table2"])
    assert all("tab:limits" not in c for v in lines for c in v["claims"])
    assert "limits open" in lines[0]["theorem"] and "Theorem~2 not contradicted" in lines[1]["theorem"]


def test_changing_one_status_changes_the_line():
    short, long = _paper_like()
    fix = {"thm1.integrated_bound": Status.PASS}
    runs = [V.EvidenceRun(_report(dict({c.id: c.status for c in r.report.checks}, **fix)), r.horizon)
            for r in (short, long)]
    lines = V.verdict_lines(runs, ["tab:checks"])
    assert "(27) fails" not in lines[0]["theorem"] and "$V$ jumps at events" in lines[0]["theorem"]
    everything = {cid: Status.PASS for cid in CLAIM_IDS}
    lines = V.verdict_lines([V.EvidenceRun(_report(everything), "300")], ["tab:checks"])
    assert [v["verdict"].verdict for v in lines] == [V.Verdict.HOLDS, V.Verdict.HOLDS]
    assert all("holds on the runs" in v["theorem"] for v in lines)
    assert V.verdict_lines([], ["tab:checks"]) == []


@settings(max_examples=60, deadline=None)
@given(st.lists(st.dictionaries(st.sampled_from(CLAIM_IDS), st.sampled_from(list(Status))), min_size=1,
                max_size=3))
def test_verdicts_follow_the_statuses(runs):
    """A claim is contradicted iff one of its checks fails on some run; else it is not applicable iff its own
    (first) check is "not applicable" on every run that has it; else it holds iff every check that applies on
    some run passes somewhere; a theorem is contradicted iff one of its claims is."""
    evid = [V.EvidenceRun(_report(r), str(10 * (k + 1))) for k, r in enumerate(runs)]
    na = Status.NOT_APPLICABLE
    for tv in V.judge(evid):
        for cv in tv.claims:
            seen = [r[c] for r in runs for c in cv.claim.checks if c in r]
            fails = Status.FAIL in seen
            assert (cv.verdict is V.Verdict.CONTRADICTED) == fails
            own = [r[cv.claim.checks[0]] for r in runs if cv.claim.checks[0] in r]
            if fails:
                continue
            assert (cv.verdict is V.Verdict.NOT_APPLICABLE) == (bool(own) and all(s is na for s in own))
            if cv.verdict is V.Verdict.NOT_APPLICABLE:
                continue
            applies = [c for c in cv.claim.checks if any(r.get(c) not in (None, na) for r in runs)]
            if not applies:
                assert cv.verdict is V.Verdict.NOT_CHECKED
            else:
                holds = all(any(r.get(c) is Status.PASS for r in runs) for c in applies)
                assert (cv.verdict is V.Verdict.HOLDS) == holds
        assert (tv.verdict is V.Verdict.CONTRADICTED) == any(c.verdict is V.Verdict.CONTRADICTED for c in tv.claims)
    assert set(CLAIM_IDS) <= set(CHECK_IDS)


# --------------------------------------------------------------------------
# Built reports
# --------------------------------------------------------------------------
def _run(folder: Path, *args: str) -> Path:
    from etdac.cli import main
    assert main(["simulate", *args, "--out", str(folder), "--quiet"]) == 0
    return folder


def _pdftext(pdf: Path) -> str:
    return subprocess.run(["pdftotext", "-layout", str(pdf), "-"], capture_output=True, text=True, check=True).stdout


def _build(folder: Path, tex_only: bool) -> tuple[str, Path]:
    env = None if not tex_only else {"PATH": "/nonexistent"}
    res = build_report(ReportRequest(folder, folder / "report.pdf", tex_only=tex_only), environ=env)
    assert res.outcome is (Outcome.TEX_ONLY if tex_only else Outcome.PDF)
    return res.tex.read_text(encoding="utf-8"), folder / "report.pdf"


@pytest.mark.latex
@needs_tex
def test_verified_report_without_long_run_has_no_unresolved_reference(tmp_path):
    """Page 1 once said "Section ??" when there was no long run to point to."""
    from etdac.cli import main
    run = _run(tmp_path / "run", "--t-final", "0.3")
    assert main(["verify", str(run)]) in (0, 3)
    tex, pdf = _build(run, tex_only=False)
    text = _pdftext(pdf)
    assert "??" not in text
    assert "Theorem 1 contradicted: V jumps at events" in " ".join(text.split())  # 0.3 s: (12) fails, (27) holds
    assert len(re.findall(r"Theorem [12]", text.split("2 The closed loop")[0])) >= 2  # both verdicts on page 1
    assert "Table 2, p." in " ".join(text.split())  # the page a claim's evidence is on


def test_changed_parameters_are_not_compared_with_the_papers_table2(tmp_path):
    run = _run(tmp_path / "run", "--t-final", "0.3", "--set", "parameters.fbar=20")
    tex, _ = _build(run, tex_only=True)
    assert "this run and the paper" not in tex and "paper &" not in tex   # no paper column
    assert "parameters.fbar = 20 (paper: 10)" in tex and "Three differences" not in tex
    assert re.search(r"run report for scenario \\texttt\{paper\}\\\\ with [^}]*fbar = 20", tex)
    same = _run(tmp_path / "same", "--t-final", "0.3")   # the paper's parameters, cut short: compared
    tex, _ = _build(same, tex_only=True)
    assert "this run and the paper" in tex and "with t\\_final = 0.3 s" in tex


def test_large_network_lists_the_worst_20_edges_and_agents(tmp_path):
    """A 200-agent ring lattice: one summary row and the 20 edges whose gain grew most, the 20 agents with the
    shortest min_i; the listed rows are those, recomputed here from the run's files."""
    from etdac.cli import main
    toml = tmp_path / "r200.toml"
    assert main(["scenario", "generate", "--agents", "200", "--t-final", "0.05", "--out", str(toml)]) == 0
    run = _run(tmp_path / "run", str(toml))
    tex, _ = _build(run, tex_only=True)
    edges = tex.split(r"\label{tab:edges}")[1].split(r"\end{longtable}")[0]
    listed = re.findall(r"^(\d+)--(\d+) &", edges, flags=re.M)
    assert len(listed) == 20 and "all 600 edges" in edges
    with np.load(run / "trajectory.npz") as d:
        c, pairs = d["c"], d["pairs"]
    cmax = {(int(i), int(j)): float(c[:, k].max()) for k, (i, j) in enumerate(pairs) if i < j}
    worst = sorted(cmax.values(), reverse=True)[:20]
    assert sorted((cmax[(int(i), int(j))] for i, j in listed), reverse=True) == worst
    summary = json.loads((run / "summary.json").read_text())
    mins = {a["agent"]: a["min_interval"] for a in summary["agents"] if a.get("min_interval") is not None}
    table2 = tex.split(r"\label{tab:table2}")[1].split(r"\end{longtable}")[0]
    shown = [int(a) for a in re.findall(r"^(\d+) & ", table2, flags=re.M)]
    assert len(shown) == 20 and "all 200 agents" in table2
    assert sorted(mins[a] for a in shown) == sorted(mins.values())[:20]
    assert tex.count(r"\\") < 400   # the full tables had > 1 000 rows
