"""The SITL's airframes (issue 11): ``ideal`` unchanged, ``realistic`` flown through each profile's attitude rules,
its echo, telemetry and counters; a codec-only peer moves bytes to the fleet model (no socket)."""

from __future__ import annotations

import numpy as np
import pytest

from mavform.adapters.attitude import euler_to_quaternion
from mavform.frames import ned_to_enu
from mavform.link.codec import MavCodec, accel_setpoint, mavlink as M
from mavform.scenario import load_scenario
from sitl.airframes import AirframeError, check_airframe
from sitl.autopilot import Mode
from sitl.fleet_model import FleetConfig, FleetModel, Link

CUSTOM = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED


class Peer:
    def __init__(self, model):
        self.model, self.codec = model, MavCodec(250, 190)

    def send(self, sysid, msg, link=Link.SUPERVISOR):
        out = self.model.receive(sysid - 1, link, self.codec.encode(msg), ("peer", 1))
        return [m for _, o in out for m in MavCodec(250, 190).decode(o.data)]

    def sample(self):
        out = self.model.begin_sample()
        msgs = [m for _, o in out for m in MavCodec(250, 190).decode(o.data)]
        self.model.advance()
        return msgs


def _cmd(sysid, command, *params):
    p = list(params) + [0.0] * (7 - len(params))
    return M.MAVLink_command_long_message(sysid, 1, command, 0, *p)


def _att(model, sysid, roll, pitch, thrust, mask):
    q = euler_to_quaternion(np.array([roll]), np.array([pitch]), np.array([0.0]))[0].tolist()
    return M.MAVLink_set_attitude_target_message(model.time_boot_ms, sysid, 1, mask, q, 0.0, 0.0, 0.0, thrust)


def _flying(autopilot, airframe="realistic"):
    model = FleetModel(load_scenario(), FleetConfig(followers=1, autopilot=autopilot, airframe=airframe))
    peer = Peer(model)
    for s in (1, 2):
        peer.send(s, _cmd(s, M.MAV_CMD_COMPONENT_ARM_DISARM, 1))
    peer.sample()
    return model, peer


def test_airframe_names_and_the_ideal_default():
    assert check_airframe("realistic") == "realistic" and check_airframe("jsbsim:c172p") == "jsbsim:c172p"
    with pytest.raises(AirframeError, match="ideal, realistic"):
        check_airframe("6dof")
    model = FleetModel(load_scenario(), FleetConfig(followers=1))
    assert model.airframe == "ideal" and model.airframes is None


def test_px4_flies_attitude_targets_in_offboard_and_fails_safe_after_com_of_loss_t():
    model, peer = _flying("px4")
    v = model.vehicles[1]
    for _ in range(60):                                   # the stream first (PX4's OFFBOARD entry rule)
        peer.send(2, _att(model, 2, 0.3, 0.05, 0.5, 7))
        assert v.answered(model.time_boot_ms)             # lockstep: an attitude target answers its sample
        peer.sample()
    acks = peer.send(2, _cmd(2, M.MAV_CMD_DO_SET_MODE, CUSTOM, 6, 0))
    assert [a.result for a in acks if a.get_type() == "COMMAND_ACK"] == [M.MAV_RESULT_ACCEPTED]
    for _ in range(100):
        peer.send(2, _att(model, 2, 0.3, 0.05, 0.5, 7))
        msgs = peer.sample()
    af = model.airframes.airframe
    assert af.roll[1] == pytest.approx(0.3, abs=0.01) and af.throttle[1] == pytest.approx(0.5)
    att = [m for m in msgs if m.get_type() == "ATTITUDE" and m.get_srcSystem() == 2]
    for _ in range(10):
        att += [m for m in peer.sample() if m.get_type() in ("ATTITUDE", "VFR_HUD") and m.get_srcSystem() == 2]
    (a, *_), (hud, *_) = ([m for m in att if m.get_type() == t] for t in ("ATTITUDE", "VFR_HUD"))
    assert a.roll == pytest.approx(0.3, abs=0.01) and hud.throttle == 50 and hud.airspeed > 10
    for _ in range(int(1.1 / model.dt)):                  # COM_OF_LOSS_T without a target
        texts = [m.text for m in peer.sample() if m.get_type() == "STATUSTEXT"]
    assert v.mode is Mode.LOITER and v.autopilot.failsafe


def test_arduplane_ignores_accel_takes_offset_altitude_and_reverts_each_axis_after_3_s():
    model, peer = _flying("ardupilot")
    v = model.vehicles[1]
    peer.send(2, _cmd(2, M.MAV_CMD_DO_SET_MODE, CUSTOM, 15))
    assert v.mode is Mode.OFFBOARD
    peer.sample()
    own = model.u[1].copy()
    peer.send(2, accel_setpoint(2, model.time_boot_ms, (3.0, 3.0, -3.0)))      # mavform's accel setpoint
    peer.sample()
    assert v.counters.setpoints_accepted == 0 and not v.flies_setpoint(model.t_s)
    assert not np.allclose(model.u[1], ned_to_enu(np.array([3.0, 3.0, -3.0])))
    alt = v.current_alt_m
    offset = M.MAVLink_set_position_target_local_ned_message(
        model.time_boot_ms, 2, 1, M.MAV_FRAME_LOCAL_OFFSET_NED, 3135, 5.0, 7.0, -10.0, 0, 0, 0, 2.0, 2.0, 2.0, 0, 0)
    peer.send(2, offset)
    assert v.guided_alt_m == pytest.approx(alt + 10.0, abs=0.5)                # only the altitude moved
    assert v.guided_centre_enu is None and v.counters.setpoints_accepted == 0
    del own
    # roll only (198), then roll + pitch + throttle (132): each axis on its own 3 s clock
    t_roll = model.t_s
    peer.send(2, _att(model, 2, 0.35, 0.0, 0.0, 198))
    peer.sample()
    for _ in range(50):
        peer.send(2, _att(model, 2, 0.35, 0.08, 0.6, 132))
        peer.sample()
    t_last = model.t_s - model.dt
    assert np.isfinite(v.attitude_targets(model.t_s, 0.0)).all()
    while model.t_s < t_last + 2.9:
        peer.sample()
    assert np.isfinite(v.attitude_targets(model.t_s, 0.0)).all()              # inside GUIDED_TIMEOUT
    while model.t_s < t_last + 3.05:
        peer.sample()
    assert np.isnan(v.attitude_targets(model.t_s, 0.0)).all()                 # every axis back to the loiter
    assert v.mode is Mode.OFFBOARD and t_roll < t_last
    # ArduPlane puts a yaw angle (mask 7) on the rudder: counted, never flown
    peer.send(2, _att(model, 2, 0.1, 0.0, 0.5, 7))
    assert v.att_inputs.rudder_yaw[0] == 1


def test_arduplane_guided_commands_are_acknowledged_as_arduplane_does():
    model, peer = _flying("ardupilot")
    v = model.vehicles[1]

    def cmd_int(command, frame, p1, p2, p3, x=0, y=0, z=0.0):
        acks = peer.send(2, M.MAVLink_command_int_message(2, 1, frame, command, 0, 0, p1, p2, p3, 0, x, y, z))
        return [a.result for a in acks if a.get_type() == "COMMAND_ACK"]
    assert cmd_int(43002, 0, 0, 90.0, 5.0) == [M.MAV_RESULT_FAILED]           # not in GUIDED
    peer.send(2, _cmd(2, M.MAV_CMD_DO_SET_MODE, CUSTOM, 15))
    assert cmd_int(43002, 0, 0, 90.0, 5.0) == [M.MAV_RESULT_ACCEPTED]
    assert cmd_int(43002, 0, 0, 360.0, 5.0) == [M.MAV_RESULT_DENIED]
    assert cmd_int(43000, 0, 0, 16.0, 1.0) == [M.MAV_RESULT_ACCEPTED]
    assert cmd_int(43000, 0, 0, 40.0, 1.0) == [M.MAV_RESULT_DENIED]
    assert cmd_int(43001, 3, 0, 0, 1.0, z=110.0) == [M.MAV_RESULT_ACCEPTED] and v.guided_alt_m == 110.0
    lat, lon = int(47.3986 * 1e7), int(8.5460 * 1e7)
    assert cmd_int(M.MAV_CMD_DO_REPOSITION, 6, -1, 0, 0, lat, lon, 120.0) == [M.MAV_RESULT_ACCEPTED]
    east, north = v.guided_centre_enu
    assert north == pytest.approx(95.4, abs=1.0) and east == pytest.approx(30.5, abs=1.0)
    roll = v.attitude_targets(model.t_s, 0.0)[0]                              # heading 90° from course 0
    assert roll == pytest.approx(np.arctan(5.0 / 9.80665), abs=1e-6)


def test_the_echo_is_the_healthy_acceleration_and_faults_act_where_they_would():
    model, peer = _flying("px4")
    v = model.vehicles[1]
    assert v.set_param("SIM_DIST_MAX", 0.0, model.t_s)
    for _ in range(5):
        peer.sample()
    vel0 = model.state.velocity[1].copy()
    msgs = peer.sample()
    vel1 = model.state.velocity[1].copy()
    (echo,) = [m for m in peer.sample() if m.get_type() == "POSITION_TARGET_LOCAL_NED" and m.get_srcSystem() == 2]
    del msgs
    produced = (vel1 - vel0) / model.dt
    assert np.allclose(ned_to_enu(np.array([echo.afx, echo.afy, echo.afz])), produced, atol=2e-3)
    # an additive fault: the vehicle's acceleration moves by it, the echo does not
    assert v.set_param("SIM_FLT_AX", 2.0, model.t_s)
    peer.sample()
    vel0 = model.state.velocity[1].copy()
    peer.sample()
    produced = (model.state.velocity[1] - vel0) / model.dt
    echo = model.airframes.echo_enu[1]
    assert ned_to_enu(np.array([2.0, 0.0, 0.0])) == pytest.approx(produced - echo, abs=0.05)
    # δ is a thrust loss and a loop effectiveness loss
    assert v.set_param("SIM_FLT_AX", 0.0, model.t_s) and v.set_param("SIM_FLT_DELTA", 0.5, model.t_s)
    peer.sample()
    peer.sample()
    assert model.airframes.airframe._thrust_loss[1] == 0.5 and model.airframes.airframe._eff_roll[1] == 0.5


def test_a_stall_is_counted_and_announced():
    model, peer = _flying("px4")
    for _ in range(60):
        peer.send(2, _att(model, 2, 0.0, np.deg2rad(30.0), 0.0, 7))
        peer.sample()
    peer.send(2, _cmd(2, M.MAV_CMD_DO_SET_MODE, CUSTOM, 6, 0))
    texts = []
    for _ in range(250):
        peer.send(2, _att(model, 2, 0.0, np.deg2rad(30.0), 0.0, 7))
        texts += [m.text for m in peer.sample() if m.get_type() == "STATUSTEXT" and m.get_srcSystem() == 2]
    assert model.stalls >= 1 and any(t.startswith("stall at") for t in texts), texts


def test_the_realistic_fleet_starts_trimmed_in_its_leader_s_turn():
    """The scenario's formation is already flying the leader's path at t = 0 (the leader on its reference, the
    followers at their slots): every airframe starts banked and trimmed for the path's acceleration (Section 5:
    4 m/s² toward the spiral's axis), not wings level. Before, the leader took ≈ 1 s to roll into its own turn
    and drifted off its path while echoing the −4 m/s² it commanded; through px4-attitude at 20 m/s, 1 funnel
    violation on seed 1 (3 / 4 on seeds 4 / 6) came from that start, now 0 (1 / 2)."""
    model = FleetModel(load_scenario(), FleetConfig(followers=2, airframe="realistic"))
    roll = model.airframes.airframe.roll.copy()                  # every vehicle and its twin, before any step
    np.testing.assert_allclose(np.degrees(roll), -np.degrees(np.arctan(4.0 / 9.80665)), atol=0.5)  # left
    peer = Peer(model)
    peer.send(1, _cmd(1, M.MAV_CMD_COMPONENT_ARM_DISARM, 1))
    v0 = model.state.velocity[0].copy()
    peer.sample()
    accel = (model.state.velocity[0] - v0) / model.dt              # the leader's, ENU, over its first step
    np.testing.assert_allclose(accel, [-4.0, 0.0, 0.0], atol=0.1)  # the spiral's axis is −x from (100, 0)
