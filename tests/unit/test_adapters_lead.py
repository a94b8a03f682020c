"""The sender's lead of the attitude targets (mavform.adapters.lead, issue 11)."""

import dataclasses

import numpy as np
import pytest

from mavform.adapters.attitude import AttitudeProfile, accel_to_attitude, jsbsim_j3cub_profile
from mavform.adapters.lead import GAP_S, AttitudeLead

V = np.array([[16.0, 0.0, 0.0]])
P = AttitudeProfile()


def cmd_for(lateral_mps2: float):
    return accel_to_attitude(np.array([[0.0, lateral_mps2, 0.0]]), V, P)


def test_the_lead_cancels_a_first_order_loop_on_a_smooth_target():
    """A roll target swinging at 1 rad/s through a first-order loop of τ 0.4 s (exact discretisation, 20 ms):
    as mapped it is flown 0.38 rad of phase late; led, the flown angle follows the target within a few %."""
    dt, tau = 0.02, P.roll_lead_s
    lead = AttitudeLead(1)
    flown = {True: 0.0, False: 0.0}
    err = {True: [], False: []}
    for k in range(int(20.0 / dt)):
        t = k * dt
        cmd = cmd_for(4.0 * np.sin(1.0 * t))
        roll_led, _ = lead.apply(cmd, np.array([0]), int(round(t * 1000)), P)
        for led, target in ((True, roll_led[0]), (False, cmd.roll[0])):
            flown[led] += (target - flown[led]) * (1.0 - np.exp(-dt / tau))
            if t > 5.0:
                err[led].append(abs(flown[led] - cmd.roll[0]))
    assert max(err[True]) < 0.1 * max(err[False])


def test_first_target_and_a_gap_lead_nothing_and_only_the_rows_given_move():
    lead = AttitudeLead(2)
    two = accel_to_attitude(np.array([[0.0, 2.0, 0.0], [0.0, -3.0, 1.0]]), np.repeat(V, 2, axis=0), P)
    roll, pitch = lead.apply(two, np.array([0, 1]), 1000, P)
    assert np.array_equal(roll, two.roll) and np.array_equal(pitch, two.pitch)
    turned = accel_to_attitude(np.array([[0.0, 3.0, 0.0], [0.0, -2.0, 1.0]]), np.repeat(V, 2, axis=0), P)
    roll, _ = lead.apply(turned, np.array([0]), 1020, P)             # row 1 not sent this tick
    assert roll[0] > turned.roll[0] and roll[1] == turned.roll[1]
    gap_ms = 1020 + int(GAP_S * 1000) + 20
    roll, pitch = lead.apply(two, np.array([0, 1]), gap_ms, P)       # changed again, but after a gap
    assert np.array_equal(roll, two.roll) and np.array_equal(pitch, two.pitch)


def test_the_lead_is_bounded_by_the_rate_limit_and_the_bank_limit():
    lead = AttitudeLead(1)
    lead.apply(cmd_for(0.0), np.array([0]), 0, P)
    step = cmd_for(3.0)                                              # 17° in one tick
    roll, _ = lead.apply(step, np.array([0]), 20, P)
    assert roll[0] - step.roll[0] == pytest.approx(P.roll_lead_s * P.roll_rate_max_radps)
    lead.apply(cmd_for(9.0), np.array([0]), 40, P)
    roll, _ = lead.apply(cmd_for(11.5), np.array([0]), 60, P)        # near the 50° bank limit
    assert roll[0] == pytest.approx(P.bank_limit_rad)


@pytest.mark.parametrize("profile", [dataclasses.replace(P, attitude_lead=False), jsbsim_j3cub_profile()])
def test_without_the_lead_the_targets_are_the_mapping_s(profile):
    lead = AttitudeLead(1)
    for k, a in enumerate((0.0, 3.0, 6.0)):
        cmd = accel_to_attitude(np.array([[0.0, a, -1.0]]), V, profile)
        roll, pitch = lead.apply(cmd, np.array([0]), 20 * k, profile)
        assert roll is cmd.roll and pitch is cmd.pitch
