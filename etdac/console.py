"""Terminal output shared by the subcommands: the progress line and the paper's Table 2.

Its own module so that the subcommand modules (``cli_report``, ...) and
``cli`` itself import it, instead of each other.
"""

from __future__ import annotations

import os
import sys
import time


class Progress:
    """A one-line progress bar on a terminal; silent in CI or when piped."""

    def __init__(self, t_final: float, enabled: bool) -> None:
        self.t_final, self.enabled = t_final, enabled
        self.t0 = time.perf_counter()

    def __call__(self, t: float) -> None:
        if not self.enabled:
            return
        frac = min(max(t / self.t_final, 0.0), 1.0)
        bar = "#" * int(30 * frac)
        sys.stderr.write(f"\r  [{bar:<30}] t = {t:8.3f} s / {self.t_final:g} s  "
                         f"({time.perf_counter() - self.t0:5.1f} s)")
        sys.stderr.flush()

    def close(self) -> None:
        if self.enabled:
            sys.stderr.write("\n")


def progress_wanted(quiet: bool) -> bool:
    """Draw the progress line: not asked to be quiet, on a terminal, not in CI."""
    return not quiet and sys.stderr.isatty() and not os.environ.get("CI")


def print_table2(agents: list[dict], out=sys.stdout) -> None:
    """The paper's Table 2 columns observed in this run: total_i and min_i."""
    out.write("agent  total_i  min_i [1e-4 s]  mean interval [1e-4 s]\n")
    for a in agents:
        mn = "-" if a["min_interval"] is None else f"{a['min_interval'] * 1e4:.4f}"
        me = "-" if a["mean_interval"] is None else f"{a['mean_interval'] * 1e4:.2f}"
        out.write(f"{a['agent']:5d}  {a['events']:7d}  {mn:>14}  {me:>22}\n")
