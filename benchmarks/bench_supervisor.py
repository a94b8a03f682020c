"""Supervisor benchmarks (run by hand: ``python benchmarks/bench_supervisor.py [--quick] [--repeat R]``).

1. One FormationCore.tick for 100 followers (target < 1 ms).
2. The 40 s paper scenario end to end over MAVLink/UDP in lockstep (fleet + supervisor in one process):
   wall time (target <= 4 s, i.e. >= 10x real time).
3. Real time at 50 Hz, the fleet in ITS OWN PROCESS (``python -m sitl.cli --followers N --sup-single-port``), so
   the fleet's and the supervisor's event loops do not share one core; 4 and 100 followers, 9 s of formation
   (the scenario's faults start at 10 s, so every detection here is a false alarm). Latencies, wall clock:
     * set -> out: the datagram that completes a sample set received -> the last setpoint of that tick sent
       (the supervisor's own latency);
     * per vehicle: a follower's sample received -> ITS setpoint sent (what the vehicle sees, minus the wire);
       it includes the wait for the rest of the set, i.e. the fleet's send spread;
     * first -> out: the first datagram of a set -> the last setpoint sent (includes the whole spread).
   Also dropped ticks (sample sets never seen), incomplete sets, setpoints that missed their step (the echo
   differed), false detections, and CPU of both processes (% of one core).
   Target (issue 5): 100 followers, p99 telemetry-to-setpoint <= 5 ms and no dropped ticks.

Each figure is repeated ``--repeat`` times: best and spread are printed, with the load average (shared machine).
"""

from __future__ import annotations

import argparse
import asyncio
import dataclasses
import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from mavform.core.formation import FormationCore
from mavform.core.gains import hand_gains
from mavform.plant.world import initial_states
from mavform.scenario import load_scenario
from mavform.supervisor import Supervisor, SupervisorOptions
from sitl.fleet import Fleet, FleetOptions

ROOT = Path(__file__).resolve().parents[1]


def load() -> str:
    return "load average " + " ".join(f"{x:.2f}" for x in os.getloadavg())


def spread(values, fmt="{:.2f}") -> str:
    v = np.asarray(values, dtype=float)
    return f"{fmt.format(v.min())} (runs {fmt.format(v.min())}..{fmt.format(v.max())})"


# -- 1. one tick ---------------------------------------------------------------------------------------------
def bench_tick(n: int, reps: int = 2000) -> float:
    scn = load_scenario().with_followers(n)
    core = FormationCore(scn, hand_gains())
    xi0, xi = initial_states(scn)
    fresh = np.ones(n, dtype=bool)
    core.tick(0.0, xi, xi0, leader_accel=np.zeros(3), fresh=fresh)
    times = []
    for k in range(1, reps + 1):
        t0 = time.perf_counter()
        core.tick(k * scn.dt_s, xi, xi0, leader_accel=np.zeros(3), fresh=fresh)
        times.append(time.perf_counter() - t0)
    return float(np.median(times) * 1e3)


# -- 2. lockstep, one process --------------------------------------------------------------------------------
async def _fly_lockstep(scn, tlog: Path):
    opts = SupervisorOptions(base_port=0, shared_port=True, gcs_addr=("127.0.0.1", 9), set_timeout_s=0.1,
                             discover_timeout_s=60)
    async with Supervisor(scn, hand_gains(), opts, tlog_path=tlog, duration_s=scn.duration_s) as sup:
        fopts = FleetOptions(gcs_addr=("127.0.0.1", 9), gcs_base_port=0, sup_base_port=0,
                             sup_target_base_port=sup.ports[0], sup_single_port=True, speedup=50.0,
                             lockstep=True, lockstep_timeout_s=0.25)
        async with Fleet(scn, fopts) as fleet:
            await sup.run()
            return sup, fleet


def bench_lockstep(duration: float) -> tuple[float, float]:
    scn = dataclasses.replace(load_scenario(), duration_s=duration)
    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        sup, fleet = asyncio.run(_fly_lockstep(scn, Path(d) / "b.tlog"))
        wall = time.perf_counter() - t0
    return wall, fleet.t_s


# -- 3. real time, the fleet in its own process --------------------------------------------------------------
def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _cpu_ticks(pid: int) -> float:
    """utime + stime of a process, s (Linux /proc)."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


async def _fly_realtime(n: int, duration: float, port: int):
    scn = dataclasses.replace(load_scenario().with_followers(n), duration_s=duration)
    opts = SupervisorOptions(base_port=port, shared_port=True, gcs_addr=("127.0.0.1", 9), set_timeout_s=0.010,
                             discover_timeout_s=60)
    fleet = subprocess.Popen(
        [sys.executable, "-m", "sitl.cli", "--followers", str(n), "--sup-single-port",
         "--sup-target", f"127.0.0.1:{port}", "--gcs", "127.0.0.1:9", "--gcs-base-port", "0",
         "--sup-base-port", "0"], cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        async with Supervisor(scn, hand_gains(), opts, tlog_path=None, duration_s=duration) as sup:
            while sup.t_s is None or sup.t_s < 1.0:           # start-up (discovery, warm-up, arming) excluded
                await asyncio.sleep(0.01)
            sup.record_latency = True
            c0 = {k: v for k, v in vars(sup.counters).items()}
            cpu_sup, cpu_fleet, wall = time.process_time(), _cpu_ticks(fleet.pid), time.perf_counter()
            await sup.run()
            wall = time.perf_counter() - wall
            cpu_sup = (time.process_time() - cpu_sup) / wall
            cpu_fleet = (_cpu_ticks(fleet.pid) - cpu_fleet) / wall
            sup.record_latency = False
            counters = {k: v - c0[k] for k, v in vars(sup.counters).items()}
    finally:
        fleet.terminate()
        fleet.wait(10)
    return sup, counters, cpu_sup, cpu_fleet


def bench_realtime(n: int, duration: float) -> dict:
    sup, c, cpu_sup, cpu_fleet = asyncio.run(_fly_realtime(n, duration, _free_port()))
    proc = np.array(sup.processing_us) / 1e3
    first = np.array(sup.latencies_us) / 1e3
    veh = np.concatenate(sup.vehicle_latency_us) / 1e3 if sup.vehicle_latency_us else np.zeros(1)
    veh = veh[veh > 0]
    return {
        "ticks": c["ticks"], "dropped": c["dropped_ticks"], "incomplete": c["incomplete_sets"],
        "missing": c["samples_missing"], "echo_late": c["echo_mismatch"], "false_detections": c["detections"],
        "set_p50": np.percentile(proc, 50), "set_p99": np.percentile(proc, 99), "set_max": proc.max(),
        "veh_p50": np.percentile(veh, 50), "veh_p99": np.percentile(veh, 99),
        "first_p50": np.percentile(first, 50), "first_p99": np.percentile(first, 99),
        "cpu_sup": 100 * cpu_sup, "cpu_fleet": 100 * cpu_fleet,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="shorter runs, one repetition")
    ap.add_argument("--repeat", type=int, default=3, help="repetitions of each figure (default 3)")
    ap.add_argument("--followers", type=int, nargs="*", default=[4, 100], help="real-time fleet sizes")
    ap.add_argument("--only", choices=["tick", "lockstep", "realtime"], default=None)
    ns = ap.parse_args()
    reps = 1 if ns.quick else ns.repeat
    print(f"{os.cpu_count()} cores; {load()}")
    if ns.only in (None, "tick"):
        t = [bench_tick(100) for _ in range(reps)]
        print(f"[1] FormationCore.tick, 100 followers: median {spread(t, '{:.3f}')} ms   target < 1 ms")
    if ns.only in (None, "lockstep"):
        dur = 10.0 if ns.quick else 40.0
        runs = [bench_lockstep(dur) for _ in range(reps)]
        walls = [w for w, _ in runs]
        print(f"[2] lockstep {dur:g} s scenario over MAVLink (one process): wall {spread(walls)} s "
              f"({runs[0][1]:.1f} s simulated incl. start-up; best {runs[0][1] / min(walls):.1f}x real time)   "
              f"target <= 4 s; {load()}")
    if ns.only in (None, "realtime"):
        dur = 5.0 if ns.quick else 9.0
        for n in ns.followers:
            rs = [bench_realtime(n, dur) for _ in range(reps)]
            col = {k: [r[k] for r in rs] for k in rs[0]}
            print(f"[3] real time, {n} followers at 50 Hz, {dur:g} s, fleet in its own process; {load()}")
            print(f"    set complete -> last setpoint  p50 {spread(col['set_p50'])} ms, "
                  f"p99 {spread(col['set_p99'])} ms, max {spread(col['set_max'])} ms")
            print(f"    per vehicle sample -> its setpoint  p50 {spread(col['veh_p50'])} ms, "
                  f"p99 {spread(col['veh_p99'])} ms")
            print(f"    first datagram of a set -> last setpoint  p50 {spread(col['first_p50'])} ms, "
                  f"p99 {spread(col['first_p99'])} ms")
            print(f"    ticks {col['ticks']}, dropped ticks {col['dropped']}, incomplete sets {col['incomplete']}, "
                  f"samples missing {col['missing']}, setpoints that missed their step {col['echo_late']}, "
                  f"false detections {col['false_detections']}")
            print(f"    CPU (% of one core): supervisor {spread(col['cpu_sup'], '{:.0f}')}, "
                  f"fleet {spread(col['cpu_fleet'], '{:.0f}')}")
            print("    target (100 followers): p99 <= 5 ms, no dropped ticks")


if __name__ == "__main__":
    main()
