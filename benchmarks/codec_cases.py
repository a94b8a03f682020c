"""The cases of ``bench_codec.py``: the hand paths and their pymavlink counterparts, fixtures, the byte-for-byte
check and the socket loops (split out so that each file stays short)."""

from __future__ import annotations

import asyncio
import gc
import socket
import struct
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

try:
    import fastcrc  # noqa: F401
    from fastcrc.crc16 import mcrf4xx as _fast_mcrf4xx
except ImportError:  # pragma: no cover
    _fast_mcrf4xx = None

# --- the hand-written paths, imported from the project: all in mavform/link/wire.py (MavCodec.encode_values and
# MavCodec.decode_setpoint are the codec's doors to wire.PacketTemplate and wire.decode_setpoint).
from mavform.link import wire  # noqa: E402
from mavform.link.codec import MavCodec, accel_setpoint, parse_accel_setpoint  # noqa: E402
from mavform.link.wire import PacketTemplate, mavlink2_crc  # noqa: E402

SOURCE = "mavform.link.wire (+ MavCodec.encode_values / decode_setpoint)"

# The GCS packers (f), (g) were dropped (publish.py packs them with Framer.pack_msg on reused pymavlink messages);
# their hand versions live on here, verbatim, so the decision can be re-measured.
_DEBUG_FLOAT_ARRAY = struct.Struct("<QH10s58f")                 # time_usec, array_id, name, data[58]
_NAMED_VALUE_FLOAT = struct.Struct("<If10s")                    # time_boot_ms, value, name


class HandGcsFramer(wire.Framer):
    """wire.Framer plus the removed hand packers of DEBUG_FLOAT_ARRAY / NAMED_VALUE_FLOAT."""

    def _frame(self, msgid, payload):
        data = wire.frame_v2(self.seq, self.system_id, self.component_id, msgid, payload)
        self.seq = (self.seq + 1) & 0xFF
        self.sent += 1
        return data

    def debug_float_array(self, time_usec, array_id, name, data58):
        return self._frame(mavlink.MAVLINK_MSG_ID_DEBUG_FLOAT_ARRAY,
                           _DEBUG_FLOAT_ARRAY.pack(time_usec, array_id, name, *data58))

    def named_value_float(self, time_boot_ms, name, value):
        return self._frame(mavlink.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT,
                           _NAMED_VALUE_FLOAT.pack(time_boot_ms & 0xFFFFFFFF, value, name))


TICK_MS = 20.0
FOLLOWERS = 100
VEHICLES = FOLLOWERS + 1
KEEP_RATIO = 2.0
KEEP_SAVING_MS = 0.2
DFA_PER_TICK = -(-FOLLOWERS // 9)           # mf_state chunks of 9 followers x 6 floats
NVF_PER_TICK = round(3 * FOLLOWERS / 12)    # err/fhat/trig per follower every round(1/(4 Hz * 20 ms)) = 12 ticks
SUP_SYSID, SUP_COMPID = 255, 190
ACCEL_MASK = 3135


# ----------------------------------------------------------------------------------------------------------
# timing

def bench(fn, repeat: int, target_ms: float) -> float:
    """Best-of-``repeat`` µs per call of ``fn`` (no arguments); the inner loop is sized to ~target_ms."""
    n = 1
    while True:                                     # calibrate
        t0 = time.perf_counter_ns()
        for _ in range(n):
            fn()
        dt = time.perf_counter_ns() - t0
        if dt >= target_ms * 1e6 / 4 or n >= 1 << 22:
            break
        n *= 4
    n = max(1, int(n * target_ms * 1e6 / max(dt, 1)))
    best = float("inf")
    gc_was = gc.isenabled()
    gc.disable()
    try:
        for _ in range(repeat):
            t0 = time.perf_counter_ns()
            for _ in range(n):
                fn()
            best = min(best, (time.perf_counter_ns() - t0) / n)
    finally:
        if gc_was:
            gc.enable()
    return best / 1000.0


# ----------------------------------------------------------------------------------------------------------
# fixtures

def lpn_values(i: int, t_ms: int):
    return (t_ms, 10.0 + i, -5.5 + 0.25 * i, -30.0, 12.0, 0.5, -0.1)


def pt_values(i: int, t_ms: int):
    return (t_ms, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.1 * i, -0.2, 0.05, 0.0, 0.0, ACCEL_MASK, 1)


def hb_values():
    return (6 << 16 | 1 << 16, mavlink.MAV_TYPE_FIXED_WING, mavlink.MAV_AUTOPILOT_GENERIC, 157, 4, 3)


T_LPN = PacketTemplate(mavlink.MAVLink_local_position_ned_message)
T_PT = PacketTemplate(mavlink.MAVLink_position_target_local_ned_message)
T_HB = PacketTemplate(mavlink.MAVLink_heartbeat_message)


def pym_mav(sysid: int, compid: int, file=None):
    return mavlink.MAVLink(file, srcSystem=sysid, srcComponent=compid)


def pym_telemetry(mav, i: int, t_ms: int) -> bytes:
    """LPN + PT the pymavlink way: *_encode(...).pack(mav), the sequence advanced as ``MAVLink.send`` does."""
    a = mav.local_position_ned_encode(*lpn_values(i, t_ms)).pack(mav)
    mav.seq = (mav.seq + 1) & 0xFF
    v = pt_values(i, t_ms)
    b = mav.position_target_local_ned_encode(v[0], v[13], v[12], *v[1:12]).pack(mav)
    mav.seq = (mav.seq + 1) & 0xFF
    return a + b


class Sink:
    """A ``file`` for ``MAVLink.send``: keeps the last buffer written."""

    __slots__ = ("last",)

    def __init__(self):
        self.last = b""

    def write(self, buf):
        self.last = buf


def datagrams(t_ms: int, with_hb: bool) -> list[bytes]:
    """The supervisor-link datagram of each of the 101 vehicles (what the fleet sends), via the SITL's packer."""
    out = []
    for i in range(VEHICLES):
        enc = MavCodec(i + 1, 1)
        parts = []
        if with_hb:
            parts.append(enc.encode_values(T_HB, hb_values()))
        parts.append(enc.encode_values(T_LPN, lpn_values(i, t_ms)))
        parts.append(enc.encode_values(T_PT, pt_values(i, t_ms)))
        out.append(b"".join(parts))
    return out


# decoders: both return [(msgid, sysid, field tuple in wire order), ...]
_UNPACKERS = {wire.ID_LOCAL_POSITION_NED: wire.LOCAL_POSITION, wire.ID_POSITION_TARGET_LOCAL_NED: wire.POSITION_TARGET,
              mavlink.MAVLINK_MSG_ID_HEARTBEAT: mavlink.MAVLink_heartbeat_message.unpacker}
_LPN_F = tuple(mavlink.MAVLink_local_position_ned_message.ordered_fieldnames)
_PT_F = tuple(mavlink.MAVLink_position_target_local_ned_message.ordered_fieldnames)
_HB_F = tuple(mavlink.MAVLink_heartbeat_message.ordered_fieldnames)
_FIELDS = {32: _LPN_F, 85: _PT_F, 0: _HB_F}


def hand_decode(data: bytes):
    packets, _bad = wire.split(data)
    unpack, ups = wire.unpack, _UNPACKERS
    return [(mid, src, unpack(ups[mid], payload)) for mid, src, payload, _raw in packets]


def pym_decode(mav, data: bytes):
    msgs = mav.parse_buffer(data) or []
    out = []
    for m in msgs:
        mid = m.get_msgId()
        if mid == 32:
            f = (m.time_boot_ms, m.x, m.y, m.z, m.vx, m.vy, m.vz)
        elif mid == 85:
            f = (m.time_boot_ms, m.x, m.y, m.z, m.vx, m.vy, m.vz, m.afx, m.afy, m.afz, m.yaw, m.yaw_rate,
                 m.type_mask, m.coordinate_frame)
        else:
            f = tuple(getattr(m, n) for n in _FIELDS[mid])
        out.append((mid, m.get_srcSystem(), f))
    return out


def codec_decode(codec, data: bytes):
    return [(m.get_msgId(), m.get_srcSystem(), tuple(getattr(m, n) for n in _FIELDS[m.get_msgId()]))
            for m in codec.decode(data)]


def _f32(x):
    return struct.unpack("<f", struct.pack("<f", x))[0]


def check_correctness():
    """Hand paths == pymavlink, byte for byte (encode) and field for field (decode); exits on a mismatch."""
    errors = []
    # CRC
    hdr_payload = T_LPN.pack(7, 3, 1, lpn_values(2, 1234))
    crc_p = mavlink.x25crc(hdr_payload[1:-2])
    crc_p.accumulate(struct.pack("B", T_LPN.crc_extra))
    if mavlink2_crc(hdr_payload[1:-2], 32) != crc_p.crc:
        errors.append("mavlink2_crc != pymavlink x25crc")
    # setpoint
    fr = wire.Framer(SUP_SYSID, SUP_COMPID)
    mav = pym_mav(SUP_SYSID, SUP_COMPID)
    a = fr.setpoint(5, 1234, 0.5, -0.25, 0.125)
    b = mav.set_position_target_local_ned_encode(1234, 5, 1, 1, ACCEL_MASK, 0, 0, 0, 0, 0, 0, 0.5, -0.25, 0.125,
                                                 0, 0).pack(mav)
    mav.seq = (mav.seq + 1) & 0xFF
    if a != b:
        errors.append("Framer.setpoint != pymavlink pack")
    # GCS packers: the removed hand packers == pymavlink, fresh and reused (as publish.py packs them)
    row58 = [0.001 * k for k in range(58)]
    hand_fr, pub_fr = HandGcsFramer(SUP_SYSID, SUP_COMPID), wire.Framer(SUP_SYSID, SUP_COMPID)
    dfa = mavlink.MAVLink_debug_float_array_message(0, b"mf_state", 0, [0.0] * 58)
    nvf = mavlink.MAVLink_named_value_float_message(0, b"err17", 0.0)
    dfa.time_usec, dfa.array_id, dfa.data = 123456, 3, row58
    nvf.time_boot_ms, nvf.value = 1234, 0.75
    mav.seq = 0
    if not (hand_fr.debug_float_array(123456, 3, b"mf_state", row58) == pub_fr.pack_msg(dfa)
            == mav.debug_float_array_encode(123456, b"mf_state", 3, row58).pack(mav)):
        errors.append("DEBUG_FLOAT_ARRAY: hand packer != Framer.pack_msg(reused) != pymavlink pack")
    mav.seq = 1
    if not (hand_fr.named_value_float(1234, b"err17", 0.75) == pub_fr.pack_msg(nvf)
            == mav.named_value_float_encode(1234, b"err17", 0.75).pack(mav)):
        errors.append("NAMED_VALUE_FLOAT: hand packer != Framer.pack_msg(reused) != pymavlink pack")
    # telemetry pair
    enc = MavCodec(3, 1)
    mav = pym_mav(3, 1)
    for t in (1000, 1020):
        a = enc.encode_values(T_LPN, lpn_values(2, t)) + enc.encode_values(T_PT, pt_values(2, t))
        if a != pym_telemetry(mav, 2, t):
            errors.append(f"encode_values telemetry != pymavlink pack (t={t})")
    # decode
    mav = pym_mav(SUP_SYSID, SUP_COMPID)
    for d in datagrams(1000, True)[:3] + datagrams(1020, False)[:3]:
        h, p = hand_decode(d), pym_decode(mav, d)
        if h != p:
            errors.append(f"wire.split+unpack != parse_buffer: {h} vs {p}")
    # SITL setpoint decode
    sp = wire.Framer(SUP_SYSID, SUP_COMPID).setpoint(5, 1234, 0.5, -0.25, 0.125)
    f1 = parse_accel_setpoint(MavCodec(5, 1).decode_setpoint(sp))
    f2 = parse_accel_setpoint(MavCodec(5, 1).decode(sp)[0])
    if f1 != f2:
        errors.append(f"decode_setpoint != decode: {f1} vs {f2}")
    if errors:
        raise SystemExit("bench_codec: hand path differs from pymavlink:\n  " + "\n  ".join(errors))


# ----------------------------------------------------------------------------------------------------------
# UDP

def udp_loop_us(payloads: list[bytes], repeat: int) -> float:
    """Blocking loopback: sendto 101 datagrams, then recv_into each; µs per batch of len(payloads), best."""
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
    rx.bind(("127.0.0.1", 0))
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    addr = rx.getsockname()
    buf = bytearray(2048)
    n = len(payloads)
    best = float("inf")
    try:
        for _ in range(max(repeat, 3) * 10):
            t0 = time.perf_counter_ns()
            for p in payloads:
                tx.sendto(p, addr)
            for _ in range(n):
                rx.recv_into(buf)
            best = min(best, time.perf_counter_ns() - t0)
    finally:
        rx.close()
        tx.close()
    return best / 1000.0


def asyncio_rx_us(payloads: list[bytes], repeat: int) -> float:
    """asyncio DatagramProtocol receiving len(payloads) datagrams (sent by a blocking socket in the same thread,
    before the loop runs): µs per batch, best. Includes the blocking sendto of the batch."""
    loop = asyncio.new_event_loop()
    n = len(payloads)

    class Proto(asyncio.DatagramProtocol):
        def __init__(self):
            self.count = 0
            self.done = None

        def datagram_received(self, data, addr):
            self.count += 1
            if self.count >= n and self.done is not None and not self.done.done():
                self.done.set_result(None)

    async def run():
        transport, proto = await loop.create_datagram_endpoint(Proto, local_addr=("127.0.0.1", 0))
        sock = transport.get_extra_info("socket")
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        addr = sock.getsockname()
        tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        best = float("inf")
        try:
            for _ in range(max(repeat, 3) * 10):
                proto.count = 0
                proto.done = loop.create_future()
                t0 = time.perf_counter_ns()
                for p in payloads:
                    tx.sendto(p, addr)
                await proto.done
                best = min(best, time.perf_counter_ns() - t0)
        finally:
            tx.close()
            transport.close()
        return best

    try:
        return loop.run_until_complete(run()) / 1000.0
    finally:
        loop.close()
