"""Windowed evidence: per-window statistics of a run, accumulated chunk by chunk.

Windows are ``[t0 + k W, t0 + (k + 1) W)``.  Per window and agent: max and
RMS ``|x_tilde_i|`` (RMS from the quadrature weights of the points, i.e.
``sqrt(int ||x_tilde_i||^2 dt / W)``), max ``|e_i|``, broadcasts per second,
the smallest inter-event interval ending in the window and ``low_i^W =
fbar_i / (beta_i sum_j a_ij c_bar_ij^W e_bar_i^W + delta_i)`` with the sups
taken inside the window (eq. (33) restricted to the window); per directed
pair: max ``c_ij - c_hat_ij`` and max ``c_hat_ij``.  Points are the
Gauss-Lobatto nodes of every step (dense runs) or the grid samples (runs that
keep only the event log, e.g. ``--backend async``), so the same code serves
both.  Memory grows with the number of windows only (100 for 1 000 s).
"""

from __future__ import annotations

import io
import math
from dataclasses import dataclass

import numpy as np

#: Arrays of :class:`WindowSeries`, (windows x agents) or (windows x pairs); saved in windows.npz.
AGENT_FIELDS = ("xt_max", "xt_rms", "e_max", "rate", "min_interval", "low", "events")
PAIR_FIELDS = ("gap_max", "c_hat_max", "c_max")


@dataclass(frozen=True, eq=False)
class WindowSeries:
    """Per-window statistics of one run (times in seconds, rates per second).

    Attributes
    ----------
    width : float
        Window length W.
    start : ndarray, shape (K,)
        Window starts; window k is ``[start[k], start[k] + covered[k])``.
    covered : ndarray, shape (K,)
        Length of the window the run covered (the last one may be partial).
    source : str
        ``"nodes"`` (Gauss-Lobatto nodes of every step) or ``"grid"`` (grid samples).
    xt_max, xt_rms, e_max, rate, min_interval, low, events : ndarray, shape (K, n)
        Per agent; ``min_interval`` is NaN where no interval ends in the window.
    gap_max, c_hat_max, c_max : ndarray, shape (K, P)
        Per directed pair, NaN while the pair's link is inactive in the whole window.
    pairs : tuple
        The directed pairs (0-based) of the columns.
    """

    width: float
    start: np.ndarray
    covered: np.ndarray
    source: str
    xt_max: np.ndarray
    xt_rms: np.ndarray
    e_max: np.ndarray
    rate: np.ndarray
    min_interval: np.ndarray
    low: np.ndarray
    events: np.ndarray
    gap_max: np.ndarray
    c_hat_max: np.ndarray
    c_max: np.ndarray
    pairs: tuple

    @property
    def size(self) -> int:
        return int(self.start.size)

    @property
    def mid(self) -> np.ndarray:
        return self.start + self.covered / 2

    def to_dict(self) -> dict:
        """JSON form: one row per window, agents and pairs numbered from 1."""
        rows = []
        for k in range(self.size):
            row = {"t0": float(self.start[k]), "t1": float(self.start[k] + self.covered[k])}
            for name in AGENT_FIELDS:
                row[name] = [_num(v) for v in getattr(self, name)[k]]
            for name in PAIR_FIELDS:
                row[name] = [_num(v) for v in getattr(self, name)[k]]
            rows.append(row)
        return {"width_s": self.width, "source": self.source,
                "pairs": [f"{i + 1}-{j + 1}" for i, j in self.pairs], "rows": rows,
                "units": {"t0": "s", "t1": "s", "xt_max": "reference units", "xt_rms": "reference units",
                          "e_max": "reference units", "rate": "broadcasts per agent per s", "min_interval": "s",
                          "low": "s", "events": "count", "gap_max": "gain units", "c_hat_max": "gain units",
                          "c_max": "gain units"}}

    @classmethod
    def from_dict(cls, d) -> "WindowSeries":
        """Inverse of :meth:`to_dict`; ``ValueError`` when malformed (untrusted JSON)."""
        try:
            rows = d["rows"]
            pairs = tuple(tuple(int(a) - 1 for a in p.split("-")) for p in d["pairs"])
            arr = lambda name: np.array([[np.nan if v is None else float(v) for v in r[name]] for r in rows],  # noqa: E731
                                        dtype=float).reshape(len(rows), -1)
            start = np.array([float(r["t0"]) for r in rows])
            return cls(float(d["width_s"]), start, np.array([float(r["t1"]) for r in rows]) - start,
                       str(d["source"]), *(arr(n) for n in AGENT_FIELDS), *(arr(n) for n in PAIR_FIELDS), pairs)
        except (KeyError, TypeError, ValueError, AttributeError) as err:
            raise ValueError(f"windows: malformed ({type(err).__name__}: {err})") from None

    def to_npz_bytes(self) -> bytes:
        buf = io.BytesIO()
        np.savez(buf, width=self.width, start=self.start, covered=self.covered,
                 pairs=np.array(self.pairs, dtype=np.int64).reshape(-1, 2),
                 **{n: getattr(self, n) for n in AGENT_FIELDS + PAIR_FIELDS})
        return buf.getvalue()


def _num(v) -> float | None:
    v = float(v)
    return v if math.isfinite(v) else None


class WindowAccumulator:
    """Builds a :class:`WindowSeries` from points and events fed in time order."""

    def __init__(self, cl, width: float, t_start: float) -> None:
        if not (math.isfinite(width) and width > 0):
            raise ValueError(f"window width must be a finite number of seconds > 0, got {width!r}")
        lay, par = cl.layout, cl.scenario.parameters
        self.cl, self.width, self.t0 = cl, float(width), float(t_start)
        self.n, self.P = lay.n_agents, 2 * lay.n_edges
        self.fbar, self.delta, self.beta = (np.asarray(par.fbar), np.asarray(par.delta), np.asarray(par.beta))
        self.owner = np.array([i for i, _ in lay.pairs], dtype=int)
        self.rows: dict = {}
        self.last_event = np.full(self.n, float(t_start))
        self.t_end = self.t0
        self.source = "nodes"

    def _row(self, k: int) -> dict:
        if k not in self.rows:
            n, P = self.n, self.P
            self.rows[k] = {"xt_max": np.zeros(n), "xt_int": np.zeros(n), "w": 0.0, "e_max": np.zeros(n),
                            "min_interval": np.full(n, np.nan), "events": np.zeros(n), "c_sup": np.full(P, np.nan),
                            "gap_max": np.full(P, np.nan), "c_hat_max": np.full(P, np.nan)}
        return self.rows[k]

    def add_points(self, t, weight, xt, e, c, c_hat, act) -> None:
        """Points at times ``t`` (non-decreasing) with quadrature weights; ``act`` (P,) the links' a_ij there."""
        if t.size == 0:
            return
        k = np.floor((t - self.t0) / self.width).astype(np.int64)
        # a point exactly on a window boundary that ends a step belongs to the window it ends
        cuts = np.r_[0, np.flatnonzero(np.diff(k)) + 1, t.size]
        a = np.asarray(act) > 0
        for lo, hi in zip(cuts[:-1], cuts[1:]):
            r = self._row(int(k[lo]))
            r["xt_max"] = np.maximum(r["xt_max"], column_max(np.abs(xt[lo:hi])))
            # elementwise, not a BLAS gemv: OpenBLAS threads spin on the second core for this size; the
            # weights repeated per column, not broadcast (a broadcast runs an n-element loop per point)
            wq = np.repeat(weight[lo:hi], xt.shape[1]).reshape(hi - lo, xt.shape[1])
            r["xt_int"] += (wq * xt[lo:hi] ** 2).sum(0)
            r["w"] += float(weight[lo:hi].sum())
            r["e_max"] = np.maximum(r["e_max"], column_max(np.abs(e[lo:hi])))
            cc, ch = c[lo:hi], c_hat[lo:hi]
            for name, v in (("c_sup", column_max(cc)), ("gap_max", column_max(cc - ch)),
                            ("c_hat_max", column_max(ch))):
                # fmax ignores NaN: a pair whose link is inactive in the whole window stays NaN
                r[name] = np.fmax(r[name], np.where(a, v, np.nan))
        self.t_end = max(self.t_end, float(t.max()))

    def add_events(self, agents: np.ndarray, times: np.ndarray) -> None:
        """Broadcasts after t = 0 in time order; intervals are assigned to the window they end in."""
        agents, times = np.asarray(agents, dtype=np.int64), np.asarray(times, dtype=float)
        if agents.size == 0:
            return
        # each agent's events in time order (stable sort), its interval from its previous event
        order = np.argsort(agents, kind="stable")
        a, t = agents[order], times[order]
        first = np.r_[True, a[1:] != a[:-1]]
        prev = np.r_[0.0, t[:-1]]
        prev[first] = self.last_event[a[first]]
        tau = t - prev
        last = np.r_[a[1:] != a[:-1], True]
        self.last_event[a[last]] = t[last]
        k = np.floor((t - self.t0) / self.width).astype(np.int64)
        for kk in np.unique(k):
            m = k == kk
            r = self._row(int(kk))
            np.add.at(r["events"], a[m], 1)
            low = np.full(self.n, np.inf)
            np.minimum.at(low, a[m], tau[m])
            cur = r["min_interval"]                  # NaN until the window has an interval of the agent
            r["min_interval"] = np.where(np.isfinite(low) & ~(cur <= low), low, cur)

    def finish(self, t_end: float, pairs: tuple) -> WindowSeries:
        t_end = max(self.t_end, float(t_end))
        K = max(int(math.ceil((t_end - self.t0) / self.width - 1e-9)), 1)
        rows = [self._row(k) for k in range(K)]
        start = self.t0 + self.width * np.arange(K)
        covered = np.minimum(self.width, t_end - start)
        stack = lambda name: np.array([r[name] for r in rows])  # noqa: E731
        w = np.array([max(r["w"], 1e-300) for r in rows])
        c_sum = np.zeros((K, self.n))
        cs = np.nan_to_num(stack("c_sup"), nan=0.0)
        np.add.at(c_sum.T, self.owner, cs.T)
        low = self.fbar / (self.beta * c_sum * stack("e_max") + self.delta)
        low[np.array([r["w"] for r in rows]) == 0] = np.nan      # no points in the window: sups unknown
        if not self.cl.scenario.mechanism.is_paper:
            low[:] = np.nan      # (33) is the paper's law's bound: no low_i^W for another mechanism
        xt_max = stack("xt_max")
        xt_max[np.array([r["w"] for r in rows]) == 0] = np.nan
        return WindowSeries(self.width, start, covered, self.source, xt_max,
                            np.sqrt(stack("xt_int") / w[:, None]), stack("e_max"),
                            stack("events") / covered[:, None], stack("min_interval"), low, stack("events"),
                            stack("gap_max"), stack("c_hat_max"), stack("c_sup"), tuple(pairs))


def column_max(a) -> np.ndarray:
    """``a.max(0)`` of an ``(N, m)`` array, taken along the rows of its transpose: the same numbers (a
    maximum is exact in any order, NaN wins either way; only the sign of a zero among equal zeros could
    differ, and the callers' values are magnitudes and gains), without NumPy's m-element inner loop per row
    (3x faster for a network's few columns)."""
    return np.ascontiguousarray(np.transpose(a)).max(1)


def feed_context(acc: WindowAccumulator, ctx, act_per_phase: np.ndarray) -> None:
    """Add a verification context's sample points (nodes, with their Lobatto weights)."""
    lay = acc.cl.layout
    for ps in ctx.samples:
        if ps.size:
            acc.add_points(ps.t, ps.weight, ps.out["xtilde"], ps.out["e"], ps.x[:, lay.c], ps.x[:, lay.c_hat],
                           act_per_phase[ps.phase])


def feed_grid(acc: WindowAccumulator, sol, act_per_phase: np.ndarray, sample_dt: float) -> None:
    """Add a run's grid samples (event-log runs: no dense output), each weighted by the grid spacing."""
    cl, lay = acc.cl, acc.cl.layout
    acc.source = "grid"
    t, X = sol.samples_t, sol.samples_x
    if t.size == 0:
        return
    phase = np.array([cl.layout.phase_at(float(v)) for v in t])
    for k in np.unique(phase):
        m = phase == k
        out = cl.evaluate_outputs(int(k), t[m], X[m])
        acc.add_points(t[m], np.full(int(m.sum()), sample_dt), out["xtilde"], out["e"], X[m][:, lay.c],
                       X[m][:, lay.c_hat], act_per_phase[k])
