#!/usr/bin/env python3
"""Benchmark the offline path (issue 2): run by hand, prints figures; never a timed test.

* the whole `mavform reproduce` job: the 40 s scenario, all three controllers and all figures, with the gains in
  the gains cache (target ≤ 3 s) and with an empty cache (the synthesis included);
* the closed loop alone, one controller, no figures (target: faster than 100x real time, i.e. < 0.4 s);
* one FormationCore.tick for 100 followers (target < 1 ms).

    python benchmarks/bench_reproduce.py [--repeat 5]

The gains cache is a temporary folder ($MAVFORM_CACHE_DIR), never the user's.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time

import numpy as np


def best_of(fn, repeat: int) -> tuple[float, float]:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times), statistics.median(times)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeat", type=int, default=5)
    args = parser.parse_args()
    cache = tempfile.TemporaryDirectory(prefix="mavform-bench-cache-")
    os.environ["MAVFORM_CACHE_DIR"] = cache.name        # before any gains are asked for; the children inherit it

    from mavform.core.formation import FormationCore
    from mavform.gains_default import default_gains
    from mavform.reproduce import simulate
    from mavform.scenario import load_scenario
    from mavform.plant.world import fleet_state

    print(f"load: {os.getloadavg()[0]:.2f} (1 min), cores: {os.cpu_count()}")
    scn = load_scenario()
    for source in ("hand", "synthesized"):
        gains = default_gains(scn, source)
        best, med = best_of(lambda: simulate(scn, gains, "proposed"), args.repeat)
        print(f"closed loop, proposed, {source:11s}: best {best:.3f} s, median {med:.3f} s "
              f"-> {scn.duration_s / best:.0f}x real time (target > 100x)")

    gains = default_gains(scn, "hand")
    for n in (4, 100):
        s = scn.with_followers(n)
        core = FormationCore(s, gains)
        xi = fleet_state(s).xi
        a0 = np.zeros(3)
        core.tick(0.0, xi[1:], xi[0], leader_accel=a0)
        samples = []
        for k in range(1, 2001):
            t0 = time.perf_counter()
            core.tick(0.02 * k, xi[1:], xi[0], leader_accel=a0)
            samples.append(time.perf_counter() - t0)
        samples = np.array(samples) * 1e6
        print(f"one tick, {n:3d} followers: median {np.median(samples):.0f} us, p99 {np.percentile(samples, 99):.0f} us"
              f" (target < 1000 us)")

    for label, cold in (("gains cached", False), ("empty cache: + synthesis", True)):
        walls = []
        for _ in range(min(args.repeat, 3)):
            with tempfile.TemporaryDirectory() as out, tempfile.TemporaryDirectory() as empty:
                env = {**os.environ, **({"MAVFORM_CACHE_DIR": empty} if cold else {})}
                t0 = time.perf_counter()
                subprocess.run([sys.executable, "-m", "mavform.cli", "reproduce", "--out", out], check=True,
                               stdout=subprocess.DEVNULL, env=env)
                walls.append(time.perf_counter() - t0)
        print(f"`mavform reproduce` (3 controllers x 40 s + 8 figures, new process, {label}): best {min(walls):.2f} s,"
              f" median {statistics.median(walls):.2f} s (target <= 3 s with the gains cached)")
    cache.cleanup()
    return 0


if __name__ == "__main__":
    sys.exit(main())
