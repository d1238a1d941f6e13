"""Symbolic links of the pointwise checks and their running reduction.

A :class:`LinkSpec` is one inequality (or identity) of a check with its slack
``bound - value`` and the magnitude of the compared terms as CasADi
expressions of ``(t, x, theta1, theta2)``.  :mod:`.kernel` evaluates every
link of a phase at every sample point and folds it into a
:class:`LinkAccumulator` column (worst point, violations, points), so no
per-point array of a link ever exists; the accumulator turns its columns
into the :class:`~.result.LinkSummary` objects the checks report.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from .result import LinkKind, LinkSummary, Location, merge

#: Columns of one accumulator row: worst slack, allowed violation there, t, j of it,
#: violating points, points, "a violating point was seen", selection key of the worst violation.
ACC_WIDTH = 8
SLACK, ALLOWED, T, J, BAD, POINTS, HAS_BAD, KEY = range(ACC_WIDTH)


@dataclass(frozen=True, eq=False)
class LinkSpec:
    """One link ``value <= bound`` of a check, symbolic.

    Parameters
    ----------
    label : str
    slack, scale : casadi.SX
        ``bound - value`` (an identity: ``-|lhs - rhs|``) and the magnitude of the compared terms.
    phase : int or None
        0-based topology phase (None: the states at jumps, any phase).
    component : tuple or None
        0-based agents of the component.
    agent, edge : int or None
        0-based agent, or index into ``pairs``, when the link is per agent / per directed pair.
    kind : LinkKind
    extra : casadi.SX or None
        Multiplied by the point's bracket (event location) and added to the allowed violation.
    """

    label: str
    slack: object
    scale: object
    phase: int | None = None
    component: tuple | None = None
    agent: int | None = None
    edge: int | None = None
    kind: LinkKind = LinkKind.INEQUALITY
    extra: object = None

    def location(self, t: float, j: int, pairs: tuple) -> Location:
        edge = None
        if self.edge is not None:
            i, jj = pairs[self.edge]
            edge = (i + 1, jj + 1)
        return Location(float(t), int(j), None if self.agent is None else self.agent + 1, edge,
                        None if self.component is None else tuple(a + 1 for a in self.component),
                        None if self.phase is None else self.phase + 1, self.label)


def empty_rows(n: int) -> np.ndarray:
    """Accumulator rows of ``n`` links that have seen no point."""
    acc = np.zeros((n, ACC_WIDTH))
    acc[:, SLACK] = np.inf
    acc[:, KEY] = np.inf
    return acc


def merge_rows(rows: np.ndarray, later: np.ndarray) -> None:
    """Fold ``later`` (rows of the points after those of ``rows``) into ``rows``, in place.

    The result is the one folding every point in order gives (the generated
    ``etdac_fold``): the worst violation is the smallest key, else the smallest
    slack, the earlier point on ties; counts add.
    """
    bad_a, bad_b = rows[:, HAS_BAD] != 0, later[:, HAS_BAD] != 0
    take_bad = bad_b & (~bad_a | (later[:, KEY] < rows[:, KEY]))
    take_ok = ~bad_b & ~bad_a & (later[:, SLACK] < rows[:, SLACK])
    rows[np.ix_(take_bad, [SLACK, ALLOWED, T, J, HAS_BAD, KEY])] = later[np.ix_(take_bad, [SLACK, ALLOWED, T, J,
                                                                                          HAS_BAD, KEY])]
    rows[np.ix_(take_ok, [SLACK, ALLOWED, T, J])] = later[np.ix_(take_ok, [SLACK, ALLOWED, T, J])]
    rows[:, BAD] += later[:, BAD]
    rows[:, POINTS] += later[:, POINTS]


class LinkAccumulator:
    """Running reduction of every link of one kernel slot (a phase's flow points, or the jump states).

    Parameters
    ----------
    specs : list of (check id, LinkSpec)
    pairs : tuple
        The layout's directed pairs (for edge locations).

    Notes
    -----
    The worst point of a link is the most negative violating point (a
    non-finite slack counts as the worst violation), else the smallest slack,
    the first such point in feeding order on ties: :func:`~.result.summarise`
    and :func:`~.result.merge` applied to the whole stream at once.
    """

    def __init__(self, specs: list, pairs: tuple) -> None:
        self.checks = [c for c, _ in specs]
        self.specs = [s for _, s in specs]
        self.pairs = pairs
        self.rows = empty_rows(len(self.specs))       # generated C folds points into these
        self.summaries_vm: list = [None] * len(self.specs)   # CasADi-VM path: merged LinkSummary per link
        self.points = 0

    def column(self, k: int) -> LinkSummary | None:
        if self.summaries_vm[k] is not None:
            return self.summaries_vm[k]
        r = self.rows[k]
        if r[POINTS] == 0:
            return None
        s = self.specs[k]
        return LinkSummary(s.label, float(r[SLACK]), float(r[ALLOWED]), int(r[BAD]), int(r[POINTS]),
                           s.location(r[T], int(r[J]), self.pairs), s.kind)

    def add_vm(self, k: int, summary: LinkSummary) -> None:
        self.summaries_vm[k] = merge(self.summaries_vm[k], summary)

    def summaries(self, check: str) -> list:
        """Per (label, phase, component) of ``check``, the merged summary of its links (agents, edges)."""
        by_key: dict = {}
        for k, (cid, s) in enumerate(zip(self.checks, self.specs)):
            if cid != check:
                continue
            summ = self.column(k)
            if summ is not None:
                key = (s.label, s.phase, s.component)
                by_key[key] = merge(by_key.get(key), summ)
        return list(by_key.values())


@dataclass(frozen=True, eq=False)
class KernelFunction:
    """One generated Function: ``(t, x, theta1, theta2) -> [exports, slack, scale, extra]``."""

    name: str
    fn: ca.Function
    exports: tuple          # ((name, offset, size), ...)
    n_exp: int
    specs: list             # [(check id, LinkSpec)]

    @property
    def n_links(self) -> int:
        return len(self.specs)


def kernel_function(name: str, cl, ins: list, exports: list, specs: list) -> KernelFunction:
    parts, lay, off = [], [], 0
    for ename, e in exports:
        e = ca.densify(ca.vec(e))
        lay.append((ename, off, int(e.numel())))
        off += int(e.numel())
        parts.append(e)
    links = [s for _, s in specs]
    parts += [ca.vertcat(*[s.slack for s in links]), ca.vertcat(*[s.scale for s in links]),
              ca.vertcat(*[s.extra if s.extra is not None else ca.SX(0) for s in links])]
    # outputs, V-derivatives and terms are built separately and repeat subexpressions
    # (e, dx_hat, |dx_hat| + mu, ...): common subexpression elimination evaluates each once
    fn = ca.Function(name, [cl.t, cl.xs, cl.p, *ins], [ca.cse(ca.densify(ca.vertcat(*parts)))])
    return KernelFunction(name, fn, tuple(lay), off, specs)
