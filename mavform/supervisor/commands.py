"""Command lines of the supervisor: ``mavform supervise`` and ``mavform demo`` (DESIGN §6).

``add_*_args(parser)`` declares the options, ``run_*(ns) -> int`` runs them. Bad input is one line on stderr and
exit code 2, never a traceback.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import dataclasses
import json
import math
import signal
import sys
import time
from pathlib import Path

from mavform.errors import MavformError
from mavform.supervisor.supervisor import SUPERVISOR_SYSID


def _host_port(text: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    try:
        p = int(port)
    except ValueError:
        p = -1
    if not sep or not host or not 0 < p <= 65535:
        raise argparse.ArgumentTypeError(f"expected HOST:PORT (e.g. 127.0.0.1:14550), got {text!r}")
    return host, p


def _positive(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (math.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f"expected a finite number > 0, got {text!r}")
    return v


def _common(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scenario", metavar="FILE", default=None,
                        help="scenario TOML file (default: the built-in paper Section 5 scenario)")
    parser.add_argument("--seed", type=int, default=None, help="override the scenario's seed")
    parser.add_argument("--gains", default=None, metavar="SOURCE",
                        help="'synthesized' (default), 'hand' or a gains.json path")
    parser.add_argument("--out", metavar="DIR", default=None,
                        help="run folder for the tlog, metrics.json and figures (default: a new folder under runs/)")
    parser.add_argument("--duration", type=_positive, default=None, metavar="S",
                        help="formation time to fly, s (demo default: the scenario's, 40 s)")
    parser.add_argument("--no-figures", action="store_true", help="skip the PNG figures")


def add_supervise_args(parser: argparse.ArgumentParser) -> None:
    _common(parser)
    parser.add_argument("--bind", metavar="HOST", default="127.0.0.1",
                        help="address to listen on for the vehicles (default 127.0.0.1; 0.0.0.0 for other hosts)")
    parser.add_argument("--base-port", type=int, default=14540, metavar="PORT",
                        help="supervisor port of vehicle 0 (the leader); vehicle k sends to PORT+k (default 14540)")
    parser.add_argument("--single-port", action="store_true",
                        help="listen on PORT only and demultiplex by sysid (automatic above 10 vehicles)")
    parser.add_argument("--gcs", type=_host_port, default=("127.0.0.1", 14550), metavar="HOST:PORT",
                        help="where STATUSTEXT / NAMED_VALUE_FLOAT go (default 127.0.0.1:14550)")
    parser.add_argument("--sysid", type=int, default=SUPERVISOR_SYSID,
                        help=f"the supervisor's own MAVLink sysid (default {SUPERVISOR_SYSID}: neither 255, the usual "
                             "GCS id, nor 245, MAVSDK's ground-station default)")
    parser.add_argument("--discover-timeout", type=_positive, default=30.0, metavar="S",
                        help="wall time to wait for the leader and every follower (default 30 s)")
    parser.add_argument("--no-hold-on-exit", action="store_true",
                        help="on exit, do not command the followers to AUTO.LOITER (they fail safe after 1 s)")


def add_demo_args(parser: argparse.ArgumentParser) -> None:
    _common(parser)
    parser.add_argument("--speedup", type=_positive, default=1.0, metavar="K",
                        help="run the simulation clock K times faster than the wall clock (default 1)")
    parser.add_argument("--lockstep", action="store_true",
                        help="advance the fleet only when the supervisor has answered each sample "
                             "(deterministic; as fast as the machine allows)")
    parser.add_argument("--gcs", type=_host_port, default=("127.0.0.1", 14550), metavar="HOST:PORT",
                        help="GCS address the fleet and the supervisor also send to (default 127.0.0.1:14550)")


def _load(ns):
    from mavform.core.gains import hand_gains
    from mavform.scenario import load_scenario

    scn = load_scenario(ns.scenario)
    if ns.seed is not None:
        if ns.seed < 0:
            raise MavformError(f"--seed: expected a non-negative integer, got {ns.seed}")
        scn = dataclasses.replace(scn, seed=ns.seed)
    if ns.duration is not None:
        scn = dataclasses.replace(scn, duration_s=float(ns.duration))
    if ns.gains == "hand":
        gains = hand_gains()
    else:
        try:
            from mavform.gains_default import default_gains
            gains = default_gains(scn, ns.gains)
        except ImportError:
            print("note: gain synthesis unavailable in this build; using the hand design", file=sys.stderr)
            gains = hand_gains()
    return scn, gains


def _departures(scn, ns) -> dict:
    try:
        from mavform.cli import departures
        out = departures(scn)
    except ImportError:
        out = {}
    if ns.gains:
        out["gains"] = ns.gains
    return out


def _fail(cmd: str, exc: BaseException) -> int:
    print(f"mavform {cmd}: error: {exc}", file=sys.stderr)
    return 2


def run_demo(ns) -> int:
    from mavform.demo import fly, write_run_folder
    from mavform.runlog import new_run_dir

    try:
        scn, gains = _load(ns)
        out = Path(ns.out) if ns.out else new_run_dir("demo")
        out.mkdir(parents=True, exist_ok=True)
    except (MavformError, OSError, ValueError) as exc:
        return _fail("demo", exc)
    print(f"mavform demo: {scn.name}, {scn.n_followers} followers, {scn.duration_s:g} s, "
          f"{'lockstep' if ns.lockstep else f'speedup {ns.speedup:g}'}; GCS {ns.gcs[0]}:{ns.gcs[1]}; run folder {out}")
    t0 = time.perf_counter()
    try:
        sup = asyncio.run(fly(scn, gains, out, speedup=ns.speedup, lockstep=ns.lockstep,
                              duration_s=scn.duration_s, gcs_addr=ns.gcs))
    except KeyboardInterrupt:
        print("mavform demo: interrupted (the tlog is in the run folder)", file=sys.stderr)
        return 130
    except (MavformError, OSError) as exc:
        return _fail("demo", exc)
    wall = time.perf_counter() - t0
    doc = write_run_folder(sup, scn, out, figures=not ns.no_figures,
                           extra={"departures": _departures(scn, ns), "wall_time_s": wall,
                                  "speedup": ns.speedup, "lockstep": ns.lockstep})
    _summary(doc, out, wall)
    return 0


def _summary(doc: dict, out: Path, wall: float) -> None:
    m = doc["controllers"]["proposed"]
    try:
        from mavform.cli import summary_table
        print(summary_table({"proposed": m}))
    except ImportError:
        print(json.dumps(m["per_uav"]))
    link = doc["link"]
    print(f"\nflew {doc['t_final_s']:.1f} s in {wall:.1f} s wall; {link['ticks']} ticks, "
          f"{link['samples_missing']} samples missing, {link['samples_dropped']} dropped, {link['errors']} errors; "
          f"wrote {out / 'metrics.json'}, {out / 'supervisor.tlog'}"
          f"{', ' + str(len(doc.get('figures', []))) + ' figures' if doc.get('figures') else ''}")


class _CtrlC:
    """Ctrl-C for a supervisor run: the first one stops it cleanly (followers hold, the tlog is closed and the run
    folder written); repeats within ``grace_s`` — a double tap, or a wrapper such as ``timeout`` that signals the
    process group — are ignored with a note, so nothing is lost; a later one aborts."""

    def __init__(self, cmd: str, grace_s: float = 3.0):
        self.cmd, self.grace_s = cmd, grace_s
        self.first: float | None = None
        self._task: asyncio.Task | None = None
        self._sup = None

    def install(self, loop: asyncio.AbstractEventLoop, sup) -> None:
        self._task, self._sup = asyncio.current_task(), sup
        loop.add_signal_handler(signal.SIGINT, self._on_sigint)

    def _repeat_within_grace(self) -> bool:
        if time.monotonic() - self.first < self.grace_s:
            print(f"mavform {self.cmd}: still stopping (writing the run folder); Ctrl-C again after "
                  f"{self.grace_s:g} s aborts", file=sys.stderr, flush=True)
            return True
        return False

    def _on_sigint(self) -> None:
        if self.first is None:
            self.first = time.monotonic()
            if self._sup is not None and self._sup.T_r is not None:
                print(f"mavform {self.cmd}: stopping: followers hold (LOITER), writing the run folder",
                      file=sys.stderr, flush=True)
                self._sup.stop()
            elif self._task is not None:
                self._task.cancel()
        elif not self._repeat_within_grace() and self._task is not None:
            self._task.cancel()

    @contextlib.contextmanager
    def grace(self):
        """While the run folder is written: repeated Ctrl-C within the grace period is ignored."""
        def handler(signum, frame):
            if self.first is None:
                self.first = time.monotonic()
                raise KeyboardInterrupt
            if not self._repeat_within_grace():
                raise KeyboardInterrupt
        previous = signal.signal(signal.SIGINT, handler)
        try:
            yield
        finally:
            signal.signal(signal.SIGINT, previous)


def run_supervise(ns) -> int:
    from mavform.demo import write_run_folder
    from mavform.runlog import new_run_dir
    from mavform.supervisor.supervisor import Supervisor, SupervisorOptions

    try:
        scn, gains = _load(ns)
        if not 1 <= ns.sysid <= 255:
            raise MavformError(f"--sysid: expected 1..255, got {ns.sysid}")
        if not 1 <= ns.base_port <= 65535:
            raise MavformError(f"--base-port: expected 1..65535, got {ns.base_port}")
        out = Path(ns.out) if ns.out else new_run_dir("supervise")
        out.mkdir(parents=True, exist_ok=True)
        opts = SupervisorOptions(bind_host=ns.bind, base_port=ns.base_port,
                                 shared_port=True if ns.single_port else None, gcs_addr=ns.gcs, sysid=ns.sysid,
                                 discover_timeout_s=ns.discover_timeout, hold_on_exit=not ns.no_hold_on_exit)
        sup = Supervisor(scn, gains, opts, tlog_path=out / "supervisor.tlog", duration_s=ns.duration)
    except (MavformError, OSError, ValueError) as exc:
        return _fail("supervise", exc)

    ctrl_c = _CtrlC("supervise")

    async def main():
        async with sup:
            ctrl_c.install(asyncio.get_running_loop(), sup)
            print(f"mavform supervise: listening on udp {ns.bind}:{','.join(map(str, sup.ports))} for "
                  f"{scn.n_followers + 1} vehicles; GCS {ns.gcs[0]}:{ns.gcs[1]}; Ctrl-C to stop", flush=True)
            await sup.run()

    t0 = time.perf_counter()
    try:
        asyncio.run(main())
    except (KeyboardInterrupt, asyncio.CancelledError):
        ctrl_c.first = ctrl_c.first or time.monotonic()
    except (MavformError, OSError) as exc:
        return _fail("supervise", exc)
    interrupted = ctrl_c.first is not None
    if sup.T_r is None:
        print("mavform supervise: stopped before the formation started; tlog in " + str(out), file=sys.stderr)
        return 130 if interrupted else 1
    with ctrl_c.grace():
        doc = write_run_folder(sup, scn, out, figures=not ns.no_figures,
                               extra={"departures": _departures(scn, ns), "interrupted": interrupted})
    _summary(doc, out, time.perf_counter() - t0)
    return 130 if interrupted else 0
