"""A run folder as typed Python objects: ``load_run(DIR)``.

What ``etdac simulate`` / ``etdac paper`` write, read back for analysis::

    from etdac import load_run
    run = load_run("out/paper")
    run.scenario                        # Scenario (validated, as resolved: random draws included)
    run.summary.agents[0].min_interval  # seconds
    run.summary.solver                  # SolverSettings that produced the run
    run.trajectory.window(11, 12)["f"]  # samples, times in s
    run.verification.get("thm2.min_interval_bound").status   # VerificationReport or None

Everything is read as untrusted input and checked (the folder's manifest,
the scenario's rules, the verification report field by field) by the same
code ``etdac report`` uses; a bad folder raises
:class:`~etdac.model.errors.InputError`.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .integrators.settings import SolverSettings
from .integrators.solution import Termination
from .model.errors import InputError
from .model.scenario import Scenario
from .verification.report import VerificationReport

__all__ = ["AgentStats", "RunSummary", "Trajectory", "RunResult", "load_run"]


@dataclass(frozen=True)
class AgentStats:
    """One agent's observed events (the paper's Table 2 columns); intervals in seconds."""

    agent: int                   # from 1
    events: int                  # after t = 0
    min_interval: float | None   # min_i [s]
    mean_interval: float | None  # [s]


@dataclass(frozen=True)
class RunSummary:
    """``summary.json``, typed.

    Attributes
    ----------
    scenario_name : str
    termination : Termination
    t_end : float
        Where the run stopped [s].
    wall_time : float
        Wall time of the simulation stage [s] (model build and compilation included).
    solver : SolverSettings
        The settings that produced the run (backend and record resolved).
    agents : tuple of AgentStats
    versions : dict
    """

    scenario_name: str
    termination: Termination
    t_end: float
    wall_time: float
    solver: SolverSettings
    agents: tuple[AgentStats, ...]
    versions: dict

    @classmethod
    def from_dict(cls, d: Mapping, where: str = "summary.json") -> "RunSummary":
        try:
            agents = tuple(AgentStats(int(a["agent"]), int(a["events"]),
                                      None if a["min_interval"] is None else float(a["min_interval"]),
                                      None if a["mean_interval"] is None else float(a["mean_interval"]))
                           for a in d["agents"])
            return cls(str(d["scenario_name"]), Termination[d["termination"]], float(d["t_end"]),
                       float(d.get("wall_time", float("nan"))), SolverSettings.from_dict(d["solver"]), agents,
                       dict(d.get("versions", {})))
        except (KeyError, TypeError, ValueError) as err:
            raise InputError(where, f"malformed: {type(err).__name__}: {err}", "re-run etdac simulate") from None


@dataclass(frozen=True, eq=False)
class Trajectory:
    """The samples of ``trajectory.npz``: ``t`` [s], ``j``, and per-agent / per-pair arrays by name.

    ``traj["x"]`` has shape ``(len(t), n_agents)``; ``traj["c"]`` one column per
    directed pair ``traj["pairs"]`` (agents from 1); ``event_agent`` /
    ``event_time`` list every broadcast.
    """

    arrays: Mapping[str, np.ndarray]

    @property
    def t(self) -> np.ndarray:
        return self.arrays["t"]

    def __getitem__(self, name: str) -> np.ndarray:
        if name not in self.arrays:
            raise KeyError(f"no array {name!r} in trajectory.npz; it has {', '.join(sorted(self.arrays))}")
        return self.arrays[name]

    def __contains__(self, name: str) -> bool:
        return name in self.arrays

    def window(self, start: float, end: float) -> dict[str, np.ndarray]:
        """The time-indexed arrays restricted to ``start <= t <= end`` (others unchanged)."""
        sel = (self.t >= start) & (self.t <= end)
        n = self.t.size
        return {k: (v[sel] if v.ndim >= 1 and v.shape[0] == n and k not in ("event_agent", "event_time") else v)
                for k, v in self.arrays.items()}

    def __repr__(self) -> str:
        return f"Trajectory({self.t.size} samples, t in [{self.t[0]:g}, {self.t[-1]:g}] s, " \
               f"arrays: {', '.join(sorted(self.arrays))})"


@dataclass(frozen=True, eq=False)
class RunResult:
    """A run folder: scenario, summary, trajectory samples and (when verified) the verification report."""

    folder: Path
    scenario: Scenario
    summary: RunSummary
    trajectory: Trajectory
    verification: VerificationReport | None

    def __repr__(self) -> str:
        v = "verified" if self.verification is not None else "not verified"
        return (f"RunResult({str(self.folder)!r}: scenario {self.scenario.name!r}, {self.scenario.n_agents} agents, "
                f"t_end {self.summary.t_end:g} s, {self.summary.solver.backend.value}, {v})")


def _read_arrays(path: Path) -> dict[str, np.ndarray]:
    from .model.npzread import read_npz
    try:   # sizes checked before anything is allocated (see etdac.model.npzread)
        return read_npz(path.parent, path.name)
    except FileNotFoundError:
        raise InputError(str(path), "not found", "re-run etdac simulate --out DIR") from None


def load_run(folder: str | Path) -> RunResult:
    """Read and check a run folder (``etdac simulate --out DIR``).

    Raises
    ------
    InputError
        Not a complete run folder, or a file in it malformed.
    """
    from .model.safefs import folder_lock
    from .reports.inputs import load_run as read_folder
    path = Path(folder)
    if not path.is_dir():
        return read_folder(path)   # raises the reader's "is not a run folder"
    with folder_lock(path, "DIR", shared=True):   # every file of one run: no writer in between
        inputs = read_folder(folder)
        trajectory = Trajectory(_read_arrays(path / "trajectory.npz"))
    summary = RunSummary.from_dict(inputs.summary, str(path / "summary.json"))
    return RunResult(path, inputs.scenario, summary, trajectory, inputs.verification)
