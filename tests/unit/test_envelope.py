"""The envelope-derived law and funnel for attitude outputs (mavform.core.envelope, issue 11)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from mavform.adapters.realisable import Realisable
from mavform.core.envelope import envelope_design
from mavform.gains_default import default_gains
from mavform.plant.airframe import AirframeParams
from mavform.scenario import load_scenario

PAPER = load_scenario()
SLOW = dataclasses.replace(PAPER, leader=dataclasses.replace(PAPER.leader, speed_mps=16.0))


@pytest.mark.parametrize("lead", [True, False])
def test_a_lagged_output_gets_a_slower_loop_and_a_wider_funnel_that_its_envelope_can_follow(lead):
    profile = dataclasses.replace(AirframeParams().attitude_profile(), attitude_lead=lead)
    scn, gains, d = Realisable(profile).design(SLOW)
    assert d.attitude_tc_s == pytest.approx(0.4)
    assert (scn.funnel.position_rho_inf_m, scn.funnel.velocity_rho_inf_mps) == (2.0, 4.0)
    assert scn.funnel.position_rho0_m == PAPER.funnel.position_rho0_m          # still holds the initial errors
    # the funnel's edge asks for at most 15 % of the smallest per-axis bound
    edge_accel = d.decay_per_s ** 2 * (scn.funnel.position_rho0_m - scn.funnel.position_rho_inf_m)
    assert edge_accel <= 0.15 * d.accel_min_mps2 + 1e-9
    omega = np.sqrt(gains.K1[0, 0])
    if lead:      # led targets: the loop's mode swings through a_min at the jerk the bank rate limit allows
        assert d.jerk_max_mps3 == pytest.approx(9.80665 * np.deg2rad(70.0))
        assert omega == pytest.approx(d.jerk_max_mps3 / d.accel_min_mps2, rel=1e-6)
    else:         # targets as mapped: ω τ = 0.4 (the design before the lead)
        assert d.jerk_max_mps3 == 0.0
        assert omega * d.attitude_tc_s == pytest.approx(0.4, rel=1e-6)
    assert 0.3 < d.gain_scale < 0.7 and "not certified" in gains.source
    base = default_gains(scn).K1
    assert np.allclose(gains.K1[:, :3], d.gain_scale ** 2 * base[:, :3])     # position gains × α², velocity × α
    assert np.allclose(gains.K1[:, 3:], d.gain_scale * base[:, 3:])


@pytest.mark.parametrize("speed, binds", [(16.0, "jerk"), (20.0, "amplitude"), (25.0, "amplitude")])
def test_the_led_loop_is_bounded_by_the_jerk_and_by_the_amplitude_its_initial_error_asks(speed, binds):
    """ω = min(J / a_min, √(1.2 a_min / ρ0)): a_min (the forward axis) shrinks with the drag, so the jerk bound
    alone made the loop faster at higher speed (α 0.71 at 20 m/s, 1.0 at 25: start-up overshoots, 2 and 849
    violations); the response to the funnel's initial error, ω² ρ0, is held to 1.2 a_min."""
    scn = dataclasses.replace(PAPER, leader=dataclasses.replace(PAPER.leader, speed_mps=speed))
    out, gains, d = Realisable(AirframeParams().attitude_profile()).design(scn)
    omega = np.sqrt(gains.K1[0, 0])
    jerk, amplitude = d.jerk_max_mps3 / d.accel_min_mps2, np.sqrt(1.2 * d.accel_min_mps2 / scn.funnel.position_rho0_m)
    assert omega == pytest.approx(min(jerk, amplitude), rel=1e-6)
    assert (jerk < amplitude) == (binds == "jerk")
    assert omega < 1.2                           # ≤ the 1.16 rad/s flown at 16 m/s, at every speed


def test_a_fast_inner_loop_keeps_the_papers_design():
    scn, gains, d = envelope_design(PAPER, default_gains, attitude_tc_s=0.01, accel_min_mps2=40.0)
    assert d.gain_scale == 1.0
    assert scn.funnel == PAPER.funnel
    assert np.array_equal(gains.K1, default_gains(PAPER).K1)


def test_bad_inputs_are_refused():
    with pytest.raises(ValueError, match="time constant"):
        envelope_design(PAPER, default_gains, attitude_tc_s=0.0, accel_min_mps2=10.0)
    with pytest.raises(ValueError, match="jerk"):
        envelope_design(PAPER, default_gains, attitude_tc_s=0.4, accel_min_mps2=10.0, jerk_max_mps3=0.0)


def test_the_led_design_is_faster_than_the_lagged_one_and_binds_on_the_bank_rate():
    lagged = Realisable(dataclasses.replace(AirframeParams().attitude_profile(), attitude_lead=False))
    led = Realisable(AirframeParams().attitude_profile())
    assert led.design(SLOW)[2].gain_scale > lagged.design(SLOW)[2].gain_scale
    assert led.jerk_max(16.0) == pytest.approx(9.80665 * np.deg2rad(70.0))   # the normal axis allows ≈ 250


def test_the_point_mass_envelope_clips_what_the_airframe_would_and_leaves_the_rest_bit_for_bit():
    from mavform.core.envelope import PointMassEnvelope
    from mavform.core.join import JoinSpec

    env = PointMassEnvelope(JoinSpec(), 0.02)
    u = np.array([[1.0, 2.0, 0.5],       # inside
                  [-30.0, 0.0, 0.0],     # braking a follower at 12.3 m/s: below the floor after the step
                  [-30.0, 0.0, 0.0],     # braking at 12.8 m/s: only down to the floor + margin
                  [0.0, 45.0, 0.0]])     # 4.6 g sideways: beyond the lateral load limit (4 g)
    v = np.array([[20.0, 0.0, 0.0], [12.3, 0.0, 0.0], [12.8, 0.0, 0.0], [20.0, 0.0, 0.0]])
    out, sat = env.clip(u, v)
    assert sat.tolist() == [False, True, True, True]
    assert out[0].tobytes() == u[0].tobytes()
    assert out[1, 0] == pytest.approx(0.0)
    assert 12.8 + out[2, 0] * 0.02 == pytest.approx(12.5)
    assert out[3, 1] == pytest.approx(4.0 * 9.80665 - 0.5)


def test_the_point_mass_envelopes_quick_test_passes_only_rows_the_full_one_leaves_alone():
    """The quick test of PointMassEnvelope.clip returns u untouched without the full test: every row it passes
    must be one the full test leaves alone, bit for bit, also just inside its margins (rows drawn around every
    limit: load, the speed band, the flight-path bound)."""
    from mavform.core.envelope import PointMassEnvelope
    from mavform.core.join import JoinSpec

    rng = np.random.default_rng(5)
    for dt in (0.02, 0.025, 0.1):
        env = PointMassEnvelope(JoinSpec(), dt)
        full_calls = []
        full_clip = env._clip
        env._clip = lambda u, v: full_calls.append(1) or full_clip(u, v)
        passed = 0
        for _ in range(4000):
            w = rng.normal(0.0, 1.0, 3)               # u + g, around the smallest load limit (-2 g + margin)
            w *= rng.uniform(0.5, 1.1) * 19.1 / np.linalg.norm(w)
            u = w - [0.0, 0.0, 9.80665]
            edge = rng.choice([env._s_lo2 ** 0.5, env._s_hi])  # the quick test's speed bounds
            speed = rng.uniform(12.0, 40.0) if rng.random() < 0.5 else edge + rng.uniform(-1.0, 1.0)
            mu = rng.uniform(-1.1, 1.1) * env._mu_near
            heading = rng.uniform(-np.pi, np.pi)
            v = speed * np.array([np.cos(mu) * np.cos(heading), np.cos(mu) * np.sin(heading), np.sin(mu)])
            row_u, row_v = u[None, :], v[None, :]
            calls = len(full_calls)
            out, sat = env.clip(row_u, row_v)
            passed += len(full_calls) == calls                   # the quick test answered
            full, full_sat = full_clip(row_u, row_v)
            assert sat.tolist() == full_sat.tolist() and out.tobytes() == full.tobytes()
        assert 1000 < passed < 4000            # the quick test took some rows and left others to the full one


def test_the_speed_band_holds_on_a_climb_and_a_dive():
    """The band is on v̇ = u·e_v (gravity is not the law's to fight): a follower at the floor climbing at 30° may
    keep its speed but not lose it; one at the ceiling diving may not gain."""
    from mavform.core.envelope import PointMassEnvelope
    from mavform.core.join import JoinSpec

    env = PointMassEnvelope(JoinSpec(), 0.02)
    c, s = np.cos(np.deg2rad(30.0)), np.sin(np.deg2rad(30.0))
    v = np.array([[12.4 * c, 0.0, 12.4 * s], [39.6 * c, 0.0, -39.6 * s]])
    e_v = v / np.linalg.norm(v, axis=1)[:, None]
    u = np.array([-5.0 * e_v[0], 5.0 * e_v[1]])           # decelerate at the floor, accelerate at the ceiling
    out, sat = env.clip(u, v)
    assert sat.tolist() == [True, True]
    assert np.einsum("ij,ij->i", out, e_v) == pytest.approx([0.0, 0.0], abs=1e-9)


def test_section_5_never_reaches_the_point_mass_envelope():
    """The default clip changes nothing on the paper's scenario: the same commands bit for bit."""
    from mavform.core.formation import FormationCore
    from mavform.reproduce import simulate

    gains = default_gains(PAPER)
    short = dataclasses.replace(PAPER, duration_s=8.0)
    clipped = simulate(short, gains)
    orig = FormationCore.__init__

    def no_clip(self, *a, **k):
        orig(self, *a, **{**k, "realisable": None})
    FormationCore.__init__ = no_clip
    try:
        plain = simulate(short, gains)
    finally:
        FormationCore.__init__ = orig
    assert np.array_equal(clipped.u, plain.u)


def test_the_point_mass_envelope_agrees_with_the_join_guidance_clip():
    from mavform.core.envelope import LOAD_MARGIN_MPS2, PointMassEnvelope
    from mavform.core.join import JoinSpec, _inside_envelope

    rng = np.random.default_rng(0)
    u = rng.normal(0.0, 25.0, (2000, 3))
    v = rng.normal(0.0, 1.0, (2000, 3))
    v *= rng.uniform(15.0, 35.0, (2000, 1)) / np.linalg.norm(v, axis=1)[:, None]   # inside the speed band
    out, sat = PointMassEnvelope(JoinSpec(), 0.02).clip(u, v)
    ref = _inside_envelope(u, v, dataclasses.replace(JoinSpec(), load_margin_mps2=LOAD_MARGIN_MPS2))
    assert 0.2 < sat.mean() < 0.8
    assert np.abs(out - ref).max() < 1e-9


def test_the_slew_output_realises_tecs_box_and_compensates_across_the_path_only():
    from mavform.adapters.ardupilot_attitude import ARDUPLANE_LIMITS
    from mavform.adapters.attitude import AttitudeProfile
    from mavform.adapters.realisable import SLEW_TC_S, SlewRealisable

    profile = AttitudeProfile(**ARDUPLANE_LIMITS)
    slew, attitude = SlewRealisable(profile), Realisable(profile)
    v = np.array([[0.0, 16.0, 0.0], [12.0, 0.0, 0.0]])          # ENU: north at 16 m/s, east at 12 m/s
    b, a = slew.bounds(v), attitude.bounds(v)
    # TECS's speed-demand rate: 0.5 CLMB_MAX g / V up, 0.5 SINK_MIN g / V down (or the idle drag, whichever
    # binds: at 12 m/s the airframe decelerates at only 2.2 m/s²); VERT_ACC normal; the bank as the attitude box
    speed = np.array([16.0, 12.0])
    assert b.tangential_max == pytest.approx(0.5 * 5.0 * 9.80665 / speed)
    assert b.tangential_min == pytest.approx(np.maximum(a.tangential_min, -0.5 * 6.0 * 9.80665 / speed))
    assert b.tangential_min[0] == pytest.approx(-0.5 * 6.0 * 9.80665 / 16.0)
    assert np.all(b.normal_max <= 7.0) and np.all(b.normal_min >= -7.0)
    assert b.lateral_max == pytest.approx(a.lateral_max) and np.all(b.tangential_max < a.tangential_max)
    u = np.array([[0.0, 5.0, 0.0], [0.0, 0.0, 0.0]])              # 5 m/s² along the first path
    clipped, sat = slew.clip(u, v)
    assert sat.tolist() == [True, False] and clipped[0, 1] == pytest.approx(b.tangential_max[0] - 0.5)
    # f̂ across the path passes, along it and vertically TECS rejects it: nothing compensated there
    f = np.array([[1.0, 2.0, 3.0], [1.0, 2.0, 3.0]])
    comp = slew.compensable(f, v)
    assert comp == pytest.approx(np.array([[1.0, 0.0, 0.0], [0.0, 2.0, 0.0]]))
    scn2, _, design = slew.design(load_scenario("scenarios/paper-realistic.toml"), default_gains)
    assert design.attitude_tc_s == SLEW_TC_S and design.accel_min_mps2 == pytest.approx(b.tangential_max[0])
    assert scn2.funnel.position_rho_inf_m == pytest.approx(5.0 * SLEW_TC_S)


def test_the_join_of_an_attitude_output_flies_its_airframe_s_speeds_and_climbs():
    """The join guidance's limits were the ideal airframe's: a speed band of 12 … 40 m/s (a join slowed to
    15 m/s), under the JSBSim Cub's 16.4 m/s stall, and a 26.6° climb the Cub's 0.06 W of excess thrust cannot
    fly. With an attitude output they are the profile's: the stall at the bank limit's load factor … the level
    top speed (at most 40 m/s), and a climb on half the excess thrust at the formation's speed."""
    from mavform.adapters.attitude import jsbsim_j3cub_profile
    from mavform.core.formation import FormationCore

    cub = Realisable(jsbsim_j3cub_profile())
    lim = cub.join_limits(25.0)
    p = cub.profile
    assert lim["speed_min_mps"] == pytest.approx(float(p.stall_speed_mps(1.0 / np.cos(p.bank_limit_rad))))
    assert lim["speed_min_mps"] > float(p.stall_speed_mps(1.0)) > 16.0 and lim["speed_max_mps"] == 40.0
    excess = p.thrust_to_weight - float(p.drag_over_weight(25.0, 1.0))
    assert np.sin(np.arctan(lim["climb_ratio"])) == pytest.approx(0.5 * excess) and lim["climb_ratio"] < 0.05
    sky = Realisable(AirframeParams().attitude_profile())
    s_lim = sky.join_limits(20.0)
    assert 9.0 < s_lim["speed_min_mps"] < 10.0 and 31.0 < s_lim["speed_max_mps"] < 32.5   # T = D at the top
    assert p.thrust_to_weight < sky.profile.thrust_to_weight
    assert sky.profile.thrust_to_weight == pytest.approx(
        float(sky.profile.drag_over_weight(s_lim["speed_max_mps"], 1.0)), abs=0.01)
    assert sky.join_limits(16.0)["climb_ratio"] == 0.5                 # plenty of thrust: the ideal's 26.6°
    core = FormationCore(SLOW, default_gains(SLOW), realisable=cub)
    spec = core.join_spec
    assert (spec.speed_min_mps, spec.speed_max_mps, spec.descent_ratio) == (
        lim["speed_min_mps"], lim["speed_max_mps"], 0.5)
    ideal = FormationCore(SLOW, default_gains(SLOW)).join_spec
    assert (ideal.speed_min_mps, ideal.climb_ratio, ideal.descent_ratio) == (12.0, 0.5, None)


def test_the_join_climbs_at_its_climb_ratio_and_descends_at_its_descent_ratio():
    from mavform.core.join import JoinSpec, join_accel

    leader = np.array([0.0, 0.0, 100.0, 25.0, 0.0, 0.0])            # ENU, level at 25 m/s
    offsets = np.array([[0.0, -40.0, 0.0], [0.0, 40.0, 0.0]])
    xi = np.array([[0.0, -40.0, 70.0, 25.0, 0.0, 0.0],              # 30 m below its slot
                   [0.0, 40.0, 130.0, 25.0, 0.0, 0.0]])             # 30 m above
    steep, weak = JoinSpec(), JoinSpec(climb_ratio=0.03, descent_ratio=0.5)
    u_steep = join_accel(xi, leader, offsets, np.zeros(3), steep)
    u_weak = join_accel(xi, leader, offsets, np.zeros(3), weak)
    assert u_steep[0, 2] > 5.0 * u_weak[0, 2] > 0.0                  # climbing: held to the airframe's excess thrust
    assert u_weak[1, 2] == pytest.approx(u_steep[1, 2]) and u_weak[1, 2] < 0.0   # descending: as before


def test_a_leader_faster_than_the_profile_can_fly_is_a_scenario_error_naming_the_speed():
    """40 m/s is beyond the realistic Skywalker's level top speed (forward bound −8.1 m/s² there): the design used
    to raise a bare ValueError, a traceback out of `mavform demo`, and now says which field and why."""
    from mavform.errors import ScenarioError

    fast = dataclasses.replace(PAPER, leader=dataclasses.replace(PAPER.leader, speed_mps=40.0))
    with pytest.raises(ScenarioError) as err:
        Realisable(AirframeParams().attitude_profile(), label="the Skywalker's profile").design(fast)
    msg = str(err.value)
    assert msg.startswith("leader.speed_mps: at 40 m/s in level flight, the Skywalker's profile has no "
                          "acceleration left") and "forward -8.1 m/s²" in msg and "\n" not in msg
