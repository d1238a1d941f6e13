"""``verify(solution, closed_loop)``: run every check of Theorems 1 and 2 on one run."""

from __future__ import annotations

import dataclasses

from ..model.errors import InputError
from . import asymptotic, invariants, theorem1, theorem2
from .constants import CONNECTIVITY_NOTE
from .context import VerifySettings, build_context
from .proof import PROOF_STEPS
from .report import VerificationReport


def verify(solution, closed_loop, *, settings: VerifySettings | None = None, **options) -> VerificationReport:
    """Check the claims of Theorems 1 and 2 and every step of their proofs on a run.

    Parameters
    ----------
    solution : HybridSolution
        From ``etdac.integrators.hybrid.simulate(closed_loop.system)``.
    closed_loop : ClosedLoop
        The closed loop the solution belongs to.
    settings : VerifySettings, optional
    **options
        Fields of :class:`VerifySettings` (``theta1``, ``theta2``, ``tolerance``,
        ``nodes``, ``convergence_band``, ``gain_band``, ``window``, ``min_interval``),
        overriding ``settings``.

    Returns
    -------
    VerificationReport

    Notes
    -----
    Checks, in order: ``thm1.flow_inequality`` (26), ``thm1.jump_nonincrease``,
    ``thm1.integrated_bound`` (27), ``proof.eq17`` ... ``proof.eq25``,
    ``thm1.convergence``, ``thm1.gain_convergence``, ``thm1.invariants``,
    ``thm2.min_interval_bound`` (33, Table 2) and, with ``min_interval``,
    ``user.min_interval``.
    """
    settings = dataclasses.replace(settings or VerifySettings(), **options)
    if not solution.has_dense:
        raise InputError("solver.record", "this run kept only its event log, and the checks need the dense "
                         "output of every step", "simulate with record = dense (the default)")
    if solution.y0.shape[1] != closed_loop.layout.size:
        raise ValueError("the solution's state does not match the closed loop's layout")
    ctx = build_context(solution, closed_loop, settings)
    checks = [theorem1.flow_inequality(ctx), theorem1.jump_nonincrease(ctx), theorem1.integrated_bound(ctx)]
    checks += [theorem1.proof_step(ctx, cid) for cid in PROOF_STEPS]
    checks += [asymptotic.convergence(ctx), asymptotic.gain_convergence(ctx), invariants.invariants(ctx)]
    rows, links = theorem2.table2(ctx)
    checks.append(theorem2.min_interval_bound(ctx, rows, links))
    if settings.min_interval is not None:
        checks.append(theorem2.required_min_interval(ctx, rows, settings.min_interval))
    return VerificationReport(tuple(checks), ctx.constants, rows, closed_loop.scenario.to_dict(),
                              _run_info(solution), _notes(ctx, solution), _settings_dict(settings))


def _run_info(sol) -> dict:
    return {"t_end": sol.t_end, "termination": sol.termination.value, "complete": sol.termination.success,
            "steps": sol.n_steps, "jumps": len(sol.jumps)}


def _notes(ctx, sol) -> tuple:
    notes = [CONNECTIVITY_NOTE]
    if not sol.termination.success:
        notes.append(f"the run did not reach t_final ({sol.termination.value}); checks cover [0, {sol.t_end:g}]")
    if any(not c.theta_admissible for phase in ctx.constants for c in phase):
        notes.append("theta1/theta2 were overridden below 1 + 2 eps_bar / 2 + 6 eps_bar: the proof's requirement fails")
    return tuple(notes)


def _settings_dict(s: VerifySettings) -> dict:
    d = {f.name: getattr(s, f.name) for f in dataclasses.fields(s) if f.name != "tolerance"}
    d["tolerance"] = s.tolerance.to_dict()
    return d
