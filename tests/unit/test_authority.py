"""The control-authority margin (mavform/authority.py) against hand numbers, the draw that keeps within it, and
the warning the flying commands print."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from mavform.authority import authority
from mavform.campaign.draw import DrawSpec, draw_scenario
from mavform.cli.options import warn_beyond_authority, warn_unstable_gains
from mavform.scenario import load_scenario

PAPER = load_scenario()
A_LEADER = 20.0 ** 2 / 100.0           # the spiral's centripetal acceleration v²/R: 4 m/s²


def with_faults(*faults, scn=PAPER):
    return dataclasses.replace(scn, faults=tuple(faults))


def loss(uav: int, delta: float, onset_s: float, amplitude=(0.0, 0.0, 0.0)):
    return dataclasses.replace(PAPER.faults[1], uav=uav, delta=delta, onset_s=onset_s, amplitude_mps2=amplitude)


def test_section_5_keeps_every_follower_within_its_authority():
    a = authority(PAPER)
    assert a.beyond == []
    d_bar, u_max = PAPER.disturbance.d_bar_mps2, PAPER.command_limit_mps2
    # UAV 2's δ = 0.4 from 20 s, no additive part: (1 − 0.4)·30 − 4 − d̄, exactly
    assert a.margin_mps2[1] == pytest.approx(0.6 * u_max - A_LEADER - d_bar, abs=1e-9)
    assert a.t_s[1] >= 20.0 and a.loss[1] == pytest.approx(0.4)
    # UAV 4 has no fault: the whole cap less the leader's acceleration and the wind bound
    assert a.margin_mps2[3] == pytest.approx(u_max - A_LEADER - d_bar, abs=1e-9)
    assert math.isnan(a.first_negative_s[3])


def test_a_loss_that_leaves_less_than_the_leader_needs_is_beyond_from_its_onset():
    scn = with_faults(loss(2, 0.9, 12.5))
    a = authority(scn)
    assert a.beyond == [2]
    assert a.first_negative_s[1] == pytest.approx(12.5)
    assert a.available_mps2[1] == pytest.approx(0.1 * 30.0)
    assert a.needed_mps2[1] == pytest.approx(A_LEADER + scn.disturbance.d_bar_mps2, abs=1e-9)
    text = a.describe(2)
    assert "UAV 2" in text and "12.5 s" in text and "3.0 m/s2" in text


def test_an_additive_fault_counts_by_its_direction_against_the_leaders_acceleration():
    """‖a_L − f_a‖: a constant fault along +x is worst where the spiral's acceleration points along −x."""
    base = with_faults(loss(1, 0.6, 6.0, amplitude=(8.0, 0.0, 0.0)))
    a = authority(base)
    worst_needed = A_LEADER + 8.0 + base.disturbance.d_bar_mps2
    assert a.needed_mps2[0] == pytest.approx(worst_needed, rel=1e-4)       # reached on the circle, to the grid
    assert a.margin_mps2[0] == pytest.approx(0.4 * 30.0 - worst_needed, rel=1e-3)
    assert a.beyond == [1]
    assert authority(with_faults(loss(1, 0.5, 6.0, amplitude=(8.0, 0.0, 0.0)))).beyond == []


def test_the_draw_within_authority_redraws_only_the_faults():
    spec_any, spec_within = DrawSpec(), DrawSpec(within_authority=True)
    beyond = draw_scenario(np.random.default_rng(195), PAPER, seed=195, spec=spec_any)
    assert authority(beyond).beyond == [3]
    within = draw_scenario(np.random.default_rng(195), PAPER, seed=195, spec=spec_within)
    assert authority(within).beyond == [] and within.faults != beyond.faults
    for field in ("adjacency", "pinning", "offsets_m"):
        np.testing.assert_array_equal(getattr(within, field), getattr(beyond, field))
    assert (within.gamma_gain, within.dt_s, within.disturbance) == (beyond.gamma_gain, beyond.dt_s,
                                                                    beyond.disturbance)
    again = draw_scenario(np.random.default_rng(195), PAPER, seed=195, spec=spec_within)
    assert again.faults == within.faults                                   # a seed still gives one scenario
    ok = draw_scenario(np.random.default_rng(7), PAPER, seed=7, spec=spec_any)
    assert draw_scenario(np.random.default_rng(7), PAPER, seed=7, spec=spec_within).faults == ok.faults


def test_the_flying_commands_warn_in_one_line_per_follower(capsys):
    assert warn_beyond_authority(PAPER, "demo") == []
    assert capsys.readouterr().err == ""
    lines = warn_beyond_authority(with_faults(loss(2, 0.9, 12.5), loss(4, 0.95, 20.0)), "supervise")
    err = capsys.readouterr().err.splitlines()
    assert err == lines and len(err) == 2
    assert err[0].startswith("mavform supervise: warning: UAV 2 ") and "UAV 4" in err[1]


def at_speed(speed_mps: float, scn=PAPER):
    return dataclasses.replace(scn, leader=dataclasses.replace(scn.leader, speed_mps=speed_mps))


def test_the_thrust_margin_of_the_realistic_airframe_against_hand_numbers():
    """Along the path: (1 − δ) T/W g − (D/W)(V, n) g − g sin γ − ‖f_a‖ − d̄, with the polar by hand."""
    from mavform.authority import thrust_authority
    from mavform.plant.airframe import AirframeParams

    prm = AirframeParams()
    prof = prm.attitude_profile()
    g, d_bar = 9.80665, PAPER.disturbance.d_bar_mps2
    for speed in (16.0, 20.0, 25.0):
        a = thrust_authority(at_speed(speed), prof)
        v = math.hypot(speed, PAPER.leader.climb_mps)
        sin_gamma = PAPER.leader.climb_mps / v
        turn = speed ** 2 / PAPER.leader.radius_m
        n = math.hypot(turn, g) / g                          # the lift holds the turn and the weight (γ small)
        q = 0.5 * prm.air_density_kgpm3 * v * v
        cl = n * prm.wing_loading_npm2 / q
        drag = q * (prm.cd0 + prm.k_induced * cl * cl) / prm.wing_loading_npm2 * g
        # UAV 4 has no fault: the whole thrust less the drag, the climb and the wind bound
        assert a.margin_mps2[3] == pytest.approx(prm.thrust_to_weight * g - drag - g * sin_gamma - d_bar, abs=0.02)
        # UAV 2's δ = 0.4 from 20 s
        assert a.available_mps2[1] == pytest.approx(0.6 * prm.thrust_to_weight * g)
        assert (a.beyond == [2, 3]) == (speed == 25.0) and (a.beyond == []) == (speed < 25.0)
    text = a.describe(2)
    assert "UAV 2 is beyond its thrust from 20.0 s" in text and "(1 - 0.40)" in text


def test_the_thrust_warning_is_for_the_realistic_airframe_only(capsys):
    """The paper's point mass has no drag: its authority is the command cap. reproduce flies it offline."""
    fast = at_speed(25.0)
    assert warn_beyond_authority(fast, "demo") == []                              # ideal airframe
    assert warn_beyond_authority(fast, "demo", "accel", "ideal") == []
    lines = warn_beyond_authority(fast, "demo", "px4-attitude")                   # takes the realistic airframe
    assert [line.split(" is beyond")[0] for line in lines] == ["mavform demo: warning: UAV 2",
                                                                "mavform demo: warning: UAV 3"]
    again = warn_beyond_authority(fast, "supervise", None, "realistic")
    assert [line.replace("supervise", "demo") for line in again] == lines and "thrust" in lines[0]
    assert warn_beyond_authority(at_speed(20.0), "demo", "px4-attitude") == []
    assert len(capsys.readouterr().err.splitlines()) == 4


def test_gains_that_do_not_hold_the_sampled_loop_are_warned_in_one_line(capsys, tmp_path):
    """Hand gains (kp 9, kv 6) hold the paper's loop at 50 and 20 Hz (radius 0.980, 0.951), not at 10 Hz (1.76,
    535 funnel violations in `reproduce`): one warning there, none on Section 5; a
    gains.json is named by its path. The run goes on (the caller gets the line, not an error)."""
    from mavform.core.gains import hand_gains, sampled_radius
    from mavform.gainsfile import read_gains, write_gains

    slow = dataclasses.replace(PAPER, dt_s=0.1)
    assert sampled_radius(hand_gains(), PAPER) == pytest.approx(0.98012, abs=1e-4)
    assert sampled_radius(hand_gains(), dataclasses.replace(PAPER, dt_s=0.05)) < 1.0
    assert sampled_radius(hand_gains(), slow) == pytest.approx(1.7643, abs=1e-3)
    assert warn_unstable_gains(PAPER, hand_gains(), "demo") is None
    line = warn_unstable_gains(slow, hand_gains(), "reproduce")
    assert line.startswith("mavform reproduce: warning: the hand gains leave the law's sampled tracking loop "
                           "unstable at scenario.dt_s = 0.1 s (spectral radius 1.76 >= 1")
    write_gains(hand_gains(), tmp_path / "g.json")
    line = warn_unstable_gains(slow, read_gains(tmp_path / "g.json"), "supervise")
    assert line.startswith(f"mavform supervise: warning: the gains of {tmp_path / 'g.json'} leave")
    assert capsys.readouterr().err.count("warning:") == 2
