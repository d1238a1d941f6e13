"""``DIR/identify-report.pdf``: the ranking of an identify search, drawn (matplotlib, no LaTeX needed).

Pages: the summary (the search, the halving, the best candidates and whether
they are separated beyond seed noise, where the base graph ranks); the top 10
candidates, each drawn as a graph with its Table 2 beside the target's; the
distribution of distances; the totals of the best candidate and of the base
graph against the target; and, when ``DIR/rejudge.json`` exists, the
long-horizon verdicts on the candidates that fit.
"""

from __future__ import annotations

import json
import math
import textwrap
from pathlib import Path

import numpy as np

from .distance import ROWS
from .search import RANKING, SUMMARY, equivalent_to_best, read_ranking

PDF = "identify-report.pdf"
REJUDGE = "rejudge.json"
TOP = 10


def fit_numbers(total, target_total) -> dict:
    """Spearman rank correlation, median and largest ``|log(ours/target)|`` of the totals (the issue's test)."""
    from scipy.stats import spearmanr
    o, p = np.asarray(total, dtype=float), np.asarray(target_total, dtype=float)
    lr = np.abs(np.log(o / p))
    rho = spearmanr(o, p).statistic
    return {"rank_correlation": float(rho), "median_abs_log_ratio": float(np.median(lr)),
            "max_abs_log_ratio": float(lr.max()),
            "fits": bool(rho >= 0.85 and np.median(lr) <= 0.3 and lr.max() <= 0.6)}


def best_per_candidate(rows: list[dict]) -> list[dict]:
    """Each candidate once, at its best horizon, in ranking order."""
    seen, out = set(), []
    for r in sorted(rows, key=lambda r: r["rank"]):
        if r["candidate_id"] not in seen:
            seen.add(r["candidate_id"])
            out.append(r)
    return out


def _draw_graph(ax, ident, row) -> None:
    groups = ident.groups
    pos = {}
    for g, grp in enumerate(groups):
        for k, a in enumerate(grp):
            ang = math.pi * (0.75 - 2 * k / len(grp)) if len(grp) > 1 else 0.0
            pos[a] = (3.0 * g + math.cos(ang), math.sin(ang))
    first = {tuple(map(int, e.split("-"))) for e in row["edges_phase1"].split()}
    last_key = max(k for k in range(1, 10) if f"edges_phase{k}" in row and row[f"edges_phase{k}"] is not None)
    last = {tuple(map(int, e.split("-"))) for e in (row[f"edges_phase{last_key}"] or "").split()}
    for a, b in sorted(first | last):
        (x0, y0), (x1, y1) = pos.get(a, (0, 0)), pos.get(b, (0, 0))
        only_early = (a, b) in first and (a, b) not in last
        ax.plot([x0, x1], [y0, y1], ls="--" if only_early else "-", color="0.55" if only_early else "k", lw=1.2,
                zorder=1)
    for a, (x, y) in pos.items():
        ax.scatter([x], [y], s=170, color="white", edgecolor="k", zorder=2)
        ax.text(x, y, str(a), ha="center", va="center", fontsize=8, zorder=3)
    ax.set_xlim(-1.5, 3.0 * (len(groups) - 1) + 1.5)
    ax.set_ylim(-1.4, 1.4)
    ax.set_aspect("equal")
    ax.axis("off")


def _table_text(ident, row) -> list[list[str]]:
    t = ident.target
    cells = []
    for name, ours, theirs, scale in (("total", row["total_mean"], t.total, 1.0),
                                      ("min", row["min_mean"], t.min, 1e4),
                                      ("low", row["low_mean"], t.low, 1e4)):
        cells.append([f"{name} ours"] + [f"{v * scale:.0f}" for v in ours])
        cells.append([f"{name} paper"] + [f"{v * scale:.0f}" for v in theirs])
    return cells


def _text_page(pdf, title: str, lines: list[str]) -> None:
    import matplotlib.pyplot as plt
    fig = plt.figure(figsize=(8.27, 11.69))
    fig.text(0.07, 0.95, title, fontsize=15, weight="bold", va="top")
    y = 0.91
    for line in lines:
        for part in textwrap.wrap(line, 100) or [""]:
            fig.text(0.07, y, part, fontsize=9, va="top", family="monospace" if line.startswith("  ") else None)
            y -= 0.0165
    pdf.savefig(fig)
    plt.close(fig)


def summary_lines(ident, rows: list[dict], summary: dict) -> list[str]:
    per = best_per_candidate(rows)
    best = per[0]
    eq = equivalent_to_best(per)
    first = (summary.get("invocations") or [{}])[0]
    lines = [f"Spec {summary.get('source')}: {summary.get('candidates')} candidates x {len(ident.horizons)} horizons "
             f"({', '.join(f'{h:g}' for h in ident.horizons)} s).",
             "Distance: weighted mean over the rows total, min, low of mean_i log(ours_i/paper_i)^2; weights "
             + ", ".join(f"{k} {w:g}" for k, w in zip(ROWS, ident.distance.weights)) + ".",
             f"Successive halving: rounds of {', '.join(str(r) for r in ident.rounds)} seeds, keeping the best "
             f"{ident.keep:g} of the candidates each time: {summary.get('runs')} runs instead of "
             f"{summary.get('flat_runs')} for every candidate on {ident.rounds[-1]} seeds "
             f"({summary.get('flat_runs', 0) / max(summary.get('runs', 1), 1):.2f}x fewer).",
             f"First recorded invocation: {first.get('computed', '?')} runs computed in {first.get('wall_s', math.nan):.0f} s "
             f"on {first.get('workers', '?')} workers (1-min load at its end {first.get('load_1min_at_end', math.nan):.2f}); "
             "rows of interrupted invocations are reused by the next and counted only below.",
             f"The rows cost {summary.get('cpu_s_of_rows', math.nan):.0f} s of worker CPU in all "
             f"({summary.get('cpu_s_of_rows', math.nan) / 120:.1f} min on 2 idle cores) and "
             f"{summary.get('wall_s_of_rows', math.nan):.0f} s of worker wall time (the machine was shared).",
             "",
             f"Best: {best['candidate_id']} at T = {best['t_final']:g} s, distance {best['distance']:.4f} "
             f"(sd over seeds {best['distance_sd']:.4f}, {best['seeds_run']} seeds); parts total "
             f"{best['distance_total']:.4f}, min {best['distance_min']:.4f}, low {best['distance_low']:.4f}.",
             f"  group graphs: " + " | ".join(best.get(f"group{g + 1}_edges") or "" for g in range(len(ident.groups)))]
    fit = fit_numbers(best["total_mean"], ident.target.total)
    lines.append(f"Its totals against the paper's: rank correlation {fit['rank_correlation']:.2f}, median "
                 f"|log ratio| {fit['median_abs_log_ratio']:.2f}, largest {fit['max_abs_log_ratio']:.2f} "
                 f"({'meets' if fit['fits'] else 'misses'} >= 0.85, <= 0.3, <= 0.6).")
    base = [r for r in per if r["is_base_graph"]]
    if base:
        b = base[0]
        fb = fit_numbers(b["total_mean"], ident.target.total)
        pos = per.index(b) + 1
        lines += ["", f"The base scenario's graph ({b['candidate_id']}, the assumed rings) ranks {pos} of {len(per)} "
                  f"candidates at its best horizon T = {b['t_final']:g} s: distance {b['distance']:.4f} "
                  f"({b['seeds_run']} seeds); its totals: rank correlation {fb['rank_correlation']:.2f}, median "
                  f"|log ratio| {fb['median_abs_log_ratio']:.2f}, largest {fb['max_abs_log_ratio']:.2f}."]
    lines.append("")
    fitting = [r for r in per if fit_numbers(r["total_mean"], ident.target.total)["fits"]]
    lines.append(f"Candidates whose totals meet the thresholds (rank correlation >= 0.85, median |log ratio| <= 0.3, "
                 f"largest <= 0.6): {len(fitting)}" + (": " + ", ".join(
                     f"#{per.index(r) + 1} {r['candidate_id']} (" + " | ".join(
                         r.get(f"group{g + 1}_edges") or "" for g in range(len(ident.groups))) + ")"
                     for r in fitting[:8]) if fitting else "") + ".")
    if len(eq) <= 1:
        lines.append("Separation: the best candidate is separated from every other one run on as many seeds by more "
                     "than twice the standard error of the difference of mean distances.")
    else:
        lines.append(f"Separation: {len(eq)} candidates are within twice the standard error of the difference from "
                     "the best: Table 2 does not determine the graph among them. The equivalent candidates:")
        for r in eq[:30]:
            lines.append(f"  {r['candidate_id']:>14}  T={r['t_final']:>4g} s  d={r['distance']:.4f} "
                         f"+-{(r['distance_se'] or 0):.4f} (se)  " + " | ".join(
                             r.get(f"group{g + 1}_edges") or "" for g in range(len(ident.groups))))
        if len(eq) > 30:
            lines.append(f"  ... and {len(eq) - 30} more (ranking.parquet)")
    return lines


def build_identify_report(ident, out: Path) -> Path:
    """Write ``out/identify-report.pdf`` from ``out/ranking.parquet`` and ``out/identify.json``; returns its path."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.backends.backend_pdf import PdfPages
    rows = read_ranking(out)
    summary = json.loads((out / SUMMARY).read_text(encoding="utf-8"))
    per = best_per_candidate(rows)
    path = out / PDF
    tmp = out / f".{PDF}.tmp"
    with PdfPages(tmp) as pdf:
        _text_page(pdf, f"etdac identify: {ident.name}", summary_lines(ident, rows, summary))
        top = per[:TOP]
        for page in range(0, len(top), 5):
            fig, axes = plt.subplots(5, 2, figsize=(8.27, 11.69), gridspec_kw={"width_ratios": [1, 2.3]})
            fig.suptitle(f"Top candidates {page + 1}-{min(page + 5, len(top))} (each at its best horizon; "
                         "dashed: links only before the switch)", fontsize=10)
            for k in range(5):
                gax, tax = axes[k]
                tax.axis("off")
                if page + k >= len(top):
                    gax.axis("off")
                    continue
                r = top[page + k]
                _draw_graph(gax, ident, r)
                gax.set_title(f"#{page + k + 1} {r['candidate_id']}, T = {r['t_final']:g} s", fontsize=8)
                cells = _table_text(ident, r)
                tb = tax.table(cellText=cells, colLabels=[""] + [str(i + 1) for i in range(len(r["total_mean"]))],
                               loc="center", cellLoc="center", colWidths=[0.2] + [0.1] * len(r["total_mean"]))
                tb.auto_set_font_size(False)
                tb.set_fontsize(6.5)
                tb.scale(1, 1.1)
                tax.set_title(f"distance {r['distance']:.4f} (sd {r['distance_sd'] or math.nan:.4f}, "
                              f"{r['seeds_run']} seeds): total {r['distance_total']:.3f}, min {r['distance_min']:.3f}, "
                              f"low {r['distance_low']:.3f}\nTable 2, means over seeds; min, low in 1e-4 s", fontsize=7)
            fig.tight_layout(rect=(0, 0, 1, 0.97))
            pdf.savefig(fig)
            plt.close(fig)
        _distribution_page(pdf, ident, per)
        _totals_page(pdf, ident, per)
        rj = out / REJUDGE
        if rj.exists():
            _rejudge_page(pdf, json.loads(rj.read_text(encoding="utf-8")))
    tmp.replace(path)
    return path


def _distribution_page(pdf, ident, per) -> None:
    import matplotlib.pyplot as plt
    d = np.array([r["distance"] for r in per], dtype=float)
    fin = d[np.isfinite(d)]
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(8.27, 9))
    if fin.size:
        bins = np.geomspace(fin.min(), fin.max() * 1.0001, 40) if fin.min() > 0 else 40
        a1.hist(fin, bins=bins, color="0.6")
        a1.set_xscale("log")
    for r, colour, label in ((per[0], "C3", "best"),) + tuple(
            (r, "C0", "base graph (rings)") for r in per if r["is_base_graph"]):
        a1.axvline(r["distance"], color=colour, label=f"{label}: {r['distance']:.3f}")
    a1.set_xlabel("distance at the candidate's best horizon (squared log ratio, dimensionless)")
    a1.set_ylabel("candidates")
    a1.set_title(f"Distances of all {len(per)} candidates ({int(np.sum(~np.isfinite(d)))} infinite: a run "
                 "ended early or an agent had no interval)", fontsize=9)
    a1.legend(fontsize=8)
    k = min(len(per), 60)
    m = np.array([r["distance"] for r in per[:k]])
    se = np.array([r["distance_se"] if r["distance_se"] is not None else np.nan for r in per[:k]], dtype=float)
    a2.errorbar(np.arange(1, k + 1), m, yerr=2 * np.nan_to_num(se), fmt="o", ms=3, capsize=2, color="k")
    a2.set_xlabel("rank (candidates at their best horizon)")
    a2.set_ylabel("mean distance +- 2 standard errors")
    a2.set_title(f"The best {k} candidates: separated where the bars do not overlap the best's", fontsize=9)
    fig.tight_layout()
    pdf.savefig(fig)
    plt.close(fig)


def _totals_page(pdf, ident, per) -> None:
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(8.27, 7))
    p = np.asarray(ident.target.total, dtype=float)
    shown = [(per[0], "C3", "best")] + [(r, "C0", "base graph (rings)") for r in per if r["is_base_graph"]]
    for r, colour, label in shown:
        o = np.asarray(r["total_mean"], dtype=float)
        f = fit_numbers(o, p)
        ax.scatter(p, o, color=colour, label=f"{label} {r['candidate_id']} T={r['t_final']:g} s: rho "
                   f"{f['rank_correlation']:.2f}, median |log| {f['median_abs_log_ratio']:.2f}, max "
                   f"{f['max_abs_log_ratio']:.2f}")
        for i, (x, y) in enumerate(zip(p, o)):
            ax.annotate(str(i + 1), (x, y), fontsize=7, xytext=(3, 3), textcoords="offset points")
    lim = [min(p.min(), 100) * 0.8, max(p.max(), max(np.max(r["total_mean"]) for r, _, _ in shown)) * 1.2]
    ax.plot(lim, lim, "k:", lw=1, label="equal")
    ax.plot(lim, [v * math.exp(0.6) for v in lim], color="0.7", lw=0.8, label="factor e^0.6")
    ax.plot(lim, [v * math.exp(-0.6) for v in lim], color="0.7", lw=0.8)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("paper's total_i (broadcasts)")
    ax.set_ylabel("our total_i, mean over seeds (broadcasts)")
    ax.set_title("Table 2 totals per agent (numbers: agents)", fontsize=10)
    ax.legend(fontsize=7)
    fig.tight_layout()
    pdf.savefig(fig)
    plt.close(fig)


def _rejudge_page(pdf, data: dict) -> None:
    lines = [data.get("what", ""), ""]
    checks = data.get("checks", [])
    lines.append("  " + f"{'network (* fits totals)':<25}" + "".join(f"{c:<23}" for c in checks))
    for row in data.get("rows", []):
        name = row["name"] + (" *" if row.get("fits") else "")
        lines.append("  " + f"{name:<25}" + "".join(f"{row['verdicts'].get(c, '-'):<23}" for c in checks))
    lines += [""] + list(data.get("conclusions", []))
    if data.get("not_run"):
        lines += ["", "Not re-judged (no time on the shared machine): " + ", ".join(data["not_run"])]
    _text_page(pdf, "Re-judged at the long horizon", lines)
