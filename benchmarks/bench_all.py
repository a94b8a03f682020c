#!/usr/bin/env python3
"""Every figure of issue 12's table in one run, each beside the same run's baseline (run by hand; never a test).

    python benchmarks/bench_all.py [--quick] [--only realtime,offline,tick,reproduce,supervise,lockstep,synthesis]
                                   [--repeat R] [--followers 250,100]

The rows reuse the other benchmarks (imported, not copied): ``bench_supervisor`` (real time with the fleet in its
own process, one FormationCore tick, the lockstep flight), ``bench_sitl`` (the fleet with an instant responder),
``bench_startup`` (reproduce and supervise wall times), ``bench_synthesis`` (the random N = 100 digraph) and
``bench_echo`` (a minimal pymavlink echo supervisor). A baseline is measured in the same run, minutes apart at
most, so that a ratio means something on a shared machine:

| row | baseline |
|---|---|
| real time, N followers (supervisor vs fleet) | a pymavlink echo supervisor on the same fleet (``bench_echo``) |
| offline closed loop | the plant alone (RK4 + faults + wind, no controller) over the same 40 s |
| one FormationCore tick, 100 followers | the same tick at 4 followers |
| ``mavform reproduce`` wall | the same command with ``--no-figures``; CPU of the process tree beside the wall |
| ``mavform supervise`` start -> listening | ``import mavform.cli`` in a new process (the floor) |
| lockstep demo, 40 s | the fleet alone answered by an instant responder in another process (``bench_sitl`` [3]) |
| synthesis N = 100 | Section 5 (N = 4) in the same process; the first solve of a new process beside the warm one |

Every wall time is the best of ``--repeat`` (default 3; the real-time rows run once, they last seconds each);
the load average is printed per row and in the table (targets hold "at load <= 1.5"). The gains cache is a
temporary folder, never the user's. ``--quick``: one repetition, real time 4 s, lockstep on a 10 s scenario.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")   # as `mavform` does (mavform/cli/__init__.py), before numpy

import argparse  # noqa: E402
import json  # noqa: E402
import resource  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from dataclasses import dataclass  # noqa: E402
from pathlib import Path  # noqa: E402

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path[:0] = [str(HERE), str(ROOT)]

ROWS = ("realtime", "offline", "tick", "reproduce", "supervise", "lockstep", "synthesis")


@dataclass
class Row:
    figure: str
    now: str
    target: str
    baseline: str
    load: float


def _load() -> float:
    return os.getloadavg()[0]


def _say(row: Row) -> Row:
    print(f"  {row.figure}: {row.now} | target {row.target} | baseline {row.baseline} | load {row.load:.2f}",
          flush=True)
    return row


# ------------------------------------------------------------------------------------------------ real time

def rows_realtime(followers: list[int], seconds: float) -> list[Row]:
    import bench_echo
    import bench_supervisor

    targets = {250: ("5", 0), 100: ("3", 0)}
    rows = []
    for n in followers:
        load = _load()
        r = bench_supervisor.bench_realtime(n, seconds)
        e = bench_echo.run_echo(n, seconds)
        p99, missed = targets.get(n, ("-", 0))
        rows.append(_say(Row(
            f"real time, {n} followers: per-vehicle sample -> setpoint p50 / p99; missed steps; CPU sup / fleet",
            f"{r['veh_p50']:.2f} / {r['veh_p99']:.2f} ms; {r['echo_late']} of {r['ticks'] * n} setpoints missed "
            f"their step ({r['dropped']} dropped ticks); CPU {r['cpu_sup']:.0f} % / {r['cpu_fleet']:.0f} %",
            f"p99 <= {p99} ms, {missed} missed",
            f"pymavlink echo: {e['veh_p50']:.2f} / {e['veh_p99']:.2f} ms, {e['late']} answers > 20 ms; "
            f"CPU {e['cpu_echo']:.0f} % / {e['cpu_fleet']:.0f} %", load)))
    return rows


# ------------------------------------------------------------------------------------------------ offline loop

def _plant_alone(scn) -> None:
    """The offline loop's plant with no controller: what one 40 s run costs before any control."""
    import numpy as np

    from mavform.plant import physics
    from mavform.plant.world import fleet_faults, fleet_state, fleet_wind

    state, wind, faults = fleet_state(scn), fleet_wind(scn), fleet_faults(scn)
    u = np.zeros((scn.n_followers + 1, 3))
    for k in range(int(round(scn.duration_s / scn.dt_s)) + 1):
        t = k * scn.dt_s
        state, _ = physics.step(state, u + faults.total(u, t) + wind.value(t), scn.dt_s)
        wind.advance(scn.dt_s)


def _best(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def row_offline(repeat: int) -> Row:
    from mavform.gains_default import default_gains
    from mavform.reproduce import simulate
    from mavform.scenario import load_scenario

    scn = load_scenario()
    gains = default_gains(scn, "synthesized")
    load = _load()
    loop = _best(lambda: simulate(scn, gains, "proposed"), repeat)
    plant = _best(lambda: _plant_alone(scn), repeat)
    return _say(Row("offline closed loop, one controller (40 s, Section 5)",
                    f"{loop:.3f} s = {scn.duration_s / loop:.0f}x real time", ">= 200x",
                    f"plant alone {plant:.3f} s = {scn.duration_s / plant:.0f}x", load))


def row_tick(repeat: int) -> Row:
    import bench_supervisor

    load = _load()
    t100 = min(bench_supervisor.bench_tick(100) for _ in range(repeat))
    t4 = min(bench_supervisor.bench_tick(4) for _ in range(repeat))
    return _say(Row("one FormationCore tick, 100 followers (median of 2000)", f"{t100:.3f} ms", "<= 0.1 ms",
                    f"4 followers {t4:.3f} ms", load))


# ------------------------------------------------------------------------------------------------ commands

def _run_cli(args: list[str], cache: Path) -> tuple[float, float]:
    """Wall and CPU (user + sys of the process and every child it waited for) of one ``mavform`` command."""
    import bench_startup

    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    subprocess.run([*bench_startup.CLI, *args], check=True, stdout=subprocess.DEVNULL, env=bench_startup._env(cache))
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def rows_reproduce(repeat: int, root: Path) -> list[Row]:
    import bench_startup

    rows = []
    twenty = str(bench_startup.write_followers_scenario(20, root))
    for label, scenario, target in (("Section 5", None, "<= 3 s"), ("20 followers", twenty, "<= 6 s")):
        cache = root / f"cache-reproduce-{len(rows)}"
        extra = ["--scenario", scenario] if scenario else []
        _run_cli(["reproduce", "--out", str(root / f"fill-{len(rows)}"), *extra], cache)     # fills the cache
        load = _load()
        full, bare = [], []
        for k in range(repeat):
            full.append(_run_cli(["reproduce", "--out", str(root / f"r{len(rows)}-{k}"), *extra], cache))
            bare.append(_run_cli(["reproduce", "--no-figures", "--out", str(root / f"n{len(rows)}-{k}"), *extra],
                                 cache))
        wall, cpu = min(full)
        bwall, bcpu = min(bare)
        rows.append(_say(Row(f"`mavform reproduce` wall, {label} (gains cached; 3 controllers, 8 figures)",
                             f"{wall:.2f} s (CPU {cpu:.2f} s)", target,
                             f"--no-figures {bwall:.2f} s (CPU {bcpu:.2f} s)", load)))
    return rows


def row_supervise(repeat: int, root: Path) -> Row:
    import bench_startup

    cache = root / "cache-supervise"
    bench_startup.supervise_to_listening(cache, root / "sup-fill")                        # fills the cache
    load = _load()
    warm = min(bench_startup.supervise_to_listening(cache, root / f"sup-{k}") for k in range(repeat))
    floor = _best(lambda: subprocess.run([sys.executable, "-c", "import mavform.cli"], check=True), repeat)
    return _say(Row("`mavform supervise` start -> listening (gains cached)", f"{warm:.2f} s", "<= 1 s",
                    f"import mavform.cli {floor:.2f} s", load))


# ------------------------------------------------------------------------------------------------ lockstep

def row_lockstep(repeat: int, duration_s: float) -> Row:
    import asyncio

    import bench_sitl
    import bench_supervisor

    load = _load()
    runs = [bench_supervisor.bench_lockstep(duration_s) for _ in range(repeat)]
    wall, sim = min(runs)
    fleet = max(asyncio.run(bench_sitl.bench_lockstep(20.0 if duration_s >= 40 else 8.0, True))["speedup"]
                for _ in range(repeat))
    return _say(Row(f"lockstep demo, {duration_s:g} s scenario over UDP (fleet + supervisor, one process)",
                    f"{wall:.2f} s wall = {duration_s / wall:.1f}x ({sim:.1f} s simulated incl. start-up)",
                    ">= 50x", f"fleet alone with an instant responder {fleet:.1f}x", load))


# ------------------------------------------------------------------------------------------------ synthesis

_SYNTH_WORKER = r"""
import json, sys, time
t0 = time.perf_counter()
from dataclasses import replace
import numpy as np
from mavform.core.synthesis import synthesize_for_scenario
from mavform.scenario import load_scenario
from bench_synthesis import random_pinned_digraph
t_import = time.perf_counter() - t0
scn = load_scenario()
A, pin = random_pinned_digraph(100, p_pin=0.6, gain=4.0)
cases = {"with_followers(100)": scn.with_followers(100),
         "random N = 100": replace(scn, adjacency=A, pinning=pin, offsets_m=np.zeros((100, 3)), faults=()),
         "Section 5": scn}
out = {"import_s": t_import}
for name, s in cases.items():
    times = []
    for _ in range(1 + int(sys.argv[1])):
        t = time.perf_counter()
        g = synthesize_for_scenario(s)
        times.append(time.perf_counter() - t)
    out[name] = {"first_s": times[0], "warm_s": min(times[1:]), "K": [g.K1[0, 0], g.K1[0, 3]],
                 "s_hi": g.s_range[1], "verified": g.verified_hinf}
print(json.dumps(out))
"""


def row_synthesis(repeat: int) -> Row:
    load = _load()
    proc = subprocess.run([sys.executable, "-c", _SYNTH_WORKER, str(repeat)], check=True, capture_output=True,
                          text=True, cwd=HERE, env={**os.environ, "PYTHONPATH": f"{HERE}{os.pathsep}{ROOT}"})
    r = json.loads(proc.stdout.strip().splitlines()[-1])
    wf, rnd, s5 = r["with_followers(100)"], r["random N = 100"], r["Section 5"]
    return _say(Row("synthesis N = 100 (verification included; warm = best re-solve in the process)",
                    f"with_followers(100) {wf['warm_s']:.2f} s warm, {wf['first_s']:.2f} s first in a new process "
                    f"(after {r['import_s']:.2f} s of imports); random digraph {rnd['warm_s']:.2f} s warm, "
                    f"{rnd['first_s']:.2f} s first (complex-spectrum LMI compiled)", "<= 1 s",
                    f"Section 5 (N = 4) {s5['warm_s']:.2f} s warm", load))


# ------------------------------------------------------------------------------------------------ main

def _table(rows: list[Row]) -> str:
    lines = ["| figure | this run | target | baseline, same run | load |", "|---|---|---|---|---|"]
    lines += [f"| {r.figure} | {r.now} | {r.target} | {r.baseline} | {r.load:.2f} |" for r in rows]
    return "\n".join(lines)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--only", default=",".join(ROWS), help=f"comma-separated subset of {', '.join(ROWS)}")
    ap.add_argument("--quick", action="store_true", help="one repetition, shorter real-time and lockstep runs")
    ap.add_argument("--repeat", type=int, default=3, help="repetitions of each wall time (best is printed)")
    ap.add_argument("--followers", default="250,100", help="fleet sizes of the real-time rows")
    ns = ap.parse_args()
    only = [x.strip() for x in ns.only.split(",") if x.strip()]
    unknown = sorted(set(only) - set(ROWS))
    if unknown:
        ap.error(f"--only: unknown row(s) {', '.join(unknown)}; choose from {', '.join(ROWS)}")
    repeat = 1 if ns.quick else ns.repeat
    start_load = os.getloadavg()
    print(f"bench_all: {os.cpu_count()} cores, load {' '.join(f'{x:.2f}' for x in start_load)}, "
          f"rows {', '.join(only)}{' (quick)' if ns.quick else ''}", flush=True)
    rows: list[Row] = []
    with tempfile.TemporaryDirectory(prefix="mavform-bench-all-") as tmp:
        root = Path(tmp)
        os.environ["MAVFORM_CACHE_DIR"] = str(root / "cache")        # this process' gains: never the user's cache
        t0 = time.perf_counter()
        for name in ROWS:
            if name not in only:
                continue
            if name == "realtime":
                rows += rows_realtime([int(x) for x in ns.followers.split(",")], 4.0 if ns.quick else 9.0)
            elif name == "offline":
                rows.append(row_offline(repeat))
            elif name == "tick":
                rows.append(row_tick(repeat))
            elif name == "reproduce":
                rows += rows_reproduce(repeat, root)
            elif name == "supervise":
                rows.append(row_supervise(repeat, root))
            elif name == "lockstep":
                rows.append(row_lockstep(repeat, 10.0 if ns.quick else 40.0))
            elif name == "synthesis":
                rows.append(row_synthesis(repeat))
    print(f"\nissue 12, {time.strftime('%Y-%m-%d %H:%M')}, {os.cpu_count()} cores, load "
          f"{' '.join(f'{x:.2f}' for x in start_load)} -> {' '.join(f'{x:.2f}' for x in os.getloadavg())}, "
          f"{time.perf_counter() - t0:.0f} s\n")
    print(_table(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
