"""MAVLink 2 signing (mavform/link/signing.py and the signed fast paths of wire.py): byte for byte against
pymavlink's implementation; the refusals (unsigned, bad signature, replay, stale) with plain numbers for time."""

import os

import pytest
from pymavlink.dialects.v20 import common as mavlink

from mavform.link import signing, wire
from mavform.link.codec import MavCodec, accel_setpoint
from mavform.link.signing import (
    STALE_AFTER, GcsPolicy, Reason, SigningError, SigningState, Verifier, exempt_msgids, resign, verify,
)

KEY = bytes(range(32))
T0 = signing.timestamp_of_unix_s(1.7e9)


def pymav_signer(sysid=200, compid=191, ts=T0, link_id=0):
    mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    mav.signing.secret_key, mav.signing.link_id, mav.signing.sign_outgoing = KEY, link_id, True
    mav.signing.timestamp = ts
    return mav


def pymav_receiver(ts=T0):
    mav = mavlink.MAVLink(None)
    mav.signing.secret_key = KEY
    mav.signing.timestamp = ts
    return mav


def test_epoch_and_units():
    assert signing.timestamp_of_unix_s(signing.EPOCH_UNIX_S) == 0
    assert signing.timestamp_of_unix_s(signing.EPOCH_UNIX_S + 1.0) == 100_000      # 10 µs units
    assert STALE_AFTER == 6_000_000                                                  # one minute


def test_key_length_checked():
    with pytest.raises(SigningError, match="expected 32 bytes, got 31"):
        SigningState(bytes(31))
    with pytest.raises(ValueError):
        SigningState(KEY, link_id=256)


def test_framer_setpoint_and_pack_msg_byte_for_byte_with_pymavlink():
    state = SigningState(KEY, timestamp=T0 - 1)
    framer = wire.Framer(200, 191, signer=state)
    mav = pymav_signer(ts=T0)
    ours = framer.setpoint(3, 1234, 0.5, -1.0, 2.0)
    theirs = accel_setpoint(3, 1234, (0.5, -1.0, 2.0)).pack(mav)
    assert ours == theirs and len(ours) == wire.SIGNED_SETPOINT_PACKET_LEN
    assert state.timestamp == T0
    mav.seq = 1
    msg = mavlink.MAVLink_command_long_message(3, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
    assert framer.pack_msg(msg) == msg.pack(mav)          # the timestamp T0 + 1 for both
    assert state.timestamp == T0 + 1


def test_template_and_codec_sign_like_pymavlink():
    state = SigningState(KEY, link_id=7, timestamp=T0 - 1)
    codec = MavCodec(2, 1, signer=state)
    tmpl = wire.PacketTemplate(mavlink.MAVLink_local_position_ned_message)
    values = (1000, 1.0, 2.0, -3.0, 0.0, 0.0, 0.0)        # trailing zeros stripped before signing
    mav = pymav_signer(2, 1, T0, link_id=7)
    assert codec.encode_values(tmpl, values) == tmpl.message(values).pack(mav)
    mav.seq = 1
    text = mavlink.MAVLink_statustext_message(4, b"hello")
    assert codec.encode(text) == text.pack(mav)


def test_pymavlink_accepts_ours_and_we_accept_pymavlinks():
    state = SigningState(KEY, timestamp=T0)
    data = wire.Framer(200, 191, signer=state).setpoint(2, 20, 0.0, 0.0, 1.0)
    rx = pymav_receiver()
    (msg,) = rx.parse_buffer(data)
    assert msg.get_type() == "SET_POSITION_TARGET_LOCAL_NED" and rx.signing.goodsig_count == 1
    theirs = mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(pymav_signer(255, 190))
    assert verify(theirs, KEY, {}, T0) is None


def test_pymavlink_without_a_key_parses_signed_packets():
    data = wire.Framer(200, 191, signer=SigningState(KEY, timestamp=T0)).setpoint(2, 20, 0.0, 0.0, 1.0)
    (msg,) = mavlink.MAVLink(None).parse_buffer(data)
    assert msg.get_type() == "SET_POSITION_TARGET_LOCAL_NED" and msg.afz == 1.0
    assert wire.decode_setpoint(data, signed=True).afz == 1.0    # the fast path too (signature not its job)
    assert wire.decode_setpoint(data) is None


def test_resign_equals_signed_framing():
    msg = mavlink.MAVLink_param_set_message(2, 1, b"SIM_FLT_AX", 2.0, 9)
    unsigned = msg.pack(mavlink.MAVLink(None, srcSystem=255, srcComponent=190))
    ours = resign(unsigned, msg.crc_extra, SigningState(KEY, timestamp=T0 - 1))
    assert ours == msg.pack(pymav_signer(255, 190, T0))


def test_refusals():
    state = SigningState(KEY, timestamp=T0)
    framer = wire.Framer(200, 191, signer=state)
    a, b = framer.setpoint(2, 20, 0, 0, 1), framer.setpoint(2, 40, 0, 0, 1)
    streams: dict = {}
    assert verify(a, KEY, streams, T0) is None and verify(b, KEY, streams, T0) is None
    assert verify(a, KEY, streams, T0) is Reason.REPLAY                 # older than the last seen
    assert verify(b, KEY, streams, T0) is Reason.REPLAY                 # equal
    unsigned = wire.Framer(200, 191).setpoint(2, 60, 0, 0, 1)
    assert verify(unsigned, KEY, streams, T0) is Reason.UNSIGNED
    forged = b[:-6] + os.urandom(6)
    assert verify(forged, KEY, {}, T0) is Reason.BAD_SIGNATURE
    other_key = wire.Framer(200, 191, signer=SigningState(bytes(32), timestamp=T0)).setpoint(2, 20, 0, 0, 1)
    assert verify(other_key, KEY, {}, T0) is Reason.BAD_SIGNATURE
    tampered = bytearray(b)
    tampered[-8] ^= 1                                                     # the timestamp is signed
    assert verify(bytes(tampered), KEY, {}, T0) is Reason.BAD_SIGNATURE
    # a new stream may lag our clock by one minute, not more
    assert verify(a, KEY, {}, T0 + STALE_AFTER) is None
    assert verify(a, KEY, {}, T0 + STALE_AFTER + 2) is Reason.STALE


def test_a_forged_future_timestamp_does_not_poison_the_stream():
    """pymavlink stores a stream's timestamp before checking the hash; we only on a good signature."""
    state = SigningState(KEY, timestamp=T0)
    framer = wire.Framer(200, 191, signer=state)
    a = framer.setpoint(2, 20, 0, 0, 1)
    forged = bytearray(framer.setpoint(2, 40, 0, 0, 1))
    forged[-12:-6] = (T0 + 10**9).to_bytes(6, "little")
    streams: dict = {}
    assert verify(bytes(forged), KEY, streams, T0) is Reason.BAD_SIGNATURE and not streams
    assert verify(a, KEY, streams, T0) is None


def test_sender_timestamp_is_monotonic_and_follows_the_clock():
    state = SigningState(KEY, timestamp=100)
    assert state.next_timestamp(50) == 101 and state.next_timestamp() == 102
    assert state.next_timestamp(500) == 500
    state.advance(400)
    assert state.next_timestamp() == 501


def test_verifier_counts_and_applies_the_policy():
    v = Verifier(SigningState(KEY, timestamp=T0))
    hb = mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(mavlink.MAVLink(None, 255, 190))
    cmd_msg = mavlink.MAVLink_command_long_message(2, 1, 400, 0, 0, 0, 0, 0, 0, 0, 0)
    cmd = cmd_msg.pack(mavlink.MAVLink(None, 255, 190))
    watch, strict = exempt_msgids(GcsPolicy.WATCH, True), exempt_msgids(GcsPolicy.WATCH, False)
    assert v.check(hb, mavlink.MAVLINK_MSG_ID_HEARTBEAT, watch) is None                # a GCS may watch
    assert v.check(hb, mavlink.MAVLINK_MSG_ID_HEARTBEAT, strict) is Reason.UNSIGNED
    assert v.check(cmd, mavlink.MAVLINK_MSG_ID_COMMAND_LONG, watch) is Reason.UNSIGNED  # commands never
    assert exempt_msgids(GcsPolicy.OPEN, True) is None
    assert v.check(cmd, mavlink.MAVLINK_MSG_ID_COMMAND_LONG, None) is None
    assert mavlink.MAVLINK_MSG_ID_RADIO_STATUS in strict
    for name in ("COMMAND_LONG", "COMMAND_INT", "SET_MODE", "PARAM_SET", "SET_POSITION_TARGET_LOCAL_NED",
                 "SETUP_SIGNING"):
        assert getattr(mavlink, f"MAVLINK_MSG_ID_{name}") not in watch
    signed = resign(cmd, cmd_msg.crc_extra, SigningState(KEY, timestamp=T0 + 5))
    assert v.check(signed, mavlink.MAVLINK_MSG_ID_COMMAND_LONG, watch) is None
    assert v.check(signed, mavlink.MAVLINK_MSG_ID_COMMAND_LONG, watch) is Reason.REPLAY
    assert v.refused == {Reason.UNSIGNED: 2, Reason.BAD_SIGNATURE: 0, Reason.REPLAY: 1, Reason.STALE: 0}
    assert v.state.timestamp == T0 + 6           # the receiver's clock follows what it accepted (as pymavlink)


def test_vehicle_refuses_unsigned_and_reports_at_a_bounded_rate():
    from mavform.scenario import load_scenario
    from sitl.fleet_model import FleetConfig, FleetModel
    from sitl.telemetry import Link

    model = FleetModel(load_scenario(), FleetConfig(signing_key=KEY, signing_timestamp=T0))
    v = model.vehicles[1]
    disarm = mavlink.MAVLink_command_long_message(2, 1, 400, 0, 0, 21196, 0, 0, 0, 0, 0)
    texts = 0
    for step in range(150):                                   # 3 s of samples, 4 forged commands each
        for _ in range(4):
            assert model.receive(1, Link.SUPERVISOR, disarm.pack(mavlink.MAVLink(None, 200, 191)),
                                 now_ts=T0 + step) == []        # never answered
        out = model.begin_sample(now_ts=T0 + step)
        texts += sum(1 for i, o in out if i == 1 and o.data[7] == mavlink.MAVLINK_MSG_ID_STATUSTEXT)
        model.advance()
    assert v.counters.signing_refused[Reason.UNSIGNED] == 600
    assert 2 * 2 <= texts <= 2 * 4                            # about once a second, on both links
    # a signed disarm from the key holder is obeyed (the vehicle is not armed: acknowledged)
    signed = resign(disarm.pack(mavlink.MAVLink(None, 200, 191)), disarm.crc_extra, SigningState(KEY, 0, T0))
    (reply,) = model.receive(1, Link.SUPERVISOR, signed)
    (ack,) = mavlink.MAVLink(None).parse_buffer(reply[1].data)
    assert ack.get_type() == "COMMAND_ACK" and reply[1].data[2] & signing.IFLAG_SIGNED
