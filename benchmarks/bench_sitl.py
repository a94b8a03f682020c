"""SITL fleet benchmarks (issue 4 acceptance), run by hand: ``python benchmarks/bench_sitl.py [--quick]``.

1. 1+4 vehicles in real time at 50 Hz: CPU use of the fleet process (time.process_time over a wall interval),
   as % of one core. Target < 10 %. Receivers are bound but unread sockets (no parsing cost in this process).
2. 1+100 vehicles in real time: each vehicle's LOCAL_POSITION_NED period at a receiver in another process
   (the supervisor-link datagram of every step carries it); p1/p99 and the worst vehicle's p99 |period − 20 ms|.
   Target: within 10 % (2 ms).
3. Lockstep with an instant responder (a tiny pure-python client in the same event loop answering every
   LOCAL_POSITION_NED with a setpoint for that sample), 1+4 vehicles: simulated seconds per wall second.
   Target >= 50x.
"""

from __future__ import annotations

import argparse
import asyncio
import multiprocessing as mp
import socket
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from mavform.link.codec import MavCodec, accel_setpoint  # noqa: E402
from mavform.scenario import load_scenario  # noqa: E402
from sitl.fleet import Fleet, FleetOptions  # noqa: E402

LPN_ID = 32


def _sink() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    return s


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


def _receiver(port_q, result_q, seconds):
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)
    s.bind(("127.0.0.1", 0))
    port_q.put(s.getsockname()[1])
    s.settimeout(5.0)
    arrivals: dict[int, list[float]] = {}
    t_end = None
    while True:
        try:
            data = s.recv(65536)
        except socket.timeout:
            break
        now = time.perf_counter()
        if t_end is None:
            t_end = now + seconds
        if now > t_end:
            break
        # MAVLink 2: sysid at byte 5, msgid bytes 7..9; the datagram bundles the step's messages
        i = 0
        while i + 12 <= len(data) and data[i] == 0xFD:
            plen = data[i + 1]
            if int.from_bytes(data[i + 7:i + 10], "little") == LPN_ID:
                arrivals.setdefault(data[i + 5], []).append(now)
            i += 12 + plen + (13 if data[i + 2] & 1 else 0)
    result_q.put({k: np.diff(v).tolist() for k, v in arrivals.items()})


async def bench_jitter(followers: int, seconds: float):
    ctx = mp.get_context("spawn")
    port_q, result_q = ctx.Queue(), ctx.Queue()
    proc = ctx.Process(target=_receiver, args=(port_q, result_q, seconds), daemon=True)
    proc.start()
    port = port_q.get(timeout=30)
    gcs = _sink()
    opts = FleetOptions(gcs_addr=gcs.getsockname(), gcs_base_port=0, sup_base_port=0,
                        sup_target_base_port=port, followers=followers)
    try:
        async with Fleet(load_scenario(), opts) as fleet:
            c0, w0 = time.process_time(), time.perf_counter()
            await asyncio.sleep(seconds + 1.0)
            cpu = 100.0 * (time.process_time() - c0) / (time.perf_counter() - w0)
            overruns = fleet.stats.pacing_overruns
    finally:
        gcs.close()
    periods = await asyncio.get_running_loop().run_in_executor(None, result_q.get, True, 60)
    proc.join(10)
    per_vehicle_p99_dev = []
    all_p = []
    for sysid, p in periods.items():
        p = np.array(p[5:]) * 1000.0
        all_p.append(p)
        per_vehicle_p99_dev.append(np.percentile(np.abs(p - 20.0), 99))
    allp = np.concatenate(all_p)
    return dict(vehicles=len(periods), cpu_percent=cpu, overruns=overruns,
                p1_ms=float(np.percentile(allp, 1)), p50_ms=float(np.percentile(allp, 50)),
                p99_ms=float(np.percentile(allp, 99)), worst_vehicle_p99_dev_ms=float(max(per_vehicle_p99_dev)))


class InstantResponder(asyncio.DatagramProtocol):
    """Answers every LOCAL_POSITION_NED with a zero-acceleration setpoint carrying its time_boot_ms."""

    def __init__(self):
        self.codec = MavCodec(251, 191)
        self.transport = None
        self.answered = 0

    def connection_made(self, transport):
        self.transport = transport

    def datagram_received(self, data, addr):
        # peek at the MAVLink 2 headers and decode only LOCAL_POSITION_NED (the rest of the bundle is skipped)
        i = 0
        while i + 12 <= len(data) and data[i] == 0xFD:
            end = i + 12 + data[i + 1] + (13 if data[i + 2] & 1 else 0)
            if data[i + 5] > 1 and int.from_bytes(data[i + 7:i + 10], "little") == LPN_ID:
                for msg in self.codec.decode(data[i:end]):
                    self.transport.sendto(self.codec.encode(
                        accel_setpoint(msg.get_srcSystem(), msg.time_boot_ms, (0.0, 0.0, 0.0))), addr)
                    self.answered += 1
            i = end


async def bench_lockstep(sim_seconds: float):
    loop = asyncio.get_running_loop()
    transport, responder = await loop.create_datagram_endpoint(InstantResponder, local_addr=("127.0.0.1", 0))
    gcs = _sink()
    opts = FleetOptions(gcs_addr=gcs.getsockname(), gcs_base_port=0, sup_base_port=0, lockstep=True,
                        lockstep_wait_all=True, sup_target_base_port=transport.get_extra_info("sockname")[1],
                        sup_single_port=True)
    try:
        async with Fleet(load_scenario(), opts) as fleet:
            await fleet.wait_time(0.5)
            t0, w0 = fleet.t_s, time.perf_counter()
            await fleet.wait_time(t0 + sim_seconds)
            wall = time.perf_counter() - w0
            timeouts = fleet.stats.lockstep_timeouts
    finally:
        transport.close()
        gcs.close()
    return dict(speedup=sim_seconds / wall, wall_s=wall, timeouts=timeouts, answered=responder.answered)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="shorter runs")
    args = ap.parse_args()
    k = 0.4 if args.quick else 1.0
    cpu = asyncio.run(bench_cpu(10 * k))
    print(f"[1] 1+4 vehicles, real time, 50 Hz: CPU {cpu:.1f} % of one core (target < 10 %)")
    j = asyncio.run(bench_jitter(100, 15 * k))
    print(f"[2] 1+100 vehicles, real time: LOCAL_POSITION_NED period p1 {j['p1_ms']:.2f} ms, p50 {j['p50_ms']:.2f} "
          f"ms, p99 {j['p99_ms']:.2f} ms; worst vehicle p99 |period-20 ms| {j['worst_vehicle_p99_dev_ms']:.2f} ms "
          f"(target <= 2 ms); {j['vehicles']} vehicles heard; fleet CPU {j['cpu_percent']:.0f} %; "
          f"{j['overruns']} overruns")
    ls = asyncio.run(bench_lockstep(20 * k))
    print(f"[3] lockstep + instant responder, 1+4 vehicles: {ls['speedup']:.1f}x real time (target >= 50x); "
          f"{ls['timeouts']} timeouts, {ls['answered']} answers")


if __name__ == "__main__":
    main()
