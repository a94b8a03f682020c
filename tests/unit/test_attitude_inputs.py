"""The vehicle-side rules (sitl/attitude_inputs.py): ArduPlane's inverted mask, its accel-ignore,
altitude-only offset and per-axis 3 s revert; PX4's attitude setpoint and the COM_OF_LOSS_T timeout. Time
is a number."""

import numpy as np
import pytest

from mavform.adapters import make_adapter
from mavform.adapters.attitude import euler_to_quaternion
from mavform.adapters.base import FollowerStates
from mavform.link import wire
from pymavlink.dialects.v20 import ardupilotmega as apm
from sitl.attitude_inputs import (AltitudeChanged, ArduPlaneInputs, ArduPlaneLimits, Ignored, Px4Limits,
                                  Px4OffboardInputs, RudderYawForced)

Q = euler_to_quaternion(np.deg2rad(20.0), np.deg2rad(5.0), np.deg2rad(90.0))


@pytest.mark.parametrize("mask, roll, pitch, yaw, throttle", [
    (132, True, True, False, True),      # roll + pitch + throttle
    (198, True, False, False, False),    # roll only
    (134, True, False, False, True),     # roll + throttle
    (7, True, True, True, True),         # all angles: the yaw goes to the rudder
    (0, True, True, True, True),
])
def test_arduplane_inverted_mask(mask, roll, pitch, yaw, throttle):
    ap = ArduPlaneInputs(1)
    events = ap.handle_set_attitude_target(0, Q, 0.6, mask, 10.0, guided=True)
    applied = events[0]
    assert (applied.roll, applied.pitch, applied.yaw, applied.throttle) == (roll, pitch, yaw, throttle)
    assert (RudderYawForced(0, mask) in events) == yaw and ap.rudder_yaw[0] == int(yaw)
    assert ap.forced(10.5)[0].tolist() == [roll, pitch, yaw, throttle]


def test_arduplane_clamps_to_its_limits_and_scales_thrust_to_percent():
    ap = ArduPlaneInputs(1)
    q = euler_to_quaternion(np.deg2rad(60.0), np.deg2rad(35.0), 0.0)
    ap.handle_set_attitude_target(0, q, 0.62, 132, 0.0, True)
    roll, pitch, thr = ap.targets(1.0)
    assert np.degrees(roll[0]) == pytest.approx(45.0) and np.degrees(pitch[0]) == pytest.approx(20.0)
    assert ap.throttle_pct[0] == pytest.approx(62.0) and thr[0] == pytest.approx(0.62)
    # forced throttle needs TRIM_THROTTLE > 1
    no_trim = ArduPlaneInputs(1, ArduPlaneLimits(trim_throttle_pct=0.0))
    no_trim.handle_set_attitude_target(0, Q, 0.62, 132, 0.0, True)
    assert np.isnan(no_trim.targets(1.0)[2][0]) and not np.isnan(no_trim.targets(1.0)[0][0])


def test_arduplane_reverts_each_axis_3_s_after_its_own_last_update():
    ap = ArduPlaneInputs(1)
    ap.handle_set_attitude_target(0, Q, 0.5, 132, 0.0, True)        # roll, pitch, throttle at t = 0
    ap.handle_set_attitude_target(0, Q, 0.5, 198, 2.0, True)        # roll only at t = 2
    assert ap.forced(2.999)[0].tolist() == [True, True, False, True]
    assert ap.forced(3.0)[0].tolist() == [True, False, False, False]   # pitch, throttle: TECS again
    assert ap.forced(4.999)[0].tolist() == [True, False, False, False]
    assert ap.forced(5.0)[0].tolist() == [False, False, False, False]  # roll back to L1 (loiter) at 5 s
    roll, pitch, thr = ap.targets(5.0)
    assert np.isnan(roll[0]) and np.isnan(pitch[0]) and np.isnan(thr[0])


def test_arduplane_ignores_everything_outside_guided():
    ap = ArduPlaneInputs(1)
    assert ap.handle_set_attitude_target(0, Q, 0.5, 132, 0.0, guided=False) == [
        Ignored(0, "SET_ATTITUDE_TARGET", "not-guided")]
    assert not ap.forced(0.1).any() and ap.ignored[0] == 1


def test_arduplane_ignores_accel_only_local_ned_and_applies_only_the_offset_altitude():
    ap = ArduPlaneInputs(2)
    # mavform's accel output: SET_POSITION_TARGET_LOCAL_NED, MAV_FRAME_LOCAL_NED, mask 3135
    framer = wire.Framer(1, 190)
    st = FollowerStates(np.array([2, 3]), np.array([[0, 0, -100.0], [0, 0, -100.0]]),
                        np.array([[20.0, 0, 0]] * 2))
    for row, data in make_adapter("accel", framer).encode(np.array([[0, 3.0, -2.0], [1.0, 0, 0]]), st, 0):
        m = apm.MAVLink(None).parse_buffer(data)[0]
        events = ap.handle_set_position_target_local_ned(row, m.coordinate_frame, m.type_mask, m.z, 0.0, True,
                                                         100.0)
        assert events == [Ignored(row, "SET_POSITION_TARGET_LOCAL_NED", "not-offset-frame")]
    assert np.isnan(ap.guided_alt_m).all() and not ap.forced(0.0).any()
    # MAV_FRAME_LOCAL_OFFSET_NED: only z, as an altitude offset (−z up), whatever the mask says
    events = ap.handle_set_position_target_local_ned(0, 7, 3135, -15.0, 1.0, True, 100.0)
    assert events == [AltitudeChanged(0, 115.0, 15.0)] and ap.guided_alt_m[0] == 115.0
    ap.handle_set_position_target_local_ned(0, 7, 0, 5.0, 2.0, True, 90.0)
    assert ap.guided_alt_m[0] == 110.0                               # offsets add up on the guided altitude
    assert not ap.forced(2.0).any()                                  # no attitude axis is touched
    # SET_POSITION_TARGET_GLOBAL_INT: only the altitude
    events = ap.handle_set_position_target_global_int(1, 0b110111111000, 80.0, True)
    assert events == [AltitudeChanged(1, 80.0, None)]


def test_px4_takes_mask_7_and_loses_offboard_after_com_of_loss_t():
    px = Px4OffboardInputs(2)
    events = px.handle_set_attitude_target(0, Q, 0.55, 7, 10.0)
    assert events[0].roll and events[0].throttle
    roll, pitch, thr = px.targets(10.5)
    assert np.degrees(roll[0]) == pytest.approx(20.0) and np.degrees(pitch[0]) == pytest.approx(5.0)
    assert thr[0] == pytest.approx(0.55) and np.isnan(roll[1])
    assert px.signal(10.999).tolist() == [True, False] and not px.lost(10.999).any()
    assert px.lost(11.0).tolist() == [True, False]                   # COM_OF_LOSS_T = 1.0 s
    assert np.isnan(px.targets(11.0)[0][0])
    px.handle_set_attitude_target(0, Q, 0.55, 7, 11.2)
    assert not px.lost(11.5).any()
    # clamped to FW_R_LIM / FW_P_LIM_MAX
    px.handle_set_attitude_target(1, euler_to_quaternion(np.deg2rad(70.0), np.deg2rad(40.0), 0.0), 0.3, 7,
                                  12.0)
    roll, pitch, _ = px.targets(12.1)
    assert np.degrees(roll[1]) == pytest.approx(Px4Limits().roll_limit_deg)
    assert np.degrees(pitch[1]) == pytest.approx(Px4Limits().pitch_max_deg)


def test_px4_refuses_rate_setpoints_and_attitude_ignored():
    px = Px4OffboardInputs(1)
    events = px.handle_set_attitude_target(0, Q, 0.5, 128 | 4, 0.0)
    assert events == [Ignored(0, "SET_ATTITUDE_TARGET", "rates")]
    assert px.refused[0] == 1 and not px.signal(0.1).any()
    px.handle_set_attitude_target(0, Q, 0.5, 7 | 64, 0.0)             # throttle ignored: attitude only
    assert np.isnan(px.thrust[0]) and px.signal(0.1)[0]


def test_arduplane_accepts_every_slew_command_the_adapter_sends_and_its_roll_is_the_mapping_bank():
    from mavform.adapters.ardupilot_slew import ArdupilotSlewAdapter
    from sitl.attitude_inputs import MAV_RESULT_ACCEPTED, ArduPlaneSlew

    ad = ArdupilotSlewAdapter(wire.Framer(1, 190))
    slew = ArduPlaneSlew(3)
    heading = np.array([0.3, 2.0, -2.5])
    v = 20.0 * np.column_stack([np.cos(heading), np.sin(heading), np.zeros(3)])
    st = FollowerStates(np.array([2, 3, 4]), np.tile([0.0, 0.0, -100.0], (3, 1)), v)
    a = np.array([[0.0, 0.0, 0.0], [-3.0 * np.sin(2.0), 3.0 * np.cos(2.0), 0.0], [0.0, 0.0, -1.0]])
    peer, results = apm.MAVLink(None), []
    for k in range(50):
        for row, data in ad.encode(a, st, 200 * k):
            m = peer.parse_buffer(data)[0]
            results.append(slew.handle(row, m.command, m.frame, m.param1, m.param2, m.param3, m.z, True))
    assert results and set(results) == {MAV_RESULT_ACCEPTED}
    assert not np.isnan(slew.heading_rad).any() and not np.isnan(slew.airspeed_mps).any()
    bank = slew.roll(heading)
    want = ad.targets(a, st)[4].roll
    assert np.allclose(bank, want, atol=1e-4)                  # the heading asks for the mapping's bank


def test_arduplane_slew_validation_answers_as_the_source():
    from sitl.attitude_inputs import (MAV_RESULT_ACCEPTED, MAV_RESULT_DENIED, MAV_RESULT_FAILED,
                                      MAV_RESULT_UNSUPPORTED, ArduPlaneSlew)

    s = ArduPlaneSlew(1)
    assert s.handle(0, 43002, 0, 0, 90.0, 5.0, 0.0, guided=False) == MAV_RESULT_FAILED
    assert s.handle(0, 43002, 0, 0, 360.0, 5.0, 0.0, True) == MAV_RESULT_DENIED      # heading in [0, 360)
    assert s.handle(0, 43002, 0, 2, 90.0, 5.0, 0.0, True) == MAV_RESULT_DENIED       # heading type 0 or 1
    assert s.handle(0, 43000, 0, 1, 15.0, 1.0, 0.0, True) == MAV_RESULT_DENIED       # ground speed
    assert s.handle(0, 43000, 0, 0, 25.0, 1.0, 0.0, True) == MAV_RESULT_DENIED       # above AIRSPEED_MAX
    assert s.handle(0, 43001, 3, 0, 0.0, 1.0, 0.0, True) == MAV_RESULT_DENIED        # z = 0
    assert s.handle(0, 43001, 3, 0, 0.0, 1.0, -1.0, True) == MAV_RESULT_DENIED       # z = -1
    assert s.handle(0, 43001, 1, 0, 0.0, 1.0, 50.0, True) == MAV_RESULT_DENIED       # LOCAL_NED: no alt frame
    assert s.handle(0, 43001, 3, 0, 0.0, 0.0, 50.0, True) == MAV_RESULT_ACCEPTED
    assert s.climb_rate_mps[0] == 1000.0                                             # 0 = as fast as possible
    assert s.handle(0, 43002, 0, 0, 270.0, 0.0, 0.0, True) == MAV_RESULT_ACCEPTED
    assert s.heading_rad[0] == pytest.approx(-np.pi / 2) and s.accel_limit_mps2[0] == 0.05
    assert s.handle(0, 400, 0, 0, 0.0, 0.0, 0.0, True) == MAV_RESULT_UNSUPPORTED
