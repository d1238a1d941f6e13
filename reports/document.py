"""Build a LaTeX document into a folder safely: the one place that runs ``pdflatex`` and replaces files.

:func:`build_document` is what ``etdac report`` (:mod:`.build`) and ``etdac
sweep report`` (:mod:`etdac.sweep.report`) share.  A document is a PDF path
(:class:`DocumentTarget`); beside it go ``<stem>.tex`` and ``<stem>-figures/``.
The protections against hostile names and folders (issue 12) live here:

* everything is produced in a private ``mkdtemp`` folder next to the target
  and moved into place only when complete, so a failed build leaves no
  partial document;
* pdflatex always compiles the fixed name ``./report.tex`` in that folder,
  with ``-no-shell-escape``: the user's file name never reaches its command
  line, and a ``texmf.cnf`` that enables ``\\write18`` cannot make a document
  run commands (pdflatex is run directly, so no ``latexmkrc`` is read either);
* a file or folder at the target is replaced only if its SHA-256 is the one
  this builder recorded when it wrote it (``<stem>-figures/.etdac-report.json``),
  so a user's own ``thesis.tex`` or ``thesis-figures/myfig.png`` is never
  overwritten or deleted.

Without TeX the ``.tex`` and figures are still written and the result names
the Debian packages to install.
"""

from __future__ import annotations

import enum
import json
import os
import re
import shutil
import subprocess
import tempfile
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

from ..model.errors import InputError
from ..model.runfolder import file_sha256

__all__ = ["TEX_PACKAGES", "Outcome", "BuildResult", "ReportBuildError", "DocumentTarget", "build_document",
           "tex_available", "tex_available_in"]

TEX_PACKAGES = "texlive-latex-base texlive-latex-recommended texlive-science texlive-pictures latexmk"
#: ``-no-shell-escape`` explicitly: a texmf.cnf that enables ``\write18`` must not let a report run
#: commands.  pdflatex itself, not latexmk: latexmk's Perl start and file scan cost ~0.5 s of every
#: report (the end of ``etdac paper``'s critical path), and it would read a ``latexmkrc``.
_PDFLATEX = ("pdflatex", "-no-shell-escape", "-interaction=nonstopmode", "-halt-on-error", "-file-line-error")
#: Files through which one pass hands cross-references (labels, pages, contents, longtable widths,
#: PDF outlines) to the next: passes repeat until a pass leaves them as it found them, as latexmk's
#: rule does (two passes for etdac's documents), at most MAX_PASSES.
_HANDOVER = (".aux", ".toc", ".out", ".lof", ".lot")
MAX_PASSES = 5
#: The job name inside the private build folder.  The user's file name never
#: reaches pdflatex's command line (a name such as ``-output-directory=x.pdf``
#: would be read as an option); the result is renamed to it afterwards.
_JOB = "report"
#: The record left in every figure folder this builder writes: the SHA-256 of
#: the .tex, the PDF and each figure.
_OWNER = ".etdac-report.json"


class Outcome(enum.Enum):
    """What a build produced."""

    PDF = "pdf"
    TEX_ONLY = "tex-only"  # asked for with --tex-only
    NO_TEX = "no-tex"  # TeX missing: .tex and figures only


class ReportBuildError(RuntimeError):
    """pdflatex failed on a generated document (an internal error, not bad input)."""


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


@dataclass(frozen=True)
class DocumentTarget:
    """Where a document goes: ``pdf``, the ``.tex`` beside it with the same stem, and ``<stem>-figures/``.

    Parameters
    ----------
    pdf : Path
        Must end in ``.pdf`` and not be a folder (``InputError`` naming ``--out`` otherwise).
    """

    pdf: Path

    def __post_init__(self) -> None:
        pdf = Path(self.pdf)
        if pdf.suffix.lower() != ".pdf":
            raise InputError("--out", f"{str(pdf)!r} does not end in .pdf", "give a file name such as report.pdf")
        if pdf.exists() and pdf.is_dir():
            raise InputError("--out", f"{str(pdf)!r} is a folder", "give a file name such as report.pdf")
        object.__setattr__(self, "pdf", pdf)

    @property
    def tex(self) -> Path:
        return self.pdf.with_suffix(".tex")

    @property
    def figure_dir_name(self) -> str:
        # used inside \graphicspath: keep it to characters TeX reads literally
        return re.sub(r"[^A-Za-z0-9.-]", "-", self.pdf.stem) + "-figures"

    @property
    def figure_dir(self) -> Path:
        return self.pdf.parent / self.figure_dir_name

    @property
    def owner_record(self) -> Path:
        """The record of what this builder wrote here (SHA-256 of the .tex, the PDF and each figure)."""
        return self.figure_dir / _OWNER

    def check_replaceable(self) -> None:
        """Refuse (InputError), before anything is written, to replace a file or folder this builder did not write.

        Also refuses a target whose folder does not exist.
        """
        if not self.pdf.parent.is_dir():
            raise InputError("--out", f"folder {str(self.pdf.parent)!r} does not exist", "create it first")
        figdir = self.figure_dir
        rec = _owner_record(figdir) if figdir.is_dir() and not figdir.is_symlink() else None
        foreign = []
        if figdir.exists() or figdir.is_symlink():
            if rec is None:
                foreign.append(figdir)
            else:
                foreign += [e for e in figdir.iterdir()
                            if e.name != _OWNER and not _same(e, rec["figures"].get(e.name))]
        for key, path in (("tex", self.tex), ("pdf", self.pdf)):
            if (path.exists() or path.is_symlink()) and (rec is None or not _same(path, rec.get(key))):
                foreign.append(path)
        if foreign:
            raise InputError("--out", f"{str(foreign[0])!r} was not written by this report builder (or was changed "
                             "since); refusing to replace or delete it", "move it away or choose another --out")


#: ``compose(figure_folder) -> (latex_text, figure_file_names)``
Compose = Callable[[Path], tuple[str, Sequence[str]]]


def build_document(target: DocumentTarget, compose: Compose, *, tex_only: bool = False,
                   environ: Mapping[str, str] | None = None) -> BuildResult:
    """Write the document ``compose`` makes to ``target``: figures, ``.tex`` and (with TeX) the PDF.

    Parameters
    ----------
    target : DocumentTarget
    compose : callable
        Called once with the (empty, private) figure folder: draws the figures
        into it and returns the LaTeX source and the names of the figure files.
        The source refers to the figures through ``target.figure_dir_name``.
    tex_only : bool
        Do not compile.
    environ : mapping, optional
        Environment of pdflatex (``PATH``, ``SOURCE_DATE_EPOCH``); default ``os.environ``.

    Returns
    -------
    BuildResult

    Raises
    ------
    InputError
        The target's folder is missing, or a ``.tex``, PDF or figure folder at
        the target was not written by this builder (nothing is written).
    ReportBuildError
        pdflatex failed; nothing is moved into place.
    """
    environ = dict(os.environ if environ is None else environ)
    target.check_replaceable()
    fig_name, out = target.figure_dir_name, target.pdf
    build = Path(tempfile.mkdtemp(dir=out.parent, prefix=".etdac-report."))
    try:
        (build / fig_name).mkdir()
        text, names = compose(build / fig_name)
        tex = build / f"{_JOB}.tex"
        tex.write_text(text, encoding="utf-8")
        pdf = _compile(build, environ) if not tex_only and tex_available_in(environ) else None
        _write_owner_record(build / fig_name, tex, pdf)
        _move_into_place(build / fig_name, target.figure_dir)
        _move_into_place(tex, target.tex)
        if pdf is not None:
            _move_into_place(pdf, out)
    finally:
        shutil.rmtree(build, ignore_errors=True)
    figures = tuple(target.figure_dir / n for n in names)
    if pdf is not None:
        return BuildResult(Outcome.PDF, target.tex, figures, out, f"wrote {out}")
    if tex_only:
        return BuildResult(Outcome.TEX_ONLY, target.tex, figures, None,
                           f"wrote {target.tex} and {target.figure_dir}/ (not compiled: --tex-only)")
    return BuildResult(Outcome.NO_TEX, target.tex, figures, None,
                       f"TeX not found (pdflatex): wrote {target.tex}; to build the PDF install "
                       f"the Debian packages {TEX_PACKAGES}")


def tex_available() -> bool:
    """True when ``pdflatex`` is on PATH."""
    return tex_available_in(os.environ)


def tex_available_in(environ: Mapping[str, str]) -> bool:
    """:func:`tex_available` for the PATH of ``environ``."""
    path = environ.get("PATH", os.defpath)
    return shutil.which("pdflatex", path=path) is not None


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


def _handover(build: Path) -> tuple:
    return tuple(file_sha256(p) if p.is_file() else None for p in (build / f"{_JOB}{e}" for e in _HANDOVER))


def _compile(build: Path, environ: Mapping[str, str]) -> Path:
    """pdflatex passes until the cross-references settle (:data:`_HANDOVER`); the PDF."""
    cmd, env, before = [*_PDFLATEX, f"./{_JOB}.tex"], _latex_env(environ), None
    deadline = time.monotonic() + 600.0   # for all passes together
    for _ in range(MAX_PASSES):
        try:
            proc = subprocess.run(cmd, cwd=build, env=env, capture_output=True, text=True,
                                  timeout=max(deadline - time.monotonic(), 1.0), stdin=subprocess.DEVNULL)
        except subprocess.TimeoutExpired:
            raise ReportBuildError("pdflatex did not finish within 600 s") from None
        if proc.returncode != 0:
            raise ReportBuildError(f"pdflatex failed ({_first_error(build / f'{_JOB}.log')})")
        after = _handover(build)
        if after == before:
            break
        before = after
    else:   # as latexmk: a document whose cross-references never settle is not a finished document
        raise ReportBuildError(f"the cross-references did not settle in {MAX_PASSES} pdflatex passes")
    pdf = build / f"{_JOB}.pdf"
    if not pdf.exists():
        raise ReportBuildError(f"pdflatex wrote no PDF ({_first_error(build / f'{_JOB}.log')})")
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


def _write_owner_record(figdir: Path, tex: Path, pdf: Path | None) -> None:
    rec = {"tex": file_sha256(tex), "pdf": file_sha256(pdf) if pdf is not None else None,
           "figures": {p.name: file_sha256(p) for p in sorted(figdir.iterdir())}}
    (figdir / _OWNER).write_text(json.dumps(rec, indent=2, sort_keys=True) + "\n", encoding="utf-8")
