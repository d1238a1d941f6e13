"""``etdac sweep SWEEP.toml --out DIR`` and ``etdac sweep report DIR``.

Exit codes: 0 every run has a row (``ok`` or ended early), 2 bad input
(nothing written), 1 some runs are error rows or an internal failure,
130 interrupted (the rows received so far are written; rerun to finish).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .cli_common import whole_number
from .exitcodes import EXIT_INPUT, EXIT_INTERNAL, EXIT_OK


_workers = whole_number("--workers", 1, 1024)


def add_parser(subparsers) -> None:
    """Register ``sweep`` on an ``argparse`` subparsers object."""
    s = subparsers.add_parser(
        "sweep", help="run a parameter study / Monte Carlo sweep on Dask, or report one",
        description="etdac sweep SWEEP.toml --out DIR [--scheduler tcp://HOST:PORT] [--workers N] [--csv]: "
                    "run every point x seed of the sweep (skipping runs already in DIR). "
                    "etdac sweep report DIR: figures, the measured trade-off and a PDF.")
    s.add_argument("target", metavar="SWEEP.toml | report", help="a sweep file, or the word 'report'")
    s.add_argument("dir", metavar="DIR", nargs="?", help="with 'report': the sweep folder")
    s.add_argument("--out", help="sweep folder (table, figures, PDF); with 'report': the PDF (default DIR/sweep-report.pdf)")
    s.add_argument("--scheduler", help="address of a running Dask scheduler, tcp://HOST:PORT (default: a LocalCluster)")
    s.add_argument("--workers", type=_workers, help="LocalCluster worker processes (default: one per core)")
    s.add_argument("--csv", action="store_true", help="also write DIR/results.csv")
    s.add_argument("--retry-errors", action="store_true", help="recompute runs whose row is an error row")
    s.add_argument("--no-report", action="store_true", help="do not build the figures and the PDF after the runs")
    s.add_argument("--quiet", action="store_true", help="no progress bar")
    s.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from .model.errors import InputError
    if args.target == "report":
        if not args.dir:
            raise InputError("sweep report", "needs the sweep folder", "etdac sweep report DIR")
        return _report(Path(args.dir), Path(args.out) if args.out else None)
    if args.dir:
        raise InputError("sweep", f"unexpected argument {args.dir!r}", "etdac sweep SWEEP.toml --out DIR")
    if not args.out:
        raise InputError("--out", "is required", "etdac sweep SWEEP.toml --out DIR")
    from .run import prepare_out_dir
    from .sweep.execute import check_scheduler, progress_wanted, run_sweep
    from .sweep.spec import load_sweep
    if args.scheduler is not None:
        check_scheduler(args.scheduler)
    if args.workers is not None and args.scheduler is not None:
        raise InputError("--workers", "only applies to the LocalCluster", "drop --workers with --scheduler")
    sweep = load_sweep(args.target)
    out = prepare_out_dir(args.out)
    text = Path(args.target).read_text(encoding="utf-8")
    res = run_sweep(sweep, text, out, scheduler=args.scheduler, workers=args.workers, csv=args.csv,
                    retry_errors=args.retry_errors, progress=progress_wanted(args.quiet))
    print(f"{sweep.name}: {res.total} runs, {res.skipped} already in {out}, {res.computed} computed "
          f"({res.errors} error rows) in {res.wall_s:.1f} s; table {out}/parts/"
          + (f", {out}/results.csv" if args.csv else ""))
    code = EXIT_INTERNAL if res.errors else EXIT_OK
    if not args.no_report:
        rc = _report(out, None)
        code = code or rc
    return code


def _report(folder: Path, pdf: Path | None) -> int:
    from .reports import Outcome, ReportBuildError
    from .sweep.report import build_sweep_report
    try:
        result = build_sweep_report(folder, pdf)
    except ReportBuildError as err:
        print(f"etdac: internal error: sweep report: {err}", file=sys.stderr)
        return EXIT_INTERNAL
    if result.outcome is Outcome.NO_TEX:  # as etdac report: the .tex and figures are written, the PDF is not
        print(f"etdac: {result.message}", file=sys.stderr)
        return EXIT_INPUT
    print(result.message)
    return EXIT_OK
