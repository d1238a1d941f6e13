"""Per-agent and per-edge tables that stay readable for large networks: a summary plus the worst rows.

A 200-agent ring lattice has 600 edges; listing each of them, and each agent
twice, made a 25-page report of which nobody reads page 12.  Above
:data:`CAP_ROWS` rows a table shows one summary row (the range of every
column over all rows) and the :data:`MAX_LISTED` rows that matter most by a
stated criterion (the shortest inter-event intervals, the gains that grew
most); the scenario file and ``summary.json`` hold the rest.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .latex import Tex, escape, math_num

__all__ = ["CAP_ROWS", "MAX_LISTED", "CappedTable", "cap_rows", "column_range"]

#: A table with more rows than this is capped.
CAP_ROWS = 40
#: How many rows a capped table lists.
MAX_LISTED = 20


@dataclass(frozen=True)
class CappedTable:
    """What a per-agent or per-edge table prints.

    Parameters
    ----------
    rows : list of list of Tex
        The rows shown (all of them, or the worst :data:`MAX_LISTED`, worst first).
    total : int
        Rows in the full table.
    summary : list of Tex
        One cell per column for the summary row ("all 600 edges", then each column's range); empty when
        not capped.
    note : Tex
        What a capped table shows and by which criterion (for its caption); empty when not capped.
    """

    rows: list
    total: int
    summary: list
    note: Tex

    @property
    def capped(self) -> bool:
        return bool(self.summary)


def column_range(values: Sequence[float | None]) -> Tex:
    """``min--max`` of a column (its one value when all are equal; ``--`` when none is known)."""
    v = np.array([x for x in values if x is not None], dtype=float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return Tex("--")
    lo, hi = float(v.min()), float(v.max())
    return Tex(f"${math_num(lo, 4)}$" if lo == hi else f"${math_num(lo, 4)}$--${math_num(hi, 4)}$")


def cap_rows(rows: list, columns: Sequence[Sequence[float | None]], badness: Sequence[float | None], what: str,
             criterion: str, first: str | None = None) -> CappedTable:
    """Cap ``rows`` when there are more than :data:`CAP_ROWS`.

    Parameters
    ----------
    rows : list of list of Tex
        The full table, one row per agent or edge.
    columns : sequence of sequences
        The numeric value of every column after the first (for the summary row's ranges), each of
        ``len(rows)`` entries (None where unknown).
    badness : sequence of float or None
        Larger is worse; the :data:`MAX_LISTED` largest are listed, worst first (None: never listed first).
    what : str
        Plural noun of a row ("agents", "edges").
    criterion : str
        Plain words for the caption: which rows are listed ("the shortest min_i").
    first : str, optional
        The summary row's first cell (default "all N <what>").
    """
    n = len(rows)
    if n <= CAP_ROWS:
        return CappedTable(list(rows), n, [], Tex(""))
    key = np.array([-np.inf if b is None or not np.isfinite(b) else float(b) for b in badness])
    order = np.argsort(-key, kind="stable")[:MAX_LISTED]
    summary = [escape(first or f"all {n} {what}"), *(column_range(c) for c in columns)]
    note = escape(f" {n} {what}: the first row gives each column's range over all of them; listed are the "
                  f"{MAX_LISTED} {criterion}.")
    return CappedTable([rows[k] for k in order], n, summary, note)
