"""``DIR/table1.pdf``: the paper's Table 1 beside the measured one, the trade-off, each mechanism's windows.

A matplotlib PdfPages document drawn from ``table1.json`` and the rows in
``DIR/runs``.  The algorithms cited in the paper's Table 1 were available only
as abstracts: no built-in is presented as a cited author's law.  A built-in
is said to stand for a column of the paper's table only as "same family", by
the paper's own description of that column's triggering function (its
Section I): a constant term in the trigger (threshold) or a dynamically
updated internal variable (girard).
"""

from __future__ import annotations

import json
import textwrap
from pathlib import Path

import numpy as np

from .judge import PROPERTIES, final_index, final_xt
from .plan import WINDOW_S, Kind

#: The paper's Table 1 (paper.tex, label tab1): its columns (citation keys) and the properties each is ticked for.
PAPER_COLUMNS = ("Kia2014cdcdynamic", "Kia2015autodistributed", "George2018cdcdistributed", "Yu2021itnecdistributed",
                 "Xing2020tcnsrobust", "this paper")
PAPER_TICKS = {"initialization": (0, 0, 1, 1, 1, 1), "no_global_information": (1, 1, 0, 0, 1, 1),
               "zero_error": (0, 0, 1, 1, 0, 1), "uniform_miet": (1, 1, 0, 0, 1, 1)}
PAPER_ROWS = {"initialization": "avoiding specific initialization", "no_global_information":
              "requiring no global information", "zero_error": "guaranteeing a zero estimation error",
              "uniform_miet": "a positive and uniform minimum inter-event interval"}
#: Which column of the paper's table a built-in stands for ("same family" only; the paper's law is its own row).
FAMILY = {"xu-dynamic": "this paper (eqs. 1-9, our implementation)",
          "threshold": "same family as Kia2014, Kia2015, Xing2020 (a constant term in the trigger, Sec. I)",
          "girard": "same family as George2018, Yu2021 (a dynamic internal variable, Sec. I)"}
COLORS = {"holds": "#b7e1b0", "contradicted": "#f4b6b0", "inconclusive": "#f3e3a6", "not-applicable": "#d9d9d9"}


def _rows(out: Path) -> list:
    from .command import RUNS
    from ..sweep.store import read_table
    t = read_table(out / RUNS)
    return t.to_pylist() if t is not None else []


def _paper_table(ax) -> None:
    ax.axis("off")
    cells = [["\u2713" if PAPER_TICKS[p][k] else "" for k in range(len(PAPER_COLUMNS))] for p in PROPERTIES]
    t = ax.table(cellText=cells, rowLabels=[PAPER_ROWS[p] for p in PROPERTIES],
                 colLabels=[c.replace("2014", "2014\n").replace("2015", "2015\n").replace("2018", "2018\n")
                            .replace("2021", "2021\n").replace("2020", "2020\n") for c in PAPER_COLUMNS],
                 loc="center", cellLoc="center")
    t.auto_set_font_size(False)
    t.set_fontsize(7)
    t.scale(1, 2.2)
    ax.set_title("The paper's Table 1 (its ticks, as printed)", fontsize=10)


def _measured_table(ax, doc: dict) -> None:
    ax.axis("off")
    ids = [e["id"] for e in doc["mechanisms"]]
    cells = [[e["properties"][p]["verdict"] for p in PROPERTIES] for e in doc["mechanisms"]]
    t = ax.table(cellText=cells, rowLabels=ids, colLabels=list(PROPERTIES), loc="center", cellLoc="center")
    t.auto_set_font_size(False)
    t.set_fontsize(8)
    t.scale(1, 1.6)
    for (r, c), cell in t.get_celld().items():
        if r >= 1 and c >= 0:
            cell.set_facecolor(COLORS.get(cells[r - 1][c], "white"))
    ax.set_title("Measured (etdac table1): verdict per mechanism id", fontsize=10)


def _page_tables(pdf, doc: dict, meta: dict) -> None:
    import matplotlib.pyplot as plt
    fig = plt.figure(figsize=(8.27, 11.69))
    _paper_table(fig.add_axes([0.40, 0.70, 0.57, 0.22]))
    _measured_table(fig.add_axes([0.22, 0.40, 0.74, 0.24]), doc)
    lines = ["Rows of the measured table are our mechanism ids (etdac mechanisms). The cited algorithms were "
             "available only as abstracts: no row is a cited author's law. What each id stands for in the paper's "
             "table:"]
    lines += [f"  {m}: {FAMILY.get(m, 'no column of the paper (a variant or a bound of ours)')}"
              for m in (e["id"] for e in doc["mechanisms"])]
    lines += ["", f"Main runs: {meta['seeds']} seed(s) x {meta['t_final_s']:g} s; initialization Monte Carlo: "
              f"{meta['init_draws_per_kind']} draws per kind x {meta['init_t_final_s']:g} s; windows of "
              f"{meta['window_s']:g} s; {meta['storm_rule']}.",
              f"{meta['runs']} runs; " + "; ".join(
                  f"{v['computed']} computed in {v['wall_s']:.0f} s wall on {v['workers']} workers at {v['at']} "
                  f"(1-min load {v['load_1min_at_end']:.2f} at the end)"
                  for v in [x for x in meta.get("invocations", []) if x.get("computed")][-2:] or [meta])
              + ". Verdicts and evidence: table1.json; the rules: docs/table1.md."]
    fig.text(0.06, 0.36, "\n".join(textwrap.fill(x, 110, subsequent_indent="    ") if x else "" for x in lines),
             fontsize=7.5, va="top", family="monospace")
    fig.suptitle(f"Table 1 measured on scenario {meta['scenario']}", fontsize=13, y=0.97)
    pdf.savefig(fig)
    plt.close(fig)


def _by_mechanism(rows: list, kinds: tuple) -> dict:
    out: dict = {}
    for r in rows:
        if r.get("kind") in kinds and r.get("status") != "error":
            out.setdefault(r["mechanism"], []).append(r)
    return {k: sorted(v, key=lambda r: (r["kind"], r["seed"])) for k, v in out.items()}


def _init_panel(ax, rows: list) -> None:
    """Final-window max |x~| of every initialization run, by kind, with the band of the verdict."""
    from .judge import INIT_FACTOR, convergence_band
    kinds = (Kind.INIT_DEFAULT, Kind.INIT_Z_NONZERO, Kind.INIT_Z_ZERO, Kind.INIT_NONZERO, Kind.INIT_ZERO)
    labels = ("default", "z(0) drawn\nsum != 0", "z(0) drawn\nsum = 0", "z, c, c_hat drawn\nsum z != 0",
              "z, c, c_hat drawn\nsum z = 0")
    done = [r for r in rows if r["status"] == "ok"]
    for k, kind in enumerate(kinds):
        y = [final_xt(r) for r in done if r["kind"] == kind.value]
        if y:
            ax.plot(k + np.linspace(-0.15, 0.15, len(y)), y, "o", ms=5)
    refs = [final_xt(r) for r in done if r["kind"] == Kind.INIT_DEFAULT.value]
    if refs:
        ax.axhline(max(INIT_FACTOR * max(refs), convergence_band()), color="k", ls="--", lw=1,
                   label="band of the verdict")
        ax.legend(fontsize=7)
    ax.set_xticks(range(len(kinds)), labels, fontsize=7)
    ax.set_xlim(-0.6, len(kinds) - 0.4)
    ax.set_yscale("log")
    ax.set_ylabel("final-window max |x~| [x]")
    ax.grid(True, which="both", alpha=0.3)
    ax.set_title("initialization Monte Carlo (one point per run)", fontsize=9)
    if len(done) < len(rows):
        ax.text(0.5, 0.5, f"{len(rows) - len(done)} of {len(rows)} runs ended early: no final window",
                ha="center", transform=ax.transAxes, fontsize=8)


def _page_tradeoff(pdf, doc: dict, main: dict) -> None:
    import matplotlib.pyplot as plt
    fig = plt.figure(figsize=(8.27, 11.69))
    ax = fig.add_axes([0.12, 0.45, 0.8, 0.45])
    cmap = plt.get_cmap("tab10")
    notes = []
    for k, e in enumerate(doc["mechanisms"]):
        rows = main.get(e["id"], [])
        done = [r for r in rows if r["status"] == "ok"]
        rate = [np.array([np.nan if v is None else v for v in r["w_rate"]])[final_index(r)] for r in done]
        err = [final_xt(r) for r in done]
        pos = [(a, b) for a, b in zip(rate, err) if a > 0 and np.isfinite(b) and b > 0]
        if pos:
            ax.scatter(*zip(*pos), color=cmap(k), label=e["id"], s=40, zorder=3)
        elif done:
            for m, b in enumerate(err):
                ax.axhline(b, color=cmap(k), ls="--", lw=1, label=f"{e['id']} (no events)" if m == 0 else None)
            notes.append(f"{e['id']}: no broadcasts (rate 0 has no place on a log axis): dashed line at its error")
        if len(done) < len(rows):
            notes.append(f"{e['id']}: {len(rows) - len(done)} run(s) ended early "
                         f"(t_end {min(r['t_end'] for r in rows):.3g} s): no final window, not plotted")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("broadcast rate in the last window [1/s per agent]")
    ax.set_ylabel("max |x~| in the last window [x]")
    ax.set_title("Trade-off: one point per mechanism and seed (main runs)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    cols = ["broadcasts_per_agent_per_s_first_window", "broadcasts_per_agent_per_s_last_window",
            "final_window_max_abs_xtilde_x", "min_interval_ms"]
    fmt = lambda v: "-" if v is None else f"{v:.4g}"  # noqa: E731
    tab = fig.add_axes([0.2, 0.12, 0.76, 0.22])
    tab.axis("off")
    t = tab.table(cellText=[[fmt(e["measured"].get(c)) for c in cols] for e in doc["mechanisms"]],
                  rowLabels=[e["id"] for e in doc["mechanisms"]],
                  colLabels=["rate, first\nwindow [1/s/agent]", "rate, last\nwindow [1/s/agent]",
                             "final-window\nmax |x~| [x]", "min interval\n[ms]"], loc="center", cellLoc="center")
    t.auto_set_font_size(False)
    t.set_fontsize(8)
    t.scale(1, 1.5)
    tab.set_title("Measured columns (rates: mean over seeds; error: max over seeds; interval: min over seeds)",
                  fontsize=9)
    if notes:
        fig.text(0.08, 0.08, "\n".join(notes), fontsize=7.5, va="top")
    pdf.savefig(fig)
    plt.close(fig)


def _series(r: dict, name: str) -> tuple:
    start = np.array(r["w_start"], dtype=float)
    cov = np.array(r["w_covered"], dtype=float)
    y = np.array([np.nan if v is None else v for v in r[name]], dtype=float)
    return start + cov / 2, y


def _page_mechanism(pdf, e: dict, rows: list, init: list) -> None:
    import matplotlib.pyplot as plt
    fig = plt.figure(figsize=(8.27, 11.69))
    a1, a2 = fig.add_axes([0.12, 0.71, 0.35, 0.21]), fig.add_axes([0.61, 0.71, 0.35, 0.21])
    _init_panel(fig.add_axes([0.12, 0.45, 0.84, 0.15]), init)
    for r in rows:
        t, y = _series(r, "w_xt_max")
        ok = np.isfinite(y) & (y > 0)
        a1.plot(t[ok], y[ok], "o-", ms=3, label=f"seed {r['seed']}")
        t, y = _series(r, "w_min_interval")
        ok = np.isfinite(y) & (y > 0)
        if ok.any():   # continuous communication has no intervals: the panel says so instead
            a2.plot(t[ok], y[ok] * 1e3, "o-", ms=3, label=f"seed {r['seed']}")
    for ax, what in ((a1, "max |x~| per window [x]"), (a2, "min interval per window [ms]")):
        ax.set_yscale("log")
        ys = np.concatenate([ln.get_ydata() for ln in ax.get_lines()] or [np.zeros(0)])
        if ys.size and ys.max() <= ys.min() * (1 + 1e-6):   # constant to round-off (periodic's h): show it flat
            ax.set_ylim(ys.min() / 1.5, ys.max() * 1.5)
        ax.set_xlabel("t [s] (window midpoints)")
        ax.set_title(f"windows of W = {WINDOW_S:g} s", fontsize=8)
        ax.set_ylabel(what)
        ax.grid(True, which="both", alpha=0.3)
        if ax.has_data():
            ax.legend(fontsize=7)
        else:
            ax.text(0.5, 0.5, "no intervals (no events)" if ax is a2 else "no window", ha="center",
                    transform=ax.transAxes)
    blocks = []
    for p in PROPERTIES:
        v = e["properties"][p]
        text = v["evidence"] if len(v["evidence"]) <= 1500 else v["evidence"][:1500] + " ... (in full: table1.json)"
        blocks.append(textwrap.fill(f"{p}: {v['verdict'].upper()}. {text}", 128))
    fig.text(0.06, 0.39, "\n\n".join(blocks), fontsize=6.2, va="top", family="monospace")
    fig.suptitle(f"{e['id']}: windows of the main runs and the evidence", fontsize=12, y=0.97)
    pdf.savefig(fig)
    plt.close(fig)


def build_table1_report(plan, out: Path) -> Path:
    """Write ``out/table1.pdf`` from ``table1.json``, ``table1-run.json`` and the rows; returns its path."""
    import matplotlib
    matplotlib.use("Agg")
    from matplotlib.backends.backend_pdf import PdfPages
    from .command import META, TABLE
    doc = json.loads((out / TABLE).read_text(encoding="utf-8"))
    meta = json.loads((out / META).read_text(encoding="utf-8"))
    keys = {r.key for r in plan.runs}
    mine = [r for r in _rows(out) if r["key"] in keys]
    main = _by_mechanism(mine, (Kind.MAIN.value,))
    init = _by_mechanism(mine, tuple(k.value for k in Kind if k is not Kind.MAIN))
    path = out / "table1.pdf"
    tmp = out / ".table1.pdf.tmp"
    with PdfPages(tmp) as pdf:
        _page_tables(pdf, doc, meta)
        _page_tradeoff(pdf, doc, main)
        for e in doc["mechanisms"]:
            _page_mechanism(pdf, e, main.get(e["id"], []), init.get(e["id"], []))
    tmp.replace(path)
    return path
