"""The inputs of a report: one run folder, read and checked before any output.

A run folder is what ``etdac simulate --out DIR`` writes (``summary.json``,
``events.csv``, ``trajectory.npz``) plus, optionally, ``verification.json``
from ``etdac verify DIR``.  Everything that can be wrong with it is reported
as an :class:`~etdac.model.errors.InputError` here, so that the builder never
leaves a half-written report behind.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..integrators.settings import SolverSettings
from ..model.errors import InputError
from ..verification.report import VerificationReport
from ..model.npzread import read_npz
from ..model.runfolder import check_run, is_derived
from ..model.safefs import folder_lock, read_limited
from ..model.scenario import Scenario, scenario_from_dict

__all__ = ["TimeWindow", "RunInputs", "load_run", "TRAJECTORY_KEYS"]

# The arrays the figures need; trajectory.npz holds more (state, z, e, ...).
TRAJECTORY_KEYS = ("t", "r", "rbar", "x", "xtilde", "c", "c_hat", "f", "pairs", "event_agent", "event_time")


@dataclass(frozen=True)
class TimeWindow:
    """A time interval ``[start, end]`` in seconds (the f_i figure, Fig. 7).

    Parameters
    ----------
    start, end : float
        Finite, ``0 <= start < end``.

    Raises
    ------
    InputError
        On a window that is empty, reversed, negative or not finite.
    """

    start: float = 11.0
    end: float = 12.0

    def __post_init__(self) -> None:
        ok = all(isinstance(v, (int, float)) and math.isfinite(v) for v in (self.start, self.end))
        if not ok or self.start < 0 or not self.start < self.end:
            raise InputError("--window", f"[{self.start!r}, {self.end!r}] is not a time window 0 <= START < END",
                             "give two increasing times in seconds, e.g. --window 11 12")

    def clipped(self, t_end: float) -> tuple[TimeWindow, bool]:
        """The window moved inside ``[0, t_end]`` keeping its length where possible.

        Returns
        -------
        tuple
            ``(window, changed)``; a window past the horizon becomes its last
            ``end - start`` seconds, so a short run still shows a full window's
            worth of events.
        """
        if self.end <= t_end:
            return self, False
        length = self.end - self.start
        start = self.start if self.start < t_end else max(0.0, t_end - length)
        return TimeWindow(start, float(t_end)), True


@dataclass(frozen=True, eq=False)
class RunInputs:
    """A run folder, loaded.

    Parameters
    ----------
    folder : Path
    summary : dict
        ``summary.json`` as written by :func:`etdac.run.summary`.
    trajectory : dict of numpy.ndarray
        The arrays of ``trajectory.npz`` named in :data:`TRAJECTORY_KEYS`.
    scenario : Scenario
        Rebuilt from ``summary["scenario"]`` (the scenario as resolved).
    solver : SolverSettings
        Read from ``summary["solver"]``, every value checked.
    verification : VerificationReport or None
        ``verification.json`` when present and valid (typed, field by field), else None.
    verification_problem : str
        Why ``verification`` is None when the file exists but is unusable.
    """

    folder: Path
    summary: dict
    trajectory: dict
    scenario: Scenario
    solver: SolverSettings
    verification: VerificationReport | None
    verification_problem: str = ""

    def __post_init__(self) -> None:
        missing = [k for k in TRAJECTORY_KEYS if k not in self.trajectory]
        if missing:
            raise InputError(str(self.folder / "trajectory.npz"), f"lacks the arrays {', '.join(missing)}",
                             "re-run etdac simulate --out DIR")

    @property
    def t_end(self) -> float:
        """End of the simulated interval [s]."""
        return float(self.summary.get("t_end", self.trajectory["t"][-1]))

    @property
    def is_paper(self) -> bool:
        """True for the paper's Section IV scenario (its values are shown next to ours)."""
        return self.scenario.name == "paper"


#: Largest summary.json read (a 10^4-agent run's is a few MB); a larger one is not etdac's.
MAX_SUMMARY_BYTES = 32 << 20
#: Largest verification.json read (its windows for a 10^4 s run are a few MB).
MAX_VERIFICATION_BYTES = 256 << 20


def _read_json(path: Path) -> Any:
    try:   # a regular file of the folder, not through a link, of bounded size
        return json.loads(read_limited(path.parent, path.name, MAX_SUMMARY_BYTES).decode("utf-8"))
    except FileNotFoundError:
        raise InputError(str(path), "not found", "run etdac simulate --out DIR first") from None
    except InputError:
        raise
    except (OSError, UnicodeDecodeError, ValueError) as err:
        raise InputError(str(path), f"cannot be read as JSON: {err}", "re-run etdac simulate --out DIR") from None


def _read_trajectory(path: Path) -> dict:
    try:   # every member's size checked against the file and the budget before it is read (no npz bomb)
        return read_npz(path.parent, path.name, TRAJECTORY_KEYS)
    except FileNotFoundError:
        raise InputError(str(path), "not found", "run etdac simulate --out DIR first") from None


def _check_trajectory(d: dict, sc: Scenario, where: str) -> None:
    """Shapes, types and finiteness of the arrays the report draws, against the scenario.

    A folder from elsewhere can carry a consistent manifest around arrays that
    do not fit (or hold NaN): refuse it rather than draw a silent report.
    """
    n = sc.n_agents
    t = d["t"]
    problem = None
    if t.ndim != 1 or t.size == 0 or t.dtype.kind != "f" or not np.all(np.isfinite(t)) or np.any(np.diff(t) < 0):
        problem = "t is not a non-empty, finite, non-decreasing vector"
    pairs = d["pairs"]
    if problem is None and (pairs.ndim != 2 or pairs.shape[1:] != (2,) or pairs.dtype.kind not in "iu"
                            or pairs.size and (pairs.min() < 1 or pairs.max() > n)):
        problem = f"pairs is not a list of agent pairs in 1..{n}"
    widths = {"r": n, "rbar": n, "x": n, "xtilde": n, "f": n, "c": len(pairs), "c_hat": len(pairs)}
    for key, width in widths.items() if problem is None else ():
        a = d[key]
        if a.shape != (t.size, width) or a.dtype.kind != "f" or not np.all(np.isfinite(a)):
            problem = f"{key} is not a finite {t.size} x {width} array (it is {a.dtype} {a.shape})"
            break
    ea, et = d["event_agent"], d["event_time"]
    if problem is None and (ea.ndim != 1 or ea.shape != et.shape or ea.dtype.kind not in "iu" or et.dtype.kind != "f"
                            or ea.size and (ea.min() < 1 or ea.max() > n) or not np.all(np.isfinite(et))):
        problem = f"event_agent/event_time are not matching vectors of agents in 1..{n} and finite times"
    if problem:
        raise InputError(where, f"is inconsistent: {problem}", "re-run etdac simulate --out DIR")


def _check_summary(summary: dict, n_agents: int, where: str) -> None:
    """The fields of summary.json the report prints, checked for type and range."""
    def finite(v, allow_none=False):
        return (allow_none and v is None) or (isinstance(v, (int, float)) and not isinstance(v, bool)
                                              and math.isfinite(v))
    agents = summary.get("agents")
    ok = isinstance(agents, list) and len(agents) == n_agents and all(
        isinstance(a, dict) and isinstance(a.get("agent"), int) and isinstance(a.get("events"), int)
        and a["events"] >= 0 and finite(a.get("min_interval"), True) and finite(a.get("mean_interval"), True)
        for a in agents)
    if not ok:
        raise InputError(f"{where}: agents", f"is not a table of {n_agents} agents with integer events and "
                         "finite intervals", "re-run etdac simulate --out DIR")
    for key in ("t_end", "wall_time"):
        if key in summary and not finite(summary[key]):
            raise InputError(f"{where}: {key}", f"is not a finite number: {summary[key]!r}",
                             "re-run etdac simulate --out DIR")
    for key in ("stats", "versions"):
        if key in summary and not isinstance(summary[key], dict):
            raise InputError(f"{where}: {key}", "is not a table", "re-run etdac simulate --out DIR")


def _read_verification(path: Path) -> tuple[VerificationReport | None, str]:
    # optional input: a broken file degrades the report to "not verified" instead of failing it
    if not path.exists():
        return None, ""
    try:
        text = read_limited(path.parent, path.name, MAX_VERIFICATION_BYTES).decode("utf-8")
        return VerificationReport.from_json(text), ""
    except InputError as err:
        return None, f"verification.json is not used ({err.problem})"
    except (OSError, UnicodeDecodeError) as err:
        return None, f"verification.json could not be read ({type(err).__name__})"
    except ValueError as err:
        return None, f"verification.json is not a valid verification report ({err})"


def load_run(folder: str | Path) -> RunInputs:
    """Read and check a run folder.

    Parameters
    ----------
    folder : str or Path
        Output folder of ``etdac simulate``.

    Returns
    -------
    RunInputs

    Raises
    ------
    InputError
        Missing folder, missing or unreadable ``summary.json`` or
        ``trajectory.npz``, or a summary whose scenario does not validate.
    """
    path = Path(folder)
    if not path.is_dir():
        raise InputError(str(path), "is not a run folder (not found or not a directory)",
                         "give the --out folder of etdac simulate")
    with folder_lock(path, "DIR", shared=True):   # read as one run: never while a writer replaces it
        check_run(path)  # one complete run: no interrupted write, no files of different runs
        summary = _read_json(path / "summary.json")
        if not isinstance(summary, dict) or not isinstance(summary.get("scenario"), dict):
            raise InputError(str(path / "summary.json"), "has no scenario table", "re-run etdac simulate --out DIR")
        scenario = scenario_from_dict(summary["scenario"], source=str(path / "summary.json") + ": scenario")
        _check_summary(summary, scenario.n_agents, str(path / "summary.json"))
        try:
            solver = SolverSettings.from_dict(summary.get("solver"))
        except ValueError as err:
            raise InputError(str(path / "summary.json") + ": solver", str(err),
                             "re-run etdac simulate --out DIR") from None
        trajectory = _read_trajectory(path / "trajectory.npz")
        missing = [k for k in TRAJECTORY_KEYS if k not in trajectory]
        if missing:
            raise InputError(str(path / "trajectory.npz"), f"lacks the arrays {', '.join(missing)}",
                             "re-run etdac simulate --out DIR")
        _check_trajectory(trajectory, scenario, str(path / "trajectory.npz"))
        verification, problem = _read_verification(path / "verification.json")
        if verification is not None and not is_derived(path, "verification.json"):
            verification, problem = None, "verification.json belongs to another run (verify this run again)"
        return RunInputs(path, summary, trajectory, scenario, solver, verification, problem)
