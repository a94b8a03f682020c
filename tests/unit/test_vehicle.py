"""sitl.vehicle / sitl.fleet_model: peer-pair tests, a pure codec peer wired to the fleet model, no socket."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mavform.link.codec import MavCodec, RefusalReason, accel_setpoint, mavlink as M
from mavform.plant import physics
from mavform.plant.trajectory import Reference, tracking_accel
from mavform.plant.world import fleet_faults, fleet_state, fleet_wind
from sitl.autopilot import CUSTOM_MODE, Mode
from sitl.fleet_model import FleetModel, Link
from sitl.profiles import ParamEncoding, decode_param, encode_param

BYTEWISE = ParamEncoding.BYTEWISE


class Peer:
    """A ground station / supervisor made of a codec only; moves bytes to and from the model."""

    def __init__(self, model: FleetModel):
        self.model = model
        self.codec = MavCodec(250, 190)
        self.inbox: list = []

    def send(self, sysid: int, msg, link: Link = Link.SUPERVISOR):
        out = self.model.receive(sysid - 1, link, self.codec.encode(msg), ("peer", 1))
        # replies go to the requester; event STATUSTEXTs (addr None) to every link's configured target
        assert all(o.addr in (("peer", 1), None) for _, o in out)
        msgs = [m for _, o in out for m in self.codec.decode(o.data)]
        self.inbox.extend(msgs)
        return msgs

    def command(self, sysid, command, *params, link=Link.SUPERVISOR):
        p = list(params) + [0.0] * (7 - len(params))
        replies = self.send(sysid, M.MAVLink_command_long_message(sysid, 1, command, 0, *p), link)
        return next(m for m in replies if m.get_type() == "COMMAND_ACK")

    def step(self, n=1, respond=None):
        """n samples + steps; ``respond(sysid, t_ms)`` may return a setpoint accel (NED) to send."""
        telemetry = []
        for _ in range(n):
            for i, o in self.model.begin_sample():
                telemetry.extend(self.codec.decode(o.data))
            if respond is not None:
                for v in self.model.vehicles:
                    a = respond(v.sysid, self.model.time_boot_ms)
                    if a is not None:
                        self.send(v.sysid, accel_setpoint(v.sysid, self.model.time_boot_ms, a))
            self.model.advance()
        return telemetry


@pytest.fixture
def model(scenario):
    return FleetModel(scenario)


def test_start_disarmed_frozen_but_streaming(model, scenario):
    peer = Peer(model)
    initial = fleet_state(scenario)
    tele = peer.step(10)
    np.testing.assert_array_equal(model.state.position, initial.position)
    stamps = sorted({m.time_boot_ms for m in tele if m.get_type() == "LOCAL_POSITION_NED"})
    assert stamps == list(range(0, 200, 20))
    hb = [m for m in tele if m.get_type() == "HEARTBEAT"]
    assert {m.get_srcSystem() for m in hb} == {1, 2, 3, 4, 5}
    assert all(m.system_status == M.MAV_STATE_STANDBY for m in hb)


def test_leader_armed_late_reproduces_the_offline_loop_bit_for_bit(model, scenario):
    peer = Peer(model)
    peer.step(7)                                              # 7 frozen steps on the rail
    assert peer.command(1, M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
    tele = peer.step(50)
    # the offline loop for the leader alone, from tau = 0
    ref = Reference.from_leader(scenario.leader)
    st = fleet_state(scenario)
    state = physics.State(st.position[:1].copy(), st.speed[:1].copy(), st.phi[:1].copy(), st.mu[:1].copy())
    echoes = []
    for k in range(50):
        u = tracking_accel(ref, k * scenario.dt_s, state.position[0], state.velocity[0])
        echoes.append(u)
        state, _ = physics.step(state, u[None, :], scenario.dt_s)
    np.testing.assert_array_equal(model.state.position[0], state.position[0])
    np.testing.assert_array_equal(model.state.speed[0], state.speed[0])
    # the echoed target of the leader is the command applied over the step starting at that sample
    pt = {m.time_boot_ms: m for m in tele if m.get_type() == "POSITION_TARGET_LOCAL_NED" and m.get_srcSystem() == 1}
    assert sorted(pt) == [20 * k for k in range(7, 57)]
    u_ned = np.array([[pt[t].afx, pt[t].afy, pt[t].afz] for t in sorted(pt)])
    np.testing.assert_allclose(u_ned, np.array(echoes)[:, [1, 0, 2]] * [1, 1, -1], rtol=1e-6, atol=1e-6)


def test_offboard_entry_after_one_second_of_stream_and_loss_at_com_of_loss_t(model):
    peer = Peer(model)
    stream = {"on": True}
    respond = lambda s, t: (0.0, 0.0, 0.0) if s == 2 and stream["on"] else None
    peer.step(5, respond)
    ack = peer.command(2, M.MAV_CMD_DO_SET_MODE, 1, 6, 0)
    assert ack.result == M.MAV_RESULT_TEMPORARILY_REJECTED
    peer.step(45, respond)                                    # stream started at t=0: now t = 1.0 s
    assert peer.command(2, M.MAV_CMD_DO_SET_MODE, 1, 6, 0).result == M.MAV_RESULT_ACCEPTED
    assert peer.command(2, M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
    peer.step(10, respond)
    stream["on"] = False
    t_last = model.vehicles[1].setpoint_time_boot_ms
    tele = peer.step(80)
    failsafe = []
    for m in tele:
        if m.get_srcSystem() == 2 and m.get_type() == "LOCAL_POSITION_NED":
            t = m.time_boot_ms
        if m.get_srcSystem() == 2 and m.get_type() == "HEARTBEAT" and m.custom_mode == CUSTOM_MODE[Mode.LOITER]:
            failsafe.append(m)
    v = model.vehicles[1]
    assert v.mode is Mode.LOITER and v.autopilot.failsafe
    change = next(e for e in v.events if getattr(e, "mode", None) is Mode.LOITER)
    assert change.t_s * 1000 - t_last == pytest.approx(1020)
    assert failsafe and failsafe[0].system_status == M.MAV_STATE_CRITICAL


def test_setpoint_clamped_and_refusals_counted(model):
    peer = Peer(model)
    v = model.vehicles[1]
    peer.send(2, accel_setpoint(2, 0, (100.0, 0.0, 0.0)))
    assert v.counters.setpoints_clamped == 1
    assert np.linalg.norm(v.setpoint_enu) == pytest.approx(v.params["SIM_ACC_MAX"])
    before = v.setpoint_enu.copy()
    bad = accel_setpoint(2, 0, (1.0, 0.0, 0.0)); bad.type_mask = 3576
    replies = peer.send(2, bad)
    assert v.counters.refused[RefusalReason.TYPE_MASK] == 1
    assert any(m.get_type() == "STATUSTEXT" for m in replies)
    np.testing.assert_array_equal(v.setpoint_enu, before)
    peer.send(3, accel_setpoint(2, 0, (1.0, 0.0, 0.0)))       # addressed to another vehicle
    assert model.vehicles[2].counters.setpoints_wrong_target == 1


def test_param_protocol_consistent(model):
    peer = Peer(model)
    replies = peer.send(2, M.MAVLink_param_request_list_message(2, 1), Link.GCS)
    count = replies[0].param_count
    assert len(replies) == count == model.vehicles[1].param_count()
    assert [m.param_index for m in replies] == list(range(count))
    # the default px4 profile: INT32 values bytewise in the float field (sitl.profiles)
    (pv,) = peer.send(2, M.MAVLink_param_set_message(2, 1, b"SIM_FLT_SHAPE", encode_param(4, True, BYTEWISE),
                                                     M.MAV_PARAM_TYPE_INT32))[-1:]
    assert pv.param_value == 0.0                               # refused: value in force
    (pv,) = peer.send(2, M.MAVLink_param_set_message(2, 1, b"MAV_SYS_ID", encode_param(9, True, BYTEWISE),
                                                     M.MAV_PARAM_TYPE_INT32))[-1:]
    assert decode_param(pv.param_value, True, BYTEWISE) == 2.0


def test_sim_fault_param_takes_effect_at_once(model):
    peer = Peer(model)
    peer.command(2, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    peer.step(10)
    peer.send(2, M.MAVLink_param_set_message(2, 1, b"SIM_FLT_AX", 2.0, M.MAV_PARAM_TYPE_REAL32))
    f = model.faults
    np.testing.assert_allclose(f.amplitude[1], [0.0, 2.0, 0.0])      # north -> ENU y
    assert f.onset[1] == pytest.approx(10 * model.dt)                 # SIM_FLT_START = -1: at once
    peer.send(2, M.MAVLink_param_set_message(2, 1, b"SIM_FLT_START", 5.0, M.MAV_PARAM_TYPE_REAL32))
    assert f.onset[1] == 5.0
    peer.send(2, M.MAVLink_param_set_message(2, 1, b"SIM_DIST_MAX", 0.0, M.MAV_PARAM_TYPE_REAL32))
    assert model.wind.d_bar[1] == 0.0


def test_scheduled_fault_activates_by_flight_time_and_is_reflected(model, scenario):
    peer = Peer(model)
    peer.step(25)                                              # 0.5 s on the rail: flight time does not run
    peer.command(2, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    spec = next(f for f in scenario.faults if f.uav == 1)
    n = int(round(spec.onset_s / model.dt))
    peer.step(n)
    v = model.vehicles[1]
    assert v.params["SIM_FLT_AX"] == 0.0                       # not yet (tau = onset - dt at the last sample)
    tele = peer.step(1)
    assert v.params["SIM_FLT_AX"] == pytest.approx(spec.amplitude_mps2[1])    # north = ENU y
    assert v.params["SIM_FLT_AZ"] == pytest.approx(-spec.amplitude_mps2[2])
    assert v.params["SIM_FLT_START"] == spec.onset_s
    assert any(m.get_type() == "STATUSTEXT" and "fault" in m.text for m in tele)


def test_unsupported_command_and_mission_count(model):
    peer = Peer(model)
    assert peer.command(3, M.MAV_CMD_NAV_TAKEOFF).result == M.MAV_RESULT_UNSUPPORTED
    replies = peer.send(3, M.MAVLink_mission_request_list_message(3, 1, 0))
    assert replies[0].get_type() == "MISSION_COUNT" and replies[0].count == 0
    assert peer.command(3, M.MAV_CMD_DO_SET_MODE, 1, 4, 4).result == M.MAV_RESULT_DENIED   # no mission


def test_hold_flies_straight_and_level(model):
    """sysid 5 has no scheduled fault."""
    peer = Peer(model)
    peer.send(5, M.MAVLink_param_set_message(5, 1, b"SIM_DIST_MAX", 0.0, M.MAV_PARAM_TYPE_REAL32))
    peer.command(5, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    peer.step(1500)
    vel = model.state.velocity[4]
    assert abs(vel[2]) < 0.2                                    # level
    assert np.all(np.isfinite(model.state.position))


def test_loiter_circles(model):
    peer = Peer(model)
    peer.send(5, M.MAVLink_param_set_message(5, 1, b"SIM_DIST_MAX", 0.0, M.MAV_PARAM_TYPE_REAL32))
    peer.command(5, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert peer.command(5, M.MAV_CMD_DO_SET_MODE, 1, 4, 3).result == M.MAV_RESULT_ACCEPTED
    peer.step(1)
    centre = np.array(model.vehicles[4].guidance.loiter_centre)
    radii = []
    for _ in range(40):
        peer.step(25)
        radii.append(np.linalg.norm(model.state.position[4, :2] - centre))
    assert np.all(np.abs(np.array(radii[10:]) - 80.0) < 8.0), radii


def test_bad_bytes_never_raise(model):
    v = model.vehicles[1]
    assert model.receive(1, Link.GCS, b"\xfd\x09garbage") == []
    assert v.bad_packets >= 1


# -- disarm in flight, announcements, hostile command parameters ---------------------------------------

def _texts(out, link=None):
    codec = MavCodec(250, 190)
    return [(o.link, o.addr, m.text) for _, o in out for m in codec.decode(o.data)
            if m.get_type() == "STATUSTEXT" and (link is None or o.link is link)]


def _receive(model, sysid, msg, link=Link.SUPERVISOR, src=(255, 190)):
    codec = MavCodec(*src)
    out = model.receive(sysid - 1, link, codec.encode(msg), ("peer", 1))
    decoded = MavCodec(250, 190)
    return out, [m for _, o in out for m in decoded.decode(o.data)]


def _command(sysid, command, *params):
    p = list(params) + [0.0] * (7 - len(params))
    return M.MAVLink_command_long_message(sysid, 1, command, 0, *p)


def test_disarm_in_flight_needs_the_force_code_and_is_announced_on_both_links(model):
    peer = Peer(model)
    v = model.vehicles[1]
    assert peer.command(2, M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
    peer.step(5)
    assert v.in_flight
    out, msgs = _receive(model, 2, _command(2, M.MAV_CMD_COMPONENT_ARM_DISARM, 0), Link.GCS)
    ack = next(m for m in msgs if m.get_type() == "COMMAND_ACK")
    assert ack.result == M.MAV_RESULT_DENIED and v.autopilot.armed
    assert any("disarm refused" in t and "21196" in t for _, _, t in _texts(out))
    out, msgs = _receive(model, 2, _command(2, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196), Link.GCS)
    assert next(m for m in msgs if m.get_type() == "COMMAND_ACK").result == M.MAV_RESULT_ACCEPTED
    assert not v.autopilot.armed
    texts = _texts(out)
    # announced on both links' configured targets (addr None), naming the sender (sysid/compid 255/190)
    assert {lk for lk, addr, t in texts if "DISARMED (forced)" in t and "by 255/190" in t and addr is None} \
        == {Link.GCS, Link.SUPERVISOR}
    changed = [e for e in v.events if type(e).__name__ == "ModeChanged"]
    assert changed[-1].by == (255, 190) and not changed[-1].armed


def test_disarm_on_the_rail_needs_no_force(model):
    peer = Peer(model)
    v = model.vehicles[2]
    assert peer.command(3, M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
    assert not v.in_flight                                   # armed, not yet released by a physics step
    assert peer.command(3, M.MAV_CMD_COMPONENT_ARM_DISARM, 0).result == M.MAV_RESULT_ACCEPTED
    assert not v.autopilot.armed


def test_mode_change_is_announced_with_who_and_when(model):
    peer = Peer(model)
    peer.step(3)
    out, msgs = _receive(model, 4, _command(4, M.MAV_CMD_DO_SET_MODE, 1, 4, 3), src=(200, 191))
    assert next(m for m in msgs if m.get_type() == "COMMAND_ACK").result == M.MAV_RESULT_ACCEPTED
    texts = [t for lk, addr, t in _texts(out) if addr is None]
    assert len(texts) == 2 and all(t == f"DISARMED LOITER by 200/191 at {model.t_s:.2f} s" for t in texts)
    out, _ = _receive(model, 4, M.MAVLink_set_mode_message(4, 1, CUSTOM_MODE[Mode.POSCTL]), src=(7, 8))
    assert any("POSCTL by 7/8" in t for _, _, t in _texts(out))


NAN, INF = float("nan"), float("inf")


@pytest.mark.parametrize("command, params", [
    (M.MAV_CMD_COMPONENT_ARM_DISARM, (NAN,)), (M.MAV_CMD_COMPONENT_ARM_DISARM, (0.5,)),
    (M.MAV_CMD_COMPONENT_ARM_DISARM, (0, NAN)), (M.MAV_CMD_COMPONENT_ARM_DISARM, (INF,)),
    (M.MAV_CMD_DO_SET_MODE, (NAN, 4, 3)), (M.MAV_CMD_DO_SET_MODE, (1, 1e30, 3)),
    (M.MAV_CMD_DO_SET_MODE, (1, 4, -INF)), (M.MAV_CMD_DO_SET_MODE, (1, 4.5, 3)),
    (M.MAV_CMD_REQUEST_MESSAGE, (NAN,)), (M.MAV_CMD_REQUEST_MESSAGE, (1e30,)),
    (M.MAV_CMD_REQUEST_MESSAGE, (-1,)), (M.MAV_CMD_SET_MESSAGE_INTERVAL, (NAN, 1000)),
    (M.MAV_CMD_SET_MESSAGE_INTERVAL, (32, NAN)), (M.MAV_CMD_SET_MESSAGE_INTERVAL, (32, INF)),
])
def test_nan_or_out_of_range_command_parameters_are_denied(model, command, params):
    peer = Peer(model)
    peer.command(2, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    peer.step(2)
    v = model.vehicles[1]
    before = (v.autopilot.armed, v.mode, {lk: dict((m, s.interval_ms) for m, s in v.streams[lk].items())
                                          for lk in Link})
    for msg in (_command(2, command, *params),
                M.MAVLink_command_int_message(2, 1, 0, command, 0, 0, *(list(params) + [0.0] * 4)[:4], 0, 0, 0.0)):
        _, msgs = _receive(model, 2, msg)
        acks = [m for m in msgs if m.get_type() == "COMMAND_ACK"]
        assert len(acks) == 1 and acks[0].result == M.MAV_RESULT_DENIED and acks[0].command == command
    after = (v.autopilot.armed, v.mode, {lk: dict((m, s.interval_ms) for m, s in v.streams[lk].items())
                                         for lk in Link})
    assert after == before                                   # nothing changed: NaN never disarms
    assert v.counters.commands_bad_params == 2


def test_a_flood_of_bad_requests_gets_one_text_per_kind_per_second(model):
    out_all = []
    for k in range(200):
        out_all += _receive(model, 2, _command(2, M.MAV_CMD_COMPONENT_ARM_DISARM, NAN))[0]
        out_all += _receive(model, 2, M.MAVLink_param_set_message(2, 1, f"NOPE{k}".encode(), 1.0,
                                                                  M.MAV_PARAM_TYPE_REAL32))[0]
        out_all += _receive(model, 2, M.MAVLink_param_set_message(2, 1, b"SIM_FLT_AX", NAN,
                                                                  M.MAV_PARAM_TYPE_REAL32))[0]
        out_all += _receive(model, 2, _command(2, M.MAV_CMD_DO_SET_MODE, 1, 77, 0))[0]
    texts = [t for _, _, t in _texts(out_all)]
    assert len(texts) == 4, texts                            # one per kind: same simulation second
    Peer(model).step(50)                                     # 1 s later: one more each
    out = _receive(model, 2, _command(2, M.MAV_CMD_COMPONENT_ARM_DISARM, NAN))[0]
    assert len(_texts(out)) == 1


def test_an_accepted_parameter_change_is_sent_on_every_link(model):
    out, msgs = _receive(model, 3, M.MAVLink_param_set_message(3, 1, b"SIM_FLT_AX", 1.5, M.MAV_PARAM_TYPE_REAL32),
                         Link.GCS, src=(252, 1))
    pv = [(o.link, o.addr) for _, o in out
          for m in MavCodec(250, 190).decode(o.data) if m.get_type() == "PARAM_VALUE"]
    assert pv == [(Link.GCS, ("peer", 1)), (Link.GCS, None), (Link.SUPERVISOR, None)]
    # refused: answered to the requester only, with the value in force
    out, msgs = _receive(model, 3, M.MAVLink_param_set_message(3, 1, b"SIM_FLT_AX", NAN, M.MAV_PARAM_TYPE_REAL32),
                         Link.GCS)
    pv = [(o.link, o.addr, m.param_value) for _, o in out
          for m in MavCodec(250, 190).decode(o.data) if m.get_type() == "PARAM_VALUE"]
    assert pv == [(Link.GCS, ("peer", 1), 1.5)]


# -- fast paths (byte-identical to pymavlink) ------------------------------------------------------------

def test_streamed_telemetry_bytes_equal_pymavlink_packing(model):
    """Every streamed message packed from its field values equals pymavlink's pack of the same message."""
    from sitl.telemetry import TEMPLATES

    peer = Peer(model)
    peer.command(2, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    raw = M.MAVLink(None)
    raw.robust_parsing = True
    seen = set()
    for _ in range(60):
        for i, o in model.begin_sample():
            for msg in raw.parse_buffer(o.data) or []:
                assert msg.get_type() != "BAD_DATA"
                mid = msg.get_msgId()
                if mid in TEMPLATES:
                    seen.add(mid)
                    ref = M.MAVLink(None, srcSystem=msg.get_srcSystem(), srcComponent=1)
                    ref.seq = msg.get_seq()
                    rebuilt = TEMPLATES[mid].message(TEMPLATES[mid].values_of(msg))
                    assert rebuilt.pack(ref) == bytes(msg.get_msgbuf())
        model.advance()
    assert seen == set(TEMPLATES)
    # a streamed message requested by MAV_CMD_REQUEST_MESSAGE carries the latest sample's values
    v = model.vehicles[1]
    lp = v.stream_message(M.MAVLINK_MSG_ID_LOCAL_POSITION_NED)
    assert lp.time_boot_ms == model.time_boot_ms - 20


def test_setpoint_fast_decode_agrees_with_pymavlink_and_falls_back(model):
    codec = MavCodec(250, 190)
    dec = MavCodec(3, 1)
    good = codec.encode(accel_setpoint(3, 1240, (0.5, -1.25, 2.0)))
    fields = dec.decode_setpoint(good)
    msg = MavCodec(3, 1).decode(good)[0]
    assert fields is not None and dec.received == 1
    for name in ("time_boot_ms", "target_system", "target_component", "coordinate_frame", "type_mask",
                 "afx", "afy", "afz"):
        assert getattr(fields, name) == getattr(msg, name), name
    assert (fields.src_system, fields.src_component) == (250, 190)
    # bad CRC, another message, frame 0 (trailing zero stripped: shorter), truncated: not the fast path
    bad_crc = bytearray(good)
    bad_crc[30] ^= 0x40
    frame0 = accel_setpoint(3, 0, (1.0, 0.0, 0.0))
    frame0.coordinate_frame = 0
    for data in (bytes(bad_crc), codec.encode(frame0), good[:-1], codec.encode(
            M.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))):
        assert dec.decode_setpoint(data) is None
    # through the vehicle: the fast path and the pymavlink path give the same state
    v = model.vehicles[2]
    model.receive(2, Link.SUPERVISOR, good)
    assert v.setpoint_time_boot_ms == 1240 and v.setpoint_ned == (0.5, -1.25, 2.0)
    np.testing.assert_array_equal(v.setpoint_enu, [-1.25, 0.5, -2.0])
    model.receive(2, Link.SUPERVISOR, codec.encode(frame0))        # refused on the slow path
    assert v.counters.refused[RefusalReason.FRAME] == 1 and v.setpoint_time_boot_ms == 1240
    model.receive(2, Link.SUPERVISOR, bytes(bad_crc))
    assert v.bad_packets == 1 and v.setpoint_time_boot_ms == 1240
