"""What a vehicle answers a ground station off the happy path (sitl/vehicle_ground.py, sitl/vehicle_attitude.py):
non-finite ArduPlane guided commands are DENIED and never reach the physics, DO_REPOSITION's CHANGE_MODE flag
switches to GUIDED, a mission upload is refused with an ACK (no ground station waits for nothing), a flood of
PARAM_REQUEST_LIST is paced, and PROTOCOL_VERSION / MESSAGE_INTERVAL are answered. A pure codec peer wired to
the fleet model, no socket; every datagram a vehicle sends is decoded back (a bad packet would fail here)."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest

from mavform.link import wire
from mavform.link.codec import MavCodec, mavlink as M
from mavform.scenario import load_scenario
from sitl.autopilot import Mode
from sitl.fleet_model import FleetConfig, FleetModel, Link
from sitl.vehicle_ground import PARAM_LISTS_PER_WINDOW

CUSTOM = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
GUIDED, LOITER = 15, 12
NAN, INF = math.nan, math.inf


class Peer:
    def __init__(self, model):
        self.model, self.codec = model, MavCodec(250, 190)
        self.raw: list[bytes] = []

    def send(self, sysid, msg, link=Link.GCS):
        out = self.model.receive(sysid - 1, link, self.codec.encode(msg), ("gcs", 1))
        self.raw += [o.data for _, o in out]
        return [m for _, o in out for m in MavCodec(250, 190).decode(o.data)]

    def cmd(self, sysid, command, *params):
        p = list(params) + [0.0] * (7 - len(params))
        return self.send(sysid, M.MAVLink_command_long_message(sysid, 1, command, 0, *p))

    def cmd_int(self, sysid, command, frame, p1, p2, p3, x=0, y=0, z=0.0, p4=0.0):
        acks = self.send(sysid, M.MAVLink_command_int_message(sysid, 1, frame, command, 0, 0, p1, p2, p3, p4,
                                                              x, y, z))
        return [a.result for a in acks if a.get_type() == "COMMAND_ACK"]

    def fly(self, n=1):
        for _ in range(n):
            self.model.begin_sample()
            self.model.advance()


def _flying(autopilot="ardupilot", airframe="ideal"):
    model = FleetModel(load_scenario(), FleetConfig(followers=1, autopilot=autopilot, airframe=airframe))
    peer = Peer(model)
    for s in (1, 2):
        peer.cmd(s, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    peer.fly(5)
    return model, peer


LAT, LON = int(47.3986 * 1e7), int(8.5460 * 1e7)


@pytest.mark.parametrize("airframe", ["ideal", "realistic"])
def test_a_non_finite_or_absurd_guided_target_is_denied_and_the_fleet_flies_on(airframe):
    """Was: DO_REPOSITION or GUIDED_CHANGE_ALTITUDE with a NaN / ±Inf altitude was ACCEPTED, and the next physics
    step raised (``accel: non-finite value``), which stopped the whole fleet; a NaN heading or speed raised in
    ``int()`` (a traceback per packet, no ACK)."""
    model, peer = _flying(airframe=airframe)
    v = model.vehicles[1]
    peer.cmd(2, M.MAV_CMD_DO_SET_MODE, CUSTOM, GUIDED)
    assert v.mode is Mode.OFFBOARD
    DENIED = [M.MAV_RESULT_DENIED]
    for z in (NAN, INF, -INF, 1e6):
        assert peer.cmd_int(2, M.MAV_CMD_DO_REPOSITION, 6, -1, 0, 0, LAT, LON, z) == DENIED
        assert peer.cmd_int(2, 43001, 3, 0, 0, 1.0, z=z) == DENIED
    assert peer.cmd_int(2, 43001, 3, 0, 0, NAN, z=110.0) == DENIED                 # the climb rate
    for p1, p2, p3 in ((NAN, 90.0, 5.0), (0, NAN, 5.0), (0, 90.0, NAN), (0, 90.0, INF)):
        assert peer.cmd_int(2, 43002, 0, p1, p2, p3) == DENIED                      # heading
    for p1, p2, p3 in ((NAN, 16.0, 1.0), (0, 16.0, NAN)):
        assert peer.cmd_int(2, 43000, 0, p1, p2, p3) == DENIED                      # speed
    for x, y in ((91 * 10**7, LON), (LAT, 181 * 10**7), (2**31 - 1, LON)):       # check_latlng
        assert peer.cmd_int(2, M.MAV_CMD_DO_REPOSITION, 6, -1, 0, 0, x, y, 120.0) == DENIED
    assert peer.cmd_int(2, M.MAV_CMD_DO_REPOSITION, 6, -1, NAN, 0, LAT, LON, 120.0) == [M.MAV_RESULT_ACCEPTED]
    peer.fly(100)                                                  # was: ValueError out of physics.step
    assert v.mode is Mode.OFFBOARD and np.isfinite(model.state.x).all()
    assert v.counters.commands_nonfinite == 0                    # nothing reached the guidance's backstop
    assert v.guided_alt_m == 120.0 and v.guided_centre_enu is not None


def test_do_reposition_with_the_change_mode_flag_switches_to_guided_and_a_new_entry_starts_where_it_is():
    """Was: ACCEPTED from LOITER with the flag, but the vehicle stayed in LOITER (QGroundControl's "go to
    location", MAVSDK's goto_location); and the stored point was flown at the next GUIDED entry."""
    model, peer = _flying()
    v = model.vehicles[1]
    peer.cmd(2, M.MAV_CMD_DO_SET_MODE, CUSTOM, LOITER)
    assert v.mode is Mode.LOITER
    assert peer.cmd_int(2, M.MAV_CMD_DO_REPOSITION, 6, -1, 0, 0, LAT, LON, 120.0) == [M.MAV_RESULT_FAILED]
    assert v.guided_centre_enu is None                           # no flag: nothing stored
    flag = M.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE
    # QGroundControl's form: absolute altitude (MAV_FRAME_GLOBAL), speed -1, yaw NaN
    assert peer.cmd_int(2, M.MAV_CMD_DO_REPOSITION, 0, -1, flag, 0, LAT, LON, 488.0 + 130.0, p4=NAN) == \
        [M.MAV_RESULT_ACCEPTED]
    assert v.mode is Mode.OFFBOARD and v.guided_alt_m == pytest.approx(130.0)
    east, north = v.guided_centre_enu
    assert north == pytest.approx(95.4, abs=1.0) and east == pytest.approx(30.5, abs=1.0)
    peer.cmd(2, M.MAV_CMD_DO_SET_MODE, CUSTOM, LOITER)
    peer.cmd(2, M.MAV_CMD_DO_SET_MODE, CUSTOM, GUIDED)
    assert v.guided_centre_enu is None and v.guided_alt_m is None    # GUIDED entered again: where it is
    assert peer.cmd_int(2, M.MAV_CMD_DO_REPOSITION, 11, -1, 0, 0, LAT, LON, 90.0) == [M.MAV_RESULT_ACCEPTED]
    assert peer.cmd_int(2, M.MAV_CMD_DO_REPOSITION, 1, -1, 0, 0, LAT, LON, 90.0) == [M.MAV_RESULT_DENIED]


def test_a_mode_change_clears_the_slew_targets_as_arduplane_does():
    model, peer = _flying(airframe="realistic")
    v = model.vehicles[1]
    peer.cmd(2, M.MAV_CMD_DO_SET_MODE, CUSTOM, GUIDED)
    assert peer.cmd_int(2, 43002, 0, 0, 90.0, 5.0) == [M.MAV_RESULT_ACCEPTED]
    assert peer.cmd_int(2, 43000, 0, 0, 16.0, 1.0) == [M.MAV_RESULT_ACCEPTED]
    assert not math.isnan(v.slew.heading_rad[0]) and not math.isnan(v.slew.airspeed_mps[0])
    peer.cmd(2, M.MAV_CMD_DO_SET_MODE, CUSTOM, LOITER)
    peer.cmd(2, M.MAV_CMD_DO_SET_MODE, CUSTOM, GUIDED)
    assert math.isnan(v.slew.heading_rad[0]) and math.isnan(v.slew.airspeed_mps[0])
    assert np.isnan(v.attitude_targets(model.t_s, 0.0)).all()     # the guided loiter flies it


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_the_mission_protocol_always_answers(autopilot):
    """Was: MISSION_COUNT, MISSION_CLEAR_ALL, MISSION_REQUEST_INT and a lone MISSION_ITEM_INT got no reply, so a
    ground station's upload waited for its timeout."""
    model, peer = _flying(autopilot)

    def ack(msg):
        replies = peer.send(2, msg)
        (a,) = [m for m in replies if m.get_type() == "MISSION_ACK"]
        assert (a.target_system, a.target_component) == (250, 190)
        return a.type, replies
    (count,) = [m for m in peer.send(2, M.MAVLink_mission_request_list_message(2, 1, 0))
                if m.get_type() == "MISSION_COUNT"]
    assert count.count == 0
    result, replies = ack(M.MAVLink_mission_count_message(2, 1, 2, 0))
    assert result == M.MAV_MISSION_UNSUPPORTED
    assert any(m.get_type() == "STATUSTEXT" and "mission upload refused" in m.text for m in replies)
    item = M.MAVLink_mission_item_int_message(2, 1, 0, 6, 16, 0, 1, 0, 0, 0, 0, LAT, LON, 100.0, 0)
    assert ack(item)[0] == M.MAV_MISSION_UNSUPPORTED
    assert ack(M.MAVLink_mission_request_int_message(2, 1, 0, 0))[0] == M.MAV_MISSION_INVALID_SEQUENCE
    assert ack(M.MAVLink_mission_clear_all_message(2, 1, 0))[0] == M.MAV_MISSION_ACCEPTED
    other = peer.codec.encode(M.MAVLink_mission_count_message(3, 1, 2, 0))        # another vehicle's: nothing
    assert model.receive(1, Link.GCS, other, ("gcs", 1)) == []


def test_a_flood_of_param_request_list_is_paced_not_amplified():
    """Was: every PARAM_REQUEST_LIST answered at once with every parameter (20×, to a spoofable address): a
    flood stalled the fleet's clock. Now at most PARAM_LISTS_PER_WINDOW lists per link per second."""
    model, peer = _flying("px4")
    v = model.vehicles[1]
    n = v.param_count()
    values = [m for _ in range(50) for m in peer.send(2, M.MAVLink_param_request_list_message(2, 1))
              if m.get_type() == "PARAM_VALUE"]
    assert len(values) == PARAM_LISTS_PER_WINDOW * n and v.counters.params_lists_paced == 50 - PARAM_LISTS_PER_WINDOW
    indexes = sorted(m.param_index for m in values[:n])
    assert indexes == list(range(n)) and all(m.param_count == n for m in values)
    # the supervisor link has its own pace; a second later the ground station is answered again
    sup = [m for m in peer.send(2, M.MAVLink_param_request_list_message(2, 1), Link.SUPERVISOR)
           if m.get_type() == "PARAM_VALUE"]
    assert len(sup) == n
    peer.fly(int(1.0 / model.dt) + 1)
    again = [m for m in peer.send(2, M.MAVLink_param_request_list_message(2, 1)) if m.get_type() == "PARAM_VALUE"]
    assert len(again) == n


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_protocol_version_and_message_interval_are_answered(autopilot):
    """QGroundControl sends MAV_CMD_REQUEST_PROTOCOL_VERSION at connect and drops to MAVLink 1 unless it is
    ACCEPTED (PX4 answers PROTOCOL_VERSION); GET_MESSAGE_INTERVAL is answered with MESSAGE_INTERVAL per link."""
    model, peer = _flying(autopilot)
    before = len(peer.raw)
    (ack,) = [m for m in peer.cmd(2, M.MAV_CMD_REQUEST_PROTOCOL_VERSION, 1) if m.get_type() == "COMMAND_ACK"]
    assert ack.result == M.MAV_RESULT_ACCEPTED
    (packet,) = [d for d in peer.raw[before:] if d[7:10] == wire.ID_PROTOCOL_VERSION.to_bytes(3, "little")]
    assert packet[0] == wire.MAGIC_V2 and packet[5:7] == bytes((2, 1))              # from sysid 2, compid 1
    payload = packet[10:10 + packet[1]] + bytes(22 - packet[1])
    assert struct.unpack("<3H", payload[:6]) == (200, 200, 200)
    assert wire.mavlink2_crc(packet[1:10 + packet[1]], 300) == int.from_bytes(packet[-2:], "little")
    before = len(peer.raw)
    acks = [m for m in peer.cmd(2, M.MAV_CMD_REQUEST_MESSAGE, 300) if m.get_type() == "COMMAND_ACK"]
    assert acks[0].result == M.MAV_RESULT_ACCEPTED and len(peer.raw) == before + 2
    for link, hz in ((Link.GCS, 10.0), (Link.SUPERVISOR, 50.0)):
        replies = peer.send(2, M.MAVLink_command_long_message(2, 1, M.MAV_CMD_GET_MESSAGE_INTERVAL, 0,
                                                              M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 0, 0, 0, 0, 0, 0),
                            link)
        (iv,) = [m for m in replies if m.get_type() == "MESSAGE_INTERVAL"]
        assert iv.message_id == M.MAVLINK_MSG_ID_LOCAL_POSITION_NED and iv.interval_us == round(1e6 / hz)
    (iv,) = [m for m in peer.send(2, M.MAVLink_command_long_message(2, 1, M.MAV_CMD_GET_MESSAGE_INTERVAL, 0,
                                                                    M.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW, 0, 0, 0, 0,
                                                                    0, 0))
             if m.get_type() == "MESSAGE_INTERVAL"]
    assert iv.interval_us == 0                                    # not streamed
    (ack,) = [m for m in peer.cmd(2, M.MAV_CMD_GET_MESSAGE_INTERVAL, NAN) if m.get_type() == "COMMAND_ACK"]
    assert ack.result == M.MAV_RESULT_DENIED


def test_a_refused_integer_parameter_says_the_value_it_read():
    """PX4 encodes integers bytewise: a PARAM_SET of SIM_FLT_SHAPE 1.0 as a plain float reads as 1065353216 and
    is refused; the text said `SIM_FLT_SHAPE: 1 refused [0, 3]`, as if 1 were out of range."""
    model, peer = _flying("px4")
    replies = peer.send(2, M.MAVLink_param_set_message(2, 1, b"SIM_FLT_SHAPE", 1.0, M.MAV_PARAM_TYPE_INT32))
    text = "".join(m.text for m in replies if m.get_type() == "STATUSTEXT")     # one text in 50-byte chunks
    assert text == "SIM_FLT_SHAPE: 1065353216 refused [0, 3] (param_value 1 read as this vehicle encodes integers)"
    replies = peer.send(2, M.MAVLink_param_set_message(2, 1, b"SIM_DIST_MAX", -1.0, M.MAV_PARAM_TYPE_REAL32))
    assert "".join(m.text for m in replies if m.get_type() == "STATUSTEXT").startswith("SIM_DIST_MAX: -1 refused [")


def test_the_fleet_stop_line_counts_what_the_vehicles_did_not_act_on():
    from sitl.cli import _refused_input

    model, peer = _flying("px4")
    assert _refused_input(model) == ""
    model.receive(1, Link.GCS, b"\xfd\x09garbage", ("gcs", 1))
    model.receive(0, Link.GCS, bytes(range(40)), ("gcs", 1))
    peer.cmd(2, M.MAV_CMD_COMPONENT_ARM_DISARM, NAN)
    for _ in range(PARAM_LISTS_PER_WINDOW + 3):
        peer.send(2, M.MAVLink_param_request_list_message(2, 1))
    assert _refused_input(model) == (", 2 undecodable packets, 1 commands refused for their parameters, "
                                     "3 parameter lists paced")
