"""JSBSim airframe benchmarks and figures (issue 14), run by hand:
``python benchmarks/bench_jsbsim.py [--repeat N] [--figures docs/img]``.

The airframe alone (sitl/jsbsim_airframe.py with its attitude loop), no MAVLink, no fleet: the wiring into the
fleet comes later, so these are the airframe's share of what the fleet will spend. Every figure is measured
``--repeat`` times (default 3); the best and the spread are printed with the machine load (shared machine).

1. Bare JSBSim: µs per ``FGFDMExec.run()`` of one J3Cub, alone and interleaved with 20 others (cache effects).
2. Per-step cost: CPU µs per aircraft per physics step of the whole airframe (loop + property writes + run +
   reads), 1, 5 and 21 aircraft, at the physics rate (100 Hz default: 2 steps per 20 ms telemetry sample;
   200 Hz for comparison).
3. 1 + 20 aircraft at 50 Hz telemetry equivalent (``step(dt = 0.02)``): CPU seconds per simulated second
   (``time.process_time``) = the share of one core the airframes take in real time. Target < 1 (real time).
4. Lockstep speed of 1 + 4: simulated seconds per wall second with no waiting. Target >= 20x.

``--fleet`` (issue 14, the fleet): the whole SITL fleet (sitl/fleet.py: MAVLink, the JSBSim fleet with its
healthy twins, the attitude inputs) against the supervisor over UDP on 127.0.0.1, ``scenarios/jsbsim-cub.toml``:

5. 1 + 20 J3Cubs in real time (speedup 1, 50 Hz telemetry, 100 Hz physics) for ``--seconds``: the fleet runs in
   its own process (multiprocessing), whose CPU time (user + system, ``resource.getrusage``) per wall second is
   reported with its pacing overruns; the supervisor runs in this process.
6. 1 + 4 in lockstep (as ``mavform demo --lockstep``): simulated seconds per wall second, fleet and supervisor in
   one process. Target >= 20x.

``--figures DIR`` also flies the step responses and the trim sweep and writes ``DIR/jsbsim_steps.png`` and
``DIR/jsbsim_trim.png`` (the numbers in docs/jsbsim.md come from the printed table).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sitl.jsbsim_airframe import JsbsimAirframe, JsbsimConfig, JsbsimTrimFailed  # noqa: E402

DT = 0.02
DEG = np.pi / 180.0


def fleet(n: int, rate_hz: float = 100.0) -> JsbsimAirframe:
    start = np.column_stack([np.zeros(n), 40.0 * np.arange(n), np.zeros(n)])
    return JsbsimAirframe(start, 25.0, 0.0, config=JsbsimConfig(physics_rate_hz=rate_hz))


def fly_for(a: JsbsimAirframe, seconds: float) -> tuple[float, float]:
    """Fly a gentle bank weave; returns (wall s, CPU s)."""
    n = a.n
    wind = np.zeros((n, 3))
    steps = int(round(seconds / DT))
    wall0, cpu0 = time.perf_counter(), time.process_time()
    for k in range(steps):
        roll = np.full(n, 20 * DEG * np.sin(0.5 * k * DT))
        a.step(roll, a.trim.pitch_rad, a.trim.throttle, DT, wind)
    return time.perf_counter() - wall0, time.process_time() - cpu0


def bare_run_us(interleaved: int) -> float:
    a = fleet(interleaved)
    fdms = a._fdm
    steps = 2000 // interleaved + 200
    t0 = time.perf_counter()
    for _ in range(steps):
        for f in fdms:
            f.run()
    return (time.perf_counter() - t0) / (steps * interleaved) * 1e6


def best(values) -> str:
    values = sorted(values)
    return f"{values[0]:.3g} (spread {values[0]:.3g}–{values[-1]:.3g})"


def benchmarks(repeat: int) -> None:
    print(f"load average {os.getloadavg()}, {repeat} repeats, best first")
    print(f"1. bare FGFDMExec.run(), J3Cub: alone {best([bare_run_us(1) for _ in range(repeat)])} µs, "
          f"interleaved with 20 others {best([bare_run_us(21) for _ in range(repeat)])} µs")
    for rate in (100.0, 200.0):
        per_step = {}
        for n in (1, 5, 21):
            runs = []
            for _ in range(repeat):
                _, cpu = fly_for(fleet(n, rate), 5.0)
                runs.append(cpu / (5.0 * rate * n) * 1e6)
            per_step[n] = best(runs)
        print(f"2. [{rate:.0f} Hz physics] CPU µs per aircraft per physics step: " +
              ", ".join(f"{n} aircraft {v}" for n, v in per_step.items()))
        cpu = [fly_for(fleet(21, rate), 10.0)[1] / 10.0 for _ in range(repeat)]
        print(f"3. [{rate:.0f} Hz physics] 1 + 20 aircraft at 50 Hz: CPU per simulated second {best(cpu)} s "
              f"(= {100 * min(cpu):.0f} % of a core in real time)")
        wall_speed, cpu_speed = [], []
        for _ in range(repeat):
            wall, cpu = fly_for(fleet(5, rate), 10.0)
            wall_speed.append(10.0 / wall)
            cpu_speed.append(10.0 / cpu)
        print(f"4. [{rate:.0f} Hz physics] lockstep 1 + 4: {max(wall_speed):.0f}x real time (wall clock) "
              f"(spread {min(wall_speed):.0f}–{max(wall_speed):.0f}x), {max(cpu_speed):.0f}x per CPU second")


# -- the fleet over MAVLink (--fleet) --------------------------------------------------------------------------

CUB = str(Path(__file__).resolve().parents[1] / "scenarios" / "jsbsim-cub.toml")


def _fleet_child(scn, port: int, seconds: float, conn) -> None:
    """The fleet process of benchmark 5: real time until ``seconds`` of wall clock; sends its CPU and stats."""
    import asyncio
    import resource

    from sitl.fleet import Fleet, FleetOptions

    async def run():
        opts = FleetOptions(gcs_addr=("127.0.0.1", 9), gcs_base_port=0, sup_base_port=0,
                            sup_target_base_port=port, sup_single_port=True, speedup=1.0, autopilot="px4")
        async with Fleet(scn, opts) as fleet:
            r0, w0, s0 = resource.getrusage(resource.RUSAGE_SELF), time.perf_counter(), fleet.model.t_s
            await asyncio.sleep(seconds)
            r1, w1 = resource.getrusage(resource.RUSAGE_SELF), time.perf_counter()
            conn.send({"cpu_s": (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime), "wall_s": w1 - w0,
                       "sim_s": fleet.model.t_s - s0, "pacing_overruns": fleet.stats.pacing_overruns,
                       "steps": fleet.stats.steps, "stalls": fleet.stats.stalls})
    asyncio.run(run())


def fleet_real_time(followers: int, seconds: float) -> dict:
    import asyncio
    import dataclasses
    import multiprocessing as mp

    from mavform.core.gains import hand_gains
    from mavform.scenario import load_scenario
    from mavform.supervisor import Supervisor, SupervisorOptions

    scn = dataclasses.replace(load_scenario(CUB), duration_s=seconds + 5.0).with_followers(followers)

    async def run():
        opts = SupervisorOptions(base_port=0, shared_port=True, gcs_addr=("127.0.0.1", 9), output="px4-attitude")
        async with Supervisor(scn, hand_gains(), opts, duration_s=seconds + 5.0) as sup:
            parent, child = mp.Pipe()
            proc = mp.get_context("spawn").Process(target=_fleet_child, args=(scn, sup.ports[0], seconds, child))
            proc.start()
            task = asyncio.create_task(sup.run())
            while not parent.poll():
                await asyncio.sleep(0.1)
            out = parent.recv()
            task.cancel()
            proc.join(10)
            out["violations"] = len(sup.machine.core.funnels.violations) if sup.machine.core else None
            return out
    return asyncio.run(run())


def lockstep_speed(followers: int, seconds: float, scenario: str = CUB) -> tuple[float, float]:
    """(simulated s per wall s, per CPU s) of ``mavform demo --lockstep``'s flight of ``scenario``."""
    import asyncio
    import dataclasses
    import tempfile

    from mavform.cli.demo import fly
    from mavform.core.gains import hand_gains
    from mavform.scenario import load_scenario

    scn = dataclasses.replace(load_scenario(scenario), duration_s=seconds).with_followers(followers)
    with tempfile.TemporaryDirectory() as tmp:
        t0, c0 = time.perf_counter(), time.process_time()
        asyncio.run(fly(scn, hand_gains(), Path(tmp), lockstep=True, quiet=True))
        simulated = seconds + 1.2                                 # + the warm-up before the formation
        return simulated / (time.perf_counter() - t0), simulated / (time.process_time() - c0)


def fleet_benchmarks(seconds: float) -> None:
    print(f"load average {os.getloadavg()}")
    r = fleet_real_time(20, seconds)
    print(f"5. 1 + 20 J3Cubs (+ 21 healthy twins) over UDP in real time, 50 Hz telemetry, 100 Hz physics: fleet "
          f"process CPU {r['cpu_s']:.2f} s in {r['wall_s']:.2f} s wall = {100 * r['cpu_s'] / r['wall_s']:.0f} % of "
          f"a core; simulated {r['sim_s']:.2f} s, {r['pacing_overruns']} pacing overruns, {r['stalls']} stalls, "
          f"funnel violations so far {r['violations']}")
    wall, cpu = lockstep_speed(4, seconds)
    ref_wall, ref_cpu = lockstep_speed(4, seconds, str(Path(CUB).with_name("paper-realistic.toml")))
    print(f"6. 1 + 4 in lockstep (fleet + supervisor, one process): {wall:.1f}x real time ({cpu:.1f}x per CPU "
          f"second); the same path on the realistic point mass (paper-realistic.toml): {ref_wall:.1f}x "
          f"({ref_cpu:.1f}x per CPU second)")


# -- figures -------------------------------------------------------------------------------------------------

def step_run(axis: str, amplitude: float, seconds: float = 6.0, faults=None, surface_faults=None):
    a = JsbsimAirframe(np.zeros((1, 3)), 25.0, 0.0)
    if faults:
        a.set_faults(*faults)
    if surface_faults:
        a.set_surface_faults(**surface_faults)
    theta0 = a.trim.pitch_rad[0]
    rows = []
    for k in range(int(round((seconds + 1.0) / DT))):
        t = k * DT - 1.0
        on = amplitude if t >= 0 else 0.0
        roll_cmd = on if axis == "roll" else 0.0
        pitch_cmd = theta0 + (on if axis == "pitch" else 0.0)
        a.step([roll_cmd], [pitch_cmd], a.trim.throttle, DT, np.zeros((1, 3)))
        beta = a._fdm[0]["aero/beta-rad"]
        rows.append([t + DT, a.roll[0], a.pitch[0] - theta0, *a.surface_command[0], beta,
                     -a.position_ned[0, 2], a.airspeed[0]])
    return np.array(rows)


def metrics(rows: np.ndarray, column: int, target: float) -> tuple[float, float, float]:
    t, y = rows[:, 0], rows[:, column]
    after = t >= 0
    t, y = t[after], y[after]
    t10, t90 = t[np.argmax(y >= 0.1 * target)], t[np.argmax(y >= 0.9 * target)]
    return t90 - t10, t90, 100.0 * (y.max() - target) / target


def figures(out: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    roll = step_run("roll", 30 * DEG)
    roll_weak = step_run("roll", 30 * DEG, faults=([0.0], [0.3], [1.0]))
    roll_stuck = step_run("roll", 30 * DEG, surface_faults={"aileron_stuck": 0.0093})
    pitch = step_run("pitch", 5 * DEG)
    pitch_weak = step_run("pitch", 5 * DEG, faults=([0.0], [1.0], [0.3]))
    print("step responses (J3Cub, 25 m/s, 300 m, 100 Hz): rise 10-90 % / time to 90 % / overshoot")
    cases = (("bank 30°", roll, 1, 30 * DEG), ("bank 30°, aileron eff. 0.3", roll_weak, 1, 30 * DEG),
             ("pitch +5°", pitch, 2, 5 * DEG), ("pitch +5°, elevator eff. 0.3", pitch_weak, 2, 5 * DEG))
    for name, rows, col, target in cases:
        rise, t90, over = metrics(rows, col, target)
        beta_max = np.rad2deg(np.abs(rows[:, 6]).max())
        print(f"  {name:30s} {rise:.2f} s / {t90:.2f} s / {over:+.1f} %; "
              f"final {np.rad2deg(rows[-1, col]):.2f}°, max |beta| {beta_max:.1f}°")
    tau = 0.4
    fig, ax = plt.subplots(2, 2, figsize=(11, 7), sharex=True, constrained_layout=True)
    t = roll[:, 0]
    ref = np.where(t >= 0, 30 * (1 - np.exp(-np.maximum(t, 0) / tau)), 0.0)
    ax[0, 0].plot(t, np.where(t >= 0, 30, 0), "k:", lw=1, label="setpoint")
    ax[0, 0].plot(t, ref, color="0.6", lw=1, label="first order, τ = FW_R_TC = 0.4 s")
    ax[0, 0].plot(t, np.rad2deg(roll[:, 1]), "C0", label="healthy")
    ax[0, 0].plot(t, np.rad2deg(roll_weak[:, 1]), "C1", label="aileron effectiveness 0.3")
    ax[0, 0].plot(t, np.rad2deg(roll_stuck[:, 1]), "C3", label="aileron stuck at trim")
    ax[0, 0].set(ylabel="bank φ (deg)", title="Bank step 0 → 30°")
    ax[0, 0].legend(fontsize=8, loc="lower right")
    ax[1, 0].plot(t, roll[:, 3], "C0", label="aileron")
    ax[1, 0].plot(t, roll[:, 5], "C2", label="rudder (turn coordination)")
    ax[1, 0].plot(t, np.rad2deg(roll[:, 6]), "C4--", label="sideslip β (deg)")
    ax[1, 0].plot(t, roll_weak[:, 3], "C1", lw=0.8, label="aileron, effectiveness 0.3")
    ax[1, 0].set(xlabel="t (s)", ylabel="normalised command / deg")
    ax[1, 0].legend(fontsize=8)
    ref = np.where(t >= 0, 5 * (1 - np.exp(-np.maximum(t, 0) / tau)), 0.0)
    ax[0, 1].plot(t, np.where(t >= 0, 5, 0), "k:", lw=1, label="setpoint (above trim pitch)")
    ax[0, 1].plot(t, ref, color="0.6", lw=1, label="first order, τ = FW_P_TC = 0.4 s")
    ax[0, 1].plot(t, np.rad2deg(pitch[:, 2]), "C0", label="healthy")
    ax[0, 1].plot(t, np.rad2deg(pitch_weak[:, 2]), "C1", label="elevator effectiveness 0.3")
    ax[0, 1].set(ylabel="pitch θ − θ_trim (deg)", title="Pitch step +5°")
    ax[0, 1].legend(fontsize=8, loc="lower right")
    ax[1, 1].plot(t, pitch[:, 4], "C0", label="elevator (+ = nose down)")
    ax[1, 1].plot(t, pitch_weak[:, 4], "C1", lw=0.8, label="elevator, effectiveness 0.3")
    ax[1, 1].plot(t, pitch[:, 8] - 25.0, "C5--", label="airspeed − 25 m/s")
    ax[1, 1].set(xlabel="t (s)", ylabel="normalised command / m/s")
    ax[1, 1].legend(fontsize=8)
    for a in ax.flat:
        a.grid(alpha=0.3)
    fig.suptitle("JSBSim J3Cub, 25 m/s, 300 m: PX4-shaped attitude loop at 100 Hz (throttle at trim)")
    fig.savefig(out / "jsbsim_steps.png", dpi=110)
    plt.close(fig)

    speeds = np.arange(17.0, 46.0, 1.0)
    table = []
    for v in speeds:
        try:
            a = JsbsimAirframe(np.zeros((1, 3)), v, 0.0)
        except JsbsimTrimFailed:
            table.append([v] + [np.nan] * 4)
            continue
        table.append([v, a.trim.throttle[0], a.trim.pitch_trim[0], np.rad2deg(a.trim.alpha_rad[0]),
                      a.trim.aileron[0]])
    table = np.array(table)
    print("trim sweep: v, throttle, pitch trim, alpha (deg), aileron")
    for row in table[::2]:
        print("  " + "  ".join(f"{x:6.3f}" for x in row))
    hold = JsbsimAirframe(np.zeros((1, 3)), 25.0, 0.0)
    rows = []
    for k in range(int(60 / DT)):
        hold.step([0.0], hold.trim.pitch_rad, hold.trim.throttle, DT, np.zeros((1, 3)))
        rows.append([(k + 1) * DT, -hold.position_ned[0, 2], hold.airspeed[0] - 25.0,
                     np.rad2deg(hold.roll[0])])
    rows = np.array(rows)
    print(f"trim hold 60 s at 25 m/s: max |dh| {np.abs(rows[:, 1]).max():.3f} m, max |dV| "
          f"{np.abs(rows[:, 2]).max():.3f} m/s, max |roll| {np.abs(rows[:, 3]).max():.4f}°")
    fig, ax = plt.subplots(1, 2, figsize=(11, 4), constrained_layout=True)
    ax[0].plot(table[:, 0], table[:, 1], "C0o-", ms=3, label="throttle lever")
    ax[0].plot(table[:, 0], table[:, 2], "C1s-", ms=3, label="pitch trim (norm., + nose down)")
    ax[0].plot(table[:, 0], table[:, 3] / 10, "C2^-", ms=3, label="α / 10 (deg)")
    ax[0].axvline(25.0, color="k", ls=":", lw=1)
    ax[0].set(xlabel="true airspeed (m/s)", title="J3Cub trim, level at 300 m (none below 17.7 m/s)")
    ax[0].legend(fontsize=8)
    ax[1].plot(rows[:, 0], rows[:, 1], "C0", label="altitude change (m)")
    ax[1].plot(rows[:, 0], rows[:, 2], "C1", label="airspeed − 25 (m/s)")
    ax[1].plot(rows[:, 0], rows[:, 3], "C2", label="bank (deg)")
    ax[1].set(xlabel="t (s)", title="Trim held 60 s at 25 m/s (trim pitch and throttle)")
    ax[1].legend(fontsize=8)
    for a in ax:
        a.grid(alpha=0.3)
    fig.savefig(out / "jsbsim_trim.png", dpi=110)
    plt.close(fig)
    print(f"wrote {out / 'jsbsim_steps.png'} and {out / 'jsbsim_trim.png'}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--figures", type=Path, default=None, help="also write the figures into this folder")
    ap.add_argument("--no-bench", action="store_true", help="only the figures")
    ap.add_argument("--fleet", action="store_true", help="only the fleet benchmarks (5, 6)")
    ap.add_argument("--seconds", type=float, default=20.0, help="the fleet benchmarks' flight time")
    args = ap.parse_args()
    if args.fleet:
        fleet_benchmarks(args.seconds)
    elif not args.no_bench:
        benchmarks(args.repeat)
    if args.figures is not None:
        figures(args.figures)


if __name__ == "__main__":
    main()
