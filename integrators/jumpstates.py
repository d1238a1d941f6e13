"""The states on both sides of every jump, rebuilt from the dense output and what each jump changed.

A jump of this closed loop changes the firing agents' ``x_hat_i`` and ``f_i``
(eq. 7) and nothing else, so the loops keep only those entries
(:attr:`~.solution.JumpRecord.where`, ``values``): 32 bytes per firing instead
of two copies of the state (``16 n`` bytes; 48 kB for 200 agents).  What reads
jump states (verification: V at events, (27), the invariants at jumps) gets
them here:

* before jump ``k`` (hybrid index ``j - 1`` -> ``j``): the dense output at
  ``t_k``, i.e. the end of the last step of index ``j - 1``; when no step lies
  between two jumps (two jumps at one time) the previous jump's after-state,
  and before the first step the solution's start state;
* after it: that state with the changed entries replaced.
"""

from __future__ import annotations

import numpy as np

from .jumps import event_log


def changes(before: np.ndarray, after: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(where, values)``: the entries a jump changed and their new values (the loops' record of a jump)."""
    where = np.flatnonzero(np.asarray(after) != np.asarray(before))
    return where.astype(np.int64), np.asarray(after, dtype=float)[where]


def jump_states(sol, log=None) -> tuple[np.ndarray, np.ndarray]:
    """``(x_before, x_after)``, each ``(K, n)``: the state just before and just after every jump of ``sol``
    (``log``: ``event_log(sol.jumps)`` when the caller has it).

    Raises
    ------
    ValueError
        For a run without dense output or without the jumps' changes
        (``Record.EVENTS``, the asynchronous integrator): there is no state
        at the jump times to rebuild from.
    """
    log = event_log(sol.jumps) if log is None else log
    K, nx = len(log), int(sol.x_start.size)
    if K == 0:
        return np.zeros((0, nx)), np.zeros((0, nx))
    if not sol.has_dense or log.value_offsets is None:
        raise ValueError("the states at the jumps need the dense output and the jumps' changes (Record.DENSE)")
    jb = log.hybrid_j() - 1                                        # hybrid index just before each jump
    last = np.searchsorted(sol.j, jb, side="right") - 1           # the last step of that index
    ok = (last >= 0) & (sol.j[np.maximum(last, 0)] == jb)
    xb = np.zeros((K, nx))
    s = last[ok]
    xb[ok] = sol.y0[s] + sol.G[s].sum(axis=2)                     # the dense output at theta = 1
    # every jump's changes in one scatter (not a row assignment per jump: 10^5 jumps in 300 s)
    vo = log.value_offsets
    sizes = np.diff(vo)
    xa = xb.copy()
    if sizes.sum():
        xa[np.repeat(np.arange(K), sizes), log.where[vo[0]:vo[-1]]] = log.values[vo[0]:vo[-1]]
    for k in np.flatnonzero(~ok):   # no step since the previous jump (rare): its after-state, in order
        xb[k] = xa[k - 1] if k else sol.x_start
        xa[k] = xb[k]
        xa[k, log.where[vo[k]:vo[k + 1]]] = log.values[vo[k]:vo[k + 1]]
    return xb, xa
