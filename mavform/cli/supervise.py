"""``mavform supervise``: the formation supervisor alone, against a running fleet (``mavform-sitl``).

Discover, arm, OFFBOARD, fly the formation until ``--duration``, Ctrl-C or SIGTERM (the same clean stop:
:class:`mavform.cli.live.StopSignals`); then the followers hold (LOITER) and the run folder is written from the
tlog — a fresh one: a non-empty ``--out`` is never overwritten (:func:`mavform.cli.runfolder.claim_run_dir`).
On a terminal the status block of :mod:`mavform.cli.live` is refreshed in place, with the supervisor's events
(vehicles found, take-over, formation start, joins, faults) scrolling above it; otherwise the events are
printed one per line on stderr.
"""

from __future__ import annotations

import argparse
import asyncio
import sys
import time

from mavform.cli.live import (StatusDisplay, StopSignals, is_tty, print_summary, routed_logs, run_with_status,
                              supervisor_run_folder)
from mavform.cli.options import (LAG_HELP, REAL_TIME_LAG_MS, add_command, add_gains_option, add_gcs_option,
                                 add_output_options, add_run_folder_options, add_scenario_options, lag_ms,
                                 positive_float, sysid)
from mavform.cli.runfolder import SUPERVISOR_TLOG, claim_run_dir
from mavform.errors import MavformError
from mavform.hostnames import warn_unresolved
from mavform.keyfile import check_key
from mavform.link import ports
from mavform.supervisor import SUPERVISOR_SYSID, Supervisor, SupervisorOptions



def _port_or_zero(text: str) -> int:
    """argparse type of --base-port: a port, or 0 (a free port; the printed 'listening on' line names it)."""
    try:
        return ports.parse_port(text, allow_zero=True)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def add_parser(sub) -> None:
    p = add_command(sub, "supervise", help="the formation supervisor against a running fleet",
                    description="Run the formation supervisor against a running fleet (mavform-sitl): "
                                "discover, arm, OFFBOARD, fly the formation; Ctrl-C or SIGTERM stops it cleanly "
                                "(followers hold, the run folder is written; exit 130 after Ctrl-C, 0 after "
                                "SIGTERM).")
    add_scenario_options(p)
    add_gains_option(p)
    add_run_folder_options(p, contents="the tlog, metrics.json and the figures", never_overwrite=True,
                           duration_help="formation time to fly, s (default: until Ctrl-C)")
    p.add_argument("--bind", metavar="HOST", default=ports.DEFAULT_HOST,
                   help="address to listen on for the vehicles (0.0.0.0 for other hosts)")
    p.add_argument("--base-port", type=_port_or_zero, default=ports.SUP_BASE, metavar="PORT",
                   help="supervisor port of vehicle 0 (the leader); vehicle k sends to PORT+k. 0 with "
                        "--single-port: one free port, named on the line 'listening on udp HOST:PORT' printed "
                        "once it is bound")
    p.add_argument("--single-port", action="store_true",
                   help=f"listen on PORT only and demultiplex by sysid (automatic above "
                        f"{ports.MAX_PER_VEHICLE_PORTS} vehicles)")
    add_gcs_option(p, help="where STATUSTEXT / NAMED_VALUE_FLOAT go")
    p.add_argument("--sysid", type=sysid, default=None, metavar="ID",
                   help=f"the supervisor's own MAVLink sysid, 1..255: not a vehicle's (1..N+1, refused), neither 255, "
                        f"the usual GCS id, nor 245, MAVSDK's ground-station one (default: {SUPERVISOR_SYSID}; N+2 "
                        f"for a fleet that reaches {SUPERVISOR_SYSID})")
    p.add_argument("--discover-timeout", type=positive_float, default="30", metavar="S",
                   help="wall time to wait for the leader and every follower, s")
    p.add_argument("--no-hold-on-exit", action="store_true",
                   help="on exit, do not command the followers to AUTO.LOITER (they fail safe after 1 s)")
    p.add_argument("--signing-key", metavar="FILE", default=None,
                   help="MAVLink 2 signing key (mavform keygen): sign everything, refuse unsigned (docs/security.md)")
    p.add_argument("--estimator-lag", type=lag_ms, default=f"{REAL_TIME_LAG_MS:g}", metavar="MS", help=LAG_HELP)
    p.add_argument("--lockstep", action="store_true",
                   help="the fleet runs mavform-sitl --lockstep: with --output ardupilot-slew, which sends a few "
                        "commands a second, answer every sample with a SYSTEM_TIME so that the fleet steps (the "
                        "other outputs answer with their setpoints anyway). Never for a real autopilot")
    add_output_options(p)
    p.set_defaults(func=run, parser_error=p.error)


def run(ns: argparse.Namespace, stream=sys.stdout) -> int:
    if ns.base_port == 0 and not ns.single_port:        # one port per vehicle needs a block, not a free port
        ns.parser_error("argument --base-port: 0 (a free port) needs --single-port")
    stop = StopSignals("supervise")
    loaded = stop.load(ns)
    if loaded is None:
        return stop.exit_status()
    inputs, gains = loaded
    scn = inputs.scn
    try:
        opts = SupervisorOptions(bind_host=ns.bind, base_port=ns.base_port,
                                 shared_port=True if ns.single_port else None, gcs_addr=ns.gcs, sysid=ns.sysid,
                                 discover_timeout_s=ns.discover_timeout, hold_on_exit=not ns.no_hold_on_exit,
                                 estimator_lag_ms=ns.estimator_lag, output=ns.output, lockstep=ns.lockstep)
        opts.check()
    except ValueError as exc:            # an option the supervisor refuses (the port plan, ...)
        raise MavformError(str(exc)) from None
    if ns.signing_key is not None:
        check_key(ns.signing_key)        # refused before the run folder is made
    out, note = claim_run_dir(ns.out, "supervise")
    if note:
        print(f"mavform supervise: {note}", file=sys.stderr, flush=True)
    try:
        sup = Supervisor(scn, gains, opts, tlog_path=out / SUPERVISOR_TLOG, duration_s=ns.duration,
                         signing_key=ns.signing_key)
    except ValueError as exc:
        raise MavformError(str(exc)) from None
    tty = is_tty(stream)

    async def main():
        async with sup:
            stop.install(asyncio.get_running_loop(), sup)
            print(f"mavform supervise: listening on udp {ns.bind}:{','.join(map(str, sup.ports))} for "
                  f"{scn.n_followers + 1} vehicles; GCS {ports.format_host_port(ns.gcs)}; run folder {out}; "
                  f"Ctrl-C to stop", file=stream, flush=True)
            warn_unresolved("mavform supervise", (("--gcs", ns.gcs[0]),))
            with routed_logs(tty, plain=not tty) as logs:
                await run_with_status(sup, StatusDisplay(stream, logs, period_plain=None))

    t0 = time.perf_counter()
    with stop.outside_loop():
        try:
            stop.run_loop(main())
        except MavformError:
            # no HEARTBEAT within the timeout, ...: keep a run folder only of something heard
            if sup.t_s is None and _discard_if_nothing_heard(out, sup.machine.options.sysid):
                print(f"mavform supervise: nothing heard from any vehicle: {out} not kept", file=sys.stderr)
            raise
        if sup.t_s is None:
            if _discard_if_nothing_heard(out, sup.machine.options.sysid):
                print("mavform supervise: stopped before the formation started (nothing heard from any vehicle: "
                      "no run folder kept)", file=sys.stderr)
            else:
                print(f"mavform supervise: stopped before the formation started; tlog in {out}", file=sys.stderr)
            return stop.exit_status(otherwise=1)
        doc = supervisor_run_folder(out, sup.machine.scn, sup=sup,      # the designed scenario
                                    sysid=sup.machine.options.sysid,
                                    gains_source=sup.machine.gains.source,
                                    extra={"departures": inputs.departures, "interrupted": stop.stopped,
                                           "output": sup.machine.output,
                                           "saturated_ticks": sup.counters.saturated_ticks,
                                           "design": (sup.machine.design.as_dict()
                                                      if sup.machine.design else "paper")},
                                    figures=not ns.no_figures)
    print_summary(doc, out, time.perf_counter() - t0)
    if sup.abort_reason is not None:
        print(f"mavform supervise: error: {sup.abort_reason}", file=sys.stderr, flush=True)
        return stop.exit_status(otherwise=1)
    return stop.exit_status()


def _discard_if_nothing_heard(out, own_sysid: int) -> bool:
    """Remove the run folder ``out`` of a supervisor that heard no vehicle (its tlog holds only its own packets:
    before, every `supervise` started without a fleet left a folder with a tlog of its own HEARTBEATs); True if
    removed. A tlog with anything else in it (a vehicle heard, a stray sysid, refused packets) is kept: it is what
    tells why the formation did not start."""
    from mavform.supervisor.tlog import iter_tlog

    tlog = out / SUPERVISOR_TLOG
    try:
        if any(msg.get_srcSystem() != own_sysid for _, msg in iter_tlog(tlog)):
            return False
        tlog.unlink(missing_ok=True)
        out.rmdir()                          # only if nothing else is in it
    except OSError:
        return False
    return True
