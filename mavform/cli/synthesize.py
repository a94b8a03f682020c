"""``mavform synthesize``: the gains (the LMIs, cvxpy + Clarabel) and their independent verification."""

from __future__ import annotations

import argparse
import time

from mavform.cli.options import add_command, add_scenario_options, load_inputs
from mavform.gainsfile import write_gains


def add_parser(sub) -> None:
    p = add_command(sub, "synthesize", help="synthesize and verify the gains (cvxpy + Clarabel)",
                    description="Solve the sound LMI synthesis for K1, K2, L, G on the scenario's graph, report "
                                "the printed Theorem 3 LMI's infeasibility, verify everything independently.")
    add_scenario_options(p)
    p.add_argument("--json", metavar="OUT", default=None, help="write gains.json (DESIGN §9) here")
    p.set_defaults(func=run)


def run(ns: argparse.Namespace) -> int:
    from mavform.core import synthesis   # cvxpy is loaded only by the commands that solve

    scn = load_inputs(ns).scn
    t0 = time.perf_counter()
    gains = synthesis.synthesize_for_scenario(scn, printed=True)   # this command reports the printed LMI's verdict
    print(synthesis.format_report(gains))
    print(f"total (synthesis + verification): {time.perf_counter() - t0:.2f} s")
    if ns.json:
        write_gains(gains, ns.json)
        print(f"wrote {ns.json}")
    return 0
