"""mavform.sweep: the draws respect their ranges, a run is recorded (errors too), Wilson bounds are right."""

import math
from dataclasses import replace

import numpy as np
import pytest

from mavform.core.detection import check_threshold
from mavform.core.graph import Topology
from mavform.core.ppc import FunnelSpec, check_separation
from mavform.scenario import load_scenario
from mavform.scenario_schema import validate
from mavform.sweep import (
    FAULT_MAGNITUDE_DBAR, GAMMA_RANGE, MIN_SPACING_M, ONSET_BEFORE_END_S, ONSET_FIRST_S, RAMP_END_MPS2,
    distribution, designed_bound, draw_scenario, graph_label, run_one, scenario_doc, summarise, wilson,
)

BASE = load_scenario()
DRAWS = 40


@pytest.fixture(scope="module")
def drawn():
    return [draw_scenario(np.random.default_rng(seed), BASE, seed=seed, duration_s=30.0)
            for seed in range(DRAWS)]


def test_draws_respect_their_ranges(drawn):
    for scn in drawn:
        n = scn.n_followers
        assert 3 <= n <= 12
        assert graph_label(scn)[0] in ("tree", "chain", "cross")
        Topology(scn.adjacency, scn.pinning).check()
        assert 40 - 1e-9 <= 1 / scn.dt_s <= 50 + 1e-9
        assert GAMMA_RANGE[0] <= scn.gamma_gain <= GAMMA_RANGE[1] and scn.gamma_gain > 0.5
        check_threshold(scn)                                    # Γ, T, d̄ leave the threshold its margin
        pair = np.linalg.norm(scn.offsets_m[:, None] - scn.offsets_m[None], axis=2)[np.triu_indices(n, 1)]
        assert pair.min() >= MIN_SPACING_M
        check_separation(scn.offsets_m, FunnelSpec.from_scenario(scn.funnel), scn.safe_distance_m)   # (10)
        assert np.any(scn.M) and scn.observer_perturbation > 0                  # gain perturbations on
        assert 1 <= len(scn.faults) <= 4
        d_bar = scn.disturbance.d_bar_mps2
        for f in scn.faults:
            assert 1 <= f.uav <= n
            assert ONSET_FIRST_S <= f.onset_s <= scn.duration_s - ONSET_BEFORE_END_S
            amp = float(np.linalg.norm(f.amplitude_mps2))
            peak = amp * (2 if f.shape[0] == "one_minus_cos" else 1)
            if f.shape[0] == "ramp":
                assert amp * (scn.duration_s - f.onset_s) <= RAMP_END_MPS2 + 1e-3
            elif amp:
                lo, hi = FAULT_MAGNITUDE_DBAR
                assert lo * d_bar - 1e-3 <= peak <= hi * d_bar + 1e-3
        assert validate(scenario_doc(scn), "<test>", scn.name).gamma_gain == scn.gamma_gain   # a valid file
    assert {graph_label(s)[0] for s in drawn} == {"tree", "chain", "cross"}
    kinds = {f.kind for s in drawn for f in s.faults}
    assert kinds >= {"step", "loss", "sine", "ramp", "loss+step", "loss+sine"}


def test_the_same_seed_draws_the_same_scenario():
    a, b = (draw_scenario(np.random.default_rng(7), BASE, seed=7) for _ in range(2))
    assert scenario_doc(a) == scenario_doc(b)


def test_a_small_sweep_runs_and_a_failing_draw_is_recorded():
    ticks = iter(range(100))
    rows = [run_one(seed, BASE, duration_s=14.0, clock=lambda: float(next(ticks))) for seed in (1, 9)]
    for row in rows:
        assert row["error"] is None, row["error"]
        assert row["wall_s"] == 1.0
        assert len(row["max_err_after_5s_m"]) == row["n"]
        assert len(row["events"]) == len(row["faults"])
        assert all(e["detection"] in ("detected", "not_detected", "already_detected") for e in row["events"])
    bad = run_one(3, replace(BASE, position_error_m=50.0), duration_s=14.0)      # outside the funnel: refused
    assert bad["error"].startswith("ScenarioError: initial") and bad["wall_s"] is None
    summary = summarise(rows + [bad])
    assert summary["runs"] == 3 and summary["runs_failed"]["k"] == 1
    assert summary["follower_runs"] == sum(r["n"] for r in rows)
    assert summary["max_err_after_5s_m"]["count"] == summary["follower_runs"]


def test_wilson_interval_known_cases():
    five_of_ten = wilson(5, 10)
    assert (five_of_ten["lo"], five_of_ten["hi"]) == pytest.approx((0.2366, 0.7634), abs=1e-4)
    none_of_200 = wilson(0, 200)                                # upper bound z² / (n + z²)
    assert none_of_200["lo"] == 0.0
    assert none_of_200["hi"] == pytest.approx(1.959964 ** 2 / (200 + 1.959964 ** 2), rel=1e-6)
    assert none_of_200["hi"] == pytest.approx(0.018846, abs=1e-6)
    assert wilson(200, 200)["hi"] == 1.0 and wilson(0, 0)["rate"] is None
    one_of_20 = wilson(1, 20)                                   # textbook: 0.0089 … 0.2361
    assert (one_of_20["lo"], one_of_20["hi"]) == pytest.approx((0.0089, 0.2361), abs=1e-4)


def test_summarise_counts_rates_and_distributions():
    def event(kind, detection, delay):
        return {"kind": kind, "detection": detection, "detect_delay_s": delay, "detectable_after_s": 0.0,
                "delay_from_detectable_s": delay}

    rows = [{"seed": 0, "error": None, "n": 3, "gamma_gain": 1.5, "false_alarms": 1, "funnel_violations": 0,
             "max_err_after_5s_m": [0.1, 0.2, 0.7], "healthy_residual_peak_over_gamma": [0.5, 0.9, None],
             "min_separation_m": 40.0, "wall_s": 2.0,
             "events": [event("step", "detected", 0.02), event("step", "detected", 0.6),
                        event("loss", "not_detected", None), event("loss", "already_detected", None)]},
            {"seed": 1, "error": None, "n": 2, "gamma_gain": 8.0, "false_alarms": 0, "funnel_violations": 4,
             "max_err_after_5s_m": [0.1, 0.3], "healthy_residual_peak_over_gamma": [0.4, 0.6],
             "min_separation_m": 42.0, "wall_s": 3.0, "events": [event("sine", "detected", 1.0)]}]
    s = summarise(rows)
    assert s["false_alarms_per_follower_run"]["k"] == 1 and s["false_alarms_per_follower_run"]["n"] == 5
    assert s["funnel_violation_runs"]["k"] == 1 and s["funnel_violation_runs"]["n"] == 2
    assert (s["missed_per_fault"]["k"], s["missed_per_fault"]["n"], s["already_detected"]) == (1, 4, 1)
    late = s["detected_within_limit"]                          # the 0.6 s step is late
    assert (late["k"], late["n"]) == (2, 3)
    assert s["per_kind"]["step"]["delay_s"]["max"] == 0.6 and s["per_kind"]["loss"]["missed"]["k"] == 1
    assert (s["followers_err_within_limit"]["k"], s["followers_err_within_limit"]["n"]) == (4, 5)
    assert s["max_err_after_5s_m"]["max"] == 0.7
    assert s["by_gamma"]["1-2"]["within_limit"]["n"] == 2 and s["by_gamma"]["5-20"]["within_limit"]["k"] == 1
    d = distribution([1.0, 2.0, 3.0, None, math.nan])
    assert d["count"] == 3 and d["p50"] == 2.0


def test_a_deep_chain_starts_inside_its_predicted_funnels():
    """Seed 169 (a 12-follower chain, depth 12, no fault before 6 s): with the paper's one funnel for all
    (``funnel_start = "measured"``) the start-up transient of followers 7-12 hops deep leaves it (velocity, by up to
    3.5 m/s, the law re-opens the funnel); with each funnel opened around the predicted transient, it never does."""
    from mavform.gains_default import default_gains
    from mavform.reproduce import simulate

    scn = draw_scenario(np.random.default_rng(169), BASE, seed=169)
    gains = default_gains(scn)
    log = simulate(scn, gains, duration_s=3.0)
    bound = designed_bound(log, scn, gains)
    assert log.funnel_reinits == 0 and not (np.abs(log.h) >= bound).any()
    assert (bound[0, :, 3:] > 12.0 + 1e-9).any(axis=1).sum() >= 4                 # deep followers start wider
    paper = replace(scn, control=replace(scn.control, funnel_start="measured"))
    log_p = simulate(paper, gains, duration_s=3.0)
    bound_p = designed_bound(log_p, paper, gains)
    spec = FunnelSpec.from_scenario(scn.funnel)
    np.testing.assert_allclose(bound_p[:, 0], spec.M * spec.rho(log_p.t), rtol=1e-12)
    assert log_p.funnel_reinits > 0 and (np.abs(log_p.h) >= bound_p).any(axis=2).sum() > 50


def test_loss_of_authority_is_a_class_apart_in_the_summary():
    base = {"error": None, "n": 1, "gamma_gain": 3.0, "false_alarms": 0, "max_err_after_5s_m": [0.1],
            "healthy_residual_peak_over_gamma": [0.5], "min_separation_m": 40.0, "wall_s": 1.0, "events": []}
    rows = [dict(base, seed=0, funnel_violations=5, beyond_authority=[1]),     # a negative authority margin
            dict(base, seed=1, funnel_violations=0, beyond_authority=[]),
            dict(base, seed=2, funnel_violations=0)]                            # (an older row: no field)
    s = summarise(rows)
    assert s["funnel_violation_runs"]["k"] == 1                                 # still in the headline rate
    assert (s["authority_limited_runs"]["k"], s["funnel_violation_runs_authority_limited"]["k"]) == (1, 1)
    assert s["authority_limited_seeds"] == [0]
    assert (s["funnel_violation_runs_other"]["k"], s["funnel_violation_runs_other"]["n"]) == (0, 2)
