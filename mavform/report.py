"""Figures of a run, after the paper's Figures 3-8, from :class:`~mavform.runlog.RunLog` objects.

``write_figures({"proposed": log, "baseline_hinf": log2, ...}, scn, out_dir)`` writes PNGs and returns their paths.
Only the controllers present are drawn. Matplotlib runs headless (Agg).
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from mavform.core.ppc import FunnelSpec  # noqa: E402
from mavform.runlog import RunLog  # noqa: E402

LABELS = {"proposed": "proposed (26)", "baseline_hinf": "traditional H∞ (50)",
          "baseline_hinf_matched": "H∞ (50), matched gains"}
COLORS = ["tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown", "tab:pink"]
AXES = "xyz"


def _color(i: int) -> str:
    return COLORS[i % len(COLORS)]


def _thin(n: int, target: int = 1500) -> slice:
    return slice(None, None, max(1, n // target))


def figure_trajectories_3d(log: RunLog, path: Path, title: str) -> Path:
    """Figure 3: the 3-D trajectories of the leader and the followers."""
    fig = plt.figure(figsize=(7, 6))
    ax = fig.add_subplot(projection="3d")
    s = _thin(len(log.t))
    ax.plot(*log.leader[s, :3].T, color="k", lw=2, label="UAV0 (leader)")
    for i in range(log.n):
        ax.plot(*log.xi[s, i, :3].T, color=_color(i), lw=1, label=f"UAV{i + 1}")
    ax.set_xlabel("x (east) [m]")
    ax.set_ylabel("y (north) [m]")
    ax.set_zlabel("z (up) [m]")
    ax.set_title(title)
    ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def figure_planes(log: RunLog, path: Path, title: str) -> Path:
    """Figures 4/5: x-y, y-z, x-z views and the position error of every follower."""
    fig, axes = plt.subplots(2, 2, figsize=(11, 8))
    s = _thin(len(log.t))
    for ax, (a, b) in zip(axes.flat[:3], ((0, 1), (1, 2), (0, 2))):
        ax.plot(log.leader[s, a], log.leader[s, b], "k", lw=2, label="UAV0")
        for i in range(log.n):
            ax.plot(log.xi[s, i, a], log.xi[s, i, b], color=_color(i), lw=1, label=f"UAV{i + 1}")
        ax.set_xlabel(f"{AXES[a]} [m]")
        ax.set_ylabel(f"{AXES[b]} [m]")
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    ax = axes[1, 1]
    err = log.position_error
    for i in range(log.n):
        ax.plot(log.t[s], err[s, i], color=_color(i), label=f"UAV{i + 1}")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("‖ϖᵢ − ϖ₀ − νᵢ‖ [m]")
    ax.set_yscale("log")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def figure_error_bars(metrics_by_ctl: dict[str, dict], path: Path) -> Path:
    """Figure 6: mean and max absolute error per UAV (after 5 s; the whole run if it is shorter), per controller."""
    names = list(metrics_by_ctl)
    short = any(p["mean_abs_err_after_5s_m"] is None for m in metrics_by_ctl.values() for p in m["per_uav"])
    mean_key, max_key = ("mean_abs_err_m", "max_abs_err_m") if short else ("mean_abs_err_after_5s_m",
                                                                          "max_abs_err_after_5s_m")
    n = len(metrics_by_ctl[names[0]]["per_uav"])
    fig, axes = plt.subplots(1, n, figsize=(3.2 * n, 4), squeeze=False)
    width = 0.8 / len(names)
    for i in range(n):
        ax = axes[0, i]
        for j, name in enumerate(names):
            p = metrics_by_ctl[name]["per_uav"][i]
            ax.bar([0 + j * width, 1 + j * width], [p[mean_key], p[max_key]],
                   width, color=_color(j), label=LABELS.get(name, name))
        ax.set_xticks([width * (len(names) - 1) / 2, 1 + width * (len(names) - 1) / 2], ["mean", "max"])
        ax.set_yscale("log")
        ax.set_title(f"UAV{i + 1}")
        ax.set_ylabel("|error| [m]" if short else "|error| after 5 s [m]")
        ax.grid(alpha=0.3, axis="y", which="both")
    axes[0, 0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def figure_funnel(log: RunLog, scn, path: Path) -> Path:
    """Figure 7: every position-error component inside its funnel ±Mρ(t)."""
    spec = FunnelSpec.from_scenario(scn.funnel)
    bound = spec.M * spec.rho(log.t)
    fig, axes = plt.subplots(2, 3, figsize=(12, 6), sharex=True)
    s = _thin(len(log.t))
    for c in range(6):
        ax = axes.flat[c]
        ax.fill_between(log.t[s], -bound[s, c], bound[s, c], color="0.9", label="±Mρ(t)")
        ax.plot(log.t[s], bound[s, c], "k--", lw=0.8)
        ax.plot(log.t[s], -bound[s, c], "k--", lw=0.8)
        for i in range(log.n):
            ax.plot(log.t[s], log.h[s, i, c], color=_color(i), lw=1, label=f"UAV{i + 1}")
        kind = "position [m]" if c < 3 else "velocity [m/s]"
        ax.set_title(f"h_{AXES[c % 3]} {kind}")
        ax.grid(alpha=0.3)
    for ax in axes[1]:
        ax.set_xlabel("t [s]")
    axes[0, 0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def figure_faults(log: RunLog, path: Path) -> Path:
    """Figure 8: the DET observer's estimate f̂ against f + d (what it can see) and f, per follower."""
    fig, axes = plt.subplots(log.n, 3, figsize=(12, 2.2 * log.n), sharex=True, squeeze=False)
    s = _thin(len(log.t))
    for i in range(log.n):
        for c in range(3):
            ax = axes[i, c]
            if log.f_true is not None:
                lumped = log.f_true[:, i, c] + (log.d_true[:, i, c] if log.d_true is not None else 0)
                ax.plot(log.t[s], lumped[s], color="0.6", lw=1.5, label="f + d")
                ax.plot(log.t[s], log.f_true[s, i, c], "k--", lw=1, label="f")
            ax.plot(log.t[s], log.f_hat[s, i, c], color=_color(i), lw=1, label=r"$\hat{f}$")
            if log.detect_time is not None and np.isfinite(log.detect_time[i]):
                ax.axvline(log.detect_time[i], color="r", lw=0.8, ls=":")
            ax.set_ylabel(f"UAV{i + 1} {AXES[c]} [m/s²]", fontsize=8)
            ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=7, loc="upper left")
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def figure_triggers(log: RunLog, path: Path) -> Path:
    """Event-trigger instants per follower, and the detection residual against γ."""
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(10, 5), sharex=True)
    for i in range(log.n):
        times = log.t[log.triggers[:, i]]
        ax1.plot(times, np.full(times.shape, i + 1), "|", color=_color(i), ms=8)
        ax2.plot(log.t, log.residual[:, i], color=_color(i), lw=1, label=f"UAV{i + 1}")
    ax1.set_yticks(range(1, log.n + 1))
    ax1.set_ylabel("UAV")
    fractions = ", ".join(f"{f:.0%}" for f in log.triggers.mean(axis=0))
    ax1.set_title(f"observer events (23); fraction of samples: {fractions}")
    if np.isfinite(log.gamma):
        ax2.axhline(log.gamma, color="k", ls="--", lw=1, label="γ")
    ax2.set_yscale("log")
    ax2.set_ylabel("‖z‖ (15)")
    ax2.set_xlabel("t [s]")
    ax2.legend(fontsize=7, ncol=5)
    ax2.grid(alpha=0.3, which="both")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_figures(run_logs: dict[str, RunLog], scn, out_dir, metrics: dict | None = None) -> list[Path]:
    """All figures for the controllers in ``run_logs``; ``metrics`` (controller → DESIGN §7 dict) for Figure 6."""
    from mavform.metrics import controller_metrics

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    if "proposed" in run_logs:
        log = run_logs["proposed"]
        paths.append(figure_trajectories_3d(log, out / "fig3_trajectories_3d.png", "proposed (26): 3-D trajectories"))
        paths.append(figure_planes(log, out / "fig4_proposed.png", LABELS["proposed"]))
        paths.append(figure_funnel(log, scn, out / "fig7_funnel.png"))
        paths.append(figure_faults(log, out / "fig8_faults.png"))
        paths.append(figure_triggers(log, out / "fig_triggers.png"))
    for name in ("baseline_hinf", "baseline_hinf_matched"):
        if name in run_logs:
            tag = "fig5_baseline.png" if name == "baseline_hinf" else "fig5b_baseline_matched.png"
            paths.append(figure_planes(run_logs[name], out / tag, LABELS[name]))
    if metrics is None:
        metrics = {name: controller_metrics(log, scn) for name, log in run_logs.items()}
    paths.append(figure_error_bars(metrics, out / "fig6_error_bars.png"))
    return paths
