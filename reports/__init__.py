"""etdac.reports: a run folder as a LaTeX/PDF report (figures, tables, verification).

Layers: :mod:`.inputs` (read a run folder), :mod:`.figures` (data ->
matplotlib), :mod:`.equations` and :mod:`.context` (what is printed),
:mod:`.latex` (escaping and rendering only), :mod:`.build` (a run's report),
:mod:`.document` (build any LaTeX document into a folder safely: pdflatex, owner record).
"""

import importlib

#: Where each name lives.  Loaded on first use (PEP 562): the builder imports matplotlib and sympy
#: (~1.5 s), which ``etdac paper`` must not pay before it forks its long run, only to check --window.
_WHERE = {"ReportRequest": ".build", "build_report": ".build", "BuildResult": ".document",
          "DocumentTarget": ".document", "Outcome": ".document", "ReportBuildError": ".document",
          "build_document": ".document", "TimeWindow": ".inputs", "load_run": ".inputs"}

__all__ = sorted(_WHERE)


def __getattr__(name: str):
    if name not in _WHERE:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(_WHERE[name], __name__), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_WHERE))
