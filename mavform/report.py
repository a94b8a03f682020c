"""Figures of a run, after the paper's Figures 3-8, from :class:`~mavform.runlog.RunLog` objects.

``write_figures({"proposed": log, "baseline_hinf": log2, ...}, scn, out_dir)`` writes PNGs and returns their paths.
Only the controllers present are drawn. Matplotlib runs headless (Agg).

Theory of operation (what keeps the figures readable and cheap from 4 to 100 followers):

* Followers are told apart by tab10 up to :data:`MAX_LEGEND_FOLLOWERS` (one legend entry each), above by a colour
  map with a colour bar (a legend of 100 entries is unreadable, a 7-colour cycle repeats).
* Legends and colour bars sit in margins outside the axes, never over the data. The layout is fixed in inches
  (:class:`_Frame`), not ``layout="constrained"``: that one measures every tick label several times and makes
  ``savefig`` draw the figure twice, 35-45 % of the drawing time.
* The per-follower lines of a panel are one rasterized :class:`~matplotlib.collections.LineCollection` with at most
  :data:`DISPLAY_POINTS` points per line; time series keep each bucket's minimum and maximum, so a spike survives.
  One artist per panel instead of N Line2D objects is what makes 100 followers cost about what 4 did.
* Figure 6 is one grid whose axes share a single y scale; Figure 8 keeps one row per follower only up to
  :data:`MAX_FAULT_ROWS` and shows the whole fleet as a map of ‖f̂ᵢ(t)‖ beyond.
* Log axes label ``10⁻³`` in plain text and tick minors at 2 and 5 only; axis titles sit at a fixed height. The
  defaults (mathtext labels, eight minor ticks per decade, a title placed after measuring the tick labels) were
  a third of the remaining time.
* Two processes draw when the machine has two cores: this one and a forked child, which inherits the logs
  instead of receiving them pickled; each takes the next figure from a shared counter, the costliest first.
"""

from __future__ import annotations

import multiprocessing
import signal
import os
import threading
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402
from mpl_toolkits.mplot3d.art3d import Line3DCollection  # noqa: E402

from mavform.core.ppc import FunnelSpec  # noqa: E402
from mavform.errors import MavformError  # noqa: E402
from mavform.runlog import RunLog  # noqa: E402

from mavform.report_observers import figure_faults, figure_triggers  # noqa: E402
from mavform.report_style import (  # noqa: E402
    AXES, CONTROLLER_COLORS, LABELS, LEADER, MAX_LEGEND_FOLLOWERS, _Frame, _add_lines, _equal_limits, _log_limits,
    _log_y, _path_vertices, _series_vertices, _stride, _title, follower_colors, save_png,
)


def figure_trajectories_3d(log: RunLog, path: Path, title: str) -> Path:
    """Figure 3: the 3-D trajectories of the leader and the followers (x and y to one scale, z exaggerated)."""
    frame = _Frame(8.5, 6.5, key_in=1.5)
    ax = frame.fig.add_axes((0.0, 0.02, 1 - frame.right / frame.w, 0.9), projection="3d")
    s = _stride(len(log.t))
    leader = log.leader[s, :3]
    ax.plot(*leader.T, color="k", lw=2)
    vertices = _path_vertices(log.xi[:, :, :3])
    ax.add_collection3d(Line3DCollection(vertices, colors=follower_colors(log.n), linewidths=1, rasterized=True))
    allp = np.concatenate([vertices.reshape(-1, 3), leader])
    lo, hi = allp.min(axis=0), allp.max(axis=0)
    half = 0.5 * (hi[:2] - lo[:2]).max() * 1.05 + 1e-9
    mid = 0.5 * (hi + lo)
    pad_z = 0.05 * (hi[2] - lo[2]) + 1e-9
    ax.set_xlim(mid[0] - half, mid[0] + half)
    ax.set_ylim(mid[1] - half, mid[1] + half)
    ax.set_zlim(lo[2] - pad_z, hi[2] + pad_z)
    ax.set_box_aspect((1, 1, 0.45), zoom=0.88)
    ax.set_xlabel("x (east) [m]")
    ax.set_ylabel("y (north) [m]")
    ax.set_zlabel("z (up) [m], exaggerated")
    frame.fig.suptitle(title)
    frame.follower_key(log.n, [LEADER])
    return frame.save(path)


def figure_planes(log: RunLog, path: Path, title: str) -> Path:
    """Figures 4/5: the x-y plan view (equal aspect), the y-z and x-z side views (z exaggerated) and the position
    error of every follower."""
    return figure_planes_series([(log, path, title)])[0]


def figure_planes_series(items: list[tuple[RunLog, Path, str]]) -> list[Path]:
    """:func:`figure_planes` for several runs of one fleet, (log, path, title) each, drawn on one figure: its axes,
    ticks, titles and follower key are made once and only the data change between the saves (the axes and their
    ticks were a third of a figure's cost). Every log must have the same number of followers."""
    if len({log.n for log, _, _ in items}) > 1:
        raise ValueError("figure_planes_series: the logs must have the same number of followers")
    frame = axd = None
    for log, path, title in items:
        if frame is None:
            frame, axd = _planes_frame(log.n)
        else:
            for ax in axd.values():
                for artist in [*ax.collections, *ax.lines]:
                    artist.remove()
                ax.ignore_existing_data_limits = True
        _planes_data(axd, log)
        frame.fig.suptitle(title)
        save_png(frame.fig, path)
    if frame is not None:
        plt.close(frame.fig)
    return [path for _, path, _ in items]


def _planes_frame(n: int):
    """The fixed part of Figures 4/5 for ``n`` followers: axes, labels, titles, log scale, the follower key."""
    frame = _Frame(12.5, 8.5, left=0.8, top=0.75, key_in=1.6)
    axd = frame.fig.subplot_mosaic([["xy", "err"], ["yz", "xz"]],
                                   gridspec_kw=frame.gridspec(2, 2, wgap=0.9, hgap=0.75))
    for key, (a, b) in (("xy", (0, 1)), ("yz", (1, 2)), ("xz", (0, 2))):
        axd[key].set_xlabel(f"{AXES[a]} [m]")
        axd[key].set_ylabel(f"{AXES[b]} [m]")
        axd[key].grid(alpha=0.3)
    axd["xy"].set_aspect("equal", adjustable="box")
    _title(axd["xy"], "plan view (x and y to one scale)", fontsize=10)
    _title(axd["yz"], "side view (z exaggerated)", fontsize=10)
    _title(axd["xz"], "side view (z exaggerated)", fontsize=10)
    ax = axd["err"]
    _log_y(ax)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("‖ϖᵢ − ϖ₀ − νᵢ‖ [m]")
    _title(ax, "position error", fontsize=10)
    ax.grid(alpha=0.3, which="both")
    extra = [LEADER]
    if n > MAX_LEGEND_FOLLOWERS:
        extra.append(Line2D([], [], color="k", lw=1, ls="--", label="max over\nfollowers"))
    frame.follower_key(n, extra)
    return frame, axd


def _planes_data(axd: dict, log: RunLog) -> None:
    """The data of Figures 4/5 on the axes of :func:`_planes_frame`."""
    colors = follower_colors(log.n)
    s = _stride(len(log.t))
    for key, (a, b) in (("xy", (0, 1)), ("yz", (1, 2)), ("xz", (0, 2))):
        ax = axd[key]
        _add_lines(ax, _path_vertices(log.xi[:, :, [a, b]]), colors)
        ax.plot(log.leader[s, a], log.leader[s, b], "k", lw=2)
    _equal_limits(axd["xy"], np.r_[log.xi[:, :, 0].ravel(), log.leader[:, 0]],
                  np.r_[log.xi[:, :, 1].ravel(), log.leader[:, 1]])
    ax = axd["err"]
    err = log.position_error
    _add_lines(ax, _series_vertices(log.t, err), colors)
    if log.n > MAX_LEGEND_FOLLOWERS:
        ax.plot(log.t[s], err[s].max(axis=1), color="k", lw=1, ls="--")
    _log_limits(ax, err)
    ax.set_xlim(log.t[0], log.t[-1])


def _error_windows(metrics_by_ctl: dict[str, dict]) -> tuple[bool, str, str]:
    short = any(p["mean_abs_err_after_5s_m"] is None for m in metrics_by_ctl.values() for p in m["per_uav"])
    return (short, "mean_abs_err_m", "max_abs_err_m") if short else (short, "mean_abs_err_after_5s_m",
                                                                      "max_abs_err_after_5s_m")


def error_bars_figure(metrics_by_ctl: dict[str, dict]):
    """Figure 6 as a :class:`~matplotlib.figure.Figure`: mean (top) and max (bottom) absolute error per UAV, one
    bar per controller, every axis on one shared log y scale; from 8 followers on, a box plot of the distribution
    over the followers beside each row. The caller closes it (``plt.close(fig)``)."""
    names = list(metrics_by_ctl)
    short, mean_key, max_key = _error_windows(metrics_by_ctl)
    n = len(metrics_by_ctl[names[0]]["per_uav"])
    with_dist = n >= 8
    bars_in = min(2.5 + 0.16 * n * len(names), 11.0)
    frame = _Frame(bars_in + 1.3 + 2.2 * with_dist, 6.5, left=1.0, top=0.8, bottom=0.65)
    ncols = 2 if with_dist else 1
    axes = frame.fig.subplots(2, ncols, sharey=True, squeeze=False,
                              gridspec_kw=frame.gridspec(2, ncols, wgap=0.3, hgap=0.5,
                                                         width_ratios=[bars_in, 1.9] if with_dist else None))
    width = 0.8 / len(names)
    x = np.arange(1, n + 1)
    values = []
    for row, (key, what) in enumerate(((mean_key, "mean"), (max_key, "max"))):
        ax = axes[row, 0]
        data = [np.array([p[key] for p in metrics_by_ctl[name]["per_uav"]], dtype=float) for name in names]
        values += data
        for j, (name, v) in enumerate(zip(names, data)):
            ax.bar(x + (j - (len(names) - 1) / 2) * width, v, width, color=CONTROLLER_COLORS.get(name, f"C{j + 3}"),
                   label=LABELS.get(name, name), rasterized=n > 40)
        _log_y(ax)
        ax.set_xlim(0.4, n + 0.6)
        step = 1 if n <= 20 else 5 if n <= 60 else 10
        ax.set_xticks([1, *range(step, n + 1, step)] if step > 1 else x)
        ax.set_ylabel(f"{what} |error|{'' if short else ' after 5 s'} [m]")
        ax.grid(alpha=0.3, axis="y", which="both")
        if with_dist:
            dist = axes[row, 1]
            box = dist.boxplot(data, widths=0.6, patch_artist=True, medianprops={"color": "k"},
                               flierprops={"markersize": 3})
            for patch, name in zip(box["boxes"], names):
                patch.set_facecolor(CONTROLLER_COLORS.get(name, "0.7"))
            dist.set_xticks(range(1, len(names) + 1), [str(j + 1) for j in range(len(names))])
            dist.grid(alpha=0.3, axis="y", which="both")
    axes[-1, 0].set_xlabel("follower UAV i")
    _title(axes[0, 0], "per follower", fontsize=10)
    if with_dist:
        _title(axes[0, 1], f"over the {n} followers", fontsize=10)
        axes[-1, 1].set_xlabel("controller")
    _log_limits(axes[0, 0], np.concatenate(values), floor_decades=8)
    handles, labels = axes[0, 0].get_legend_handles_labels()
    frame.fig.legend(handles, [f"{j + 1}: {lab}" if with_dist else lab for j, lab in enumerate(labels)],
                     loc="upper center", bbox_to_anchor=(0.5, 1 - 0.08 / frame.h), ncol=len(names), fontsize=9)
    return frame.fig


def figure_error_bars(metrics_by_ctl: dict[str, dict], path: Path) -> Path:
    """Figure 6: mean and max absolute error per UAV (after 5 s; the whole run if it is shorter), per controller."""
    fig = error_bars_figure(metrics_by_ctl)
    save_png(fig, path)
    plt.close(fig)
    return path


def funnel_to_draw(log: RunLog, scn) -> tuple[np.ndarray, np.ndarray | None]:
    """(the shaded bound (K, 6), each follower's (K, n, 6) or None) of :func:`figure_funnel`: the funnels the
    log says were flown (NaN where a follower was in none: joining, out), the widest shaded; else the
    scenario's nominal one."""
    if log.bound is None:
        spec = FunnelSpec.from_scenario(scn.funnel)
        return spec.M * spec.rho(log.t), None
    per = np.where(np.isfinite(log.bound), log.bound, np.nan)
    return np.fmax.reduce(per, axis=1), per


def figure_funnel(log: RunLog, scn, path: Path) -> Path:
    """Figure 7: every position-error component inside its funnel ±Mρ(t).

    A supervisor's log carries the funnels it flew (``log.bound``: per follower, opened at its start or its
    join's end, an attitude output's from the envelope design): each follower's is drawn dashed in its colour,
    the widest shaded, a follower out of its funnel (joining, out) a gap. The offline loop's is the scenario's."""
    bound, per = funnel_to_draw(log, scn)
    frame = _Frame(13.5, 6.5, left=0.75, top=0.4, key_in=1.5)
    axes = frame.fig.subplots(2, 3, sharex=True, gridspec_kw=frame.gridspec(2, 3, wgap=0.7, hgap=0.45))
    colors = follower_colors(log.n)
    s = _stride(len(log.t))
    for c in range(6):
        ax = axes.flat[c]
        ax.fill_between(log.t[s], -bound[s, c], bound[s, c], color="0.9", lw=0)
        if per is None:
            ax.plot(log.t[s], bound[s, c], "k--", lw=0.8)
            ax.plot(log.t[s], -bound[s, c], "k--", lw=0.8)
        else:
            for sign in (1.0, -1.0):
                _add_lines(ax, _series_vertices(log.t, sign * per[:, :, c]), colors, lw=0.7, linestyles="--")
        _add_lines(ax, _series_vertices(log.t, log.h[:, :, c]), colors)
        kind = "position [m]" if c < 3 else "velocity [m/s]"
        _title(ax, f"h_{AXES[c % 3]} {kind}", fontsize=10)
        ax.set_xlim(log.t[0], log.t[-1])
        ax.grid(alpha=0.3)
    for ax in axes[1]:
        ax.set_xlabel("t [s]")
    label = "±Mρ(t)" if per is None else "±Mρ_i(t) flown"
    funnel = [plt.Rectangle((0, 0), 1, 1, facecolor="0.9", edgecolor="k", ls="--", lw=0.8, label=label)]
    frame.follower_key(log.n, funnel)
    return frame.save(path)


def _figure_jobs(run_logs: dict[str, RunLog], scn, out: Path, metrics: dict) -> list[tuple]:
    """(path, function, arguments) of every figure to draw — (paths, :func:`figure_planes_series`, ...) for the
    plan views of several controllers — in the order of :func:`write_figures`' paths."""
    jobs = []
    if "proposed" in run_logs:
        log = run_logs["proposed"]
        p3, p4, p7, p8, pt = (out / f for f in ("fig3_trajectories_3d.png", "fig4_proposed.png", "fig7_funnel.png",
                                                "fig8_faults.png", "fig_triggers.png"))
        jobs += [(p3, figure_trajectories_3d, (log, p3, "proposed (26): 3-D trajectories")),
                 (p4, figure_planes, (log, p4, LABELS["proposed"])),
                 (p7, figure_funnel, (log, scn, p7)),
                 (p8, figure_faults, (log, p8)),
                 (pt, figure_triggers, (log, pt))]
    for name in ("baseline_hinf", "baseline_hinf_matched"):
        if name in run_logs:
            path = out / ("fig5_baseline.png" if name == "baseline_hinf" else "fig5b_baseline_matched.png")
            jobs.append((path, figure_planes, (run_logs[name], path, LABELS[name])))
    planes = [job for job in jobs if job[1] is figure_planes]
    if len(planes) > 1:           # one figure for Figures 4, 5 and 5b: its axes and ticks are made once
        at = jobs.index(planes[0])
        jobs = [job for job in jobs if job[1] is not figure_planes]
        jobs.insert(at, (tuple(path for path, _, _ in planes), figure_planes_series,
                         ([args for _, _, args in planes],)))
    path = out / "fig6_error_bars.png"
    jobs.append((path, figure_error_bars, (metrics, path)))
    return jobs


def _paths(path) -> tuple[Path, ...]:
    """The figure files of one job (one path, or the tuple of a :func:`figure_planes_series` job)."""
    return path if isinstance(path, tuple) else (path,)


class FigureError(MavformError, RuntimeError):
    """A figure could not be drawn (in the second process: its traceback is on stderr)."""


def _draw(jobs: list[tuple]) -> None:
    for _path, fn, args in jobs:
        fn(*args)


#: relative drawing cost of each figure (measured CPU at 4 and 20 followers, rounded): the largest go first
_COST = {"figure_planes_series": 3.5, "figure_faults": 3.0, "figure_funnel": 2.0, "figure_planes": 1.5,
         "figure_triggers": 1.5,
         "figure_error_bars": 1.0, "figure_trajectories_3d": 1.0}


def _draw_in_two(jobs: list[tuple]) -> None:
    """The figures drawn by this process and a forked child, each taking the next one from a shared counter, the
    costliest first (:data:`_COST`): whichever finishes first takes more, so the two end together even when a
    figure costs more than its estimate or the machine is loaded. The child inherits the logs with the address
    space: nothing is pickled (a ProcessPoolExecutor pickles each job's arguments: the proposed RunLog, 40 MB at
    100 followers, five times). A fixed half each (every other figure) left one process idle for 0.2-0.3 s."""
    ctx = multiprocessing.get_context("fork")
    order = sorted(range(len(jobs)), key=lambda i: -_COST.get(jobs[i][1].__name__, 1.0))
    counter = ctx.Value("i", 0)
    taken_by_child = ctx.Array("b", len(jobs))

    def draw_queue(child: bool) -> None:
        if child:      # stopping is the parent's business (a wrapper's second signal to the process group)
            signal.signal(signal.SIGINT, signal.SIG_IGN)
            signal.signal(signal.SIGTERM, signal.SIG_IGN)
        while True:
            with counter.get_lock():
                k = counter.value
                counter.value += 1
            if k >= len(order):
                return
            if child:
                taken_by_child[order[k]] = 1
            _path, fn, args = jobs[order[k]]
            fn(*args)

    worker = ctx.Process(target=draw_queue, args=(True,), name="mavform-figures")
    worker.start()
    try:
        draw_queue(False)
    except BaseException:
        worker.terminate()             # an abort (a second stop signal after the grace): no figures wanted
        raise
    finally:
        worker.join()
    if worker.exitcode != 0:
        names = [p.name for (path, _, _), mine in zip(jobs, taken_by_child) if mine for p in _paths(path)]
        raise FigureError(f"the figure process exited with code {worker.exitcode}; "
                          f"its figures: {', '.join(names)}")


def _can_fork() -> bool:
    """Fork only a single-threaded process (a thread holding a lock at the fork leaves the child stuck on it)."""
    return "fork" in multiprocessing.get_all_start_methods() and threading.active_count() == 1


def write_figures(run_logs: dict[str, RunLog], scn, out_dir, metrics: dict | None = None, *,
                  workers: int | None = None) -> list[Path]:
    """All figures for the controllers in ``run_logs``; ``metrics`` (controller → DESIGN §7 dict) for Figure 6.

    ``workers``: processes that draw (1 or 2; default 2 when the machine has two cores and this process may
    fork). Measured at 20 followers on 2 cores: 2.3-2.5 s in one process, 1.5-1.7 s in two."""
    from mavform.metrics import controller_metrics

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if metrics is None:
        metrics = {name: controller_metrics(log, scn) for name, log in run_logs.items()}
    jobs = _figure_jobs(run_logs, scn, out, metrics)
    if workers is None:
        workers = 2 if (os.cpu_count() or 1) >= 2 else 1
    if workers >= 2 and len(jobs) >= 2 and _can_fork():
        _draw_in_two(jobs)
    else:
        _draw(jobs)
    return [p for path, _, _ in jobs for p in _paths(path)]
