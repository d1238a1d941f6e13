"""A run's jumps: one :class:`JumpRecord` per jump, or all of them as arrays (:class:`EventLog`).

A long run has ~10^6 jumps: as Python objects they cost a gigabyte and a few
microseconds each to make and to read, as arrays 30 MB and vectorised reads.
The compiled loop hands a streamed run's segments out with their jumps as
arrays; readers take any jump sequence through :func:`event_log`.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, eq=False)
class JumpRecord:
    """One jump: the guards that fired together at time ``t``, and what the jump changed.

    Attributes
    ----------
    t : float
        Event time (right end of the root bracket, so every firing guard is <= 0).
    j : int
        Hybrid time index *after* the jump (the first jump has ``j = 1``).
    guards : tuple of int
        Firing guards (0-based), ascending: the order the jump maps were applied.
    where, values : ndarray or None
        The state entries the jump changed (indices, ascending) and their
        values after it -- for this closed loop the firing agents' ``x_hat_i``
        and ``f_i`` (eq. 7), not the whole state: memory grows with events x
        (what changed), not events x n.  The state before the jump is the
        dense output at ``t`` (:func:`.jumpstates.jump_states` rebuilds both
        sides).  None when the run kept only its event log (``Record.EVENTS``).
    bracket : float
        Width in seconds of the root bracket that located ``t`` (0 for a guard
        that was already non-positive at the start of a flow).
    """

    t: float
    j: int
    guards: tuple
    where: np.ndarray | None
    values: np.ndarray | None
    bracket: float

    def after(self, before: np.ndarray) -> np.ndarray:
        """The state after the jump from the state before it."""
        x = np.array(before, dtype=float)
        x[self.where] = self.values
        return x


@dataclass(frozen=True, eq=False)
class EventLog:
    """The jumps of a run kept as arrays: a sequence of JumpRecord.

    A million jumps as Python objects cost about a gigabyte; as arrays, 30 MB.
    Records are built on access.

    Attributes
    ----------
    t, bracket : ndarray, shape (K,)
    offsets : ndarray, shape (K + 1,)
        Jump ``k`` fired ``guards[offsets[k]:offsets[k + 1]]``.
    guards : ndarray of int
    where, values, value_offsets : ndarray or None
        Jump ``k`` changed the entries ``where[value_offsets[k]:value_offsets[k + 1]]`` to
        ``values[...]`` (:attr:`JumpRecord.where`); None when only the event log was kept.
    j : ndarray of int or None
        Hybrid index after each jump (None: ``1 .. K``, a whole run; a segment's continue the run's).
    """

    t: np.ndarray
    bracket: np.ndarray
    offsets: np.ndarray
    guards: np.ndarray
    where: np.ndarray | None = None
    values: np.ndarray | None = None
    value_offsets: np.ndarray | None = None
    j: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.t.size)

    def __getitem__(self, k):
        if isinstance(k, slice):
            return [self[i] for i in range(*k.indices(len(self)))]
        k = range(len(self))[k]
        g, j = tuple(int(v) for v in self.guards[self.offsets[k]:self.offsets[k + 1]]), self.hybrid_j(k)
        if self.value_offsets is None:
            return JumpRecord(float(self.t[k]), j, g, None, None, float(self.bracket[k]))
        lo, hi = self.value_offsets[k], self.value_offsets[k + 1]
        return JumpRecord(float(self.t[k]), j, g, self.where[lo:hi], self.values[lo:hi], float(self.bracket[k]))

    def hybrid_j(self, k=None):
        """The hybrid index after jump ``k`` (an int), or after every jump (an int64 array, ``k`` None)."""
        if k is not None:
            return k + 1 if self.j is None else int(self.j[k])
        return np.arange(1, len(self) + 1, dtype=np.int64) if self.j is None else np.asarray(self.j, dtype=np.int64)

    def __iter__(self):
        return (self[k] for k in range(len(self)))

    def times_of(self, guard: int) -> np.ndarray:
        """Times at which ``guard`` fired, vectorised."""
        owner = np.repeat(np.arange(len(self)), np.diff(self.offsets))
        return self.t[owner[self.guards == guard]]


def event_log(jumps) -> EventLog:
    """``jumps`` (an :class:`EventLog` or a sequence of :class:`JumpRecord`) as arrays: one form for every
    reader (a streamed segment's jumps already are; records are converted once, in order)."""
    if isinstance(jumps, EventLog):
        return jumps
    K = len(jumps)
    col = lambda f, dtype=float: np.fromiter(map(f, jumps), dtype=dtype, count=K)  # noqa: E731
    counts = col(lambda r: len(r.guards), np.int64)
    offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    guards = np.fromiter((g for r in jumps for g in r.guards), dtype=np.int64, count=int(offsets[-1]))
    log = EventLog(col(lambda r: r.t), col(lambda r: r.bracket), offsets, guards, j=col(lambda r: r.j, np.int64))
    if K and jumps[0].where is not None:
        sizes = np.concatenate([[0], np.cumsum(col(lambda r: r.where.size, np.int64))]).astype(np.int64)
        return dataclasses.replace(log, where=np.concatenate([r.where for r in jumps]).astype(np.int64),
                                   values=np.concatenate([r.values for r in jumps]).astype(float), value_offsets=sizes)
    return log
