#!/usr/bin/env python3
"""The baseline of the real-time rows: a minimal pymavlink echo supervisor on the same fleet (run by hand:
``python benchmarks/bench_echo.py [--followers 100] [--seconds 9]``).

The fleet runs in its own process exactly as in ``bench_supervisor.py`` [3] (``python -m sitl.cli --followers N
--sup-single-port``). In place of the supervisor, one blocking loop in another process decodes every datagram
with pymavlink's own parser (``MAVLink.parse_buffer``) and answers each follower's LOCAL_POSITION_NED at once
with a SET_POSITION_TARGET_LOCAL_NED for that sample (pymavlink ``*_encode(...).pack``): no formation law, no
waiting for the rest of the sample set. What it measures is what any Python MAVLink supervisor pays for the
transport on this machine at this moment:

* per vehicle: the datagram with a follower's sample received -> ITS setpoint sent (the same definition as the
  supervisor's ``vehicle_latency_us``), p50/p99, ms;
* answers later than one period (20 ms) after their sample (the vehicles are not armed, so the fleet's own
  missed-step count does not apply; this is the echo's equivalent);
* CPU of both processes, % of one core, after a 1 s warm-up.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
PERIOD_S = 0.02


def _cpu_s(pid: int) -> float:
    """utime + stime of a process, s (Linux /proc)."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _echo(port_q, result_q, seconds: float, warmup_s: float) -> None:
    """The echo supervisor: blocking recvfrom, pymavlink decode, one pymavlink setpoint per follower sample."""
    from pymavlink.dialects.v20 import common as mavlink

    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)
    s.bind(("127.0.0.1", 0))
    port_q.put(s.getsockname()[1])
    s.settimeout(10.0)
    rx = mavlink.MAVLink(None)
    tx = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    perf = time.perf_counter
    lat: list[float] = []
    t_start = t_end = cpu0 = None
    answered = 0
    while True:
        try:
            data, addr = s.recvfrom(65536)
        except socket.timeout:
            break
        now = perf()
        if t_start is None:
            t_start = now + warmup_s
            t_end = t_start + seconds
        if now > t_end:
            break
        measuring = now >= t_start
        if measuring and cpu0 is None:
            cpu0 = time.process_time()
        for msg in rx.parse_buffer(data) or ():
            if msg.get_msgId() != mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED or msg.get_srcSystem() <= 1:
                continue
            sp = tx.set_position_target_local_ned_encode(msg.time_boot_ms, msg.get_srcSystem(), 1,
                                                         mavlink.MAV_FRAME_LOCAL_NED, 3135,
                                                         0, 0, 0, 0, 0, 0, 0.0, 0.0, 0.0, 0, 0)
            s.sendto(sp.pack(tx), addr)
            answered += 1
            if measuring:
                lat.append(perf() - now)
    cpu = (time.process_time() - cpu0) / seconds if cpu0 is not None else float("nan")
    result_q.put((lat, cpu, answered))


def run_echo(followers: int, seconds: float = 9.0, warmup_s: float = 1.0) -> dict:
    """The fleet of ``followers`` in its own process answered by the echo supervisor; the figures of the module
    docstring (latencies in ms, CPU in % of one core)."""
    ctx = mp.get_context("spawn")
    port_q, result_q = ctx.Queue(), ctx.Queue()
    echo = ctx.Process(target=_echo, args=(port_q, result_q, seconds, warmup_s), daemon=True)
    echo.start()
    port = port_q.get(timeout=60)
    fleet = subprocess.Popen(
        [sys.executable, "-m", "sitl.cli", "--followers", str(followers), "--sup-single-port",
         "--sup-target", f"127.0.0.1:{port}", "--gcs", "127.0.0.1:9", "--gcs-base-port", "0",
         "--sup-base-port", "0"], cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        time.sleep(warmup_s)
        c0, w0 = _cpu_s(fleet.pid), time.perf_counter()
        lat, cpu_echo, answered = result_q.get(timeout=seconds + warmup_s + 120)
        cpu_fleet = (_cpu_s(fleet.pid) - c0) / (time.perf_counter() - w0)
    finally:
        fleet.terminate()
        fleet.wait(10)
        echo.join(10)
    v = np.asarray(lat) * 1e3 if lat else np.full(1, np.nan)
    return {"veh_p50": float(np.percentile(v, 50)), "veh_p99": float(np.percentile(v, 99)),
            "late": int(np.count_nonzero(v > PERIOD_S * 1e3)), "answers": answered,
            "cpu_echo": 100 * cpu_echo, "cpu_fleet": 100 * cpu_fleet}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--followers", type=int, default=100)
    ap.add_argument("--seconds", type=float, default=9.0)
    ns = ap.parse_args()
    r = run_echo(ns.followers, ns.seconds)
    print(f"pymavlink echo supervisor, {ns.followers} followers, {ns.seconds:g} s: per vehicle sample -> its "
          f"setpoint p50 {r['veh_p50']:.2f} ms, p99 {r['veh_p99']:.2f} ms; {r['late']} of {r['answers']} answers "
          f"later than 20 ms; CPU echo {r['cpu_echo']:.0f} %, fleet {r['cpu_fleet']:.0f} %; "
          f"load {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
