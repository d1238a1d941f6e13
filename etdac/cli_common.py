"""What the commands share: scenario loading with ``--set``, the Table 2 print, simulate-and-write.

Kept apart from :mod:`etdac.cli` so that every subcommand module imports it
and none imports ``cli`` (no import cycle).
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from .console import print_table2
from .model.errors import InputError

def _positive(name: str, hi: float = math.inf, unit: str = ""):
    """An ``argparse`` type: a finite number in ``(0, hi]`` (``unit`` for the message, e.g. ``"s"``)."""
    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be a number, got {text!r}") from None
        if not (v > 0 and math.isfinite(v) and v <= hi):
            within = "a positive finite number" if hi == math.inf else f"in (0, {hi:g}] {unit}".rstrip()
            raise argparse.ArgumentTypeError(f"{name} must be {within}, got {text!r}")
        return v
    return parse


def write_pdf(label: str, build) -> bool:
    """``build()`` a command's PDF after its data are written, printing ``report PATH``; False on failure.

    The data files stand on their own, so a figure or LaTeX failure is an internal error of the report
    (one line on stderr, EXIT_INTERNAL from the caller), not bad input and not a reason to delete them.
    """
    try:
        pdf = build()
    except Exception as err:  # noqa: BLE001 - see above
        print(f"etdac: internal error: {label} report: {type(err).__name__}: {err}", file=sys.stderr)
        return False
    print(f"report {pdf}")
    return True


def whole_number(name: str, lo: int, hi: int):
    """An ``argparse`` type: an integer in ``lo..hi`` (range-checked here, before it reaches a worker or C)."""
    def parse(text: str) -> int:
        try:
            n = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be a whole number, got {text!r}") from None
        if not lo <= n <= hi:
            raise argparse.ArgumentTypeError(f"{name} must be in {lo}..{hi}, got {n}")
        return n
    return parse


def load_target_scenario(path: str | None, t_final: float | None, sets: list[str] | None = None):
    """The scenario of a file, or the embedded paper scenario when ``path`` is None.

    ``sets`` are ``--set KEY=VALUE`` overrides of the file's keys (validated
    with the file; a new ``seed`` redraws the random initial values).
    """
    from .model.scenario import load_scenario, paper_scenario, paper_scenario_data, read_scenario_file
    if sets:
        from .model.variants import scenario_with_sets
        data = paper_scenario_data() if path is None else read_scenario_file(path)
        # a --set mechanism.file is relative to the scenario file, like the file's own (else the working directory)
        base = None if path is None else Path(path).parent
        sc = scenario_with_sets(data, sets, source="--set" if path is None else f"{path} with --set", base_dir=base)
    else:
        sc = paper_scenario() if path is None else load_scenario(path)
    if t_final is not None:
        sc = sc.with_t_final(t_final)
    return sc


def add_set_option(p: argparse.ArgumentParser) -> None:
    """``--set KEY=VALUE`` (repeatable) on a command that reads a scenario."""
    p.add_argument("--set", metavar="KEY=VALUE", action="append", default=None,
                   help="override a scenario key, e.g. --set parameters.fbar=5 --set seed=3 (repeatable; "
                        "VALUE is TOML; validated like the file)")


def simulate_and_write(sc, settings, out, stages, quiet: bool, dense: bool | None, sample_dt: float,
                       content=None, solution=None):
    """Choose the loop (and say which), simulate with a progress bar, write the run folder.

    Returns ``(run, summary)``.  ``dense`` as in
    :func:`etdac.integrators.auto.choose_backend`; grid samples at
    ``sample_dt`` are kept whenever the dense output is not; ``content`` is
    what ``trajectory.npz`` holds (default :attr:`~etdac.run.TrajectoryContent.REPORT`), ``solution``
    whether the dense solution is saved (default :attr:`~etdac.run.SolutionPolicy.AUTO`).
    """
    from .integrators.hybrid import Record
    from .run import SolutionPolicy, TrajectoryContent, choose, run_scenario, write_outputs
    solution = solution or SolutionPolicy.AUTO
    with stages.stage("prepare"):
        cl, settings, choice = choose(sc, settings, dense)
        if settings.recording.record is Record.EVENTS:
            if solution is SolutionPolicy.ALWAYS:
                raise InputError("--solution", "always saves the dense output, and this run keeps only its event "
                                 f"log ({choice.reason})", "add --record dense, or drop --solution always")
            settings = settings.with_recording(Record.EVENTS, sample_dt)
    if not quiet:
        print(f"backend: {choice.reason}")
    if choice.notice:
        print(f"etdac: note: {choice.notice}", file=sys.stderr)
    with stages.simulation(sc.phases[0].start, sc.t_final) as progress:
        run = run_scenario(sc, progress=progress, resolved=(cl, settings, choice))
        progress(run.solution.t_end)
    with stages.stage("write"):
        summ = write_outputs(run, out, stages.times["simulate"], sample_dt=sample_dt,
                             content=content or TrajectoryContent.REPORT, solution=solution)
    sol = run.solution
    from .integrators.budget import ended
    print(f"{sc.name}: t in [0, {sol.t_end:g}] s, {len(sol.jumps)} jumps, {sol.stats.steps} steps, "
          f"simulation {stages.times['simulate']:.1f} s wall; {ended(sol)}")
    print_table2(summ["agents"])
    return run, summ
