"""Numeric functions of a HybridSystem, built once as CasADi Functions.

A Python call into CasADi costs tens of microseconds whatever the function's
size, so one accepted step is one call: all stages, the error estimate, the
dense-output coefficients and the indicators (guards and switching functions)
sampled on the dense output.  Root refinement then works on the returned
polynomial, calling the indicator Functions on the dense-output state.
"""

from __future__ import annotations

import collections
import functools

import casadi as ca
import numpy as np

from ..model.system import HybridSystem
from .tableau import ButcherTableau


class CompiledSystem:
    """The CasADi Functions the hybrid integrator calls, built once per structure.

    Every Function takes the parameter vector ``p`` as its last input, so one
    CompiledSystem (and one generated C library) serves every system of the
    same :attr:`HybridSystem.structure`, whatever its parameter values.

    Parameters
    ----------
    system : HybridSystem
        Only its expressions are used (not ``x0``, ``p_value``, phase starts
        or ``t_final``): the values travel with each run.
    tableau : ButcherTableau
    n_samples : int
        Indicator samples per step (at ``theta = 1/M, ..., 1``) used to detect
        sign changes before refining them; also bounds how close two separate
        crossings of one indicator inside a step may be and still both be seen.

    Notes
    -----
    Guards are evaluated by the model's guard Function on the dense-output
    state in every loop (this one, the C loop, the asynchronous kernel): there
    is no second, "linear" evaluation of a guard anywhere.
    """

    def __init__(self, system: HybridSystem, tableau: ButcherTableau, n_samples: int = 8) -> None:
        self.system = system
        self.tableau = tableau
        self.n_samples = int(n_samples)
        self.n_guards = system.n_guards
        self.n_modes = system.n_modes
        # Every Function below is built on first use: a warm start of the compiled loop loads its
        # library through the warm-start alias (native.structure_digest) and builds none of them
        # (on the paper model they cost 0.14 s, the step's common subexpressions most of it).

    @functools.cached_property
    def _ind_exprs(self) -> tuple[ca.SX, ...]:
        """Per phase: the indicators, guards then switching functions."""
        sx = self.system
        sw = [ph.switches if ph.switches is not None else ca.SX(0, 1) for ph in sx.phases]
        return tuple(ca.vertcat(sx.phase_guards(k), s) for k, s in enumerate(sw))

    @functools.cached_property
    def steps(self) -> tuple[ca.Function, ...]:
        """Per phase: one accepted step ``(t, y, m, h, p) -> (y1, err, G, S)`` (:meth:`_build_step`)."""
        return tuple(self._build_step(ph.rhs, self._ind_exprs[k], k) for k, ph in enumerate(self.system.phases))

    @functools.cached_property
    def indicators(self) -> tuple[ca.Function, ...]:
        """Per phase: the indicators (guards, then switching functions) as a Function of ``(t, x, m, p)``."""
        sx = self.system
        return tuple(ca.Function(f"indicators_{k}", [sx.t, sx.x, sx.m, sx.p], [ind])
                     for k, ind in enumerate(self._ind_exprs))

    @functools.cached_property
    def rhs(self) -> tuple[ca.Function, ...]:
        """Per phase: the mode-locked flow map as a Function of ``(t, x, m, p)``."""
        sx = self.system
        return tuple(ca.Function(f"rhs_{k}", [sx.t, sx.x, sx.m, sx.p], [ph.rhs]) for k, ph in enumerate(sx.phases))

    @functools.cached_property
    def switch_rates(self) -> tuple[ca.Function, ...]:
        """Per phase: d s / dt along the flow, to decide a mode when a switching function sits on zero."""
        sx = self.system
        t, x = sx.t, sx.x
        sw = [ph.switches if ph.switches is not None else ca.SX(0, 1) for ph in sx.phases]
        return tuple(ca.Function(f"switch_rate_{k}", [t, x, sx.m, sx.p],
                                 [ca.jtimes(sw[k], x, ph.rhs) + ca.jacobian(sw[k], t)])
                     for k, ph in enumerate(sx.phases))

    @functools.cached_property
    def guard_fns(self) -> tuple[ca.Function, ...]:
        """Per phase: the guards as a Function of ``(t, x, p)`` (a guard may read the phase's edges)."""
        sx = self.system
        return tuple(ca.Function(f"guards_{k}", [sx.t, sx.x, sx.p], [sx.phase_guards(k)])
                     for k in range(len(sx.phases)))

    def _build_step(self, rhs: ca.SX, ind_expr: ca.SX, k: int) -> ca.Function:
        sx, tab = self.system, self.tableau
        t, y, m, p = sx.t, sx.x, sx.m, sx.p
        h = ca.SX.sym("h")
        f = ca.Function("f", [t, y, m, p], [rhs])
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
            K.append(f(t + c[i] * h, yi, m, p))
        Kmat = ca.horzcat(*K)  # (ny, stages)
        errs = [h * ca.mtimes(Kmat[:, : s + 1], ca.DM(e)) for e in tab.errors]
        G = h * ca.mtimes(Kmat, ca.DM(tab.dense))  # (ny, d)
        thetas = np.arange(1, self.n_samples + 1) / self.n_samples
        samples = []
        for th in thetas:
            ys = y1 if th == 1.0 else y + ca.mtimes(G, ca.DM(th ** np.arange(1, G.shape[1] + 1)))
            samples.append(ca.substitute(ind_expr, ca.vertcat(t, y), ca.vertcat(t + th * h, ys)))
        S = ca.horzcat(*samples) if samples else ca.SX(0, 0)
        # common subexpressions once: rows of err and G repeat when two states share a flow
        # (the two directions of a gain in a superset model); merging equal operations on equal
        # operands leaves every value as it was
        outs = ca.cse([y1, ca.horzcat(*errs), G, S])
        return ca.Function(f"step_{k}", [t, y, m, h, p], outs, ["t", "y", "m", "h", "p"], ["y1", "err", "G", "S"])

    @functools.lru_cache(maxsize=None)
    def dense_indicators(self, k: int) -> tuple[ca.Function, tuple[ca.Function, ...]]:
        """Phase ``k``'s indicators on a step's dense output, for the compiled loop.

        Both take ``(t0, h, theta, y0, G, m, p)`` with ``G`` the step's
        ``n_state x d`` dense-output coefficients and evaluate the indicators
        at ``t0 + theta h`` on :math:`y_0 + \\sum_k G_{:,k} \\theta^k`, summed
        in the order of ``dense()`` in ``native_loop.c`` (powers by repeated
        multiplication, terms added from the lowest), so C and generated code
        give the same state bit for bit.  The first returns every indicator;
        the second, one Function per indicator, computes only the dense-output
        components and operations that indicator depends on: bracketing a
        crossing needs one indicator, not all of them and the whole state.
        """
        sx, d = self.system, self.tableau.dense.shape[1]
        t0, h, th = ca.SX.sym("t0"), ca.SX.sym("h"), ca.SX.sym("theta")
        y0, G = ca.SX.sym("y0", sx.n_state), ca.SX.sym("G", sx.n_state, d)
        y, power = y0, th
        for col in range(d):
            y = y + G[:, col] * power
            power = power * th
        ind = ca.substitute(self._ind_exprs[k], ca.vertcat(sx.t, sx.x), ca.vertcat(t0 + th * h, y))
        args = [t0, h, th, y0, G, sx.m, sx.p]
        every = ca.Function(f"dense_indicators_{k}", args, [ind])
        return every, tuple(ca.Function(f"dense_indicator_{k}_{i}", args, [ind[i]]) for i in range(ind.numel()))

    @functools.cached_property
    def thetas(self) -> np.ndarray:
        return np.arange(1, self.n_samples + 1) / self.n_samples

    def jump(self, k: int) -> ca.Function:
        """Jump map of guard ``k`` as a Function of ``(t, x, p)``, built on first use."""
        return self._jump(k)

    @functools.lru_cache(maxsize=None)
    def _jump(self, k: int) -> ca.Function:
        sx = self.system
        return ca.Function(f"jump_{k}", [sx.t, sx.x, sx.p], [sx.jumps[k]])


_COMPILED: collections.OrderedDict = collections.OrderedDict()
_COMPILED_MAX = 32


def compile_system(system: HybridSystem, tableau: ButcherTableau, n_samples: int = 8) -> CompiledSystem:
    """Build (or reuse) the numeric functions of ``system`` for ``tableau``.

    The key is the system's :attr:`~HybridSystem.structure` (its identity when
    it has none), the tableau and ``n_samples``: systems that differ only in
    their values share one CompiledSystem.
    """
    key = (system.structure or id(system), id(tableau), int(n_samples))
    hit = _COMPILED.get(key)
    if hit is not None and (system.structure or hit.system is system):
        _COMPILED.move_to_end(key)
        return hit
    cs = CompiledSystem(system, tableau, n_samples)
    _COMPILED[key] = cs
    while len(_COMPILED) > _COMPILED_MAX:
        _COMPILED.popitem(last=False)
    return cs
