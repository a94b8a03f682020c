"""Supervisor benchmarks (run by hand: ``python benchmarks/bench_supervisor.py [--quick]``); prints the figures.

1. The 40 s paper scenario end to end over MAVLink/UDP in lockstep (fleet + supervisor in one process):
   wall time (target <= 4 s, i.e. >= 10x real time).
2. Real time, 100 followers at 50 Hz (fleet paced at speedup 1, same process): p50/p99/max latency from the
   first datagram of a sample set to the last setpoint sent for it (target p99 <= 5 ms), and dropped ticks.
3. One FormationCore.tick for 100 followers (target < 1 ms).
"""

from __future__ import annotations

import argparse
import asyncio
import dataclasses
import tempfile
import time
from pathlib import Path

import numpy as np

from mavform.core.formation import FormationCore
from mavform.core.gains import hand_gains
from mavform.scenario import load_scenario
from mavform.supervisor import Supervisor, SupervisorOptions
from sitl.fleet import Fleet, FleetOptions
from sitl.world import initial_states


async def _fly(scn, *, lockstep: bool, speedup: float, tlog: Path | None, latency: bool = False,
               followers: int | None = None, set_timeout_s: float = 0.004):
    opts = SupervisorOptions(base_port=0, shared_port=True, gcs_addr=("127.0.0.1", 9),
                             set_timeout_s=set_timeout_s, discover_timeout_s=60)
    async with Supervisor(scn, hand_gains(), opts, tlog_path=tlog, duration_s=scn.duration_s) as sup:
        sup.record_latency = latency
        fopts = FleetOptions(gcs_addr=("127.0.0.1", 9), gcs_base_port=0, sup_base_port=0,
                             sup_target_base_port=sup.ports[0], sup_single_port=True, speedup=speedup,
                             lockstep=lockstep, lockstep_timeout_s=0.25, followers=followers)
        async with Fleet(scn, fopts) as fleet:
            t0 = time.perf_counter()
            await sup.run()
            wall = time.perf_counter() - t0
            return sup, fleet, wall


def bench_lockstep(duration: float) -> None:
    scn = dataclasses.replace(load_scenario(), duration_s=duration)
    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        sup, fleet, wall = asyncio.run(_fly(scn, lockstep=True, speedup=50.0, tlog=Path(d) / "b.tlog"))
        total = time.perf_counter() - t0
    sim = fleet.t_s
    print(f"[1] lockstep {duration:g} s scenario over MAVLink: {total:.2f} s wall in total "
          f"(formation {wall:.2f} s; {sim:.1f} s simulated incl. start-up; {sim / total:.1f}x real time); "
          f"ticks {sup.counters.ticks}, missing {sup.counters.samples_missing}, lockstep timeouts "
          f"{fleet.stats.lockstep_timeouts}   target <= 4 s")


def bench_realtime(n: int, duration: float) -> None:
    scn = dataclasses.replace(load_scenario().with_followers(n), duration_s=duration, faults=())
    sup, fleet, wall = asyncio.run(_fly(scn, lockstep=False, speedup=1.0, tlog=None, latency=True,
                                        set_timeout_s=0.010))
    lat = np.array(sup.latencies_us[60:]) / 1000.0       # skip the start-up
    proc = np.array(sup.processing_us[60:]) / 1000.0
    c = sup.counters
    print(f"[2] real time, {n} followers at 50 Hz, {duration:g} s, fleet in the same process: "
          f"last sample of a set -> last setpoint p50 {np.percentile(proc, 50):.2f} ms, "
          f"p99 {np.percentile(proc, 99):.2f} ms; first sample of a set -> last setpoint "
          f"p50 {np.percentile(lat, 50):.2f} ms, "
          f"p99 {np.percentile(lat, 99):.2f} ms, max {lat.max():.2f} ms over {lat.size} ticks; dropped ticks "
          f"{c.dropped_ticks}, incomplete sets {c.incomplete_sets}, samples missing {c.samples_missing}; "
          f"fleet pacing overruns {fleet.stats.pacing_overruns}   target p99 <= 5 ms, no dropped ticks")


def bench_tick(n: int, reps: int = 2000) -> None:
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
    t = np.array(times) * 1e3
    print(f"[3] FormationCore.tick, {n} followers: median {np.median(t):.3f} ms, p99 {np.percentile(t, 99):.3f} ms"
          f"   target < 1 ms")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="shorter runs")
    ns = ap.parse_args()
    bench_tick(100)
    bench_lockstep(10.0 if ns.quick else 40.0)
    bench_realtime(100, 5.0 if ns.quick else 20.0)


if __name__ == "__main__":
    main()
