"""The hostile-input storm at full size (run by hand: ``python benchmarks/bench_hostile.py [--count N] [--rate HZ]``).

100 000 mixed hostile datagrams (random, truncated, CRC-valid garbage with real message ids and sysids,
NaN/Inf/1e30 fields, oversize, MAVLink 1; ``tests/integration/test_hostile.py`` says what each is) at 10 000/s
during a lockstep flight of the paper's formation (no faults, 30 s), sent round robin to the supervisor's port and
every vehicle's supervisor-link and GCS-link ports. Prints what the acceptance asks — no exception logged, no
message of one kind twice, no NaN or Infinity (metrics.json included), the formation error after the storm
(≤ 0.05 m) — and the counters. Exit status 1 if the acceptance is not met.
"""

from __future__ import annotations

import argparse
import asyncio
import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT / "tests"), str(ROOT / "tests" / "integration")]

from test_hostile import ERR_AFTER_STORM_M, check, error_verdict, fly_through_storm  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--count", type=int, default=100_000)
    ap.add_argument("--rate", type=float, default=10_000.0, help="datagrams per second")
    ap.add_argument("--seed", type=int, default=7)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        result = asyncio.run(fly_through_storm(args.count, args.rate, tlog_path=Path(tmp) / "sup.tlog",
                                               duration_s=30.0, seed=args.seed))
        wall = time.perf_counter() - t0
    t_start, t_end = result["t_storm_s"]
    sent = result["sent"]
    c = result["counters"]
    print(f"load average {' '.join(f'{x:.2f}' for x in os.getloadavg())}; run {wall:.1f} s wall")
    print(f"storm: {sent['sent']} sent ({sent['send_errors']} send errors) in {sent['wall_s']:.2f} s wall "
          f"({sent['sent'] / sent['wall_s']:.0f}/s), formation time {t_start:.2f} -> {t_end:.2f} s; kinds "
          f"{dict(result['kinds'])}")
    print(f"vehicles: {result['vehicle_bad_packets']} bad packets, {result['vehicle_bad_command_params']} commands "
          f"with bad parameters (DENIED), {result['fleet_handler_errors']} handler errors, state finite "
          f"{result['fleet_state_finite']}")
    print(f"supervisor: oversize {c['oversize_datagrams']}, invalid samples {c['samples_invalid']}, future "
          f"{c['samples_future']}, unknown sysid {c['unknown_sysid']}, errors {c['errors']}, out events "
          f"{c['out_events']}, ticks {c['ticks']}, samples missing {c['samples_missing']}")
    print(f"log: exceptions {dict(result['log_exceptions']) or 'none'}; warnings by kind "
          f"{ {k[1]: n for k, n in result['log_kinds'].items()} }")
    print(f"formation error: during the storm max {result['max_err_during_storm_m']:.4f} m, after it max "
          f"{result['max_err_after_storm_m']:.4f} m (bound {ERR_AFTER_STORM_M} m), at the end "
          f"{max(result['final_err_m']):.4f} m")
    ok = True
    try:
        check(result)
        print("robustness: ok (no exception, no repeated message, everything finite, metrics.json strict JSON)")
    except AssertionError as exc:
        ok = False
        print(f"robustness: FAILED: {exc}")
    verdict = error_verdict(result)
    print("formation error after the storm: " + ("ok" if verdict is None else f"NOT MET: {verdict}"))
    return 0 if ok and verdict is None else 1


if __name__ == "__main__":
    sys.exit(main())
