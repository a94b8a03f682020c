"""``mavform reproduce``: the paper's Section 5 offline (no sockets), the proposed law and both H∞ baselines."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from mavform.cli.options import (add_command, add_gains_option, add_run_folder_options, add_scenario_options,
                                 load_inputs)
from mavform.cli.runfolder import GAINS_JSON, METRICS_JSON, new_run_dir, summary_table, write_run_folder
from mavform.gainsfile import write_gains
from mavform.reproduce import simulate

VARIANTS = ("proposed", "baseline_hinf", "baseline_hinf_matched")


def add_parser(sub) -> None:
    p = add_command(sub, "reproduce", help="the paper's Section 5 offline: proposed vs traditional H∞",
                    description="Fly the scenario with no network for the proposed law (26) and the traditional "
                                "H∞ law (50) (paper gains and matched gains); write metrics.json and figures.")
    add_scenario_options(p)
    add_gains_option(p)
    add_run_folder_options(p, contents="metrics.json, gains.json and the figures",
                           duration_help="time to simulate, s (default: the scenario's, 40 s)")
    p.set_defaults(func=run)


def run(ns: argparse.Namespace) -> int:
    inputs = load_inputs(ns)
    scn, gains = inputs.scn, inputs.gains()
    out = Path(ns.out) if ns.out else new_run_dir("reproduce")
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    logs = {variant: simulate(scn, gains, variant) for variant in VARIANTS}
    t_sim = time.perf_counter() - t0
    doc = write_run_folder(out, scn, logs, gains_source=gains.source, extra={"departures": inputs.departures},
                           figures=not ns.no_figures)
    write_gains(gains, out / GAINS_JSON)
    figures = doc.get("figures", [])
    print(summary_table(doc["controllers"]))
    print(f"\nsimulated 3 × {scn.duration_s:.0f} s in {t_sim:.2f} s; wrote {out / METRICS_JSON}"
          f"{f' and {len(figures)} figures' if figures else ''}")
    return 0
