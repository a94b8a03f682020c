#!/usr/bin/env python3
"""``mavform campaign`` throughput against a serial loop in the same run (issue 13; run by hand,
docs/campaigns.md has the measured numbers).

    python benchmarks/bench_campaign.py [--runs 1000] [--serial 50] [--workers 2] [--out DIR] [--json OUT]

1. A serial loop: the first ``--serial`` draws of the family flown one after the other in this process
   (:func:`mavform.campaign.task.run_serial`, the same function the workers call), with an empty gains cache.
2. The campaign: ``mavform campaign --family FAMILY --runs N --workers W --out DIR`` as a subprocess (LocalCluster
   start-up included), with another empty gains cache, so that neither run reads gains the other solved.
3. The ceiling: the serial loop's draws split over ``--workers`` plain processes at once (no Dask; spawned
   fresh, each with its own empty gains cache): what this machine gives that many CPU-bound processes (a
   shared or hyper-threaded 2-core machine gives less than 2×).

Reported: the wall times, the throughputs (runs/s; the serial loop's on its subset) and the ratios to the serial
loop (the target of the issue: ≥ 1.8 with 2 workers; the ceiling's beside it), the load average before and after.
BLAS threads are 1 everywhere.
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import json  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402


def serial(family_arg: str, runs: int, cache: Path) -> dict:
    """The serial loop over draws 0 … runs − 1 with the gains cache in ``cache``."""
    os.environ["MAVFORM_CACHE_DIR"] = str(cache)
    from mavform.campaign.store import open_family
    from mavform.campaign.task import run_serial

    family, _, base = open_family(family_arg)
    t0 = time.perf_counter()
    results = run_serial(family, base, range(runs), clock=time.perf_counter)
    wall = time.perf_counter() - t0
    return {"runs": runs, "wall_s": wall, "runs_per_s": runs / wall,
            "errors": sum(r["error"] is not None for r in results)}


def _half(args: tuple) -> float:
    """One process of the ceiling baseline: draws ``indices`` with the gains cache ``cache``; its wall time."""
    family_arg, indices, cache = args
    os.environ["MAVFORM_CACHE_DIR"] = str(cache)
    from mavform.campaign.store import open_family
    from mavform.campaign.task import run_serial

    family, _, base = open_family(family_arg)
    t0 = time.perf_counter()
    run_serial(family, base, indices)
    return time.perf_counter() - t0


def ceiling(family_arg: str, runs: int, workers: int, cache: Path) -> dict:
    """The machine's own parallel ceiling for this work, no Dask: the serial loop's draws split over ``workers``
    plain processes started together, each a fresh interpreter (spawned, as a Dask worker is: it pays its own
    imports and first solves) with its own empty gains cache. A shared or hyper-threaded 2-core machine gives
    less than 2x here; the campaign's ratio is to be read against this one."""
    import multiprocessing

    parts = [list(range(runs))[k::workers] for k in range(workers)]
    ctx = multiprocessing.get_context("spawn")
    t0 = time.perf_counter()
    with ctx.Pool(workers) as pool:
        walls = pool.map(_half, [(family_arg, part, cache / f"part{k}") for k, part in enumerate(parts)])
    wall = time.perf_counter() - t0
    return {"runs": runs, "workers": workers, "wall_s": wall, "runs_per_s": runs / wall, "process_walls_s": walls}


def campaign(family_arg: str, runs: int, workers: int, out: Path, cache: Path) -> dict:
    """``mavform campaign`` as a subprocess with the gains cache in ``cache``."""
    env = {**os.environ, "MAVFORM_CACHE_DIR": str(cache)}
    cmd = ["mavform", "campaign", "--family", family_arg, "--runs", str(runs), "--workers", str(workers),
           "--out", str(out), "--no-report"]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, env=env, stderr=subprocess.PIPE, text=True)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"bench_campaign: {' '.join(cmd)} exited with {proc.returncode}: {proc.stderr[-2000:]}")
    state = json.loads((out / "campaign.json").read_text())
    return {"runs": runs, "workers": workers, "wall_s": wall, "runs_per_s": runs / wall,
            "errors": state["errors"], "command": " ".join(cmd), "log_tail": proc.stderr.splitlines()[-4:]}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--family", default="paper", help="family file or built-in name (default: paper)")
    ap.add_argument("--runs", type=int, default=1000)
    ap.add_argument("--serial", type=int, default=50, help="draws in the serial loop (a subset of the campaign's)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", type=Path, default=None, help="campaign folder (default: a new temporary folder)")
    ap.add_argument("--json", type=Path, default=None, help="write the numbers here too")
    args = ap.parse_args()
    out = args.out or Path(tempfile.mkdtemp(prefix="bench-campaign-")) / "campaign"
    caches = Path(tempfile.mkdtemp(prefix="bench-campaign-cache-"))
    doc = {"load_before": os.getloadavg(), "cpus": os.cpu_count()}
    doc["serial"] = serial(args.family, args.serial, caches / "serial")
    print(f"serial: {doc['serial']['runs']} draws in {doc['serial']['wall_s']:.1f} s = "
          f"{doc['serial']['runs_per_s']:.3f} runs/s", flush=True)
    doc["ceiling"] = ceiling(args.family, args.serial, args.workers, caches / "ceiling")
    doc["ceiling"]["speedup"] = doc["ceiling"]["runs_per_s"] / doc["serial"]["runs_per_s"]
    print(f"ceiling: the same {args.serial} draws on {args.workers} plain processes in "
          f"{doc['ceiling']['wall_s']:.1f} s = {doc['ceiling']['speedup']:.2f}x the serial loop (no Dask)",
          flush=True)
    doc["load_between"] = os.getloadavg()
    doc["campaign"] = campaign(args.family, args.runs, args.workers, out, caches / "campaign")
    doc["load_after"] = os.getloadavg()
    doc["speedup"] = doc["campaign"]["runs_per_s"] / doc["serial"]["runs_per_s"]
    doc["out"] = str(out)
    print(f"campaign: {args.runs} draws on {args.workers} workers in {doc['campaign']['wall_s']:.1f} s = "
          f"{doc['campaign']['runs_per_s']:.3f} runs/s; throughput {doc['speedup']:.2f}x the serial loop "
          f"(target >= 1.8x; the machine's ceiling in this run {doc['ceiling']['speedup']:.2f}x); load average "
          f"before {doc['load_before'][0]:.2f}, between "
          f"{doc['load_between'][0]:.2f}, after {doc['load_after'][0]:.2f}; folder {out}", flush=True)
    if args.json:
        args.json.write_text(json.dumps(doc, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
