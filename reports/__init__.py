"""etdac.reports: a run folder as a LaTeX/PDF report (figures, tables, verification).

Layers: :mod:`.inputs` (read a run folder), :mod:`.figures` (data ->
matplotlib), :mod:`.equations` and :mod:`.context` (what is printed),
:mod:`.latex` (escaping and rendering only), :mod:`.build` (a run's report),
:mod:`.document` (build any LaTeX document into a folder safely: latexmk, owner record).
"""

from .build import ReportRequest, build_report
from .document import BuildResult, DocumentTarget, Outcome, ReportBuildError, build_document
from .inputs import TimeWindow, load_run

__all__ = ["BuildResult", "DocumentTarget", "Outcome", "ReportBuildError", "ReportRequest", "TimeWindow",
           "build_document", "build_report", "load_run"]
