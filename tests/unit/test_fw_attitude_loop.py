"""The PX4-shaped attitude loop (sitl/fw_attitude_loop.py): its rules with plain numbers, then its step
responses flying the JSBSim J3Cub (sitl/jsbsim_airframe.py) with the bounds docs/jsbsim.md reports."""

import numpy as np
import pytest

from mavform.frames import G_MPS2
from sitl.fw_attitude_loop import MODEL_GAINS, AttitudeGains, FwAttitudeLoop, gains_for, surfaces

DEG = np.pi / 180.0


def test_setpoints_are_clamped_to_the_profile_and_non_finite_ones_fly_level():
    g = AttitudeGains(roll_limit_rad=45 * DEG, pitch_max_rad=20 * DEG, pitch_min_rad=-15 * DEG,
                      throttle_max=0.9)
    loop = FwAttitudeLoop(4, g)
    roll, pitch, thr = loop.clamp_setpoints([1.5, -1.5, np.nan, 0.1], [0.6, -0.6, np.inf, 0.0],
                                            [2.0, -1.0, np.nan, 0.5])
    np.testing.assert_allclose(roll, [45 * DEG, -45 * DEG, 0.0, 0.1])
    np.testing.assert_allclose(pitch, [20 * DEG, -15 * DEG, 0.0, 0.0])
    np.testing.assert_allclose(thr, [0.9, 0.0, 0.0, 0.5])


def test_attitude_error_over_time_constant_is_the_rate_setpoint_within_the_rate_limit():
    g = AttitudeGains(roll_tc_s=0.5, pitch_tc_s=0.25, roll_rate_max_radps=1.0, roll_limit_rad=80 * DEG)
    loop = FwAttitudeLoop(2, g)
    zero = np.zeros(2)
    loop.update([0.2, 1.2], [0.05, 0.0], zero, zero, np.zeros((2, 3)), np.full(2, 15.0), 0.01)
    # level attitude: body rate setpoints are the Euler rates; 0.2/0.5 = 0.4; 1.2/0.5 = 2.4 -> clamped to 1.0
    assert loop.rate_setpoint[0, 0] == pytest.approx(0.4)
    assert loop.rate_setpoint[1, 0] == pytest.approx(1.0)
    assert loop.rate_setpoint[0, 1] == pytest.approx(0.05 / 0.25)


def test_turn_coordination_asks_for_the_yaw_rate_of_a_level_turn():
    loop = FwAttitudeLoop(1, AttitudeGains())
    bank, speed = 30 * DEG, 25.0
    loop.update([bank], [0.0], np.array([bank]), np.zeros(1), np.zeros((1, 3)), np.array([speed]), 0.01)
    psi_dot = G_MPS2 * np.tan(bank) / speed
    # body rates of a steady coordinated turn: q = sin φ ψ̇, r = cos φ ψ̇ (p = 0 at θ = 0)
    np.testing.assert_allclose(loop.rate_setpoint[0], [0.0, np.sin(bank) * psi_dot, np.cos(bank) * psi_dot],
                               atol=1e-12)


def test_integrator_is_bounded_and_stops_winding_up_at_saturation():
    zero, rates, speed = np.zeros(1), np.zeros((1, 3)), np.array([15.0])
    # integrator alone (no P, no FF): it grows to its bound and stays there
    g = AttitudeGains(roll_rate_i=5.0, roll_rate_imax=0.2, roll_rate_p=0.0, roll_rate_ff=0.0)
    loop = FwAttitudeLoop(1, g)
    for _ in range(500):
        out = loop.update([0.1], [0.0], zero, zero, rates, speed, 0.01)
    assert loop.integrator[0, 0] == pytest.approx(0.2) and out[0, 0] == pytest.approx(0.2)
    # a feed-forward beyond the actuator: the integrator may not grow further in that direction
    g = AttitudeGains(roll_rate_i=5.0, roll_rate_imax=0.2, roll_rate_p=0.0, roll_rate_ff=10.0)
    loop = FwAttitudeLoop(1, g)
    loop.update([0.5], [0.0], zero, zero, rates, speed, 0.01)
    assert loop.last_output[0, 0] > 1.0
    frozen = loop.integrator[0, 0]
    out = loop.update([0.5], [0.0], zero, zero, rates, speed, 0.01)
    assert out[0, 0] == 1.0 and loop.integrator[0, 0] == frozen
    # ... but it may move back toward the centre
    loop.update([0.5], [0.0], zero, zero, np.array([[5.0, 0.0, 0.0]]), speed, 0.01)
    assert loop.integrator[0, 0] < frozen


def test_airspeed_scaler_lowers_the_gains_when_fast():
    g = AttitudeGains(airspeed_trim_mps=20.0, roll_rate_i=0.0, roll_limit_rad=80 * DEG)
    slow, fast = FwAttitudeLoop(1, g), FwAttitudeLoop(1, g)
    args = ([0.2], [0.0], np.zeros(1), np.zeros(1), np.zeros((1, 3)))
    u_slow = slow.update(*args, np.array([20.0]), 0.01)[0, 0]
    u_fast = fast.update(*args, np.array([40.0]), 0.01)[0, 0]
    # FF scales with s, P with s²: at twice the trim speed the output is between a half and a quarter
    assert u_slow / 4 < u_fast < u_slow / 2


def test_surfaces_apply_the_model_signs_about_the_trim():
    out = surfaces(np.array([[0.5, 0.5, 0.5]]), np.array([[0.01, -0.05, 0.0]]))
    np.testing.assert_allclose(out, [[0.51, -0.55, -0.5]])
    assert surfaces(np.array([[2.0, -2.0, 0.0]]), np.zeros((1, 3))).tolist() == [[1.0, 1.0, 0.0]]


def test_shapes_and_gains_are_checked_at_the_entry():
    loop = FwAttitudeLoop(2)
    with pytest.raises(ValueError, match=r"roll_cmd: expected shape \(2,\)"):
        loop.clamp_setpoints(np.zeros(3), 0.0, 0.0)
    with pytest.raises(ValueError, match="roll_tc_s"):
        AttitudeGains(roll_tc_s=0.0)
    with pytest.raises(ValueError, match="pitch limits"):
        AttitudeGains(pitch_min_rad=0.5, pitch_max_rad=0.1)
    assert gains_for("J3Cub") is MODEL_GAINS["J3Cub"] and gains_for("c172p") is MODEL_GAINS["c172p"]
    assert gains_for("no-such-model").roll_limit_rad == pytest.approx(45 * DEG)


# -- step responses on the JSBSim Cub ------------------------------------------------------------------------

def step_response(axis: str, amplitude_rad: float, duration_s: float = 6.0, model: str = "J3Cub",
                  speed_mps: float = 25.0, **faults):
    """Trimmed ``model`` at ``speed_mps``; the ``axis`` setpoint steps by ``amplitude_rad`` at t = 0 (throttle
    held at trim). Returns t (s) and the response (rad, pitch relative to the trim pitch)."""
    from sitl.jsbsim_airframe import JsbsimAirframe, JsbsimConfig

    a = JsbsimAirframe(np.zeros((1, 3)), speed_mps, 0.0, config=JsbsimConfig(model=model))
    if faults:
        a.set_faults(*(faults.get(k, d) for k, d in (("thrust_loss", 0.0), ("roll_effectiveness", 1.0),
                                                     ("pitch_effectiveness", 1.0))))
    theta0 = a.trim.pitch_rad[0]
    roll_cmd = amplitude_rad if axis == "roll" else 0.0
    pitch_cmd = theta0 + (amplitude_rad if axis == "pitch" else 0.0)
    t, y = [], []
    for k in range(int(round(duration_s / 0.02))):
        a.step([roll_cmd], [pitch_cmd], a.trim.throttle, 0.02, np.zeros((1, 3)))
        t.append((k + 1) * 0.02)
        y.append(a.roll[0] if axis == "roll" else a.pitch[0] - theta0)
    return np.array(t), np.array(y)


def rise_and_overshoot(t, y, target):
    """10–90 % rise time (s), time to 90 % (s) and overshoot (% of the step)."""
    t10 = t[np.argmax(y >= 0.1 * target)]
    t90 = t[np.argmax(y >= 0.9 * target)]
    return t90 - t10, t90, 100.0 * (y.max() - target) / target


@pytest.mark.parametrize("model, speed_mps", [("J3Cub", 25.0), ("c172p", 45.0)])
def test_bank_step_reaches_the_target_within_1_2_s_with_under_10_percent_overshoot(model, speed_mps):
    t, y = step_response("roll", 30 * DEG, model=model, speed_mps=speed_mps)
    rise, t90, overshoot = rise_and_overshoot(t, y, 30 * DEG)
    assert (y >= 0.9 * 30 * DEG).any(), f"never reached 90 %: max {np.rad2deg(y.max()):.1f}°"
    assert t90 <= 1.2, f"90 % after {t90:.2f} s"
    assert overshoot < 10.0, f"overshoot {overshoot:.1f} %"
    assert abs(y[-1] - 30 * DEG) < 2 * DEG          # and it stays there


@pytest.mark.parametrize("model, speed_mps", [("J3Cub", 25.0), ("c172p", 45.0)])
def test_pitch_step_reaches_the_target_within_1_5_s_with_under_10_percent_overshoot(model, speed_mps):
    t, y = step_response("pitch", 5 * DEG, model=model, speed_mps=speed_mps)
    rise, t90, overshoot = rise_and_overshoot(t, y, 5 * DEG)
    assert (y >= 0.9 * 5 * DEG).any(), f"never reached 90 %: max {np.rad2deg(y.max()):.1f}°"
    assert t90 <= 1.5, f"90 % after {t90:.2f} s"
    assert overshoot < 10.0, f"overshoot {overshoot:.1f} %"


def test_a_loss_of_aileron_effectiveness_slows_the_bank_step():
    t, healthy = step_response("roll", 30 * DEG, duration_s=3.0)
    _, weak = step_response("roll", 30 * DEG, duration_s=3.0, roll_effectiveness=0.2)
    t90_healthy = rise_and_overshoot(t, healthy, 30 * DEG)[1]
    # at 0.5 s the healthy loop is well on its way and the weak one behind it
    k = np.searchsorted(t, 0.5)
    assert weak[k] < 0.8 * healthy[k], (np.rad2deg(weak[k]), np.rad2deg(healthy[k]))
    assert t90_healthy <= 1.2
