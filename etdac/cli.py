"""Command line: ``etdac simulate | verify | report | paper | scenario | sweep``.

Thin by design: parse arguments, load the scenario, call the layers, map
errors to exit codes (0 success, 2 bad input, 1 internal failure; ``verify``
adds 3 for a required check that fails).
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time

from .console import Progress, print_table2, progress_wanted
from .model.errors import InputError

from .exitcodes import EXIT_INPUT, EXIT_INTERNAL, EXIT_OK


class _Parser(argparse.ArgumentParser):
    """argparse that reports a usage error as one line and exit code 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(EXIT_INPUT, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _positive(name: str):
    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be a number, got {text!r}") from None
        if not (v > 0 and math.isfinite(v)):
            raise argparse.ArgumentTypeError(f"{name} must be a positive finite number, got {text!r}")
        return v
    return parse


def load_target_scenario(path: str | None, t_final: float | None):
    """The scenario of a file, or the embedded paper scenario when ``path`` is None."""
    from .model.scenario import load_scenario, paper_scenario
    sc = paper_scenario() if path is None else load_scenario(path)
    if t_final is not None:
        sc = sc.with_t_final(t_final)
    return sc


def cmd_simulate(args: argparse.Namespace) -> int:
    from .integrators.settings import Backend, Record, SolverSettings
    from .integrators.tableau import TABLEAUS
    from .run import TrajectoryContent, prepare_out_dir, run_scenario, write_outputs
    sc = load_target_scenario(args.scenario, args.t_final)
    out = prepare_out_dir(args.out)
    record = Record(args.record)
    settings = SolverSettings(rtol=args.rtol, atol=args.atol, backend=Backend(args.backend),
                              tableau=TABLEAUS[args.method], record=record,
                              sample_dt=args.sample_dt if record is Record.EVENTS else None)
    prog = Progress(sc.t_final, progress_wanted(args.quiet))
    w0 = time.perf_counter()
    run = run_scenario(sc, settings, progress=prog)
    wall = time.perf_counter() - w0
    prog.close()
    summ = write_outputs(run, out, wall, sample_dt=args.sample_dt, content=TrajectoryContent(args.trajectory))
    sol = run.solution
    print(f"{sc.name}: t in [0, {sol.t_end:g}] s, {len(sol.jumps)} jumps, {sol.stats.steps} steps, "
          f"{wall:.1f} s wall; {sol.termination.value}")
    print_table2(summ["agents"])
    print(f"wrote {out}/events.csv, summary.json, trajectory.npz")
    if not sol.termination.success:
        print(f"etdac: error: run ended early at t = {sol.t_end!r}: {sol.termination.value}", file=sys.stderr)
        return EXIT_INTERNAL
    return EXIT_OK


def build_parser() -> argparse.ArgumentParser:
    from . import __version__
    from .integrators.settings import Backend, Record  # light: no CasADi, so --help stays fast
    p = _Parser(prog="etdac", description="Event-triggered dynamic average consensus: "
                "simulate, verify and report the scheme of Xu, Duan, Wen and Sun.")
    p.add_argument("--version", action="version", version=f"etdac {__version__}")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)
    s = sub.add_parser("simulate", help="simulate a scenario (default: the paper's Section IV)")
    s.add_argument("scenario", nargs="?", help="scenario TOML file (default: the embedded paper scenario)")
    s.add_argument("--out", required=True, help="output folder")
    s.add_argument("--t-final", type=_positive("--t-final"), help="override the horizon [s]")
    s.add_argument("--rtol", type=_positive("--rtol"), default=1e-12, help="relative tolerance (default 1e-12)")
    s.add_argument("--atol", type=_positive("--atol"), default=1e-12, help="absolute tolerance (default 1e-12)")
    s.add_argument("--sample-dt", type=_positive("--sample-dt"), default=1e-3,
                   help="grid of trajectory.npz samples in addition to every step boundary [s]")
    s.add_argument("--method", choices=("DP5", "DOP853"), default="DP5",
                   help="Runge-Kutta pair (default DP5: on this model as accurate as DOP853 and faster)")
    s.add_argument("--backend", choices=[b.value for b in Backend], default="auto",
                   help="event loop: compiled C (native), Python, native when a C compiler exists and the "
                        "model is small enough to build (auto), or one integrator per agent (async: large "
                        "networks, event log only)")
    s.add_argument("--record", choices=[r.value for r in Record], default="dense",
                   help="keep every step's dense output (dense, needed by verify) or only the event log "
                        "and --sample-dt samples (events: for long horizons)")
    s.add_argument("--trajectory", choices=("report", "full"), default="report",
                   help="what trajectory.npz keeps: the arrays the report draws on the --sample-dt grid and "
                        "both sides of every jump (report, a few MB), or also z, x_hat, e, eta, u at every "
                        "step boundary (full)")
    s.add_argument("--quiet", action="store_true", help="no progress bar")
    s.set_defaults(func=cmd_simulate)
    from . import cli_report, cli_scenario, cli_sweep, cli_verify
    cli_verify.add_parser(sub)
    cli_report.add_parser(sub)
    cli_scenario.add_parser(sub)
    cli_sweep.add_parser(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except InputError as err:
        print(f"etdac: error: {err}", file=sys.stderr)
        return EXIT_INPUT
    except KeyboardInterrupt:
        print("etdac: interrupted", file=sys.stderr)
        return 130
    except Exception as err:  # noqa: BLE001 - the CLI's last line of defence
        if os.environ.get("ETDAC_DEBUG"):
            raise
        print(f"etdac: internal error: {type(err).__name__}: {err} (set ETDAC_DEBUG=1 for a traceback)",
              file=sys.stderr)
        return EXIT_INTERNAL


if __name__ == "__main__":
    sys.exit(main())
