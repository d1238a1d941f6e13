"""Bracketing root finding for event location on dense output."""

from __future__ import annotations

from typing import Callable


def bracket_sign_change(fun: Callable[[float], float], a: float, b: float, fa: float, fb: float,
                        xtol: float, crossed: Callable[[float], bool], max_iter: int = 200
                        ) -> tuple[float, float, int]:
    """Shrink ``[a, b]`` around the first point where ``crossed`` becomes true.

    Anderson-Bjorck regula falsi with a bisection fallback: superlinear on the
    smooth functions a dense output gives, and never worse than bisection.

    Parameters
    ----------
    fun : callable
        The indicator, continuous on ``[a, b]``.
    a, b : float
        Bracket with ``crossed(fa)`` false and ``crossed(fb)`` true.
    fa, fb : float
        ``fun(a)`` and ``fun(b)``.
    xtol : float
        Return once ``b - a <= xtol``.
    crossed : callable
        Predicate on a function value that says "the event has happened".
    max_iter : int
        Safety cap; bisection halves the bracket each time it is used.

    Returns
    -------
    lo, hi, iterations : float, float, int
        Final bracket: ``crossed(fun(lo))`` false, ``crossed(fun(hi))`` true,
        ``hi - lo <= xtol`` (unless ``max_iter`` ran out).
    """
    it = 0
    last = 0  # +1: a moved last, -1: b moved last (for the Anderson-Bjorck weight)
    force_bisect = False
    slow = 0
    while b - a > xtol and it < max_iter:
        it += 1
        width = b - a
        if force_bisect or fb == fa:
            x = 0.5 * (a + b)
        else:
            x = b - fb * (b - a) / (fb - fa)
        # Keep the trial point strictly inside so the bracket always shrinks,
        # even when regula falsi stalls against one end.
        margin = min(0.5 * xtol, 0.25 * width)
        # (SUNDIALS' cvRootfind does the same): a probe just past a nearly
        # converged end closes the bracket in one more evaluation.
        x = min(max(x, a + margin), b - margin)
        fx = fun(x)
        if crossed(fx):
            if last == -1:  # b replaced twice in a row: damp the retained end
                w = 1.0 - fx / fb if fb != 0 else 0.5
                fa *= w if w > 0 else 0.5
            b, fb, last = x, fx, -1
        else:
            if last == 1:
                w = 1.0 - fx / fa if fa != 0 else 0.5
                fb *= w if w > 0 else 0.5
            a, fa, last = x, fx, 1
        # Three poor shrinks in a row are slower than bisection: bisect once.
        slow = slow + 1 if (b - a) > 0.5 * width else 0
        force_bisect = slow >= 3
        if force_bisect:
            slow = 0
    return a, b, it
