"""``etdac verify TARGET``: check Theorems 1-2 on a run folder or a scenario file.

TARGET is a ``simulate`` output folder (verified from its saved solution
``solution.npz`` when it has one, else replayed bit for bit from
``summary.json`` -- see etdac.verify_run; the output says which) or a
``.toml`` scenario, which is simulated first.  Writes ``verification.json``
(and optionally JUnit XML) atomically and prints a table.

Required checks: thm2.min_interval_bound, thm1.invariants and run.complete
(the run reached t_final); --require adds to them, --require-only replaces them. A check that does not
apply to the run's mechanism (etdac mechanisms) is reported "not applicable" with the reason and
dropped from the defaults; requiring it by name is bad input.
Exit codes: 0 every required check passed, 3 a required check did not pass
(a run that ended early fails run.complete, with the reason), 2 bad input (one line on stderr, nothing written), 1 internal failure.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import math
import os
import sys
import traceback
from dataclasses import dataclass
from pathlib import Path

from .model.errors import InputError
from .model.runfolder import add_derived, atomic_write  # light: no NumPy/CasADi at parser build
from .model.safefs import folder_lock
from .exitcodes import EXIT_INPUT, EXIT_INTERNAL, EXIT_OK, EXIT_REQUIRED



def add_parser(subparsers) -> argparse.ArgumentParser:
    """Register ``verify`` on an ``argparse`` subparsers object; returns the parser."""
    p = subparsers.add_parser(
        "verify", help="check Theorems 1 and 2 (and each proof step) on a run",
        description=__doc__.split("\n\n")[1], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("target", metavar="TARGET", help="a simulate output folder, or a SCENARIO.toml to simulate")
    p.add_argument("--require-min-interval", metavar="SECONDS", type=float, default=None,
                   help="fail (exit 3) if any agent's observed minimum inter-event interval is below SECONDS")
    p.add_argument("--require", metavar="CHECK_ID", action="append", default=None,
                   help="also require this check (repeatable), in addition to the default required checks "
                        "thm2.min_interval_bound, thm1.invariants, run.complete")
    p.add_argument("--require-only", metavar="CHECK_ID", nargs="+", action="extend", default=None,
                   help="require exactly these checks instead of the default ones (with --require: these plus "
                        "those)")
    p.add_argument("--junit", metavar="FILE", default=None, help="also write JUnit XML, one test case per check; a required check that does not pass "
                        "is a failure (so failures > 0 exactly when verify exits 3), any other check that "
                        "does not pass is skipped with its reason")
    p.add_argument("--t-final", metavar="T", type=float, default=None,
                   help="for a SCENARIO.toml: override its horizon [s] (simulated and verified in one streaming pass)")
    p.add_argument("--window-s", metavar="W", type=float, default=10.0,
                   help="window of the windowed evidence and of the limit verdicts [s] (default 10)")
    p.add_argument("--out", metavar="DIR", default=None,
                   help="where verification.json goes (default: the folder itself; for a .toml: ./out/<name>)")
    from .cli_common import add_set_option
    add_set_option(p)
    p.set_defaults(func=run)
    return p


@dataclass(frozen=True)
class _Job:
    """A validated request: what to simulate, where to write, what to require."""

    scenario: object          # None for a run folder (verify_run reads it)
    settings: object
    out: Path
    junit: Path | None
    required: tuple
    min_interval: float | None
    run_folder: Path | None = None
    window_s: float = 10.0
    explicit: tuple = ()      # the ids the user named (--require, --require-only, --require-min-interval)


def run(args: argparse.Namespace) -> int:
    """Run ``etdac verify``; returns the exit code."""
    try:
        job = _job(args)
        into_run = job.run_folder is not None and job.out.resolve() == job.run_folder.resolve()
        # verifying a run folder into itself writes it (verification.json, the manifest): one writer per
        # folder, for the whole verification, so the run cannot be replaced under it
        with folder_lock(job.out, "TARGET") if into_run else contextlib.nullcontext():
            report, source = _verify(job)
            job = _applicable(job, lambda cid: _reason(report, cid))
            _write(job, report)
    except InputError as err:
        print(str(err), file=sys.stderr)
        return EXIT_INPUT
    except Exception as err:  # noqa: BLE001 - mapped to exit code 1 with a one-line reason
        print(f"etdac verify: internal error: {type(err).__name__}: {err}", file=sys.stderr)
        if os.environ.get("ETDAC_DEBUG"):
            traceback.print_exc()
        return EXIT_INTERNAL
    print(f"solution: {source.description}")
    print(report.table())
    failed = report.failed(job.required)
    if failed:
        print(f"required checks not passed: {', '.join(failed)}", file=sys.stderr)
        for cid in failed:
            print(f"  {cid}: {report.get(cid).reason}", file=sys.stderr)
        return EXIT_REQUIRED
    print(f"required checks passed: {', '.join(job.required)}")
    return EXIT_OK


def _job(args) -> _Job:
    from .run import default_out_dir, prepare_out_dir
    from .verification import CHECK_IDS, DEFAULT_REQUIRED
    for name, ids in (("--require-only", args.require_only), ("--require", args.require)):
        for cid in ids or ():
            if cid not in CHECK_IDS:
                raise InputError(name, f"unknown check id {cid!r}", f"use one of {', '.join(CHECK_IDS)}")
    # --require adds to the defaults (a CI line naming one extra check keeps Theorem 2's bound and the
    # invariants required); only the explicit --require-only replaces them
    base = tuple(args.require_only) if args.require_only is not None else DEFAULT_REQUIRED
    required = tuple(dict.fromkeys(base + tuple(args.require or ())))
    mi = args.require_min_interval
    if mi is not None and not (math.isfinite(mi) and mi >= 0):
        raise InputError("--require-min-interval", f"must be a finite number of seconds >= 0, got {mi!r}")
    if mi is not None and "user.min_interval" not in required:
        required += ("user.min_interval",)
    if "user.min_interval" in required and mi is None:
        raise InputError("--require", "user.min_interval needs --require-min-interval SECONDS")
    for name, v in (("--t-final", args.t_final), ("--window-s", args.window_s)):
        if v is not None and not (math.isfinite(v) and v > 0):
            raise InputError(name, f"must be a positive finite number of seconds, got {v!r}")
    target = Path(args.target)
    if target.is_dir() and args.t_final is not None:
        raise InputError("--t-final", "applies to a SCENARIO.toml only; a run folder is verified over its own horizon")
    if target.is_dir():
        if args.set:
            raise InputError("--set", "a run folder is verified as it was simulated",
                             "give --set to `etdac simulate` (or verify a SCENARIO.toml with --set)")
        scenario, settings, default_out = None, None, target   # read (and checked) by verify_run
    elif target.suffix == ".toml" or target.is_file():
        scenario, settings = _from_toml(target, args.set)
        if args.t_final is not None:
            scenario = scenario.with_t_final(args.t_final)
        default_out = default_out_dir(scenario.name, target.stem)
    else:
        raise InputError("TARGET", f"{str(target)!r} is neither a run folder nor a scenario file",
                         "give a simulate output folder or a .toml scenario")
    out = prepare_out_dir(Path(args.out) if args.out else default_out)
    if args.junit:
        prepare_out_dir(Path(args.junit).parent, "--junit")
        if Path(args.junit).is_dir():
            raise InputError("--junit", f"{args.junit!r} is a folder", "give a file name such as checks.xml")
    explicit = tuple(args.require_only or ()) + tuple(args.require or ()) + (("user.min_interval",) if mi is not None
                                                                            else ())
    job = _Job(scenario, settings, out, Path(args.junit) if args.junit else None, required, mi,
               target if target.is_dir() else None, args.window_s, explicit)
    # a scenario's mechanism is known now (a run folder's once it is read): refuse before simulating
    return job if scenario is None else _applicable(job, scenario.mechanism.not_applicable)


def _reason(report, cid: str) -> str:
    from .verification import Status
    c = report.get_or_none(cid)
    return c.reason if c is not None and c.status is Status.NOT_APPLICABLE else ""


def _applicable(job: _Job, not_applicable) -> _Job:
    """The job requiring only checks that apply to the run's mechanism.

    A default required check that does not apply is dropped (a CI line verifying ``periodic`` exits 0/3 on
    what applies to it); one the user named is bad input: one line, exit 2, saying why.
    """
    for cid in job.explicit:
        why = not_applicable(cid)
        if why:
            raise InputError("--require", f"{cid} does not apply to this run: {why}",
                             "require a check that applies (etdac mechanisms lists what each mechanism is)")
    return dataclasses.replace(job, required=tuple(c for c in job.required if not not_applicable(c)))


def _from_toml(path: Path, sets: list[str] | None = None):
    from .cli_common import load_target_scenario
    from .integrators.hybrid import SolverSettings
    return load_target_scenario(str(path), None, sets), SolverSettings()


def _verify(job: _Job):
    """The report and where its solution came from (:class:`etdac.verify_run.Source`)."""
    from .verification import VerifySettings, verify
    from .verify_run import Source, verify_folder, with_source
    vs = VerifySettings(min_interval=job.min_interval, window_s=job.window_s)
    if job.run_folder is not None:
        return verify_folder(job.run_folder, vs)
    from .integrators.auto import choose_backend
    from .integrators.hybrid import simulate
    from .integrators.settings import Backend, Record
    from .model.closed_loop import build_closed_loop
    from .progress import Stages, interactive
    from .streaming import simulate_verified
    sc, built = job.scenario, []

    def system():   # built only when the choice needs it: a network too large to compile never is
        if not built:
            built.append(build_closed_loop(sc))
        return built[0].system
    # the loop `simulate` would pick (a large network: the asynchronous kernel, not the Python loop
    # after minutes of building a global model it cannot compile), said in one line
    choice = choose_backend(sc, system, job.settings, None)
    print(f"backend: {choice.reason}", file=sys.stderr)
    settings = dataclasses.replace(job.settings, backend=choice.backend)
    with Stages(interactive(False)).simulation(sc.phases[0].start, sc.t_final) as progress:
        if choice.backend is Backend.PYTHON:
            if choice.notice:
                print(f"etdac: note: {choice.notice}", file=sys.stderr)
            report = verify(simulate(system(), settings, progress=progress), built[0], settings=vs)
        else:   # compiled loop: simulated and verified segment by segment; async: event log and grid samples
            if choice.backend is Backend.ASYNC:
                settings = settings.with_recording(Record.EVENTS, _GRID_S)
            report = simulate_verified(sc, settings, vs, progress=progress)[1]
    return with_source(report, Source.SIMULATED)


#: Grid of the state samples an event-log verification judges the windowed evidence on [s] (simulate's default).
_GRID_S = 1e-3


def _write(job: _Job, report) -> None:
    from .streaming import write_verification
    job.out.mkdir(parents=True, exist_ok=True)
    with folder_lock(job.out):   # re-entrant: held already when verifying a run folder into itself
        written = write_verification(job.out, report, job.junit, job.required)
        if job.run_folder is not None and job.out.resolve() == job.run_folder.resolve():
            add_derived(job.run_folder, written)  # this run's verification


