"""``etdac plot DIR QUANTITY...`` (a quick look) and ``etdac compare RUN1 RUN2`` (two runs side by side).

Both read run folders through :func:`etdac.results.load_run` (checked like
``report`` does); bad input is one line on stderr and exit code 2.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

from .exitcodes import EXIT_OK
from .model.errors import InputError

#: Quantities ``plot`` draws: name -> (array in trajectory.npz, y label, per pair?)
QUANTITIES = {
    "x": ("x", r"$x_i(t)$", False), "xtilde": ("xtilde", r"$\tilde x_i(t)$", False),
    "r": ("r", r"$r_i(t)$", False), "rbar": ("rbar", r"$\bar r(t)$ of agent $i$", False),
    "f": ("f", r"$f_i(t)$", False), "z": ("z", r"$z_i(t)$", False), "e": ("e", r"$e_i(t)$", False),
    "eta": ("eta", r"$\eta_i(t)$", False), "u": ("u", r"$u_i(t)$", False),
    "c": ("c", r"$c_{ij}(t)$", True), "c_hat": ("c_hat", r"$\hat c_{ij}(t)$", True),
    "events": ("event_time", "agent", False),
}
_FORMATS = (".png", ".pdf", ".svg")


def add_parser(subparsers) -> None:
    """Register ``plot`` and ``compare``."""
    p = subparsers.add_parser("plot", help="quick plot of quantities of a run folder",
                              description="Plot quantities of a run folder, one panel each, against t [s].")
    p.add_argument("dir", metavar="DIR", help="run folder written by etdac simulate")
    p.add_argument("quantities", metavar="QUANTITY", nargs="+", choices=list(QUANTITIES),
                   help=f"one or more of {', '.join(QUANTITIES)} (z, e, eta, u need simulate --trajectory full)")
    p.add_argument("--agents", metavar="I", type=int, nargs="+", default=None,
                   help="agents to show, from 1 (default all; for c, c_hat: the pairs (i, j) with i among them)")
    p.add_argument("--window", metavar=("T0", "T1"), type=float, nargs=2, default=None, help="time window [s]")
    p.add_argument("--out", metavar="FILE", default=None,
                   help="image to write (.png, .pdf or .svg; default DIR/plot-<quantities>.png)")
    p.set_defaults(func=run_plot)
    c = subparsers.add_parser("compare", help="compare two run folders",
                              description="Table 2 side by side, event-count and interval differences, the largest "
                                          "trajectory differences on the common sample grid, and whether the two "
                                          "runs are of the same scenario.")
    c.add_argument("run1", metavar="RUN1")
    c.add_argument("run2", metavar="RUN2")
    c.set_defaults(func=run_compare)


# --------------------------------------------------------------------------
# plot
# --------------------------------------------------------------------------
def _agents(args, n: int) -> list[int]:
    agents = args.agents or list(range(1, n + 1))
    bad = [a for a in agents if not 1 <= a <= n]
    if bad:
        raise InputError("--agents", f"agent {bad[0]} does not exist (the run has agents 1..{n})")
    return sorted(set(agents))


def _window(args, t: np.ndarray) -> tuple[float, float]:
    if args.window is None:
        return float(t[0]), float(t[-1])
    t0, t1 = args.window
    if not (math.isfinite(t0) and math.isfinite(t1) and t0 < t1):
        raise InputError("--window", f"[{t0!r}, {t1!r}] is not a window T0 < T1", "e.g. --window 11 12")
    if t1 < t[0] or t0 > t[-1]:
        raise InputError("--window", f"[{t0:g}, {t1:g}] s is outside the run [{t[0]:g}, {t[-1]:g}] s")
    return t0, t1


def _out_path(args) -> Path:
    out = Path(args.out) if args.out else Path(args.dir) / f"plot-{'-'.join(args.quantities)}.png"
    if out.suffix.lower() not in _FORMATS:
        raise InputError("--out", f"{str(out)!r} does not end in {', '.join(_FORMATS)}", "e.g. --out x.png")
    if out.is_dir():
        raise InputError("--out", f"{str(out)!r} is a folder", "give a file name")
    if not out.parent.is_dir():
        raise InputError("--out", f"folder {str(out.parent)!r} does not exist", "create it first")
    return out


def state_label(mech) -> tuple[str, str]:
    """The y label and unit of the ``f`` slot: the paper's ``f_i`` [-] or the mechanism's state (name, unit).

    InputError when the slot holds nothing (a mechanism without a state; ``static``: the unused fbar_i)."""
    from .model.mechanism import Law, Trigger
    if mech.law is Law.PAPER and mech.trigger is Trigger.DYNAMIC:
        return r"$f_i(t)$", "-"
    if mech.state is None:
        raise InputError("f", f"mechanism {mech.id} has no state: the f_i slot of its trajectory holds nothing "
                         "(a constant)", "plot x, xtilde, e, c or events")
    return rf"${mech.state.name}_i(t)$", mech.state.unit


def _panel(ax, traj, name: str, agents: list[int], lo: float, hi: float, mech=None) -> None:
    key, label, per_pair = QUANTITIES[name]
    unit = "-"
    if name == "f" and mech is not None:
        label, unit = state_label(mech)
    if key not in traj:
        raise InputError(name, "is not in this run's trajectory.npz", "simulate with --trajectory full")
    if name == "events":
        ea, et = traj["event_agent"], traj["event_time"]
        for a in agents:
            te = et[(ea == a) & (et >= lo) & (et <= hi)]
            ax.vlines(te, a - 0.4, a + 0.4, linewidth=0.5, color="black")
        ax.set_ylabel("agent (events)")
        if len(agents) <= 20:
            ax.set_yticks(agents)
        return
    t = traj.t
    sel = (t >= lo) & (t <= hi)
    Y = traj[key]
    if per_pair:
        cols = [(k, i, j) for k, (i, j) in enumerate(traj["pairs"]) if i in agents and i < j]
        for k, i, j in cols:
            ax.plot(t[sel], Y[sel, k], linewidth=0.8, label=f"{i}-{j}")
    else:
        for a in agents:
            ax.plot(t[sel], Y[sel, a - 1], linewidth=0.8, label=f"{a}")
    ax.set_ylabel(f"{label} [{unit}]")
    if len(agents) <= 12:
        ax.legend(fontsize=6, ncol=2, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)


def run_plot(args: argparse.Namespace) -> int:
    """``etdac plot DIR QUANTITY... [--agents I...] [--window T0 T1] [--out FILE]``."""
    from .results import load_run
    run = load_run(args.dir)
    out = _out_path(args)
    traj = run.trajectory
    agents = _agents(args, run.scenario.n_agents)
    lo, hi = _window(args, traj.t)
    from matplotlib.figure import Figure
    fig = Figure(figsize=(7.0, 1.2 + 1.6 * len(args.quantities)), layout="constrained")
    axes = fig.subplots(len(args.quantities), 1, sharex=True, squeeze=False)[:, 0]
    for ax, name in zip(axes, args.quantities):
        _panel(ax, traj, name, agents, lo, hi, run.scenario.mechanism)
        ax.grid(True, linewidth=0.3)
    axes[-1].set_xlabel("time $t$ [s]")
    axes[-1].set_xlim(lo, hi)
    fig.suptitle(f"{run.scenario.name}: {', '.join(args.quantities)}", fontsize=9)
    from .run import atomic_write
    import io
    buf = io.BytesIO()
    fig.savefig(buf, format=out.suffix[1:].lower(), dpi=150, metadata=None if out.suffix != ".png" else {})
    atomic_write(out, buf.getvalue())
    print(f"wrote {out}")
    return EXIT_OK


# --------------------------------------------------------------------------
# compare
# --------------------------------------------------------------------------
def _diff_keys(a, b, prefix: str = "") -> list[str]:
    """Dotted keys at which two scenario mappings differ."""
    if isinstance(a, dict) and isinstance(b, dict):
        out = []
        for k in sorted(set(a) | set(b)):
            out += _diff_keys(a.get(k), b.get(k), f"{prefix}{k}.")
        return out
    return [] if a == b else [prefix.rstrip(".")]


def _common(t1: np.ndarray, t2: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Common sample times (the last sample at a repeated time: after a jump) and their indices."""
    def last(t):
        rev = t[::-1]
        u, idx = np.unique(rev, return_index=True)
        return u, t.size - 1 - idx
    u1, i1 = last(t1)
    u2, i2 = last(t2)
    common, a, b = np.intersect1d(u1, u2, assume_unique=True, return_indices=True)
    return common, i1[a], i2[b]


def compare_runs(r1, r2) -> list[str]:
    """The lines ``etdac compare`` prints (times in s, intervals in ms)."""
    from .results import RunResult  # noqa: F401 - typing only
    lines = []
    s1, s2 = r1.scenario.to_dict(), r2.scenario.to_dict()
    diff = _diff_keys(s1, s2)
    lines.append("same scenario" if not diff else f"different scenarios: {', '.join(diff[:12])}"
                 + (" ..." if len(diff) > 12 else ""))
    m1, m2 = r1.scenario.mechanism, r2.scenario.mechanism
    lines.append(f"mechanism: {m1.id}" + ("" if m1.digest == m2.digest else f" vs {m2.id} (different triggering laws: "
                                          "the event counts and intervals below are of two different mechanisms)"))
    b1, b2 = r1.summary.solver, r2.summary.solver
    lines.append(f"solver: {b1.backend.value}/{b1.recording.record.value} rtol {b1.steps.rtol:g} vs "
                 f"{b2.backend.value}/{b2.recording.record.value} rtol {b2.steps.rtol:g}")
    lines.append(f"horizon: {r1.summary.t_end:g} s vs {r2.summary.t_end:g} s")
    lines.append("")
    lines.append("agent  total_i (1)  total_i (2)  diff   min_i [ms] (1)  min_i [ms] (2)  diff [ms]")
    ms = lambda v: "-" if v is None else f"{v * 1e3:.4f}"  # noqa: E731
    a2 = {a.agent: a for a in r2.summary.agents}
    tot1 = tot2 = 0
    for a in r1.summary.agents:
        b = a2.get(a.agent)
        tot1 += a.events
        tot2 += b.events if b else 0
        if b is None:
            lines.append(f"{a.agent:5d}  {a.events:11d}  {'-':>11}")
            continue
        dmin = "-" if a.min_interval is None or b.min_interval is None else f"{(b.min_interval - a.min_interval) * 1e3:+.4f}"
        lines.append(f"{a.agent:5d}  {a.events:11d}  {b.events:11d}  {b.events - a.events:+5d}  "
                     f"{ms(a.min_interval):>14}  {ms(b.min_interval):>14}  {dmin:>9}")
    lines.append(f"total  {tot1:11d}  {tot2:11d}  {tot2 - tot1:+5d}")
    lines.append("")
    t, i1, i2 = _common(r1.trajectory.t, r2.trajectory.t)
    if t.size == 0 or r1.scenario.n_agents != r2.scenario.n_agents:
        lines.append("no common sample times (or different agents): trajectories not compared")
        return lines
    lines.append(f"largest differences on the {t.size} common sample times in [{t[0]:g}, {t[-1]:g}] s:")
    for name in ("x", "xtilde", "f", "c", "c_hat"):
        if name not in r1.trajectory or name not in r2.trajectory:
            continue
        if name == "f" and m1.digest != m2.digest:   # the f_i slot holds each mechanism's own state
            lines.append(f"  f       not compared: the f_i slot holds {m1.id}'s and {m2.id}'s own states")
            continue
        A, B = r1.trajectory[name][i1], r2.trajectory[name][i2]
        if A.shape != B.shape:
            continue
        d = np.abs(A - B)
        k, col = np.unravel_index(int(np.argmax(d)), d.shape)
        lines.append(f"  {name:7s} max |diff| = {d[k, col]:.3e} at t = {t[k]:.6g} s (column {col + 1})")
    return lines


def run_compare(args: argparse.Namespace) -> int:
    """``etdac compare RUN1 RUN2``."""
    from .results import load_run
    r1, r2 = load_run(args.run1), load_run(args.run2)
    print("\n".join(compare_runs(r1, r2)))
    return EXIT_OK
