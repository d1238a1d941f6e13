"""Terminal output shared by the subcommands: the paper's Table 2 (progress: :mod:`etdac.progress`).

Its own module so that the subcommand modules (``cli_report``, ...) and
``cli`` itself import it, instead of each other.
"""

from __future__ import annotations

import sys


def print_table2(agents: list[dict], out=None) -> None:
    """The paper's Table 2 columns observed in this run: total_i and min_i (in ms, as everywhere)."""
    out = out or sys.stdout   # looked up per call: a default bound at import time outlives a redirected stdout
    out.write("agent  total_i  min_i [ms]  mean interval [ms]\n")
    for a in agents:
        mn = "-" if a["min_interval"] is None else f"{a['min_interval'] * 1e3:.4f}"
        me = "-" if a["mean_interval"] is None else f"{a['mean_interval'] * 1e3:.3f}"
        out.write(f"{a['agent']:5d}  {a['events']:7d}  {mn:>10}  {me:>18}\n")
