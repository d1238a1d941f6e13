"""Shared fixtures: a short paper run (our simulator and the scipy baseline), a wall-clock guard,
and the hypothesis profiles."""

from __future__ import annotations

import os
import signal
from contextlib import contextmanager
from dataclasses import dataclass

import pytest
from hypothesis import HealthCheck, settings

# Property tests: CI must not depend on luck, so under CI (``$CI`` set, as
# .ci/run and every hosted CI service do) the examples are derandomised -- the
# same examples on every run, derived from each test's source -- and no example
# database is read or written.  Locally ("dev") they stay random so that new
# counterexamples keep turning up; ``--hypothesis-seed=N`` reproduces one, and
# ``HYPOTHESIS_PROFILE`` picks a profile explicitly.
settings.register_profile("ci", derandomize=True, database=None, print_blob=True, deadline=None,
                          suppress_health_check=[HealthCheck.too_slow])
settings.register_profile("dev", database=None, print_blob=True, deadline=None)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE") or ("ci" if os.environ.get("CI") else "dev"))

#: Horizon of the short paper run shared by the closed-loop tests.  The
#: closed loop amplifies tiny event-time perturbations roughly 100x per 0.1 s
#: early on (two solves at rtol 1e-12 and 1e-13 differ by ~1e-10 s at
#: t ~ 0.1 s and ~1e-8 s at t ~ 0.25 s), so a 1e-8 s agreement between two
#: independent integrators at rtol 1e-12 is only a meaningful demand up to
#: about 0.2 s.
SHORT_T = 0.2


@dataclass(frozen=True)
class PaperRun:
    scenario: object
    closed_loop: object
    solution: object


def _backends() -> list:
    from etdac.integrators import native

    return ["python"] + (["native"] if native.compiler() is not None else [])


@pytest.fixture(scope="session")
def paper_scenario_short():
    from etdac.model.closed_loop import build_closed_loop
    from etdac.model.scenario import paper_scenario

    sc = paper_scenario().with_t_final(SHORT_T)
    return sc, build_closed_loop(sc)


@pytest.fixture(scope="session", params=_backends())
def paper_short(request, paper_scenario_short) -> PaperRun:
    """The paper scenario over ``SHORT_T`` seconds, default settings, on each event-loop backend."""
    import dataclasses

    from etdac.integrators import hybrid

    sc, cl = paper_scenario_short
    solver = dataclasses.replace(hybrid.SolverSettings(), backend=hybrid.Backend(request.param))
    return PaperRun(sc, cl, hybrid.simulate(cl.system, solver))


@pytest.fixture(scope="session")
def scipy_short(paper_scenario_short):
    """The independent solve_ivp(DOP853, rtol = atol = 1e-12) event-restart baseline (~5 s)."""
    from etdac.integrators.baselines import scipy_event_restart

    return scipy_event_restart(paper_scenario_short[0], rtol=1e-12, atol=1e-12)


class WallClockExceeded(Exception):
    """Raised inside a test that ran past its wall-clock budget (a hang)."""


@contextmanager
def _deadline(seconds: float):
    def handler(signum, frame):
        raise WallClockExceeded(f"still running after {seconds} s: the solver hangs instead of terminating")

    old = signal.signal(signal.SIGALRM, handler)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


@pytest.fixture
def deadline():
    """``with deadline(s): ...`` fails the test (instead of hanging the suite) after ``s`` seconds."""
    return _deadline
