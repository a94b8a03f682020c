"""Figure 8 and the trigger figure of :mod:`mavform.report`: what the observers saw (the DET observer's estimate
f̂ against the truth, the event-trigger instants, the detection residual against γ). Same conventions as the
other figures (:mod:`mavform.report_style`): a fixed layout in inches, one rasterized collection per panel, a map
of the whole fleet beyond :data:`~mavform.report_style.MAX_FAULT_ROWS` followers."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.lines import Line2D

from mavform.report_style import (
    AXES, DISPLAY_POINTS, MAX_FAULT_ROWS, _Frame, _add_lines, _log_limits, _log_y, _series_vertices, _stride,
    _title, follower_colors,
)
from mavform.runlog import RunLog


def _fault_rows(log: RunLog) -> list[int]:
    """Followers (0-based) that get a row in Figure 8: all up to :data:`MAX_FAULT_ROWS`, else the faulty or
    detected ones (the first :data:`MAX_FAULT_ROWS` - 1 of them; the first three if there are none)."""
    if log.n <= MAX_FAULT_ROWS:
        return list(range(log.n))
    flagged = np.zeros(log.n, dtype=bool)
    if log.f_true is not None:
        flagged |= np.abs(log.f_true).max(axis=(0, 2)) > 0
    if log.detect_time is not None:
        flagged |= np.isfinite(log.detect_time)
    rows = list(np.flatnonzero(flagged)[: MAX_FAULT_ROWS - 1]) or list(range(3))
    return [int(i) for i in rows]


def figure_faults(log: RunLog, path: Path) -> Path:
    """Figure 8: the DET observer's estimate f̂ against f + d (what it can see) and f, per follower; beyond
    :data:`MAX_FAULT_ROWS` followers the faulty ones, and ‖f̂ᵢ(t)‖ of the whole fleet as a map."""
    rows = _fault_rows(log)
    fleet_map = log.n > MAX_FAULT_ROWS
    map_in = min(4.5, 1.2 + 0.035 * log.n) if fleet_map else 0.0
    frame = _Frame(12.5, 2.0 * len(rows) + map_in + 1.1 + 0.6 * fleet_map, left=0.9, top=0.5, bottom=0.55,
                   right=1.2 if fleet_map else 0.3)
    mosaic = [[f"{i}.{c}" for c in range(3)] for i in rows] + ([["map"] * 3] if fleet_map else [])
    heights = [1.55] * len(rows) + ([map_in] if fleet_map else [])
    axd = frame.fig.subplot_mosaic(mosaic, gridspec_kw=frame.gridspec(len(mosaic), 3, wgap=0.75, hgap=0.45,
                                                                      height_ratios=heights))
    s = _stride(len(log.t))
    for i in rows:
        for c in range(3):
            ax = axd[f"{i}.{c}"]
            if log.f_true is not None:
                lumped = log.f_true[:, i, c] + (log.d_true[:, i, c] if log.d_true is not None else 0)
                ax.plot(log.t[s], lumped[s], color="0.6", lw=1.5)
                ax.plot(log.t[s], log.f_true[s, i, c], "k--", lw=1)
            _add_lines(ax, _series_vertices(log.t, log.f_hat[:, i, c][:, None]), "tab:blue")
            if log.detect_time is not None and np.isfinite(log.detect_time[i]):
                ax.axvline(log.detect_time[i], color="r", lw=0.8, ls=":")
            ax.set_xlim(log.t[0], log.t[-1])
            ax.set_ylabel(f"UAV{i + 1} {AXES[c]} [m/s²]", fontsize=8)
            ax.grid(alpha=0.3)
            if i != rows[-1] or fleet_map:
                ax.tick_params(labelbottom=False)
    handles = [Line2D([], [], color="tab:blue", lw=1, label="f̂"),
               Line2D([], [], color="r", lw=0.8, ls=":", label="detected")]
    if log.f_true is not None:
        handles = [Line2D([], [], color="0.6", lw=1.5, label="f + d"),
                   Line2D([], [], color="k", lw=1, ls="--", label="f"), *handles]
    if fleet_map:
        for c in range(3):
            axd[f"{rows[-1]}.{c}"].sharex(axd["map"])
        ax = axd["map"]
        k = len(log.t)
        bucket = max(1, -(-k // DISPLAY_POINTS))
        nb = k // bucket
        norm_f = np.linalg.norm(log.f_hat[: nb * bucket], axis=2).reshape(nb, bucket, log.n).max(axis=1)
        image = ax.imshow(norm_f.T, aspect="auto", origin="lower", interpolation="nearest", cmap="magma_r",
                          extent=(log.t[0], log.t[nb * bucket - 1], 0.5, log.n + 0.5))
        if log.detect_time is not None:
            hit = np.flatnonzero(np.isfinite(log.detect_time))
            ax.plot(log.detect_time[hit], hit + 1, "x", color="tab:cyan", ms=7, mew=1.8)
            handles.append(Line2D([], [], color="tab:cyan", marker="x", ls="", mew=1.8, label="detected (map)"))
        ax.set_xlim(log.t[0], log.t[-1])
        ax.set_ylabel("follower UAV i")
        ax.set_xlabel("t [s]")
        _title(ax, f"‖f̂ᵢ(t)‖ of all {log.n} followers (the rows above: UAV "
                     + ", ".join(str(i + 1) for i in rows) + ")", fontsize=10)
        box = ax.get_position()
        cax = frame.fig.add_axes((box.x1 + 0.15 / frame.w, box.y0, 0.18 / frame.w, box.height))
        frame.fig.colorbar(image, cax=cax, label="‖f̂ᵢ‖ [m/s²]")
    else:
        for c in range(3):
            axd[f"{rows[-1]}.{c}"].set_xlabel("t [s]")
    frame.fig.legend(handles=handles, loc="upper center", bbox_to_anchor=(0.5, 1 - 0.05 / frame.h),
                     ncol=len(handles), fontsize=9)
    return frame.save(path, dpi=100)


def figure_triggers(log: RunLog, path: Path) -> Path:
    """Event-trigger instants per follower and the fraction of samples, and the detection residual against γ."""
    frame = _Frame(12.5, 6.8, left=0.9, top=0.45, key_in=1.5)
    axd = frame.fig.subplot_mosaic([["events", "fraction"], ["residual", "."]],
                                   gridspec_kw=frame.gridspec(2, 2, wgap=0.2, hgap=0.35, width_ratios=[5, 1],
                                                              height_ratios=[1, 1.2]))
    colors = follower_colors(log.n)
    ax = axd["events"]
    share_image = None
    if log.n <= 20:
        ax.eventplot([log.t[log.triggers[:, i]] for i in range(log.n)], lineoffsets=np.arange(1, log.n + 1),
                     linelengths=0.8, linewidths=0.6, colors=colors, rasterized=True)
    else:
        k = len(log.t)
        bucket = max(1, -(-k // 400))
        nb = k // bucket
        share = log.triggers[: nb * bucket].reshape(nb, bucket, log.n).mean(axis=1)
        share_image = ax.imshow(share.T, aspect="auto", origin="lower", interpolation="nearest", cmap="Greys",
                                vmin=0, vmax=1, extent=(log.t[0], log.t[nb * bucket - 1], 0.5, log.n + 0.5))
    ax.set_ylim(0.5, log.n + 0.5)
    ax.set_xlim(log.t[0], log.t[-1])
    ax.set_ylabel("follower UAV i")
    fraction = log.triggers.mean(axis=0)
    _title(ax, f"observer events (23): {fraction.mean():.0%} of samples on average "
                 f"({fraction.min():.0%}-{fraction.max():.0%} per follower)", fontsize=10)
    ax.tick_params(labelbottom=False)
    bar = axd["fraction"]
    bar.barh(np.arange(1, log.n + 1), 100 * fraction, height=0.8, color=colors)
    bar.set_ylim(0.5, log.n + 0.5)
    _title(bar, "% of samples", fontsize=10)
    bar.tick_params(labelleft=False)
    bar.grid(alpha=0.3, axis="x")
    if log.n <= 20:
        ax.set_yticks(range(1, log.n + 1))
        bar.set_yticks(range(1, log.n + 1))
    ax = axd["residual"]
    _add_lines(ax, _series_vertices(log.t, log.residual), colors)
    extra = []
    if np.isfinite(log.gamma):
        ax.axhline(log.gamma, color="k", ls="--", lw=1)
        extra.append(Line2D([], [], color="k", ls="--", lw=1, label="γ"))
    _log_y(ax)
    _log_limits(ax, np.r_[log.residual.ravel(), log.gamma], floor_decades=3)
    ax.set_xlim(log.t[0], log.t[-1])
    ax.set_ylabel("‖z‖ (15)")
    ax.set_xlabel("t [s]")
    ax.grid(alpha=0.3, which="both")
    x0, y0, y1 = frame.key_strip()
    res_top = ax.get_position().y1
    if share_image is not None:
        top = axd["events"].get_position()
        cax = frame.fig.add_axes((x0 + 0.05 / frame.w, top.y0, 0.18 / frame.w, top.height))
        frame.fig.colorbar(share_image, cax=cax, label=f"events per sample, over {bucket} samples")
    frame.follower_key(log.n, extra, (x0, y0, res_top if share_image is not None else y1))
    return frame.save(path)
