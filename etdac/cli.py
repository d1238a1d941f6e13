"""Command line: ``etdac simulate | verify | report | paper | scenario | sweep``.

Thin by design: parse arguments, load the scenario, call the layers, map
errors to exit codes (0 success, 2 bad input, 1 internal failure; ``verify``
adds 3 for a required check that fails).
"""

from __future__ import annotations

import argparse
import errno
import os
import re
import signal
import sys
import threading

from .cli_common import _positive, add_set_option, simulate_and_write
from .cli_common import load_target_scenario
from .model.errors import InputError

from .exitcodes import EXIT_INPUT, EXIT_INTERNAL, EXIT_OK, EXIT_REQUIRED, ExitCode


class _Parser(argparse.ArgumentParser):
    """argparse that reports a usage error as one line and exit code 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(EXIT_INPUT, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _count(name: str):
    def parse(text: str) -> int:
        if not re.fullmatch(r"[0-9]{1,13}", text.strip()) or int(text) < 1:
            raise argparse.ArgumentTypeError(f"{name} must be a positive integer (at most 13 digits), got {text!r}")
        return int(text)
    return parse


def _bytes(name: str):
    units = {"": 1, "K": 1 << 10, "M": 1 << 20, "G": 1 << 30, "T": 1 << 40}

    def parse(text: str) -> int:
        m = re.fullmatch(r"([0-9]{1,6}(?:\.[0-9]{1,6})?)\s*([KMGT]?)i?B?", text.strip(), flags=re.IGNORECASE)
        if not m:
            raise argparse.ArgumentTypeError(f"{name} must be a size such as 500M or 8G, got {text!r}")
        n = int(float(m.group(1)) * units[m.group(2).upper()])
        if not (1 << 16) <= n <= (1 << 50):
            raise argparse.ArgumentTypeError(f"{name} must be between 64K and 1024T, got {text!r}")
        return n
    return parse


#: The option of each solver setting ``simulate`` takes from the command line.
_SETTING_OPTIONS = {"rtol": "--rtol", "atol": "--atol", "max_steps": "--max-steps", "max_memory": "--max-memory",
                    "sample_dt": "--sample-dt"}


def _option_settings(make):
    """``make()``, with a setting out of its range reported as bad input naming the option.

    The settings check their own ranges (``solver setting rtol must be a number
    in (0, 1], got 10.0``); from the command line that is the user's input, not
    an internal error.
    """
    try:
        return make()
    except ValueError as err:
        m = re.match(r"solver setting (\w+) (.*)", str(err))
        if m is None or m.group(1) not in _SETTING_OPTIONS:
            raise
        raise InputError(_SETTING_OPTIONS[m.group(1)], m.group(2), "see etdac simulate --help") from None


def cmd_simulate(args: argparse.Namespace) -> int:
    from .integrators.settings import Backend, Budgets, Record, SolverSettings, StepControl
    from .integrators.tableau import TABLEAUS
    from .run import check_sample_grid, prepare_out_dir
    if args.solution == "always" and args.record == "events":
        raise InputError("--solution", "always saves the dense output, which --record events does not keep",
                         "use --record dense, or drop --solution always")
    sc = load_target_scenario(args.scenario, args.t_final, getattr(args, "set", None))
    out = prepare_out_dir(args.out)
    settings = _option_settings(lambda: SolverSettings(
        tableau=TABLEAUS[args.method], backend=Backend(args.backend), steps=StepControl(rtol=args.rtol, atol=args.atol),
        budgets=Budgets(max_steps=args.max_steps, max_memory=args.max_memory)))
    _option_settings(lambda: settings.with_recording(Record.EVENTS, args.sample_dt))  # the grid's range, before work
    check_sample_grid(sc, args.sample_dt, settings.budgets.max_memory)  # before integrating: the grid must fit
    from .outfolder import claim_out_dir
    with claim_out_dir(out, args.force):   # the last check before simulating: one writer, --force to replace
        return _simulate_into(args, sc, settings, out)


def _simulate_into(args: argparse.Namespace, sc, settings, out) -> int:
    from .progress import Stages, interactive
    from .run import SolutionPolicy, TrajectoryContent
    dense = None if args.record is None else args.record == "dense"
    stages = Stages(interactive(args.quiet))
    if args.verify:
        from .streaming import simulate_and_verify
        run, report = simulate_and_verify(sc, settings, out, stages, args, dense)
    else:
        run, report = simulate_and_write(sc, settings, out, stages, args.quiet, dense, args.sample_dt,
                                         TrajectoryContent(args.trajectory), SolutionPolicy(args.solution))[0], None
    from .model.runfolder import has_run_file
    print(f"wrote {out}/events.csv, summary.json, trajectory.npz"
          + (", solution.npz, solution.json" if has_run_file(out, "solution.npz") else "")
          + (", verification.json, windows.npz" if report is not None else "") + f"; {stages.line()}")
    sol = run.solution
    if not sol.termination.success:
        from .integrators.budget import ended
        print(f"etdac: error: run ended early at t = {sol.t_end!r} s: {ended(sol)}", file=sys.stderr)
        return EXIT_INTERNAL
    if report is not None:
        from .verification import DEFAULT_REQUIRED
        print(report.table())
        failed = report.failed(report.applicable(DEFAULT_REQUIRED))   # what applies to the run's mechanism
        if failed:
            print(f"required checks not passed: {', '.join(failed)}", file=sys.stderr)
            return EXIT_REQUIRED
    return EXIT_OK


def build_parser() -> argparse.ArgumentParser:
    from . import __version__
    from .integrators.settings import DEFAULT_MAX_MEMORY, Backend, Budgets, Record  # light: no CasADi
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
                   help="grid of trajectory.npz samples [s] (default 1e-3), in addition to every step "
                        "boundary when the dense output is kept")
    s.add_argument("--method", choices=("DP5", "DOP853"), default="DP5",
                   help="Runge-Kutta pair (default DP5: on this model as accurate as DOP853 and faster)")
    s.add_argument("--backend", choices=[b.value for b in Backend], default="auto",
                   help="event loop (default auto: the fastest one that keeps what --record asks, and it "
                        "says which): compiled C (native), Python, or one integrator per agent (async: large "
                        "networks, event log and grid samples only)")
    s.add_argument("--record", choices=[r.value for r in Record], default=None,
                   help="keep every step's dense output (dense, needed by verify) or only the event log "
                        "and --sample-dt samples (events: for long horizons); default: dense where the "
                        "compiled loop can run, else events (the asynchronous integrator)")
    s.add_argument("--trajectory", choices=("report", "full"), default="report",
                   help="what trajectory.npz keeps: the arrays the report draws on the --sample-dt grid and "
                        "both sides of every jump (report, a few MB), or also z, x_hat, e, eta, u at every "
                        "step boundary (full)")
    s.add_argument("--max-steps", type=_count("--max-steps"), default=Budgets.max_steps,
                   help=f"step budget: end the run after this many step attempts (default {Budgets.max_steps})")
    s.add_argument("--max-memory", type=_bytes("--max-memory"), default=DEFAULT_MAX_MEMORY, metavar="SIZE",
                   help="memory budget of the run's result, e.g. 500M or 8G (default 4G); the run ends with a "
                        "'memory budget' termination instead of exhausting the machine")
    s.add_argument("--solution", choices=("auto", "always", "never"), default="auto",
                   help="save the dense solution as solution.npz + solution.json, which verify DIR loads instead "
                        "of replaying the run: auto (default) when the run kept its dense output and it is at most "
                        "256 MiB (the 20 s paper run: 100 MB), always (any size; needs --record dense), never")
    s.add_argument("--verify", action="store_true",
                   help="also check Theorems 1-2 and write verification.json and windows.npz; with --record "
                        "events the run is verified segment by segment while it is simulated (streaming)")
    s.add_argument("--window-s", type=_positive("--window-s"), default=10.0,
                   help="window of the windowed evidence and limit verdicts [s] (default 10; with --verify)")
    s.add_argument("--quiet", action="store_true", help="no progress display and no backend line")
    s.add_argument("--force", action="store_true",
                   help="replace the complete run already in --out (its verification and report are deleted)")
    add_set_option(s)
    s.set_defaults(func=cmd_simulate)
    from . import (cli_identify, cli_mechanisms, cli_plot, cli_report, cli_scenario, cli_sweep, cli_table1,
                   cli_verify)
    cli_verify.add_parser(sub)
    cli_report.add_parser(sub)
    cli_plot.add_parser(sub)
    cli_scenario.add_parser(sub)
    cli_sweep.add_parser(sub)
    cli_identify.add_parser(sub)
    cli_mechanisms.add_parser(sub)
    cli_table1.add_parser(sub)
    return p


class Terminated(BaseException):
    """SIGTERM, raised like KeyboardInterrupt so that temporary files are removed on the way out."""


def _on_sigterm(signum, frame) -> None:
    raise Terminated


#: OS errors that are the machine's state, not etdac's: a full disk, a read-only or forbidden folder.
_STORAGE_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EACCES, errno.EPERM, errno.EFBIG})


def _storage_error(err: OSError, args: argparse.Namespace) -> str:
    """One line naming the file (or, when the OS did not name it, the output folder) and the cause."""
    where = err.filename or getattr(args, "out", None) or getattr(args, "dir", None) or "the output"
    fix = {errno.ENOSPC: "free space on that file system or write elsewhere with --out",
           errno.EDQUOT: "free space within your quota or write elsewhere with --out",
           errno.EROFS: "write to a writable folder (--out)"}.get(err.errno, "check the permissions, or use --out")
    return f"etdac: error: {str(where)!r}: {err.strerror} (fix: {fix})"


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if threading.current_thread() is threading.main_thread() and signal.getsignal(signal.SIGTERM) is not signal.SIG_IGN:
        signal.signal(signal.SIGTERM, _on_sigterm)  # default action would kill without cleaning up
    try:
        return int(args.func(args))
    except InputError as err:
        print(f"etdac: error: {err}", file=sys.stderr)
        return EXIT_INPUT
    except KeyboardInterrupt:
        print("etdac: interrupted (SIGINT); nothing half-written was left", file=sys.stderr)
        return ExitCode.INTERRUPTED
    except Terminated:
        print("etdac: terminated (SIGTERM); nothing half-written was left", file=sys.stderr)
        return ExitCode.TERMINATED
    except OSError as err:
        if err.errno not in _STORAGE_ERRNOS or os.environ.get("ETDAC_DEBUG"):
            return _internal(err)
        print(_storage_error(err, args), file=sys.stderr)
        return EXIT_INPUT
    except Exception as err:  # noqa: BLE001 - the CLI's last line of defence
        codes = sys.modules.get("etdac.integrators.codes")  # loaded by then if a loop raised it
        if codes is not None and isinstance(err, codes.Interrupted):  # a signal handler returned
            print(f"etdac: error: {err}", file=sys.stderr)
            return EXIT_INTERNAL
        return _internal(err)


def _internal(err: Exception) -> int:
    if os.environ.get("ETDAC_DEBUG"):
        raise err
    print(f"etdac: internal error: {type(err).__name__}: {err} (set ETDAC_DEBUG=1 for a traceback)", file=sys.stderr)
    return EXIT_INTERNAL


if __name__ == "__main__":
    sys.exit(main())
