"""Everything the checks read: samples, proof terms, V at the jumps, settings."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .constants import proof_constants
from .result import Tolerance
from .samples import evaluate_all, sample_phases
from .terms import component_terms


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
    agents: tuple             # per row, the 0-based firing agents of that component
    V_before: np.ndarray
    V_after: np.ndarray
    predicted: np.ndarray     # theta1 * sum (fbar_i - f_i(t-)) over the firing agents
    x_before: np.ndarray      # per jump (not per row): states and df/dt on both sides
    x_after: np.ndarray
    fdot_before: np.ndarray
    fdot_after: np.ndarray
    jt: np.ndarray            # per jump: time and hybrid index
    jj: np.ndarray

    @property
    def size(self) -> int:
        return int(self.t.size)


@dataclass(frozen=True, eq=False)
class Context:
    """Inputs shared by all checks."""

    sol: object
    cl: object
    settings: VerifySettings
    constants: tuple          # [phase][component] ComponentConstants
    samples: tuple            # [phase] PhaseSamples
    terms: tuple              # [phase][component] ComponentTerms
    jumps: JumpRows


def build_context(sol, cl, settings: VerifySettings, consts: tuple | None = None) -> Context:
    """Sample the solution (a whole run or one chunk of it) and evaluate everything the checks need."""
    if consts is None:
        consts = proof_constants(cl.scenario, cl.components, theta1=settings.theta1, theta2=settings.theta2)
    samples = sample_phases(sol, cl, consts, settings.nodes)
    terms = tuple(tuple(component_terms(cl, ps, k, c) for k, c in enumerate(consts[ps.phase])) for ps in samples)
    return Context(sol, cl, settings, consts, samples, terms, _jump_rows(sol, cl, consts))


def _jump_rows(sol, cl, consts) -> JumpRows:
    rows = {k: [] for k in ("t", "j", "phase", "comp", "agents", "Vb", "Va", "pred")}
    fbar = np.asarray(cl.scenario.parameters.fbar)
    f_slice = cl.layout.f
    by_phase: dict = {}
    nx, n = cl.layout.size, cl.layout.n_agents
    xb_all = np.array([r.x_before for r in sol.jumps]).reshape(-1, nx)
    xa_all = np.array([r.x_after for r in sol.jumps]).reshape(-1, nx)
    fdb, fda = np.zeros((len(sol.jumps), n)), np.zeros((len(sol.jumps), n))
    index = {id(r): m for m, r in enumerate(sol.jumps)}
    for r in sol.jumps:
        by_phase.setdefault(cl.layout.phase_at(r.t), []).append(r)
    for k, recs in sorted(by_phase.items()):
        t = np.array([r.t for r in recs])
        th1 = np.array([c.theta1 for c in consts[k]])
        th2 = np.array([c.theta2 for c in consts[k]])
        rows_of = [index[id(r)] for r in recs]
        db = evaluate_all(cl, k, t, xb_all[rows_of], th1, th2)[1]
        da = evaluate_all(cl, k, t, xa_all[rows_of], th1, th2)[1]
        Vb, Va = db["V"], da["V"]
        fdb[rows_of], fda[rows_of] = db["fdot"], da["fdot"]
        for m, r in enumerate(recs):
            for ci, comp in enumerate(cl.components[k]):
                fired = tuple(g for g in r.guards if g in comp)
                if not fired:
                    continue
                f_before = r.x_before[f_slice][list(fired)]
                rows["t"].append(r.t), rows["j"].append(r.j), rows["phase"].append(k), rows["comp"].append(ci)
                rows["agents"].append(fired), rows["Vb"].append(Vb[m, ci]), rows["Va"].append(Va[m, ci])
                rows["pred"].append(consts[k][ci].theta1 * float((fbar[list(fired)] - f_before).sum()))
    arr = {k: np.asarray(v, dtype=float) for k, v in rows.items() if k != "agents"}
    return JumpRows(arr["t"], arr["j"].astype(int), arr["phase"].astype(int), arr["comp"].astype(int),
                    tuple(rows["agents"]), arr["Vb"], arr["Va"], arr["pred"], xb_all, xa_all, fdb, fda,
                    np.array([r.t for r in sol.jumps], dtype=float), np.array([r.j for r in sol.jumps], dtype=int))
