"""Build a report: run folder -> figures + ``.tex`` -> PDF with ``latexmk``.

Everything is produced in a temporary folder next to the target and moved
into place only when complete, so a failed build leaves no partial report.
Without TeX the ``.tex`` and figures are still written and the result says
which Debian packages to install.
"""

from __future__ import annotations

import enum
import json
import os
import re
import shutil
import subprocess
import tempfile
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..model.errors import InputError
from ..model.runfolder import add_derived, file_sha256
from . import figures as F
from .context import FigureRef, build_context
from .inputs import RunInputs, TimeWindow, load_run
from .latex import Tex, escape, math_num, render

__all__ = ["TEX_PACKAGES", "Outcome", "ReportRequest", "BuildResult", "ReportBuildError", "tex_available",
           "tex_available_in",
           "write_figures", "build_report"]

TEX_PACKAGES = "texlive-latex-base texlive-latex-recommended texlive-science texlive-pictures latexmk"
#: ``-no-shell-escape`` explicitly: a texmf.cnf or latexmkrc that enables
#: ``\write18`` must not let a report run commands.
_LATEXMK = ("latexmk", "-pdf", "-no-shell-escape", "-interaction=nonstopmode", "-halt-on-error",
            "-file-line-error")
#: The job name inside the private build folder.  The user's file name never
#: reaches latexmk's command line (a name such as ``-pdflatex=cmd;.pdf``
#: would be read as an option); the result is renamed to it afterwards.
_JOB = "report"


class Outcome(enum.Enum):
    """What a build produced."""

    PDF = "pdf"
    TEX_ONLY = "tex-only"  # asked for with --tex-only
    NO_TEX = "no-tex"  # TeX missing: .tex and figures only


class ReportBuildError(RuntimeError):
    """latexmk failed on a generated document (an internal error, not bad input)."""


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
        if out.suffix.lower() != ".pdf":
            raise InputError("--out", f"{str(out)!r} does not end in .pdf", "give a file name such as report.pdf")
        if out.exists() and out.is_dir():
            raise InputError("--out", f"{str(out)!r} is a folder", "give a file name such as report.pdf")
        object.__setattr__(self, "out", out)
        if not isinstance(self.window, TimeWindow):
            raise TypeError("window must be a TimeWindow")

    @property
    def tex_path(self) -> Path:
        return self.out.with_suffix(".tex")

    @property
    def figure_dir_name(self) -> str:
        # used inside \graphicspath: keep it to characters TeX reads literally
        return re.sub(r"[^A-Za-z0-9.-]", "-", self.out.stem) + "-figures"


@dataclass(frozen=True)
class BuildResult:
    """Files written and how.

    Parameters
    ----------
    outcome : Outcome
    tex : Path
    figures : tuple of Path
    pdf : Path or None
    message : str
        One line for the user.
    """

    outcome: Outcome
    tex: Path
    figures: tuple[Path, ...]
    pdf: Path | None
    message: str


def tex_available() -> bool:
    """True when ``latexmk`` and ``pdflatex`` are on PATH."""
    return tex_available_in(os.environ)


# --------------------------------------------------------------------------
# Figures
# --------------------------------------------------------------------------
def _phases(inputs: RunInputs) -> list[tuple[float, float, list[tuple[int, int]]]]:
    sc = inputs.scenario
    return [(*sc.phase_interval(k), [(i + 1, j + 1) for i, j in ph.edges]) for k, ph in enumerate(sc.phases)]


def _window_caption(window: TimeWindow, requested: TimeWindow, clipped: bool, agents: tuple[int, ...]) -> Tex:
    who = escape(", ".join(map(str, agents)))
    text = (r"Counterpart of the paper's Fig.~7: the dynamic triggering functions $f_i(t)$ (eq.~(5)) of agents "
            f"{who} over $[{math_num(window.start)}, {math_num(window.end)}]$~s; the ticks under $f_i = 0$ mark "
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
        ("gains", F.gains_figure(d["t"], d["c"], d["c_hat"], d["pairs"]), None),
        ("triggering", F.triggering_figure(d["t"], d["f"], d["event_agent"], d["event_time"],
                                           (shown.start, shown.end), agents, sc.parameters.fbar),
         _window_caption(shown, window, clipped, agents)),
    ]
    if _samples_only(inputs):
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


# --------------------------------------------------------------------------
# Compile and move into place
# --------------------------------------------------------------------------
def _latex_env(environ: Mapping[str, str]) -> dict:
    env = dict(environ)
    if env.get("SOURCE_DATE_EPOCH"):
        env["FORCE_SOURCE_DATE"] = "1"  # pdftex then takes its dates from SOURCE_DATE_EPOCH too
    return env


def _first_error(log: Path) -> str:
    try:
        lines = log.read_text(encoding="latin-1").splitlines()
    except OSError:
        return "no log written"
    for k, line in enumerate(lines):
        if line.startswith("!") or re.match(r"^[^:]+:\d+: ", line):
            return " ".join(x.strip() for x in lines[k:k + 2])
    return "see the log"


def _compile(build: Path, environ: Mapping[str, str]) -> Path:
    cmd = [*_LATEXMK, f"./{_JOB}.tex"]
    try:
        proc = subprocess.run(cmd, cwd=build, env=_latex_env(environ), capture_output=True, text=True,
                              timeout=600, stdin=subprocess.DEVNULL)
    except subprocess.TimeoutExpired:
        raise ReportBuildError("latexmk did not finish within 600 s") from None
    pdf = build / f"{_JOB}.pdf"
    if proc.returncode != 0 or not pdf.exists():
        raise ReportBuildError(f"latexmk failed ({_first_error(build / f'{_JOB}.log')})")
    return pdf


def _move_into_place(src: Path, dst: Path) -> None:
    """Replace ``dst`` by ``src`` (file or folder) with a rename; an old folder is removed after."""
    if src.is_dir() and dst.exists():
        old = Path(tempfile.mkdtemp(dir=dst.parent, prefix=f".{dst.name}.old."))
        os.replace(dst, old / dst.name)
        os.replace(src, dst)
        shutil.rmtree(old, ignore_errors=True)
        return
    os.replace(src, dst)


#: The record etdac leaves in every figure folder it writes: the SHA-256 of
#: the .tex, the PDF and each figure.  A later build replaces only files that
#: still match it, so a user's own ``thesis.tex`` or ``thesis-figures/myfig.png``
#: is never overwritten or deleted.
_OWNER = ".etdac-report.json"


def _same(path: Path, digest: object) -> bool:
    try:
        return path.is_file() and not path.is_symlink() and file_sha256(path) == digest
    except OSError:
        return False


def _owner_record(figdir: Path) -> dict | None:
    try:
        rec = json.loads((figdir / _OWNER).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError):
        return None
    return rec if isinstance(rec, dict) and isinstance(rec.get("figures"), dict) else None


def _check_replaceable(request: ReportRequest) -> None:
    """Refuse, before anything is written, to replace a file or folder etdac did not write."""
    out = request.out
    figdir = out.parent / request.figure_dir_name
    rec = _owner_record(figdir) if figdir.is_dir() and not figdir.is_symlink() else None
    foreign = []
    if figdir.exists() or figdir.is_symlink():
        if rec is None:
            foreign.append(figdir)
        else:
            foreign += [e for e in figdir.iterdir() if e.name != _OWNER and not _same(e, rec["figures"].get(e.name))]
    for key, path in (("tex", request.tex_path), ("pdf", out)):
        if (path.exists() or path.is_symlink()) and (rec is None or not _same(path, rec.get(key))):
            foreign.append(path)
    if foreign:
        raise InputError("--out", f"{str(foreign[0])!r} was not written by this report builder (or was changed "
                         "since); refusing to replace or delete it", "move it away or choose another --out")


def _write_owner_record(figdir: Path, tex: Path, pdf: Path | None) -> None:
    rec = {"tex": file_sha256(tex), "pdf": file_sha256(pdf) if pdf is not None else None,
           "figures": {p.name: file_sha256(p) for p in sorted(figdir.iterdir())}}
    (figdir / _OWNER).write_text(json.dumps(rec, indent=2, sort_keys=True) + "\n", encoding="utf-8")


def long_horizon_context(inputs: RunInputs, folder: Path, extra_sections=()) -> dict:
    """The "Long horizon" section (its values, figures and template) and the first page's list of claims."""
    from . import long_horizon as LH
    rep = LH.load_long_report(inputs.folder)
    files, m = LH.write_figures(rep, folder) if rep is not None else ((), None)
    own = inputs.verification
    others = [rep] if rep is not None and (own is None or rep.run != own.run) else []
    return {"long_horizon": LH.section(rep, files, m), "claims": LH.claims_summary(own, *others),
            "extra_sections": [*extra_sections, *([LH.TEMPLATE] if rep is not None else [])]}


def build_report(request: ReportRequest, environ: Mapping[str, str] | None = None) -> BuildResult:
    """Render, compile and place a report.

    Parameters
    ----------
    request : ReportRequest
    environ : mapping, optional
        Environment (``SOURCE_DATE_EPOCH``, ``PATH`` for TeX); default ``os.environ``.

    Returns
    -------
    BuildResult

    Raises
    ------
    InputError
        Bad run folder, or an existing ``.tex``, PDF or figure folder at the
        target that this builder did not write (before anything is written).
    ReportBuildError
        latexmk failed; nothing is moved into place.
    """
    environ = dict(os.environ if environ is None else environ)
    inputs = load_run(request.run_dir)
    check_drawable(inputs)
    out = request.out
    if not out.parent.is_dir():
        raise InputError("--out", f"folder {str(out.parent)!r} does not exist", "create it first")
    _check_replaceable(request)
    fig_name = request.figure_dir_name
    build = Path(tempfile.mkdtemp(dir=out.parent, prefix=".etdac-report."))
    try:
        (build / fig_name).mkdir()
        refs = write_figures(inputs, build / fig_name, request.window)
        context = build_context(inputs, refs, fig_name, environ)
        context.update(long_horizon_context(inputs, build / fig_name, context.get("extra_sections", ())))
        tex = render(context)
        (build / f"{_JOB}.tex").write_text(tex, encoding="utf-8")
        have_tex = request.tex_only is False and tex_available_in(environ)
        pdf = _compile(build, environ) if have_tex else None
        _write_owner_record(build / fig_name, build / f"{_JOB}.tex", pdf)
        _move_into_place(build / fig_name, out.parent / fig_name)
        _move_into_place(build / f"{_JOB}.tex", request.tex_path)
        figures = tuple(out.parent / fig_name / r.file for r in refs)
        if pdf is not None:
            _move_into_place(pdf, out)
        if out.parent.resolve() == request.run_dir.resolve():  # removed when the folder gets a new run
            add_derived(request.run_dir, [request.tex_path, *figures, out.parent / fig_name / _OWNER]
                        + ([out] if pdf is not None else []))
        if pdf is not None:
            return BuildResult(Outcome.PDF, request.tex_path, figures, out, f"wrote {out}")
    finally:
        shutil.rmtree(build, ignore_errors=True)
    if request.tex_only:
        return BuildResult(Outcome.TEX_ONLY, request.tex_path, figures, None,
                           f"wrote {request.tex_path} and {out.parent / fig_name}/ (not compiled: --tex-only)")
    return BuildResult(Outcome.NO_TEX, request.tex_path, figures, None,
                       f"TeX not found (latexmk, pdflatex): wrote {request.tex_path}; to build the PDF install "
                       f"the Debian packages {TEX_PACKAGES}")


def tex_available_in(environ: Mapping[str, str]) -> bool:
    """:func:`tex_available` for the PATH of ``environ``."""
    path = environ.get("PATH", os.defpath)
    return shutil.which("latexmk", path=path) is not None and shutil.which("pdflatex", path=path) is not None
