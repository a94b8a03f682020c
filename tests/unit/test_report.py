"""The figures of ``reproduce`` / ``demo`` (mavform/report.py) stay readable as the fleet grows: written for 4 and 20
followers, none blank, none enormous, every legend outside every axes, Figure 6 on one y scale.

A 10 s flight with the hand gains (no synthesis) per fleet size, module-scoped: ~1 s each; the figures ~3 s each.
"""

import dataclasses
import multiprocessing
import os

import matplotlib.image
import matplotlib.pyplot as plt
import numpy as np
import pytest

from mavform import report, report_style
from mavform.core.gains import hand_gains
from mavform.metrics import controller_metrics
from mavform.reproduce import simulate
from mavform.scenario import load_scenario

VARIANTS = ("proposed", "baseline_hinf", "baseline_hinf_matched")
FIGURES = {"fig3_trajectories_3d.png", "fig4_proposed.png", "fig5_baseline.png", "fig5b_baseline_matched.png",
           "fig6_error_bars.png", "fig7_funnel.png", "fig8_faults.png", "fig_triggers.png"}


@pytest.fixture(scope="module", params=[4, 20], ids=lambda n: f"{n}_followers")
def flown(request):
    scn = dataclasses.replace(load_scenario().with_followers(request.param), duration_s=10.0)
    logs = {v: simulate(scn, hand_gains(), v) for v in VARIANTS}
    return scn, logs, {v: controller_metrics(log, scn) for v, log in logs.items()}


def test_every_figure_is_written_non_blank_and_of_bounded_size(flown, tmp_path):
    scn, logs, metrics = flown
    paths = report.write_figures(logs, scn, tmp_path, metrics)      # two processes on a 2-core machine
    assert {p.name for p in paths} == FIGURES
    assert sorted(p.name for p in tmp_path.glob("*.png")) == sorted(FIGURES)
    for path in paths:
        pixels = matplotlib.image.imread(path)
        assert pixels[..., :3].var() > 0, path.name
        # one axes per follower made 7040 px wide (Figure 6) and 4400 px tall (Figure 8) images at 20 followers
        assert max(pixels.shape[:2]) <= 2000, (path.name, pixels.shape)


def _overlap_px(a, b) -> float:
    width = min(a.x1, b.x1) - max(a.x0, b.x0)
    height = min(a.y1, b.y1) - max(a.y0, b.y0)
    return max(width, 0.0) * max(height, 0.0)


def test_legends_are_outside_the_data(flown, tmp_path, monkeypatch):
    scn, logs, metrics = flown
    kept, close = [], plt.close
    monkeypatch.setattr(plt, "close", kept.append)          # keep the saved figures to look at their layout
    report.write_figures(logs, scn, tmp_path, metrics, workers=1)
    monkeypatch.undo()
    assert len(kept) == len(FIGURES) - 2          # Figures 4, 5 and 5b: one figure, saved three times
    try:
        for fig in kept:
            renderer = fig.canvas.get_renderer()
            legends = list(fig.legends) + [ax.get_legend() for ax in fig.axes if ax.get_legend() is not None]
            assert legends, fig.get_suptitle() or fig.axes[0].get_title()
            for legend in legends:
                box = legend.get_window_extent(renderer)
                for ax in fig.axes:
                    assert _overlap_px(box, ax.get_window_extent(renderer)) < 1.0, \
                        (fig.get_suptitle() or fig.axes[0].get_title(), ax.get_label() or ax.get_title())
    finally:
        for fig in kept:
            close(fig)


def test_figure_6_bars_share_one_y_scale(flown):
    _, _, metrics = flown
    fig = report.error_bars_figure(metrics)
    try:
        fig.canvas.draw()
        first, *others = fig.axes
        assert others, "mean and max rows at least"
        assert all(first.get_shared_y_axes().joined(first, ax) for ax in others)
        assert all(ax.get_ylim() == first.get_ylim() for ax in others)
        tallest = max(p["max_abs_err_after_5s_m"] for m in metrics.values() for p in m["per_uav"])
        lowest = min(p["mean_abs_err_after_5s_m"] for m in metrics.values() for p in m["per_uav"])
        assert first.get_ylim()[0] <= lowest and tallest <= first.get_ylim()[1]
    finally:
        plt.close(fig)


def test_decimated_series_keeps_spikes_and_its_point_budget():
    t = np.arange(100_001) * 0.001
    y = np.zeros((t.size, 2))
    y[54_321, 0] = 7.0                 # a one-sample spike between any two strided samples
    y[12_345, 1] = -3.0
    vertices = report._series_vertices(t, y)
    assert vertices.shape[0] == 2 and vertices.shape[1] <= report_style.DISPLAY_POINTS + 1
    assert vertices[0, :, 1].max() == 7.0 and vertices[1, :, 1].min() == -3.0
    assert np.all(np.diff(vertices[0, :, 0]) >= 0) and vertices[0, -1, 0] == t[-1]


def test_colours_do_not_repeat_across_a_large_fleet():
    colors = report.follower_colors(100)
    assert len({tuple(c) for c in np.round(colors, 6)}) == 100
    assert len({tuple(c) for c in report.follower_colors(report.MAX_LEGEND_FOLLOWERS)}) == report.MAX_LEGEND_FOLLOWERS


def _write_pid(path):
    path.write_text(str(os.getpid()))


def _fail_in_child(path, parent):
    if os.getpid() != parent:
        raise RuntimeError("drawing failed")
    path.write_text(str(os.getpid()))


@pytest.mark.skipif("fork" not in multiprocessing.get_all_start_methods(), reason="the drawing child is forked")
def test_two_drawing_processes_take_every_figure_once_and_name_a_failed_one(tmp_path):
    jobs = [(tmp_path / f"{i}.png", _write_pid, (tmp_path / f"{i}.png",)) for i in range(7)]
    report._draw_in_two(jobs)
    assert sorted(p.name for p in tmp_path.glob("*.png")) == sorted(f"{i}.png" for i in range(7))
    failing = [(tmp_path / f"f{i}.png", _fail_in_child, (tmp_path / f"f{i}.png", os.getpid())) for i in range(7)]
    try:
        report._draw_in_two(failing)
    except report.FigureError as exc:                    # the child took one: it is named
        missing = [p.name for p, _, _ in failing if not p.exists()]
        assert missing and all(name in str(exc) for name in missing)
    else:                                                # this process drew all seven before the child started
        assert all(p.exists() for p, _, _ in failing)


def test_plan_views_drawn_on_one_reused_figure_equal_fresh_ones(flown, tmp_path):
    scn, logs, _ = flown
    items = [(logs[v], tmp_path / f"series_{v}.png", v) for v in VARIANTS]
    report.figure_planes_series(items)
    for log, path, title in items:
        fresh = report.figure_planes(log, tmp_path / f"fresh_{title}.png", title)
        assert np.array_equal(matplotlib.image.imread(path), matplotlib.image.imread(fresh)), title


def test_figure_7_draws_the_funnels_a_supervisor_flew_not_the_file_s(flown):
    """A supervisor's log carries every follower's funnel (opened at its start or join's end, an attitude
    output's from the envelope design): Figure 7 draws those, a follower in none a gap; the offline loop's,
    which has none, the scenario's nominal one."""
    scn, logs, _ = flown
    log = logs["proposed"]
    nominal, per = report.funnel_to_draw(log, scn)
    assert per is None
    from mavform.core.ppc import FunnelSpec

    spec_bound = FunnelSpec.from_scenario(scn.funnel)
    np.testing.assert_allclose(nominal, spec_bound.M * spec_bound.rho(log.t))
    flown_bound = np.broadcast_to(2.0 * nominal[:, None, :], (len(log.t), log.n, 6)).copy()
    flown_bound[:, 1] *= 1.5                          # UAV 2's funnel wider
    flown_bound[: len(log.t) // 2, 0] = np.inf        # UAV 1 joining for the first half
    shade, per = report.funnel_to_draw(dataclasses.replace(log, bound=flown_bound), scn)
    np.testing.assert_allclose(shade, flown_bound[:, 1])
    assert np.isnan(per[: len(log.t) // 2, 0]).all() and np.isfinite(per[len(log.t) // 2:]).all()
