"""The campaign's table: one row per run × controller × follower, the DESIGN §7 metrics of that follower and
controller plus the draw's parameters (docs/campaigns.md, "The table"); pure.

A run that raised has one row per controller with ``uav`` null and ``error`` set (``"Type: message"``); its
draw's parameters are filled in when the draw itself succeeded. Rows are plain dicts; :func:`to_table` makes the
Arrow table with the fixed :data:`SCHEMA`, so every part file of a campaign has the same columns and types.
"""

from __future__ import annotations

import math

import numpy as np
import pyarrow as pa

from mavform.campaign.draw import hop_depth, wind_level
from mavform.core.ppc import FunnelSpec

_F, _I, _S, _B = pa.float64(), pa.int64(), pa.string(), pa.bool_()

#: the draw's parameters (the same on every row of a run)
DRAW_COLUMNS = [("n_followers", _I), ("graph", _S), ("unit_weights", _B), ("cross_edges", _I), ("rate_hz", _I),
                ("dt_s", _F), ("gamma_gain", _F), ("d_bar_mps2", _F), ("wind_level", _F),
                ("observer_amplitude", _F), ("perturbation_radps", _F), ("leader_radius_m", _F),
                ("leader_speed_mps", _F), ("leader_climb_mps", _F), ("n_faults", _I), ("min_spacing_m", _F),
                ("duration_s", _F)]
#: the controller's run-level metrics of DESIGN §7 (the same on every row of a run × controller)
CONTROLLER_COLUMNS = [("settle_time_s", _F), ("min_separation_m", _F), ("funnel_violations", _I),
                      ("false_alarms", _I), ("threshold_m", _F), ("guard_activations", _I),
                      ("funnel_reinitialisations", _I), ("envelope_saturations", _I),
                      ("within_certified_range", _B), ("min_trigger_interval_s", _F)]
#: the follower's own: DESIGN §7 per_uav, its funnel-violating samples, its alarm, its faults' events
FOLLOWER_COLUMNS = [("depth", _I), ("pinned", _B), ("total_loss", _F), ("mean_abs_err_m", _F),
                    ("max_abs_err_m", _F), ("mean_abs_err_after_5s_m", _F), ("max_abs_err_after_5s_m", _F),
                    ("trigger_fraction", _F), ("funnel_violation_samples", _I), ("false_alarm", _B),
                    ("faults_on_uav", _I), ("fault_kinds", pa.list_(_S)), ("fault_onsets_s", pa.list_(_F)),
                    ("fault_detections", pa.list_(_S)), ("fault_delays_s", pa.list_(_F)),
                    ("fault_magnitudes_mps2", pa.list_(_F))]
KEY_COLUMNS = [("run", _I), ("run_id", _S), ("seed", _I), ("controller", _S), ("uav", _I), ("error", _S)]
SCHEMA = pa.schema(KEY_COLUMNS + DRAW_COLUMNS + CONTROLLER_COLUMNS + FOLLOWER_COLUMNS + [("wall_s", _F)])
#: columns that differ between two runs of the same draws (timing), left out when tables are compared
TIMING_COLUMNS = ("wall_s",)


def _none_if_nan(x):
    return None if x is None or (isinstance(x, float) and not math.isfinite(x)) else x


def draw_params(scn, kind: str, unit: bool) -> dict:
    """:data:`DRAW_COLUMNS` of a drawn scenario (its graph kind and weights as drawn)."""
    n = scn.n_followers
    pair = np.linalg.norm(scn.offsets_m[:, None] - scn.offsets_m[None], axis=2)[np.triu_indices(n, 1)]
    return {"n_followers": n, "graph": kind, "unit_weights": unit,
            "cross_edges": int((scn.adjacency > 0).sum() - (n - 1)), "rate_hz": int(round(1.0 / scn.dt_s)),
            "dt_s": scn.dt_s, "gamma_gain": scn.gamma_gain, "d_bar_mps2": scn.disturbance.d_bar_mps2,
            "wind_level": wind_level(scn.disturbance), "observer_amplitude": scn.observer_perturbation,
            "perturbation_radps": scn.perturbation_omega_radps, "leader_radius_m": scn.leader.radius_m,
            "leader_speed_mps": scn.leader.speed_mps, "leader_climb_mps": scn.leader.climb_mps,
            "n_faults": len(scn.faults), "min_spacing_m": float(pair.min()) if pair.size else None,
            "duration_s": scn.duration_s}


def _violation_samples(log, scn) -> np.ndarray:
    """(N,) follower-samples outside the nominal funnel M ρ(t) of (9), per follower (they sum to DESIGN §7's
    ``funnel_violations`` of an offline run)."""
    spec = FunnelSpec.from_scenario(scn.funnel)
    return np.any(np.abs(log.h) >= (spec.M * spec.rho(log.t))[:, None, :], axis=2).sum(axis=0)


def controller_rows(key: dict, params: dict, scn, controller: str, log, metrics: dict) -> list[dict]:
    """The rows of one controller's run: ``key`` (run, run_id, seed), ``params`` (:func:`draw_params`),
    ``metrics`` (:func:`mavform.metrics.controller_metrics` of ``log``)."""
    fault = metrics["fault"]
    run_level = {"settle_time_s": metrics["settle_time_s"], "min_separation_m": metrics["min_separation_m"],
                 "funnel_violations": metrics["funnel_violations"], "false_alarms": fault["false_alarms"],
                 "threshold_m": fault["threshold"], "guard_activations": metrics["guard"]["activations"],
                 "funnel_reinitialisations": metrics["guard"]["funnel_reinitialisations"],
                 "envelope_saturations": metrics["envelope_saturations"],
                 "within_certified_range": metrics["within_certified_range"],
                 "min_trigger_interval_s": metrics["event_trigger"]["min_interval_s"]}
    depth = hop_depth(scn)
    violations = _violation_samples(log, scn)
    detect = log.detect_time
    rows = []
    for i, per_uav in enumerate(metrics["per_uav"]):
        uav = i + 1
        events = [e for e in fault["events"] if e["uav"] == uav]
        first_onset = min((f.onset_s for f in scn.faults if f.uav == uav), default=math.inf)
        rows.append({
            **key, "controller": controller, "uav": uav, "error": None, **params, **run_level,
            "depth": depth[i], "pinned": bool(scn.pinning[i] > 0),
            "total_loss": float(sum(f.delta for f in scn.faults if f.uav == uav)),
            **{k: per_uav[k] for k in ("mean_abs_err_m", "max_abs_err_m", "mean_abs_err_after_5s_m",
                                       "max_abs_err_after_5s_m")},
            "trigger_fraction": metrics["event_trigger"]["fraction_of_samples"][i],
            "funnel_violation_samples": int(violations[i]),
            "false_alarm": bool(np.isfinite(detect[i]) and detect[i] < first_onset),
            "faults_on_uav": len(events),
            "fault_kinds": [e["kind"] for e in events], "fault_onsets_s": [e["onset_s"] for e in events],
            "fault_detections": [e["detection"] for e in events],
            "fault_delays_s": [_none_if_nan(e["detect_delay_s"]) for e in events],
            "fault_magnitudes_mps2": [e["magnitude"] for e in events],
        })
    return rows


def error_rows(key: dict, params: dict | None, controllers, error: str) -> list[dict]:
    """One row per controller for a run that raised: ``uav`` null, ``error`` set."""
    return [{**key, "controller": c, "uav": None, "error": error, **(params or {})} for c in controllers]


def to_table(rows: list[dict]) -> pa.Table:
    """The rows as an Arrow table of :data:`SCHEMA` (a column a row lacks is null)."""
    return pa.Table.from_pylist(rows, schema=SCHEMA)


def comparable(table: pa.Table) -> pa.Table:
    """``table`` without :data:`TIMING_COLUMNS`, sorted by run, controller, follower: two campaigns of the same
    draws give equal tables (:meth:`pyarrow.Table.equals`)."""
    keep = [c for c in table.column_names if c not in TIMING_COLUMNS]
    return table.select(keep).sort_by([("run", "ascending"), ("controller", "ascending"), ("uav", "ascending")])
