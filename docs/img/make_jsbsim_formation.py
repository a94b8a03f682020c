#!/usr/bin/env python3
"""Regenerate docs/img/jsbsim_formation.png (docs/jsbsim.md, "The formation on the Cub"): the 1 + 4 formation
flown over UDP in lockstep through PX4's attitude interface on the JSBSim J3Cub (``scenarios/jsbsim-cub.toml``)
beside the realistic point mass (``scenarios/paper-realistic.toml``), each from its supervisor's tlog.

Each row: the plan view, the position error of every follower, and the largest error component over its funnel
bound, max_c |h_c| / M ρ_c(t) (below 1: inside the funnel the supervisor flew; the envelope-derived funnel of
each airframe, so the two rows compare how much of its funnel each formation uses).

    python docs/img/make_jsbsim_formation.py [--keep DIR]   # about a minute; --keep keeps the run folders
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from mavform.report_style import follower_colors  # noqa: E402
from mavform.scenario import load_scenario  # noqa: E402
from mavform.supervisor import read_runlog  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
CASES = (("JSBSim J3Cub (6-DOF), 25 m/s", ROOT / "scenarios" / "jsbsim-cub.toml"),
         ("realistic point mass (Skywalker), 16 m/s", ROOT / "scenarios" / "paper-realistic.toml"))


def fly(scenario: Path, out: Path):
    """A lockstep demo of ``scenario`` (its own airframe and output) into ``out``; its RunLog."""
    subprocess.run([sys.executable, "-m", "mavform.cli", "demo", "--lockstep", "--no-figures", "--scenario",
                    str(scenario), "--out", str(out)], check=True, stdout=subprocess.DEVNULL)
    return read_runlog(out / "supervisor.tlog", load_scenario(scenario))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--keep", type=Path, help="fly into DIR/<case> and keep the run folders")
    parser.add_argument("--out", type=Path, default=Path(__file__).with_name("jsbsim_formation.png"))
    ns = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        base = ns.keep or Path(tmp)
        logs = [(title, fly(scn, base / scn.stem)) for title, scn in CASES]
    fig, axes = plt.subplots(2, 3, figsize=(13.5, 7.6), gridspec_kw={"width_ratios": (1.0, 1.2, 1.2)})
    for row, (title, log) in zip(axes, logs):
        colors = follower_colors(log.n)
        ax = row[0]
        ax.plot(log.leader[:, 0], log.leader[:, 1], "k", lw=2, label="leader")
        for i in range(log.n):
            ax.plot(log.xi[:, i, 0], log.xi[:, i, 1], color=colors[i], lw=1, label=f"UAV {i + 1}")
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("x (east) [m]")
        ax.set_ylabel("y (north) [m]")
        ax.set_title(f"{title}: plan view", fontsize=9)
        ax.grid(alpha=0.3)
        ax = row[1]
        err = log.position_error
        for i in range(log.n):
            ax.semilogy(log.t, np.maximum(err[:, i], 1e-3), color=colors[i], lw=1)
        ax.set_xlabel("t [s]")
        ax.set_ylabel("‖ϖᵢ − ϖ₀ − νᵢ‖ [m]")
        ax.set_title("position error", fontsize=9)
        ax.grid(alpha=0.3, which="both")
        ax = row[2]
        with np.errstate(invalid="ignore", divide="ignore"):
            used = np.nanmax(np.abs(log.h) / log.bound, axis=2)
        for i in range(log.n):
            ax.plot(log.t, used[:, i], color=colors[i], lw=1)
        ax.axhline(1.0, color="k", ls="--", lw=0.8)
        ax.set_ylim(0.0, 1.1)
        ax.set_xlabel("t [s]")
        ax.set_ylabel("max_c |h_c| / Mρ_c(t)")
        ax.set_title("share of the funnel used (1: its edge)", fontsize=9)
        ax.grid(alpha=0.3)
    handles, labels = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=len(labels), fontsize=8, frameon=False)
    fig.suptitle("1 + 4 over MAVLink in lockstep, px4-attitude: the paper's faults at 10, 15 and 20 s", fontsize=11)
    fig.tight_layout(rect=(0.0, 0.04, 1.0, 1.0))
    fig.savefig(ns.out, dpi=110)
    print(f"wrote {ns.out}")


if __name__ == "__main__":
    main()
