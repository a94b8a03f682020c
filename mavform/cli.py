"""``mavform``: the command line (DESIGN §6).

    mavform demo        fleet + supervisor on loopback, the paper's scenario, a run folder
    mavform supervise   the supervisor alone, against a running fleet (``mavform-sitl``)
    mavform reproduce   the paper's Section 5 offline (no sockets): proposed and both baselines
    mavform synthesize  the gains (LMIs with Clarabel) and their independent verification

Every user error is one line on stderr and exit code 2; never a traceback.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

from mavform.errors import MavformError
from mavform.runlog import new_run_dir


def _scenario(ns):
    from mavform.scenario import load_scenario

    scn = load_scenario(ns.scenario)
    if getattr(ns, "seed", None) is not None:
        scn = dataclasses.replace(scn, seed=ns.seed)
    if getattr(ns, "gains", None) in ("hand", "synthesized"):
        scn = dataclasses.replace(scn, control=dataclasses.replace(scn.control, gains=ns.gains))
    return scn


def departures(scn) -> dict:
    """What this run does differently from the built-in scenario (stated in metrics.json)."""
    from mavform.scenario import Control, load_scenario

    ref = load_scenario(None)
    out = {}
    if scn.seed != ref.seed:
        out["seed"] = scn.seed
    if scn.duration_s != ref.duration_s:
        out["duration_s"] = scn.duration_s
    for f in dataclasses.fields(Control):
        if getattr(scn.control, f.name) != getattr(Control(), f.name):
            out[f"control.{f.name}"] = getattr(scn.control, f.name)
    if scn.source != ref.source:
        out["scenario_file"] = scn.source
    return out


# ----------------------------------------------------------------------------------------------------------
def cmd_reproduce(ns) -> int:
    from mavform.gains_default import default_gains
    from mavform.metrics import controller_metrics
    from mavform.reproduce import simulate

    scn = _scenario(ns)
    if ns.duration is not None:
        if ns.duration <= 0:
            raise MavformError(f"--duration: expected > 0 s, got {ns.duration}")
        scn = dataclasses.replace(scn, duration_s=ns.duration)
    gains = default_gains(scn, ns.gains if ns.gains not in (None, "hand", "synthesized") else None)
    out = Path(ns.out) if ns.out else new_run_dir("reproduce")
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    logs, metrics = {}, {}
    for variant in ("proposed", "baseline_hinf", "baseline_hinf_matched"):
        logs[variant] = simulate(scn, gains, variant)
        metrics[variant] = controller_metrics(logs[variant], scn)
    t_sim = time.perf_counter() - t0
    doc = {"scenario": scn.name, "seed": scn.seed, "t_final_s": float(logs["proposed"].t[-1]),
           "gains": gains.source, "departures": departures(scn), "controllers": metrics}
    (out / "metrics.json").write_text(json.dumps(doc, indent=2))
    (out / "gains.json").write_text(json.dumps(gains.to_json(), indent=2))
    figures = []
    if not ns.no_figures:
        from mavform.report import write_figures

        figures = write_figures(logs, scn, out, metrics)
    print(summary_table(metrics))
    print(f"\nsimulated 3 × {scn.duration_s:.0f} s in {t_sim:.2f} s; wrote {out / 'metrics.json'}"
          f"{f' and {len(figures)} figures' if figures else ''}")
    return 0


def summary_table(metrics: dict) -> str:
    short = any(p["mean_abs_err_after_5s_m"] is None for m in metrics.values() for p in m["per_uav"])
    keys = ("mean_abs_err_m", "max_abs_err_m") if short else ("mean_abs_err_after_5s_m", "max_abs_err_after_5s_m")
    window = "over the run" if short else "after 5 s"
    lines = [f"{'controller':24s} {'settle[s]':>9s} {'viol':>5s} {'minsep[m]':>9s}   per-UAV mean/max error {window} [m]"]
    for name, m in metrics.items():
        errs = "  ".join(f"{p[keys[0]]:.3f}/{p[keys[1]]:.3f}" for p in m["per_uav"])
        settle = "never" if m["settle_time_s"] is None else f"{m['settle_time_s']:.2f}"
        lines.append(f"{name:24s} {settle:>9s} {m['funnel_violations']:5d} {m['min_separation_m']:9.1f}   {errs}")
    prop = metrics.get("proposed")
    if prop:
        fault = prop["fault"]
        lines.append(f"\nfault detection (γ = {fault['threshold']:.3f}): false alarms {fault['false_alarms']}")
        for ev in fault["events"]:
            if ev["magnitude"] is None:
                lines.append(f"  UAV {ev['uav']} {ev['kind']:5s} at {ev['onset_s']:5.1f} s: after the end of the run")
                continue
            delay = "never" if ev["detect_delay_s"] is None else f"{ev['detect_delay_s']:.2f} s"
            rms = ev["estimate_rms_after_detect"]
            rel = f"{rms:.3f} m/s² ({rms / ev['magnitude']:.0%} of {ev['magnitude']:.2f})" if rms is not None else "n/a"
            lines.append(f"  UAV {ev['uav']} {ev['kind']:5s} at {ev['onset_s']:5.1f} s: detected after {delay}; "
                         f"estimate RMS vs f+d {rel}")
        trig = prop["event_trigger"]
        gap = "n/a" if trig["min_interval_s"] is None else f"{trig['min_interval_s']:.3f} s"
        lines.append("observer events: " + ", ".join(f"{f:.0%}" for f in trig["fraction_of_samples"])
                     + f" of samples ({trig['rule']} rule), min interval {gap}")
    return "\n".join(lines)


def cmd_synthesize(ns) -> int:
    from mavform.core import synthesis

    scn = _scenario(ns)
    t0 = time.perf_counter()
    gains = synthesis.synthesize_for_scenario(scn)
    print(synthesis.format_report(gains))
    print(f"total (synthesis + verification): {time.perf_counter() - t0:.2f} s")
    if ns.json:
        synthesis.write_gains_json(gains, ns.json)
        print(f"wrote {ns.json}")
    return 0


def _supervisor_commands():
    try:
        from mavform.supervisor import commands
    except ImportError as exc:  # pragma: no cover - only while the supervisor is absent
        raise MavformError(f"the supervisor is not available in this build ({exc})") from None
    return commands


# ----------------------------------------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="mavform",
        description="MAVLink SITL-in-the-loop formation control: the DET fault-tolerant prescribed-performance "
                    "scheme flying a fixed-wing MAVLink fleet.",
        epilog="Start with `mavform demo`. The fleet alone is `mavform-sitl`.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    def scenario_arg(p):
        p.add_argument("--scenario", metavar="FILE", default=None,
                       help="scenario TOML file (default: the built-in paper Section 5 scenario)")
        p.add_argument("--seed", type=int, default=None, help="override the scenario seed")

    try:
        commands = _supervisor_commands()
    except MavformError:
        commands = None
    if commands is not None:
        p = sub.add_parser("demo", help="fleet + supervisor on loopback, the paper's scenario; writes a run folder",
                           description="Start the SITL fleet (leader + 4 followers) and the supervisor on loopback, "
                                       "fly the scenario with a live status line per vehicle, then write the run "
                                       "folder (tlog, metrics.json, figures). Finishes by itself.")
        commands.add_demo_args(p)
        p.set_defaults(func=commands.run_demo)
        p = sub.add_parser("supervise", help="the formation supervisor against a running fleet",
                           description="Run the formation supervisor against a running fleet (mavform-sitl): "
                                       "discover, arm, OFFBOARD, fly the formation; Ctrl-C to stop.")
        commands.add_supervise_args(p)
        p.set_defaults(func=commands.run_supervise)

    p = sub.add_parser("reproduce", help="the paper's Section 5 offline: proposed vs traditional H∞",
                       description="Fly the scenario with no network for the proposed law (26) and the traditional "
                                   "H∞ law (50) (paper gains and matched gains); write metrics.json and figures.")
    scenario_arg(p)
    p.add_argument("--out", metavar="DIR", default=None, help="output folder (default: a new folder under runs/)")
    p.add_argument("--gains", default=None, metavar="SOURCE",
                   help="'synthesized' (default: LMI synthesis), 'hand' (documented pole placement) or a gains.json")
    p.add_argument("--duration", type=float, default=None, metavar="S", help="override the scenario duration (s)")
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    p.set_defaults(func=cmd_reproduce)

    p = sub.add_parser("synthesize", help="synthesize and verify the gains (cvxpy + Clarabel)",
                       description="Solve the sound LMI synthesis for K1, K2, L, G on the scenario's graph, report "
                                   "the printed Theorem 3 LMI's infeasibility, verify everything independently.")
    scenario_arg(p)
    p.add_argument("--json", metavar="OUT", default=None, help="write gains.json (DESIGN §9) here")
    p.set_defaults(func=cmd_synthesize)
    return parser


def _leaves(group: BaseExceptionGroup) -> list[BaseException]:
    out = []
    for exc in group.exceptions:
        out.extend(_leaves(exc) if isinstance(exc, BaseExceptionGroup) else [exc])
    return out


def asyncio_cancelled() -> type:
    import asyncio

    return asyncio.CancelledError


def _single_threaded_blas() -> None:
    """Our matrices are small (≤ 100 × 100): BLAS threads only add contention on a loaded machine (a 100 × 100
    SVD takes 2 ms single-threaded and 15-120 ms with OpenBLAS's default threads on 2 busy cores). A user's
    own OPENBLAS_NUM_THREADS / OMP_NUM_THREADS wins. Must run before numpy is imported."""
    import os

    if "numpy" not in sys.modules:
        os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
        os.environ.setdefault("OMP_NUM_THREADS", "1")


def main(argv: list[str] | None = None) -> int:
    _single_threaded_blas()
    parser = build_parser()
    ns = parser.parse_args(argv)
    if not getattr(ns, "func", None):
        parser.print_help()
        return 2
    try:
        return int(ns.func(ns) or 0)
    except MavformError as exc:
        print(f"mavform {ns.command}: error: {exc}", file=sys.stderr)
        return 2
    except BaseExceptionGroup as group:          # an error raised inside a TaskGroup (supervise, demo)
        errors = _leaves(group)
        user = [e for e in errors if isinstance(e, MavformError)]
        if not user or len(user) != len([e for e in errors if not isinstance(e, asyncio_cancelled())]):
            raise
        print(f"mavform {ns.command}: error: {user[0]}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"mavform {ns.command}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:                      # the reader went away (`mavform synthesize | head`): not an error
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())   # no second error at interpreter exit
        return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
