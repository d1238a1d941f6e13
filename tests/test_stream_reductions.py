"""The streaming verifier's vectorised reductions against the same reductions made one item at a time.

Each reduction keeps the first worst point (ties go to the earlier agent or
chunk) and counts violations, so batching the items must change nothing: the
summaries compared here are equal field by field, worst point included.
"""

from __future__ import annotations

import numpy as np
import pytest

from etdac.model.closed_loop import build_closed_loop
from etdac.model.scenario import paper_scenario
from etdac.verification.context import VerifySettings
from etdac.verification.theorem2 import MinInterval


def _intervals(rng, n_agents: int, nan_agent: int | None) -> list:
    """Per agent ``(i, ok, tau, low_q, t_e, j_e, br, upper)`` with tied values, violations of both bounds
    (intervals below low_q, above upper) and empty agents."""
    out = []
    for i in range(n_agents):
        n = int(rng.integers(0, 6))
        tau = rng.choice([0.01, 0.02, 0.5, 2.0], n)
        low_q = rng.choice([0.005, 0.02, 0.6], n)
        ok = rng.random(n) > 0.2
        t_e = np.sort(rng.uniform(0, 10, n))
        j_e = np.arange(n, dtype=np.int64) + 10 * i
        br = rng.choice([0.0, 1e-9], n)
        if i == 0:      # a violation of (33) before any NaN: merge keeps it, a NaN summary does not replace it
            tau, low_q, ok = np.r_[0.01, tau], np.r_[0.6, low_q], np.r_[True, ok]
            t_e, j_e, br = np.r_[0.0, t_e], np.r_[-1, j_e], np.r_[0.0, br]
        if i == nan_agent:
            tau, low_q, ok = np.r_[np.nan, tau], np.r_[0.02, low_q], np.r_[True, ok]
            t_e, j_e, br = np.r_[0.0, t_e], np.r_[-1, j_e], np.r_[0.0, br]
        out.append((i, ok, tau, low_q, t_e, j_e, br, 1.0))
    return out


@pytest.mark.parametrize("nan_agent", [None, 3])
def test_the_intervals_of_all_agents_reduce_as_one_agent_at_a_time(nan_agent):
    cl = build_closed_loop(paper_scenario())
    s = VerifySettings()
    together, one_by_one = MinInterval(cl, s, 0.0), MinInterval(cl, s, 0.0)
    rng = np.random.default_rng(7)
    for _ in range(4):   # chunks: merged with what the pool holds
        ivs = _intervals(rng, cl.layout.n_agents, nan_agent)
        together._add_intervals(ivs, s.tolerance)
        for iv in ivs:
            one_by_one._add_intervals([iv], s.tolerance)
    a, b = together.pool.summaries, one_by_one.pool.summaries
    assert [repr(x.to_dict()) for x in a] == [repr(y.to_dict()) for y in b]   # repr: exact, and nan == nan
    assert together.pool.points == one_by_one.pool.points > 0
    assert sum(x.violations for x in a) > 0           # both bounds are violated somewhere


@pytest.mark.parametrize("columns", [1, 8, 30])
def test_the_column_and_node_maxima_are_numpys_maxima(columns):
    """column_max and node_max reorder a maximum; they return NumPy's a.max(0) / a.max(1) exactly,
    NaN included, for any number of columns."""
    from etdac.verification.theorem2 import node_max
    from etdac.verification.windows import column_max
    rng = np.random.default_rng(columns)
    a = np.abs(rng.standard_normal((5 * 301, columns))).round(1)    # rounded: many ties
    a[17, 0] = np.nan
    assert _same_with_nan(column_max(a), a.max(0)) and _same_with_nan(column_max(a[:, ::-1]), a[:, ::-1].max(0))
    cube = a.reshape(301, 5, columns)
    assert _same_with_nan(node_max(cube), cube.max(1))
    assert np.isnan(column_max(a)[0]) and np.isnan(node_max(cube)[3, 0])


def _same_with_nan(x, y) -> bool:
    return x.dtype == y.dtype and x.shape == y.shape and np.array_equal(x, y, equal_nan=True)
