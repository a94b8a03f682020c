"""``mavform-sitl``: the SITL fleet alone, on the DESIGN §4 port plan, until Ctrl-C / SIGTERM (or ``--duration``).

SIGTERM (``kill``, ``docker stop``, systemd) is the same clean stop as SIGINT (Ctrl-C): the run is cancelled,
the fleet's ``async with`` closes every socket, one line on stderr, exit status 0.

Once every socket is bound, the second line of stdout is ``mavform-sitl: listening on udp HOST: GCS link ports
P1,...; supervisor link ports Q1,...`` (vehicle k's ports, in sysid order): with base ports 0 (ephemeral) that is
how a script or a test learns them.
"""

from __future__ import annotations

import argparse
import asyncio
import signal
import sys

try:                         # Ctrl-C while the fleet starts (numpy loads): no traceback
    from mavform.errors import MavformError
    from mavform.link import ports
    from mavform.scenario import load_scenario, with_followers_checked
except KeyboardInterrupt:
    sys.stderr.write("mavform-sitl: interrupted\n")
    raise SystemExit(0) from None           # as a Ctrl-C once it runs (main)

EXIT_USAGE = 2


def _host_port(text: str) -> tuple[str, int]:
    """argparse type: ``HOST:PORT`` (:func:`mavform.link.ports.parse_host_port`)."""
    try:
        return ports.parse_host_port(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _port(text: str) -> int:
    """argparse type: a port, 0 = ephemeral (:func:`mavform.link.ports.parse_port`)."""
    try:
        return ports.parse_port(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


class _Parser(argparse.ArgumentParser):
    """Errors in one line, ``mavform-sitl: error: MESSAGE (see mavform-sitl --help)``, exit code 2 — as the
    ``mavform`` commands (:class:`mavform.cli.options.OneLineParser`, not imported: it loads every command)."""

    def error(self, message: str):
        self.exit(EXIT_USAGE, f"{self.prog}: error: {' '.join(message.split())} (see {self.prog} --help)\n")


class _HelpFormatter(argparse.HelpFormatter):
    """``(default: VALUE)`` after an option's help, as typed, unless the default is None or False (the help
    says in words what happens then) or the help already states it (as :class:`mavform.cli.options.HelpFormatter`)."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if (not action.option_strings or "(default" in text or action.default in (None, False)
                or action.default is argparse.SUPPRESS):
            return text
        return f"{text} (default: %(default)s)"


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(
        prog="mavform-sitl",
        description="A fleet of simulated fixed-wing MAVLink 2 vehicles (leader sysid 1, followers 2..N+1). "
                    "Every vehicle starts DISARMED, frozen on its scenario initial state, and streams telemetry; "
                    "arm it (and set a mode) from a ground station or the supervisor. See docs/sitl.md.",
        formatter_class=_HelpFormatter)
    p.add_argument("--scenario", metavar="FILE", default=None,
                   help="scenario TOML file (default: the built-in paper scenario)")
    p.add_argument("--followers", metavar="N", type=int, default=None,
                   help="number of followers (default: the scenario's); extra followers extend the graph")
    p.add_argument("--speedup", metavar="K", type=float, default=1.0,
                   help="run simulation time K times faster than the wall clock")
    p.add_argument("--lockstep", action="store_true",
                   help="advance a physics step only when every follower in OFFBOARD or streaming setpoints has "
                        "answered the latest LOCAL_POSITION_NED (setpoint time_boot_ms = sample time_boot_ms); "
                        "paces at --speedup when nobody streams")
    p.add_argument("--lockstep-timeout", metavar="S", type=float, default=1.0,
                   help="wall-clock seconds to wait for lockstep answers before using the last setpoint")
    p.add_argument("--lockstep-wait-all", action="store_true",
                   help="in lockstep, wait for every follower from t=0 (start the supervisor first; makes the "
                        "whole run, start-up included, deterministic)")
    p.add_argument("--bind", metavar="ADDR", default=ports.DEFAULT_HOST, help="address the vehicles' sockets bind to")
    p.add_argument("--gcs", metavar="HOST:PORT", type=_host_port, default=ports.format_host_port(ports.DEFAULT_GCS),
                   help="where every vehicle sends its GCS-link telemetry (QGroundControl / MAVProxy)")
    p.add_argument("--gcs-base-port", metavar="PORT", type=_port, default=ports.VEHICLE_GCS_BASE,
                   help="vehicle k binds its GCS link to PORT+k (0: ephemeral ports; the start-up line "
                        "'listening on udp HOST: GCS link ports ...; supervisor link ports ...' lists every port)")
    p.add_argument("--sup-base-port", metavar="PORT", type=_port, default=ports.VEHICLE_SUP_BASE,
                   help="vehicle k binds its supervisor link to PORT+k (0: ephemeral ports, listed as for "
                        "--gcs-base-port)")
    p.add_argument("--sup-target", metavar="HOST:PORT", type=_host_port,
                   default=ports.format_host_port(ports.DEFAULT_SUP_TARGET),
                   help="supervisor address base: vehicle k sends to HOST:PORT+k; above "
                        f"{ports.MAX_PER_VEHICLE_PORTS} vehicles (or with "
                        "--sup-single-port) all send to HOST:PORT and the supervisor demultiplexes by sysid")
    p.add_argument("--sup-single-port", action="store_true",
                   help="every vehicle sends supervisor-link telemetry to the single --sup-target port")
    p.add_argument("--rate-hz", metavar="HZ", type=float, default=50.0,
                   help="LOCAL_POSITION_NED (and POSITION_TARGET_LOCAL_NED) rate on the supervisor link")
    p.add_argument("--rt-priority", metavar="P", type=int, default=0,
                   help="run the fleet SCHED_FIFO at priority P (1-99, Linux, needs the privilege) so that a loaded "
                        "machine does not delay the telemetry tick; 0: normal scheduling. For real-time pacing: "
                        "a busy --lockstep run would hold a whole core")
    p.add_argument("--signing-key", metavar="FILE", default=None,
                   help="MAVLink 2 signing key (mavform keygen): sign everything, refuse unsigned commands")
    p.add_argument("--gcs-signing", choices=("strict", "watch", "open"), default="watch",
                   help="with a key, what the GCS link takes unsigned: watch = HEARTBEAT and read-only requests "
                        "(default), strict = nothing, open = everything (docs/security.md)")
    p.add_argument("--autopilot", metavar="px4|ardupilot", default="px4",
                   help="how the vehicles present themselves to ground stations (docs/sitl.md 'Autopilot "
                        "profiles'): px4 = HEARTBEAT MAV_AUTOPILOT_PX4, PX4 modes (POSCTL, MISSION, LOITER, "
                        "OFFBOARD, RTL), PX4 parameter names and bytewise integer parameters; ardupilot = "
                        "MAV_AUTOPILOT_ARDUPILOTMEGA, ArduPlane mode numbers (CRUISE, AUTO, LOITER, GUIDED, RTL), "
                        "ArduPlane parameter names, C-cast parameters")
    p.add_argument("--airframe", metavar="ideal|realistic|jsbsim:MODEL", default=None,
                   help="what the vehicles fly (docs/sitl.md 'Airframes'; default: the scenario's "
                        "control.airframe, ideal): ideal = the paper's point mass (acceleration setpoints); "
                        "realistic = attitude loops, thrust, drag polar, stall (SET_ATTITUDE_TARGET per profile); "
                        "jsbsim:MODEL = a JSBSim aircraft (pip install 'mavform[jsbsim]')")
    p.add_argument("--duration", metavar="S", type=float, default=None,
                   help="stop after S seconds of simulation time (default: run until Ctrl-C or SIGTERM)")
    p.add_argument("--seed", type=int, default=None,
                   help="override the scenario's seed (initial errors, wind phases and noise)")
    return p


async def _run(scn, options, duration) -> None:
    from mavform.hostnames import warn_unresolved
    from sitl.fleet import Fleet

    async with Fleet(scn, options) as fleet:
        _terminate_like_ctrl_c()
        n = len(fleet.model)
        print(f"mavform-sitl: {n} vehicles (sysid 1..{n}, autopilot {options.autopilot}); "
              f"GCS link -> {options.gcs_addr[0]}:{options.gcs_addr[1]} "
              f"from ports {fleet.gcs_ports[0]}..{fleet.gcs_ports[-1]}; supervisor link -> "
              f"{fleet.sup_targets[0][0]}:{fleet.sup_targets[0][1]}"
              f"{'' if fleet.single_sup_port else '+k'} from ports {fleet.sup_ports[0]}..{fleet.sup_ports[-1]}"
              f"; speedup {options.speedup:g}{', lockstep' if options.lockstep else ''}", flush=True)
        print(f"mavform-sitl: listening on udp {options.bind_host}: GCS link ports "
              f"{','.join(map(str, fleet.gcs_ports))}; supervisor link ports {','.join(map(str, fleet.sup_ports))}",
              flush=True)
        warn_unresolved("mavform-sitl", (("--gcs", options.gcs_addr[0]),
                                               ("--sup-target", fleet.sup_targets[0][0])))
        await fleet.run_until(duration)
        s = fleet.stats
        refused = f", {s.socket_errors} datagrams the system refused to send" if s.socket_errors else ""
        print(f"mavform-sitl: stopped at t={fleet.t_s:.2f} s ({s.steps} steps, {s.lockstep_timeouts} lockstep "
              f"timeouts, {s.handler_errors} handler errors{refused}{_refused_input(fleet.model)})", flush=True)


def _refused_input(model) -> str:
    """What the vehicles received and did not act on, for the stop line (nothing when all was well): undecodable
    packets, commands with bad parameters, paced parameter lists."""
    vs = model.vehicles
    parts = [(sum(v.bad_packets for v in vs), "undecodable packets"),
             (sum(v.counters.commands_bad_params for v in vs), "commands refused for their parameters"),
             (sum(v.counters.params_lists_paced for v in vs), "parameter lists paced")]
    return "".join(f", {n} {what}" for n, what in parts if n)


def _terminate_like_ctrl_c() -> None:
    """On SIGTERM, cancel the running task as asyncio.run does on SIGINT: the cancellation unwinds the fleet's
    ``async with`` (sockets closed) and :func:`main` exits 0. Where the loop cannot take signal handlers
    (Windows), SIGTERM keeps its default action."""
    loop = asyncio.get_running_loop()
    task = asyncio.current_task()
    try:
        loop.add_signal_handler(signal.SIGTERM, task.cancel)
    except (NotImplementedError, RuntimeError):
        pass


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from dataclasses import replace

    try:
        from sitl.fleet import FleetOptions

        scn = load_scenario(args.scenario)
        if args.seed is not None:
            if args.seed < 0:
                raise MavformError(f"--seed: expected a non-negative integer, got {args.seed}")
            scn = replace(scn, seed=args.seed)
        if args.duration is not None and not args.duration > 0:
            raise MavformError(f"--duration: expected a number of seconds > 0, got {args.duration}")
        options = FleetOptions(
            bind_host=args.bind, gcs_addr=args.gcs, gcs_base_port=args.gcs_base_port,
            sup_base_port=args.sup_base_port, sup_target_host=args.sup_target[0],
            sup_target_base_port=args.sup_target[1], sup_single_port=args.sup_single_port,
            speedup=args.speedup, lockstep=args.lockstep, lockstep_timeout_s=args.lockstep_timeout,
            lockstep_wait_all=args.lockstep_wait_all, followers=args.followers, rate_hz=args.rate_hz,
            rt_priority=args.rt_priority, signing_key=args.signing_key, gcs_signing=args.gcs_signing,
            autopilot=args.autopilot, airframe=args.airframe)
        options.check()
        if args.followers is not None:
            _, dropped = with_followers_checked(scn, args.followers)
            if dropped:
                print(f"mavform-sitl: warning: --followers {args.followers}: the scenario's faults on UAV "
                      f"{', '.join(map(str, dropped))} are not flown (no such follower)", file=sys.stderr)
        asyncio.run(_run(scn, options, args.duration))
    except MavformError as exc:
        print(f"mavform-sitl: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("mavform-sitl: interrupted, sockets closed", file=sys.stderr)
        return 0
    except asyncio.CancelledError:      # only SIGTERM cancels the run (_terminate_like_ctrl_c)
        print("mavform-sitl: terminated, sockets closed", file=sys.stderr)
        return 0
    return 0


if __name__ == "__main__":
    sys.exit(main())
