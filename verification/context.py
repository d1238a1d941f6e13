"""Everything the checks read: samples, proof terms, V at the jumps, settings."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..integrators.jumps import event_log
from .constants import proof_constants
from .result import Tolerance
from .samples import sample_phases


@dataclass(frozen=True)
class VerifySettings:
    """Options of :func:`etdac.verification.verify`.

    Parameters
    ----------
    tolerance : Tolerance
        Relative/absolute tolerance of every pointwise comparison.
    nodes : int
        Gauss-Lobatto nodes per integration step (both ends included).
    theta1, theta2 : float or None
        Override the smallest admissible ``theta1 = 1 + 2 eps_bar``, ``theta2 = 2 + 6 eps_bar``.
    convergence_band : float
        ``|x_tilde_i|`` below this counts as converged (units of the references).
    gain_band : float
        ``|c_ij - c_hat_ij|`` below ``gain_band * max c_hat`` counts as converged.
    window_s : float
        Window length W in seconds of the windowed evidence and the limit verdicts.
    transient_s : float or None
        Windows starting before the last topology switch plus this are not judged (None: one window).
    confidence : float
        Level of the Theil-Sen slope's confidence interval in the trend rule.
    horizon_mu2 : float
        A limit is contradicted (fail) only over a judged horizon of at least ``horizon_mu2 / mu2`` seconds.
    chunk_steps : int
        Steps per chunk when a stored run is verified (memory bound; results do not depend on it).
    min_interval : float or None
        If given, the check ``user.min_interval`` requires every agent's
        observed minimum inter-event interval to be at least this (seconds).
    """

    tolerance: Tolerance = field(default_factory=Tolerance)
    nodes: int = 5
    theta1: float | None = None
    theta2: float | None = None
    convergence_band: float = 1e-2
    gain_band: float = 1e-3
    window_s: float = 10.0
    transient_s: float | None = None
    confidence: float = 0.95
    horizon_mu2: float = 2.0
    chunk_steps: int = 20000
    min_interval: float | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.tolerance, Tolerance):
            raise TypeError("tolerance must be a Tolerance")
        if not (isinstance(self.nodes, int) and 3 <= self.nodes <= 12):
            raise ValueError(f"nodes must be an integer in 3..12, got {self.nodes!r}")
        for name in ("convergence_band", "gain_band"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {v!r}")
        if not (math.isfinite(self.window_s) and self.window_s > 0):
            raise ValueError(f"window_s must be a finite number of seconds > 0, got {self.window_s!r}")
        if self.transient_s is not None and not (math.isfinite(self.transient_s) and self.transient_s >= 0):
            raise ValueError(f"transient_s must be a finite number of seconds >= 0, got {self.transient_s!r}")
        if not 0.5 < self.confidence < 1:
            raise ValueError(f"confidence must be in (0.5, 1), got {self.confidence!r}")
        if not (math.isfinite(self.horizon_mu2) and self.horizon_mu2 > 0):
            raise ValueError(f"horizon_mu2 must be a finite number > 0, got {self.horizon_mu2!r}")
        if not (isinstance(self.chunk_steps, int) and self.chunk_steps >= 1):
            raise ValueError(f"chunk_steps must be a positive integer, got {self.chunk_steps!r}")
        if self.min_interval is not None and not (math.isfinite(self.min_interval) and self.min_interval >= 0):
            raise ValueError(f"min_interval must be a finite number >= 0 seconds, got {self.min_interval!r}")


@dataclass(frozen=True, eq=False)
class JumpRows:
    """V of the firing agents' component just before and after each jump.

    One row per (jump, component containing a firing agent).
    """

    t: np.ndarray
    j: np.ndarray
    phase: np.ndarray
    comp: np.ndarray          # component index within the phase
    fired: np.ndarray         # 0-based firing agents of all rows, row after row
    fired_start: np.ndarray   # row r's agents are fired[fired_start[r]:fired_start[r + 1]]
    V_before: np.ndarray
    V_after: np.ndarray
    predicted: np.ndarray     # theta1 * sum (fbar_i - f_i(t-)) over the firing agents
    x_before: np.ndarray      # per jump (not per row): the states on both sides
    x_after: np.ndarray
    jt: np.ndarray            # per jump: time and hybrid index
    jj: np.ndarray

    @property
    def size(self) -> int:
        return int(self.t.size)

    def agents(self, r: int) -> tuple:
        """The 0-based firing agents of row ``r``."""
        return tuple(int(a) for a in self.fired[self.fired_start[r]:self.fired_start[r + 1]])

    @property
    def first_agent(self) -> np.ndarray:
        return self.fired[self.fired_start[:-1]]


@dataclass(frozen=True, eq=False)
class Context:
    """Inputs shared by all checks of one run or chunk (the pointwise links are already folded into
    ``links``, one :class:`~.links.LinkAccumulator` per phase, and ``jump_links``)."""

    sol: object
    cl: object
    settings: VerifySettings
    constants: tuple          # [phase][component] ComponentConstants
    samples: tuple            # [phase] PhaseSamples
    jumps: JumpRows
    links: list
    jump_links: object


def build_context(sol, cl, settings: VerifySettings, consts: tuple | None = None, accumulators=None) -> Context:
    """Sample the solution (a whole run or one chunk of it), evaluate everything the checks need and fold
    the pointwise links into ``accumulators`` (``(flow per phase, jumps)``; fresh ones when None)."""
    from .kernel import check_kernel
    if consts is None:
        consts = proof_constants(cl.scenario, cl.components, theta1=settings.theta1, theta2=settings.theta2)
    kernel = check_kernel(cl)
    flows, jumps = accumulators if accumulators is not None else kernel.accumulators()
    samples = sample_phases(sol, cl, consts, settings.nodes, kernel, flows, settings.tolerance)
    rows = _jump_rows(sol, cl, consts, kernel, jumps, settings.tolerance)
    return Context(sol, cl, settings, consts, samples, rows, flows, jumps)


def phases_at(layout, t) -> np.ndarray:
    """``layout.phase_at`` of every time in ``t`` at once: one sorted search instead of a call per jump.

    The rule of :func:`etdac.model.layout.phase_index` (right-continuous
    phases, times before the first start in phase 0) on an array.
    """
    starts = np.asarray(layout.phase_starts, dtype=float)
    return np.maximum(np.searchsorted(starts, np.asarray(t, dtype=float), side="right") - 1, 0).astype(np.int64)


def _jump_rows(sol, cl, consts, kernel, acc, tol) -> JumpRows:
    """Evaluate the states on both sides of every jump (V; the invariants folded into ``acc``)."""
    lay = cl.layout
    log = event_log(sol.jumps)
    m = len(log)
    fbar = np.asarray(cl.scenario.parameters.fbar)
    root_tol = float(sol.settings.events.root_tol)
    jt, jj = np.asarray(log.t, dtype=float), log.hybrid_j()
    # the loops keep what a jump changed; both sides come from the dense output at t plus that change
    from ..integrators.jumpstates import jump_states
    xb, xa = jump_states(sol, log)
    br = np.maximum(np.asarray(log.bracket, dtype=float), root_tol)
    phase = phases_at(lay, jt)
    ncomp = max(len(c) for c in cl.components)
    Vb, Va = np.zeros((m, ncomp)), np.zeros((m, ncomp))
    comp_of = np.zeros((len(cl.components), lay.n_agents), dtype=np.int64)
    th1_of = np.zeros((len(cl.components), ncomp))
    for k, comps in enumerate(cl.components):
        for ci, comp in enumerate(comps):
            comp_of[k, list(comp)] = ci
            th1_of[k, ci] = consts[k][ci].theta1
    for k in np.unique(phase):
        s = phase == k
        nc, c = len(cl.components[k]), consts[k]
        # a mechanism other than the paper's law has no V (its kernel exports none): V stays 0, unread
        before = kernel.evaluate(int(k), 1, jt[s], xb[s], jj[s] - 1, br[s], cl.p_value, c, tol, acc)
        after = kernel.evaluate(int(k), 1, jt[s], xa[s], jj[s], br[s], cl.p_value, c, tol, acc)
        if "V" in before:
            Vb[s, :nc], Va[s, :nc] = before["V"], after["V"]
    # one row per (jump, component of a firing agent), in jump order then component order
    n_g = np.diff(log.offsets).astype(np.int64)
    g = np.asarray(log.guards[log.offsets[0]:log.offsets[-1]], dtype=np.int64)
    rec = np.repeat(np.arange(m), n_g)
    ci = comp_of[phase[rec], g]
    order = np.lexsort((ci, rec))                     # stable: agents keep their guard order inside a row
    rec, ci, g = rec[order], ci[order], g[order]
    new = np.r_[True, (np.diff(rec) != 0) | (np.diff(ci) != 0)] if rec.size else np.zeros(0, dtype=bool)
    start = np.flatnonzero(new)
    row_of = np.cumsum(new) - 1
    rr, rc = rec[start], ci[start]
    reset = np.zeros(start.size)
    np.add.at(reset, row_of, fbar[g] - xb[rec, lay.f.start + g])
    return JumpRows(jt[rr], jj[rr], phase[rr], rc, g, np.r_[start, g.size], Vb[rr, rc], Va[rr, rc],
                    th1_of[phase[rr], rc] * reset, xb, xa, jt, jj)
