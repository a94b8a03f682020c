#!/usr/bin/env python3
"""Benchmark the work done before a command is useful (issue "Fast at every size"): run by hand, prints
figures; never a timed test.

* ``import mavform.cli`` in a new process (no cvxpy, no matplotlib: ``-X importtime`` names the heaviest);
* ``mavform supervise`` from the process start to its ``listening on udp ...`` line (target ≤ 1 s), against no
  fleet (``--discover-timeout 1``, one free port), with a cold gains cache (an empty ``MAVFORM_CACHE_DIR``) and a
  warm one (filled by the cold run);
* ``mavform reproduce`` wall time (3 controllers, 8 figures; target ≤ 3 s for Section 5), cold and warm, on the
  built-in scenario and on its 20-follower version (``Scenario.with_followers(20)`` written as a
  ``base = "paper"`` scenario file).

Every run gets its own cache folder under a temporary directory: the user's cache is never read or written.

    python benchmarks/bench_startup.py [--repeat 3] [--skip-20]
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

CLI = [sys.executable, "-m", "mavform.cli"]


def _env(cache_dir: Path) -> dict:
    return {**os.environ, "MAVFORM_CACHE_DIR": str(cache_dir)}


def import_time(repeat: int) -> tuple[float, list[tuple[int, str]]]:
    """Best wall time of ``import mavform.cli`` in a new process, and the heaviest imports of the last run."""
    walls, heavy = [], []
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = subprocess.run([sys.executable, "-X", "importtime", "-c", "import mavform.cli"], check=True,
                             capture_output=True, text=True)
        walls.append(time.perf_counter() - t0)
        rows = []
        for line in out.stderr.splitlines():
            parts = line.split("|")
            if len(parts) == 3 and parts[1].strip().isdigit():
                rows.append((int(parts[1]), parts[2].rstrip()))
        top = {name.strip() for _, name in rows}
        heavy = sorted(rows, reverse=True)[:6]
        for mod in ("cvxpy", "clarabel", "matplotlib"):
            if mod in top:
                print(f"  warning: import mavform.cli loads {mod}")
    return min(walls), heavy


def supervise_to_listening(cache_dir: Path, run_dir: Path, scenario: str | None = None) -> float:
    """Seconds from the process start to the ``listening`` line on stdout (the process is then stopped)."""
    cmd = [*CLI, "supervise", "--base-port", "0", "--single-port", "--discover-timeout", "1", "--no-figures",
           "--out", str(run_dir)]
    if scenario:
        cmd += ["--scenario", scenario]
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=_env(cache_dir))
    try:
        for line in proc.stdout:
            if "listening" in line:
                return time.perf_counter() - t0
        raise RuntimeError(f"no 'listening' line: {proc.stderr.read().strip()}")
    finally:
        proc.kill()
        proc.wait()


def reproduce_wall(cache_dir: Path, run_dir: Path, scenario: str | None = None) -> float:
    cmd = [*CLI, "reproduce", "--out", str(run_dir)]
    if scenario:
        cmd += ["--scenario", scenario]
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, env=_env(cache_dir))
    return time.perf_counter() - t0


def _toml_matrix(a) -> str:
    return "[" + ", ".join("[" + ", ".join(f"{float(x):g}" for x in row) + "]" for row in a) + "]"


def write_followers_scenario(n: int, folder: Path) -> Path:
    """``load_scenario().with_followers(n)`` as a scenario file over the built-in one (graph and offsets)."""
    from mavform.scenario import load_scenario

    scn = load_scenario().with_followers(n)
    path = folder / f"paper{n}.toml"
    path.write_text(
        'base = "paper"\n\n[graph]\n'
        f"pinning = [{', '.join(f'{float(x):g}' for x in scn.pinning)}]\n"
        f"adjacency = {_toml_matrix(scn.adjacency)}\n\n[formation]\n"
        f"offsets_m = {_toml_matrix(scn.offsets_m)}\n")
    return path


def cold_warm(fn, repeat: int, root: Path, label: str, **kw) -> None:
    """``fn`` with a new, empty cache folder (cold) and then again with the same folder (warm), ``repeat``
    times; prints best and median of each."""
    cold, warm = [], []
    for k in range(repeat):
        cache = root / f"cache-{label}-{k}"
        cold.append(fn(cache, root / f"run-{label}-{k}-cold", **kw))
        warm.append(fn(cache, root / f"run-{label}-{k}-warm", **kw))
    print(f"{label}: cold cache best {min(cold):.2f} s, median {statistics.median(cold):.2f} s; "
          f"warm cache best {min(warm):.2f} s, median {statistics.median(warm):.2f} s")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--skip-20", action="store_true", help="skip the 20-follower scenario")
    args = parser.parse_args()

    print(f"load: {os.getloadavg()[0]:.2f} (1 min), cores: {os.cpu_count()}")
    best, heavy = import_time(args.repeat)
    print(f"import mavform.cli (new process): best {best:.2f} s; heaviest (cumulative us): "
          + ", ".join(f"{name.strip()} {us}" for us, name in heavy[1:]))
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        cold_warm(supervise_to_listening, args.repeat, root, "`mavform supervise` start -> listening, paper")
        cold_warm(reproduce_wall, args.repeat, root, "`mavform reproduce` wall, paper (target <= 3 s warm)")
        if not args.skip_20:
            twenty = str(write_followers_scenario(20, root))
            cold_warm(supervise_to_listening, args.repeat, root, "`mavform supervise` start -> listening, 20 followers",
                      scenario=twenty)
            cold_warm(reproduce_wall, args.repeat, root, "`mavform reproduce` wall, 20 followers", scenario=twenty)
    return 0


if __name__ == "__main__":
    sys.exit(main())
