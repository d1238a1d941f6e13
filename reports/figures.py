"""Data -> matplotlib figures: the equivalents of the paper's Figs. 2-7.

Every function takes plain arrays (the columns of ``trajectory.npz``) and
returns a :class:`Plot`: the figure *and* the data drawn on it, so tests can
check what is plotted rather than that a file exists.  Figures are built on
``matplotlib.figure.Figure`` directly (no pyplot state, Agg/PDF backends
only) and saved by :func:`save_pdf` as vector PDF without time stamps, so the
same run gives the same bytes.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import matplotlib
import networkx as nx
import numpy as np
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from .inset import transient_end, transient_inset

__all__ = [
    "Series", "Plot", "STYLE", "thin_indices", "component_averages", "agent_ranges", "default_agents",
    "references_figure", "estimates_figure", "errors_figure", "gains_figure", "triggering_figure",
    "topology_figure", "save_pdf",
]

# One place for the look: sized for a 16 cm text width, fonts readable in print.
STYLE = {
    "font.size": 9, "axes.labelsize": 9, "axes.titlesize": 9, "legend.fontsize": 7.5,
    "xtick.labelsize": 8, "ytick.labelsize": 8, "lines.linewidth": 1.0,
    "axes.grid": True, "grid.linewidth": 0.4, "grid.alpha": 0.5,
    "pdf.fonttype": 42, "svg.hashsalt": "etdac", "path.simplify": False,
}
WIDTH = 6.3  # inches, the report's text width
_BINS = 1000  # thinning: min/max per column over this many time bins keeps every visible extreme


@dataclass(frozen=True, eq=False)
class Series:
    """One line of a figure.

    Parameters
    ----------
    label : str
        Legend text (mathtext).
    x, y : numpy.ndarray
        The plotted samples.
    panel : int
        Index of the axes it is drawn on.
    key : tuple
        What it is, e.g. ``("r", 3)`` for agent 3 or ``("c", 1, 2)``.
    """

    label: str
    x: np.ndarray
    y: np.ndarray
    panel: int = 0
    key: tuple = ()


@dataclass(frozen=True, eq=False)
class Plot:
    """A figure and the data on it.

    Parameters
    ----------
    figure : matplotlib.figure.Figure
    series : tuple of Series
    events : tuple of (int, numpy.ndarray)
        Marked event instants per agent (the f_i figure).
    note : str
        Plain-text remark for the caption.
    facts : tuple of (str, float)
        Numbers measured while plotting, for the caption (e.g. the largest
        :math:`|c_{ij} - c_{ji}|`).
    """

    figure: Figure
    series: tuple[Series, ...]
    events: tuple[tuple[int, np.ndarray], ...] = ()
    note: str = ""
    facts: tuple[tuple[str, float], ...] = ()

    def find(self, key: tuple) -> Series:
        """The series with ``key``; KeyError if there is none."""
        for s in self.series:
            if s.key == key:
                return s
        raise KeyError(key)


# --------------------------------------------------------------------------
# Helpers on data
# --------------------------------------------------------------------------
def thin_indices(t: np.ndarray, Y: np.ndarray, bins: int = _BINS) -> np.ndarray:
    """Indices of the samples worth drawing: per time bin, the first, last, min and max of each column.

    Parameters
    ----------
    t : numpy.ndarray
        Non-decreasing sample times, shape (N,).
    Y : numpy.ndarray
        Values, shape (N, m).
    bins : int
        Number of time bins.

    Returns
    -------
    numpy.ndarray
        Sorted indices into ``t``; all of them when ``N <= 4 * bins``.

    Notes
    -----
    A 20 s run has ~10^5 samples per line; drawn as vector paths they make a
    slow PDF that looks the same as this envelope (both sides of a jump stay).
    """
    n = t.size
    if n <= 4 * bins:
        return np.arange(n)
    span = float(t[-1] - t[0]) or 1.0
    b = np.minimum(((t - t[0]) / span * bins).astype(np.int64), bins - 1)
    starts = np.flatnonzero(np.r_[True, b[1:] != b[:-1]])
    keep = [starts, np.r_[starts[1:] - 1, n - 1]]
    for col in np.atleast_2d(Y.T):
        order = np.lexsort((col, b))  # within each bin ascending by value
        first = np.flatnonzero(np.r_[True, b[order][1:] != b[order][:-1]])
        last = np.r_[first[1:] - 1, n - 1]
        keep += [order[first], order[last]]
    return np.unique(np.concatenate(keep))


def agent_ranges(agents: Sequence[int]) -> str:
    """``[1, 2, 3, 4, 7]`` -> ``"1-4, 7"`` (agents numbered from 1)."""
    out, run = [], []
    for a in sorted(agents):
        if run and a == run[-1] + 1:
            run.append(a)
            continue
        if run:
            out.append(f"{run[0]}-{run[-1]}" if len(run) > 2 else ", ".join(map(str, run)))
        run = [a]
    if run:
        out.append(f"{run[0]}-{run[-1]}" if len(run) > 2 else ", ".join(map(str, run)))
    return ", ".join(out)


def component_averages(rbar: np.ndarray) -> list[tuple[tuple[int, ...], int]]:
    """Distinct average signals: agents (from 1) sharing a column of ``rbar``, and that column.

    Notes
    -----
    ``rbar[:, i]`` is the average of the references over agent i's current
    component; agents that are in one component in every phase share a
    column exactly (the paper's r̄_1 and r̄_2 of Section IV).
    """
    groups: list[tuple[list[int], int]] = []
    for i in range(rbar.shape[1]):
        for members, col in groups:
            if np.array_equal(rbar[:, col], rbar[:, i]):
                members.append(i + 1)
                break
        else:
            groups.append(([i + 1], i))
    return [(tuple(m), col) for m, col in groups]


def default_agents(n_agents: int) -> tuple[int, ...]:
    """Agents of the f_i figure: 2, 4, 5, 7 as in the paper's Fig. 7, or all of a smaller network."""
    return (2, 4, 5, 7) if n_agents >= 7 else tuple(range(1, n_agents + 1))


def _color(k: int, n: int) -> tuple:
    cmap = matplotlib.colormaps["tab10" if n <= 10 else "tab20"]
    return cmap(k % cmap.N)


def _new_figure(height: float, rows: int = 1) -> tuple[Figure, list]:
    with matplotlib.rc_context(STYLE):
        fig = Figure(figsize=(WIDTH, height), layout="constrained")
        axes = fig.subplots(rows, 1, sharex=True, squeeze=False)[:, 0]
    return fig, list(axes)


#: More legend entries than this do not fit next to the axes: the per-agent (per-edge) entries are
#: then replaced by one entry saying what the colours are.
MAX_LEGEND = 16


def _legend(ax, handles=None, ncol: int = 1, what: str = "agents") -> None:
    with matplotlib.rc_context(STYLE):
        if handles is None:
            handles = ax.get_legend_handles_labels()[0]
        many = [h for h in handles if not str(h.get_label()).startswith(r"$\bar") and h.get_color() != "black"]
        if len(handles) > MAX_LEGEND:
            keep = [h for h in handles if h not in many][:MAX_LEGEND - 1]
            handles = [Line2D([], [], color="0.5", label=f"{len(many)} {what} (one colour each)")] + keep
            ncol = 1
        ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0,
                  frameon=False, ncol=ncol, handlelength=1.8)


def _agent_lines(ax, t: np.ndarray, Y: np.ndarray, symbol: str, idx: np.ndarray) -> list[Series]:
    out = []
    n = Y.shape[1]
    width = 0.8 if n <= 10 else 0.5
    for i in range(n):
        label = f"${symbol}_{{{i + 1}}}$"
        ax.plot(t[idx], Y[idx, i], color=_color(i, n), label=label, linewidth=width, zorder=2)
        out.append(Series(label, t[idx], Y[idx, i], 0, (symbol, i + 1)))
    return out


def _average_lines(ax, t: np.ndarray, rbar: np.ndarray, idx: np.ndarray) -> list[Series]:
    out = []
    styles = ("--", ":", "-.", (0, (5, 1, 1, 1)))
    for k, (members, col) in enumerate(component_averages(rbar)):
        label = rf"$\bar r_{{{k + 1}}}$ (agents {agent_ranges(members)})"
        # on top of the agents' lines, with a white halo, so that x_i converging onto it does not hide it
        ax.plot(t[idx], rbar[idx, col], color="white", linewidth=3.0, zorder=4)
        ax.plot(t[idx], rbar[idx, col], color="black", linestyle=styles[k % len(styles)], linewidth=1.4,
                label=label, zorder=5)
        out.append(Series(label, t[idx], rbar[idx, col], 0, ("rbar", k + 1) + members))
    return out


def _time_axis(ax, t: np.ndarray) -> None:
    ax.set_xlabel("time $t$ [s]")
    ax.set_xlim(float(t[0]), float(t[-1]))


# --------------------------------------------------------------------------
# Figures 3-7
# --------------------------------------------------------------------------
def references_figure(t: np.ndarray, r: np.ndarray, rbar: np.ndarray) -> Plot:
    """Fig. 3: the references :math:`r_i(t)` and the component averages :math:`\\bar r(t)`.

    Parameters
    ----------
    t : numpy.ndarray
        Sample times, shape (N,).
    r, rbar : numpy.ndarray
        ``trajectory["r"]``, ``trajectory["rbar"]``, shape (N, n).
    """
    fig, (ax,) = _new_figure(3.0)
    idx = thin_indices(t, np.hstack([r, rbar]))
    series = _agent_lines(ax, t, r, "r", idx) + _average_lines(ax, t, rbar, idx)
    _time_axis(ax, t)
    ax.set_ylabel(r"$r_i(t)$, $\bar r(t)$ [-]")
    _legend(ax)
    return Plot(fig, tuple(series))


def _zoom_past_transient(ax, t: np.ndarray, Y: np.ndarray, idx: np.ndarray, pad: float = 0.15) -> bool:
    """Limit the y axis to the range after the transient; True when that cut something off."""
    late = t >= transient_end(t)
    if late.sum() < 2:
        return False
    lo, hi = float(np.min(Y[late])), float(np.max(Y[late]))
    span = max(hi - lo, 1e-12)
    lo, hi = lo - pad * span, hi + pad * span
    if float(np.min(Y)) >= lo and float(np.max(Y)) <= hi:
        return False
    ax.set_ylim(lo, hi)
    return True


def estimates_figure(t: np.ndarray, x: np.ndarray, rbar: np.ndarray) -> Plot:
    """Fig. 4: the estimates :math:`x_i(t)` (eq. (1)) against the component averages.

    The y axis shows the range after the initial transient (where x_i track
    r-bar); the transient itself is in an inset at full scale.
    """
    fig, (ax,) = _new_figure(3.0)
    idx = thin_indices(t, np.hstack([x, rbar]))
    series = _agent_lines(ax, t, x, "x", idx) + _average_lines(ax, t, rbar, idx)
    _time_axis(ax, t)
    ax.set_ylabel(r"$x_i(t)$, $\bar r(t)$ [-]")
    zoomed = _zoom_past_transient(ax, t, np.hstack([x, rbar]), idx)
    if zoomed:
        transient_inset(ax, t[idx], x[idx], [_color(i, x.shape[1]) for i in range(x.shape[1])],
                         late=np.hstack([x, rbar])[idx])
    _legend(ax)
    return Plot(fig, tuple(series), facts=(("zoomed", float(zoomed)),))


def errors_figure(t: np.ndarray, xtilde: np.ndarray) -> Plot:
    """Fig. 5: the estimation errors :math:`\\tilde x_i(t) = x_i(t) - \\bar r(t)` (eq. (10)).

    Top: linear, zoomed past the initial transient (which an inset shows);
    bottom: :math:`|\\tilde x_i|` on a log scale, where the convergence claim
    of Theorem 1 (and a residual of 0.1-0.2 next to a transient of 7) reads.
    """
    fig, (ax, axl) = _new_figure(4.2, rows=2)
    idx = thin_indices(t, xtilde)
    series = _agent_lines(ax, t, xtilde, r"\tilde{x}", idx)
    ax.set_ylabel(r"$\tilde x_i(t)$ [-]")
    n = xtilde.shape[1]
    zoomed = _zoom_past_transient(ax, t, xtilde, idx)
    if zoomed:
        transient_inset(ax, t[idx], xtilde[idx], [_color(i, n) for i in range(n)])
    mag = np.abs(xtilde)
    floor = max(float(np.max(mag)) * 1e-12, 1e-300)
    for i in range(n):
        axl.plot(t[idx], np.maximum(mag[idx, i], floor), color=_color(i, n), linewidth=0.6)
    axl.set_yscale("log")
    axl.set_ylabel(r"$|\tilde x_i(t)|$ [-]")
    _time_axis(axl, t)
    _legend(ax)
    return Plot(fig, tuple(series), facts=(("zoomed", float(zoomed)),))


def gains_figure(t: np.ndarray, c: np.ndarray, c_hat: np.ndarray, pairs: np.ndarray) -> Plot:
    """Fig. 6: adaptive gains :math:`c_{ij}` (solid, eq. (8)) and compensations :math:`\\hat c_{ij}` (dashed, eq. (9)).

    Parameters
    ----------
    t : numpy.ndarray
        Sample times, shape (N,).
    c, c_hat : numpy.ndarray
        Shape (N, P), one column per directed pair.
    pairs : numpy.ndarray
        Shape (P, 2), the directed pairs (agents from 1).

    Notes
    -----
    One line per undirected edge (the pair with i < j): the other direction
    is the same curve when the simulation keeps :math:`c_{ij} = c_{ji}`; the
    note states the largest difference so the reader need not trust that.
    """
    pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    fig, (ax,) = _new_figure(2.8)
    fwd = [k for k, (i, j) in enumerate(pairs) if i < j]
    index = {(int(i), int(j)): k for k, (i, j) in enumerate(pairs)}
    idx = thin_indices(t, np.hstack([c[:, fwd], c_hat[:, fwd]]))
    series, handles = [], []
    for m, k in enumerate(fwd):
        i, j = (int(v) for v in pairs[k])
        color = _color(m, len(fwd))
        line, = ax.plot(t[idx], c[idx, k], color=color, label=f"{i}-{j}")
        ax.plot(t[idx], c_hat[idx, k], color=color, linestyle="--")
        handles.append(line)
        series += [Series(f"$c_{{{i}{j}}}$", t[idx], c[idx, k], 0, ("c", i, j)),
                   Series(f"$\\hat c_{{{i}{j}}}$", t[idx], c_hat[idx, k], 0, ("c_hat", i, j))]
    handles += [Line2D([], [], color="black", label="$c_{ij}$"),
                Line2D([], [], color="black", linestyle="--", label=r"$\hat c_{ij}$")]
    ax.set_xlabel("time $t$ [s] (log scale: the gains settle within the first second)")
    t_pos = t[t > t[0]]
    if t_pos.size:
        ax.set_xscale("log")
        ax.set_xlim(max(float(t_pos[0]), float(t[-1]) * 1e-5), float(t[-1]))
    ax.set_ylabel(r"$c_{ij}(t)$, $\hat c_{ij}(t)$ [-]")
    _legend(ax, handles, ncol=2 if len(handles) > 8 else 1, what="edges")
    rev = [(k, index[(j, i)]) for k, (i, j) in enumerate(pairs) if i < j and (j, i) in index]
    asym = max((float(np.max(np.abs(c[:, a] - c[:, b]), initial=0.0)) for a, b in rev), default=0.0)
    asym_hat = max((float(np.max(np.abs(c_hat[:, a] - c_hat[:, b]), initial=0.0)) for a, b in rev), default=0.0)
    note = (f"One line per edge i-j with i < j; over the run max |c_ij - c_ji| = {asym:.3g} "
            f"and max |c_hat_ij - c_hat_ji| = {asym_hat:.3g}.")
    return Plot(fig, tuple(series), note=note, facts=(("c_asymmetry", asym), ("c_hat_asymmetry", asym_hat)))


def triggering_figure(t: np.ndarray, f: np.ndarray, event_agent: np.ndarray, event_time: np.ndarray,
                      window: tuple[float, float], agents: Sequence[int] | None = None,
                      fbar: Sequence[float] | None = None, state: tuple[str, str] = ("f", "-")) -> Plot:
    """Fig. 7: the dynamic triggering functions :math:`f_i(t)` (eq. (5)) over a time window, events marked.

    Parameters
    ----------
    t : numpy.ndarray
        Sample times, shape (N,); both sides of every jump are samples.
    f : numpy.ndarray
        Shape (N, n).
    event_agent, event_time : numpy.ndarray
        Every broadcast (agents from 1), the initial ones at t = 0 included.
    window : tuple of float
        ``(start, end)`` in seconds, already inside the run's horizon.
    agents : sequence of int, optional
        Agents to show (from 1); default :func:`default_agents`.
    fbar : sequence of float, optional
        :math:`\\bar f_i` per agent, drawn as a reference line.
    state : (str, str)
        The plotted state's TeX symbol and unit: the paper's ``f`` (``"-"``), or a mechanism's state in
        the slot of ``f_i`` (``("\\tau", "s")`` for periodic).

    Returns
    -------
    Plot
        ``events`` holds, per shown agent, exactly the event instants in
        ``[start, end]``; each is drawn as a marker on the time axis
        (eq. (7): the event fires where :math:`f_i` reaches zero).
    """
    lo, hi = float(window[0]), float(window[1])
    agents = tuple(agents) if agents is not None else default_agents(f.shape[1])
    fig, axes = _new_figure(0.4 + 1.25 * len(agents), rows=len(agents))
    sel = np.flatnonzero((t >= lo) & (t <= hi))
    series, events = [], []
    for ax, a in zip(axes, agents):
        color = _color(a - 1, f.shape[1])
        sym, unit = state
        ax.plot(t[sel], f[sel, a - 1], color=color, label=f"${sym}_{{{a}}}$")
        series.append(Series(f"${sym}_{{{a}}}$", t[sel], f[sel, a - 1], len(series), ("f", a)))
        te = np.sort(event_time[(event_agent == a) & (event_time >= lo) & (event_time <= hi)])
        events.append((a, te))
        # thin ticks in a strip under f = 0: they stay apart at ~100 events/s, where markers merge
        top = float(fbar[a - 1]) if fbar is not None else float(np.max(np.abs(f[sel, a - 1]), initial=0.0)) or 1.0
        ax.vlines(te, -0.2 * top, -0.04 * top, color="black", linewidth=0.4, zorder=3)
        if fbar is not None:  # on top of the trace, which touches it at every reset
            ax.axhline(fbar[a - 1], color="black", linewidth=0.9, linestyle=(0, (1, 1.5)), zorder=4)
        ax.set_ylabel(f"${sym}_{{{a}}}(t)$ [{unit.replace('^2', '$^2$')}]")
        # above the panel, right-aligned: inside it the label covered the traces
        ax.set_title(f"agent {a}: {te.size} events in the window", loc="right", fontsize=7.5, pad=1.5)
        ax.set_ylim(-0.22 * top, 1.08 * top)
        ax.axhline(0.0, color="0.3", linewidth=0.5)
    axes[-1].set_xlabel("time $t$ [s]")
    axes[-1].set_xlim(lo, hi)
    return Plot(fig, tuple(series), tuple(events))


# --------------------------------------------------------------------------
# Topology (Fig. 2, which the paper's source lacks)
# --------------------------------------------------------------------------
def _layout(n_agents: int, phases: Sequence[tuple[float, float, Sequence[tuple[int, int]]]]) -> dict:
    """Node positions shared by every phase: each component of the most split phase on its own circle.

    Notes
    -----
    Each circle is turned and mirrored (greedily, one component after the
    other) to the orientation with the fewest edge crossings of the union
    graph, so that e.g. the paper's two rings and their cross links read
    without tangles.  Deterministic: no random layout is involved.
    """
    split = max(range(len(phases)), key=lambda k: (len(_components(n_agents, phases[k][2])), k))
    comps = [sorted(c) for c in _components(n_agents, phases[split][2])]
    union = sorted({tuple(sorted(e)) for ph in phases for e in ph[2]})
    choice = [(0, 1)] * len(comps)

    def place() -> dict:
        pos = {}
        for m, (comp, (rot, mirror)) in enumerate(zip(comps, choice)):
            k = len(comp)
            for q, v in enumerate(comp):
                angle = 2 * np.pi * (mirror * q + rot) / k + (np.pi / 2 if k > 1 else 0.0)
                r = 1.0 if k > 1 else 0.0
                pos[v] = (2.8 * m + r * float(np.cos(angle)), r * float(np.sin(angle)))
        return pos

    for m, comp in enumerate(comps):
        options = [(rot, mirror) for mirror in (1, -1) for rot in range(len(comp))]
        best = []
        for opt in options:
            choice[m] = opt
            best.append((_crossings(place(), union), options.index(opt)))
        choice[m] = options[min(best)[1]]
    circles = place()
    if len(comps) > 1 or not union:
        return circles
    # one component (e.g. a single connected phase): a stress layout often crosses less than a circle
    g = nx.Graph(union)
    stress = {v: (float(x), float(y)) for v, (x, y) in sorted(nx.kamada_kawai_layout(g).items())}
    return stress if _crossings(stress, union) < _crossings(circles, union) else circles


def _crossings(pos: dict, edges: Sequence[tuple[int, int]]) -> int:
    """Number of pairs of edges (without a shared end) whose segments cross."""
    def side(a, b, c) -> float:
        return (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])

    count = 0
    for k, (a, b) in enumerate(edges):
        for c, d in edges[k + 1:]:
            if len({a, b, c, d}) < 4:
                continue
            p, q, r, s = pos[a], pos[b], pos[c], pos[d]
            if side(p, q, r) * side(p, q, s) < -1e-12 and side(r, s, p) * side(r, s, q) < -1e-12:
                count += 1
    return count


def _components(n_agents: int, edges: Sequence[tuple[int, int]]) -> list[set]:
    g = nx.Graph()
    g.add_nodes_from(range(1, n_agents + 1))
    g.add_edges_from(edges)
    return sorted((set(c) for c in nx.connected_components(g)), key=min)


def topology_figure(n_agents: int, phases: Sequence[tuple[float, float, Sequence[tuple[int, int]]]]) -> Plot:
    """The communication graph of each topology phase, side by side, on shared node positions.

    Parameters
    ----------
    n_agents : int
    phases : sequence of (start, end, edges)
        Edges as pairs of agents numbered from 1.

    Returns
    -------
    Plot
        One series per drawn edge: key ``("edge", phase, i, j, active)``,
        with ``x``/``y`` the end points; links of other phases that are
        absent in this one are drawn dotted (e.g. the failed links 2-7, 4-5).
    """
    if n_agents > MAX_DRAWN_AGENTS:
        return adjacency_figure(n_agents, phases)
    pos = _layout(n_agents, phases)
    all_edges = sorted({tuple(sorted(e)) for ph in phases for e in ph[2]})
    with matplotlib.rc_context(STYLE):
        fig = Figure(figsize=(WIDTH if len(phases) > 1 else WIDTH * 0.55, 2.4), layout="constrained")
        axes = fig.subplots(1, len(phases), squeeze=False)[0]
    series = []
    for k, (ax, (start, end, edges)) in enumerate(zip(axes, phases)):
        active = {tuple(sorted(e)) for e in edges}
        g = nx.Graph()
        g.add_nodes_from(pos)
        g.add_edges_from(all_edges)
        on = [e for e in all_edges if e in active]
        off = [e for e in all_edges if e not in active]
        with matplotlib.rc_context(STYLE):
            nx.draw_networkx_edges(g, pos, edgelist=on, ax=ax, width=1.3, edge_color="black")
            nx.draw_networkx_edges(g, pos, edgelist=off, ax=ax, width=1.0, edge_color="0.6", style=":")
            nx.draw_networkx_nodes(g, pos, ax=ax, node_size=260, node_color="white", edgecolors="black",
                                   linewidths=1.0)
            nx.draw_networkx_labels(g, pos, ax=ax, font_size=8)
        for i, j in all_edges:
            xy = np.array([pos[i], pos[j]])
            series.append(Series(f"{i}-{j}", xy[:, 0], xy[:, 1], k, ("edge", k + 1, i, j, (i, j) in active)))
        ax.set_title(f"phase {k + 1}: ${start:g} \\leq t < {end:g}$ s")
        ax.set_axis_off()
        ax.margins(0.12)
    return Plot(fig, tuple(series))


#: Above this many agents node-link drawings overlap: the topology is drawn as its adjacency pattern.
MAX_DRAWN_AGENTS = 30


def adjacency_figure(n_agents: int, phases: Sequence[tuple[float, float, Sequence[tuple[int, int]]]]) -> Plot:
    """The adjacency pattern (a dot at (i, j) per link) of each phase: readable for any number of agents.

    The cost is one marker per edge, not ``n^2`` pixels, so 10 000 agents draw as fast as 100.
    """
    with matplotlib.rc_context(STYLE):
        fig = Figure(figsize=(WIDTH if len(phases) > 1 else WIDTH * 0.55, 2.9), layout="constrained")
        axes = fig.subplots(1, len(phases), squeeze=False)[0]
    series = []
    size = max(0.05, min(4.0, 2000.0 / n_agents))
    for k, (ax, (start, end, edges)) in enumerate(zip(axes, phases)):
        e = np.asarray(sorted({tuple(sorted(p)) for p in edges}), dtype=float).reshape(-1, 2)
        i, j = np.concatenate([e[:, 0], e[:, 1]]), np.concatenate([e[:, 1], e[:, 0]])
        ax.scatter(j, i, s=size, marker="s", color="black", linewidths=0, rasterized=e.shape[0] > 20000)
        ax.set_xlim(0.5, n_agents + 0.5)
        ax.set_ylim(n_agents + 0.5, 0.5)
        ax.set_aspect("equal")
        ax.set_xlabel("agent $j$")
        ax.set_ylabel("agent $i$")
        ax.grid(False)
        ax.set_title(f"phase {k + 1}: ${start:g} \\leq t < {end:g}$ s, {e.shape[0]} links")
        series.append(Series(f"phase {k + 1}", j, i, k, ("adjacency", k + 1)))
    return Plot(fig, tuple(series))


def save_pdf(fig: Figure, path: str | os.PathLike) -> Path:
    """Write ``fig`` as a vector PDF with no time stamps (same figure -> same bytes).

    Parameters
    ----------
    fig : matplotlib.figure.Figure
    path : str or os.PathLike

    Returns
    -------
    Path
    """
    path = Path(path)
    with matplotlib.rc_context(STYLE):
        fig.savefig(path, format="pdf", metadata={"CreationDate": None, "ModDate": None,
                                                  "Creator": "etdac", "Producer": "matplotlib"})
    return path
