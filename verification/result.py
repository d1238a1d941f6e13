"""Results of one check: status, worst margin, where it is attained.

A check evaluates one or more *links* (single inequalities or equalities of a
chain such as eq. (17)) at many points.  Each link gives, per point, the
slack ``bound - value`` (negative means the inequality is violated) and the
magnitude of the terms it compares, from which the explicit tolerance is
computed.  :func:`reduce_links` turns the links into one :class:`CheckResult`.
"""

from __future__ import annotations

import dataclasses
import enum
import math
from dataclasses import dataclass, field

import numpy as np


class LinkKind(enum.Enum):
    """An inequality of the proof, or an identity (checked as ``|lhs - rhs| <= tol``)."""

    INEQUALITY = "inequality"
    EQUALITY = "equality"


class Status(enum.Enum):
    """Outcome of a check."""

    PASS = "pass"
    FAIL = "fail"
    INCONCLUSIVE = "inconclusive"
    #: the check's claim is not a statement about the run's mechanism (``Mechanism.not_applicable``)
    NOT_APPLICABLE = "not-applicable"


@dataclass(frozen=True)
class Tolerance:
    """Explicit tolerance of a pointwise comparison.

    Parameters
    ----------
    rtol : float
        Relative part, multiplied by the magnitude of the compared terms
        (the sum of their absolute values, so a difference of large numbers
        is judged against their size, not against its own).
    atol : float
        Absolute part, in the units of the compared quantity.

    Notes
    -----
    A point passes when ``bound - value >= -(rtol * scale + atol)``.  The
    tolerance is reported with every result; it is never widened to make a
    check pass.
    """

    rtol: float = 1e-9
    atol: float = 0.0

    def __post_init__(self) -> None:
        for name in ("rtol", "atol"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"tolerance {name} must be a finite number >= 0, got {v!r}")

    def allowed(self, scale: np.ndarray) -> np.ndarray:
        """Allowed violation at points whose terms have magnitude ``scale``."""
        return self.rtol * np.abs(scale) + self.atol

    def to_dict(self) -> dict:
        return {"rtol": self.rtol, "atol": self.atol,
                "rule": "pass iff bound - value >= -(rtol * (|bound| + |value| terms) + atol)"}


@dataclass(frozen=True)
class Location:
    """Where a margin is attained; agents and edges numbered from 1 as in the paper.

    Parameters
    ----------
    t : float or None
        Time.
    j : int or None
        Hybrid time index (number of jumps before).
    agent : int or None
    edge : tuple of int or None
        Directed pair ``(i, j)``.
    component : tuple of int or None
        Agents of the connected component.
    phase : int or None
        Topology phase, from 1.
    step : str
        Which link of a chain (e.g. ``"(17) third inequality"``).
    """

    t: float | None = None
    j: int | None = None
    agent: int | None = None
    edge: tuple | None = None
    component: tuple | None = None
    phase: int | None = None
    step: str = ""

    def to_dict(self) -> dict:
        d = {"t": self.t, "j": self.j, "agent": self.agent,
             "edge": list(self.edge) if self.edge is not None else None,
             "component": list(self.component) if self.component is not None else None,
             "phase": self.phase, "step": self.step or None}
        return {k: v for k, v in d.items() if v is not None}

    @classmethod
    def from_dict(cls, d) -> "Location":
        """Inverse of :meth:`to_dict`; ``ValueError`` on a malformed entry (untrusted JSON)."""
        if not isinstance(d, dict):
            raise ValueError("a location must be an object")
        t = d.get("t")
        if t is not None and not isinstance(t, (int, float)):
            raise ValueError("location t must be a number")
        ints = {}
        for name, lowest in (("j", 0), ("agent", 1), ("phase", 1)):  # agents and phases from 1, as written
            v = d.get(name)
            if v is not None and not (isinstance(v, int) and not isinstance(v, bool) and v >= lowest):
                raise ValueError(f"location {name} must be an integer >= {lowest}")
            ints[name] = v
        seqs = {}
        for name in ("edge", "component"):
            v = d.get(name)
            if v is not None and not (isinstance(v, list) and v and all(isinstance(a, int) and not isinstance(a, bool)
                                                                       and a >= 1 for a in v)):
                raise ValueError(f"location {name} must be a non-empty list of agent numbers (from 1)")
            seqs[name] = tuple(v) if v is not None else None
        if seqs["edge"] is not None and len(seqs["edge"]) != 2:  # a directed pair (i, j): edge=[5] read past it
            raise ValueError(f"location edge must be a pair of agents [i, j], got {len(seqs['edge'])} numbers")
        step = d.get("step") or ""
        if not isinstance(step, str):
            raise ValueError("location step must be a string")
        return cls(None if t is None else float(t), ints["j"], ints["agent"], seqs["edge"], seqs["component"],
                   ints["phase"], step)

    def describe(self) -> str:
        parts = []
        if self.t is not None:
            parts.append(f"t={self.t:.6g}")
        if self.j is not None:
            parts.append(f"j={self.j}")
        if self.agent is not None:
            parts.append(f"agent {self.agent}")
        if self.edge is not None:
            parts.append(f"edge {self.edge[0]}-{self.edge[1]}")
        if self.component is not None and self.agent is None:
            parts.append("component {" + ",".join(map(str, self.component)) + "}")
        if self.step:
            parts.append(self.step)
        return ", ".join(parts)


@dataclass(frozen=True, eq=False)
class Link:
    """One inequality ``value <= bound`` evaluated at many points.

    Parameters
    ----------
    label : str
        The inequality in words/symbols, e.g. ``"(19) sum a|e_i-e_j| <= 2 B"``.
    slack : ndarray
        ``bound - value`` per point.  An equality is passed as ``-|lhs - rhs|``.
    scale : ndarray
        Magnitude of the compared terms per point (for the relative tolerance).
    t, j : ndarray
        Time and hybrid index per point.
    component : tuple of int or None
        0-based agents of the component the link is evaluated on.
    phase : int or None
        0-based topology phase.
    agent, edge : ndarray or None
        0-based agent, or index into ``pairs``, per point when the link is per agent/edge.
    pairs : tuple
        Directed pairs (0-based) that ``edge`` indexes.
    tolerance : Tolerance
    """

    label: str
    slack: np.ndarray
    scale: np.ndarray
    t: np.ndarray
    j: np.ndarray
    component: tuple | None = None
    phase: int | None = None
    agent: np.ndarray | None = None
    edge: np.ndarray | None = None
    pairs: tuple = ()
    tolerance: Tolerance = field(default_factory=Tolerance)
    kind: LinkKind = LinkKind.INEQUALITY
    #: per point, added to the tolerance's allowed violation (a known, local error such as event location)
    extra_allowed: np.ndarray | None = None

    def __post_init__(self) -> None:
        n = np.shape(self.slack)[0]
        for name in ("scale", "t", "j"):
            if np.shape(getattr(self, name))[0] != n:
                raise ValueError(f"link {self.label!r}: {name} has another length than slack")

    def location(self, k: int) -> Location:
        """Where flat point ``k`` is; a 2-D link (N x m) has t, j per row and agent/edge per column."""
        r = c = k
        if np.ndim(self.slack) == 2:
            r, c = divmod(k, np.shape(self.slack)[1])
        agent = int(self.agent[c]) + 1 if self.agent is not None else None
        edge = None
        if self.edge is not None:
            i, jj = self.pairs[int(self.edge[c])]
            edge = (i + 1, jj + 1)
        comp = tuple(a + 1 for a in self.component) if self.component is not None else None
        phase = self.phase + 1 if self.phase is not None else None
        return Location(float(self.t[r]), int(self.j[r]), agent, edge, comp, phase, self.label)


@dataclass(frozen=True)
class CheckResult:
    """Verdict of one check.

    Parameters
    ----------
    id : str
        Stable identifier, e.g. ``"thm1.flow_inequality"``.
    claim : str
        The claim in words.
    equation : str
        Paper equation(s), e.g. ``"(26)"``.
    status : Status
    margin : float or None
        Worst ``bound - value`` (negative: violated); None when nothing was checked.
    where : Location or None
        Where ``margin`` is attained.
    points : int
        Number of points (times x components, or events, or intervals) checked.
    tolerance : dict
        The tolerance(s) used.
    details : dict
        Check-specific numbers (per-link margins, per-event jumps, ...); JSON-serialisable.
    reason : str
        Why the status is what it is (always given for fail and inconclusive).
    """

    id: str
    claim: str
    equation: str
    status: Status
    margin: float | None
    where: Location | None
    points: int
    tolerance: dict = field(default_factory=dict)
    details: dict = field(default_factory=dict)
    reason: str = ""

    def __post_init__(self) -> None:
        if not isinstance(self.status, Status):
            raise TypeError(f"{self.id}: status must be a Status, got {self.status!r}")
        if self.points < 0:
            raise ValueError(f"{self.id}: points must be >= 0")
        if self.status is not Status.PASS and not self.reason:
            raise ValueError(f"{self.id}: a {self.status.value} result needs a reason")
        # the fields consumers read through the typed accessors below: checked here, once, so that
        # a report from verification.json (untrusted) has them right or is refused
        for name in ("rtol", "atol"):
            v = self.tolerance.get(name)
            if v is not None and not (isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
                                      and v >= 0):
                raise ValueError(f"{self.id}: tolerance {name} must be a finite number >= 0, got {v!r}")
        if not isinstance(self.tolerance.get("rule", ""), str):
            raise ValueError(f"{self.id}: tolerance rule must be a string")
        judged = self.details.get("windows_judged", [])
        if not (isinstance(judged, (list, tuple)) and all(isinstance(k, int) and not isinstance(k, bool) and k >= 0
                                                           for k in judged)):
            raise ValueError(f"{self.id}: details windows_judged must be a list of window indices >= 0")

    @property
    def rtol(self) -> float | None:
        """Relative part of a pointwise check's tolerance (None for the rule-based limit checks)."""
        v = self.tolerance.get("rtol")
        return None if v is None else float(v)

    @property
    def atol(self) -> float | None:
        """Absolute part of a pointwise check's tolerance (None for the rule-based limit checks)."""
        v = self.tolerance.get("atol")
        return None if v is None else float(v)

    @property
    def rule(self) -> str:
        """The decision rule in words (the pointwise tolerance rule, or a limit check's statistical rule)."""
        return self.tolerance.get("rule", "")

    @property
    def judged_windows(self) -> tuple[int, ...]:
        """Indices of the windows a limit verdict was judged on (empty for the pointwise checks)."""
        return tuple(self.details.get("windows_judged", ()))

    def to_dict(self) -> dict:
        return {"id": self.id, "claim": self.claim, "equation": self.equation,
                "status": self.status.value, "margin": _finite_or_none(self.margin),
                "where": self.where.to_dict() if self.where is not None else None,
                "points": int(self.points), "tolerance": self.tolerance,
                "reason": self.reason, "details": self.details}

    @classmethod
    def from_dict(cls, d) -> "CheckResult":
        """Inverse of :meth:`to_dict`; ``ValueError`` naming the field on a malformed entry."""
        from .ids import CHECK_IDS
        if not isinstance(d, dict):
            raise ValueError("a check must be an object")
        cid = d.get("id")
        if cid not in CHECK_IDS:
            raise ValueError(f"unknown check id {cid!r}")
        try:
            status = Status(d.get("status"))
        except ValueError:
            raise ValueError(f"{cid}: status must be one of {', '.join(s.value for s in Status)}") from None
        margin = d.get("margin")
        if margin is not None and not isinstance(margin, (int, float)):
            raise ValueError(f"{cid}: margin must be a number or null")
        points = d.get("points", 0)
        if not (isinstance(points, int) and points >= 0):
            raise ValueError(f"{cid}: points must be an integer >= 0")
        for name in ("claim", "equation", "reason"):
            if not isinstance(d.get(name, ""), str):
                raise ValueError(f"{cid}: {name} must be a string")
        for name in ("tolerance", "details"):
            if not isinstance(d.get(name, {}), dict):
                raise ValueError(f"{cid}: {name} must be an object")
        where = Location.from_dict(d["where"]) if d.get("where") is not None else None
        return cls(cid, d.get("claim", ""), d.get("equation", ""), status,
                   None if margin is None else float(margin), where, points, d.get("tolerance", {}),
                   d.get("details", {}), d.get("reason", "") or ("" if status is Status.PASS else "(no reason)"))


def _finite_or_none(v: float | None) -> float | None:
    if v is None or not math.isfinite(v):
        return None
    return float(v)


@dataclass(frozen=True)
class LinkSummary:
    """Worst point of one link."""

    label: str
    margin: float
    allowed: float
    violations: int
    points: int
    where: Location
    kind: LinkKind = LinkKind.INEQUALITY

    def to_dict(self) -> dict:
        return {"label": self.label, "kind": self.kind.value, "margin": self.margin, "allowed_violation": self.allowed,
                "violating_points": self.violations, "points": self.points,
                "where": self.where.to_dict()}


def summarise(link: Link) -> LinkSummary | None:
    """Worst point of ``link``: the most negative violating point, else the smallest slack."""
    slack = np.asarray(link.slack, dtype=float).reshape(-1)
    if slack.size == 0:
        return None
    scale = np.asarray(link.scale, dtype=float).reshape(-1)
    extra = None if link.extra_allowed is None else np.asarray(link.extra_allowed, dtype=float).reshape(-1)
    if slack.min() >= 0:     # nothing can violate (allowed >= 0): skip the per-point tolerance
        k = int(np.argmin(slack))
        allowed_k = float(link.tolerance.allowed(scale[k:k + 1])[0] + (extra[k] if extra is not None else 0.0))
        return LinkSummary(link.label, float(slack[k]), allowed_k, 0, int(slack.size), link.location(k), link.kind)
    allowed = link.tolerance.allowed(scale)
    if extra is not None:
        allowed = allowed + extra
    bad = slack < -allowed
    bad |= ~np.isfinite(slack)
    if bad.any():
        idx = np.flatnonzero(bad)
        k = int(idx[np.argmin(np.where(np.isfinite(slack[idx]), slack[idx], -np.inf))])
    else:
        k = int(np.argmin(slack))
    return LinkSummary(link.label, float(slack[k]), float(allowed[k]), int(bad.sum()), int(slack.size),
                       link.location(k), link.kind)


def merge(a: LinkSummary | None, b: LinkSummary) -> LinkSummary:
    """The summary of two sets of points of one link from their summaries.

    Exact: the worst point of the union is the worse of the two worst points
    (a violating point beats a non-violating one, then the smaller margin),
    so reducing a run chunk by chunk gives what reducing it at once gives.
    """
    if a is None:
        return b
    pick = min((a, b), key=lambda s: (s.violations == 0, s.margin))
    return dataclasses.replace(pick, violations=a.violations + b.violations, points=a.points + b.points)


class LinkPool:
    """Running reduction of the links of one check over a stream of chunks.

    Keeps one :class:`LinkSummary` per (label, phase, component): memory does
    not grow with the number of points.
    """

    def __init__(self) -> None:
        self._by_key: dict = {}
        self.points = 0

    def add(self, links, points: int = 0) -> None:
        for lk in links:
            s = summarise(lk)
            if s is not None:
                key = (lk.label, lk.phase, lk.component)
                self._by_key[key] = merge(self._by_key.get(key), s)
        self.points += int(points)

    def copy(self) -> "LinkPool":
        out = LinkPool()
        out._by_key, out.points = dict(self._by_key), self.points
        return out

    def add_summaries(self, summaries, points: int = 0) -> None:
        """Merge summaries reduced elsewhere (the generated kernel's links, :mod:`.links`)."""
        for s in summaries:
            key = ("summary", s.label, s.where.phase, s.where.component)
            self._by_key[key] = merge(self._by_key.get(key), s)
        self.points += int(points)

    @property
    def summaries(self) -> list:
        return list(self._by_key.values())

    def reduce(self) -> tuple:
        return reduce_summaries(self.summaries, self.points)


def reduce_links(links: list, points: int) -> tuple[Status, float | None, Location | None, list]:
    """Status, worst margin and its location over ``links`` (see :func:`reduce_summaries`)."""
    return reduce_summaries([s for s in (summarise(lk) for lk in links) if s is not None], points)


def reduce_summaries(summaries: list, points: int) -> tuple[Status, float | None, Location | None, list]:
    """Status, worst margin and its location over the links' summaries.

    Returns ``(status, margin, where, summaries)``: fail when any point of any
    link violates its tolerance (then margin/where are of the worst violating
    point), else pass with the smallest slack of the inequalities (identities
    have slack ``-|residual|``, reported per link in the details); inconclusive
    when nothing was evaluated.
    """
    if not summaries or points == 0:
        return Status.INCONCLUSIVE, None, None, summaries
    failing = [s for s in summaries if s.violations]
    pool = failing or [s for s in summaries if s.kind is LinkKind.INEQUALITY] or summaries
    worst = min(pool, key=lambda s: s.margin)
    return (Status.FAIL if failing else Status.PASS), worst.margin, worst.where, summaries


def per_label(summaries: list) -> list:
    """Worst summary per distinct label (links repeat over phases and components)."""
    best: dict = {}
    for s in summaries:
        cur = best.get(s.label)
        key = (s.violations == 0, s.margin)
        if cur is None or key < (cur.violations == 0, cur.margin):
            best[s.label] = s
    out = []
    for label, s in best.items():
        total = sum(x.points for x in summaries if x.label == label)
        bad = sum(x.violations for x in summaries if x.label == label)
        out.append({**s.to_dict(), "points": total, "violating_points": bad})
    return out
