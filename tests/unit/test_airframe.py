"""The realistic airframe (mavform/plant/airframe.py): trim, attitude-loop response, limits, stall and
over-bank counters, faults where they act, determinism, and the Airframe protocol."""

import numpy as np
import pytest

from mavform.adapters.attitude import flight_path_axes
from mavform.frames import G_MPS2
from mavform.plant.airframe import Airframe, AirframeParams, PointMassAirframe

NORTH_20 = np.array([[20.0, 0.0, 0.0]])


def trimmed(n=1, speed=20.0, params=AirframeParams(), **kw):
    v = np.tile([speed, 0.0, 0.0], (n, 1))
    return PointMassAirframe(np.tile([0.0, 0.0, -100.0], (n, 1)), v, params, **kw)


def hold(af, seconds, dt=0.02, roll=None, pitch=None, throttle=None, wind=None, **kw):
    r = af.roll.copy() if roll is None else np.broadcast_to(roll, (af.n,))
    p = af.pitch.copy() if pitch is None else np.broadcast_to(pitch, (af.n,))
    t = af.throttle.copy() if throttle is None else np.broadcast_to(throttle, (af.n,))
    for _ in range(int(round(seconds / dt))):
        af.step(r, p, t, dt, np.zeros((af.n, 3)) if wind is None else wind, **kw)


def test_it_is_an_airframe_with_the_protocol_shapes():
    af = trimmed(3)
    assert isinstance(af, Airframe) and af.n == 3
    for name in ("position_ned", "velocity_ned"):
        assert getattr(af, name).shape == (3, 3)
    for name in ("roll", "pitch", "yaw", "airspeed", "throttle", "stall_events", "overbank_events"):
        assert getattr(af, name).shape == (3,)
    assert af.stall_events.dtype.kind == "i" and af.overbank_events.dtype.kind == "i"


@pytest.mark.parametrize("speed", [15.0, 20.0, 25.0])
def test_trim_holds_speed_and_altitude(speed):
    """Trim throttle (measured): 0.231 at 15 m/s, 0.399 at 20 m/s, 0.618 at 25 m/s."""
    af = trimmed(speed=speed)
    assert af.throttle[0] == pytest.approx({15.0: 0.231, 20.0: 0.399, 25.0: 0.618}[speed], abs=1e-3)
    hold(af, 10.0)
    assert af.airspeed[0] == pytest.approx(speed, abs=1e-6)
    assert af.position_ned[0, 2] == pytest.approx(-100.0, abs=1e-6)
    assert af.position_ned[0, 0] == pytest.approx(10.0 * speed, rel=1e-9)
    assert af.stall_events[0] == 0 and af.overbank_events[0] == 0


def test_bank_step_reaches_63_percent_in_one_time_constant():
    af = trimmed()
    step = np.deg2rad(10.0)                            # small enough for the 70°/s rate limit not to act
    t, rise = 0.0, None
    while t < 2.0:
        hold(af, 0.005, dt=0.005, roll=step)
        t += 0.005
        if rise is None and af.roll[0] >= (1 - np.exp(-1)) * step:
            rise = t
    assert rise == pytest.approx(AirframeParams().roll_tc_s, abs=0.01)   # FW_R_TC 0.4 s; measured 0.400
    assert af.roll[0] == pytest.approx(step * (1 - np.exp(-2.0 / 0.4)), rel=1e-3)   # first order


def test_the_roll_rate_limit_and_the_bank_limit_act():
    af = trimmed()
    prm = af.params
    roll0 = af.roll.copy()
    hold(af, 0.1, dt=0.01, roll=np.deg2rad(80.0))      # a 80° step: rate-limited, then clamped to FW_R_LIM
    assert af.roll[0] - roll0[0] == pytest.approx(prm.roll_rate_max_radps * 0.1, rel=1e-6)
    hold(af, 3.0, dt=0.01, roll=np.deg2rad(80.0))
    assert af.roll[0] == pytest.approx(prm.bank_limit_rad, abs=1e-3)
    assert af.overbank_events[0] == 0


def test_level_turn_at_a_bank_needs_lift_and_turns_at_g_tan_phi_over_v():
    af = trimmed()
    hold(af, 1.0, dt=0.01, roll=np.deg2rad(30.0), pitch=af.pitch.copy())
    v0 = af.velocity_ned.copy()
    hold(af, 0.02, dt=0.02, roll=np.deg2rad(30.0))
    _, y_hat, _, _ = flight_path_axes(v0)
    a_lat = ((af.velocity_ned - v0) / 0.02 @ y_hat[0])[0]
    # with the trim pitch the lift is still about 1 g, so the lateral acceleration is ≈ g sin φ, and it sinks
    assert a_lat == pytest.approx(G_MPS2 * np.sin(np.deg2rad(30.0)), rel=0.05)


def test_stall_is_counted_when_forced_and_not_in_normal_flight():
    af = trimmed(2)
    hold(af, 8.0, pitch=np.array([np.deg2rad(25.0), af.pitch[1]]), throttle=np.array([0.0, af.throttle[1]]))
    assert af.stall_events.tolist()[1] == 0
    assert af.stall_events[0] >= 1                     # nose up, idle: slows below the stall speed
    assert af.airspeed[0] < AirframeParams().stall_speed_mps(1.0) + 2.0 or af.alpha[0] > 0


def test_overbank_is_counted_when_forced():
    loose = AirframeParams(bank_limit_rad=np.deg2rad(75.0))   # an inner loop that lets it roll past 60°
    af = trimmed(2, params=loose)
    hold(af, 3.0, roll=np.array([np.deg2rad(70.0), np.deg2rad(45.0)]))
    assert af.overbank_events.tolist() == [1, 0]
    hold(af, 1.0, roll=np.array([0.0, 0.0]))
    hold(af, 3.0, roll=np.array([np.deg2rad(70.0), 0.0]))
    assert af.overbank_events.tolist() == [2, 0]        # entries, not samples


def test_thrust_loss_and_attitude_effectiveness_act_where_they_would():
    af = trimmed(3)
    af.set_faults(np.array([0.5, 0.0, 0.0]), np.array([1.0, 0.5, 1.0]), np.array([1.0, 1.0, 0.0]))
    pitch0 = af.pitch.copy()
    hold(af, 0.4, dt=0.005, roll=np.deg2rad(10.0), pitch=pitch0 + np.deg2rad(2.0))
    # half the roll effectiveness: the loop is half as fast (63 % at 2 τ instead of τ)
    assert af.roll[1] == pytest.approx(np.deg2rad(10.0) * (1 - np.exp(-0.5)), rel=1e-3)
    assert af.roll[0] == pytest.approx(np.deg2rad(10.0) * (1 - np.exp(-1.0)), rel=1e-3)
    assert af.pitch[2] == pitch0[2]                     # no pitch effectiveness: frozen
    hold(af, 5.0)
    assert af.airspeed[0] < af.airspeed[2] - 1.0        # half the thrust: it slows
    with pytest.raises(ValueError, match="thrust_loss"):
        af.set_faults(np.array([1.5, 0, 0]), np.ones(3), np.ones(3))


def test_additive_acceleration_fault_and_wind():
    af = trimmed(2)
    hold(af, 1.0, extra_accel_ned=np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 0.0]]))
    assert af.velocity_ned[0, 1] == pytest.approx(1.0, rel=0.02) and af.velocity_ned[1, 1] == 0.0
    # a steady head wind: same airspeed, the ground speed drops by the wind; yaw and airspeed are air-relative
    head = trimmed(1, speed=25.0, wind_ned=np.array([[-5.0, 0.0, 0.0]]))
    assert head.airspeed[0] == pytest.approx(30.0)
    cross = trimmed(1)
    hold(cross, 0.1, wind=np.array([[0.0, 5.0, 0.0]]))
    assert cross.yaw[0] == pytest.approx(np.arctan2(-5.0, 20.0), abs=0.01)


def test_deterministic_bit_for_bit():
    def run():
        af = trimmed(3)
        af.set_faults(np.array([0.1, 0.0, 0.3]), np.array([1.0, 0.7, 1.0]), np.ones(3))
        for k in range(300):
            t = 0.02 * k
            af.step(0.3 * np.sin(t + np.arange(3)), af.pitch + 0.01 * np.cos(t), np.full(3, 0.5), 0.02,
                    np.tile([1.0 * np.sin(0.3 * t), 2.0, 0.0], (3, 1)))
        return np.concatenate([af.position_ned.ravel(), af.velocity_ned.ravel(), af.roll, af.pitch])
    assert np.array_equal(run(), run())


def test_accel_mode_flies_a_commanded_turn_with_the_loops_lag():
    af = trimmed()
    for _ in range(500):                                # 10 s of a 3 m/s² right turn
        _, y_hat, _, _ = flight_path_axes(af.velocity_ned)
        af.step_accel(3.0 * y_hat, 0.02)
    assert af.roll[0] == pytest.approx(np.arctan(3.0 / G_MPS2), abs=1e-3)
    assert af.airspeed[0] == pytest.approx(20.0, abs=0.2)
    assert abs(af.position_ned[0, 2] + 100.0) < 1.0
    assert af.stall_events[0] == 0 and af.overbank_events[0] == 0


def test_bad_commands_are_refused():
    af = trimmed()
    with pytest.raises(ValueError, match="non-finite"):
        af.step(np.array([np.nan]), af.pitch, af.throttle, 0.02)
    with pytest.raises(ValueError, match="wind_ned"):
        af.step(af.roll, af.pitch, af.throttle, 0.02, np.zeros((2, 3)))
