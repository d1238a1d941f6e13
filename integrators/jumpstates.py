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

from .solution import EventLog


def changes(before: np.ndarray, after: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(where, values)``: the entries a jump changed and their new values (the loops' record of a jump)."""
    where = np.flatnonzero(np.asarray(after) != np.asarray(before))
    return where.astype(np.int64), np.asarray(after, dtype=float)[where]


def jump_states(sol) -> tuple[np.ndarray, np.ndarray]:
    """``(x_before, x_after)``, each ``(K, n)``: the state just before and just after every jump of ``sol``.

    Raises
    ------
    ValueError
        For a run without dense output or without the jumps' changes
        (``Record.EVENTS``, the asynchronous integrator): there is no state
        at the jump times to rebuild from.
    """
    jumps = sol.jumps
    K, nx = len(jumps), int(sol.x_start.size)
    if K == 0:
        return np.zeros((0, nx)), np.zeros((0, nx))
    if not sol.has_dense or (isinstance(jumps, EventLog) and jumps.value_offsets is None) \
            or (not isinstance(jumps, EventLog) and jumps[0].where is None):
        raise ValueError("the states at the jumps need the dense output and the jumps' changes (Record.DENSE)")
    jb = np.fromiter((r.j for r in jumps), dtype=np.int64, count=K) - 1   # hybrid index just before each jump
    last = np.searchsorted(sol.j, jb, side="right") - 1           # the last step of that index
    ok = (last >= 0) & (sol.j[np.maximum(last, 0)] == jb)
    xb = np.zeros((K, nx))
    s = last[ok]
    xb[ok] = sol.y0[s] + sol.G[s].sum(axis=2)                     # the dense output at theta = 1
    # every jump's changes in one scatter (not a row assignment per jump: 10^5 jumps in 300 s)
    records = [jumps[k] for k in range(K)] if isinstance(jumps, EventLog) else jumps
    sizes = np.fromiter((r.where.size for r in records), dtype=np.int64, count=K)
    xa = xb.copy()
    if sizes.sum():
        xa[np.repeat(np.arange(K), sizes), np.concatenate([r.where for r in records])] = \
            np.concatenate([r.values for r in records])
    for k in np.flatnonzero(~ok):   # no step since the previous jump (rare): its after-state, in order
        xb[k] = xa[k - 1] if k else sol.x_start
        xa[k] = xb[k]
        xa[k, records[k].where] = records[k].values
    return xb, xa
