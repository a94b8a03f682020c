"""The supervisor's hot-path framing (mavform.link.wire) against pymavlink, the reference."""

from __future__ import annotations

import random

import pytest
from pymavlink.dialects.v20 import common as M
from pymavlink.generator import mavcrc

from mavform.link import wire


def test_x25_matches_pymavlink():
    rng = random.Random(3)
    for n in (0, 1, 7, 50, 280):
        data = bytes(rng.randrange(256) for _ in range(n))
        assert wire.x25(data) == mavcrc.x25crc(data).crc


@pytest.mark.parametrize("accel", [(1.5, -2.25, 0.1), (0.0, 0.0, 0.0), (-29.9, 3e-7, 12.0)])
def test_framed_packets_equal_pymavlink_packs(accel):
    mav = M.MAVLink(None, srcSystem=245, srcComponent=191)
    framer = wire.Framer(245, 191)
    for seq in (0, 1, 255):
        mav.seq = framer.seq = seq
        ref = M.MAVLink_set_position_target_local_ned_message(
            1234, 3, 1, 1, 3135, 0, 0, 0, 0, 0, 0, *accel, 0, 0).pack(mav)
        assert framer.setpoint(3, 1234, *accel) == ref
    mav.seq = framer.seq
    assert framer.named_value_float(77, b"err1", 0.0) == M.MAVLink_named_value_float_message(
        77, b"err1", 0.0).pack(mav)                                       # payload truncated to its last non-zero
    mav.seq = framer.seq
    data = [0.5] * 10 + [0.0] * 48
    assert framer.debug_float_array(10**6, 2, b"mf_state", data) == M.MAVLink_debug_float_array_message(
        10**6, b"mf_state", 2, data).pack(mav)
    # pymavlink messages share the sequence counter
    before = framer.seq
    framer.pack_msg(M.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3))
    assert framer.seq == (before + 1) & 0xFF


def test_split_unpacks_telemetry_and_rejects_bad_crc():
    vm = M.MAVLink(None, srcSystem=7, srcComponent=1)
    lp = M.MAVLink_local_position_ned_message(20, 1.0, 2.0, 3.0, 4.0, 5.0, 0.0)        # vz = 0: truncated
    pt = M.MAVLink_position_target_local_ned_message(20, 1, 3135, 0, 0, 0, 0, 0, 0, 1.0, 2.0, 3.0, 0, 0)
    hb = M.MAVLink_heartbeat_message(1, 0, 0, 0, 4, 3)
    data = lp.pack(vm) + pt.pack(vm) + hb.pack(vm)
    packets, bad = wire.split(data)
    assert bad == 0 and [(p[0], p[1]) for p in packets] == [(32, 7), (85, 7), (0, 7)]
    assert wire.unpack(wire.LOCAL_POSITION, packets[0][2]) == (20, 1.0, 2.0, 3.0, 4.0, 5.0, 0.0)
    target = wire.unpack(wire.POSITION_TARGET, packets[1][2])
    assert target[0] == 20 and target[7:10] == (1.0, 2.0, 3.0) and target[12] == 3135
    assert b"".join(p[3] for p in packets) == data
    broken = bytearray(data)
    broken[15] ^= 0x01                       # inside the first payload
    packets, bad = wire.split(bytes(broken))
    assert bad == 1 and [p[0] for p in packets] == [85, 0]
    # not MAVLink 2 from some point: the rest is handed over whole (msgid -1) for pymavlink
    packets, bad = wire.split(data[:30] + b"\x00garbage")
    assert packets[-1][0] == -1
