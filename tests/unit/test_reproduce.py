"""The control-core issue's acceptance claims, asserted on the shipped Section 5 scenario (offline loop).

Run once per gain source (the documented hand design and the LMI synthesis): module-scoped, ~2 s each.
"""

import dataclasses

import numpy as np
import pytest

from mavform.gains_default import default_gains
from mavform.metrics import controller_metrics
from mavform.reproduce import simulate
from mavform.scenario import load_scenario

SCN = load_scenario()


@pytest.fixture(scope="module", params=["hand", "synthesized"])
def runs(request):
    gains = default_gains(SCN, request.param)
    return {v: controller_metrics(simulate(SCN, gains, v), SCN)
            for v in ("proposed", "baseline_hinf", "baseline_hinf_matched")}


def test_proposed_tracks_inside_the_funnel(runs):
    p = runs["proposed"]
    assert p["funnel_violations"] == 0
    assert p["settle_time_s"] is not None and p["settle_time_s"] <= 3.6
    for uav in p["per_uav"]:
        assert uav["max_abs_err_after_5s_m"] <= 0.5, uav
    assert p["min_separation_m"] >= SCN.safe_distance_m
    assert p["envelope_saturations"] == 0          # the airframe envelope is generous enough (sitl/physics.py)


def test_paper_baseline_is_at_least_5x_worse(runs):
    p, b = runs["proposed"], runs["baseline_hinf"]
    for mine, theirs in zip(p["per_uav"], b["per_uav"]):
        assert theirs["mean_abs_err_after_5s_m"] >= 5 * mine["mean_abs_err_after_5s_m"]
        assert theirs["max_abs_err_after_5s_m"] >= 5 * mine["max_abs_err_after_5s_m"]


def test_matched_baseline_is_reported_and_worse_than_proposed(runs):
    p, m = runs["proposed"], runs["baseline_hinf_matched"]
    for mine, theirs in zip(p["per_uav"], m["per_uav"]):
        assert theirs["mean_abs_err_after_5s_m"] > mine["mean_abs_err_after_5s_m"]


def test_faults_detected_in_time_and_estimated(runs):
    fault = runs["proposed"]["fault"]
    assert fault["false_alarms"] == 0
    for ev in fault["events"]:
        assert ev["detect_delay_s"] is not None, ev
        assert ev["detect_delay_s"] <= (0.5 if ev["kind"] == "step" else 1.5), ev
        assert ev["estimate_rms_after_detect"] <= 0.10 * ev["magnitude"], ev
        assert ev["estimate_rms_vs_fault"] is not None


def test_event_trigger_saves_samples_and_respects_l0(runs):
    trig = runs["proposed"]["event_trigger"]
    assert max(trig["fraction_of_samples"]) <= 0.30
    assert trig["min_interval_s"] >= SCN.min_interval_s - 1e-9


def test_no_false_alarm_over_ten_fault_free_minutes_at_the_design_bound():
    """Disturbance sized so that ‖d‖ sits at d̄ most of the time (clipped), no faults, 600 s."""
    dist = dataclasses.replace(SCN.disturbance, sine_amplitude_mps2=0.5, fast_amplitude_mps2=0.25,
                               noise_std_mps2=0.1)
    scn = dataclasses.replace(SCN, faults=(), disturbance=dist)
    log = simulate(scn, default_gains(SCN, "hand"), "proposed", duration_s=600.0)
    d_norm = np.linalg.norm(log.d_true, axis=2)
    assert np.mean(d_norm > 0.99 * dist.d_bar_mps2) > 0.5      # the bound is really exercised
    assert np.isnan(log.detect_time).all(), log.detect_time
    assert log.residual.max() < log.gamma


def test_same_seed_same_run_other_seed_other_run():
    g = default_gains(SCN, "hand")
    a = simulate(SCN, g, duration_s=2.0)
    b = simulate(SCN, g, duration_s=2.0)
    c = simulate(dataclasses.replace(SCN, seed=7), g, duration_s=2.0)
    np.testing.assert_array_equal(a.xi, b.xi)
    assert not np.allclose(a.xi, c.xi)


def test_controllers_flown_side_by_side_are_the_runs_flown_alone_bit_for_bit():
    """simulate_many steps the fleets of several controllers as one plant (one wind, one fault schedule, one RK4
    step): each controller's run must be the one it flies alone, every array and count, bit for bit — on a drawn
    scenario with several fault kinds, a random graph and its own sampling rate, as well as on Section 5."""
    from mavform.campaign.draw import draw_scenario
    from mavform.reproduce import simulate_many

    variants = ("proposed", "baseline_hinf", "baseline_hinf_matched")
    for scn in (SCN, draw_scenario(np.random.default_rng(11), SCN, seed=11)):
        gains = default_gains(scn, "hand")
        together = simulate_many(scn, gains, variants, duration_s=12.0)
        for variant in variants:
            alone = simulate(scn, gains, variant, duration_s=12.0)
            for name, value in vars(alone).items():
                other = getattr(together[variant], name)
                if isinstance(value, np.ndarray):
                    assert value.tobytes() == other.tobytes(), (variant, name)
                else:
                    assert value == other, (variant, name)
        assert together["proposed"].xi.tobytes() != together["baseline_hinf"].xi.tobytes()
