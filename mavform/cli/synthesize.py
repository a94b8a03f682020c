"""``mavform synthesize``: the gains (the LMIs, cvxpy + Clarabel) and their independent verification.

It always solves (this is the command that shows the synthesis), and records the result in the gains cache
(:mod:`mavform.gaincache`) unless ``--no-cache``, so the next ``reproduce``, ``supervise`` or ``demo`` of the
scenario starts without solving.
"""

from __future__ import annotations

import argparse
import os
import time

from mavform.cli.options import CACHE_HELP, add_command, add_scenario_options, check_observer_interval, load_inputs
from mavform.errors import MavformError
from mavform.gains_default import store_synthesized, synthesize
from mavform.gainsfile import write_gains


def add_parser(sub) -> None:
    p = add_command(sub, "synthesize", help="synthesize and verify the gains (cvxpy + Clarabel)",
                    description="Solve the sound LMI synthesis for K1, K2, L, G on the scenario's graph, report "
                                "the printed Theorem 3 LMI's infeasibility, verify everything independently. "
                                "Always solves; the result goes into the gains cache, so the other commands "
                                f"need not solve again ({CACHE_HELP}).")
    add_scenario_options(p)
    p.add_argument("--json", metavar="OUT", default=None, help="write gains.json (DESIGN §9) here")
    p.add_argument("--no-cache", action="store_true", help="do not record the result in the gains cache")
    p.set_defaults(func=run)


def run(ns: argparse.Namespace) -> int:
    from mavform.core.synthesis import format_report   # cvxpy is loaded only by the commands that solve

    scn = load_inputs(ns).scn
    if ns.json:                                        # before seconds of solving, not after them
        folder = os.path.dirname(os.path.abspath(ns.json))
        if not os.path.isdir(folder):
            raise MavformError(f"--json {ns.json}: no such folder {folder}")
        if not os.access(folder, os.W_OK):
            raise MavformError(f"--json {ns.json}: the folder {folder} is not writable")
    t0 = time.perf_counter()
    gains = synthesize(scn, printed=True)             # this command reports the printed LMI's verdict
    print(format_report(gains))
    check_observer_interval(scn, gains, "synthesize")
    print(f"total (synthesis + verification): {time.perf_counter() - t0:.2f} s")
    if not ns.no_cache:
        store_synthesized(scn, gains)
    if ns.json:
        write_gains(gains, ns.json)
        print(f"wrote {ns.json}")
    return 0
