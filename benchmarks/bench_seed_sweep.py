#!/usr/bin/env python3
"""Seed-sweep robustness check (run by hand; docs/robustness.md): random scenarios flown offline, summarised.

Each seed draws one scenario (:func:`mavform.sweep.draw_scenario`: 3-12 followers, random pinned digraphs,
40-50 Hz, Γ over its allowed range, wind up to d̄, 1-4 faults of random kind, gain perturbations on),
synthesizes its gains and flies it offline; rates come with Wilson 95 % intervals.

    python benchmarks/bench_seed_sweep.py --runs 300 --seed 0 --jobs 2 [--duration 40] [--out sweep.json]

Seeds are ``seed … seed + runs − 1``; the same seed always gives the same scenario and run. A run that raises
is recorded with its error. BLAS/OpenMP threads are 1 in every worker (the parallelism is the process pool).
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from concurrent.futures import ProcessPoolExecutor, as_completed  # noqa: E402

_BASE = None


def _init_worker() -> None:
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[var] = "1"
    global _BASE
    from mavform.scenario import load_scenario

    _BASE = load_scenario()


def _run(seed: int, duration_s: float, within_authority: bool) -> dict:
    from mavform.sweep import run_one

    return run_one(seed, _BASE, duration_s=duration_s, clock=time.perf_counter, within_authority=within_authority)


def _fmt_rate(r: dict) -> str:
    if r["n"] == 0:
        return "n/a (n = 0)"
    return f"{r['k']}/{r['n']} = {100 * r['rate']:.2f} %  [95 %: {100 * r['lo']:.2f} … {100 * r['hi']:.2f} %]"


def _fmt_dist(d: dict, unit: str) -> str:
    if not d["count"]:
        return "none"
    return (f"min {d['min']:.3f}  p50 {d['p50']:.3f}  p95 {d['p95']:.3f}  p99 {d['p99']:.3f}  "
            f"max {d['max']:.3f} {unit}  (n = {d['count']})")


def worst_cases(rows: list[dict], count: int = 8) -> dict:
    """The seeds behind the tails: largest errors, slowest and missed detections, alarms, violations."""
    from mavform.sweep import OTHER_DELAY_S, STEP_DELAY_S, authority_limited

    ok = [r for r in rows if r.get("error") is None]
    followers = sorted(((max(r["max_err_after_5s_m"]), r["seed"],
                         1 + max(range(r["n"]), key=lambda i: r["max_err_after_5s_m"][i])) for r in ok),
                       reverse=True)[:count]
    events = [(e, r) for r in ok for e in r["events"]]
    delayed = [(e, r) for e, r in events if e["detect_delay_s"] is not None]
    slow = sorted(delayed, key=lambda er: er[0]["detect_delay_s"], reverse=True)[:count]

    def limit(kind: str) -> float:
        return STEP_DELAY_S if kind == "step" else OTHER_DELAY_S

    def brief(e: dict, r: dict) -> dict:
        return {"seed": r["seed"], **e, "gamma_gain": r["gamma_gain"], "d_bar_mps2": r["d_bar_mps2"],
                "detectable_mps2": r["detectable_mps2"]}

    return {
        "max_err_after_5s": [{"err_m": e, "seed": s, "uav": u} for e, s, u in followers],
        "slowest_detections": [{"delay_s": e["detect_delay_s"], "seed": r["seed"], "uav": e["uav"],
                                "kind": e["kind"]} for e, r in slow],
        "missed": [brief(e, r) for e, r in events if e["detection"] == "not_detected"],
        "over_limit": [brief(e, r) for e, r in delayed if e["detect_delay_s"] > limit(e["kind"]) + 1e-9],
        "false_alarms": [{"seed": r["seed"], "uavs": r["false_alarm_uavs"], "gamma_gain": r["gamma_gain"],
                          "dt_s": r["dt_s"], "d_bar_mps2": r["d_bar_mps2"]}
                         for r in ok if r["false_alarms"]],
        "funnel_violations": [{"seed": r["seed"], "samples": r["funnel_violations"], "n": r["n"],
                               "graph": r["graph"], "faults": r["faults"],
                               "authority_limited": authority_limited(r)}
                              for r in ok if r["funnel_violations"]],
        "authority_limited": [{"seed": r["seed"], "beyond_authority": r["beyond_authority"],
                               "authority_margin_mps2": r["authority_margin_mps2"],
                               "loss_saturated_fraction": r["loss_saturated_fraction"],
                               "total_loss": r["total_loss"], "violations": r["funnel_violations"]}
                              for r in ok if authority_limited(r)],
    }


def print_table(summary: dict, worst: dict) -> None:
    print(f"\nruns {summary['runs']}, failed {_fmt_rate(summary['runs_failed'])}")
    for e in summary["errors"]:
        print(f"  seed {e['seed']}: {e['error']}")
    print(f"false alarms per follower-run  {_fmt_rate(summary['false_alarms_per_follower_run'])}")
    print(f"runs with a false alarm        {_fmt_rate(summary['runs_with_false_alarm'])}")
    print(f"runs with a funnel violation   {_fmt_rate(summary['funnel_violation_runs'])}")
    print(f"  ... first one before 5 s     {_fmt_rate(summary['funnel_violation_runs_first_5s'])}")
    print(f"  ... against the nominal funnel (the paper's, one for all)  "
          f"{_fmt_rate(summary['funnel_violation_runs_nominal'])}")
    print(f"runs beyond the authority      {_fmt_rate(summary['authority_limited_runs'])}"
          "  (mavform.authority: a follower's (1 - δ) u_max < ‖a_L - f_a‖ + d̄ at some t)")
    print(f"  ... of which with a violation {_fmt_rate(summary['funnel_violation_runs_authority_limited'])}")
    print(f"  violation runs among the rest {_fmt_rate(summary['funnel_violation_runs_other'])}")
    print(f"funnel start widened: {summary['funnel_start_widened_followers']} followers; max ρ0 per run: velocity "
          f"{_fmt_dist(summary['funnel_rho0_velocity_max'], 'm/s')}; position "
          f"{_fmt_dist(summary['funnel_rho0_position_max'], 'm')}")
    print(f"(10) margin with those ρ0      {_fmt_dist(summary['separation_margin_m'], 'm')}")
    print(f"faults {summary['faults']} (already detected: {summary['already_detected']})")
    print(f"missed detections per fault    {_fmt_rate(summary['missed_per_fault'])}")
    print(f"detections within the limit    {_fmt_rate(summary['detected_within_limit'])}")
    print(f"steps within their guaranteed time (mavform.core.detection.step_detection_time)  "
          f"{_fmt_rate(summary['steps_within_guaranteed_time'])}; delay / guaranteed "
          f"{_fmt_dist(summary['step_delay_over_guaranteed'], '')}")
    print(f"followers max err after 5 s ≤ 0.5 m  {_fmt_rate(summary['followers_err_within_limit'])}")
    print(f"max err after 5 s per follower {_fmt_dist(summary['max_err_after_5s_m'], 'm')}")
    print(f"healthy residual peak / γ      {_fmt_dist(summary['healthy_residual_peak_over_gamma'], '')}")
    print(f"min separation per run         {_fmt_dist(summary['min_separation_m'], 'm')}")
    print(f"wall time per run              {_fmt_dist(summary['wall_s'], 's')}")
    print("\nper kind (first fault on its UAV): missed, within limit, delay from onset, "
          "delay from the detectable level")
    for kind, k in summary["per_kind"].items():
        print(f"  {kind:10s} events {k['events']:4d}  first {k['first_on_uav']:4d}  "
              f"missed {_fmt_rate(k['missed'])}"
              f" (never above level: {k['missed_never_above_detectable']})")
        print(f"  {'':10s} within {k['limit_s']} s: {_fmt_rate(k['within_limit'])}")
        print(f"  {'':10s} delay  {_fmt_dist(k['delay_s'], 's')}")
        print(f"  {'':10s} after level  {_fmt_dist(k['delay_from_detectable_s'], 's')}")
    print("\ndetections within the limit by Γ, and the step delays")
    for label, b in summary["by_gamma"].items():
        print(f"  Γ {label:9s} {_fmt_rate(b['within_limit'])}; step {_fmt_dist(b['step_delay_s'], 's')}")
    print("\nworst followers (max err after 5 s):",
          ", ".join(f"seed {w['seed']} UAV {w['uav']} {w['err_m']:.3f} m" for w in worst["max_err_after_5s"]))
    print("slowest detections:",
          ", ".join(f"seed {w['seed']} UAV {w['uav']} {w['kind']} {w['delay_s']:.2f} s"
                    for w in worst["slowest_detections"]))
    print(f"missed: {len(worst['missed'])}; false-alarm runs: {len(worst['false_alarms'])}; "
          f"violation runs: {len(worst['funnel_violations'])}")
    for m in worst["missed"][:20]:
        print(f"  missed seed {m['seed']} UAV {m['uav']} {m['kind']} δ={m['delta']:g} "
              f"|u_a|={m['amplitude_mps2']:.2f}"
              f" peak |f|={m['peak_f_mps2'] or 0:.2f} level={m['detectable_mps2']:.2f} Γ={m['gamma_gain']:g}")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--runs", type=int, default=200)
    parser.add_argument("--seed", type=int, default=0, help="first seed")
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--duration", type=float, default=None,
                        help="scenario duration, s (default: the sweep's 40)")
    parser.add_argument("--out", default="sweep_summary.json",
                        help="JSON summary (and every row) written here")
    parser.add_argument("--any-authority", action="store_true",
                        help="draw faults of any size, also those that leave a follower less control authority "
                             "than the formation needs (mavform.authority; the draws of the sweeps before it); "
                             "default: such fault sets are redrawn")
    args = parser.parse_args()

    from mavform.sweep import DURATION_S, summarise

    duration = DURATION_S if args.duration is None else args.duration
    seeds = range(args.seed, args.seed + args.runs)
    print(f"load {os.getloadavg()[0]:.2f}, cores {os.cpu_count()}, jobs {args.jobs}, runs {args.runs}, "
          f"seeds {seeds.start}…{seeds.stop - 1}, duration {duration:g} s, "
          f"faults {'of any size' if args.any_authority else 'within the control authority'}", flush=True)
    t0 = time.perf_counter()
    rows = []
    with ProcessPoolExecutor(max_workers=args.jobs, initializer=_init_worker) as pool:
        futures = {pool.submit(_run, s, duration, not args.any_authority): s for s in seeds}
        for fut in as_completed(futures):
            try:
                row = fut.result()
            except Exception as exc:                 # a worker that died: recorded like a failed run
                row = {"seed": futures[fut], "error": f"{type(exc).__name__}: {exc}", "wall_s": None}
            rows.append(row)
            bad = (row.get("error") or (row.get("false_alarms") or row.get("funnel_violations")
                   or any(e["detection"] == "not_detected" for e in row.get("events", []))))
            print(f"[{len(rows):4d}/{args.runs}] seed {row['seed']:5d} n={row.get('n', '?')!s:>2} "
                  f"{row.get('graph', '?'):5s} wall {row.get('wall_s') or 0:.1f} s"
                  f"{'  <-- ' + str(bad)[:120] if bad else ''}", flush=True)
    rows.sort(key=lambda r: r["seed"])
    summary = summarise(rows)
    worst = worst_cases(rows)
    summary.update({"seeds": [seeds.start, seeds.stop - 1], "duration_s": duration, "jobs": args.jobs,
                    "within_authority": not args.any_authority,
                    "elapsed_s": time.perf_counter() - t0})
    print_table(summary, worst)
    with open(args.out, "w") as fh:
        json.dump({"summary": summary, "worst": worst, "rows": rows}, fh, indent=1)
    print(f"\nelapsed {summary['elapsed_s']:.0f} s; wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
