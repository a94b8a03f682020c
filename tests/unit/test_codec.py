"""mavform.link.codec: the pure MAVLink codec wrapper (its fast paths are checked in test_wire.py)."""

from __future__ import annotations

import math

import pytest

from mavform.link.codec import (
    ACCEL_ONLY_TYPE_MASK, AccelSetpoint, MavCodec, RefusalReason, SetpointRefused, accel_setpoint, mavlink,
    parse_accel_setpoint, position_target, statustext,
)
from mavform.link.modes import Px4AutoSubMode, Px4MainMode, px4_custom_mode, px4_split_custom_mode


def test_round_trip_and_sequence():
    a, b = MavCodec(7, 1), MavCodec(255, 190)
    data = a.encode(accel_setpoint(3, 1234, (1.0, -2.0, 0.5))) + a.encode(statustext(6, "hello"))
    msgs = b.decode(data)
    assert [m.get_type() for m in msgs] == ["SET_POSITION_TARGET_LOCAL_NED", "STATUSTEXT"]
    assert msgs[0].get_srcSystem() == 7 and msgs[0].get_srcComponent() == 1
    assert [m.get_seq() for m in msgs] == [0, 1]
    assert msgs[0].time_boot_ms == 1234 and (msgs[0].afx, msgs[0].afy, msgs[0].afz) == (1.0, -2.0, 0.5)
    assert b.received == 2 and b.bad_packets == 0 and a.sent == 2


@pytest.mark.parametrize("mangle", [
    lambda d: d[:-3],                                   # truncated
    lambda d: d[:-1] + bytes([d[-1] ^ 0xFF]),          # bad CRC
    lambda d: b"\x00\x01garbage",                       # garbage
    lambda d: b"",                                      # empty
])
def test_bad_packets_never_raise_and_are_counted(mangle):
    a, b = MavCodec(1), MavCodec(2)
    good = a.encode(position_target(10, (0.0, 0.0, 0.0)))
    before = b.bad_packets
    assert b.decode(mangle(good)) == []
    assert b.bad_packets >= before + (0 if mangle(good) == b"" else 1)
    assert [m.get_type() for m in b.decode(good)] == ["POSITION_TARGET_LOCAL_NED"]   # parser recovered


def test_identity_checked():
    with pytest.raises(ValueError, match="system_id"):
        MavCodec(0)


def test_px4_custom_mode_encoding():
    assert px4_custom_mode(Px4MainMode.OFFBOARD) == 6 << 16 == 393216
    assert px4_custom_mode(Px4MainMode.AUTO, Px4AutoSubMode.MISSION) == (4 << 16) | (4 << 24)
    assert px4_split_custom_mode(px4_custom_mode(4, 3)) == (4, 3)


def test_accel_setpoint_encoding_and_validation():
    msg = accel_setpoint(2, 40, (1.0, 2.0, 3.0))
    assert msg.coordinate_frame == 1 and msg.type_mask == ACCEL_ONLY_TYPE_MASK == 3135
    sp = parse_accel_setpoint(msg)
    assert sp == AccelSetpoint(2, 40, (1.0, 2.0, 3.0))
    wrong_mask = accel_setpoint(2, 40, (1.0, 2.0, 3.0)); wrong_mask.type_mask = 0
    wrong_frame = accel_setpoint(2, 40, (1.0, 2.0, 3.0)); wrong_frame.coordinate_frame = mavlink.MAV_FRAME_BODY_NED
    nan = accel_setpoint(2, 40, (math.nan, 0.0, 0.0))
    inf = accel_setpoint(2, 40, (0.0, math.inf, 0.0))
    for m, reason in ((wrong_mask, RefusalReason.TYPE_MASK), (wrong_frame, RefusalReason.FRAME),
                      (nan, RefusalReason.NON_FINITE), (inf, RefusalReason.NON_FINITE)):
        res = parse_accel_setpoint(m)
        assert isinstance(res, SetpointRefused) and res.reason is reason


def test_nan_survives_the_wire_and_is_refused():
    a, b = MavCodec(250), MavCodec(2)
    (msg,) = b.decode(a.encode(accel_setpoint(2, 0, (math.nan, 0.0, 0.0))))
    assert parse_accel_setpoint(msg).reason is RefusalReason.NON_FINITE


def test_statustext_is_cut_to_the_field():
    (msg,) = MavCodec(2).decode(MavCodec(1).encode(statustext(4, "x" * 80)))
    assert msg.text == "x" * 50

