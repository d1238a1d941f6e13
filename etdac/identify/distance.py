"""How far a run's Table 2 is from the paper's: a weighted mean of squared log ratios per row.

For a row ``R`` (``total``, ``min`` or ``low``) with the target ``p_i`` and
a run's values ``o_i`` over the ``n`` agents::

    d_R = (1/n) sum_i (log(o_i / p_i))^2

and the distance is ``d = sum_R w_R d_R / sum_R w_R`` with the weights of
the identify file.  A log ratio treats "twice as many" and "half as many"
alike (``d_R`` is symmetric in ``o/p <-> p/o``), is free of units, and
weighs the agents' rows equally whatever their size; ``sqrt(d_R)`` is the
RMS factor by which a row is off (``d_R = 0.09``: off by ``e^0.3 = 1.35x``
in RMS).  A value ``o_i <= 0`` or missing (an agent with no complete
interval has no ``min_i``) makes its row, and the distance, infinite.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: The rows of Table 2 the distance compares, in the order of the weights.
ROWS = ("total", "min", "low")
#: Time units a target row may be written in, in seconds.
UNIT_SECONDS = {"s": 1.0, "ms": 1e-3, "1e-4 s": 1e-4}


@dataclass(frozen=True)
class Target:
    """The target Table 2, per agent: ``total`` (count), ``min`` and ``low`` in seconds (all > 0)."""

    total: tuple
    min: tuple
    low: tuple

    def __post_init__(self) -> None:
        n = len(self.total)
        for row in ROWS:
            v = getattr(self, row)
            if len(v) != n or not all(math.isfinite(x) and x > 0 for x in v):
                raise ValueError(f"target row {row} must have {n} finite positive values")

    def row(self, name: str) -> np.ndarray:
        return np.asarray(getattr(self, name), dtype=float)


@dataclass(frozen=True)
class Distance:
    """The weights ``(w_total, w_min, w_low)`` (>= 0, not all zero)."""

    weights: tuple = (1.0, 1.0, 1.0)

    def __post_init__(self) -> None:
        if len(self.weights) != len(ROWS) or any(not w >= 0 for w in self.weights) or not sum(self.weights) > 0:
            raise ValueError("distance weights must be three numbers >= 0, not all zero")

    def parts(self, target: Target, table: dict) -> dict:
        """``{row: d_row}`` for a run's ``{"total": [...], "min": [...], "low": [...]}`` (seconds)."""
        out = {}
        for row in ROWS:
            o = np.asarray(table[row], dtype=float)
            p = target.row(row)
            if o.shape != p.shape:
                raise ValueError(f"row {row} has {o.size} values, the target {p.size}")
            with np.errstate(divide="ignore", invalid="ignore"):
                ok = np.isfinite(o) & (o > 0)
                out[row] = float(np.mean(np.log(o / p) ** 2)) if ok.all() else math.inf
        return out

    def combine(self, parts: dict) -> float:
        """The weighted mean of the rows' parts (a zero weight ignores its row, even an infinite one)."""
        num = sum(w * parts[r] for r, w in zip(ROWS, self.weights) if w > 0)
        return float(num / sum(self.weights))
