"""``mavform demo``: the SITL fleet and the supervisor on loopback in ONE event loop, then the run folder.

The fleet (``sitl.fleet.Fleet``) sends its supervisor link to one ephemeral supervisor port (demultiplexed by
sysid) and its GCS link to the GCS address (default 127.0.0.1:14550, so QGroundControl or MAVProxy can watch);
the supervisor sends its STATUSTEXT / NAMED_VALUE_FLOAT there too. While it flies, the status block of
:mod:`mavform.cli.live` is refreshed in place on a terminal, printed every few seconds otherwise. After
``duration_s`` of formation time — or at Ctrl-C / SIGTERM, the same clean stop (followers hold, exit 130 after
Ctrl-C, 0 after SIGTERM: :class:`mavform.cli.live.StopSignals`) — a fresh run folder (a non-empty ``--out`` is
never overwritten) gets ``supervisor.tlog``, ``metrics.json`` (DESIGN §7, computed
from the tlog) and the figures of ``mavform.report``.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING

from mavform.cli.live import (StatusDisplay, StopSignals, is_tty, print_summary, routed_logs, run_with_status,
                              supervisor_run_folder)
from mavform.cli.options import (LAG_HELP, REAL_TIME_LAG_MS, add_command, add_gains_option, add_gcs_option,
                                 add_output_options, add_run_folder_options, add_scenario_options, lag_ms,
                                 positive_float, resolve_output)
from mavform.cli.runfolder import SUPERVISOR_TLOG, claim_run_dir
from mavform.hostnames import warn_unresolved
from mavform.keyfile import check_key
from mavform.link.ports import DEFAULT_GCS, Address, format_host_port
from mavform.supervisor import Supervisor, SupervisorOptions

if TYPE_CHECKING:
    from sitl.fleet import Fleet

# The fleet (sitl/) is imported where the demo flies, not here: `mavform supervise` and the other commands load
# this module for their parser and must not pay for it (≈ 0.1 s of the supervisor's start, issue 12).


def add_parser(sub) -> None:
    p = add_command(sub, "demo", help="fleet + supervisor on loopback flying a scenario (default: the paper's); "
                                      "writes a run folder",
                    description=lambda scn: (
                        f"Start the SITL fleet of scenario {scn.name!r} (leader + {scn.n_followers} followers) and "
                        f"the supervisor on loopback, fly the scenario for {scn.duration_s:g} s with a live status "
                        "line per vehicle, then write the run folder (tlog, metrics.json, figures). Finishes by "
                        "itself; Ctrl-C or SIGTERM stops it cleanly (followers hold, the run folder is written; "
                        "exit 130 after Ctrl-C, 0 after SIGTERM)."))
    add_scenario_options(p)
    add_gains_option(p)
    add_run_folder_options(p, contents="the tlog, metrics.json and the figures", never_overwrite=True,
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
    p.add_argument("--estimator-lag", type=lag_ms, default=None, metavar="MS",
                   help=f"{LAG_HELP} (default: 0 with --lockstep, where nothing is late, else "
                        f"{REAL_TIME_LAG_MS:g})")
    add_output_options(p, airframe=True)
    p.set_defaults(func=run)


async def fly(scn, gains, out_dir: Path, *, speedup: float = 1.0, lockstep: bool = False,
              duration_s: float | None = None, gcs_addr: Address = DEFAULT_GCS, stream=sys.stdout,
              quiet: bool = False, signing_key=None, stop: StopSignals | None = None,
              estimator_lag_ms: float | None = None, output: str | None = None,
              airframe: str | None = None) -> Supervisor:
    """Fly the scenario over MAVLink on loopback; returns the supervisor (its tlog is in ``out_dir``).

    ``stop``: the stop signals to install in the loop (Ctrl-C / SIGTERM end the flight cleanly). However the
    flight ends, the supervisor is closed BEFORE the fleet — its hold command (LOITER) reaches followers that are
    still simulated, and the fleet runs until they have taken it (at most :data:`HOLD_WAIT_S` wall seconds).
    ``output`` / ``airframe``: :func:`mavform.cli.options.resolve_output` (the fleet's autopilot profile follows
    the output: ArduPlanes for ``ardupilot-*``)."""
    from sitl.fleet import Fleet, FleetOptions

    duration = scn.duration_s if duration_s is None else duration_s
    set_timeout_s = 0.010 if lockstep else min(0.010, 0.5 * scn.dt_s / speedup)
    if estimator_lag_ms is None:
        estimator_lag_ms = 0.0 if lockstep else REAL_TIME_LAG_MS
    output, airframe, autopilot = resolve_output(scn, output, airframe)
    opts = SupervisorOptions(base_port=0, shared_port=True, gcs_addr=gcs_addr,
                             hold_on_exit=True, set_timeout_s=set_timeout_s, estimator_lag_ms=estimator_lag_ms,
                             output=output, lockstep=lockstep)
    out_dir.mkdir(parents=True, exist_ok=True)
    sup = Supervisor(scn, gains, opts, tlog_path=out_dir / SUPERVISOR_TLOG, duration_s=duration,
                     signing_key=signing_key)
    async with contextlib.AsyncExitStack() as fleet_stack:
        async with sup:
            if stop is not None:
                stop.install(asyncio.get_running_loop(), sup)
            fopts = FleetOptions(gcs_addr=gcs_addr, gcs_base_port=0, sup_base_port=0,
                                 sup_target_base_port=sup.ports[0], sup_single_port=True, speedup=speedup,
                                 lockstep=lockstep, lockstep_timeout_s=0.25, autopilot=autopilot,
                                 airframe=airframe,
                                 signing_key=None if signing_key is None else str(signing_key))
            fleet = await fleet_stack.enter_async_context(Fleet(scn, fopts))
            with routed_logs(not quiet and is_tty(stream), plain=not quiet and not is_tty(stream)) as logs:
                display = None if quiet else StatusDisplay(stream, logs)
                await run_with_status(sup, display, fleet)
            sup.airframe_events = {"stalls": fleet.stats.stalls, "overbanks": fleet.stats.overbanks}
        # the supervisor is closed (holds sent, tlog closed); the fleet is still running: let the holds land
        await _followers_took_the_hold(sup, fleet)
    return sup


HOLD_WAIT_S = 1.0


async def _followers_took_the_hold(sup: Supervisor, fleet: Fleet) -> None:
    """Wait (bounded) until no follower the supervisor flew is still in OFFBOARD in the fleet."""
    from sitl.autopilot import Mode

    if sup.t_s is None or not sup.options.hold_on_exit:
        return
    with contextlib.suppress(TimeoutError):
        async with asyncio.timeout(HOLD_WAIT_S):
            while any(v.mode is Mode.OFFBOARD for v in fleet.model.vehicles[1:]):
                await asyncio.sleep(0.005)


def run(ns: argparse.Namespace) -> int:
    from sitl.airframes import JSBSIM_PREFIX, check_airframe
    from sitl.jsbsim_airframe import load_jsbsim

    stop = StopSignals("demo")
    loaded = stop.load(ns)
    if loaded is None:
        return stop.exit_status()
    inputs, gains = loaded
    scn = inputs.scn
    output, airframe, _ = resolve_output(scn, ns.output, ns.airframe)
    check_airframe(airframe)             # these refused before the run folder is made
    if airframe.startswith(JSBSIM_PREFIX):
        load_jsbsim()
    if ns.signing_key is not None:
        check_key(ns.signing_key)
    out, note = claim_run_dir(ns.out, "demo")
    if note:
        print(f"mavform demo: {note}", file=sys.stderr, flush=True)
    print(f"mavform demo: {scn.name}, {scn.n_followers} followers, {scn.duration_s:g} s, "
          f"{'lockstep' if ns.lockstep else f'speedup {ns.speedup:g}'}"
          f"{'' if (output, airframe) == ('accel', 'ideal') else f', output {output} on the {airframe} airframe'}; "
          f"GCS {format_host_port(ns.gcs)}; "
          f"run folder {out}", flush=True)
    warn_unresolved("mavform demo", (("--gcs", ns.gcs[0]),))
    t0 = time.perf_counter()
    sup = None
    with stop.outside_loop():
        sup = stop.run_loop(fly(scn, gains, out, speedup=ns.speedup, lockstep=ns.lockstep,
                                signing_key=ns.signing_key, duration_s=scn.duration_s, gcs_addr=ns.gcs,
                                stop=stop, estimator_lag_ms=ns.estimator_lag, output=ns.output,
                                airframe=ns.airframe))
        if sup is None or sup.t_s is None:
            print(f"mavform demo: stopped before the formation started; tlog in {out}", file=sys.stderr)
            return stop.exit_status()
        wall = time.perf_counter() - t0
        doc = supervisor_run_folder(out, sup.machine.scn, sup=sup,      # the designed scenario
                                    sysid=sup.machine.options.sysid,
                                    gains_source=sup.machine.gains.source,
                                    extra={"departures": inputs.departures, "wall_time_s": wall,
                                           "speedup": ns.speedup, "lockstep": ns.lockstep,
                                           "interrupted": stop.stopped,
                                           **dict(zip(("output", "airframe", "autopilot"),
                                                      resolve_output(scn, ns.output, ns.airframe))),
                                           "saturated_ticks": sup.counters.saturated_ticks,
                                           "design": (sup.machine.design.as_dict()
                                                      if sup.machine.design else "paper"),
                                           **getattr(sup, "airframe_events", {})},
                                    figures=not ns.no_figures)
    print_summary(doc, out, wall)
    return stop.exit_status()
