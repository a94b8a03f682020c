"""``mavform demo``: the SITL fleet and the supervisor on loopback in ONE event loop, then the run folder.

The fleet (``sitl.fleet.Fleet``) sends its supervisor link to one ephemeral supervisor port (demultiplexed by
sysid) and its GCS link to the GCS address (default 127.0.0.1:14550, so QGroundControl or MAVProxy can watch);
the supervisor sends its STATUSTEXT / NAMED_VALUE_FLOAT there too. While it flies, the status block of
:mod:`mavform.cli.live` is refreshed in place on a terminal, printed every few seconds otherwise. After
``duration_s`` of formation time the run folder gets ``supervisor.tlog``, ``metrics.json`` (DESIGN §7, computed
from the tlog) and the figures of ``mavform.report``.
"""

from __future__ import annotations

import argparse
import asyncio
import sys
import time
from pathlib import Path

from mavform.cli.live import (StatusDisplay, is_tty, print_summary, routed_logs, run_with_status,
                              supervisor_run_folder)
from mavform.cli.options import (add_command, add_gains_option, add_gcs_option, add_run_folder_options,
                                 add_scenario_options, load_inputs, positive_float)
from mavform.cli.runfolder import SUPERVISOR_TLOG, new_run_dir
from mavform.link.ports import DEFAULT_GCS, Address, format_host_port
from mavform.supervisor import SUPERVISOR_SYSID, Supervisor, SupervisorOptions
from sitl.fleet import Fleet, FleetOptions


def add_parser(sub) -> None:
    p = add_command(sub, "demo", help="fleet + supervisor on loopback flying a scenario (default: the paper's); "
                                      "writes a run folder",
                    description=lambda scn: (
                        f"Start the SITL fleet of scenario {scn.name!r} (leader + {scn.n_followers} followers) and "
                        f"the supervisor on loopback, fly the scenario for {scn.duration_s:g} s with a live status "
                        "line per vehicle, then write the run folder (tlog, metrics.json, figures). Finishes by "
                        "itself."))
    add_scenario_options(p)
    add_gains_option(p)
    add_run_folder_options(p, contents="the tlog, metrics.json and the figures",
                           duration_help=lambda scn: f"formation time to fly, s (default: the scenario's, "
                                                     f"{scn.duration_s:g} s)")
    p.add_argument("--speedup", type=positive_float, default="1", metavar="K",
                   help="run the simulation clock K times faster than the wall clock")
    p.add_argument("--lockstep", action="store_true",
                   help="advance the fleet only when the supervisor has answered each sample "
                        "(deterministic; as fast as the machine allows)")
    add_gcs_option(p, help="GCS address the fleet and the supervisor also send to")
    p.add_argument("--signing-key", metavar="FILE", default=None,
                   help="MAVLink 2 signing key (mavform keygen) for the fleet and the supervisor (docs/security.md)")
    p.set_defaults(func=run)


async def fly(scn, gains, out_dir: Path, *, speedup: float = 1.0, lockstep: bool = False,
              duration_s: float | None = None, gcs_addr: Address = DEFAULT_GCS, stream=sys.stdout,
              quiet: bool = False, signing_key=None) -> Supervisor:
    """Fly the scenario over MAVLink on loopback; returns the supervisor (its tlog is in ``out_dir``)."""
    duration = scn.duration_s if duration_s is None else duration_s
    set_timeout_s = 0.010 if lockstep else min(0.010, 0.5 * scn.dt_s / speedup)
    opts = SupervisorOptions(base_port=0, shared_port=True, gcs_addr=gcs_addr, sysid=SUPERVISOR_SYSID,
                             hold_on_exit=True, set_timeout_s=set_timeout_s)
    out_dir.mkdir(parents=True, exist_ok=True)
    async with Supervisor(scn, gains, opts, tlog_path=out_dir / SUPERVISOR_TLOG, duration_s=duration,
                          signing_key=signing_key) as sup:
        fopts = FleetOptions(gcs_addr=gcs_addr, gcs_base_port=0, sup_base_port=0,
                             sup_target_base_port=sup.ports[0], sup_single_port=True, speedup=speedup,
                             lockstep=lockstep, lockstep_timeout_s=0.25,
                             signing_key=None if signing_key is None else str(signing_key))
        with routed_logs(not quiet and is_tty(stream)) as logs:
            display = None if quiet else StatusDisplay(stream, logs)
            async with Fleet(scn, fopts) as fleet:
                await run_with_status(sup, display, fleet)
    return sup


def run(ns: argparse.Namespace) -> int:
    inputs = load_inputs(ns)
    scn, gains = inputs.scn, inputs.gains()
    out = Path(ns.out) if ns.out else new_run_dir("demo")
    out.mkdir(parents=True, exist_ok=True)
    print(f"mavform demo: {scn.name}, {scn.n_followers} followers, {scn.duration_s:g} s, "
          f"{'lockstep' if ns.lockstep else f'speedup {ns.speedup:g}'}; GCS {format_host_port(ns.gcs)}; "
          f"run folder {out}")
    t0 = time.perf_counter()
    try:
        sup = asyncio.run(fly(scn, gains, out, speedup=ns.speedup, lockstep=ns.lockstep, signing_key=ns.signing_key,
                              duration_s=scn.duration_s, gcs_addr=ns.gcs))
    except KeyboardInterrupt:
        print("mavform demo: interrupted (the tlog is in the run folder)", file=sys.stderr)
        return 130
    wall = time.perf_counter() - t0
    doc = supervisor_run_folder(out, scn, sup=sup, sysid=SUPERVISOR_SYSID, gains_source=gains.source,
                                extra={"departures": inputs.departures, "wall_time_s": wall,
                                       "speedup": ns.speedup, "lockstep": ns.lockstep},
                                figures=not ns.no_figures)
    print_summary(doc, out, wall)
    return 0
