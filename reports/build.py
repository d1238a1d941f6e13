"""Build a report: run folder -> figures + ``.tex`` -> PDF with ``pdflatex``.

This module draws the run's figures and renders the document; placing it
(private build folder, pdflatex, replacing only files this builder wrote) is
:func:`.document.build_document`, shared with ``etdac sweep report``.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ..model.errors import InputError
from ..model.runfolder import add_derived
from . import figures as F
from .context import FigureRef, build_context
from .document import (TEX_PACKAGES, BuildResult, DocumentTarget, Outcome, ReportBuildError,
                       build_document, tex_available, tex_available_in)
from .inputs import RunInputs, TimeWindow, load_run
from .latex import Tex, escape, math_num, render
from .verdicts import EvidenceRun, verdict_lines

if TYPE_CHECKING:
    from ..verification import VerificationReport

__all__ = ["TEX_PACKAGES", "Outcome", "ReportRequest", "BuildResult", "ReportBuildError", "DocumentTarget",
           "build_document", "tex_available", "tex_available_in",
           "write_figures", "build_report"]


@dataclass(frozen=True)
class ReportRequest:
    """What to build.

    Parameters
    ----------
    run_dir : Path
        Output folder of ``etdac simulate``.
    out : Path
        The PDF to write; the ``.tex`` goes next to it with the same stem,
        the figures into ``<stem>-figures/``.  Default ``run_dir/report.pdf``.
    tex_only : bool
        Write the ``.tex`` and figures, do not compile.
    window : TimeWindow
        Time window of the f_i figure (the paper's Fig. 7 shows 11-12 s).
    """

    run_dir: Path
    out: Path | None = None
    tex_only: bool = False
    window: TimeWindow = field(default_factory=TimeWindow)

    def __post_init__(self) -> None:
        object.__setattr__(self, "run_dir", Path(self.run_dir))
        out = Path(self.out) if self.out is not None else self.run_dir / "report.pdf"
        object.__setattr__(self, "out", DocumentTarget(out).pdf)  # checks the name
        if not isinstance(self.window, TimeWindow):
            raise TypeError("window must be a TimeWindow")

    @property
    def target(self) -> DocumentTarget:
        return DocumentTarget(self.out)

    @property
    def tex_path(self) -> Path:
        return self.target.tex

    @property
    def figure_dir_name(self) -> str:
        return self.target.figure_dir_name


# --------------------------------------------------------------------------
# Figures
# --------------------------------------------------------------------------
def _used_gains(sc, d) -> tuple:
    """``c``, ``c_hat`` and ``pairs`` of the pairs some phase uses (a superset's other pairs feed nothing)."""
    used = np.flatnonzero(sc.layout.adjacency.any(axis=0))
    if used.size == len(d["pairs"]):
        return d["c"], d["c_hat"], d["pairs"]
    return d["c"][:, used], d["c_hat"][:, used], np.asarray(d["pairs"])[used]


def _phases(inputs: RunInputs) -> list[tuple[float, float, list[tuple[int, int]]]]:
    sc = inputs.scenario
    return [(*sc.phase_interval(k), [(i + 1, j + 1) for i, j in ph.edges]) for k, ph in enumerate(sc.phases)]


#: Greek letters a mechanism's state may be named after (typeset as the letter, not as a word).
_GREEK = ("alpha", "beta", "gamma", "delta", "epsilon", "zeta", "eta", "theta", "kappa", "lambda", "mu", "nu", "xi",
          "rho", "sigma", "tau", "phi", "chi", "psi", "omega")


_SLOT = "in the slot of the paper's f_i"


def _state_plotted_symbol(m) -> str:
    name = m.state.name
    return "\\" + name if name in _GREEK else r"\mathrm{" + name.replace("_", r"\_") + "}"


def _state_plotted(sc) -> tuple | None:
    """``(TeX symbol, unit, fbar or None)`` of what the f_i slot holds, or None when it holds nothing to draw
    (a mechanism without a state; ``static``, whose slot is the unused constant fbar_i)."""
    from ..model.mechanism import Law, Trigger
    m = sc.mechanism
    if m.law is Law.PAPER:
        return ("f", "-", sc.parameters.fbar) if m.trigger is Trigger.DYNAMIC else None
    if m.state is None:
        return None
    return _state_plotted_symbol(m), m.state.unit, None


def _window_caption(window: TimeWindow, requested: TimeWindow, clipped: bool, agents: tuple[int, ...],
                    mech=None) -> Tex:
    who = escape(", ".join(map(str, agents)))
    span = f"$[{math_num(window.start)}, {math_num(window.end)}]$~s"
    if mech is not None and mech.state is not None and not mech.law.value == "paper":
        sym = _state_plotted_symbol(mech)
        text = (f"The state ${sym}_i(t)$ [{escape(mech.state.unit)}] of mechanism \\texttt{{{escape(mech.id)}}} "
                f"({escape(mech.state.doc or _SLOT)}) of agents {who} over "
                f"{span}; the ticks mark the broadcasts. The paper's Fig.~7 shows its $f_i$ instead.")
    else:
        text = (r"Counterpart of the paper's Fig.~7: the dynamic triggering functions $f_i(t)$ (eq.~(5)) of agents "
                f"{who} over {span}; the ticks under $f_i = 0$ mark "
                r"the events (eq.~(7)), the dotted line is $\bar f_i$.")
    if clipped:
        text += (f" The requested window $[{math_num(requested.start)}, {math_num(requested.end)}]$~s lies beyond the "
                 r"run's horizon, so the last part of the run is shown instead.")
    return Tex(text)


def _gains_caption(plot: F.Plot) -> Tex:
    facts = dict(plot.facts)
    return Tex(r"Counterpart of the paper's Fig.~6: adaptive gains $c_{ij}(t)$ (solid, eq.~(8)) and compensation "
               r"terms $\hat c_{ij}(t)$ (dashed, eq.~(9)), one line per edge $ij$ with $i < j$, on a logarithmic "
               r"time axis so that the first second, where they settle, is visible; over the run "
               f"$\\max_t |c_{{ij}} - c_{{ji}}| = {math_num(facts['c_asymmetry'], 3)}$ and "
               f"$\\max_t |\\hat c_{{ij}} - \\hat c_{{ji}}| = {math_num(facts['c_hat_asymmetry'], 3)}$.")


# Brackets (never printed) around the part of a caption that describes a zoom past the transient.
_ZOOM_MARK, _ZOOM_END = "\x00zoom<", "\x00>zoom"


def _samples_only(inputs: RunInputs) -> bool:
    return not inputs.solver.recording.dense


#: Fewer trajectory samples than this cannot show a trajectory (an event-log-only run without a grid).
MIN_SAMPLES = 3


def check_drawable(inputs: RunInputs) -> None:
    """Refuse (InputError, exit 2) a run whose trajectory has too few samples to draw, saying what is missing."""
    n = int(np.asarray(inputs.trajectory["t"]).size)
    if n < MIN_SAMPLES:
        raise InputError(str(inputs.folder / "trajectory.npz"),
                         f"has {n} sample(s): the run kept neither dense output nor grid samples, so there is "
                         "no trajectory to draw", "simulate again with --sample-dt DT (e.g. 1e-3)")


def write_figures(inputs: RunInputs, folder: Path, window: TimeWindow) -> list[FigureRef]:
    """Draw the report's figures into ``folder`` as PDF.

    Returns
    -------
    list of FigureRef
        The topology figure first, then the counterparts of Figs. 3-7.
    """
    d, sc = inputs.trajectory, inputs.scenario
    shown, clipped = window.clipped(inputs.t_end)
    agents = F.default_agents(sc.n_agents)
    transient = F.transient_end(d["t"]) - float(d["t"][0])
    big = sc.n_agents > F.MAX_DRAWN_AGENTS
    plots = [
        ("topology", F.topology_figure(sc.n_agents, _phases(inputs)),
         Tex((r"Adjacency of each topology phase: a dot at $(i, j)$ for every link (a node-link drawing of "
              f"{sc.n_agents} agents would overlap)." if big else
              r"Communication graph of each topology phase (dotted: links of another phase that are absent).")
             + (r" \emph{This is our reconstruction:} the paper's Fig.~2 is missing from its source."
                if inputs.is_paper else ""))),
        ("references", F.references_figure(d["t"], d["r"], d["rbar"]),
         Tex(r"Counterpart of the paper's Fig.~3: the references $r_i(t)$ and the averages $\bar r(t)$ "
             r"over the connected components (black).")),
        ("estimates", F.estimates_figure(d["t"], d["x"], d["rbar"]),
         Tex(r"Counterpart of the paper's Fig.~4: the estimates $x_i(t)$ (eq.~(1)) and the component "
             r"averages $\bar r(t)$ (black, drawn on top)." + _ZOOM_MARK + " The axis shows the range after the first "
             f"${math_num(transient, 3)}$~s; the inset shows that initial transient at full scale." + _ZOOM_END)),
        ("errors", F.errors_figure(d["t"], d["xtilde"]),
         Tex(r"Counterpart of the paper's Fig.~5: the estimation errors $\tilde x_i(t) = x_i(t) - \bar r(t)$ "
             r"(eq.~(10)); top: linear" + _ZOOM_MARK + ", zoomed past the first "
             f"${math_num(transient, 3)}$~s (inset: full scale)" + _ZOOM_END + "; bottom: $|\\tilde x_i(t)|$ on a logarithmic "
             r"scale, on which the residual and its decay (Theorem~1) can be read.")),
        ("gains", F.gains_figure(d["t"], *_used_gains(sc, d)), None),
    ]
    state = _state_plotted(sc)
    if state is not None:   # the f_i slot holds the paper's f_i, or the mechanism's state (else nothing to draw)
        symbol, unit, fbar = state
        plots.append(("triggering", F.triggering_figure(d["t"], d["f"], d["event_agent"], d["event_time"],
                                                        (shown.start, shown.end), agents, fbar, (symbol, unit)),
                      _window_caption(shown, window, clipped, agents, sc.mechanism)))
    if _samples_only(inputs) and state is not None:
        dt = inputs.solver.recording.sample_dt
        grid = f"the ${math_num(dt)}$~s grid" if dt is not None else "its sample grid"
        note = Tex(f" This run kept no dense output: $f_i$ is drawn on {grid} only, so its resets between "
                   r"samples are not visible; the ticks come from the complete event log and are exact.")
        plots[-1] = (plots[-1][0], plots[-1][1], Tex(plots[-1][2] + note))
    refs = []
    for name, plot, caption in plots:
        if caption is None:  # the gains figure states its measured symmetry
            caption = _gains_caption(plot)
        if dict(plot.facts).get("zoomed") == 0.0:  # nothing was cut off: no zoom or inset to describe
            caption = Tex(caption.split(_ZOOM_MARK)[0] + caption.split(_ZOOM_END)[-1])
        caption = Tex(caption.replace(_ZOOM_MARK, "").replace(_ZOOM_END, ""))
        F.save_pdf(plot.figure, folder / f"{name}.pdf")
        width = 0.6 if name == "topology" and len(sc.phases) == 1 else 1.0
        refs.append(FigureRef(f"{name}.pdf", caption, f"fig:{name}", width))
    return refs


def long_horizon_context(inputs: RunInputs, folder: Path, extra_sections=(), long_report=None) -> dict:
    """The "Long horizon" section (its values, figures and template) and the first page's verdicts.

    ``long_report``: the long run's report as its writer just wrote it into the run folder (``etdac
    paper``), used as it is instead of being parsed back (~0.5 s for 300 s of windows); without it the
    section reads the folder (:func:`.long_horizon.load_long_report`)."""
    from . import long_horizon as LH
    rep = long_report if long_report is not None and long_report.windows is not None \
        and long_report.windows.size >= 4 else LH.load_long_report(inputs.folder)
    files, m = LH.write_figures(rep, folder) if rep is not None else ((), None)
    own = inputs.verification
    others = [rep] if rep is not None and (own is None or rep.run != own.run) else []
    runs = [EvidenceRun(r, LH.horizon_label(r)) for r in (own, *others) if r is not None]
    anchors = ["tab:table2", *(["tab:checks"] if own is not None else []), *(["tab:limits"] if rep else [])]
    return {"long_horizon": LH.section(rep, files, m), "verdicts": verdict_lines(runs, anchors),
            "extra_sections": [*extra_sections, *([LH.TEMPLATE] if rep is not None else [])]}


def build_report(request: ReportRequest, environ: Mapping[str, str] | None = None, *,
                 before_long_horizon: Callable[[], VerificationReport | None] | None = None) -> BuildResult:
    """Render, compile and place a report.

    Parameters
    ----------
    request : ReportRequest
    environ : mapping, optional
        Environment (``SOURCE_DATE_EPOCH``, ``PATH`` for TeX); default ``os.environ``.
    before_long_horizon : callable, optional
        Called once the run's own figures are drawn, before the "Long horizon"
        section is read from the run folder: ``etdac paper`` writes its long run
        there, which ran in a background process while the figures were drawn.
        It returns the long run's report it wrote (used as it is), or None
        (the section reads the folder).

    Returns
    -------
    BuildResult

    Raises
    ------
    InputError
        Bad run folder, or an existing ``.tex``, PDF or figure folder at the
        target that this builder did not write (before anything is written).
    ReportBuildError
        pdflatex failed; nothing is moved into place.
    """
    environ = dict(os.environ if environ is None else environ)
    inputs = load_run(request.run_dir)
    check_drawable(inputs)
    fig_name = request.figure_dir_name

    def compose(figdir: Path) -> tuple[str, list[str]]:
        refs = write_figures(inputs, figdir, request.window)
        long_report = before_long_horizon() if before_long_horizon is not None else None
        context = build_context(inputs, refs, fig_name, environ)
        context.update(long_horizon_context(inputs, figdir, context.get("extra_sections", ()), long_report))
        return render(context), [r.file for r in refs]

    result = build_document(request.target, compose, tex_only=request.tex_only, environ=environ)
    out = request.out
    if out.parent.resolve() == request.run_dir.resolve():  # removed when the folder gets a new run
        # every file of the figure folder (the long-horizon figures too): a new run removes them all, else
        # a leftover figure made the folder "not written by this report builder" for the next report
        figdir = request.target.figure_dir
        add_derived(request.run_dir, [result.tex, *sorted(figdir.iterdir())]
                    + ([out] if result.pdf is not None else []))
    return result
