"""The inset of Figs. 4-5: the initial transient at full scale, in a corner kept free of traces.

The main axes zoom past the transient (:func:`.figures.transient_end`); the inset shows it.  The inset
and its labels sit on a white patch, and the y axis is widened so that no trace runs under it: an
inset title above the axes was clipped, and tick labels over the traces were unreadable.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from matplotlib.patches import Rectangle

__all__ = ["transient_end", "transient_inset"]


def transient_end(t: np.ndarray) -> float:
    """End of the initial transient the figures zoom past: 2.5 % of the horizon (0.5 s of 20 s)."""
    return float(t[0] + 0.025 * (t[-1] - t[0]))


#: Places of the transient inset, in axes coordinates ``[x0, y0, width, height]``: the upper corners
#: (headroom is added above the traces) and the lower ones (room below them).
_INSET_SPOTS = ((0.59, 0.62, 0.37, 0.28), (0.12, 0.62, 0.37, 0.28), (0.59, 0.08, 0.37, 0.28),
                (0.12, 0.08, 0.37, 0.28))
#: Room for the inset's tick labels and title (axes coordinates): left, bottom, right, top.
_INSET_PAD = (0.09, 0.08, 0.03, 0.075)


def _make_room(ax, t: np.ndarray, Y: np.ndarray) -> tuple:
    """Pick the inset place that needs the least extra axis range, and extend the y axis to clear it.

    No trace may pass under the inset or its labels: over the inset's time span the data must stay
    below (upper spots) or above (lower spots) the inset's patch, which the y limits are widened for.
    """
    x0, x1 = ax.get_xlim()
    y0, y1 = ax.get_ylim()
    u = (np.repeat(t[:, None], Y.shape[1], axis=1) - x0) / (x1 - x0)
    left, bottom, right, top = _INSET_PAD
    best = None
    for spot in _INSET_SPOTS:
        a, b, w, h = spot
        inside = (u >= a - left) & (u <= a + w + right)
        vals = Y[inside & np.isfinite(Y) & (Y >= y0) & (Y <= y1)]
        if vals.size == 0:
            lim = (y0, y1)
        elif b > 0.5:   # the traces must stay below the patch's lower edge b - bottom
            frac = b - bottom - 0.02
            lim = (y0, max(y1, y0 + (float(vals.max()) - y0) / frac))
        else:           # above its upper edge b + h + top
            frac = 1.0 - (b + h + top) - 0.02
            lim = (min(y0, y1 - (y1 - float(vals.min())) / frac), y1)
        growth = (lim[1] - lim[0]) / (y1 - y0)
        if best is None or growth < best[0] - 1e-9:
            best = (growth, spot, lim)
    ax.set_ylim(*best[2])
    return best[1]


def transient_inset(ax, t: np.ndarray, Y: np.ndarray, colors: Sequence, late: np.ndarray | None = None) -> None:
    """The first ``transient_end`` seconds at full scale, in a corner of the axes kept free for it.

    The inset sits on a white patch that also covers its tick labels and title, and the y axis is
    widened so that no trace passes under it; its title is inside the main axes (above them it was
    clipped).
    """
    spot = _make_room(ax, t, Y if late is None else late)
    a, b, w, h = spot
    left, bottom, right, top = _INSET_PAD
    ax.add_patch(Rectangle((a - left, b - bottom), w + left + right, h + bottom + top, transform=ax.transAxes,
                           facecolor="white", edgecolor="0.7", linewidth=0.4, zorder=6))
    ins = ax.inset_axes(list(spot), zorder=7)
    end = transient_end(t)
    early = np.flatnonzero(t <= end)
    for i in range(Y.shape[1]):
        ins.plot(t[early], Y[early, i], color=colors[i], linewidth=0.6)
    ins.set_xlim(float(t[0]), end)
    ins.tick_params(labelsize=6, length=2, pad=1)
    ins.set_title(f"first {end - t[0]:.3g} s (full scale)", fontsize=6.5, pad=1.5)
    ins.grid(True, linewidth=0.3)
