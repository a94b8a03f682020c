"""The acceleration → attitude mapping (mavform/adapters/attitude.py): formulas, limits and their flags, the
inverse bound, and the round trip through the realistic airframe."""

import numpy as np
import pytest

from mavform.adapters.attitude import (AttitudeProfile, accel_bounds, accel_to_attitude, clip_accel,
                                       euler_to_quaternion, flight_path_axes, quaternion_to_euler)
from mavform.frames import G_MPS2
from mavform.plant.airframe import AirframeParams, PointMassAirframe

NORTH_20 = np.array([[20.0, 0.0, 0.0]])


def test_level_turn_banks_atan_alat_over_g_both_ways():
    for a_lat in (1.0, 4.0, -3.0):
        c = accel_to_attitude(np.array([[0.0, a_lat, 0.0]]), NORTH_20)
        assert c.roll[0] == pytest.approx(np.arctan(a_lat / G_MPS2), abs=1e-12)
        assert c.load_factor[0] == pytest.approx(np.hypot(a_lat, G_MPS2) / G_MPS2, rel=1e-12)
        assert not c.saturated[0]
    # flying east, a turn to the right (south) is a positive bank: ŷ is to the right of the path
    c = accel_to_attitude(np.array([[-2.0, 0.0, 0.0]]), np.array([[0.0, 20.0, 0.0]]))
    assert c.roll[0] == pytest.approx(np.arctan(2.0 / G_MPS2))
    assert c.yaw[0] == pytest.approx(np.pi / 2)


def test_straight_and_level_is_one_g_wings_level_at_trim_throttle():
    p = AttitudeProfile()
    c = accel_to_attitude(np.zeros((1, 3)), NORTH_20, p)
    assert c.roll[0] == 0.0 and c.load_factor[0] == pytest.approx(1.0)
    assert c.tangential_mps2[0] == pytest.approx(0.0, abs=1e-12)
    assert c.throttle[0] == pytest.approx(p.trim_throttle_at(20.0))
    assert c.pitch[0] == pytest.approx(p.alpha_rad(20.0, 1.0))          # γ = 0: θ = α


def test_straight_climb_needs_g_sin_gamma_of_thrust_and_pitches_up_by_gamma():
    p = AttitudeProfile()
    gamma = np.deg2rad(6.0)
    v = 20.0 * np.array([[np.cos(gamma), 0.0, -np.sin(gamma)]])           # NED: climbing is −z
    c = accel_to_attitude(np.zeros((1, 3)), v, p)
    assert c.flight_path[0] == pytest.approx(gamma)
    assert c.tangential_mps2[0] == pytest.approx(G_MPS2 * np.sin(gamma))
    assert c.load_factor[0] == pytest.approx(np.cos(gamma))
    assert c.pitch[0] == pytest.approx(gamma + p.alpha_rad(20.0, np.cos(gamma)))
    assert c.throttle[0] == pytest.approx((np.sin(gamma) + p.drag_over_weight(20.0, np.cos(gamma)))
                                          / p.thrust_to_weight)


def test_forward_acceleration_adds_a_over_g_tw_of_throttle():
    p = AttitudeProfile()
    c0 = accel_to_attitude(np.zeros((1, 3)), NORTH_20, p)
    c1 = accel_to_attitude(np.array([[1.5, 0.0, 0.0]]), NORTH_20, p)
    assert c1.throttle[0] - c0.throttle[0] == pytest.approx(1.5 / G_MPS2 / p.thrust_to_weight)
    assert c1.roll[0] == 0.0


def test_the_wind_estimate_moves_the_flight_path_axes():
    x_hat, y_hat, z_hat, va = flight_path_axes(NORTH_20, np.array([0.0, -5.0, 0.0]))      # wind from the east
    assert va[0] == pytest.approx(np.hypot(20.0, 5.0))
    assert np.allclose(np.cross(x_hat, y_hat), z_hat) and y_hat[0, 2] == 0.0
    c = accel_to_attitude(np.zeros((1, 3)), NORTH_20, wind_ned=np.array([0.0, -5.0, 0.0]))
    assert c.yaw[0] == pytest.approx(np.arctan2(5.0, 20.0))             # nose into the wind: crab


def test_each_saturation_flag_is_set_exactly_when_its_limit_binds():
    p = AttitudeProfile()
    lat_at_limit = G_MPS2 * np.tan(p.bank_limit_rad)
    a = np.array([[0.0, 0.999 * lat_at_limit, 0.0],      # just inside the bank limit
                  [0.0, 1.001 * lat_at_limit, 0.0],      # just outside: bank binds
                  [0.0, 0.0, -G_MPS2 * 1.6],             # pull-up to 2.6 g > n_max 2.5: load binds
                  [0.0, 0.0, G_MPS2 * 0.9],              # push-over to 0.1 g < n_min 0.2: load binds
                  [9.0, 0.0, 0.0],                       # more thrust than T/W gives: throttle binds
                  [-8.0, 0.0, 0.0]])                     # more deceleration than idle drag: throttle binds
    c = accel_to_attitude(a, np.repeat(NORTH_20, 6, axis=0), p)
    assert c.roll_saturated.tolist() == [False, True, False, False, False, False]
    assert c.load_saturated.tolist() == [False, False, True, True, False, False]
    assert c.throttle_saturated.tolist() == [False, False, False, False, True, True]
    assert not c.pitch_saturated.any()
    assert abs(c.roll[1]) == pytest.approx(p.bank_limit_rad)
    assert c.load_factor[2] == pytest.approx(p.load_factor_max)
    assert c.throttle[4] == p.throttle_max and c.throttle[5] == p.throttle_min
    # the clipped turn keeps its vertical force: it does not also sink
    assert c.load_factor[1] * np.cos(c.roll[1]) == pytest.approx(1.0)
    # pitch: a steep climb beyond FW_P_LIM_MAX
    steep = 20.0 * np.array([[np.cos(0.6), 0.0, -np.sin(0.6)]])
    c = accel_to_attitude(np.zeros((1, 3)), steep, p)
    assert c.pitch_saturated[0] and c.pitch[0] == p.pitch_max_rad and c.saturated[0]


def test_bounds_are_realised_without_saturation_and_clip_accel_clips_into_them():
    p = AttitudeProfile()
    b = accel_bounds(NORTH_20, p)
    assert b.lateral_max[0] == pytest.approx(G_MPS2 * np.tan(p.bank_limit_rad))
    assert b.normal_max[0] == pytest.approx(G_MPS2 * (p.load_factor_max - 1.0))
    inside = np.array([[0.99 * b.tangential_max[0], 0.0, 0.0], [0.99 * b.tangential_min[0], 0.0, 0.0],
                       [0.0, 0.99 * b.lateral_max[0], 0.0], [0.0, 0.0, -0.99 * b.normal_max[0]]])
    v = np.repeat(NORTH_20, 4, axis=0)
    assert not accel_to_attitude(inside, v, p).saturated.any()
    outside = inside * 1.05 / 0.99
    clipped, sat = clip_accel(outside, v, accel_bounds(v, p))
    assert sat.all()
    assert not accel_to_attitude(clipped * 0.999, v, p).saturated.any()
    same, sat = clip_accel(inside, v, accel_bounds(v, p))
    assert not sat.any() and np.allclose(same, inside)
    # near the stall the normal bound shrinks with (V/V_s)²
    slow = accel_bounds(np.array([[9.0, 0.0, 0.0]]), p)
    assert slow.normal_max[0] == pytest.approx(G_MPS2 * ((9.0 / p.stall_speed_mps()) ** 2 - 1.0))


def test_quaternion_round_trip_and_mavlink_convention():
    rng = np.random.default_rng(3)
    r, pch, y = rng.uniform(-1.2, 1.2, 50), rng.uniform(-1.2, 1.2, 50), rng.uniform(-3.1, 3.1, 50)
    q = euler_to_quaternion(r, pch, y)
    assert np.allclose(np.linalg.norm(q, axis=1), 1.0)
    back = quaternion_to_euler(q)
    assert np.allclose(back[0], r) and np.allclose(back[1], pch) and np.allclose(back[2], y)
    # a pure 90° yaw is (cos 45°, 0, 0, sin 45°)
    assert np.allclose(euler_to_quaternion(0.0, 0.0, np.pi / 2), [np.sqrt(0.5), 0, 0, np.sqrt(0.5)])


def test_shapes_are_checked():
    with pytest.raises(ValueError, match="accel_ned"):
        accel_to_attitude(np.zeros((2, 3)), np.zeros((3, 3)) + [20.0, 0, 0])


@pytest.mark.parametrize("kind", ["turn", "accelerate", "climbing_turn", "pull_up"])
def test_round_trip_through_the_airframe_realises_the_command(kind):
    """Attitude → the realistic airframe → its acceleration ≈ the command: after 3 s, |error| < 0.05 m/s²
    (measured: turn 0.005, accelerate 0.036, climbing turn 0.008, pull-up 0.011 m/s², max)."""
    prm = AirframeParams()
    prof = prm.attitude_profile()
    af = PointMassAirframe(np.array([[0.0, 0.0, -100.0]]), NORTH_20, prm)
    dt, errors = 0.02, []
    for _ in range(400):
        x_hat, y_hat, z_hat, _ = flight_path_axes(af.velocity_ned)
        a = {"turn": 3.0 * y_hat, "accelerate": 1.0 * x_hat, "climbing_turn": 2.0 * y_hat - 0.5 * z_hat,
             "pull_up": -1.0 * z_hat}[kind]
        c = accel_to_attitude(a, af.velocity_ned, prof)
        assert not c.saturated.any()
        v0 = af.velocity_ned.copy()
        af.step(c.roll, c.pitch, c.throttle, dt, np.zeros((1, 3)))
        errors.append(np.linalg.norm((af.velocity_ned - v0) / dt - a))
    assert max(errors[150:]) < 0.05
    assert af.stall_events[0] == 0 and af.overbank_events[0] == 0


def test_flight_path_axes_are_the_textbook_ones_bit_for_bit():
    """flight_path_axes writes norm, where and cross out per component (a third faster): the same bits as the
    textbook composition, on draws that include vertical, zero and tiny velocities and a wind of either shape."""

    def textbook(v, wind):
        va = v - (np.broadcast_to(wind, v.shape) if wind is not None else 0.0)
        speed = np.linalg.norm(va, axis=1)
        x_hat = va / np.maximum(speed, 1e-9)[:, None]
        y = np.column_stack([-x_hat[:, 1], x_hat[:, 0], np.zeros(len(v))])
        y_norm = np.linalg.norm(y, axis=1)
        y_hat = np.where((y_norm > 1e-9)[:, None], y / np.maximum(y_norm, 1e-12)[:, None], [0.0, 1.0, 0.0])
        return x_hat, y_hat, np.cross(x_hat, y_hat), speed

    rng = np.random.default_rng(3)
    for k in range(400):
        n = int(rng.integers(1, 30))
        v = rng.normal(0, 20, (n, 3)) * rng.choice([0.0, 1e-12, 1e-6, 1.0, 100.0], (n, 3))
        v[rng.integers(0, n), :2] = 0.0 if k % 3 == 0 else v[0, :2]
        wind = (rng.normal(0, 3, (n, 3)), rng.normal(0, 3, 3), None)[k % 3]
        for got, want in zip(flight_path_axes(v, wind), textbook(v, wind)):
            assert got.tobytes() == want.tobytes()
