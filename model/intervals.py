"""Interval bounds of a reference and its derivative over the horizon (Assumption 2).

Sampling :math:`r_i` on a grid cannot see a pole between two grid points
(``1/(t - 1.2345678)`` passed the sampled check and the run then ended in a
step-size underflow).  Here the expression tree is evaluated in interval
arithmetic, together with its derivative (forward mode: every node carries
an interval for its value and one for its time derivative), on cells that
cover ``[0, t_final]``.  Interval arithmetic encloses every value the
function takes on a cell, so finite enclosures on every cell *prove*
:math:`r_i` and :math:`\\dot r_i` bounded on the horizon.  An infinite
enclosure may be an overestimate (the dependency problem), so such a cell is
bisected; a cell that stays unbounded down to a width of ``MIN_WIDTH`` times
the horizon is reported: a pole, a singular derivative (``sqrt(t)`` at 0),
a division by an expression that reaches zero, a logarithm of a non-positive
number.  ``where(c, a, b)`` is the branch the condition certainly takes on
a cell, else the hull of both.  A removable singularity (``sin(t)/t`` at 0)
is refused too, since intervals cannot see that it is removable (and at
``t = 0`` the float result is NaN); ``where(t > 1e-6, sin(t)/t, 1)`` passes.

References of one shape (the same formula up to its literals) are evaluated
together, the literals as a column per reference, so a generated scenario of
10^4 sinusoids costs two evaluations.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from .expr_tree import BinOp, Call, Compare, Const, NamedConst, Neg, Node, Pow, Time, Where

#: Cells of the first pass over the horizon (fewer for many references of one shape: at most CELL_BUDGET values).
CELLS = 2048
CELL_BUDGET = 500_000
#: A cell still unbounded at this width (relative to max(1, t_final)) is reported.
MIN_WIDTH = 1e-12
#: Suspicious cells followed per bisection level (a function unbounded on a whole range needs no more).
MAX_FOLLOWED = 64

_INF = np.inf
_PI = math.pi


def _clean(lo, hi):
    """NaN ends (inf - inf) mean no bound."""
    return np.where(np.isnan(lo), -_INF, lo), np.where(np.isnan(hi), _INF, hi)


def _mul(a, b):
    with np.errstate(invalid="ignore", over="ignore"):
        p = [a[0] * b[0], a[0] * b[1], a[1] * b[0], a[1] * b[1]]
    p = [np.where(np.isnan(x), 0.0, x) for x in p]  # 0 * inf: a zero factor times a finite value
    return np.minimum.reduce(p), np.maximum.reduce(p)


def _zero_in(a):
    return (a[0] <= 0.0) & (a[1] >= 0.0)


def _inv(a):
    z = _zero_in(a)
    with np.errstate(divide="ignore"):
        return np.where(z, -_INF, 1.0 / a[1]), np.where(z, _INF, 1.0 / a[0])


def _add(a, b):
    with np.errstate(invalid="ignore"):
        return _clean(a[0] + b[0], a[1] + b[1])


def _sub(a, b):
    with np.errstate(invalid="ignore"):
        return _clean(a[0] - b[1], a[1] - b[0])


def _hull(a, b):
    return np.minimum(a[0], b[0]), np.maximum(a[1], b[1])


def _mono(f, a, ok=None):
    """An increasing ``f`` on its domain; outside it (``ok`` false) no bound."""
    with np.errstate(all="ignore"):
        lo, hi = f(a[0]), f(a[1])
    if ok is not None:
        lo, hi = np.where(ok, lo, -_INF), np.where(ok, hi, _INF)
    return _clean(lo, hi)


def _even(f, a, at_zero):
    """``f`` decreasing then increasing around 0 (x**2k, cosh, abs)."""
    with np.errstate(all="ignore"):
        f0, f1 = f(a[0]), f(a[1])
    return _clean(np.where(_zero_in(a), at_zero, np.minimum(f0, f1)), np.maximum(f0, f1))


def _sin(a):
    lo, hi = a
    with np.errstate(all="ignore"):
        s0, s1 = np.sin(lo), np.sin(hi)
        top = _PI / 2 + 2 * _PI * np.ceil((lo - _PI / 2) / (2 * _PI)) <= hi
        bottom = -_PI / 2 + 2 * _PI * np.ceil((lo + _PI / 2) / (2 * _PI)) <= hi
    wide = ~np.isfinite(lo) | ~np.isfinite(hi) | (hi - lo >= 2 * _PI)
    return (np.where(bottom | wide, -1.0, np.minimum(s0, s1)), np.where(top | wide, 1.0, np.maximum(s0, s1)))


def _cos(a):
    return _sin((a[0] + _PI / 2, a[1] + _PI / 2))


def _tan(a):
    with np.errstate(all="ignore"):
        pole = _PI / 2 + _PI * np.ceil((a[0] - _PI / 2) / _PI) <= a[1]
    return _mono(np.tan, a, ok=~pole & np.isfinite(a[0]) & np.isfinite(a[1]))


def _power(a, p: float):
    if float(p).is_integer():
        k = int(p)
        if k == 0:
            return np.ones_like(a[0]), np.ones_like(a[1])
        if k < 0:
            return _inv(_power(a, -k))
        if k % 2 == 0:
            return _even(lambda x: np.abs(x) ** k, a, 0.0)
        return _mono(lambda x: x ** k, a)
    if p > 0:
        return _mono(lambda x: x ** p, a, ok=a[0] >= 0.0)
    return _mono(lambda x: x ** p, (a[1], a[0]), ok=a[0] > 0.0)  # decreasing on x > 0


class _Jet:
    """A value interval and a derivative interval, arrays of one shape (references x cells)."""

    __slots__ = ("v", "d")

    def __init__(self, v, d) -> None:
        self.v, self.d = v, d


def _point(x) -> tuple:
    return (x, x)


def _eval(node: Node, t: _Jet, consts) -> _Jet:
    """The jet of ``node``; ``consts`` yields each literal's column in evaluation order."""
    zero = (np.zeros(1), np.zeros(1))
    if isinstance(node, Const):
        c = next(consts)
        return _Jet(_point(c), zero)
    if isinstance(node, NamedConst):
        c = np.full(1, math.pi if node.name == "pi" else math.e)
        return _Jet(_point(c), zero)
    if isinstance(node, Time):
        return t
    if isinstance(node, Neg):
        a = _eval(node.operand, t, consts)
        return _Jet((-a.v[1], -a.v[0]), (-a.d[1], -a.d[0]))
    if isinstance(node, BinOp):
        a, b = _eval(node.left, t, consts), _eval(node.right, t, consts)
        if node.op == "+":
            return _Jet(_add(a.v, b.v), _add(a.d, b.d))
        if node.op == "-":
            return _Jet(_sub(a.v, b.v), _sub(a.d, b.d))
        if node.op == "*":
            return _Jet(_mul(a.v, b.v), _add(_mul(a.d, b.v), _mul(a.v, b.d)))
        inv = _inv(b.v)
        q = _mul(a.v, inv)
        return _Jet(q, _mul(_sub(a.d, _mul(q, b.d)), inv))  # (a' - (a/b) b') / b
    if isinstance(node, Pow):
        a = _eval(node.base, t, consts)
        p = float(node.exponent)
        slope = _mul(_point(np.full(1, p)), _power(a.v, p - 1.0)) if p != 1.0 else _point(np.ones(1))
        return _Jet(_power(a.v, p), _mul(slope, a.d))
    if isinstance(node, Call):
        args = [_eval(x, t, consts) for x in node.args]
        return _call(node.func, args)
    if isinstance(node, Where):
        yes, no = _eval_compare(node.cond, t, consts)  # its literals come first, in evaluation order
        a, b = _eval(node.then, t, consts), _eval(node.otherwise, t, consts)

        def pick(x, y):
            h = _hull(x, y)
            return (np.where(yes, x[0], np.where(no, y[0], h[0])), np.where(yes, x[1], np.where(no, y[1], h[1])))
        return _Jet(pick(a.v, b.v), pick(a.d, b.d))
    raise TypeError(f"not an expression node: {node!r}")


def _eval_compare(node: Compare, t: _Jet, consts) -> tuple:
    """(certainly true, certainly false) of a chained comparison on each cell."""
    values = [_eval(operand, t, consts).v for operand in node.operands]
    yes, no = np.ones(1, dtype=bool), np.zeros(1, dtype=bool)
    for op, a, b in zip(node.ops, values, values[1:]):
        if op in (">", ">="):
            a, b, op = b, a, "<" if op == ">" else "<="
        strict = op == "<"
        yes = yes & ((a[1] < b[0]) if strict else (a[1] <= b[0]))
        no = no | ((a[0] >= b[1]) if strict else (a[0] > b[1]))
    return yes, no


def _call(name: str, args: list) -> _Jet:
    a = args[0]
    if name in ("min", "max"):
        pick = np.minimum if name == "min" else np.maximum
        v, d = a.v, a.d
        for b in args[1:]:
            v, d = (pick(v[0], b.v[0]), pick(v[1], b.v[1])), _hull(d, b.d)
        return _Jet(v, d)
    if name == "atan2":
        y, x = args
        r2 = _add(_power(x.v, 2), _power(y.v, 2))
        num = _sub(_mul(x.v, y.d), _mul(y.v, x.d))
        shape = np.broadcast(r2[0], num[0]).shape
        return _Jet((np.full(shape, -_PI), np.full(shape, _PI)), _mul(num, _inv(r2)))
    if name == "sin":
        v, slope = _sin(a.v), _cos(a.v)
    elif name == "cos":
        s = _sin(a.v)
        v, slope = _cos(a.v), (-s[1], -s[0])
    elif name == "tan":
        v = _tan(a.v)
        slope = _add(_point(np.ones(1)), _power(v, 2))
    elif name == "exp":
        v = _mono(np.exp, a.v)
        slope = v
    elif name == "log":
        v, slope = _mono(np.log, a.v, ok=a.v[0] > 0.0), _inv(a.v)
    elif name == "sqrt":
        v = _mono(np.sqrt, a.v, ok=a.v[0] >= 0.0)
        slope = _mul(_point(np.full(1, 0.5)), _inv(v))
    elif name == "abs":
        v = _even(np.abs, a.v, 0.0)
        z = _zero_in(a.v)
        sgn = np.sign(a.v[1])
        slope = (np.where(z, -1.0, sgn), np.where(z, 1.0, sgn))
    elif name == "tanh":
        v = _mono(np.tanh, a.v)
        slope = _sub(_point(np.ones(1)), _power(v, 2))
    elif name == "sinh":
        v, slope = _mono(np.sinh, a.v), _even(np.cosh, a.v, 1.0)
    elif name == "cosh":
        v, slope = _even(np.cosh, a.v, 1.0), _mono(np.sinh, a.v)
    else:
        raise TypeError(f"unknown function {name!r}")
    return _Jet(v, _mul(slope, a.d))


def _unbounded(tree: Node, columns: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """True where the value or the derivative has no finite enclosure: references (rows) x cells (columns).

    ``columns`` is (references x literals); ``lo``, ``hi`` are the cells' ends (1 x cells).
    """
    t = _Jet((lo, hi), (np.ones(1), np.ones(1)))
    jet = _eval(tree, t, iter(columns.T[:, :, None]))
    shape = np.broadcast_shapes(columns.shape[:1] + (1,), lo.shape)
    finite = np.ones(shape, dtype=bool)
    for end in (*jet.v, *jet.d):
        finite &= np.broadcast_to(np.isfinite(end), shape)
    return ~finite


def _locate(tree: Node, consts: np.ndarray, lo: np.ndarray, hi: np.ndarray, width: float) -> tuple | None:
    """Bisect the unbounded cells of one reference; the first one still unbounded at ``width``, or None."""
    while lo.size:
        if np.all(hi - lo <= width):
            return float(lo[0]), float(hi[0])
        mid = 0.5 * (lo + hi)
        lo, hi = np.concatenate([lo, mid]), np.concatenate([mid, hi])
        order = np.argsort(lo)
        lo, hi = lo[order], hi[order]
        bad = _unbounded(tree, consts[None, :], lo[None, :], hi[None, :])[0]
        lo, hi = lo[bad][:MAX_FOLLOWED], hi[bad][:MAX_FOLLOWED]
    return None


def first_unbounded(references: Sequence, t_final: float) -> tuple[int, float, float] | None:
    """The first reference with no finite bound on itself or its derivative over ``[0, t_final]``.

    Parameters
    ----------
    references : sequence of Expression
    t_final : float
        The horizon in seconds.

    Returns
    -------
    (index, lo, hi) or None
        The reference's index (from 0) and a cell ``[lo, hi]`` (seconds, of
        width at most ``MIN_WIDTH * max(1, t_final)``) on which interval
        arithmetic finds no bound; None when every reference and its
        derivative are proven bounded on the horizon.
    """
    groups: dict = {}
    for i, ref in enumerate(references):
        groups.setdefault(ref.shape, []).append(i)
    width = MIN_WIDTH * max(1.0, t_final)
    found = []
    for members in groups.values():
        tree = references[members[0]].tree
        consts = np.array([references[i].constants for i in members], dtype=float).reshape(
            len(members), len(references[members[0]].constants))
        cells = int(max(16, min(CELLS, CELL_BUDGET // len(members))))
        edges = np.linspace(0.0, t_final, cells + 1)
        bad = _unbounded(tree, consts, edges[None, :-1], edges[None, 1:])
        for row in np.flatnonzero(bad.any(axis=1)):
            cols = np.flatnonzero(bad[row])[:MAX_FOLLOWED]
            where = _locate(tree, consts[row], edges[:-1][cols], edges[1:][cols], width)
            if where is not None:
                found.append((members[row], *where))
                break
    return min(found) if found else None
