"""``etdac table1 [SCENARIO] --out DIR``: the paper's Table 1 measured per mechanism (see docs/table1.md).

Exit codes: 0 every run has a row (``ok`` or ended early), 2 bad input
(nothing written), 1 some runs are error rows or an internal failure.
``--t-final`` below 200 s is accepted: ``zero_error`` is then judged
inconclusive, with the reason.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from .cli_common import _positive, whole_number, write_pdf
from .exitcodes import EXIT_INTERNAL, EXIT_OK


def add_parser(subparsers) -> None:
    """Register ``table1`` on an ``argparse`` subparsers object."""
    s = subparsers.add_parser(
        "table1", help="measure the paper's Table 1 properties for every triggering mechanism",
        description="etdac table1 [SCENARIO] --out DIR: run every mechanism (default: all built-ins) on the "
                    "scenario (default: the paper's) on N seeds to T, and the initialization Monte Carlo on a "
                    "shorter horizon, on Dask; judge initialization, no_global_information, zero_error and "
                    "uniform_miet; write DIR/table1.json and DIR/table1.pdf.")
    s.add_argument("scenario", nargs="?", metavar="SCENARIO", help="a scenario file (default: the paper's)")
    s.add_argument("--out", required=True, help="output folder (new or empty; --force to write into another)")
    s.add_argument("--t-final", type=_positive("--t-final", 1e5, "s"), default=250.0,
                   help="horizon of the main runs [s] (default 250; zero_error is judged on >= 200 s only)")
    s.add_argument("--seeds", type=whole_number("--seeds", 1, 1000), default=2, help="seeds per mechanism (default 2)")
    s.add_argument("--mechanisms", metavar="ID,...", help="built-in ids (default: all; etdac mechanisms lists them)")
    s.add_argument("--init-t-final", type=_positive("--init-t-final", 1e5, "s"), default=None,
                   help="horizon of the initialization Monte Carlo [s] (default 60, at most --t-final)")
    s.add_argument("--init-draws", type=whole_number("--init-draws", 1, 1000), default=None,
                   help="initialization draws (default 3), each run with z(0) as drawn and projected to sum 0, with the "
                        "scenario's gains and with drawn ones")
    s.add_argument("--scheduler", help="address of a running Dask scheduler, tcp://HOST:PORT (default: a LocalCluster)")
    s.add_argument("--workers", type=whole_number("--workers", 1, 1024),
                   help="LocalCluster worker processes (default: one per core)")
    s.add_argument("--force", action="store_true",
                   help="write into a non-empty DIR (its runs with equal keys are reused; table1.* are replaced)")
    s.add_argument("--no-report", action="store_true", help="do not build the PDF")
    s.add_argument("--quiet", action="store_true", help="no progress bar")
    s.set_defaults(func=run)


def _check_out(out: str, force: bool) -> Path:
    import os

    from .model.errors import InputError
    from .run import prepare_out_dir
    p = prepare_out_dir(out)
    if p.is_dir() and not force and os.listdir(p):
        raise InputError("--out", f"{str(p)!r} is not empty", "choose a new or empty folder, or add --force to "
                         "write into it (its runs with equal keys are reused)")
    return p


def run(args: argparse.Namespace) -> int:
    from .model.errors import InputError
    from .outfolder import claim_out_dir
    from .sweep.execute import check_scheduler, progress_wanted
    from .table1.plan import INIT_DRAWS, INIT_T_FINAL, make_plan, mechanism_ids
    if args.scheduler is not None:
        check_scheduler(args.scheduler)
    if args.workers is not None and args.scheduler is not None:
        raise InputError("--workers", "only applies to the LocalCluster", "drop --workers with --scheduler")
    mechs = mechanism_ids(args.mechanisms)
    init_t = args.init_t_final if args.init_t_final is not None else min(INIT_T_FINAL, args.t_final)
    if init_t > args.t_final:
        raise InputError("--init-t-final", f"{init_t:g} s exceeds --t-final {args.t_final:g} s",
                         "use a shorter Monte Carlo horizon")
    out = _check_out(args.out, args.force)
    from .model.scenario import paper_scenario_data, read_scenario_file
    from .table1.worker import table1_code
    data = paper_scenario_data() if args.scenario is None else read_scenario_file(args.scenario)
    source = "paper" if args.scenario is None else str(args.scenario)
    plan = make_plan(data, source, mechs, args.seeds, args.t_final, init_t,
                     args.init_draws if args.init_draws is not None else INIT_DRAWS, table1_code())
    from .table1.command import run_table1
    with claim_out_dir(out, True):
        res = run_table1(plan, out, scheduler=args.scheduler, workers=args.workers,
                         progress=progress_wanted(args.quiet), log=(lambda m: None) if args.quiet else print)
    for e in res.document["mechanisms"]:
        cells = ", ".join(f"{k} {v['verdict']}" for k, v in e["properties"].items())
        print(f"{e['id']}: {cells}")
    print(f"table1: {len(plan.mechanisms)} mechanisms x {plan.seeds} seeds, {res.runs} runs ({res.computed} computed, "
          f"{res.errors} error rows) in {res.wall_s:.1f} s wall on {res.workers} workers; {out}/table1.json")
    code = EXIT_INTERNAL if res.errors else EXIT_OK
    if not args.no_report:
        from .table1.report import build_table1_report
        if not write_pdf("table1", lambda: build_table1_report(plan, out)):
            return EXIT_INTERNAL
    return code
