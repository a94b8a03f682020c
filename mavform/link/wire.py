"""The supervisor's hot-path MAVLink 2 framing: split a datagram into checked packets, unpack the two telemetry
messages that arrive 50 times a second per vehicle with ``struct``, and frame outgoing payloads (setpoints,
DEBUG_FLOAT_ARRAY, NAMED_VALUE_FLOAT) without building pymavlink objects. Pure: no sockets, no clock.

Why: at 100 followers and 50 Hz the supervisor handles ~5000 telemetry packets and ~5000 setpoints a second in
one Python thread. pymavlink's ``parse_buffer`` / ``pack`` cost 10-30 µs a message (its X.25 CRC is a Python loop);
here a packet costs ~2 µs. The CRC and the framing are the codec's (:func:`mavform.link.codec.mavlink2_crc`,
:func:`~mavform.link.codec.frame_v2`), shared with the fleet. A check against pymavlink is in
``tests/integration/test_supervisor_wire.py``.

Everything else (HEARTBEAT, COMMAND_ACK, STATUSTEXT, MAVLink 1 ...) is handed back as raw packets for pymavlink
to decode; pymavlink is also the reference the fast paths are tested against.
"""

from __future__ import annotations

import struct

from mavform.link.codec import ACCEL_ONLY_TYPE_MASK, FRAME_LOCAL_NED, crc16_mcrf4xx, frame_v2, mavlink, mavlink2_crc

MAGIC_V2 = 0xFD
HEADER_V2 = 10                      # magic, len, incompat, compat, seq, sysid, compid, msgid (3)
IFLAG_SIGNED = 0x01
SIGNATURE_LEN = 13

ID_LOCAL_POSITION_NED = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED                    # 32
ID_POSITION_TARGET_LOCAL_NED = mavlink.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED      # 85
ID_SET_POSITION_TARGET_LOCAL_NED = mavlink.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED
ID_DEBUG_FLOAT_ARRAY = mavlink.MAVLINK_MSG_ID_DEBUG_FLOAT_ARRAY
ID_NAMED_VALUE_FLOAT = mavlink.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT

# payload layouts (wire order, as pymavlink's unpackers)
LOCAL_POSITION = struct.Struct("<I6f")                         # time_boot_ms, x, y, z, vx, vy, vz
POSITION_TARGET = struct.Struct("<I11fHB")                     # ..., afx, afy, afz, yaw, yaw_rate, type_mask, frame
SETPOINT = struct.Struct("<I11fHBBB")                          # ..., type_mask, target_sys, target_comp, frame
DEBUG_FLOAT_ARRAY = struct.Struct("<QH10s58f")                 # time_usec, array_id, name, data[58]
NAMED_VALUE_FLOAT = struct.Struct("<If10s")                    # time_boot_ms, value, name
assert mavlink.MAVLink_local_position_ned_message.unpacker.format.lstrip("<") == "Iffffff"
assert mavlink.MAVLink_position_target_local_ned_message.unpacker.format.lstrip("<") == "IfffffffffffHB"
assert mavlink.MAVLink_set_position_target_local_ned_message.unpacker.format.lstrip("<") == "IfffffffffffHBBB"
assert mavlink.MAVLink_debug_float_array_message.unpacker.format.lstrip("<") == "QH10s58f"
assert mavlink.MAVLink_named_value_float_message.unpacker.format.lstrip("<") == "If10s"

#: POSITION_TARGET_LOCAL_NED type_mask bits that say the acceleration is ignored (then there is no echo)
ACCEL_IGNORED = (mavlink.POSITION_TARGET_TYPEMASK_AX_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_AY_IGNORE
                 | mavlink.POSITION_TARGET_TYPEMASK_AZ_IGNORE)


x25 = crc16_mcrf4xx        # MAVLink's X.25 CRC (kept under the name the wire tests use)


def split(data: bytes) -> tuple[list[tuple[int, int, bytes, bytes]], int]:
    """The good MAVLink 2 packets of one datagram and the number of bad ones.

    Returns ``([(msgid, sysid, payload, packet), ...], bad)``; ``payload`` is as on the wire (MAVLink 2 drops
    trailing zero bytes: see :func:`unpack`). A packet with a bad CRC or an unknown msgid counts as bad and is
    skipped; a datagram that is not MAVLink 2 from some point on (MAVLink 1, garbage, truncated) is returned as
    one pseudo-packet with msgid -1 holding the rest, for pymavlink to sort out.
    """
    out = []
    bad = 0
    n = len(data)
    i = 0
    while i < n:
        if data[i] != MAGIC_V2 or i + HEADER_V2 + 2 > n:
            out.append((-1, 0, b"", data[i:]))
            break
        plen = data[i + 1]
        end_crc = i + HEADER_V2 + plen
        end = end_crc + 2 + (SIGNATURE_LEN if data[i + 2] & IFLAG_SIGNED else 0)
        if end > n:
            out.append((-1, 0, b"", data[i:]))
            break
        msgid = data[i + 7] | (data[i + 8] << 8) | (data[i + 9] << 16)
        if mavlink2_crc(data[i + 1:end_crc], msgid) != (data[end_crc] | (data[end_crc + 1] << 8)):
            bad += 1                        # a bad checksum, or a msgid the dialect does not know
            i = end
            continue
        out.append((msgid, data[i + 5], data[i + HEADER_V2:end_crc], data[i:end]))
        i = end
    return out, bad


def unpack(st: struct.Struct, payload: bytes) -> tuple:
    """``st.unpack`` of a MAVLink 2 payload, restoring the trailing zeros the sender truncated."""
    if len(payload) < st.size:
        payload = payload + bytes(st.size - len(payload))
    elif len(payload) > st.size:
        payload = payload[:st.size]
    return st.unpack(payload)


class Framer:
    """Frames payloads into MAVLink 2 packets with our sysid/compid and one sequence counter.

    pymavlink message objects (the rare ones: commands, STATUSTEXT, HEARTBEAT) are packed by pymavlink with the
    same counter (:meth:`pack_msg`), so the sequence seen on the wire is continuous.
    """

    def __init__(self, system_id: int, component_id: int):
        self.system_id, self.component_id = int(system_id), int(component_id)
        self._mav = mavlink.MAVLink(None, srcSystem=self.system_id, srcComponent=self.component_id)
        self.seq = 0
        self.sent = 0

    def pack_msg(self, msg) -> bytes:
        self._mav.seq = self.seq
        data = msg.pack(self._mav)
        self.seq = (self.seq + 1) & 0xFF
        self.sent += 1
        return data

    def frame(self, msgid: int, payload: bytes) -> bytes:
        """One MAVLink 2 packet for ``payload`` with our ids and the next sequence number."""
        data = frame_v2(self.seq, self.system_id, self.component_id, msgid, payload)
        self.seq = (self.seq + 1) & 0xFF
        self.sent += 1
        return data

    def setpoint(self, target_system: int, time_boot_ms: int, afx: float, afy: float, afz: float) -> bytes:
        """SET_POSITION_TARGET_LOCAL_NED, MAV_FRAME_LOCAL_NED, type_mask 3135, acceleration NED m/s²."""
        return self.frame(ID_SET_POSITION_TARGET_LOCAL_NED, SETPOINT.pack(
            time_boot_ms & 0xFFFFFFFF, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, afx, afy, afz, 0.0, 0.0,
            ACCEL_ONLY_TYPE_MASK, target_system, 1, FRAME_LOCAL_NED))

    def debug_float_array(self, time_usec: int, array_id: int, name: bytes, data58) -> bytes:
        return self.frame(ID_DEBUG_FLOAT_ARRAY, DEBUG_FLOAT_ARRAY.pack(time_usec, array_id, name, *data58))

    def named_value_float(self, time_boot_ms: int, name: bytes, value: float) -> bytes:
        return self.frame(ID_NAMED_VALUE_FLOAT, NAMED_VALUE_FLOAT.pack(time_boot_ms & 0xFFFFFFFF, value, name))
