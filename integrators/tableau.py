"""Explicit embedded Runge-Kutta pairs with dense output, as data.

A :class:`ButcherTableau` holds everything a step needs: the stage matrix, the
propagating weights, the error estimator(s) and the dense-output polynomial.
It checks its own consistency when constructed, so a typo in a coefficient is
caught at import time rather than as a silent loss of order.

Stage convention (shared by every tableau here)::

    K_0 .. K_{s-1}   the method's stages
    K_s              f(t0 + h, y1)   (first-same-as-last for DP5; used by dense output)
    K_{s+1} ..       extra stages needed only by the dense output (DOP853)

Row ``i`` of ``a`` builds stage ``i`` from stages ``0..i-1``; row ``s`` is ``b``.
The dense output is ``y(t0 + theta h) = y0 + h * sum_i K_i * sum_k P[i, k] theta**(k+1)``.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from fractions import Fraction

import numpy as np

from . import _dop853_data as _d


class ErrorNorm(enum.Enum):
    """How the embedded error estimate is turned into a scalar norm."""

    #: root-mean-square of ``h * K^T e / scale`` (Dormand-Prince 5(4)).
    RMS = "rms"
    #: Hairer's combination of the 5th- and 3rd-order estimators of DOP853.
    DOP853 = "dop853"


@dataclass(frozen=True, eq=False)
class ButcherTableau:
    """An explicit embedded Runge-Kutta pair with dense output.

    Parameters
    ----------
    name : str
        Short name used in reports (``"DOP853"``).
    order : int
        Order of the propagated solution ``y1``.
    error_order : int
        Order used in the step-size exponent ``-1 / (error_order + 1)``.
    n_stages : int
        Number of stages ``s`` of the method proper.
    a : ndarray, shape (m, m)
        Strictly lower triangular stage matrix over all ``m`` stages (method,
        the FSAL stage ``s`` whose row is ``b``, and dense-output extras).
    c : ndarray, shape (m,)
        Stage times as fractions of ``h``; must equal the row sums of ``a``.
    errors : tuple of ndarray, each shape (s + 1,)
        Error estimator weights over stages ``0..s``.
    error_norm : ErrorNorm
        How ``errors`` are combined into one number.
    dense : ndarray, shape (m, d)
        Monomial dense-output matrix ``P``.
    dense_order : int
        Order of the dense-output interpolant.
    """

    name: str
    order: int
    error_order: int
    n_stages: int
    a: np.ndarray
    c: np.ndarray
    errors: tuple
    error_norm: ErrorNorm
    dense: np.ndarray
    dense_order: int

    def __post_init__(self) -> None:
        m = self.a.shape[0]
        s = self.n_stages
        if self.a.shape != (m, m) or self.c.shape != (m,) or self.dense.shape[0] != m:
            raise ValueError(f"{self.name}: inconsistent coefficient shapes")
        if np.any(np.triu(self.a) != 0):
            raise ValueError(f"{self.name}: stage matrix is not strictly lower triangular (not explicit)")
        if not np.allclose(self.a.sum(axis=1), self.c, rtol=0, atol=1e-13):
            raise ValueError(f"{self.name}: c is not the row sum of a")
        if abs(self.c[s] - 1.0) > 1e-15:
            raise ValueError(f"{self.name}: stage {s} must be f(t0 + h, y1)")
        for e in self.errors:
            if e.shape != (s + 1,) or abs(e.sum()) > 1e-13:
                raise ValueError(f"{self.name}: an error estimator does not sum to zero")
        self._check_order_conditions()
        # The interpolant must reproduce y1 at theta = 1 and start with slope f(t0, y0).
        at_one = self.dense.sum(axis=1)
        if not np.allclose(at_one[: s], self.b, rtol=0, atol=1e-12) or np.abs(at_one[s:]).max() > 1e-12:
            raise ValueError(f"{self.name}: dense output does not end at y1")
        slope0 = self.dense[:, 0]
        if abs(slope0[0] - 1.0) > 1e-12 or np.abs(slope0[1:]).max() > 1e-12:
            raise ValueError(f"{self.name}: dense output does not start with slope f(t0, y0)")

    @property
    def b(self) -> np.ndarray:
        """Propagating weights (row ``s`` of ``a``)."""
        return self.a[self.n_stages, : self.n_stages]

    @property
    def n_all_stages(self) -> int:
        """Number of stage evaluations per accepted step, dense output included."""
        return self.a.shape[0]

    def _check_order_conditions(self) -> None:
        # Rooted-tree conditions up to order 4 (or the method's order if lower):
        # enough to catch a mistyped coefficient; the convergence-order test
        # measures the real order.
        s = self.n_stages
        A, b, c = self.a[:s, :s], self.b, self.c[:s]
        conds = [(b.sum(), 1.0), (b @ c, 1 / 2)]
        if self.order >= 3:
            conds += [(b @ c**2, 1 / 3), (b @ A @ c, 1 / 6)]
        if self.order >= 4:
            conds += [(b @ c**3, 1 / 4), (b @ (c * (A @ c)), 1 / 8),
                      (b @ A @ c**2, 1 / 12), (b @ A @ A @ c, 1 / 24)]
        for value, want in conds:
            if abs(value - want) > 1e-12:
                raise ValueError(f"{self.name}: an order condition fails ({value!r} != {want!r})")


def _rk45() -> ButcherTableau:
    """Dormand-Prince 5(4) with Shampine's 4th-order dense output."""
    F = Fraction
    rows = [
        [],
        [F(1, 5)],
        [F(3, 40), F(9, 40)],
        [F(44, 45), F(-56, 15), F(32, 9)],
        [F(19372, 6561), F(-25360, 2187), F(64448, 6561), F(-212, 729)],
        [F(9017, 3168), F(-355, 33), F(46732, 5247), F(49, 176), F(-5103, 18656)],
        [F(35, 384), F(0), F(500, 1113), F(125, 192), F(-2187, 6784), F(11, 84)],
    ]
    a = np.zeros((7, 7))
    for i, row in enumerate(rows):
        a[i, : len(row)] = [float(x) for x in row]
    c = a.sum(axis=1)
    c[6] = 1.0
    e = np.array([-71 / 57600, 0.0, 71 / 16695, -71 / 1920, 17253 / 339200, -22 / 525, 1 / 40])
    P = np.array([
        [1, -8048581381 / 2820520608, 8663915743 / 2820520608, -12715105075 / 11282082432],
        [0, 0, 0, 0],
        [0, 131558114200 / 32700410799, -68118460800 / 10900136933, 87487479700 / 32700410799],
        [0, -1754552775 / 470086768, 14199869525 / 1410260304, -10690763975 / 1880347072],
        [0, 127303824393 / 49829197408, -318862633887 / 49829197408, 701980252875 / 199316789632],
        [0, -282668133 / 205662961, 2019193451 / 616988883, -1453857185 / 822651844],
        [0, 40617522 / 29380423, -110615467 / 29380423, 69997945 / 29380423],
    ])
    return ButcherTableau("DP5", 5, 4, 6, a, c, (e,), ErrorNorm.RMS, P, 4)


def _alternating_basis(k: int) -> np.ndarray:
    """Monomial coefficients of theta**ceil((k+1)/2) * (1-theta)**floor((k+1)/2)."""
    p = np.polynomial.polynomial
    poly = p.polymul(p.polypow([0, 1], (k + 2) // 2), p.polypow([1, -1], (k + 1) // 2))
    out = np.zeros(8)
    out[: len(poly)] = poly
    return out


def _dop853() -> ButcherTableau:
    """Dormand-Prince 8(5,3) with the 7th-order dense output of Hairer et al.

    Notes
    -----
    DOP853 writes its interpolant as a nested product in ``theta`` and
    ``1 - theta`` of seven vectors ``F_k``, each linear in the stages; here it is
    expanded once into the monomial matrix ``P`` so that every tableau shares
    one dense-output formula.
    """
    m, s = 16, 12
    a = np.zeros((m, m))
    for i, row in enumerate(_d.A_ROWS):
        a[i, : len(row)] = row
    c = np.array(_d.C, dtype=float)
    b = a[s, :s]
    W = np.zeros((7, m))  # F_k = h * W[k] @ K
    W[0, :s] = b
    W[1, 0] += 1.0
    W[1, :s] -= b
    W[2, :s] = 2 * b
    W[2, 0] -= 1.0
    W[2, s] -= 1.0
    W[3:] = _d.D
    basis = np.array([_alternating_basis(k) for k in range(7)])  # (7, 8)
    P = W.T @ basis[:, 1:]
    return ButcherTableau("DOP853", 8, 7, s, a, c, (np.array(_d.E5), np.array(_d.E3)),
                          ErrorNorm.DOP853, P, 7)


#: Dormand-Prince 5(4): cheap per step, for moderate tolerances.
DP5 = _rk45()
#: Dormand-Prince 8(5,3): the default for the tight tolerances event times need.
DOP853 = _dop853()

TABLEAUS = {t.name: t for t in (DP5, DOP853)}
