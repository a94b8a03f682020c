"""The campaign report's numbers from the table's rows (docs/campaigns.md, "The report"); pure.

Per controller: the distribution (p50, p95, p99, max) of every metric, the rates with Wilson 95 % intervals —
false alarms per follower-run (a detection before the follower's first fault), funnel violations per run (any
follower-sample outside M ρ(t)), missed detections per fault (the first fault of its follower in its window:
``detected`` or ``not_detected``; ``already_detected`` faults found the follower latched and are not counted) —
the detection delays per fault kind and the followers' errors (for the CDFs); the proposed-vs-baseline win rate
(a run is won when the proposed law's worst follower error is the smaller one); the worst draws.

A follower's *error* is its max position error after 5 s (DESIGN §7: every controller starts from the same
initial error, so comparisons use the figures after 5 s); in runs of 5 s or less, its max error over the run.
"""

from __future__ import annotations

from mavform.campaign.stats import distribution, wilson

#: per-follower metrics and per-run metrics whose distributions the report shows (column, unit)
FOLLOWER_METRICS = (("max_abs_err_after_5s_m", "m"), ("mean_abs_err_after_5s_m", "m"), ("max_abs_err_m", "m"),
                    ("trigger_fraction", "–"))
RUN_METRICS = (("settle_time_s", "s"), ("min_separation_m", "m"), ("funnel_violations", "samples"),
               ("false_alarms", "followers"), ("envelope_saturations", "samples"))
BASELINES = ("baseline_hinf", "baseline_hinf_matched")
WORST = 10


def follower_error(row: dict) -> float | None:
    """The follower's error of the module docstring."""
    late = row.get("max_abs_err_after_5s_m")
    return late if late is not None else row.get("max_abs_err_m")


def _by_run(rows: list[dict]) -> dict[int, list[dict]]:
    out: dict[int, list[dict]] = {}
    for r in rows:
        out.setdefault(r["run"], []).append(r)
    return out


def run_error(rows: list[dict]) -> float | None:
    """A run's worst follower error (None if the run has no follower rows)."""
    values = [e for e in (follower_error(r) for r in rows) if e is not None]
    return max(values) if values else None


def controller_summary(rows: list[dict]) -> dict:
    """The numbers of one controller from its rows (errors excluded by the caller)."""
    runs = _by_run(rows)
    events = [(kind, det, delay) for r in rows
              for kind, det, delay in zip(r["fault_kinds"], r["fault_detections"], r["fault_delays_s"])]
    judged = [e for e in events if e[1] in ("detected", "not_detected")]
    kinds = sorted({k for k, _, _ in events})
    one = [rs[0] for rs in runs.values()]
    return {
        "runs": len(runs),
        "follower_runs": len(rows),
        "false_alarms": wilson(sum(bool(r["false_alarm"]) for r in rows), len(rows)),
        "funnel_violation_runs": wilson(sum(1 for r in one if r["funnel_violations"]), len(one)),
        "missed_detections": wilson(sum(1 for e in judged if e[1] == "not_detected"), len(judged)),
        "faults": len(events),
        "already_detected": sum(1 for e in events if e[1] == "already_detected"),
        "follower_metrics": {m: distribution([r[m] for r in rows]) for m, _ in FOLLOWER_METRICS},
        "run_metrics": {m: distribution([r[m] for r in one]) for m, _ in RUN_METRICS},
        "detect_delay_s": distribution([d for _, det, d in judged if det == "detected"]),
        "delay_by_kind": {k: [d for kind, det, d in judged if kind == k and det == "detected"] for k in kinds},
        "missed_by_kind": {k: wilson(sum(1 for kind, det, _ in judged if kind == k and det == "not_detected"),
                                     sum(1 for kind, _, _ in judged if kind == k)) for k in kinds},
        "errors_m": [follower_error(r) for r in rows],
        "run_error_m": {run: run_error(rs) for run, rs in runs.items()},
    }


def win_rate(proposed: dict[int, float | None], baseline: dict[int, float | None]) -> dict:
    """Runs where the proposed law's worst follower error is smaller than the baseline's (Wilson 95 %), and
    ties, over the runs both flew."""
    both = [(proposed[r], baseline[r]) for r in proposed.keys() & baseline.keys()
            if proposed[r] is not None and baseline[r] is not None]
    return {**wilson(sum(1 for p, b in both if p < b), len(both)), "ties": sum(1 for p, b in both if p == b)}


def summarise(rows: list[dict], controllers) -> dict:
    """Everything the report shows, from the table's rows (dicts) for ``controllers``."""
    failed = {r["run"]: r["error"] for r in rows if r["error"] is not None}
    runs = sorted({r["run"] for r in rows})
    ok = [r for r in rows if r["error"] is None]
    per = {c: controller_summary([r for r in ok if r["controller"] == c]) for c in controllers}
    wall = {r["run"]: r["wall_s"] for r in rows}
    out = {"runs": len(runs), "runs_failed": wilson(len(failed), len(runs)),
           "errors": [{"run": r, "error": e} for r, e in sorted(failed.items())],
           "wall_s": distribution(list(wall.values())), "controllers": per, "win_rate": {}, "worst": []}
    if "proposed" in per:
        for b in (c for c in BASELINES if c in per):
            out["win_rate"][b] = win_rate(per["proposed"]["run_error_m"], per[b]["run_error_m"])
        params = {r["run"]: r for r in ok if r["controller"] == "proposed"}
        ranked = sorted(((e, run) for run, e in per["proposed"]["run_error_m"].items() if e is not None),
                        reverse=True)[:WORST]
        for err, run in ranked:
            p = params[run]
            out["worst"].append({"run": run, "run_id": p["run_id"], "seed": p["seed"], "error_m": err,
                                 **{c: per[c]["run_error_m"].get(run) for c in per if c != "proposed"},
                                 "n_followers": p["n_followers"], "graph": p["graph"], "gamma_gain": p["gamma_gain"],
                                 "total_loss_max": max(r["total_loss"] for r in ok if r["run"] == run
                                                       and r["controller"] == "proposed"),
                                 "funnel_violations": p["funnel_violations"], "false_alarms": p["false_alarms"]})
    return out
