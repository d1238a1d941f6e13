"""The NumPy evaluation of the named outputs (trajectory.npz) against the CasADi closed loop."""

from __future__ import annotations

import numpy as np
import pytest

from etdac.model.closed_loop import build_closed_loop
from etdac.model.outputs_numpy import NUMPY_OUTPUTS, numpy_outputs
from etdac.model.scenario import paper_scenario


def _random_states(cl, phase: int, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Random times inside ``phase`` and states across the ranges a run visits, ties in x_hat included."""
    sc, lay = cl.scenario, cl.layout
    start = sc.phases[phase].start
    end = sc.phases[phase + 1].start if phase + 1 < len(sc.phases) else sc.t_final
    t = rng.uniform(start, end, n)
    X = np.empty((n, lay.size))
    X[:, lay.z] = rng.uniform(-5, 5, (n, sc.n_agents))
    X[:, lay.c] = rng.uniform(1, 100, (n, 2 * lay.n_edges))
    X[:, lay.c_hat] = rng.uniform(1, 100, (n, 2 * lay.n_edges))
    X[:, lay.f] = rng.uniform(0, 10, (n, sc.n_agents))
    X[:, lay.x_hat] = rng.uniform(-8, 8, (n, sc.n_agents))
    X[: n // 4, lay.x_hat] = X[: n // 4, lay.x_hat][:, :1]  # d_ij = 0: the |d| + mu denominators at mu alone
    return t, X


@pytest.mark.parametrize("phase", [0, 1])
def test_numpy_outputs_equal_casadi_to_round_off(phase):
    """Both phases of the paper scenario: connected (one average) and two rings after 6 s (two averages)."""
    cl = build_closed_loop(paper_scenario())
    t, X = _random_states(cl, phase, 400, np.random.default_rng(20261215 + phase))
    ours = numpy_outputs(cl.scenario, phase, t, X)
    ref = cl.evaluate_outputs(phase, t, X)
    assert set(ours) == set(NUMPY_OUTPUTS)
    for name in NUMPY_OUTPUTS:
        scale = max(1.0, float(np.abs(ref[name]).max()))
        np.testing.assert_allclose(ours[name], ref[name], rtol=0, atol=1e-14 * scale, err_msg=name)
    # the test is not vacuous: every output varies, and after the link failure rbar has two values
    assert all(np.ptp(ref[name]) > 0 for name in NUMPY_OUTPUTS)
    assert len(np.unique(np.round(ref["rbar"][0], 12))) == len(cl.scenario.layout.components(phase))


def test_only_the_requested_outputs():
    cl = build_closed_loop(paper_scenario())
    t, X = _random_states(cl, 0, 10, np.random.default_rng(1))
    assert set(numpy_outputs(cl.scenario, 0, t, X, ("x", "rbar"))) == {"x", "rbar"}
    with pytest.raises(ValueError, match="rdot"):
        numpy_outputs(cl.scenario, 0, t, X, ("rdot",))
