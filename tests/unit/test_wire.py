"""mavform.link.wire: every hand-written MAVLink 2 fast path, byte for byte against pymavlink (the reference).

Kept paths: the CRC (:func:`wire.mavlink2_crc`) and framing (:func:`wire.frame_v2`, :class:`wire.PacketTemplate`),
the supervisor's telemetry decode (:func:`wire.split` + :func:`wire.unpack`) and setpoint encode
(:meth:`wire.Framer.setpoint`), the SITL's setpoint decode (:func:`wire.decode_setpoint`). And the dropped GCS
packers: the supervisor's per-tick DEBUG_FLOAT_ARRAY / NAMED_VALUE_FLOAT, now pymavlink's, give the same bytes as
the hand packers they replaced (kept here as the reference).
"""

from __future__ import annotations

import math
import struct
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as M
from pymavlink.generator.mavcrc import x25crc

from mavform.link import wire
from mavform.link.codec import MavCodec, accel_setpoint, parse_accel_setpoint
from mavform.supervisor.publish import CHUNK_FLOATS, FOLLOWERS_PER_CHUNK, STATE_FIELDS, STATE_NAME, Publisher
from sitl.telemetry import TEMPLATES

#: messages the fast paths pack: the SITL's streamed telemetry and the setpoint
PACKED = [t.msg_cls for t in TEMPLATES.values()] + [M.MAVLink_set_position_target_local_ned_message]

f32 = st.floats(width=32, allow_nan=False)
u8 = st.integers(0, 255)
sysid = st.integers(1, 255)


def pym_pack(msg, seq: int, system_id: int, component_id: int, **kw) -> bytes:
    mav = M.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
    mav.seq = seq
    return msg.pack(mav, **kw)


@st.composite
def payloads(draw, msg_cls):
    """A payload of ``msg_cls`` from random bytes, often with a zero tail (MAVLink 2 truncates it)."""
    size = msg_cls.unpacker.size
    raw = bytearray(draw(st.binary(min_size=size, max_size=size)))
    zeros = draw(st.integers(0, size))
    raw[size - zeros:] = bytes(zeros)
    return bytes(raw)


# ----------------------------------------------------------------------------------------------------------
# CRC and framing

@given(body=st.binary(max_size=280), msg_cls=st.sampled_from(list(M.mavlink_map.values())))
def test_crc_equals_pymavlink_x25_with_crc_extra(body, msg_cls):
    ref = x25crc(body)
    ref.accumulate(bytes((msg_cls.crc_extra,)))
    assert wire.mavlink2_crc(body, msg_cls.id) == ref.crc


def test_crc_of_an_unknown_msgid_is_none():
    unknown = next(i for i in range(1 << 24) if i not in M.mavlink_map)
    assert wire.mavlink2_crc(b"\x01\x02", unknown) is None


@settings(max_examples=300)
@given(data=st.data(), msg_cls=st.sampled_from(PACKED), seq=u8, system_id=sysid, component_id=u8)
def test_template_and_frame_v2_equal_pymavlink_pack(data, msg_cls, seq, system_id, component_id):
    tpl = wire.PacketTemplate(msg_cls)
    values = msg_cls.unpacker.unpack(data.draw(payloads(msg_cls)))
    expected = pym_pack(tpl.message(values), seq, system_id, component_id)
    assert tpl.pack(seq, system_id, component_id, values) == expected
    payload = msg_cls.unpacker.pack(*values)
    assert wire.frame_v2(seq, system_id, component_id, msg_cls.id, payload) == expected
    assert wire.mavlink2_crc(expected[1:-2], msg_cls.id) == expected[-2] | expected[-1] << 8


def test_an_all_zero_payload_keeps_one_byte():
    tpl = wire.PacketTemplate(M.MAVLink_attitude_message)
    values = (0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    data = tpl.pack(0, 1, 1, values)
    assert data[1] == 1 and data == pym_pack(tpl.message(values), 0, 1, 1)


def test_template_refuses_array_messages():
    with pytest.raises(ValueError, match="array"):
        wire.PacketTemplate(M.MAVLink_debug_float_array_message)


# ----------------------------------------------------------------------------------------------------------
# the supervisor's setpoint encode

@given(target=sysid, t_ms=st.integers(0, 0xFFFFFFFF), afx=f32, afy=f32, afz=f32, seq=u8)
def test_framer_setpoint_equals_pymavlink(target, t_ms, afx, afy, afz, seq):
    framer = wire.Framer(245, 191)
    framer.seq = seq
    ref = pym_pack(accel_setpoint(target, t_ms, (afx, afy, afz)), seq, 245, 191)
    assert framer.setpoint(target, t_ms, afx, afy, afz) == ref
    assert framer.seq == (seq + 1) & 0xFF and framer.sent == 1


def test_framer_setpoint_non_finite_and_wrapping_time_equal_pymavlink():
    framer = wire.Framer(255, 190)
    for accel in ((math.nan, 0.0, 0.0), (math.inf, -math.inf, 0.0), (0.0, 0.0, 0.0)):
        seq = framer.seq
        assert framer.setpoint(3, 2**32 + 5, *accel) == pym_pack(accel_setpoint(3, 5, accel), seq, 255, 190)


def test_pymavlink_messages_share_the_sequence_counter():
    framer = wire.Framer(245, 191)
    framer.setpoint(3, 0, 0.0, 0.0, 0.0)
    hb = M.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3)
    assert framer.pack_msg(hb) == pym_pack(hb, 1, 245, 191)
    assert framer.setpoint(3, 0, 0.0, 0.0, 0.0)[4] == 2 and framer.sent == 3


# ----------------------------------------------------------------------------------------------------------
# the supervisor's telemetry decode

telemetry_msgs = st.one_of(
    st.builds(M.MAVLink_local_position_ned_message, st.integers(0, 0xFFFFFFFF), f32, f32, f32, f32, f32, f32),
    st.builds(lambda t, a, b, c: M.MAVLink_position_target_local_ned_message(
        t, 1, 3135, 0, 0, 0, 0, 0, 0, a, b, c, 0, 0), st.integers(0, 0xFFFFFFFF), f32, f32, f32),
    st.builds(M.MAVLink_heartbeat_message, u8, u8, u8, st.integers(0, 0xFFFFFFFF), u8, u8),
)


@given(msgs=st.lists(st.tuples(telemetry_msgs, sysid), min_size=1, max_size=5))
def test_split_and_unpack_equal_pymavlink_parse(msgs):
    data = b"".join(pym_pack(m, k, src, 1) for k, (m, src) in enumerate(msgs))
    packets, bad = wire.split(data)
    parsed = M.MAVLink(None).parse_buffer(data)
    assert bad == 0 and len(packets) == len(parsed) == len(msgs)
    assert b"".join(p[3] for p in packets) == data
    for (msgid, src, payload, raw), ref in zip(packets, parsed):
        assert (msgid, src, raw) == (ref.get_msgId(), ref.get_srcSystem(), bytes(ref.get_msgbuf()))
        unpacker = {wire.ID_LOCAL_POSITION_NED: wire.LOCAL_POSITION,
                    wire.ID_POSITION_TARGET_LOCAL_NED: wire.POSITION_TARGET}.get(msgid, ref.unpacker)
        fields = wire.unpack(unpacker, payload)
        assert fields == tuple(getattr(ref, n) for n in ref.ordered_fieldnames)


def test_split_counts_a_bad_crc_and_an_unknown_msgid_and_skips_them():
    vm = M.MAVLink(None, srcSystem=7, srcComponent=1)
    lp = M.MAVLink_local_position_ned_message(20, 1.0, 2.0, 3.0, 4.0, 5.0, 0.0).pack(vm)
    pt = M.MAVLink_position_target_local_ned_message(20, 1, 3135, 0, 0, 0, 0, 0, 0, 1.0, 2.0, 3.0, 0, 0).pack(vm)
    broken = bytearray(lp)
    broken[15] ^= 0x01                       # inside the payload
    unknown = bytearray(pt)
    unknown[7:10] = (0xFFFFFF).to_bytes(3, "little")
    packets, bad = wire.split(bytes(broken) + bytes(unknown) + pt)
    assert bad == 2 and [(p[0], p[3]) for p in packets] == [(85, pt)]


def test_split_returns_a_signed_packet_whole():
    signer = M.MAVLink(None, srcSystem=9, srcComponent=1)
    signer.signing.secret_key = bytes(range(32))
    signer.signing.link_id = 1
    signer.signing.timestamp = 1
    signer.signing.sign_outgoing = True
    signed = M.MAVLink_local_position_ned_message(40, 1.0, 0.0, 0.0, 0.0, 0.0, 2.0).pack(signer)
    plain = pym_pack(M.MAVLink_heartbeat_message(1, 0, 0, 0, 4, 3), 0, 9, 1)
    assert signed[2] & wire.IFLAG_SIGNED and len(signed) == wire.HEADER_V2 + signed[1] + 2 + wire.SIGNATURE_LEN
    packets, bad = wire.split(signed + plain)
    assert bad == 0 and [(p[0], p[1], p[3]) for p in packets] == [(32, 9, signed), (0, 9, plain)]
    assert wire.unpack(wire.LOCAL_POSITION, packets[0][2]) == (40, 1.0, 0.0, 0.0, 0.0, 0.0, 2.0)


def test_split_hands_mavlink1_garbage_and_truncation_to_pymavlink():
    good = pym_pack(M.MAVLink_heartbeat_message(1, 0, 0, 0, 4, 3), 0, 7, 1)
    v1 = M.MAVLink_heartbeat_message(1, 0, 0, 0, 4, 3).pack(M.MAVLink(None, 7, 1), force_mavlink1=True)
    assert v1[0] == 0xFE
    for rest in (v1, b"\x00garbage", good[:-1], good[:5]):
        packets, bad = wire.split(good + rest)
        assert bad == 0 and packets[0][3] == good
        assert packets[1:] == [(-1, 0, b"", rest)]          # the rest whole, for pymavlink to sort out
    assert wire.split(b"") == ([], 0)


@given(data=st.binary(max_size=200))
def test_split_never_raises_and_accounts_for_every_byte(data):
    packets, bad = wire.split(data)
    assert bad >= 0 and all(p[0] == -1 or p[3][0] == wire.MAGIC_V2 for p in packets)
    assert sum(len(p[3]) for p in packets) <= len(data)
    assert all(p[0] != -1 for p in packets[:-1])                # a pseudo-packet can only be the last


# ----------------------------------------------------------------------------------------------------------
# the SITL's setpoint decode

@given(src=sysid, comp=u8, target=sysid, t_ms=st.integers(0, 0xFFFFFFFF), afx=f32, afy=f32, afz=f32, seq=u8)
def test_decode_setpoint_equals_pymavlink_decode(src, comp, target, t_ms, afx, afy, afz, seq):
    data = pym_pack(accel_setpoint(target, t_ms, (afx, afy, afz)), seq, src, comp)
    assert len(data) == wire.SETPOINT_PACKET_LEN
    fields = wire.decode_setpoint(data)
    (msg,) = MavCodec(target).decode(data)
    assert fields is not None and (fields.src_system, fields.src_component) == (src, comp)
    for name in ("time_boot_ms", "target_system", "target_component", "coordinate_frame", "type_mask",
                 "afx", "afy", "afz"):
        assert getattr(fields, name) == getattr(msg, name), name
    assert parse_accel_setpoint(fields) == parse_accel_setpoint(msg)


def test_decode_setpoint_declines_what_is_not_one_plain_full_setpoint():
    good = pym_pack(accel_setpoint(3, 1240, (0.5, -1.25, 2.0)), 0, 250, 190)
    bad_crc = bytearray(good)
    bad_crc[30] ^= 0x40
    frame0 = accel_setpoint(3, 0, (1.0, 0.0, 0.0))
    frame0.coordinate_frame = 0                             # trailing zero stripped: shorter
    signer = M.MAVLink(None, srcSystem=250, srcComponent=190)
    signer.signing.secret_key, signer.signing.sign_outgoing = bytes(32), True
    flagged = bytearray(good)
    flagged[2] = wire.IFLAG_SIGNED
    other = pym_pack(M.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3), 0, 250, 190)
    for data in (bytes(bad_crc), pym_pack(frame0, 0, 250, 190), good[:-1], good + other,
                 accel_setpoint(3, 0, (1.0, 0.0, 0.0)).pack(signer), bytes(flagged),
                 other + bytes(wire.SETPOINT_PACKET_LEN - len(other))):
        assert wire.decode_setpoint(data) is None


# ----------------------------------------------------------------------------------------------------------
# the dropped GCS packers: pymavlink (publish.py) gives the bytes the hand packers gave

class HandGcsFramer(wire.Framer):
    """The supervisor's hand packers of DEBUG_FLOAT_ARRAY / NAMED_VALUE_FLOAT as they were, the reference."""

    DEBUG_FLOAT_ARRAY = struct.Struct("<QH10s58f")                 # time_usec, array_id, name, data[58]
    NAMED_VALUE_FLOAT = struct.Struct("<If10s")                    # time_boot_ms, value, name

    def _frame(self, msgid, payload):
        data = wire.frame_v2(self.seq, self.system_id, self.component_id, msgid, payload)
        self.seq = (self.seq + 1) & 0xFF
        self.sent += 1
        return data

    def debug_float_array(self, time_usec, array_id, name, data58):
        return self._frame(M.MAVLINK_MSG_ID_DEBUG_FLOAT_ARRAY,
                           self.DEBUG_FLOAT_ARRAY.pack(time_usec, array_id, name, *data58))

    def named_value_float(self, time_boot_ms, name, value):
        return self._frame(M.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT,
                           self.NAMED_VALUE_FLOAT.pack(time_boot_ms & 0xFFFFFFFF, value, name))


def hand_state(pub: Publisher, framer: HandGcsFramer, t_s, res, detected, in_funnel) -> list[bytes]:
    """``Publisher.state`` as it was (the hand packer)."""
    trig = np.zeros(pub.n)
    for ev in res.triggers:
        trig[ev.uav - 1] = 1.0
    block = np.column_stack([res.f_hat, res.residual, trig, detected.astype(float), in_funnel.astype(float)])
    per = FOLLOWERS_PER_CHUNK * STATE_FIELDS
    flat = np.zeros(pub.chunks * per)
    flat[:block.size] = block.ravel()
    data = np.zeros((pub.chunks, CHUNK_FLOATS))
    data[:, :per] = flat.reshape(pub.chunks, per)
    t_us = int(round(t_s * 1e6))
    return [framer.debug_float_array(t_us, c, STATE_NAME.encode(), row) for c, row in enumerate(data.tolist())]


def hand_values(pub: Publisher, framer: HandGcsFramer, T, tick) -> list[bytes]:
    """``Publisher.values`` as it was, given the publisher's state before the call."""
    every = pub.every
    phase = tick % every
    trig_rate = pub._trig_window / every if phase == 0 else pub.trig_rate
    out = []
    for i in range(phase, pub.n, every):
        for key, value in (("err", pub.err[i]), ("fhat", pub.fhat_norm[i]), ("trig", trig_rate[i])):
            out.append(framer.named_value_float(T & 0xFFFFFFFF, f"{key}{i + 1}".encode(), float(value)))
    return out


def test_publisher_packets_equal_the_hand_packers():
    n, rng = 20, np.random.default_rng(5)
    pub = Publisher(n, dt_s=0.02, gcs_rate_hz=16.7)               # every 3 ticks: each phase visited
    assert pub.every == 3 and pub.chunks == 3
    hand = HandGcsFramer(255, 190)
    outbox = SimpleNamespace(framer=wire.Framer(255, 190), sent=[])
    outbox.queue_gcs = outbox.sent.append
    for tick in range(7):
        f_hat = rng.normal(size=(n, 3))
        f_hat[rng.random(n) < 0.3] = 0.0                             # zero runs, and a zero tail to truncate
        res = SimpleNamespace(f_hat=f_hat, residual=np.abs(rng.normal(size=n)), h=rng.normal(size=(n, 6)),
                              triggers=[SimpleNamespace(uav=int(u)) for u in rng.choice(n, 4, replace=False) + 1])
        detected = rng.random(n) < 0.1
        in_funnel = rng.random(n) < 0.8
        T, t_s = 1000 + 20 * tick, 0.02 * tick + 1e-7
        expected = hand_state(pub, hand, t_s, res, detected, in_funnel)
        pub.state(outbox, t_s, res, detected, in_funnel)
        pub.summarise(res)
        expected += hand_values(pub, hand, 2**32 + T, tick)
        pub.values(outbox, 2**32 + T, tick)
        assert outbox.sent == expected, tick
        outbox.sent.clear()
    assert outbox.framer.seq == hand.seq
