"""The figures' common style: colours per follower, decimation for display, log axes, the fixed layout frame.

Used by :mod:`mavform.report` (the figures themselves); imports matplotlib (headless, Agg).
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402,F401
import numpy as np  # noqa: E402
from matplotlib.collections import LineCollection  # noqa: E402
from matplotlib.colors import BoundaryNorm, ListedColormap  # noqa: E402,F401
from matplotlib.lines import Line2D  # noqa: E402
from matplotlib.ticker import AutoLocator, FuncFormatter, LogLocator, NullFormatter  # noqa: E402

LABELS = {"proposed": "proposed (26)", "baseline_hinf": "traditional H∞ (50)",
          "baseline_hinf_matched": "H∞ (50), matched gains"}
CONTROLLER_COLORS = {"proposed": "tab:blue", "baseline_hinf": "tab:orange", "baseline_hinf_matched": "tab:green"}
AXES = "xyz"
#: up to this many followers each gets a legend entry and a tab10 colour; above, a colour map and a colour bar
MAX_LEGEND_FOLLOWERS = 10
#: followers drawn one row each in Figure 8; above, the rows are the faulty ones plus a map of the whole fleet
MAX_FAULT_ROWS = 6
#: points per drawn line at most (a panel is < 1000 px wide)
DISPLAY_POINTS = 1000
DPI = 110
#: major ticks per linear axis at most (matplotlib's automatic choice goes up to 9 on a wide axis; every tick is
#: five artists made at draw time, and ticks were the largest single cost of these figures)
MAX_TICKS = 5
#: zlib level of the PNGs: 1 instead of Pillow's 6 encodes several times faster for files ≈ 10 % larger
PNG_COMPRESS_LEVEL = 1


def follower_colors(n: int) -> np.ndarray:
    """(n, 4) RGBA colours of followers 1..n: tab10 up to :data:`MAX_LEGEND_FOLLOWERS`, else viridis (no yellow end)."""
    if n <= MAX_LEGEND_FOLLOWERS:
        return plt.get_cmap("tab10")(np.arange(n))
    return plt.get_cmap("viridis")(np.linspace(0.0, 0.9, n))


def _stride(k: int, target: int = DISPLAY_POINTS) -> slice:
    """Every m-th sample so that a smooth path keeps at most ``target`` points (the last one is appended by callers
    that need it exactly)."""
    return slice(None, None, max(1, -(-k // target)))


def _path_vertices(points: np.ndarray, target: int = DISPLAY_POINTS) -> np.ndarray:
    """(N, M, d) vertices of N smooth paths from ``points`` (K, N, d), strided to ≤ ``target`` points, end kept."""
    k = points.shape[0]
    idx = np.r_[np.arange(k)[_stride(k, target)], k - 1] if k > target else np.arange(k)
    return np.ascontiguousarray(points[idx].transpose(1, 0, 2))


def _series_vertices(t: np.ndarray, y: np.ndarray, target: int = DISPLAY_POINTS) -> np.ndarray:
    """(N, M, 2) vertices of the N columns of ``y`` (K, N) against ``t`` (K,), M ≤ ``target`` + 1: per bucket of
    samples its minimum and its maximum in time order (a spike between two kept samples is not lost)."""
    k, n = y.shape
    bucket = -(-2 * k // target)
    if bucket <= 2:
        return np.stack(np.broadcast_arrays(t[:, None], y), axis=-1).transpose(1, 0, 2)
    nb = k // bucket
    blocks = np.nan_to_num(y[: nb * bucket], nan=0.0).reshape(nb, bucket, n)
    start = (np.arange(nb) * bucket)[:, None]
    idx = np.sort(np.stack([blocks.argmin(axis=1) + start, blocks.argmax(axis=1) + start], axis=1), axis=1)
    idx = np.concatenate([idx.reshape(2 * nb, n), np.full((1, n), k - 1)])
    return np.stack([t[idx], np.take_along_axis(y, idx, axis=0)], axis=-1).transpose(1, 0, 2)


def _add_lines(ax, vertices: np.ndarray, colors, lw: float = 1.0, **kw) -> LineCollection:
    lc = LineCollection(vertices, colors=colors, linewidths=lw, rasterized=True, **kw)
    ax.add_collection(lc)
    ax.autoscale_view()
    return lc


def _title(ax, text: str, **kw) -> None:
    """An axes title at a fixed height: the automatic one measures every tick label of the axes again (none of
    these axes has labels on top)."""
    ax.set_title(text, y=1.0, pad=5, **kw)


_SUPERSCRIPT = str.maketrans("-0123456789", "⁻⁰¹²³⁴⁵⁶⁷⁸⁹")


def _power_of_ten(value: float, _pos=None) -> str:
    """``10⁻³`` as plain text (the default ``$10^{-3}$`` goes through mathtext, a tenth of the drawing time)."""
    if value <= 0:
        return ""
    exponent = np.log10(value)
    if abs(exponent - round(exponent)) > 1e-9:
        return f"{value:g}"
    return "10" + str(round(exponent)).translate(_SUPERSCRIPT)


def _log_y(ax) -> None:
    """A log y axis with minor ticks at 2 and 5 only (the eight per decade made a Tick object each, the costliest
    part of drawing the bar grid, and a grid too dense to read) and plain-text labels."""
    ax.set_yscale("log")
    ax.yaxis.set_major_formatter(FuncFormatter(_power_of_ten))
    ax.yaxis.set_minor_locator(LogLocator(subs=(2.0, 5.0)))
    ax.yaxis.set_minor_formatter(NullFormatter())


def _log_limits(ax, values: np.ndarray, floor_decades: float = 5.0) -> None:
    """y limits of a log axis from the positive ``values`` (collections do not autoscale well on log axes)."""
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v) & (v > 0)]
    if v.size == 0:
        return
    top = v.max()
    bottom = max(v.min(), top * 10.0 ** -floor_decades)
    ax.set_ylim(bottom / 1.5, top * 1.5)


class _Frame:
    """A figure laid out once, in inches: margins around a grid of axes and a strip on the right for the keys.

    The layout is fixed instead of ``layout="constrained"``: the constrained layout measures every tick label
    twice and makes ``savefig`` draw the figure twice, which was 35-45 % of the drawing time; the labels of
    these figures are known, so fixed margins fit them (checked by eye at 4, 20 and 100 followers)."""

    def __init__(self, width_in: float, height_in: float, *, left: float = 0.8, right: float = 0.3,
                 top: float = 0.5, bottom: float = 0.6, key_in: float = 0.0, **fig_kw):
        self.fig = plt.figure(figsize=(width_in, height_in), **fig_kw)
        self.w, self.h = width_in, height_in
        self.left, self.top, self.bottom = left, top, bottom
        self.right = right + key_in
        self.key_in = key_in

    def gridspec(self, nrows: int, ncols: int, *, wgap: float = 0.6, hgap: float = 0.5, **kw) -> dict:
        """``gridspec_kw`` for the axes area, gaps in inches."""
        aw = (self.w - self.left - self.right - (ncols - 1) * wgap) / ncols
        ah = (self.h - self.top - self.bottom - (nrows - 1) * hgap) / nrows
        return dict(left=self.left / self.w, right=1 - self.right / self.w, top=1 - self.top / self.h,
                    bottom=self.bottom / self.h, wspace=wgap / aw, hspace=hgap / ah, **kw)

    def key_strip(self, y0_in: float | None = None, y1_in: float | None = None) -> tuple[float, float, float]:
        """(x0, y0, y1) in figure fractions of the key strip (right of the axes), from y0_in to y1_in above the
        bottom edge (default: the height of the axes area)."""
        y0 = self.bottom if y0_in is None else y0_in
        y1 = self.h - self.top if y1_in is None else y1_in
        return (1 - (self.key_in - 0.15) / self.w, y0 / self.h, y1 / self.h)

    def follower_key(self, n: int, extra: list | None = None, strip: tuple | None = None) -> None:
        """Which colour is which follower, in the key strip: a legend (with the ``extra`` handles) for a few
        followers; for many, a legend of the ``extra`` handles only and a colour bar over the follower number."""
        x0, y0, y1 = self.key_strip() if strip is None else strip
        handles = list(extra or [])
        if n <= MAX_LEGEND_FOLLOWERS:
            colors = follower_colors(n)
            handles += [Line2D([], [], color=colors[i], lw=1.5, label=f"UAV{i + 1}") for i in range(n)]
        top = y1
        if handles:
            self.fig.legend(handles=handles, loc="upper left", bbox_to_anchor=(x0, y1), borderaxespad=0, fontsize=8)
            top = y1 - (0.2 + 0.17 * len(handles)) / self.h
        if n > MAX_LEGEND_FOLLOWERS:
            cax = self.fig.add_axes((x0 + 0.05 / self.w, y0, 0.18 / self.w, max(top - 0.1 / self.h - y0, 0.05)))
            cmap = ListedColormap(follower_colors(n))
            norm = BoundaryNorm(np.arange(0.5, n + 1.0), n)
            bar = self.fig.colorbar(plt.cm.ScalarMappable(norm=norm, cmap=cmap), cax=cax)
            bar.set_label("follower UAV i")
            step = max(1, int(np.ceil(n / 10 / 5)) * 5)
            bar.set_ticks([1, *range(step, n + 1, step)] if step < n else [1, n])

    def save(self, path: Path, dpi: int = DPI) -> Path:
        save_png(self.fig, path, dpi)
        plt.close(self.fig)
        return path


def save_png(fig, path: Path, dpi: int = DPI) -> None:
    """``fig.savefig`` as a PNG with at most :data:`MAX_TICKS` major ticks per automatic linear axis and zlib
    level :data:`PNG_COMPRESS_LEVEL`."""
    for ax in fig.axes:
        if ax.name != "rectilinear":
            continue
        for axis in (ax.xaxis, ax.yaxis):
            locator = axis.get_major_locator()
            if type(locator) is AutoLocator:
                locator.set_params(nbins=MAX_TICKS)
    fig.savefig(path, dpi=dpi, pil_kwargs={"compress_level": PNG_COMPRESS_LEVEL})


def _equal_limits(ax, a: np.ndarray, b: np.ndarray, margin: float = 0.05) -> None:
    """Limits of the same span on both axes around ``a`` and ``b`` (for an equal-aspect plan view)."""
    lo = np.array([np.nanmin(a), np.nanmin(b)])
    hi = np.array([np.nanmax(a), np.nanmax(b)])
    half = 0.5 * (hi - lo).max() * (1 + margin) + 1e-9
    mid = 0.5 * (hi + lo)
    ax.set_xlim(mid[0] - half, mid[0] + half)
    ax.set_ylim(mid[1] - half, mid[1] + half)


LEADER = Line2D([], [], color="k", lw=2, label="UAV0 (leader)")
