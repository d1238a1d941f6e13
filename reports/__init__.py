"""etdac.reports: a run folder as a LaTeX/PDF report (figures, tables, verification).

Layers: :mod:`.inputs` (read a run folder), :mod:`.figures` (data ->
matplotlib), :mod:`.equations` and :mod:`.context` (what is printed),
:mod:`.latex` (escaping and rendering only), :mod:`.build` (latexmk).
"""

from .build import BuildResult, Outcome, ReportBuildError, ReportRequest, build_report
from .inputs import TimeWindow, load_run

__all__ = ["BuildResult", "Outcome", "ReportBuildError", "ReportRequest", "TimeWindow", "build_report", "load_run"]
