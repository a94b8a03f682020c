#!/usr/bin/env python3
"""Regenerate docs/img/section5.png (the README picture) from the offline reproduction."""

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from mavform.core.ppc import FunnelSpec  # noqa: E402
from mavform.gains_default import default_gains  # noqa: E402
from mavform.reproduce import simulate  # noqa: E402
from mavform.scenario import load_scenario  # noqa: E402


def main() -> None:
    scn = load_scenario()
    gains = default_gains(scn)
    log = simulate(scn, gains, "proposed")
    base = simulate(scn, gains, "baseline_hinf")
    fig = plt.figure(figsize=(11, 4.2))
    ax = fig.add_subplot(1, 3, 1, projection="3d")
    ax.plot(*log.leader[::5, :3].T, "k", lw=2, label="leader")
    for i in range(log.n):
        ax.plot(*log.xi[::5, i, :3].T, lw=1, label=f"UAV{i + 1}")
    ax.set_title("Section 5 spiral, proposed law (26)", fontsize=9)
    ax.legend(fontsize=7)
    ax.tick_params(labelsize=6)
    ax = fig.add_subplot(1, 3, 2)
    spec = FunnelSpec.from_scenario(scn.funnel)
    bound = spec.M * spec.rho(log.t)
    ax.fill_between(log.t, -bound[:, 0], bound[:, 0], color="0.9", label="funnel ±Mρ(t)")
    for i in range(log.n):
        ax.plot(log.t, log.h[:, i, 0], lw=1, label=f"UAV{i + 1}")
    ax.set_ylim(-10, 10)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("x error [m]")
    ax.set_title("errors inside the funnel", fontsize=9)
    ax.legend(fontsize=7)
    ax = fig.add_subplot(1, 3, 3)
    ax.semilogy(log.t, log.position_error.max(1), label="proposed (26)")
    ax.semilogy(base.t, base.position_error.max(1), label="traditional H∞ (50)")
    for ev, c in zip(scn.faults, "rgb"):
        ax.axvline(ev.onset_s, color=c, ls=":", lw=1)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("worst follower error [m]")
    ax.set_title("faults at 10, 15, 20 s", fontsize=9)
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3, which="both")
    fig.tight_layout()
    fig.savefig(Path(__file__).with_suffix(".png").with_name("section5.png"), dpi=90)


if __name__ == "__main__":
    main()
