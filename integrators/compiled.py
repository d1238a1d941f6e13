"""Numeric functions of a HybridSystem, built once as CasADi Functions.

A Python call into CasADi costs tens of microseconds whatever the function's
size, so one accepted step is one call: all stages, the error estimate, the
dense-output coefficients and the indicators (guards and switching functions)
sampled on the dense output.  Root refinement then works on the returned
polynomial, calling CasADi only for indicators that are not linear in the state.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..model.system import HybridSystem
from .tableau import ButcherTableau


@dataclass(frozen=True, eq=False)
class LinearGuards:
    """Guards of the form ``g = C x + d`` (no time dependence), evaluated in NumPy."""

    C: np.ndarray
    d: np.ndarray


class CompiledSystem:
    """The CasADi Functions the hybrid integrator calls, cached per system.

    Parameters
    ----------
    system : HybridSystem
    tableau : ButcherTableau
    n_samples : int
        Indicator samples per step (at ``theta = 1/M, ..., 1``) used to detect
        sign changes before refining them; also bounds how close two separate
        crossings of one indicator inside a step may be and still both be seen.
    """

    def __init__(self, system: HybridSystem, tableau: ButcherTableau, n_samples: int = 8) -> None:
        self.system = system
        self.tableau = tableau
        self.n_samples = int(n_samples)
        sx = system
        self.n_guards = sx.n_guards
        self.n_modes = sx.n_modes
        self.linear_guards = self._detect_linear_guards()
        sw = [p.switches if p.switches is not None else ca.SX(0, 1) for p in sx.phases]
        ind = [ca.vertcat(sx.guards, s) for s in sw]
        self.steps = tuple(self._build_step(p.rhs, ind[k], k) for k, p in enumerate(sx.phases))
        self.indicators = tuple(ca.Function(f"indicators_{k}", [sx.t, sx.x, sx.m], [ind[k]])
                                for k in range(len(sx.phases)))
        self.rhs = tuple(ca.Function(f"rhs_{k}", [sx.t, sx.x, sx.m], [p.rhs]) for k, p in enumerate(sx.phases))
        # d s / dt along the flow, to decide a mode when a switching function sits on zero.
        self.switch_rates = tuple(
            ca.Function(f"switch_rate_{k}", [sx.t, sx.x, sx.m],
                        [ca.jtimes(sw[k], sx.x, p.rhs) + ca.jacobian(sw[k], sx.t)])
            for k, p in enumerate(sx.phases))
        self.guard_fn = ca.Function("guards", [sx.t, sx.x], [sx.guards])

    def _detect_linear_guards(self) -> LinearGuards | None:
        sx = self.system
        if self.n_guards == 0:
            return None
        J = ca.jacobian(sx.guards, sx.x)
        if ca.depends_on(J, ca.vertcat(sx.t, sx.x)) or ca.depends_on(sx.guards, sx.t):
            return None
        C = np.array(ca.Function("C", [], [ca.densify(J)])()["o0"])
        d = np.array(ca.Function("d", [sx.x], [sx.guards])(np.zeros(sx.n_state))).reshape(-1)
        return LinearGuards(C, d)

    def _build_step(self, rhs: ca.SX, ind_expr: ca.SX, k: int) -> ca.Function:
        sx, tab = self.system, self.tableau
        t, y, m = sx.t, sx.x, sx.m
        h = ca.SX.sym("h")
        f = ca.Function("f", [t, y, m], [rhs])
        s = tab.n_stages
        A, c = tab.a, tab.c
        K = []
        y1 = None
        for i in range(tab.n_all_stages):
            yi = y
            for jj in range(i):
                if A[i, jj] != 0.0:
                    yi = yi + h * A[i, jj] * K[jj]
            if i == s:
                y1 = yi
            K.append(f(t + c[i] * h, yi, m))
        Kmat = ca.horzcat(*K)  # (ny, stages)
        errs = [h * ca.mtimes(Kmat[:, : s + 1], ca.DM(e)) for e in tab.errors]
        G = h * ca.mtimes(Kmat, ca.DM(tab.dense))  # (ny, d)
        thetas = np.arange(1, self.n_samples + 1) / self.n_samples
        samples = []
        for th in thetas:
            ys = y1 if th == 1.0 else y + ca.mtimes(G, ca.DM(th ** np.arange(1, G.shape[1] + 1)))
            samples.append(ca.substitute(ind_expr, ca.vertcat(t, y), ca.vertcat(t + th * h, ys)))
        S = ca.horzcat(*samples) if samples else ca.SX(0, 0)
        return ca.Function(f"step_{k}", [t, y, m, h], [y1, ca.horzcat(*errs), G, S],
                           ["t", "y", "m", "h"], ["y1", "err", "G", "S"])

    @functools.cached_property
    def thetas(self) -> np.ndarray:
        return np.arange(1, self.n_samples + 1) / self.n_samples

    def jump(self, k: int) -> ca.Function:
        """Jump map of guard ``k`` as a Function of ``(t, x)``, built on first use."""
        return self._jump(k)

    @functools.lru_cache(maxsize=None)
    def _jump(self, k: int) -> ca.Function:
        sx = self.system
        return ca.Function(f"jump_{k}", [sx.t, sx.x], [sx.jumps[k]])


@functools.lru_cache(maxsize=32)
def compile_system(system: HybridSystem, tableau: ButcherTableau, n_samples: int = 8) -> CompiledSystem:
    """Build (or reuse) the numeric functions of ``system`` for ``tableau``.

    Systems and tableaus compare by identity, so the cache key is the objects.
    """
    return CompiledSystem(system, tableau, n_samples)
