"""SITL fleet benchmarks (issue 4 acceptance), run by hand: ``python benchmarks/bench_sitl.py [--quick] [--repeat N]``.

Every figure is measured ``--repeat`` times (default 3); the best and the spread are printed with the machine
load (``os.getloadavg``), because the benchmark machine is shared.

1. 1+4 vehicles in real time at 50 Hz: CPU use of the fleet process (time.process_time over a wall interval),
   as % of one core. Target < 10 %. Receivers are bound but unread sockets (no parsing cost in this process).
2. 1+100 vehicles in real time: each vehicle's LOCAL_POSITION_NED period at a receiver in another process —
   a minimal raw-socket reader (blocking ``recvmsg``) that stamps each datagram with the kernel's receive time
   (SO_TIMESTAMPNS; the user-space receive time is reported too) and only peeks at the MAVLink 2 headers. The
   supervisor-link datagram of every step carries LOCAL_POSITION_NED. p50/p99 of all per-vehicle periods and the
   worst vehicle's p99 |period − 20 ms|. Target: within 10 % (2 ms).
3. Lockstep with an instant responder answering every follower's LOCAL_POSITION_NED with a setpoint for that
   sample, 1+4 vehicles, ``--lockstep-wait-all``: simulated seconds per wall second. Target >= 50x. Measured
   with the responder (a) in another process (a blocking raw-socket loop, header peek, pre-packed setpoint:
   the supervisor's place) and (b) in the fleet's own event loop (pymavlink decode; it shares the core).
"""

from __future__ import annotations

import argparse
import asyncio
import multiprocessing as mp
import os
import socket
import struct
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from mavform.link.codec import MavCodec, accel_setpoint, mavlink  # noqa: E402
from mavform.link.wire import PacketTemplate  # noqa: E402
from mavform.scenario import load_scenario  # noqa: E402
from sitl.fleet import Fleet, FleetOptions  # noqa: E402

LPN_ID = 32
SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)      # Linux value (SCM_TIMESTAMPNS is the same)
_TIMESPEC = struct.Struct("@qq")


def _load() -> str:
    return "load %.2f %.2f %.2f" % os.getloadavg()


def _pressure() -> str:
    """CPU pressure (PSI): the share of time some runnable task waited for a CPU, over 10 s."""
    try:
        with open("/proc/pressure/cpu") as f:
            return "cpu pressure " + f.readline().split()[1].split("=")[1] + " %"
    except OSError:
        return "cpu pressure n/a"


def _sink() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    return s


# ------------------------------------------------------------------------------------------------ 1. CPU

async def bench_cpu(seconds: float) -> float:
    gcs, sup = _sink(), _sink()
    opts = FleetOptions(gcs_addr=gcs.getsockname(), gcs_base_port=0, sup_base_port=0,
                        sup_target_base_port=sup.getsockname()[1], sup_single_port=True)
    try:
        async with Fleet(load_scenario(), opts) as fleet:
            await fleet.wait_time(1.0)
            c0, w0 = time.process_time(), time.perf_counter()
            await asyncio.sleep(seconds)
            c1, w1 = time.process_time(), time.perf_counter()
    finally:
        gcs.close()
        sup.close()
    return 100.0 * (c1 - c0) / (w1 - w0)


# ------------------------------------------------------------------------------------------------ 2. jitter

def _receiver(port_q, result_q, seconds):
    """A minimal reader: blocking recvmsg, kernel receive timestamps, header peek only."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)
    try:
        s.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
        kernel = True
    except OSError:
        kernel = False
    s.bind(("127.0.0.1", 0))
    port_q.put(s.getsockname()[1])
    s.settimeout(5.0)
    ancsize = socket.CMSG_SPACE(_TIMESPEC.size)
    arrivals: dict[int, list[float]] = {}
    user: dict[int, list[float]] = {}
    t_end = None
    perf = time.perf_counter
    while True:
        try:
            data, anc, _, _ = s.recvmsg(65536, ancsize)
        except socket.timeout:
            break
        now = perf()
        if t_end is None:
            t_end = now + seconds
        if now > t_end:
            break
        stamp = now
        if kernel:
            for level, kind, payload in anc:
                if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS:
                    sec, ns = _TIMESPEC.unpack(payload[:_TIMESPEC.size])
                    stamp = sec + ns * 1e-9
        # MAVLink 2: sysid at byte 5, msgid bytes 7..9; the datagram bundles the step's messages
        i = 0
        while i + 12 <= len(data) and data[i] == 0xFD:
            if int.from_bytes(data[i + 7:i + 10], "little") == LPN_ID:
                arrivals.setdefault(data[i + 5], []).append(stamp)
                user.setdefault(data[i + 5], []).append(now)
                break
            i += 12 + data[i + 1] + (13 if data[i + 2] & 1 else 0)
    result_q.put(({k: np.diff(v).tolist() for k, v in arrivals.items()},
                  {k: np.diff(v).tolist() for k, v in user.items()}, kernel))


def _period_stats(periods: dict) -> dict:
    per_vehicle_p99_dev = {}
    all_p = []
    for sysid, p in periods.items():
        p = np.array(p[5:]) * 1000.0
        all_p.append(p)
        per_vehicle_p99_dev[sysid] = float(np.percentile(np.abs(p - 20.0), 99))
    allp = np.concatenate(all_p)
    worst = max(per_vehicle_p99_dev, key=per_vehicle_p99_dev.get)
    return dict(vehicles=len(periods), p1_ms=float(np.percentile(allp, 1)), p50_ms=float(np.percentile(allp, 50)),
                p99_ms=float(np.percentile(allp, 99)), worst_sysid=int(worst),
                worst_vehicle_p99_dev_ms=per_vehicle_p99_dev[worst])


async def bench_jitter(followers: int, seconds: float, rt_priority: int = 0):
    ctx = mp.get_context("spawn")
    port_q, result_q = ctx.Queue(), ctx.Queue()
    proc = ctx.Process(target=_receiver, args=(port_q, result_q, seconds), daemon=True)
    proc.start()
    port = port_q.get(timeout=30)
    gcs = _sink()
    opts = FleetOptions(gcs_addr=gcs.getsockname(), gcs_base_port=0, sup_base_port=0,
                        sup_target_base_port=port, followers=followers, rt_priority=rt_priority)
    try:
        async with Fleet(load_scenario(), opts) as fleet:
            rt = fleet.stats.extra.get("rt_priority", 0)
            c0, w0 = time.process_time(), time.perf_counter()
            await asyncio.sleep(seconds + 1.0)
            cpu = 100.0 * (time.process_time() - c0) / (time.perf_counter() - w0)
            overruns = fleet.stats.pacing_overruns
            lead_ms = 1000.0 * fleet._lead(fleet.model.dt / fleet.options.speedup)
            late = np.array(fleet.tick_lateness_s)[50:] * 1000.0
    finally:
        gcs.close()
    kernel_periods, user_periods, kernel = await asyncio.get_running_loop().run_in_executor(
        None, result_q.get, True, 60)
    proc.join(10)
    out = _period_stats(kernel_periods)
    out.update(cpu_percent=cpu, overruns=overruns, kernel_stamps=kernel, lead_ms=lead_ms,
               user=_period_stats(user_periods), tick_late_p50_ms=float(np.percentile(late, 50)),
               tick_late_p99_ms=float(np.percentile(late, 99)), rt=rt)
    return out


# ------------------------------------------------------------------------------------------------ 3. lockstep

class InstantResponder(asyncio.DatagramProtocol):
    """In the fleet's loop: answers every follower's LOCAL_POSITION_NED with a zero-acceleration setpoint
    carrying its time_boot_ms (pymavlink decodes LOCAL_POSITION_NED; the rest of the bundle is skipped)."""

    def __init__(self):
        self.codec = MavCodec(251, 191)
        self.transport = None
        self.answered = 0

    def connection_made(self, transport):
        self.transport = transport

    def datagram_received(self, data, addr):
        i = 0
        while i + 12 <= len(data) and data[i] == 0xFD:
            end = i + 12 + data[i + 1] + (13 if data[i + 2] & 1 else 0)
            if data[i + 5] > 1 and int.from_bytes(data[i + 7:i + 10], "little") == LPN_ID:
                for msg in self.codec.decode(data[i:end]):
                    self.transport.sendto(self.codec.encode(
                        accel_setpoint(msg.get_srcSystem(), msg.time_boot_ms, (0.0, 0.0, 0.0))), addr)
                    self.answered += 1
            i = end


def _responder_process(port_q, stop_q):
    """In another process: a blocking loop answering every follower's LOCAL_POSITION_NED (header peek, the
    time_boot_ms read from the payload, the setpoint packed from a template)."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
    s.bind(("127.0.0.1", 0))
    port_q.put(s.getsockname()[1])
    s.settimeout(10.0)
    codec = MavCodec(251, 191)
    tpl = PacketTemplate(mavlink.MAVLink_set_position_target_local_ned_message)
    answered = 0
    while True:
        try:
            data, addr = s.recvfrom(65536)
        except socket.timeout:
            break
        if not data:                      # the stop datagram
            break
        i = 0
        while i + 12 <= len(data) and data[i] == 0xFD:
            sysid = data[i + 5]
            if sysid > 1 and data[i + 7] == LPN_ID and data[i + 8] == 0 and data[i + 9] == 0:
                t_ms = int.from_bytes(data[i + 10:i + 14], "little")
                s.sendto(codec.encode_values(tpl, (t_ms, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
                                                   3135, sysid, 1, 1)), addr)
                answered += 1
                break
            i += 12 + data[i + 1] + (13 if data[i + 2] & 1 else 0)
    stop_q.put(answered)


async def bench_lockstep(sim_seconds: float, separate_process: bool = True):
    loop = asyncio.get_running_loop()
    proc = transport = None
    if separate_process:
        ctx = mp.get_context("spawn")
        port_q, stop_q = ctx.Queue(), ctx.Queue()
        proc = ctx.Process(target=_responder_process, args=(port_q, stop_q), daemon=True)
        proc.start()
        port = port_q.get(timeout=30)
    else:
        transport, responder = await loop.create_datagram_endpoint(InstantResponder, local_addr=("127.0.0.1", 0))
        port = transport.get_extra_info("sockname")[1]
    gcs = _sink()
    opts = FleetOptions(gcs_addr=gcs.getsockname(), gcs_base_port=0, sup_base_port=0, lockstep=True,
                        lockstep_wait_all=True, sup_target_base_port=port, sup_single_port=True)
    try:
        async with Fleet(load_scenario(), opts) as fleet:
            await fleet.wait_time(0.5)
            t0, w0, c0 = fleet.t_s, time.perf_counter(), time.process_time()
            await fleet.wait_time(t0 + sim_seconds)
            wall = time.perf_counter() - w0
            cpu = 100.0 * (time.process_time() - c0) / wall
            timeouts = fleet.stats.lockstep_timeouts
    finally:
        gcs.close()
        if transport is not None:
            transport.close()
    if proc is not None:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.sendto(b"", ("127.0.0.1", port))
        answered = await loop.run_in_executor(None, stop_q.get, True, 30)
        proc.join(10)
    else:
        answered = responder.answered
    return dict(speedup=sim_seconds / wall, wall_s=wall, timeouts=timeouts, answered=answered, fleet_cpu=cpu)


# ------------------------------------------------------------------------------------------------ main

def _spread(values, fmt="{:.1f}"):
    values = sorted(values)
    return "[" + ", ".join(fmt.format(v) for v in values) + "]"


def _print_jitter(j: dict, rt: int, load: str) -> None:
    u = j["user"]
    sched = f"SCHED_FIFO {j['rt']}" if rt else "normal scheduling"
    print(f"[2] 1+100 vehicles, real time, {sched}, {'kernel' if j['kernel_stamps'] else 'user'} receive stamps: "
          f"LOCAL_POSITION_NED period p1 {j['p1_ms']:.2f} ms, p50 {j['p50_ms']:.2f} ms, p99 {j['p99_ms']:.2f} ms; "
          f"worst vehicle (sysid {j['worst_sysid']}) p99 |period-20 ms| {j['worst_vehicle_p99_dev_ms']:.2f} ms "
          f"(target <= 2 ms) | user-space stamps p99 {u['p99_ms']:.2f} ms, worst {u['worst_vehicle_p99_dev_ms']:.2f} "
          f"ms | {j['vehicles']} heard; fleet CPU {j['cpu_percent']:.0f} %; lead {j['lead_ms']:.1f} ms; burst start "
          f"after the tick p50 {j['tick_late_p50_ms']:.2f} / p99 {j['tick_late_p99_ms']:.2f} ms; {j['overruns']} "
          f"overruns; {load}; {_pressure()}", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="shorter runs")
    ap.add_argument("--repeat", type=int, default=3, help="runs per figure (best and spread are printed)")
    ap.add_argument("--rt-priority", type=int, default=0, metavar="P",
                    help="also run [2] with the fleet SCHED_FIFO at priority P (FleetOptions.rt_priority)")
    ap.add_argument("--only", choices=("cpu", "jitter", "lockstep"), action="append",
                    help="run only these benchmarks (repeatable)")
    args = ap.parse_args()
    k = 0.4 if args.quick else 1.0
    only = set(args.only or ("cpu", "jitter", "lockstep"))
    if "cpu" in only:
        loads = [_load()]
        cpus = [asyncio.run(bench_cpu(10 * k)) for _ in range(args.repeat)]
        loads.append(_load())
        print(f"[1] 1+4 vehicles, real time, 50 Hz: CPU best {min(cpus):.1f} % of one core, runs "
              f"{_spread(cpus)} (target < 10 %); {loads[0]} -> {loads[1]}; {_pressure()}", flush=True)
    if "jitter" in only:
        for rt in ((0, args.rt_priority) if args.rt_priority else (0,)):
            for _ in range(args.repeat):
                load = _load()
                _print_jitter(asyncio.run(bench_jitter(100, 15 * k, rt)), rt, load)
    if "lockstep" in only:
        for separate in (True, False):
            load = _load()
            runs = [asyncio.run(bench_lockstep(20 * k, separate)) for _ in range(args.repeat)]
            best = max(runs, key=lambda r: r["speedup"])
            where = "responder in another process" if separate else "responder in the fleet's loop"
            print(f"[3] lockstep, {where}, 1+4 vehicles: best {best['speedup']:.1f}x real time, runs "
                  f"{_spread([r['speedup'] for r in runs])} (target >= 50x); fleet CPU {best['fleet_cpu']:.0f} %; "
                  f"{sum(r['timeouts'] for r in runs)} timeouts, {best['answered']} answers; {load} -> {_load()}; "
                  f"{_pressure()}",
                  flush=True)


if __name__ == "__main__":
    main()
