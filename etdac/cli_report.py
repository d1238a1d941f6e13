"""``etdac report DIR`` and ``etdac paper --out DIR``.

``report`` turns a run folder into a PDF (``etdac.reports``); ``paper`` runs
simulate -> verify -> report for the embedded paper scenario in one go.

Exit codes: 0 success (also ``--tex-only`` without TeX), 2 bad input or TeX
missing without ``--tex-only``, 1 internal failure (including a pdflatex
error on the generated document), and for ``paper`` 3 when a required check
of the verification fails (the report is still written).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .cli_common import _positive, add_set_option
from .model.errors import InputError

from .exitcodes import EXIT_INPUT, EXIT_INTERNAL, EXIT_OK, EXIT_REQUIRED


def _window(args: argparse.Namespace):
    from .reports.inputs import TimeWindow   # not the builder: paper checks it before it forks its long run
    start, end = args.window
    return TimeWindow(start, end)


def _add_report_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--tex-only", action="store_true", help="write the .tex and figures, do not compile")
    p.add_argument("--window", nargs=2, type=float, metavar=("START", "END"), default=(11.0, 12.0),
                   help="time window of the f_i figure in seconds (default 11 12, as the paper's Fig. 7)")


def add_parser(subparsers) -> None:
    """Register ``report`` and ``paper`` on an ``argparse`` subparsers object."""
    r = subparsers.add_parser("report", help="build the PDF report of a run folder",
                              description="Build the LaTeX/PDF report of a run folder (etdac simulate --out DIR; "
                                          "with verification.json from etdac verify DIR when present).")
    r.add_argument("dir", metavar="DIR", help="run folder written by etdac simulate")
    r.add_argument("--out", default=None, help="PDF to write (default DIR/report.pdf); the .tex goes next to it")
    _add_report_options(r)
    r.set_defaults(func=run_report)
    p = subparsers.add_parser("paper", help="simulate, verify and report a scenario (default: the paper's Section IV)",
                              description="Run simulate -> verify -> report in one go, on the embedded paper "
                                          "scenario or SCENARIO.toml, with the dense output verify needs.")
    p.add_argument("scenario", nargs="?", metavar="SCENARIO", help="scenario TOML file (default: the paper's)")
    p.add_argument("--out", required=True, help="output folder (run files, verification.json, report.pdf)")
    p.add_argument("--t-final", type=_positive("--t-final"), default=None, help="override the horizon [s] (default 20)")
    p.add_argument("--long-horizon", type=float, default=300.0, metavar="T",
                   help="also simulate the scenario over T seconds, verified in streaming mode, for the "
                        "report's 'Long horizon' section (default 300; 0 skips it)")
    p.add_argument("--quiet", action="store_true", help="no progress display and no backend line")
    p.add_argument("--force", action="store_true",
                   help="replace the complete run already in --out (its verification and report are replaced)")
    add_set_option(p)
    _add_report_options(p)
    p.set_defaults(func=run_paper)


def _report(run_dir: Path, out: Path | None, args: argparse.Namespace, before_long_horizon=None) -> int:
    import contextlib
    from .model.safefs import folder_lock
    from .reports import Outcome, ReportBuildError, ReportRequest, build_report
    request = ReportRequest(run_dir, out, tex_only=args.tex_only, window=_window(args))
    into_run = run_dir.is_dir() and request.out.parent.resolve() == run_dir.resolve()
    try:   # a report into the run folder writes it (and its manifest): one writer per folder
        with folder_lock(run_dir, "DIR") if into_run else contextlib.nullcontext():
            result = build_report(request, before_long_horizon=before_long_horizon)
    except ReportBuildError as err:
        print(f"etdac: internal error: report: {err}", file=sys.stderr)
        return EXIT_INTERNAL
    if result.outcome is Outcome.NO_TEX:
        print(f"etdac: {result.message}", file=sys.stderr)
        return EXIT_INPUT
    print(result.message)
    return EXIT_OK


def run_report(args: argparse.Namespace) -> int:
    """``etdac report DIR [--out report.pdf] [--tex-only] [--window 11 12]``; returns the exit code."""
    _window(args)  # a bad window is an input error before anything is read or written
    return _report(Path(args.dir), Path(args.out) if args.out else None, args)


def _verify(run, out: Path) -> int | None:
    """Write ``out/verification.json``; the exit code verify would give, None when verification is unavailable."""
    try:
        from .verification import DEFAULT_REQUIRED, verify
    except ImportError as err:
        print(f"etdac: verification not available ({err}); the report says 'not verified'", file=sys.stderr)
        return None
    from .run import add_derived, atomic_write
    report = verify(run.solution, run.closed_loop)
    atomic_write(out / "verification.json", (report.to_json() + "\n").encode())
    add_derived(out, [out / "verification.json"])
    required = report.applicable(DEFAULT_REQUIRED)   # those that apply to the run's mechanism
    failed = report.failed(required)
    if failed:
        print(f"etdac: required checks not passed: {', '.join(failed)}", file=sys.stderr)
        return EXIT_REQUIRED
    print(f"verified: required checks passed ({', '.join(required)}); wrote {out}/verification.json")
    return EXIT_OK


def long_run(sc, T: float):
    """The long run of ``etdac paper``: ``sc`` over ``T`` s, verified in streaming mode (1 s segments, events
    and a 0.1 s grid kept); returns ``(run, report, wall seconds)`` with the closed loop dropped (what
    :func:`_long_horizon` writes needs only the scenario, the solution and the settings)."""
    import dataclasses
    import time
    from .integrators.settings import Record, Recording, SolverSettings
    from . import streaming
    w0 = time.perf_counter()
    run, report = streaming.simulate_verified(sc.with_t_final(T),
                                              SolverSettings(recording=Recording(Record.EVENTS, sample_dt=0.1)))
    return dataclasses.replace(run, closed_loop=None), report, time.perf_counter() - w0


def _start_long_horizon(sc, args: argparse.Namespace):
    """Start the long run (:func:`long_run`) in a background process (None for T = 0): it runs beside the
    12 s run, its verification and its figures, which need nothing of it (:mod:`etdac.background`).

    What both runs use is built first, once (:func:`etdac.streaming.build_shared`): the forked child
    inherits it instead of building it again beside the parent."""
    from .background import BackgroundJob, can_fork
    if not args.long_horizon:
        return None
    if can_fork():
        from .streaming import build_shared
        try:
            build_shared(sc)
        except Exception:  # noqa: BLE001 - only a head start: the runs build (and report) it themselves
            pass
    return BackgroundJob(long_run, sc, args.long_horizon)


def _long_horizon(job, out: Path, args: argparse.Namespace):
    """Wait for the long run of ``etdac paper``, write it into ``out/long_horizon`` (nothing for T = 0) and
    return its verification report (None when there is none: T = 0 or the run failed).

    Its files are recorded as derived in ``out``'s manifest too, so the report
    shows only the long run of this paper run, and a new run in ``out`` removes
    it (an older long run left in the folder is never reported: it is not
    recorded in the new manifest).
    """
    from .model.runfolder import LONG_DIR, MANIFEST, RUN_FILES
    from .model.safefs import real_subdir
    from .run import add_derived, write_outputs
    from .streaming import write_verification
    if job is None:
        return None
    T = args.long_horizon
    try:
        run, report, wall = job.result()
    except Exception as err:  # noqa: BLE001 - the long run must not cost the main report
        print(f"etdac: long-horizon run failed ({type(err).__name__}: {err}); the report omits it", file=sys.stderr)
        return None
    target = real_subdir(out, LONG_DIR)   # a real folder: never written through a planted link
    write_outputs(run, target, wall, sample_dt=0.1)
    written = write_verification(target, report)
    add_derived(target, written)   # the report shows it only when recorded, here and in out's manifest
    add_derived(out, [*written, *(target / n for n in RUN_FILES), target / MANIFEST])
    c = report.get("thm1.convergence")
    where = " (in a background process, beside the main run)" if job.forked else ""
    print(f"long horizon: {T:g} s simulated and verified in streaming mode in {wall:.1f} s{where}; thm1.convergence "
          f"{c.status.value}; wrote {target}/")
    return report


def _check_paper_out(out: Path) -> None:
    """What ``paper`` will write into ``out``, checked before anything is simulated (InputError otherwise)."""
    from .model.safefs import real_subdir
    from .reports import DocumentTarget
    from .model.runfolder import LONG_DIR
    real_subdir(out, LONG_DIR, create=False)   # a planted long_horizon -> ../victim is refused
    target = DocumentTarget(out / "report.pdf")
    target.check_replaceable()   # a report the builder did not write fails now, not after the simulation


def run_paper(args: argparse.Namespace) -> int:
    """``etdac paper [SCENARIO] --out DIR``: simulate -> verify -> report; returns the exit code."""
    from .cli_common import load_target_scenario
    from .run import prepare_out_dir
    _window(args)
    if not (args.long_horizon == 0 or (args.long_horizon > 0 and args.long_horizon < 1e6)):
        raise InputError("--long-horizon", f"must be 0 (skip) or a horizon in seconds below 1e6, got {args.long_horizon!r}")
    sc = load_target_scenario(args.scenario, args.t_final, args.set)
    out = prepare_out_dir(args.out)
    if (out / "report.pdf").is_dir():
        raise InputError("--out", f"{str(out / 'report.pdf')!r} is a folder", "remove it or choose another --out")
    from .outfolder import claim_out_dir
    with claim_out_dir(out, args.force):   # one writer; --force to replace a complete run; before simulating
        if out.is_dir():
            _check_paper_out(out)
        return _paper_into(sc, out, args)


def _paper_into(sc, out: Path, args: argparse.Namespace) -> int:
    from .progress import Stages, interactive
    stages = Stages(interactive(args.quiet))
    with stages.stage("prepare"):
        job = _start_long_horizon(sc, args)
    try:
        return _paper_with(sc, out, args, job, stages)
    finally:   # a long run still going when anything failed or was interrupted is stopped
        if job is not None:
            job.close()


def _paper_with(sc, out: Path, args: argparse.Namespace, job, stages) -> int:
    import time
    from .cli_common import simulate_and_write
    from .integrators.hybrid import SolverSettings
    run, _ = simulate_and_write(  # write_outputs removes what etdac derived from a previous run in out
        sc, SolverSettings(), out, stages, args.quiet, True, 1e-3)
    if not run.solution.termination.success:
        from .integrators.budget import ended
        print(f"etdac: error: run ended early: {ended(run.solution)}", file=sys.stderr)
    with stages.stage("verify"):
        try:
            verified = _verify(run, out)
        except Exception as err:  # noqa: BLE001 - a verification bug must not cost the report
            print(f"etdac: verification failed internally ({type(err).__name__}: {err}); "
                  "the report says 'not verified'", file=sys.stderr)
            verified = EXIT_INTERNAL
    waited = []

    def long_horizon():   # after the run's own figures: they were drawn while the long run ran
        w0 = time.perf_counter()
        report = _long_horizon(job, out, args)
        waited.append(time.perf_counter() - w0)
        return report
    with stages.stage("report"):
        try:
            code = _report(out, out / "report.pdf", args, long_horizon)
        except Exception:
            if not waited:   # the report failed before it asked for the long run: it is still written
                long_horizon()
            raise
    if job is not None and waited:   # the report stage held the wait for the long run: shown on its own
        stages.times["report"] -= waited[0]
        stages.times["long horizon (waited)"] = waited[0]
    print(stages.line())
    if code != EXIT_OK:
        return code
    if not run.solution.termination.success:
        return EXIT_INTERNAL
    return verified or EXIT_OK
