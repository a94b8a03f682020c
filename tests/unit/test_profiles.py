"""The autopilot profiles (sitl/profiles.py): mode tables, HEARTBEAT identity, parameter names and encodings,
AUTOPILOT_VERSION capabilities, STATUSTEXT chunking and SYS_STATUS bits; then the same through a vehicle of the
fleet model, with a codec-only peer (no socket)."""

from __future__ import annotations

import struct

import numpy as np
import pytest

from mavform.link.codec import MavCodec, accel_setpoint, mavlink as M
from mavform.link.modes import ARDUPLANE_MODES, PX4_MODES, PlaneMode, px4_custom_mode
from mavform.link.params import SIM_PARAMS, ParamEncoding, decode_param, encode_param, encoding_of_capabilities
from mavform.scenario import load_scenario
from sitl.autopilot import Mode
from sitl.fleet import FleetError, FleetOptions
from sitl.fleet_model import FleetConfig, FleetModel, Link
from sitl.profiles import ARDUPILOT, PX4, ProfileError, profile
from sitl.statustext import ChunkIds, statustext_chunks
from sitl.telemetry import sensor_bits


def test_px4_modes_are_px4_custom_modes():
    assert PX4.mav_autopilot == M.MAV_AUTOPILOT_PX4 == 12 and PX4.mav_type == M.MAV_TYPE_FIXED_WING
    expected = {Mode.POSCTL: (3, 0), Mode.MISSION: (4, 4), Mode.LOITER: (4, 3), Mode.OFFBOARD: (6, 0),
                Mode.RTL: (4, 5)}
    for mode, (main, sub) in expected.items():
        assert PX4.custom_mode(mode) == px4_custom_mode(main, sub) == (main << 16) | (sub << 24)
        assert PX4.mode_of_custom(PX4.custom_mode(mode)) is mode
        assert PX4.mode_of_command(main, sub) is mode
    assert PX4.mode_of_command(4, 0) is Mode.MISSION           # AUTO alone: MISSION, as PX4
    assert PX4.mode_of_command(1, 0) is None                   # MANUAL: not flown


def test_ardupilot_modes_are_plane_mode_numbers():
    assert ARDUPILOT.mav_autopilot == M.MAV_AUTOPILOT_ARDUPILOTMEGA == 3
    numbers = {Mode.MISSION: 10, Mode.RTL: 11, Mode.LOITER: 12, Mode.OFFBOARD: 15, Mode.POSCTL: 7}
    for mode, number in numbers.items():
        assert ARDUPILOT.custom_mode(mode) == number
        assert ARDUPILOT.mode_of_custom(number) is mode
        assert ARDUPILOT.mode_of_command(number, 0) is mode    # DO_SET_MODE param2 = mode number
    assert ARDUPILOT.mode_text(Mode.OFFBOARD) == "GUIDED" and ARDUPILOT.mode_text(Mode.MISSION) == "AUTO"
    assert ARDUPILOT.mode_of_custom(PlaneMode.FBWA) is None
    assert set(ARDUPLANE_MODES) == set(PX4_MODES) == {m.value for m in Mode}


def test_pymavlink_reads_the_profiles_as_ground_stations_do():
    from pymavlink import mavutil

    plane = mavutil.mode_mapping_bynumber(M.MAV_TYPE_FIXED_WING)
    for mode in Mode:
        assert plane[ARDUPILOT.custom_mode(mode)] == ARDUPILOT.mode_text(mode)
        base, main, sub = mavutil.px4_map[PX4.mode_text(mode)]
        assert PX4.custom_mode(mode) == px4_custom_mode(main, sub)


def test_param_encodings():
    # PX4 bytewise: the int32's bytes in the float field; what MAVSDK reads from a C-cast 5.0 is 1084227584
    raw = encode_param(5, True, ParamEncoding.BYTEWISE)
    assert struct.pack("<f", raw) == struct.pack("<i", 5)
    assert decode_param(raw, True, ParamEncoding.BYTEWISE) == 5.0
    assert decode_param(5.0, True, ParamEncoding.BYTEWISE) == 1084227584.0
    assert encode_param(5, True, ParamEncoding.C_CAST) == 5.0 == decode_param(5.0, True, ParamEncoding.C_CAST)
    assert encode_param(0.25, False, ParamEncoding.BYTEWISE) == 0.25          # floats are floats
    for v in (0, 1, -7, 2 ** 24, 2 ** 31 - 1):
        assert decode_param(encode_param(v, True, ParamEncoding.BYTEWISE), True, ParamEncoding.BYTEWISE) == v


def test_capabilities_announce_the_encoding():
    common = (M.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | M.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
              | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
              | M.MAV_PROTOCOL_CAPABILITY_MISSION_INT | M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT)
    for prof, enc in ((PX4, ParamEncoding.BYTEWISE), (ARDUPILOT, ParamEncoding.C_CAST)):
        assert prof.capabilities & common == common
        assert encoding_of_capabilities(prof.capabilities) is enc is prof.param_encoding
    assert not PX4.capabilities & M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
    assert not ARDUPILOT.capabilities & M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE


def test_parameter_names_and_defaults():
    px4 = {s.name: s for s in PX4.own_params(3)}
    assert px4["MAV_SYS_ID"].default == 3 and px4["MAV_SYS_ID"].is_int
    assert (px4["FW_R_LIM"].default, px4["FW_P_LIM_MAX"].default, px4["FW_P_LIM_MIN"].default) == (50, 30, -30)
    assert (px4["FW_THR_MAX"].default, px4["FW_R_TC"].default, px4["FW_P_TC"].default) == (1.0, 0.4, 0.4)
    assert px4["COM_OF_LOSS_T"].default == 1.0 and PX4.loss_timeout_param == "COM_OF_LOSS_T"
    ap = {s.name: s for s in ARDUPILOT.own_params(3)}
    assert ap["SYSID_THISMAV"].default == 3 and ap["GUIDED_TIMEOUT"].default == 3.0
    limits = (ap["ROLL_LIMIT_DEG"].default, ap["PTCH_LIM_MAX_DEG"].default, ap["PTCH_LIM_MIN_DEG"].default)
    assert limits == (45, 20, -25)
    assert ap["THR_MAX"].default == 100 and ap["TRIM_THROTTLE"].is_int
    assert not set(px4) & set(SIM_PARAMS) and not set(ap) & set(SIM_PARAMS)


def test_unknown_profile_is_refused():
    with pytest.raises(ProfileError, match="px4, ardupilot"):
        profile("inav")
    with pytest.raises(FleetError, match="--autopilot"):
        FleetOptions(autopilot="inav").check()


def test_statustext_chunks():
    ids = ChunkIds()
    (one,) = statustext_chunks(6, "x" * 50, ids)
    assert one.id == 0 and one.chunk_seq == 0
    text = "".join(chr(ord("a") + i % 26) for i in range(120))
    chunks = statustext_chunks(4, text, ids)
    assert [c.chunk_seq for c in chunks] == [0, 1, 2] and len({c.id for c in chunks}) == 1 and chunks[0].id != 0
    # through the codec (MAVLink 2 extension fields) and reassembled as a receiver does
    codec_a, codec_b = MavCodec(2, 1), MavCodec(250, 190)
    got = [m for c in chunks for m in codec_b.decode(codec_a.encode(c))]
    assert "".join(m.text for m in got) == text and {m.id for m in got} == {chunks[0].id}
    exact = statustext_chunks(4, "y" * 100, ids)        # a multiple of 50: an empty chunk ends it
    assert [len(c.text) for c in exact] == [50, 50, 0] and exact[0].id != chunks[0].id


def test_sys_status_bits_tell_the_truth():
    present, enabled, health = sensor_bits(False)
    assert health & M.MAV_SYS_STATUS_GEOFENCE and not present & M.MAV_SYS_STATUS_GEOFENCE   # no fence, no breach
    assert present & M.MAV_SYS_STATUS_SENSOR_GPS and health & present == present
    assert not enabled & M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    assert sensor_bits(True)[1] & M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS


# ----------------------------------------------------------------------------------------------------------
# through a vehicle (codec-only peer)

class Peer:
    def __init__(self, model):
        self.model, self.codec = model, MavCodec(250, 190)

    def send(self, sysid, msg, link=Link.GCS):
        out = self.model.receive(sysid - 1, link, self.codec.encode(msg), ("peer", 1))
        return [m for _, o in out for m in MavCodec(250, 190).decode(o.data)]

    def sample(self):
        out = self.model.begin_sample()
        self.model.advance()
        return [m for _, o in out for m in MavCodec(250, 190).decode(o.data)]


def _model(autopilot):
    return FleetModel(load_scenario(), FleetConfig(followers=1, autopilot=autopilot))


def _command(sysid, command, *params):
    p = list(params) + [0.0] * (7 - len(params))
    return M.MAVLink_command_long_message(sysid, 1, command, 0, *p)


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_vehicle_heartbeat_version_and_params(autopilot):
    model, prof = _model(autopilot), profile(autopilot)
    peer = Peer(model)
    hb = [m for m in peer.sample() if m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 2][0]
    assert (hb.autopilot, hb.type) == (prof.mav_autopilot, M.MAV_TYPE_FIXED_WING)
    assert hb.custom_mode == prof.custom_mode(Mode.POSCTL) and hb.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    replies = peer.send(2, _command(2, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION))
    (av,) = [m for m in replies if m.get_type() == "AUTOPILOT_VERSION"]
    assert av.capabilities == prof.capabilities
    replies = peer.send(2, _command(2, M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1))
    assert [m.capabilities for m in replies if m.get_type() == "AUTOPILOT_VERSION"] == [prof.capabilities]
    values = {m.param_id: m for m in peer.send(2, M.MAVLink_param_request_list_message(2, 1))}
    sysid_name = "MAV_SYS_ID" if autopilot == "px4" else "SYSID_THISMAV"
    assert decode_param(values[sysid_name].param_value, True, prof.param_encoding) == 2.0
    assert set(SIM_PARAMS) <= set(values) and {v.param_count for v in values.values()} == {len(values)}
    # an integer written in the profile's encoding is read back the same
    raw = encode_param(777, True, prof.param_encoding)
    (pv,) = peer.send(2, M.MAVLink_param_set_message(2, 1, b"SIM_DIST_SEED", raw, M.MAV_PARAM_TYPE_INT32))[:1]
    assert model.vehicles[1].params["SIM_DIST_SEED"] == 777.0 and pv.param_value == raw


def test_ardupilot_guided_without_stream_and_its_loiter():
    model = _model("ardupilot")
    peer = Peer(model)
    v = model.vehicles[1]
    acks = peer.send(2, _command(2, M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 15))
    assert [a.result for a in acks if a.get_type() == "COMMAND_ACK"] == [M.MAV_RESULT_ACCEPTED]
    assert v.mode is Mode.OFFBOARD
    texts = [m.text for m in acks if m.get_type() == "STATUSTEXT"]
    assert any("GUIDED" in t for t in texts), texts
    peer.send(2, _command(2, M.MAV_CMD_COMPONENT_ARM_DISARM, 1))
    peer.sample()
    sp = accel_setpoint(2, model.time_boot_ms, (0.0, 1.0, 0.0))
    peer.send(2, sp, Link.SUPERVISOR)
    peer.sample()
    assert v.flies_setpoint(model.t_s) and np.allclose(model.u[1], [1.0, 0.0, 0.0])
    for _ in range(int(3.2 / model.dt)):                 # GUIDED_TIMEOUT (3 s) without a setpoint
        peer.sample()
    assert v.mode is Mode.OFFBOARD and not v.autopilot.failsafe and not v.flies_setpoint(model.t_s)
    assert not np.allclose(model.u[1], [1.0, 0.0, 0.0])  # its own loiter
    assert model.lockstep_waiting() == []                # nobody streams: lockstep has no one to wait for


def test_a_system_time_from_the_supervisor_answers_lockstep_and_nothing_else():
    """An output without a stream (ardupilot-slew) answers each sample with SYSTEM_TIME(0, time_boot_ms); the
    fleet then waits for it. A GCS's SYSTEM_TIME, or one with a UTC time, answers nothing."""
    model = _model("ardupilot")
    peer = Peer(model)
    v = model.vehicles[1]
    peer.send(2, _command(2, M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 15))
    peer.send(2, _command(2, M.MAV_CMD_COMPONENT_ARM_DISARM, 1))
    peer.sample()
    T = model.time_boot_ms
    assert model.lockstep_waiting() == [] and not v.answered(T)
    peer.send(2, M.MAVLink_system_time_message(0, T), Link.GCS)              # a ground station's: ignored
    peer.send(2, M.MAVLink_system_time_message(1_700_000_000_000_000, T), Link.SUPERVISOR)   # a clock source
    assert not v.answered(T) and model.lockstep_waiting() == []
    assert peer.send(2, M.MAVLink_system_time_message(0, T), Link.SUPERVISOR) == []   # no reply
    assert v.answered(T) and model.lockstep_waiting() == [1]
    assert not v.streaming(model.t_s) and not v.flies_setpoint(model.t_s)    # no stream, nothing flown
    for _ in range(int(0.6 / model.dt)):                 # answers stop: after 0.5 s nobody to wait for
        peer.sample()
    assert model.lockstep_waiting() == []


def test_px4_return_to_launch_and_hold_and_long_texts():
    model = _model("px4")
    peer = Peer(model)
    v = model.vehicles[1]
    acks = peer.send(2, _command(2, M.MAV_CMD_NAV_RETURN_TO_LAUNCH))
    assert [a.result for a in acks if a.get_type() == "COMMAND_ACK"] == [M.MAV_RESULT_ACCEPTED] and v.mode is Mode.RTL
    acks = peer.send(2, _command(2, M.MAV_CMD_DO_SET_MODE, 29, 4, 3))          # MAVProxy's `mode LOITER`
    assert v.mode is Mode.LOITER
    acks = peer.send(2, _command(2, M.MAV_CMD_DO_SET_MODE, 29, 6, 0))          # OFFBOARD: no stream yet
    assert [a.result for a in acks if a.get_type() == "COMMAND_ACK"] == [M.MAV_RESULT_TEMPORARILY_REJECTED]
    chunks = [m for m in acks if m.get_type() == "STATUSTEXT"]
    assert len(chunks) >= 2 and {c.id for c in chunks} != {0}
    assert "setpoints streaming >= 2 Hz for >= 1 s" in "".join(c.text for c in chunks)
    # ArduPilot's force-arm code does not force a PX4 disarm in flight
    peer.send(2, _command(2, M.MAV_CMD_COMPONENT_ARM_DISARM, 1))
    peer.sample()
    peer.sample()
    peer.send(2, _command(2, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 2989))
    assert v.autopilot.armed
    peer.send(2, _command(2, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196))
    assert not v.autopilot.armed
