"""The "Long horizon" report section and the first page's claims, from a streaming-verified run."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from etdac.integrators.hybrid import SolverSettings, resolve_backend
from etdac.integrators.settings import Backend, Record, Recording
from etdac.model.scenario import paper_scenario
from etdac.reports import long_horizon as LH
from etdac.verification import Status, VerifySettings

needs_native = pytest.mark.skipif(resolve_backend(Backend.AUTO) is not Backend.NATIVE, reason="needs a C compiler")


@pytest.fixture(scope="module")
def long_run(tmp_path_factory):
    from etdac.run import write_outputs
    from etdac.streaming import simulate_verified, write_verification
    folder = tmp_path_factory.mktemp("lh") / "run"
    run, rep = simulate_verified(paper_scenario().with_t_final(3.0), SolverSettings(
        recording=Recording(Record.EVENTS, sample_dt=0.05)), VerifySettings(window_s=0.25, transient_s=0.0))
    write_outputs(run, folder, 1.0, sample_dt=0.05)
    from etdac.model.runfolder import add_derived
    add_derived(folder, write_verification(folder, rep))   # as simulate --verify records it
    return folder, run, rep


@needs_native
def test_streamed_run_writes_windows_and_an_event_log(long_run):
    folder, run, rep = long_run
    assert rep.windows.size == 12 and (folder / "windows.npz").is_file()
    with np.load(folder / "windows.npz") as z:
        np.testing.assert_array_equal(z["xt_max"], rep.windows.xt_max)
    # the kept event log is the one the streamed checks saw
    assert len(run.solution.jumps) == rep.run.jumps
    assert int(rep.windows.events.sum()) == sum(r.total for r in rep.table2) == run.solution.jumps.guards.size
    assert rep.get("thm1.flow_inequality").status is Status.PASS
    # phase 2 (after the 6 s switch) never starts: the limits are judged on the only phase's windows
    assert rep.get("thm1.convergence").points == 12


@needs_native
def test_report_has_the_long_horizon_section_and_the_claims(long_run, tmp_path):
    from etdac.reports import ReportRequest, build_report
    folder, _, rep = long_run
    found = LH.load_long_report(folder)
    assert found is not None and found.ids == rep.ids
    stray = tmp_path / "stray"   # the same file, not recorded in the folder's manifest: not shown
    shutil.copytree(folder, stray)
    from etdac.model.runfolder import finish_run
    finish_run(stray)
    assert LH.load_long_report(stray) is None
    m = LH.mechanism(found)
    assert m["y"].size == 12 and np.all(m["predictor"] > 0) and m["loglog_slope"] is not None
    res = build_report(ReportRequest(folder, folder / "report.pdf", tex_only=True))
    tex = res.tex.read_text()
    assert r"\section{Long horizon}" in tex and "long_horizon.pdf" in tex and "mechanism.pdf" in tex
    from etdac.reports.latex import escape_code
    for cid in LH.LIMIT_CHECKS:
        assert str(escape_code(cid)) in tex
    assert "What the runs show" in tex and str(escape_code("thm1.jump_nonincrease")) in tex  # V jumps up at events
    claims = LH.claims_summary(rep)
    assert any("jump" in c for c in claims["contradicted"]) and any("flow" in c for c in claims["holds"])
