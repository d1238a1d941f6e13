"""What a command shows while it works: its stages with their wall times.

Each stage (simulate, write, verify, report) is timed; on a terminal its name
shows while it runs and its time when it ends, and the simulation draws a
``tqdm`` bar over simulated time that ends at 100 % when ``t_final`` is
reached.  Off a terminal (a pipe, a CI log, ``CI`` set) or with ``--quiet``
nothing is drawn; the times are still kept, for the one summary line a
command prints (:meth:`Stages.line`).
"""

from __future__ import annotations

import contextlib
import os
import sys
import time
from typing import IO, Callable, Iterator


def interactive(quiet: bool, stream: IO | None = None) -> bool:
    """Draw progress: not ``--quiet``, ``stream`` (stderr) a terminal, and not in CI."""
    stream = stream or sys.stderr
    return not quiet and stream.isatty() and not os.environ.get("CI")


class Stages:
    """Timed stages of one command.

    Parameters
    ----------
    enabled : bool
        Draw on ``stream`` (see :func:`interactive`).
    stream : file, optional
        Where the display goes (default stderr, so stdout stays the result).
    """

    def __init__(self, enabled: bool, stream: IO | None = None) -> None:
        self.enabled = enabled
        self.stream = stream or sys.stderr
        self.times: dict[str, float] = {}

    @contextlib.contextmanager
    def stage(self, name: str) -> Iterator[None]:
        """Time the block as stage ``name`` (shown as ``name ...`` then ``name  1.2 s``)."""
        if self.enabled:
            self.stream.write(f"  {name:<9}...")
            self.stream.flush()
        t0 = time.perf_counter()
        try:
            yield
        finally:
            dt = time.perf_counter() - t0
            self.times[name] = self.times.get(name, 0.0) + dt
            if self.enabled:
                self.stream.write(f"\r  {name:<9}{dt:6.1f} s\n")
                self.stream.flush()

    @contextlib.contextmanager
    def simulation(self, t_start: float, t_final: float) -> Iterator[Callable[[float], None]]:
        """Stage ``simulate`` with a bar over simulated time; yields the solver's progress callback.

        The callback takes the current time ``t``.  The solver reports every few
        thousand steps, not at the end, so the caller reports the solution's
        ``t_end`` last: the bar then stands at 100 % exactly when ``t_final``
        was reached, and where the run stopped otherwise.
        """
        if not self.enabled:
            t0 = time.perf_counter()
            try:
                yield lambda t: None
            finally:
                self.times["simulate"] = self.times.get("simulate", 0.0) + time.perf_counter() - t0
            return
        from tqdm import tqdm
        span = max(t_final - t_start, 1e-300)
        bar = tqdm(total=100.0, file=self.stream, leave=True, dynamic_ncols=True,
                   bar_format="  simulate {elapsed_s:6.1f} s {bar} {n:5.1f} % of t_final = " + f"{t_final:g} s")
        def progress(t: float) -> None:
            bar.n = min(100.0, 100.0 * (t - t_start) / span)
            bar.refresh()

        t0 = time.perf_counter()
        try:
            yield progress
        finally:
            bar.close()
            dt = time.perf_counter() - t0
            self.times["simulate"] = self.times.get("simulate", 0.0) + dt

    def line(self) -> str:
        """``stages: simulate 2.1 s, write 0.4 s (total 2.5 s wall)``."""
        parts = ", ".join(f"{k} {v:.1f} s" for k, v in self.times.items())
        return f"stages: {parts} (total {sum(self.times.values()):.1f} s wall)"
