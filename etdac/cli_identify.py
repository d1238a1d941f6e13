"""``etdac identify SPEC.toml --out DIR``: which network fits the paper's Table 2 (see docs/identify.md).

Exit codes: 0 every run has a row (``ok`` or ended early), 2 bad input
(nothing written), 1 some runs are error rows or an internal failure,
130 interrupted (the rows received so far are written; rerun to finish).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from .cli_common import whole_number, write_pdf
from .cli_sweep import _workers
from .exitcodes import EXIT_INPUT, EXIT_INTERNAL, EXIT_OK


def add_parser(subparsers) -> None:
    """Register ``identify`` on an ``argparse`` subparsers object."""
    s = subparsers.add_parser(
        "identify", help="rank candidate networks by how well their Table 2 fits the paper's",
        description="etdac identify SPEC.toml --out DIR: run every candidate network of SPEC on seeds "
                    "(successive halving), rank them by the distance of their Table 2 from the target, and "
                    "write DIR/ranking.parquet and DIR/identify-report.pdf (runs already in DIR are reused).")
    s.add_argument("spec", metavar="SPEC.toml", help="an identify file (e.g. scenarios/identify-fig2.toml)")
    s.add_argument("--out", required=True, help="output folder")
    s.add_argument("--max-candidates", type=whole_number("--max-candidates", 1, 100_000),
                   help="only the first N candidates (in their fixed order)")
    s.add_argument("--seeds", type=whole_number("--seeds", 1, 100_000),
                   help="every candidate on S seeds, no successive halving")
    s.add_argument("--scheduler", help="address of a running Dask scheduler, tcp://HOST:PORT (default: a LocalCluster)")
    s.add_argument("--workers", type=_workers, help="LocalCluster worker processes (default: one per core)")
    s.add_argument("--rejudge", type=whole_number("--rejudge", 1, 100_000), metavar="N",
                   help="also verify the N best candidates and the base graph over --rejudge-horizon in streaming "
                        "mode (etdac paper's long-horizon run) and put the verdicts in the report")
    s.add_argument("--rejudge-horizon", type=float, default=300.0, metavar="T",
                   help="horizon of the re-judging runs [s] (default 300)")
    s.add_argument("--no-report", action="store_true", help="do not build the PDF")
    s.add_argument("--quiet", action="store_true", help="no progress bar")
    s.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from .identify.search import run_identify
    from .identify.spec import load_identify
    from .model.errors import InputError
    from .run import prepare_out_dir
    from .sweep.execute import check_scheduler, progress_wanted
    if args.scheduler is not None:
        check_scheduler(args.scheduler)
    if args.workers is not None and args.scheduler is not None:
        raise InputError("--workers", "only applies to the LocalCluster", "drop --workers with --scheduler")
    if not 0 < args.rejudge_horizon <= 1e5:
        raise InputError("--rejudge-horizon", f"{args.rejudge_horizon:g} s is out of range", "use (0, 1e5] s")
    ident = load_identify(args.spec, max_candidates=args.max_candidates, seeds=args.seeds)
    out = prepare_out_dir(args.out)
    text = Path(args.spec).read_text(encoding="utf-8")
    res = run_identify(ident, text, out, scheduler=args.scheduler, workers=args.workers,
                       progress=progress_wanted(args.quiet))
    print(f"{ident.name}: {len(ident.candidates)} candidates x {len(ident.horizons)} horizons, {res.runs} runs "
          f"({res.flat_runs} without halving), {res.computed} computed ({res.errors} error rows) in "
          f"{res.wall_s:.1f} s; ranking {out}/ranking.parquet")
    code = EXIT_INTERNAL if res.errors else EXIT_OK
    if args.rejudge:
        from .identify.rejudge import rejudge
        doc = rejudge(ident, out, top=args.rejudge, t_final=args.rejudge_horizon, workers=args.workers)
        print(f"re-judged {len(doc['rows'])} networks over {args.rejudge_horizon:g} s in {doc['wall_s']:.0f} s: "
              + "; ".join(doc["conclusions"]))
    if not args.no_report:
        from .identify.report import build_identify_report
        if not write_pdf("identify", lambda: build_identify_report(ident, out)):
            return EXIT_INTERNAL
    return code if code is not None else EXIT_INPUT
