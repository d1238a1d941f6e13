"""The report's "Long horizon" section: windowed evidence, limit verdicts and the measured mechanism.

Input is a :class:`~etdac.verification.VerificationReport` with windows (the
run's own, or the streaming-verified long run ``etdac paper`` writes into
``<run>/long_horizon``).  Figures are built from the window arrays only, so
they cost nothing next to the run.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter

from ..model.runfolder import LONG_DIR, is_derived
from ..model.safefs import read_limited
from ..verification import Status, VerificationReport
from .figures import WIDTH, Plot, Series, save_pdf
from .latex import Tex, escape, escape_code
from .prose import prose_tex

#: The section's template (an ``extra_sections`` entry of the report template).
TEMPLATE = "long_horizon.tex.j2"

#: The limit checks the section tabulates.
LIMIT_CHECKS = ("thm1.convergence", "thm1.gain_convergence", "thm2.uniform_over_time")

#: Largest ``verification.json`` read (its windows for a 10^4 s run are a few MB): a larger one is not etdac's.
MAX_REPORT_BYTES = 256 << 20


def load_long_report(run_dir: Path) -> VerificationReport | None:
    """The verification report with windows to show: ``<run>/long_horizon`` first, else the run's own.

    Only a ``verification.json`` its folder's manifest records as derived from that folder's
    current run is shown (as :func:`~.inputs.load_run` does for the run's own), and the long run's
    only when the run folder's manifest records it too (``etdac paper`` does): a leftover of an
    older long run, a long run of another paper run, a file put there by hand or one reached
    through a link is not presented as this run's.
    """
    for name in (f"{LONG_DIR}/verification.json", "verification.json"):
        if not is_derived(run_dir, name) or (name != "verification.json"
                                             and not is_derived(run_dir / LONG_DIR, "verification.json")):
            continue
        try:
            rep = VerificationReport.from_json(read_limited(run_dir, name, MAX_REPORT_BYTES).decode("utf-8"))
        except (OSError, UnicodeDecodeError, ValueError):   # InputError (too large) is a ValueError
            continue
        if rep.windows is not None and rep.windows.size >= 4:
            return rep
    return None


def mechanism(rep: VerificationReport) -> dict:
    """The candidate explanation of the floor, tested on the windows after the transient.

    Candidate: as ``mu(t) -> 0`` the consensus term ``c (xh_i - xh_j)/(|xh_i - xh_j| + mu)`` becomes
    a sign law held between events, so ``x_i`` drifts by about (sum of gains) x (inter-event time)
    before the next broadcast corrects it.  Predictor per window: mean inter-event interval (W /
    broadcasts, averaged over agents) x mean over agents of sum_j c_ij (window max).  Returns the
    series, their log-log slope and correlation and the ratio's range.
    """
    ws = rep.windows
    judged = rep.get("thm1.convergence").judged_windows   # the windows the verdicts used
    sel = np.array([k for k in judged if k < ws.size], dtype=int)
    if sel.size < 3:
        sel = np.arange(ws.size)
    n = ws.rate.shape[1]
    interval = 1.0 / np.maximum(ws.rate[sel], 1e-300)                 # s, per agent
    owner = np.array([i for i, _ in ws.pairs], dtype=int)
    c = np.nan_to_num(ws.c_max[sel], nan=0.0)
    csum = np.zeros((sel.size, n))
    np.add.at(csum.T, owner, c.T)                                      # sum_j c_ij per agent
    pred = (interval * csum).mean(1)
    y = np.nanmax(ws.xt_max[sel], axis=1)
    ok = np.isfinite(y) & (pred > 0) & (y > 0)
    ly, lp = np.log(y[ok]), np.log(pred[ok])
    slope = float(np.polyfit(lp, ly, 1)[0]) if ok.sum() >= 3 else None
    corr = float(np.corrcoef(lp, ly)[0, 1]) if ok.sum() >= 3 else None
    ratio = y[ok] / pred[ok]
    with np.errstate(invalid="ignore", divide="ignore"):
        r33 = (ws.min_interval[sel] / ws.low[sel]).ravel()
    r33 = r33[np.isfinite(r33)]
    return {"r33_min": float(r33.min()) if r33.size else None, "r33_max": float(r33.max()) if r33.size else None,
            "e_first": float(np.nanmax(ws.e_max[sel[0]])) if sel.size else None,
            "e_last": float(np.nanmax(ws.e_max[sel[-1]])) if sel.size else None,"t": ws.mid[sel], "y": y, "predictor": pred, "interval": interval.mean(1), "gain": csum.mean(1),
            "loglog_slope": slope, "loglog_corr": corr,
            "ratio_first": float(ratio[0]) if ratio.size else None, "ratio_last": float(ratio[-1]) if ratio.size else None}


def envelopes_figure(rep: VerificationReport) -> Plot:
    """Four panels against window midpoints: max |x~| and |e|; max (c - c_hat) and max c_hat; rate; minimum interval vs low."""
    ws = rep.windows
    t = ws.mid
    fig = Figure(figsize=(WIDTH, 5.0))  # with its heading and caption on one page
    ax = fig.subplots(2, 2, sharex=True).ravel()
    series = []

    def line(k, y, label, key, **kw):
        ax[k].plot(t, y, marker="o", markersize=2.5, label=label, **kw)
        series.append(Series(label, t, y, k, key))

    line(0, np.nanmax(ws.xt_max, 1), r"max$_i$ $|\tilde x_i|$", ("xt_max",))
    line(0, np.nanmax(ws.e_max, 1), r"max$_i$ $|e_i|$", ("e_max",))
    ax[0].set_ylabel("per-window max [ref. units]")
    line(1, np.nanmax(ws.gap_max, 1), r"max $(c_{ij} - \hat c_{ij})$", ("gap_max",))
    ax[1].set_ylabel(r"$c - \hat c$ [gain units]")
    twin = ax[1].twinx()
    twin.plot(t, np.nanmax(ws.c_hat_max, 1), color="0.4", linestyle="--", label=r"max $\hat c_{ij}$")
    twin.set_ylabel(r"max $\hat c_{ij}$ [gain units]")
    twin.grid(False)
    series.append(Series(r"max $\hat c_{ij}$", t, np.nanmax(ws.c_hat_max, 1), 1, ("c_hat_max",)))
    line(2, ws.rate.mean(1), "mean over agents", ("rate_mean",))
    line(2, ws.rate.max(1), "max over agents", ("rate_max",))
    ax[2].set_ylabel("broadcasts per agent per s [1/s]")
    line(3, np.nanmin(ws.min_interval, 1) * 1e3, r"min$_i$ of the shortest interval", ("min_interval",))
    line(3, np.nanmin(ws.low, 1) * 1e3, r"min$_i$ low$_i^W$ (33) in the window", ("low",), linestyle="--")
    ax[3].set_ylabel("interval [ms]")  # ms: the unit of every interval in etdac
    for a in ax[:2]:
        a.set_yscale("log", nonpositive="mask")   # the first windows hold the start-up transient
    for a in ax:
        a.legend(loc="best", fontsize=6.5, framealpha=0.8)
    for a in ax[2:]:
        a.set_xlabel("window midpoint t [s]")
    fig.tight_layout()
    return Plot(fig, tuple(series))


def mechanism_figure(m: dict) -> Plot:
    fig = Figure(figsize=(WIDTH, 2.8))
    a, b = fig.subplots(1, 2)
    a.loglog(m["predictor"], m["y"], "o", markersize=3)
    for axis in (a.xaxis, a.yaxis):  # the data span less than a decade: label 1-2-5, not every minor tick
        axis.set_major_locator(LogLocator(subs=(1.0, 2.0, 5.0)))
        axis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
        axis.set_minor_formatter(NullFormatter())
    a.set_xlabel(r"mean interval $\times$ mean $\sum_j c_{ij}$ [ref. units]")
    a.set_ylabel(r"window max $|\tilde x|$ [ref. units]")
    b.plot(m["t"], m["y"] / m["predictor"], "o-", markersize=3)
    b.set_xlabel("window midpoint t [s]")
    b.set_ylabel("ratio max $|\\tilde x|$ / predictor [-]")
    fig.tight_layout()
    return Plot(fig, (Series("ratio", m["t"], m["y"] / m["predictor"], 1, ("ratio",)),))


def write_figures(rep: VerificationReport, folder: Path) -> tuple:
    """Draw the section's figures; returns ``(file names, mechanism dict)``."""
    m = mechanism(rep)
    save_pdf(envelopes_figure(rep).figure, folder / "long_horizon.pdf")
    save_pdf(mechanism_figure(m).figure, folder / "mechanism.pdf")
    return ("long_horizon.pdf", "mechanism.pdf"), m


def _fmt(v, digits=3) -> str:
    return "--" if v is None or not np.isfinite(v) else f"{v:.{digits}g}"


def section(rep: VerificationReport | None, files: tuple = (), m: dict | None = None) -> dict:
    """Template values of the section (``available`` False without a report with windows)."""
    if rep is None:
        return {"available": False}
    rows = []
    for cid in LIMIT_CHECKS:
        c = rep.get_or_none(cid)
        if c is not None:
            rows.append({"id": escape_code(cid), "status": c.status.value, "reason": prose_tex(c.reason or "within the "
                         "band over the final windows")})
    ws = rep.windows
    text = ""
    if m is not None and m.get("loglog_slope") is not None:
        text = prose_tex(
            f"Measured on the windows after the transient: the candidate predictor (mean inter-event interval x "
            f"mean sum_j c_ij) and the window max |x~| have a log-log slope of {_fmt(m['loglog_slope'])} and a "
            f"correlation of {_fmt(m['loglog_corr'])}; their ratio goes from {_fmt(m['ratio_first'])} to "
            f"{_fmt(m['ratio_last'])}. A proportional law would give slope 1 and a constant ratio"
            + (": the data contradict it." if m["loglog_slope"] < 0.5 else ".")
            + (f" What the data do show: in every window the shortest interval is {_fmt(m['r33_min'])}-"
               f"{_fmt(m['r33_max'])} times the window's own low_i^W of (33), so the intervals shrink as (33) "
               f"predicts from the growth of sup |e_i| ({_fmt(m['e_first'])} to {_fmt(m['e_last'])}) and of "
               f"sum_j c_ij." if m.get("r33_min") is not None else ""))
    return {"available": True, "horizon": _fmt(rep.run.t_end, 4), "width": _fmt(ws.width),
            "rows": rows, "envelopes": Tex(files[0]) if files else None,
            "mechanism": Tex(files[1]) if len(files) > 1 else None,
            "mechanism_text": Tex(text), "rule": prose_tex(rep.get("thm1.convergence").rule),
            "source": escape("Gauss-Lobatto nodes of every step" if ws.source == "nodes" else "grid samples")}


def horizon_label(rep: VerificationReport) -> str:
    """The horizon a report covers, as the first page names the run ("20", "300": seconds)."""
    return _fmt(rep.run.t_end, 4)


def claims_summary(*reports: VerificationReport) -> dict:
    """Which claims the runs support, which they contradict, which stay open (the report's first page).

    A claim is contradicted when any run fails it, holds when no run fails it and at least one passes it,
    and is open otherwise; each entry names the runs by horizon.
    """
    seen: dict = {}
    for rep in reports:
        if rep is None:
            continue
        horizon = _fmt(rep.run.t_end, 4)
        for c in rep.checks:
            seen.setdefault(c.id, []).append((c.status, horizon))
    out = {"holds": [], "contradicted": [], "open": []}
    for cid, results in seen.items():
        fails = [h for s, h in results if s is Status.FAIL]
        passes = [h for s, h in results if s is Status.PASS]
        kind, runs = ("contradicted", fails) if fails else ("holds", passes) if passes else \
            ("open", [h for _, h in results])
        out[kind].append(Tex(escape_code(cid) + escape(f" ({', '.join(runs)} s)")))
    return out


def summary_json(rep: VerificationReport) -> str:
    """The verdict rows as JSON (for the CLI and tests)."""
    return json.dumps({cid: rep.get(cid).status.value for cid in LIMIT_CHECKS if rep.get_or_none(cid)})
