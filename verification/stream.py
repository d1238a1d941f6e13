"""Streaming verification: every check consumes a run chunk by chunk and keeps running reductions.

A :class:`StreamVerifier` is fed consecutive pieces of one run (segments of a
running simulation, :func:`etdac.integrators.segments.simulate_segments`, or
chunks of a stored one, :func:`~etdac.integrators.segments.chunks`).  For each
piece it evaluates the dense output at the Gauss-Lobatto nodes of every step,
reduces every check's links to their worst point, count and integrals, adds
the piece to the window statistics, and drops it.  Memory is bounded by the
largest piece plus the per-window rows: it does not grow with the horizon.
:func:`~etdac.verification.verify` on a stored run is this same verifier fed
with chunks, so the stored and the streamed path share every line of the
checks' mathematics.

Pieces without dense output (``Record.EVENTS``, ``--backend async``) feed the
event log and the grid samples only: the windowed evidence, Table 2's observed
columns, ``thm2.uniform_over_time`` and the limit verdicts run; the checks that
need V at every step's nodes, or the sups of ``|e_i|`` along every interval
(``thm2.min_interval_bound``), report that they were not run and why.
"""

from __future__ import annotations

import threading
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from ..integrators.budget import ended
from ..integrators.solution import EventLog
from .asymptotic import convergence, gain_convergence, judged_windows, uniform_over_time
from .constants import CONNECTIVITY_NOTE, proof_constants
from .context import VerifySettings, build_context
from .ids import PROOF_STEP_IDS
from .invariants import Invariants
from .kernel import check_kernel
from .links import merge_rows
from .mechanism_checks import DECLARED_ATOL_RULE, fixed_gain_links, invariants_claim, not_applicable
from .proof import PROOF_STEPS
from .report import RunCoverage, VerificationReport
from .result import CheckResult, Link, LinkKind, LinkPool, Status
from .theorem1 import IntegratedBound, JumpNonincrease, ProofStep
from .theorem2 import MinInterval, active_pairs, firings, required_min_interval
from .trend import TrendRule
from .windows import WindowAccumulator, feed_context, feed_grid

#: Why a check that needs V at the step nodes did not run on an event-log run.
NOT_RUN = ("not run: the run kept only its event log and grid samples (Record.EVENTS or --backend async), and this "
           "check needs V and its derivative at every step's nodes; simulate with record = dense or verify in "
           "streaming mode (etdac verify SCENARIO.toml, etdac simulate --verify)")


#: Why thm2.min_interval_bound is not judged on an event-log run.
GRID_SUPS = ("not run: low_i needs the sups of |e_i| and c_ij along every inter-event interval, and |e_i| peaks "
             "just before the broadcast; grid samples miss that peak, so they under-estimate the sups, over-estimate "
             "low_i and would report violations that are not there. Table 2's min_i and total_i are exact (event "
             "log); its low_i and the windows' low_i^W are grid estimates. thm2.uniform_over_time needs only the "
             "event log and is judged.")


@dataclass(frozen=True, eq=False)
class ScenarioLoop:
    """What the event-log checks read from a closed loop, made from the scenario alone.

    Event-log runs (``Record.EVENTS`` stored, ``--backend async``) need the
    layout, the components and ``x_tilde``, ``e`` at the grid samples (NumPy,
    :func:`~etdac.model.outputs_numpy.numpy_outputs`, equal to the CasADi
    outputs to round-off); building the global CasADi closed loop for them
    cost more than the simulation on large networks (11 s for 1 000 agents).
    A piece with dense output needs the real :class:`ClosedLoop`.
    """

    scenario: object

    @property
    def layout(self):
        return self.scenario.layout

    @property
    def components(self) -> tuple:
        return tuple(self.scenario.layout.components(k) for k in range(len(self.scenario.phases)))

    def evaluate_outputs(self, phase: int, t, X) -> dict:
        from ..model.outputs_numpy import numpy_outputs
        return numpy_outputs(self.scenario, phase, t, X, ("xtilde", "e"))


def jump_monotone_links(ctx) -> list:
    """``c_hat`` unchanged by a jump (eq. 9 holds only during flows; the jump map must leave it)."""
    lay, tol, J = ctx.cl.layout, ctx.settings.tolerance, ctx.jumps
    if not J.jt.size:
        return []
    b, a = J.x_before[:, lay.c_hat], J.x_after[:, lay.c_hat]
    return [Link("c_hat unchanged by a jump", -np.abs(a - b).max(1), np.abs(b).max(1), J.jt, J.jj,
                 tolerance=tol, kind=LinkKind.EQUALITY)]


class StreamVerifier:
    """Checks of Theorems 1 and 2 on a run fed piece by piece.

    Parameters
    ----------
    closed_loop : ClosedLoop
    settings : VerifySettings, optional

    Examples
    --------
    >>> v = StreamVerifier(cl)                                    # doctest: +SKIP
    >>> for seg in simulate_segments(cl.system, solver_settings): # doctest: +SKIP
    ...     v.feed(seg)
    >>> report = v.report()                                       # doctest: +SKIP
    """

    def __init__(self, closed_loop, settings: VerifySettings | None = None) -> None:
        self.cl = cl = closed_loop
        self.settings = s = settings or VerifySettings()
        self.consts = proof_constants(cl.scenario, cl.components, theta1=s.theta1, theta2=s.theta2)
        t0 = float(cl.scenario.phases[0].start)
        self.flow_links, self.jump_links = [], None   # the generated kernel's, built at the first dense piece
        self._lock = threading.Lock()
        self.flow = ProofStep(None, s)
        self.jumps = JumpNonincrease(s)
        self.integrated = IntegratedBound(s, self.consts)
        self.proof = {cid: ProofStep(cid, s) for cid in PROOF_STEP_IDS}
        self.invariants = Invariants(s)
        self.monotone = LinkPool()        # the jump side; the flow side is in the kernel's accumulators
        self.min_interval = MinInterval(cl, s, t0)
        self.windows = WindowAccumulator(cl, s.window_s, t0)
        self.act = active_pairs(cl)
        self.mech = cl.scenario.mechanism
        self.mech_loop = None     # a mechanism's invariants on grid samples need the CasADi closed loop
        self.mech_pool = LinkPool()   # thm1.invariants checked in NumPy (fixed gains)
        self.dense = None
        self.grid_points = 0
        self.end_reason = ""
        self.run = {"t_end": t0, "termination": None, "complete": False, "steps": 0, "jumps": 0, "pieces": 0}

    def _kernel(self):
        """The check kernel of the closed loop and this verifier's accumulators (made once, under a lock:
        :meth:`prepare` may run in another thread)."""
        with self._lock:
            kernel = check_kernel(self.cl)
            if self.jump_links is None:
                self.flow_links, self.jump_links = kernel.accumulators()
        return kernel

    def prepare(self, piece):
        """What :meth:`feed` computes from ``piece`` alone, or None: safe to call in another thread.

        The generated kernel's evaluation of every node and jump state
        (:func:`~.context.build_context`, most of a piece's cost, without the
        interpreter lock) folded into fresh accumulator rows, and the piece's
        firings.  :meth:`feed` merges the rows into the running ones in feeding
        order (:func:`~.links.merge_rows`, the same rows as one pass, bit for
        bit), so the results do not depend on whether, or where, a piece was
        prepared.  None for pieces without dense output and for the CasADi-VM
        kernel (its summaries are merged inline by :meth:`feed`).
        """
        if not piece.has_dense or isinstance(self.cl, ScenarioLoop):
            return None
        kernel = self._kernel()
        if kernel.lib is None:
            return None
        ctx = build_context(piece, self.cl, self.settings, self.consts, kernel.accumulators())
        return ctx, firings(piece)

    def feed(self, piece, prepared=None) -> None:
        """Add the next piece of the run (a HybridSolution covering the next time span); ``prepared`` is
        :meth:`prepare` of the same piece (computed inline when None)."""
        dense = bool(piece.has_dense)
        if self.dense is None:
            self.dense = dense
        elif self.dense != dense:
            raise ValueError("all pieces of a run must have dense output, or none")
        if dense:
            if isinstance(self.cl, ScenarioLoop):
                raise ValueError("a run with dense output is verified against its ClosedLoop (build_closed_loop)")
            self._feed_dense(piece, prepared)
        else:
            self._feed_events(piece)
        r = self.run
        r["t_end"], r["termination"] = float(piece.t_end), piece.termination.value
        r["complete"] = piece.termination.success
        self.end_reason = ended(piece)
        r["steps"] += int(piece.n_steps)
        r["jumps"] += len(piece.jumps)
        r["pieces"] += 1

    def _feed_dense(self, piece, prepared) -> None:
        self._kernel()
        if prepared is None:
            ctx = build_context(piece, self.cl, self.settings, self.consts, (self.flow_links, self.jump_links))
            fired = firings(piece)
        else:
            ctx, fired = prepared
            for mine, fresh in zip([*self.flow_links, self.jump_links], [*ctx.links, ctx.jump_links]):
                merge_rows(mine.rows, fresh.rows)   # the piece's points come after all fed so far
                mine.points += fresh.points
        if self.mech.is_paper:
            self.jumps.update(ctx)
            self.integrated.update(ctx)
        else:
            for ps in ctx.samples:
                self.mech_pool.add(fixed_gain_links(self.cl, ps.t, ps.j, ps.x, self.settings.tolerance))
            J = ctx.jumps
            for X, jj in ((J.x_before, J.jj - 1), (J.x_after, J.jj)):
                self.mech_pool.add(fixed_gain_links(self.cl, J.jt, jj, X, self.settings.tolerance))
        self.monotone.add(jump_monotone_links(ctx), int(ctx.jumps.jt.size))
        self.min_interval.update(ctx, fired)
        feed_context(self.windows, ctx, self.act)
        self.windows.add_events(fired[0], fired[1])

    def _feed_events(self, piece) -> None:
        log = piece.jumps
        j0 = self.min_interval.j_end
        if isinstance(log, EventLog):
            owner = np.repeat(np.arange(len(log)), np.diff(log.offsets))
            fa, ft = log.guards.astype(int), log.t[owner]
            fired = (fa, ft, j0 + owner + 1, log.bracket[owner])
        else:
            fa, ft, fj, fb = firings(piece)
            fired = (fa, ft, fj + j0, fb)
        dt = float(piece.settings.recording.sample_dt or 0.0)
        lay = self.cl.layout
        t, X = piece.samples_t, piece.samples_x
        self.grid_points += int(t.size)
        if t.size:
            if dt <= 0:
                raise ValueError("an event-log piece needs grid samples (sample_dt) for the windowed evidence")
            feed_grid(self.windows, piece, self.act, dt)
            phase = np.array([self.cl.layout.phase_at(float(v)) for v in t])
            e_sup = np.zeros((t.size, lay.n_agents))
            for k in np.unique(phase):
                m = phase == k
                e_sup[m] = np.abs(self.cl.evaluate_outputs(int(k), t[m], X[m])["e"])
            self.min_interval.update_arrays(t, phase, e_sup, X[:, lay.c], fired, float(piece.t_end),
                                            j0 + len(log))
            if not self.mech.is_paper:
                self._grid_invariants(piece, t, X, phase, fired, j0)
        else:
            self.min_interval.update_arrays(np.zeros(0), np.zeros(0, dtype=int), np.zeros((0, lay.n_agents)),
                                            np.zeros((0, 2 * lay.n_edges)), fired, float(piece.t_end), j0 + len(log))
        self.windows.add_events(fa, ft)

    def _grid_invariants(self, piece, t, X, phase, fired, j0: int) -> None:
        """A mechanism's ``thm1.invariants`` at the grid samples of an event-log piece (its kernel's flow side)."""
        if self.mech_loop is None:
            from ..model.closed_loop import build_closed_loop
            cl = self.cl if not isinstance(self.cl, ScenarioLoop) else build_closed_loop(self.cl.scenario)
            self.mech_loop = cl
            self.flow_links, self.jump_links = check_kernel(cl).accumulators()
        cl, kernel = self.mech_loop, check_kernel(self.mech_loop)
        ft, fj = fired[1], fired[2]
        order = np.argsort(ft, kind="stable")
        at = np.searchsorted(ft[order], t, side="right")       # broadcasts at or before each sample
        j = fj[order][np.maximum(at - 1, 0)] if ft.size else np.zeros(t.size, dtype=int)
        j = np.where(at > 0, j, j0)
        root_tol = float(piece.settings.events.root_tol)
        for k in np.unique(phase):
            m = phase == k
            kernel.evaluate(int(k), 0, t[m], X[m], j[m], root_tol, cl.p_value, self.consts[int(k)],
                            self.settings.tolerance, self.flow_links[int(k)])
        self.mech_pool.add(fixed_gain_links(cl, t, j, X, self.settings.tolerance))

    # -- results ------------------------------------------------------------------------------------
    def window_series(self):
        return self.windows.finish(self.run["t_end"], self.cl.layout.pairs)

    def report(self) -> VerificationReport:
        """The report over everything fed so far."""
        s, cl = self.settings, self.cl
        ws = self.window_series()
        par = cl.scenario.parameters
        rule_h = s.horizon_mu2 / par.mu2
        switch = float(cl.scenario.phases[-1].start)
        sel = judged_windows(ws, switch, s.window_s if s.transient_s is None else s.transient_s)
        rows, mi = self.min_interval.result()
        comps = cl.components
        mech = self.mech
        if not mech.is_paper:
            checks = [not_applicable(cid, claim, eq, mech.not_applicable(cid)) for cid, (claim, eq) in PAPER_ONLY]
            checks += [not_applicable(cid, PROOF_STEPS[cid][0], PROOF_STEPS[cid][1], mech.not_applicable(cid))
                       for cid in PROOF_STEP_IDS]
        elif self.dense:
            checks = [self.flow.result(self.flow_links, comps), self.jumps.result(), self.integrated.result(cl)]
            checks += [acc.result(self.flow_links, comps) for acc in self.proof.values()]
        else:
            checks = [_not_run("thm1.flow_inequality", "during flows dV/dt <= -gamma ||x_tilde||^2 + mu_bar1 "
                               "exp(-mu2 t)", "(26)"),
                      _not_run("thm1.jump_nonincrease", "V does not increase at any event", "(12), (13b), (27)"),
                      _not_run("thm1.integrated_bound", "V(t) + gamma int ||x_tilde||^2 <= V(0) + mu_bar1/mu2",
                               "(27)")]
            checks += [_not_run(cid, PROOF_STEPS[cid][0], PROOF_STEPS[cid][1]) for cid in PROOF_STEP_IDS]
        checks.append(convergence(ws, cl, TrendRule(s.convergence_band, rule_h, s.confidence), sel))
        gap_band = s.gain_band * float(np.nanmax(ws.c_hat_max)) if np.isfinite(ws.c_hat_max).any() else s.gain_band
        monotone = self.monotone.copy()
        for acc in self.flow_links:
            monotone.add_summaries(acc.summaries("monotone"), acc.points)
        checks.append(gain_convergence(ws, cl, TrendRule(gap_band, rule_h, s.confidence), sel, monotone))
        invariants = LinkPool() if mech.is_paper else self.mech_pool.copy()
        for acc in [*self.flow_links, self.jump_links] if self.dense or not mech.is_paper else []:
            if acc is not None:
                invariants.add_summaries(acc.summaries("thm1.invariants"), acc.points)
        if not mech.is_paper:
            checks.append(self.invariants.result(invariants, invariants_claim(mech), DECLARED_ATOL_RULE))
        else:
            checks.append(self.invariants.result(invariants) if self.dense else
                          _not_run("thm1.invariants", "c_ij = c_ji, c >= c_hat >= 1, 0 <= f <= fbar, sum u = 0",
                                   "Section III-C"))
        if not self.dense:
            mi = CheckResult(mi.id, mi.claim, mi.equation, Status.INCONCLUSIVE, None, None, 0, mi.tolerance,
                             {"not_run": True, "observed": mi.details}, GRID_SUPS)
        checks.append(mi)
        checks.append(uniform_over_time(ws, cl, TrendRule(s.convergence_band, rule_h, s.confidence), sel))
        if s.min_interval is not None:
            checks.append(required_min_interval(None, rows, s.min_interval))
        checks.append(run_complete(self.run, float(cl.scenario.t_final), self.end_reason))
        # a check the mechanism says does not apply (the paper's V, its bound (33), a limit of constant
        # gains, intervals of a run without events) is reported so, with the reason, whatever was computed
        checks = [c if not mech.not_applicable(c.id) or c.status is Status.NOT_APPLICABLE
                  else not_applicable(c.id, c.claim, c.equation, mech.not_applicable(c.id)) for c in checks]
        notes = [CONNECTIVITY_NOTE]
        if self.run["termination"] is not None and not self.run["complete"]:
            notes.append(f"the run did not reach t_final ({self.run['termination']}); checks cover "
                         f"[0, {self.run['t_end']:g}]")
        if any(not c.theta_admissible for phase in self.consts for c in phase):
            notes.append("theta1/theta2 were overridden below 1 + 2 eps_bar / 2 + 6 eps_bar: the proof's "
                         "requirement fails")
        if not self.dense and mech.is_paper:
            notes.append(NOT_RUN)
        if not mech.is_paper:
            notes.append(f"mechanism {mech.id}: {mech.summary}; the checks of the paper's V and bound (33) are "
                         "not applicable (each says why)")
        return VerificationReport(tuple(checks), self.consts, rows, cl.scenario.to_dict(), RunCoverage(**self.run),
                                  tuple(notes), _settings_dict(s), ws)


#: The checks of the paper's V and bound (33) besides the proof steps, with their claims (reported as not
#: applicable for another mechanism).
PAPER_ONLY = (("thm1.flow_inequality", ("during flows dV/dt <= -gamma ||x_tilde||^2 + mu_bar1 exp(-mu2 t)", "(26)")),
              ("thm1.jump_nonincrease", ("V does not increase at any event", "(12), (13b), (27)")),
              ("thm1.integrated_bound", ("V(t) + gamma int ||x_tilde||^2 <= V(0) + mu_bar1/mu2", "(27)")))


def run_complete(run: dict, t_final: float, why: str = "") -> CheckResult:
    """``run.complete``: the run reached ``t_final`` (a default required check).

    Every other check covers only ``[0, t_end]``; a run stopped by a budget or
    an event storm may pass them all, so CI must learn that it is short.  The
    margin is ``t_end - t_final`` [s] (0 for a complete run).
    """
    term, t_end = run["termination"], float(run["t_end"])
    ok = term is not None and run["complete"]
    reason = "" if ok else ("nothing was verified" if term is None else
                            f"the run ended at t = {t_end:g} s before t_final = {t_final:g} s: {why or term}")
    return CheckResult("run.complete", "the run reached t_final", "-", Status.PASS if ok else Status.FAIL,
                       t_end - t_final, None, 1, {}, {"t_end": t_end, "t_final": t_final, "termination": term},
                       reason)


def _not_run(cid: str, claim: str, equation: str) -> CheckResult:
    return CheckResult(cid, claim, equation, Status.INCONCLUSIVE, None, None, 0, {}, {"not_run": True}, NOT_RUN)


def _with_note(r: CheckResult, note: str) -> CheckResult:
    return CheckResult(r.id, r.claim, r.equation, r.status, r.margin, r.where, r.points, r.tolerance,
                       {**r.details, "note": note}, r.reason)


def _settings_dict(s: VerifySettings) -> dict:
    import dataclasses
    d = {f.name: getattr(s, f.name) for f in dataclasses.fields(s) if f.name != "tolerance"}
    d["tolerance"] = s.tolerance.to_dict()
    return d


def verify_stream(closed_loop, solver_settings=None, settings: VerifySettings | None = None, *,
                  segment: float = 1.0, on_piece=None, progress=None) -> VerificationReport:
    """Simulate ``closed_loop`` and verify it in one pass, segment by segment (compiled loop).

    Parameters
    ----------
    closed_loop : ClosedLoop
    solver_settings : SolverSettings, optional
    settings : VerifySettings, optional
    segment : float
        Segment length in seconds: where the output is cut (:mod:`etdac.integrators.segments`), never the steps.
    on_piece : callable, optional
        Called with every segment (a HybridSolution) before it is dropped, e.g. to write its events.
    progress : callable, optional

    Returns
    -------
    VerificationReport
    """
    from ..integrators.segments import simulate_segments
    from ..integrators.settings import SolverSettings
    v = StreamVerifier(closed_loop, settings)
    feed_pieces(v, simulate_segments(closed_loop.system, solver_settings or SolverSettings(), segment,
                                     progress=progress), on_piece)
    return v.report()


def feed_pieces(verifier: StreamVerifier, pieces, on_piece=None, *, ahead: bool = True) -> None:
    """Feed ``pieces`` in order, each one's :meth:`~StreamVerifier.prepare` a piece ahead in a worker thread.

    While the main thread runs the checks' reductions of piece k (Python,
    holding the interpreter lock), the worker evaluates the kernel over
    piece k + 1 (C, without it), so both cores work even when the loop's own
    thread waits.  The results equal feeding each piece inline, bit for bit
    (``ahead=False``; tests/test_stream_exact.py compares the two).  ``on_piece``
    is called with every piece after it was fed.
    """
    def fed(piece, prepared) -> None:
        verifier.feed(piece, prepared)
        if on_piece is not None:
            on_piece(piece)
    if not ahead:
        for piece in pieces:
            fed(piece, None)
        return
    with ThreadPoolExecutor(1, thread_name_prefix="etdac-prepare") as pool:
        waiting = None
        for piece in pieces:
            job = pool.submit(verifier.prepare, piece)
            if waiting is not None:
                fed(waiting[0], waiting[1].result())
            waiting = (piece, job)
        if waiting is not None:
            fed(waiting[0], waiting[1].result())
