"""The memory a run's recording takes: the messages of a budget termination, and the estimate before integrating.

Budgets are in bytes (``--max-memory SIZE``, binary units: ``4G`` = 4 GiB);
the integrators' own result may take a quarter of it
(:attr:`~.settings.Budgets.result_bytes`).
"""

from __future__ import annotations

from dataclasses import dataclass

from .settings import Record, SolverSettings
from .solution import Termination


def size_text(nbytes: float) -> str:
    """A byte count as people read it, in the binary units ``--max-memory`` takes (``4G`` = 4 GiB): ``"412 MiB"``."""
    for unit, scale in (("TiB", 2.0 ** 40), ("GiB", 2.0 ** 30), ("MiB", 2.0 ** 20), ("KiB", 2.0 ** 10)):
        if nbytes >= scale:
            return f"{nbytes / scale:.3g} {unit}"
    return f"{nbytes:.0f} B"


def ended(sol) -> str:
    """Why the run ``sol`` (a HybridSolution) ended, in one line (:func:`termination_message`)."""
    return termination_message(sol.termination, sol.settings, sol.t_end)


def termination_message(termination: Termination, settings: SolverSettings, t_end: float) -> str:
    """Why a run ended, in one line with the sizes and the option that changes them.

    The :class:`Termination` values are fixed texts; a run that hit a budget
    also says at what time, how large the budget was, and what to change
    (``--max-memory``, ``--max-steps``, ``--record events``).
    """
    if termination is Termination.MEMORY_BUDGET:
        b = settings.budgets
        twice = f"{2 * b.max_memory >> 30}G" if 2 * b.max_memory >= 1 << 30 else f"{max(2 * b.max_memory >> 20, 1)}M"
        alt = ("" if settings.recording.record is Record.EVENTS else
               ", or keep only the event log (--record events; verified while it runs with --verify)")
        return (f"memory budget exhausted at t = {t_end:g} s: the recorded result "
                f"({settings.recording.record.value}) reached its share {size_text(b.result_bytes)} of --max-memory "
                f"{size_text(b.max_memory)}; raise --max-memory (e.g. --max-memory {twice})"
                + alt)
    if termination is Termination.MAX_STEPS:
        return (f"step budget exhausted at t = {t_end:g} s: {settings.budgets.max_steps} step attempts "
                f"(raise it with --max-steps)")
    return termination.value


#: Simulated seconds of the probe that measures a run's step and event rates before it is integrated:
#: at most this, and at most :data:`PROBE_FRACTION` of the horizon.
PROBE_S = 1.0
PROBE_FRACTION = 0.1
#: The probe's rates are multiplied by this.  The paper scenario's event rate grows with time (Theorem 2's
#: bound is not uniform): jumps per s were 628 over [0, 1] s, 732 over [0, 20] s and 1 371 over [80, 100] s,
#: so a 1 s probe under-estimates a 100 s run's steps and jumps by ~1.7x (measured), and twice the probe's
#: rate covers it.
GROWTH = 2.0


def capacity(rows: float, row_bytes: float) -> float:
    """Rows the C tables reserve to hold ``rows`` (buffers.h ``next_cap``: ~1 MB first, then doubling)."""
    cap = max(16, int((1 << 20) / row_bytes)) if row_bytes > 1024 else 1024
    while cap < rows:
        cap *= 2
    return float(cap)


@dataclass(frozen=True)
class RecordingEstimate:
    """What a run's recording will take, estimated before integrating it (:func:`estimate_recording`).

    Attributes
    ----------
    probe_s : float
        Simulated seconds of the probe.
    steps_per_s, jumps_per_s, firings_per_s : float
        The probe's rates times :data:`GROWTH`.
    horizon : float
        Seconds the run covers.
    dense_bytes, events_bytes : float
        Bytes of the C tables with dense output (every step's ``y0`` and interpolant, ``8 (4 + n (d + 1))
        + n_modes`` bytes, 40 bytes per jump, 8 per firing and 16 per changed entry, two per firing) and
        with the event log only (32 bytes per jump, 8 per firing), each with the tables' doubling; plus
        the grid samples (``8 (2 + n)`` bytes each) when ``sample_dt`` is set.
    """

    probe_s: float
    steps_per_s: float
    jumps_per_s: float
    firings_per_s: float
    horizon: float
    dense_bytes: float
    events_bytes: float

    def line(self, budget: float) -> str:
        """One line: the estimate, how it was made, against ``budget`` bytes."""
        n = lambda v: f"{v:,.0f}".replace(",", " ")  # noqa: E731
        return (f"the dense output would take ~{size_text(self.dense_bytes)} (estimated from a {self.probe_s:g} s "
                f"probe: {n(self.steps_per_s)} steps/s and {n(self.jumps_per_s)} events/s, x{GROWTH:g} for the "
                f"rate's growth, over {self.horizon:g} s), the event log ~{size_text(self.events_bytes)}; the result "
                f"may take {size_text(budget)}, a quarter of --max-memory")


def estimate_recording(system, settings: SolverSettings) -> RecordingEstimate:
    """Estimate the recording of ``system``'s run from a short probe with the compiled loop.

    The probe simulates ``min(PROBE_S, PROBE_FRACTION * horizon)`` seconds
    from the initial state with the event log only (no dense output, no
    samples) and the run's own step bound, and counts steps, jumps and
    firings; the rates times :data:`GROWTH` times the horizon give the
    rows, and the rows the bytes (with the C tables' capacity rule).
    """
    import dataclasses

    from .hybrid import simulate
    from .settings import Backend, Recording
    t0, t1 = float(system.t0), float(system.t_final)
    horizon = t1 - t0
    probe = min(PROBE_S, PROBE_FRACTION * horizon)
    short = dataclasses.replace(system, t_final=t0 + probe)
    steps = dataclasses.replace(settings.steps, max_step=settings.step_limit(system))   # the run's, not the probe's
    ps = dataclasses.replace(settings, backend=Backend.NATIVE, steps=steps, recording=Recording(Record.EVENTS))
    st = simulate(short, ps).stats
    rate = lambda n: GROWTH * n / probe  # noqa: E731
    steps_s, jumps_s, fired_s = rate(st.steps), rate(st.jumps), rate(st.guard_firings)   # accepted steps are kept
    nx, nd, nm = system.n_state, settings.tableau.dense.shape[1], system.n_modes
    N, K, F = steps_s * horizon, jumps_s * horizon, fired_s * horizon
    step_row = 8.0 * (4 + nx * (1 + nd)) + max(nm, 1)
    events = capacity(K, 32.0) * 32.0 + capacity(F, 8.0) * 8.0
    # with dense output a jump row also holds where its changes start, and each change (2 a firing) 16 bytes
    dense = (capacity(N, step_row) * step_row + capacity(K, 40.0) * 40.0 + capacity(F, 8.0) * 8.0
             + capacity(2 * F, 16.0) * 16.0)
    dt = settings.recording.sample_dt
    samples = (horizon / dt) * 8.0 * (2 + nx) if dt else 0.0
    return RecordingEstimate(probe, steps_s, jumps_s, fired_s, horizon, dense + samples, events + samples)
