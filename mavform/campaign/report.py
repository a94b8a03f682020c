"""The campaign report: ``DIR/report.md`` and its figures (issue 13, docs/campaigns.md). I/O at the edge; the only
campaign module that imports matplotlib (headless, Agg), and only when a report is written.

Figures: detection-delay CDFs per fault kind (proposed law), error CDFs per controller, and the three rates with
their Wilson 95 % intervals per controller. Axes are labelled with units; legends sit outside the axes, so they
never cover data. The numbers come from :func:`mavform.campaign.summary.summarise`.
"""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from mavform.campaign.stats import distribution, ecdf  # noqa: E402
from mavform.campaign.store import CampaignDir  # noqa: E402
from mavform.campaign.summary import FOLLOWER_METRICS, RUN_METRICS, follower_error, summarise  # noqa: E402
from mavform.report_style import CONTROLLER_COLORS, LABELS  # noqa: E402

REPORT_MD = "report.md"
FIG_DELAY, FIG_ERROR, FIG_RATES = "delay_cdf.png", "error_cdf.png", "rates.png"
DPI = 110
RATES = (("false_alarms", "false alarms\nper follower-run"), ("funnel_violation_runs", "runs with a\nfunnel violation"),
         ("missed_detections", "missed detections\nper fault"))


def _fmt(x, digits: int = 3) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "–"
    return f"{x:.{digits}g}" if abs(x) < 1000 else f"{x:.0f}"


def _rate(w: dict) -> str:
    if not w["n"]:
        return "– (0)"
    return f"{w['k']} / {w['n']} = {100 * w['rate']:.2f} % ({100 * w['lo']:.2f} … {100 * w['hi']:.2f})"


def _label(c: str) -> str:
    return LABELS.get(c, c)


def _cdf_axes(ax, xlabel: str, ylabel: str, title: str) -> None:
    ax.set_xscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_ylim(0, 1.02)
    ax.set_title(title)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), frameon=False)


def _step(ax, values, floor: float, **kw) -> None:
    x, y = ecdf(values)
    if x.size:
        ax.step(np.maximum(x, floor), y, where="post", **kw)


def figure_delay(summary: dict, path: Path) -> None:
    kinds = summary["controllers"]["proposed"]["delay_by_kind"]
    fig, ax = plt.subplots(figsize=(8.5, 4.5), layout="constrained")
    colors = plt.get_cmap("tab10")(np.arange(len(kinds)))
    for color, (kind, delays) in zip(colors, kinds.items()):
        _step(ax, delays, 1e-3, color=color, label=f"{kind} (n = {len(delays)})")
    for limit, text in ((0.5, "step limit 0.5 s"), (1.5, "other kinds 1.5 s")):
        ax.axvline(limit, color="0.5", ls=":", lw=1)
        ax.text(limit, 1.03, text, color="0.4", fontsize=8, ha="center", va="bottom",
                transform=ax.get_xaxis_transform())         # above the axes: never over a curve
    _cdf_axes(ax, "detection delay after onset [s] (log)", "fraction of detected faults",
              "Detection delay per fault kind — proposed law, first fault of each follower\n")
    fig.savefig(path, dpi=DPI)
    plt.close(fig)


def figure_error(summary: dict, path: Path, late: bool) -> None:
    fig, ax = plt.subplots(figsize=(8.5, 4.5), layout="constrained")
    for c, s in summary["controllers"].items():
        _step(ax, s["errors_m"], 1e-4, color=CONTROLLER_COLORS.get(c), label=f"{_label(c)} (n = {len(s['errors_m'])})")
    what = "max position error after 5 s" if late else "max position error over the run"
    _cdf_axes(ax, f"{what} per follower [m] (log)", "fraction of follower-runs", f"Error CDF per controller: {what}")
    fig.savefig(path, dpi=DPI)
    plt.close(fig)


def figure_rates(summary: dict, path: Path) -> None:
    controllers = list(summary["controllers"])
    fig, ax = plt.subplots(figsize=(8.5, 4.2), layout="constrained")
    width = 0.8 / max(len(controllers), 1)
    for k, c in enumerate(controllers):
        rates = [summary["controllers"][c][key] for key, _ in RATES]
        y = np.array([100 * (w["rate"] or 0.0) for w in rates])
        err = np.array([[100 * (w["rate"] - w["lo"]) if w["n"] else 0.0 for w in rates],
                        [100 * (w["hi"] - w["rate"]) if w["n"] else 0.0 for w in rates]])
        bars = ax.bar(np.arange(len(RATES)) + (k - (len(controllers) - 1) / 2) * width, y, width, yerr=err,
                      capsize=3, color=CONTROLLER_COLORS.get(c), label=_label(c))
        ax.bar_label(bars, [f"{v:.3g} %" for v in y], padding=2, fontsize=8)
    ax.set_xticks(np.arange(len(RATES)), [text for _, text in RATES])
    ax.set_ylabel("rate [%] (whiskers: Wilson 95 % interval)")
    ax.set_title("Rates per controller")
    ax.grid(True, axis="y", alpha=0.3)
    ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), frameon=False)
    fig.savefig(path, dpi=DPI)
    plt.close(fig)


def _distribution_rows(name: str, unit: str, d: dict, controller: str) -> str:
    return (f"| {_label(controller)} | {name} [{unit}] | {d['count']} | {_fmt(d['p50'])} | {_fmt(d['p95'])} | "
            f"{_fmt(d['p99'])} | {_fmt(d['max'])} |")


def markdown(summary: dict, state: dict, root: Path) -> str:
    per = summary["controllers"]
    lines = [f"# Campaign report: family {state['family']!r}", "",
             f"{summary['runs']} runs (draws {state['seed']} … {state['seed'] + state['runs'] - 1} of "
             f"`{state['family_file']}`), controllers {', '.join(per)}. Runs failed: "
             f"{_rate(summary['runs_failed'])}. Wall time per run (all controllers, synthesis included): p50 "
             f"{_fmt(summary['wall_s']['p50'])} s, max {_fmt(summary['wall_s']['max'])} s.", "",
             "## Rates (Wilson 95 % intervals)", "",
             "| controller | false alarms per follower-run | runs with a funnel violation "
             "| missed detections per fault |",
             "|---|---|---|---|"]
    lines += [f"| {_label(c)} | {_rate(s['false_alarms'])} | {_rate(s['funnel_violation_runs'])} | "
              f"{_rate(s['missed_detections'])} |" for c, s in per.items()]
    lines += ["", f"![rates]({FIG_RATES})", "", "## Distributions", "",
              "| controller | metric | count | p50 | p95 | p99 | max |", "|---|---|---|---|---|---|---|"]
    for c, s in per.items():
        lines += [_distribution_rows(m, u, s["follower_metrics"][m], c) for m, u in FOLLOWER_METRICS]
        lines += [_distribution_rows(m, u, s["run_metrics"][m], c) for m, u in RUN_METRICS]
        lines.append(_distribution_rows("detect_delay_s", "s", s["detect_delay_s"], c))
    lines.append(_distribution_rows("wall_s per run", "s", summary["wall_s"], "all"))
    lines += ["", "Follower metrics are per follower-run, run metrics per run (DESIGN §7).", "",
              "## Detection delay per fault kind (proposed law)", "",
              "| kind | detected | missed (95 %) | p50 [s] | p95 [s] | p99 [s] | max [s] |",
              "|---|---|---|---|---|---|---|"]
    if "proposed" in per:
        for kind, delays in per["proposed"]["delay_by_kind"].items():
            d = distribution(delays)
            lines.append(f"| {kind} | {d['count']} | {_rate(per['proposed']['missed_by_kind'][kind])} | "
                         f"{_fmt(d['p50'])} | {_fmt(d['p95'])} | {_fmt(d['p99'])} | {_fmt(d['max'])} |")
    lines += ["", f"![detection delay]({FIG_DELAY})", "", "## Error per controller", "", f"![error]({FIG_ERROR})", "",
              "## Proposed vs baseline", "",
              "A run is won when the proposed law's worst follower error is smaller than the baseline's.", "",
              "| baseline | proposed wins | ties |", "|---|---|---|"]
    lines += [f"| {_label(b)} | {_rate(w)} | {w['ties']} |" for b, w in summary["win_rate"].items()]
    others = [c for c in per if c != "proposed"]
    header = ["run", "seed", "proposed error [m]", *(f"{_label(c)} [m]" for c in others), "N", "graph", "Γ",
              "max Σδ", "violations", "false alarms", "re-run"]
    lines += ["", f"## The {len(summary['worst'])} worst draws (proposed law's worst follower error)", "",
              "| " + " | ".join(header) + " |", "|---" * len(header) + "|"]
    for w in summary["worst"]:
        scenario = root / "scenarios" / f"{w['run_id']}.toml"
        cells = [w["run_id"], w["seed"], _fmt(w["error_m"]), *(_fmt(w.get(c)) for c in others), w["n_followers"],
                 w["graph"], _fmt(w["gamma_gain"]), _fmt(w["total_loss_max"]), w["funnel_violations"],
                 w["false_alarms"], f"`mavform reproduce --scenario {scenario} --out runs/{w['run_id']}`"]
        lines.append("| " + " | ".join(map(str, cells)) + " |")
    if summary["errors"]:
        lines += ["", "## Runs that failed", ""] + [f"- run {e['run']}: {e['error']}" for e in summary["errors"][:50]]
    return "\n".join(lines) + "\n"


def write_report(cdir: CampaignDir, table, state: dict) -> Path:
    """report.md and the figures in the campaign folder, from its consolidated ``table``; returns the report."""
    rows = table.to_pylist()
    summary = summarise(rows, state["controllers"])
    late = any(r.get("max_abs_err_after_5s_m") is not None for r in rows)
    if any(follower_error(r) is not None for r in rows):
        figure_error(summary, cdir.root / FIG_ERROR, late)
        figure_rates(summary, cdir.root / FIG_RATES)
        if "proposed" in summary["controllers"]:
            figure_delay(summary, cdir.root / FIG_DELAY)
    path = cdir.root / REPORT_MD
    path.write_text(markdown(summary, state, cdir.root))
    return path
