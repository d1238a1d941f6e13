"""The paper's Table 2 (total_i, min_i, low_i) of a run, from its event log, what its jumps changed and its grid.

``low_i = fbar_i / (eta_bar_i + delta_i)`` with ``eta_bar_i = beta_i
sum_j a_ij c_bar_ij e_bar_i`` (eq. 33 and below eq. 29), exactly as
:mod:`etdac.verification.theorem2` defines it: ``a_ij`` the union of the
links over all phases, ``c_bar_ij`` the sup of ``c_ij`` while the link is
active, ``e_bar_i`` the sup of ``|e_i| = |x_hat_i - x_i|`` over the run.
The verifier takes the sups over the Gauss-Lobatto nodes of every step; here
they are taken over the ``sample_dt`` grid and, for ``|e_i|``, just before
every broadcast (rebuilt from what the jumps changed: ``|e_i|`` grows from 0
between agent i's broadcasts and is largest just before one, its guard being
driven down by it, eq. 6), which is what an event-log run keeps;
tests/test_identify.py measures the difference from the verifier's ``low_i``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Table2:
    """One run's Table 2: per agent (1..n in order), times in seconds."""

    total: tuple    # broadcasts after t = 0
    min: tuple      # smallest inter-event interval [s] (NaN with fewer than one interval)
    low: tuple      # fbar_i / (eta_bar_i + delta_i) [s], eq. (33)

    def as_row(self) -> dict:
        return {"total_i": [int(v) for v in self.total], "min_i": [float(v) for v in self.min],
                "low_i": [float(v) for v in self.low]}


def _states(sol) -> tuple[np.ndarray, np.ndarray]:
    """``(t, X)``: the grid samples and the end state, stacked."""
    t, X = np.zeros(0), np.zeros((0, sol.x_end.size))
    if sol.samples_t is not None and np.size(sol.samples_t):
        t = np.asarray(sol.samples_t, dtype=float)
        X = np.asarray(sol.samples_x, dtype=float).reshape(t.size, -1)
    t = np.concatenate([t, [float(sol.t_end)]])
    X = np.concatenate([X, np.asarray(sol.x_end, dtype=float)[None, :]])
    return t, X


def _errors_at_broadcasts(sol, lay) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(t, agent, |e|)`` just before every broadcast, from what the jumps changed.

    A broadcast of agent i sets ``x_hat_i = x_i(t)`` (eq. 7) and ``x_hat_i`` is
    constant between i's broadcasts, so ``|e_i(t-)| = |x_hat_i(before) -
    x_hat_i(after)|``: the previous broadcast value (or ``x_hat_i(0)``) against
    this one.  These are the peaks of ``|e_i|`` (its guard is driven down by
    it, eq. 6), which a sample grid misses.
    """
    jumps = sol.jumps
    if getattr(jumps, "value_offsets", None) is not None:
        where, values = np.asarray(jumps.where), np.asarray(jumps.values)
        times = np.repeat(np.asarray(jumps.t, dtype=float), np.diff(jumps.value_offsets))
    else:
        recs = [r for r in jumps if r.where is not None]
        where = np.concatenate([np.asarray(r.where) for r in recs]) if recs else np.zeros(0, np.int64)
        values = np.concatenate([np.asarray(r.values) for r in recs]) if recs else np.zeros(0)
        times = np.concatenate([np.full(len(r.where), r.t) for r in recs]) if recs else np.zeros(0)
    xh = lay.x_hat
    sel = (where >= xh.start) & (where < xh.stop)
    agent, new, t = where[sel] - xh.start, values[sel], times[sel]
    order = np.lexsort((t, agent))                          # by agent, then in time
    agent, new, t = agent[order], new[order], t[order]
    prev = np.asarray(sol.x_start, dtype=float)[xh][agent]  # x_hat_i(0) before each agent's first broadcast
    same = np.r_[False, agent[1:] == agent[:-1]]
    prev[same] = new[:-1][same[1:]]
    return t, agent, np.abs(prev - new)


def table2_from_events(sol, scenario, t_end: float | None = None) -> Table2:
    """Table 2 of a finished run (any backend that keeps the jump states or a sample grid).

    ``t_end``: Table 2 of the run's prefix up to that time (events at or
    before it, sups over states at or before it), i.e. of the same run with
    the horizon ``t_end``; default the run's end.
    """
    return table2_at(sol, scenario, (float(sol.t_end) if t_end is None else float(t_end),))[0]


def table2_at(sol, scenario, horizons) -> list:
    """:func:`table2_from_events` at each of ``horizons`` (the states are gathered once)."""
    sc, lay = scenario, scenario.layout
    n = sc.n_agents
    t, X = _states(sol)
    if t.size <= 1:
        raise ValueError("the run kept no grid samples: low_i needs them")
    tj, aj, ej = _errors_at_broadcasts(sol, lay)
    r = np.stack([np.broadcast_to(np.asarray(ref(t), dtype=float), t.shape) for ref in sc.references], axis=1)
    e_abs = np.abs(X[:, lay.x_hat] - (X[:, lay.z] + r))
    starts = np.array([ph.start for ph in sc.phases], dtype=float)
    phase = np.clip(np.searchsorted(starts, t, side="right") - 1, 0, len(starts) - 1)  # as Scenario.phase_at
    c = X[:, lay.c] * np.asarray(lay.adjacency, dtype=float)[phase]     # c_ij while link ij is active, else 0
    pairs = lay.pair_array
    par = sc.parameters
    events = [np.asarray(sol.event_times(i), dtype=float) for i in range(n)]
    out = []
    for h in horizons:
        keep = t <= h
        e_bar = e_abs[keep].max(0)
        on = tj <= h
        np.maximum.at(e_bar, aj[on], ej[on])    # the peaks just before each broadcast
        c_bar = c[keep].max(0) if c.shape[1] else np.zeros(0)
        total, mins, low = [], [], []
        for i in range(n):
            ev = events[i]
            gaps = np.diff(np.concatenate([[sol.t_start], ev[ev <= h]]))
            total.append(int(gaps.size))
            mins.append(float(gaps.min()) if gaps.size else math.nan)
            own = pairs[:, 0] == i if pairs.size else np.zeros(0, dtype=bool)
            eta_bar = par.beta[i] * float(c_bar[own].sum()) * float(e_bar[i])
            low.append(par.fbar[i] / (eta_bar + par.delta[i]))
        out.append(Table2(tuple(total), tuple(mins), tuple(low)))
    return out
