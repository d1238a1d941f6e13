"""The optional SUNDIALS CVODE baseline (benchmarks): same events as our loop on a short horizon."""

from __future__ import annotations

import pytest

pytest.importorskip("sksundae", reason="scikit-sundae not installed (pip install etdac[bench])")

from etdac.integrators.baselines import cvode_event_restart  # noqa: E402


def test_cvode_gives_our_events(paper_short):
    """0.05 s: before the closed loop's amplification of event-time differences matters (docs/simulator.md)."""
    sc = paper_short.scenario.with_t_final(0.05)
    cv = cvode_event_restart(sc, rtol=1e-12, atol=1e-12)
    ours = [(r.t, r.guards) for r in paper_short.solution.jumps if r.t <= 0.05]
    assert len(cv.jumps) == len(ours) > 20
    assert [g for _, g in cv.jumps] == [tuple(g) for _, g in ours]
    assert max(abs(a - b) for (a, _), (b, _) in zip(cv.jumps, ours)) < 1e-10
