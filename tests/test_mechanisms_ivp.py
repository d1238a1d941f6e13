"""``continuous`` and ``static`` against scipy's ``solve_ivp`` on the paper's equations in NumPy.

The reference (:class:`mechanism_reference.PaperModel`) is written from eqs.
(1)-(3), (6), (8), (9), not from etdac's CasADi code, and integrated with
DOP853 (etdac's default pair is DP5; the event loops are unrelated).

Tolerances.  A run's global error is at most the sum of its steps' local
errors while the loop contracts (``gamma > 0``, horizons of 1 s and less):
each step's error is below ``atol + rtol |y|`` in the controller's RMS norm,
so below ``sqrt(n_state) (atol + rtol max|y|)`` in any component.  Event
times additionally move with the perturbations of the trajectory; on the
paper's loop two solves at rtol 1e-12 and 1e-13 drift apart about 100-fold
per 0.1 s (measured, tests/conftest.py ``SHORT_T``), which is the factor the
event-time tolerance allows for.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from mechanism_reference import PaperModel, small

from etdac.integrators import native
from etdac.integrators.settings import Budgets, Record, Recording, SolverSettings
from etdac.integrators.solution import Termination
from etdac.model.scenario import paper_scenario_data
from etdac.model.variants import scenario_with_sets
from etdac.run import run_scenario

RTOL = ATOL = 1e-12     # the reference's tolerances (etdac runs at its defaults, read from the run's settings)


def _local_error_sum(n_steps: int, n_state: int, steps, scale: float) -> float:
    return n_steps * math.sqrt(n_state) * (steps.atol + steps.rtol * scale)


def _gains_by_pair(lay, model: PaperModel, X: np.ndarray) -> np.ndarray:
    """``(z, c, c_hat)`` of etdac's states ``X`` in the reference's order (its pairs)."""
    order = [list(map(tuple, lay.pairs)).index(p) for p in model.pairs]
    return np.concatenate([X[:, lay.z], X[:, lay.c][:, order], X[:, lay.c_hat][:, order]], axis=1)


# -- continuous -----------------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def continuous():
    """A 4-agent path whose middle link fails at 0.5 s (the flow changes there; two components after it)."""
    data = small(4, 1.0, [0.0, 3.0, 6.0, 9.0], alpha=0.01, beta=100.0, c0=60.0, c_hat0=50.0, cut=0.5)
    run = scenario_with_sets(data, ['mechanism.name="continuous"'])
    return data, run_scenario(run)


def test_continuous_has_no_events_and_no_error(continuous):
    """x_hat_i = x_i at all times: no broadcast, and e_i = x_hat_i - x_i = 0 up to round-off.

    etdac integrates ``x_hat' = z' + r'`` beside ``z``, so ``e(t_k)`` is the
    Runge-Kutta quadrature error of ``int r'`` plus the rounding of the
    stage sums.  Between the steps' ends the dense output (order 4)
    interpolates that quadrature: its error on ``r' = A B cos(B t)`` is below
    ``h^5 max|r^(5)| = h^5 max A B^5`` per step (the error constants are
    below 1), and the rounding a few ulps of ``|x|`` per stage and step.
    """
    data, run = continuous
    sol, lay = run.solution, run.closed_loop.layout
    model = PaperModel(data)
    assert run.solution.termination is Termination.REACHED_T_FINAL and len(sol.jumps) == 0
    t, _, X = sol.sample(per_step=4)
    e = X[:, lay.x_hat] - (X[:, lay.z] + model.r(t[:, None]))
    quadrature = float(np.sum(sol.h ** 5)) * float(np.max(model.A * model.B ** 5))
    stages = sol.settings.tableau.n_stages
    rounding = sol.n_steps * stages * 4 * float(np.spacing(np.abs(X[:, lay.x_hat]).max()))
    assert np.abs(e).max() <= quadrature + rounding, (np.abs(e).max(), quadrature, rounding)


def test_continuous_equals_the_continuous_communication_ode(continuous):
    """(z, c, c_hat) equal solve_ivp on eqs. (2), (3), (8), (9) with x_hat = x = z + r, at every dense-output node.

    The reference restarts at the link failure (one solve per phase); each of
    etdac's nodes is compared with the reference of its step's phase.
    """
    data, run = continuous
    sol, lay = run.solution, run.closed_loop.layout
    model = PaperModel(data)
    refs = model.continuous(float(run.scenario.t_final), RTOL, ATOL)
    assert len(refs) == 2 and all(r.success for r in refs)
    per_step = 4
    t, _, X = sol.sample(per_step=per_step)
    phase = np.repeat(sol.phase, per_step + 2)              # sample(): per_step + 2 nodes per step
    assert t.size == phase.size and set(phase) == {0, 1}
    ours = _gains_by_pair(lay, model, X)
    theirs = np.empty_like(ours)
    for k, ref in enumerate(refs):
        theirs[phase == k] = ref.sol(t[phase == k]).T
    scale = float(np.abs(theirs).max())
    ref_steps = sum(r.t.size - 1 for r in refs)
    tol = (_local_error_sum(sol.n_steps, X.shape[1], sol.settings.steps, scale)
           + ref_steps * math.sqrt(theirs.shape[1]) * (ATOL + RTOL * scale))
    assert np.abs(ours - theirs).max() <= tol, (np.abs(ours - theirs).max(), tol)
    # the loop did something to compare: the gains adapt (eq. 8) and the estimates move towards the average
    assert np.abs(ours[-1, 4:] - ours[0, 4:]).max() > 1.0


# -- static ---------------------------------------------------------------------------------------------------------
def test_static_agrees_with_an_independent_event_loop():
    """static: the same broadcasts, in the same order, at the same times as solve_ivp with terminal events eta_i = 0.

    A 4-agent path over 0.2 s with alpha_i = 0.02 (beta_i = 1, c(0) = 1): every
    agent broadcasts, ~90 broadcasts, no Zeno-like behaviour.  Event-time
    tolerance: both solvers' rtol, amplified 100-fold per 0.1 s (module
    docstring) -- 2e-8 s over 0.2 s; a different trigger or gain law moves
    the first events by milliseconds.
    """
    T = 0.2
    data = small(4, T, [0.0, 3.0, 6.0, 9.0], alpha=0.02)
    run = run_scenario(scenario_with_sets(data, ['mechanism.name="static"']))
    sol = run.solution
    assert sol.termination is Termination.REACHED_T_FINAL
    ours = [(rec.t, i) for rec in sol.jumps for i in rec.guards]
    ref = [(t, i) for t, agents in PaperModel(data).static_events(T, RTOL, ATOL) for i in agents]
    assert sorted({i for _, i in ours}) == [0, 1, 2, 3] and len(ours) > 50
    assert [i for _, i in ours] == [i for _, i in ref]
    tol = (sol.settings.steps.rtol + RTOL) * 100.0 ** (T / 0.1)
    gaps = np.abs(np.array([t for t, _ in ours]) - np.array([t for t, _ in ref]))
    assert gaps.max() <= tol, gaps.max()


@pytest.mark.skipif(native.compiler() is None, reason="without a C compiler the Python loop needs ~3 min to reach "
                    "the budget (20 000 broadcasts in 0.13 ms)")
def test_static_on_the_paper_scenario_is_an_event_storm():
    """A finding, not a bug: on the paper's scenario the static trigger (eta_i <= 0) broadcasts ~10^8 times a second.

    With e_i = 0 after a broadcast, eta_i <= 0 comes back as soon as
    ``|e_i| >= alpha_i sum_j q_ij / (beta_i sum_j c_ij)``; with the paper's
    alpha = 0.01, beta = 100 and c_ij ~ 70 that is ~1e-6 of the disagreement
    ``|x_hat_i - x_hat_j|``, reached in 1e-8 to 1e-6 s.  Without f_i (eq. 5)
    nothing spaces the broadcasts out.  The run cannot reach t_final under
    any affordable budget: it ends on the memory budget (here 16 MiB) within
    a few milliseconds, with a termination that says which budget and how to
    raise it.
    """
    sc = scenario_with_sets(paper_scenario_data(), ['mechanism.name="static"'])
    settings = SolverSettings(budgets=Budgets(max_memory=16 << 20), recording=Recording(Record.EVENTS))
    sol = run_scenario(sc, settings).solution
    assert sol.termination is Termination.MEMORY_BUDGET and not sol.termination.success
    assert "memory budget" in sol.termination.value and "--max-memory" in sol.termination.value
    assert sol.t_end < 1e-2 < sc.t_final
    n = sc.n_agents
    rate = len(sol.jumps) / sol.t_end
    assert rate > 1e7                                        # broadcasts per second, all agents
    for i in range(n):
        gaps = np.diff(np.concatenate([[0.0], sol.event_times(i)]))
        assert gaps.size > 100 and np.median(gaps) < 1e-5    # every agent broadcasts every few microseconds
