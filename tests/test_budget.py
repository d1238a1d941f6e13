"""The recording estimate made before integrating, and the choice of what a default run records (issue 20)."""

from __future__ import annotations

from pathlib import Path

import pytest

from etdac.integrators import native
from etdac.integrators.settings import Backend, SolverSettings

needs_cc = pytest.mark.skipif(native.compiler() is None, reason="no C compiler")


@needs_cc
@pytest.mark.parametrize("t_final", [2.0, 5.0])
def test_estimate_is_on_the_safe_side_of_the_dense_result(t_final):
    """The probe's estimate of the dense output bounds what the run then keeps, within GROWTH^2.

    The estimate is rates x GROWTH x horizon with the C tables' doubling; the
    run's arrays (:func:`solution_nbytes`) are what it keeps without the
    doubling.  It may over-estimate (the start-up rate is higher, the
    capacity up to twice the rows) but must not under-estimate, or a default
    run would again stop on the budget.
    """
    from etdac.integrators.budget import GROWTH, estimate_recording
    from etdac.integrators.hybrid import simulate
    from etdac.integrators.solution import solution_nbytes
    from etdac.model.closed_loop import build_closed_loop
    from etdac.model.scenario import paper_scenario
    cl = build_closed_loop(paper_scenario().with_t_final(t_final))
    est = estimate_recording(cl.system, SolverSettings())
    sol = simulate(cl.system, SolverSettings(backend=Backend.NATIVE))
    assert est.probe_s == pytest.approx(0.1 * t_final)
    assert sol.stats.steps <= est.steps_per_s * t_final <= GROWTH ** 2 * sol.stats.steps
    assert len(sol.jumps) <= est.jumps_per_s * t_final <= GROWTH ** 2 * len(sol.jumps)
    assert solution_nbytes(sol) <= est.dense_bytes <= 2 * GROWTH ** 2 * solution_nbytes(sol)
    assert est.events_bytes < est.dense_bytes / 50     # the event log: 32 bytes a jump, not 2.6 KB a step


@needs_cc
def test_default_record_follows_the_estimate(tmp_path, capsys):
    """No --record: dense output only when it fits the budget, else the event log, said in one line; the run
    reaches t_final where --record dense stops on the budget with the sizes and options."""
    from etdac.cli import main
    # the rings (scenarios/paper-rings.toml): 2 s of their dense output exceed the 16 MiB share of 64M
    rings = str(Path(__file__).resolve().parents[1] / "scenarios" / "paper-rings.toml")
    assert main(["simulate", rings, "--t-final", "2", "--max-memory", "64M", "--out", str(tmp_path / "a")]) == 0
    cap = capsys.readouterr()
    notes = [ln for ln in cap.err.splitlines() if ln.startswith("etdac: note:")]
    assert len(notes) == 1 and "MiB" in notes[0] and "--record dense" in notes[0] and "event log" in notes[0]
    assert "reached t_final" in cap.out
    assert main(["simulate", rings, "--t-final", "2", "--max-memory", "64M", "--record", "dense",
                 "--out", str(tmp_path / "b")]) == 1
    err = capsys.readouterr().err
    assert "16 MiB" in err and "64 MiB" in err and "--max-memory 128M" in err and "SolverSettings" not in err
    assert main(["simulate", "--t-final", "2", "--out", str(tmp_path / "c")]) == 0   # fits: dense, no note
    cap = capsys.readouterr()
    assert "etdac: note" not in cap.err and (tmp_path / "c" / "solution.npz").exists()
