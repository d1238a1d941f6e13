"""``verify(solution, closed_loop)``: run every check of Theorems 1 and 2 on one run."""

from __future__ import annotations

import dataclasses

from .context import VerifySettings
from .report import VerificationReport
from .stream import StreamVerifier, feed_pieces, verify_stream

__all__ = ["verify", "verify_stream", "StreamVerifier"]


def verify(solution, closed_loop, *, settings: VerifySettings | None = None, **options) -> VerificationReport:
    """Check the claims of Theorems 1 and 2 and every step of their proofs on a stored run.

    Parameters
    ----------
    solution : HybridSolution
        From ``etdac.integrators.hybrid.simulate(closed_loop.system)``; with
        dense output every check runs, with only the event log and grid
        samples the windowed ones (see :mod:`.stream`).
    closed_loop : ClosedLoop or ScenarioLoop
        The closed loop the solution belongs to; for a run without dense
        output a :class:`~.stream.ScenarioLoop` of its scenario is enough (no CasADi model is built).
    settings : VerifySettings, optional
    **options
        Fields of :class:`VerifySettings` (``theta1``, ``theta2``, ``tolerance``,
        ``nodes``, ``convergence_band``, ``gain_band``, ``window_s``, ``min_interval``, ...),
        overriding ``settings``.

    Returns
    -------
    VerificationReport

    Notes
    -----
    The run is fed to a :class:`StreamVerifier` in chunks of
    ``settings.chunk_steps`` steps: the same code as streaming verification,
    and the results do not depend on the chunk size.  Checks, in order:
    ``thm1.flow_inequality`` (26), ``thm1.jump_nonincrease``,
    ``thm1.integrated_bound`` (27), ``proof.eq17`` ... ``proof.eq25``,
    ``thm1.convergence``, ``thm1.gain_convergence``, ``thm1.invariants``,
    ``thm2.min_interval_bound`` (33, Table 2), ``thm2.uniform_over_time`` and,
    with ``min_interval``, ``user.min_interval``.
    """
    settings = dataclasses.replace(settings or VerifySettings(), **options)
    if solution.has_dense and solution.y0.shape[1] != closed_loop.layout.size:
        raise ValueError("the solution's state does not match the closed loop's layout")
    v = StreamVerifier(closed_loop, settings)
    if solution.has_dense:
        from ..integrators.segments import chunks
        feed_pieces(v, chunks(solution, settings.chunk_steps))   # the next chunk's kernel in a worker thread
    else:
        v.feed(solution)
    return v.report()
