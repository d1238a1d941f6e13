"""The verification report: checks, constants, Table 2; JSON, JUnit and a text table."""

from __future__ import annotations

import json
import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field

import numpy as np

from .constants import ComponentConstants
from .ids import DEFAULT_REQUIRED
from .result import CheckResult, Status
from .windows import WindowSeries

#: Version of the JSON form; :meth:`VerificationReport.from_json` reads this one and 1 (no field).
SCHEMA_VERSION = 2


def _plain(obj):
    """JSON-safe copy: numpy scalars to Python, non-finite floats to None, tuples to lists."""
    if isinstance(obj, dict):
        return {str(k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _plain(obj.tolist())
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        v = float(obj)
        return v if math.isfinite(v) else None
    return obj


@dataclass(frozen=True)
class Table2Row:
    """One agent's row of Table 2 (times in seconds)."""

    agent: int          # 1-based
    low: float          # fbar_i / (eta_bar_i + delta_i)                 (33)
    min: float | None   # observed minimum inter-event interval
    total: int          # events triggered after t = 0
    upper: float        # fbar_i / delta_i: no interval can be longer
    eta_bar: float
    c_bar_sum: float    # sum_j a_ij c_bar_ij
    e_bar: float
    per_interval_margin: float | None  # min_k (interval_k - low_i^k)

    def to_dict(self) -> dict:
        return dict(self.__dict__)

    @classmethod
    def from_dict(cls, d) -> "Table2Row":
        """Inverse of :meth:`to_dict`; ``ValueError`` when malformed."""
        if not isinstance(d, dict):
            raise ValueError("a Table 2 row must be an object")
        opt = lambda v: None if v is None else float(v)  # noqa: E731
        try:
            return cls(int(d["agent"]), float(d["low"]), opt(d["min"]), int(d["total"]), float(d["upper"]),
                       float(d["eta_bar"]), float(d["c_bar_sum"]), float(d["e_bar"]), opt(d.get("per_interval_margin")))
        except (KeyError, TypeError) as err:
            raise ValueError(f"Table 2 row: missing or malformed field {err}") from None



@dataclass(frozen=True)
class RunCoverage:
    """What part of a run a report covers and where its solution came from.

    Attributes
    ----------
    t_end : float
        End of the verified interval [s].
    termination : str or None
        How the run ended (``Termination.value``), None before anything was fed.
    complete : bool
        Whether the run reached ``t_final``.
    steps, jumps, pieces : int
        Steps and jumps verified, and the pieces (chunks or segments) they came in.
    source : str or None
        Where ``etdac verify`` took the solution from (``etdac.verify_run.Source``
        value: ``saved``, ``replay``, ``replay-async``,
        ``simulated``); None when the report was made in memory.
    """

    t_end: float = 0.0
    termination: str | None = None
    complete: bool = False
    steps: int = 0
    jumps: int = 0
    pieces: int = 0
    source: str | None = None

    def __post_init__(self) -> None:
        if isinstance(self.t_end, bool) or not isinstance(self.t_end, (int, float)) or not math.isfinite(self.t_end):
            raise ValueError(f"run t_end must be a finite number, got {self.t_end!r}")
        for name in ("termination", "source"):
            if getattr(self, name) is not None and not isinstance(getattr(self, name), str):
                raise ValueError(f"run {name} must be a string or null")
        if not isinstance(self.complete, bool):
            raise ValueError("run complete must be true or false")
        for name in ("steps", "jumps", "pieces"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise ValueError(f"run {name} must be an integer >= 0, got {v!r}")

    def to_dict(self) -> dict:
        d = dict(self.__dict__)
        if d["source"] is None:
            del d["source"]
        return d

    @classmethod
    def from_dict(cls, d) -> "RunCoverage":
        """Inverse of :meth:`to_dict`; ``ValueError`` naming the field when malformed (untrusted JSON)."""
        if not isinstance(d, dict):
            raise ValueError("verification.json: run must be an object")
        unknown = set(d) - set(cls.__dataclass_fields__)
        if unknown:
            raise ValueError(f"verification.json: run has unknown fields {', '.join(sorted(map(str, unknown)))}")
        try:
            return cls(**d)
        except ValueError as err:
            raise ValueError(f"verification.json: {err}") from None


@dataclass(frozen=True)
class VerificationReport:
    """Outcome of :func:`etdac.verification.verify`.

    Attributes
    ----------
    checks : tuple of CheckResult
    constants : tuple of tuple of ComponentConstants
        ``[phase][component]``.
    table2 : tuple of Table2Row
    scenario : dict
        The resolved scenario (``Scenario.to_dict()``).
    run : RunCoverage
        Horizon, termination, steps, jumps of the verified solution, and its source.
    notes : tuple of str
    settings : dict
    windows : WindowSeries or None
        The windowed evidence (``"windows"`` in the JSON; arrays in ``windows.npz``).
    """

    checks: tuple
    constants: tuple
    table2: tuple
    scenario: dict
    run: RunCoverage = field(default_factory=RunCoverage)
    notes: tuple = ()
    settings: dict = field(default_factory=dict)
    windows: WindowSeries | None = None

    def __post_init__(self) -> None:
        ids = [c.id for c in self.checks]
        if len(set(ids)) != len(ids):
            raise ValueError(f"duplicate check ids in a report: {ids}")
        if not isinstance(self.run, RunCoverage):
            raise ValueError(f"a report's run must be a RunCoverage, got {type(self.run).__name__}")

    @property
    def ids(self) -> tuple:
        return tuple(c.id for c in self.checks)

    def get(self, cid: str) -> CheckResult:
        """The result of check ``cid`` (KeyError naming the known ids otherwise)."""
        for c in self.checks:
            if c.id == cid:
                return c
        raise KeyError(f"no check {cid!r}; known: {', '.join(self.ids)}")

    def require(self, *cids: str) -> None:
        """Raise ``AssertionError`` unless every check in ``cids`` passed.

        The message gives each failing check's status, margin, where and reason.
        """
        bad = [self.get(c) for c in cids if self.get(c).status is not Status.PASS]
        if bad:
            raise AssertionError("; ".join(_describe(c) for c in bad))

    def applicable(self, cids) -> tuple:
        """Ids among ``cids`` that apply to the run's mechanism (not reported "not applicable")."""
        return tuple(c for c in cids if self.get(c).status is not Status.NOT_APPLICABLE)

    def failed(self, cids) -> tuple:
        """Ids among ``cids`` that did not pass (unknown ids raise KeyError)."""
        return tuple(c for c in cids if self.get(c).status is not Status.PASS)

    def to_dict(self) -> dict:
        checks = [c.to_dict() for c in self.checks]
        return _plain({
            "schema": SCHEMA_VERSION,
            "checks": checks,
            "constants": {"note": self.notes[0] if self.notes else "",
                          "components": [c.to_dict() for phase in self.constants for c in phase]},
            "table2": [r.to_dict() for r in self.table2],
            "scenario": self.scenario, "run": self.run.to_dict(), "notes": list(self.notes), "settings": self.settings,
            "windows": self.windows.to_dict() if self.windows is not None else None,
        })

    def to_json(self, indent: int | None = 1) -> str:
        return json.dumps(self.to_dict(), indent=indent, allow_nan=False)

    @classmethod
    def from_dict(cls, d) -> "VerificationReport":
        """Inverse of :meth:`to_dict`.

        ``verification.json`` is untrusted input: every field is type-checked
        and a malformed document raises ``ValueError`` naming the field.
        Documents without ``schema`` (version 1) are read too.
        """
        if not isinstance(d, dict):
            raise ValueError("verification.json is not a JSON object")
        schema = d.get("schema", 1)
        if schema not in (1, SCHEMA_VERSION):
            raise ValueError(f"verification.json has schema {schema!r}; this version reads 1 and {SCHEMA_VERSION}")
        if not isinstance(d.get("checks"), list):
            raise ValueError("verification.json has no list of checks")
        checks = []
        for k, c in enumerate(d["checks"]):
            try:
                checks.append(CheckResult.from_dict(c))
            except ValueError as err:
                raise ValueError(f"verification.json: checks[{k}]: {err}") from None
        const = d.get("constants") or {}
        comps = const.get("components", []) if isinstance(const, dict) else []
        if not isinstance(comps, list):
            raise ValueError("verification.json: constants.components must be a list")
        by_phase: dict = {}
        for c in comps:
            cc = ComponentConstants.from_dict(c)
            by_phase.setdefault(cc.phase, []).append(cc)
        constants = tuple(tuple(by_phase[k]) for k in sorted(by_phase))
        rows = d.get("table2", [])
        if not isinstance(rows, list):
            raise ValueError("verification.json: table2 must be a list")
        table2 = tuple(Table2Row.from_dict(r) for r in rows)
        for name in ("scenario", "settings"):
            if not isinstance(d.get(name, {}), dict):
                raise ValueError(f"verification.json: {name} must be an object")
        notes = d.get("notes", [])
        if not (isinstance(notes, list) and all(isinstance(n, str) for n in notes)):
            raise ValueError("verification.json: notes must be a list of strings")
        windows = WindowSeries.from_dict(d["windows"]) if d.get("windows") is not None else None
        return cls(tuple(checks), constants, table2, d.get("scenario", {}), RunCoverage.from_dict(d.get("run", {})),
                   tuple(notes),
                   d.get("settings", {}), windows)

    @classmethod
    def from_json(cls, text: str) -> "VerificationReport":
        """Parse :meth:`to_json` output (``ValueError`` on malformed JSON or content)."""
        try:
            data = json.loads(text)
        except (TypeError, ValueError) as err:
            raise ValueError(f"verification.json is not valid JSON: {err}") from None
        return cls.from_dict(data)

    def get_or_none(self, cid: str) -> CheckResult | None:
        """The result of check ``cid``, or None when the report does not contain it."""
        return next((c for c in self.checks if c.id == cid), None)

    def to_junit(self, name: str = "etdac.verify", required=None) -> str:
        """JUnit XML, one test case per check, agreeing with ``etdac verify``'s exit code.

        Parameters
        ----------
        name : str
            Suite and class name.
        required : iterable of str, optional
            The checks the run requires (``etdac verify --require``; the CLI
            passes its list).  A required check that did not pass is a
            ``<failure>``, so ``failures > 0`` exactly when ``verify`` exits 3.
            Any other check that did not pass is ``<skipped>`` with the reason
            ("not required: fail ...").  Every case carries its status, margin
            and whether it was required as ``<properties>``.  None (default)
            requires every check: any fail or inconclusive result is a failure.
        """
        req = set(self.ids if required is None else required)
        bad = [c for c in self.checks if c.status is not Status.PASS]
        # a check that does not apply to the run's mechanism is skipped, never failed (the CLI refuses
        # to require one)
        failures = [c for c in bad if c.id in req and c.status is not Status.NOT_APPLICABLE]
        suite = ET.Element("testsuite", name=name, tests=str(len(self.checks)), failures=str(len(failures)),
                           errors="0", skipped=str(len(bad) - len(failures)))
        for c in self.checks:
            case = ET.SubElement(suite, "testcase", classname=name, name=c.id)
            props = ET.SubElement(case, "properties")
            for key, value in (("status", c.status.value), ("margin", _fmt(c.margin)),
                               ("required", str(c.id in req).lower()), ("equation", c.equation)):
                ET.SubElement(props, "property", name=key, value=value)
            if c in failures:
                ET.SubElement(case, "failure", message=_describe(c)).text = c.claim
            elif c.status is Status.NOT_APPLICABLE:
                ET.SubElement(case, "skipped", message=f"not applicable: {c.reason}")
            elif c.status is not Status.PASS:
                ET.SubElement(case, "skipped", message=f"not required: {_describe(c)}")
            ET.SubElement(case, "system-out").text = f"{c.equation}: margin {_fmt(c.margin)}, {c.points} points"
        return ET.tostring(ET.ElementTree(suite).getroot(), encoding="unicode", xml_declaration=True)

    def table(self) -> str:
        """A readable table: id, status, worst margin, where, points, equation."""
        head = ("check", "status", "margin", "points", "eq.", "where")
        rows = [(c.id, c.status.value, _fmt(c.margin), str(c.points), c.equation,
                 c.where.describe() if c.where else "") for c in self.checks]
        w = [max(len(r[k]) for r in rows + [head]) for k in range(5)]
        line = lambda r: "  ".join(r[k].ljust(w[k]) for k in range(5)) + "  " + r[5]
        out = [line(head), line(tuple("-" * x for x in w) + ("-----",))] + [line(r) for r in rows]
        out += [f"not applicable: {ids}: {why}" for why, ids in self.not_applicable().items()]
        # intervals in ms, as in every table etdac prints (simulate, compare, the report)
        ms = lambda v: "-" if v is None or not math.isfinite(v) else f"{v * 1e3:.4f}"  # noqa: E731
        if self.paper_bounds:
            out += ["", "Table 2 (intervals in ms)",
                    f"{'agent':>5} {'low_i [ms]':>12} {'min_i [ms]':>12} {'total_i':>8} {'fbar/delta [ms]':>15}"]
            out += [f"{r.agent:>5} {ms(r.low):>12} {ms(r.min):>12} {r.total:>8} {ms(r.upper):>15}"
                    for r in self.table2]
        else:   # low_i and fbar_i/delta_i are the paper's law's bounds (33): only the observed columns
            out += ["", "Table 2, observed columns (intervals in ms; the bounds low_i, fbar_i/delta_i of (33) are "
                    "the paper's law's)", f"{'agent':>5} {'min_i [ms]':>12} {'total_i':>8}"]
            out += [f"{r.agent:>5} {ms(r.min):>12} {r.total:>8}" for r in self.table2]
        return "\n".join(out + [""] + list(self.notes))

    def not_applicable(self) -> dict:
        """Reason -> the ids (comma-separated) of the checks that do not apply to the run's mechanism."""
        out: dict = {}
        for c in self.checks:
            if c.status is Status.NOT_APPLICABLE:
                out.setdefault(c.reason, []).append(c.id)
        return {why: ", ".join(ids) for why, ids in out.items()}

    @property
    def paper_bounds(self) -> bool:
        """Whether Table 2's bounds (eq. 33) apply: ``thm2.min_interval_bound`` is not "not applicable"."""
        c = self.get_or_none("thm2.min_interval_bound")
        return c is None or c.status is not Status.NOT_APPLICABLE


def _fmt(v) -> str:
    return "-" if v is None or not math.isfinite(v) else f"{v:.4g}"


def _describe(c: CheckResult) -> str:
    where = c.where.describe() if c.where else "n/a"
    return f"{c.id} {c.status.value}: margin {_fmt(c.margin)} at {where}; {c.reason}"
