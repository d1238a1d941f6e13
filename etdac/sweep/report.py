"""``etdac sweep report DIR``: figures, the measured trade-off and a PDF of a sweep folder.

Built with the run report's machinery (:mod:`etdac.reports`: the LaTeX-safe
jinja2 environment, the figure style and :func:`~etdac.reports.build_document`,
which places any document safely), with this package's own template
``templates/sweep.tex.j2``.
"""

from __future__ import annotations

import math
from importlib import resources
from pathlib import Path

import numpy as np

from ..integrators.settings import SolverSettings
from ..model.errors import InputError
from ..reports.context import settings_rows
from ..reports.document import BuildResult
from .analysis import RESPONSES, SHORT, VERDICTS, Columns, columns, pareto_mask, point_stats, tradeoff, verdict_counts
from .store import read_meta, read_table

_LABEL = {"total_i": r"mean$_i$ total$_i$ [events]", "min_i": r"mean$_i$ min$_i$ [ms]",
          "low_i": r"mean$_i$ low$_i$ [ms]", **RESPONSES, "min_interval": "min interval [ms]"}
#: Intervals are drawn in ms, the unit of every interval etdac prints (the table keeps seconds).
_SCALE = {"min_i": 1e3, "low_i": 1e3, "min_interval": 1e3}


def _fig(rows: int, cols: int, height: float):
    import matplotlib
    from matplotlib.figure import Figure
    from ..reports.figures import STYLE, WIDTH
    with matplotlib.rc_context(STYLE):
        fig = Figure(figsize=(WIDTH, height), layout="constrained")
        axes = fig.subplots(rows, cols, squeeze=False)
    return fig, axes


def _norm(v: np.ndarray):
    from matplotlib.colors import LogNorm, Normalize
    lo, hi = float(np.min(v)), float(np.max(v))
    if lo > 0 and hi / lo > 8:
        return LogNorm(lo, hi)
    return Normalize(lo, hi if hi > lo else lo + 1)


def pareto_figure(c: Columns, axes_names: list[str]):
    """Communication against accuracy and against the smallest interval; one row per swept axis (colour)."""
    names = [a for a in axes_names if a in c.params] or [None]
    fig, ax = _fig(len(names), 2, 2.3 * len(names) + 0.4)
    b = c.resp["broadcasts_per_agent_s"]
    for r, name in enumerate(names):
        for k, (resp, sense) in enumerate((("err_final_max", 1), ("min_interval", -1))):
            a = ax[r, k]
            y = c.resp[resp] * _SCALE.get(resp, 1.0)
            colour = c.params[name] if name else np.zeros(c.size)
            sc = a.scatter(b, y, c=colour, s=10, cmap="viridis", norm=_norm(colour) if name else None)
            front = pareto_mask(np.column_stack([b, sense * y]))
            order = np.argsort(b[front])
            a.step(b[front][order], y[front][order], where="post", color="k", lw=0.8,
                   label="Pareto front (runs)")
            a.set_xlabel(RESPONSES["broadcasts_per_agent_s"])
            a.set_ylabel(_LABEL[resp])
            a.set_yscale("log")
            if name and k == 1:
                cb = fig.colorbar(sc, ax=a, label=name)
                _value_ticks(cb.ax.yaxis, sorted(set(colour.tolist())))
    handles, labels = ax[0, 0].get_legend_handles_labels()
    fig.legend(handles[:1], labels[:1], loc="outside upper center", frameon=False)
    return fig


def _grouped(ax, stats, x_axis: str, group_axis: str | None, key: str) -> None:
    groups = sorted({s.values.get(group_axis) for s in stats}) if group_axis else [None]
    from matplotlib import colormaps
    cmap = colormaps["viridis"]
    for g, gv in enumerate(groups):
        sel = sorted((s for s in stats if group_axis is None or s.values.get(group_axis) == gv),
                     key=lambda s: s.values[x_axis])
        x = np.array([s.values[x_axis] for s in sel])
        m = np.array([s.stats[key][0] for s in sel]) * _SCALE.get(key, 1.0)
        h = np.array([s.stats[key][1] for s in sel]) * _SCALE.get(key, 1.0)
        if not np.any(np.isfinite(m)):
            continue
        label = f"{group_axis} = {gv:g}" if group_axis else None
        ax.errorbar(x, m, yerr=np.where(np.isfinite(h), h, 0), marker="o", ms=3, capsize=2, lw=0.9,
                    color=cmap(g / max(len(groups) - 1, 1)), label=label)
    ax.set_xlabel(x_axis)
    ax.set_ylabel(_LABEL[key])
    if np.all([s.values[x_axis] > 0 for s in stats]):
        ax.set_xscale("log")
    _value_ticks(ax.xaxis, sorted({s.values[x_axis] for s in stats}))


def _value_ticks(axis, values) -> None:
    """Ticks at the swept values (at most 8), printed as plain numbers."""
    from matplotlib.ticker import FixedLocator, FuncFormatter, NullLocator
    if len(values) > 8:
        values = values[::math.ceil(len(values) / 8)]
    axis.set_major_locator(FixedLocator(values))
    axis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
    axis.set_minor_locator(NullLocator())


def effect_figure(stats, axes_names: list[str], keys: list[str]):
    """Means over seeds with 95 % CIs of ``keys`` against each of the first two swept axes."""
    xs = [a for a in axes_names if stats and a in stats[0].values][:2]
    fig, ax = _fig(len(keys), max(len(xs), 1), 1.9 * len(keys) + 0.5)
    for r, key in enumerate(keys):
        for k, x_axis in enumerate(xs):
            other = next((a for a in xs if a != x_axis), None)
            _grouped(ax[r, k], stats, x_axis, other, key)
            if r == 0 and other:
                ax[r, k].legend(loc="best", frameon=False, fontsize="x-small")
    return fig


def _solver(meta: dict) -> SolverSettings:
    """The sweep's solver settings from ``sweep.json`` (checked like any file read back)."""
    try:
        return SolverSettings.from_dict(meta.get("solver"))
    except ValueError as err:
        raise InputError("sweep.json: solver", str(err), "rerun the sweep") from None


def _context(meta: dict, table, c: Columns, stats, effects, fig_dir: str, figures: list) -> dict:
    from ..reports.latex import Tex, escape, num
    rows = table.to_pylist()
    status = {s: sum(r["status"] == s for r in rows) for s in ("ok", "ended_early", "error")}
    axes = meta.get("axes", [])

    def pm(v, scale=1.0):
        m, h = v[0] * scale, v[1] * scale
        if not math.isfinite(m):
            return Tex("--")
        if not (math.isfinite(h) and h > 0):
            return num(m, 4)
        dec = max(0, 1 - math.floor(math.log10(h)))  # two significant digits of the half-width
        return Tex(f"{m:.{dec}f} $\\pm$ {h:.{dec}f}")

    ms = {"min_i": 1e3, "low_i": 1e3}  # the table gives intervals in ms
    point_rows = [{"label": Tex(", ".join(f"{escape(k)} = {num(v, 4)}" for k, v in s.values.items())),
                   "seeds": s.seeds, **{k: pm(s.stats[k], ms.get(k, 1.0)) for k in
                                        ("total_i", "min_i", "low_i", "broadcasts_per_agent_s", "err_final_max")},
                   "trend": pm(s.stats["trend_xt_max_slope_per_s"], 1e3)}  # 1e-3 /s: the slopes are ~1e-4
                  for s in stats]
    def sig(v):  # two significant digits with a sign, e.g. +$5.8\times10^{-4}$
        return Tex(("+" if v > 0 else "") + num(v, 2))

    def doubling(e):
        if not math.isfinite(e.slope):
            return Tex("--")
        if e.scale == "log":
            return Tex(f"{100 * e.change_per_doubling:+.1f}\\,\\%")
        return Tex(f"{sig(e.change_per_doubling)}\\,/s")

    def b(e, v):  # elasticities are O(1); slopes of |x~| per s are small: significant digits
        if not math.isfinite(v):
            return Tex("--")
        return Tex(f"{v:+.3f}") if e.scale == "log" else sig(v)

    eff_rows = [{"claim": escape(e.claim), "resp": escape(SHORT.get(e.response, e.response)),
                 "param": escape(e.parameter),
                 "slope": b(e, e.slope),
                 "ci": Tex("--") if not math.isfinite(e.half_width) else
                 Tex("$\\pm$ " + (f"{e.half_width:.3f}" if e.scale == "log" else num(e.half_width, 2))),
                 "doubling": doubling(e), "runs": e.runs, "verdict": escape(e.verdict)} for e in effects]
    counts = verdict_counts(c)
    verdict_rows = [{"check": escape(v.removeprefix("verdict_").replace("_", ".", 1)), **counts[v]}
                    for v in VERDICTS if v in counts]
    errors = [{"key": escape(r["key"]), "message": escape((r.get("message") or "")[:160])}
              for r in rows if r["status"] != "ok"][:20]
    return {"name": escape(meta["name"]), "source": escape(meta.get("source", "")), "runs": len(rows),
            "planned": len(meta["runs"]), "status": status, "verify": bool(meta.get("verify")),
            "seeds": len(meta.get("seeds", [])), "t_final": num(rows[0].get("t_end") if rows else None),
            "axes": [{"name": escape(a["name"]), "how": escape(axis_design(a, meta.get("runs", [])))} for a in axes],
            "solver": settings_rows(_solver(meta)),
            "points": point_rows, "effects": eff_rows, "errors": errors, "figure_dir": fig_dir,
            "figures": figures, "notes": [escape(n) for n in meta.get("notes", [])],
            "has_low": bool(np.any(np.isfinite(c.per_agent["low_i"]))) if c.per_agent["low_i"].size else False,
            "has_trend": has_trend(c), "verdicts": verdict_rows,
            "window_s": num(next((r.get("window_s") for r in rows if r.get("window_s") is not None), None))}


def axis_design(axis: dict, runs: list) -> str:
    """How an axis was swept, with its values: ``grid: 2.5, 5, 10 (3 values)`` or ``sampled log in [1, 4]``."""
    if axis.get("sampled"):
        return f"sampled {axis['scale']} in [{axis['lo']:g}, {axis['hi']:g}]"

    def text(v):
        return "(" + ", ".join(f"{x:g}" for x in v) + ")" if isinstance(v, list) else f"{v:g}"
    seen = list(dict.fromkeys(text(r[f"p_{axis['name']}"]) for r in runs if f"p_{axis['name']}" in r))
    shown = ", ".join(seen[:8]) + (f", ... ({len(seen)} values)" if len(seen) > 8 else "")
    return f"grid: {shown}" if seen else "grid"


def has_trend(c: Columns) -> bool:
    """Whether any run had enough judged windows for a window-trend slope."""
    return bool(np.any(np.isfinite(c.resp["trend_xt_max_slope_per_s"])))


def _render(context: dict) -> str:
    from ..reports.latex import environment
    text = resources.files("etdac.sweep").joinpath("templates", "sweep.tex.j2").read_text(encoding="utf-8")
    return environment().from_string(text).render(**context)


def build_sweep_report(folder: Path, pdf: Path | None = None, tex_only: bool = False,
                       environ: dict | None = None) -> BuildResult:
    """Figures (``<stem>-figures/``), ``.tex`` and PDF of a sweep folder (default ``DIR/sweep-report.pdf``).

    Placed by :func:`etdac.reports.build_document`, as the run report is:
    nothing is replaced that the report builder did not write (its owner
    record), and everything is moved into place only when complete.
    """
    from ..reports import DocumentTarget, build_document
    from ..reports.figures import save_pdf
    folder = Path(folder)
    meta = read_meta(folder)
    table = read_table(folder)
    if table is not None:  # rows of an earlier sweep of the same name into this folder are not this sweep's
        import pyarrow as pa
        import pyarrow.compute as pc
        wanted = pa.array([r.get("key") for r in meta["runs"] if isinstance(r, dict)], type=pa.string())
        table = table.filter(pc.is_in(table.column("key"), value_set=wanted))
    if table is None or table.num_rows == 0:
        raise InputError(str(folder), "has no result rows of its sweep yet", "run the sweep first")
    target = DocumentTarget(pdf or folder / "sweep-report.pdf")
    target.check_replaceable()  # before the statistics: a refused target costs nothing
    axes = [a["name"] for a in meta.get("axes", [])]
    c = columns(table, axes)
    if c.size == 0:
        raise InputError(str(folder), "has no run that reached t_final", "see the error rows: etdac sweep ... --csv")
    stats, effects = point_stats(c), tradeoff(c)
    keys = ["total_i", "min_i"] + (["low_i"] if np.any(np.isfinite(c.per_agent["low_i"])) else [])

    def compose(figdir: Path) -> tuple[str, list[str]]:
        figs = {"pareto.pdf": pareto_figure(c, axes), "seeds.pdf": effect_figure(stats, axes, keys),
                "tradeoff.pdf": effect_figure(stats, axes, ["min_interval", "err_final_max", "broadcasts_per_agent_s"]
                                              + (["trend_xt_max_slope_per_s"] if has_trend(c) else []))}
        for name, fig in figs.items():
            save_pdf(fig, figdir / name)
        return _render(_context(meta, table, c, stats, effects, target.figure_dir_name, list(figs))), list(figs)

    return build_document(target, compose, tex_only=tex_only, environ=environ)
