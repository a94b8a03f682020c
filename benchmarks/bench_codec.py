"""The codec decision, measured: the hand-written MAVLink 2 fast paths against pymavlink (run by hand:
``python3 benchmarks/bench_codec.py [--repeat R] [--target-ms T]``; about 5-10 s; prints a table, asserts nothing
about timing).

pymavlink 2.4.50 computes its X.25 CRC with ``fastcrc`` (Rust; a hard dependency), so "pymavlink's CRC is a Python
loop" (the reason once given for the hand paths) no longer holds: this measures whether they still pay. It measures, µs per operation, best of
``--repeat`` repeats (each repeat an inner loop of ~``--target-ms`` ms, ``time.perf_counter_ns``, GC off; many short
repeats, because the machine is shared and the best short window is the least disturbed one):

(a) CRC-16/MCRF4XX + CRC_EXTRA of a LOCAL_POSITION_NED packet (header[1:] + 28-byte payload):
    ``wire.mavlink2_crc`` vs pymavlink's ``x25crc(buf).accumulate(bytes([crc_extra]))`` (what ``_pack`` does)
    vs a bare ``fastcrc.crc16.mcrf4xx`` call (the floor);
(b) encode one SET_POSITION_TARGET_LOCAL_NED (acceleration setpoint): ``wire.Framer.setpoint`` vs
    ``MAVLink(None).set_position_target_local_ned_encode(...).pack(mav)`` vs ``mav.set_position_target_local_ned_send``
    (a MAVLink with a list-append "file") vs ``MavCodec.encode(accel_setpoint(...))`` (the project's pymavlink
    wrapper) vs re-packing one reused message object;
(c) encode one LOCAL_POSITION_NED + POSITION_TARGET_LOCAL_NED pair (one telemetry datagram): the SITL's
    ``MavCodec.encode_values(wire.PacketTemplate, values)`` vs pymavlink ``*_encode(...).pack`` vs reused objects;
(d) decode one datagram into field tuples: ``wire.split`` + ``wire.unpack`` vs ``MAVLink.parse_buffer`` + attribute
    reads (and vs ``MavCodec.decode``), for LPN+PT (the 50 Hz datagram) and LPN+PT+HEARTBEAT (1 Hz);
(d') the SITL's setpoint decode: ``MavCodec.decode_setpoint`` (``wire.decode_setpoint``) vs ``MavCodec.decode``
    (pymavlink), each followed by ``parse_accel_setpoint``;
(f) encode one DEBUG_FLOAT_ARRAY ``mf_state`` chunk (58 floats; 12 a tick for 100 followers) and
(g) one NAMED_VALUE_FLOAT (~25 a tick at the default gcs_rate_hz 4): the removed hand packers (kept in this
    file, verbatim) vs ``wire.Framer.pack_msg`` on a reused message object (what ``supervisor/publish.py`` does
    since they were dropped) vs pymavlink ``*_encode(...).pack``;
(e) per-tick totals, 1 leader + 100 followers, measured as whole loops over 101 distinct vehicles: supervisor rx
    (101 datagrams decoded), supervisor tx (100 setpoints), fleet tx (101 telemetry datagrams), fleet rx
    (100 setpoints); each as µs per tick and % of the 20 ms tick, next to the UDP cost of the same datagrams:
    a blocking loopback ``sendto`` + ``recv_into`` loop of 101 datagrams, and an asyncio ``DatagramProtocol``
    receiving 101 datagrams.

Verdict per item: "keep" if the hand path is >= 2x faster (pymavlink/hand) AND saves >= 0.2 ms per 100-follower
tick (per-tick figures from (e) where there is one, else per-op saving x the item's count per tick); else
"drop (use pymavlink)". Every hand path is first checked byte-for-byte / field-for-field against pymavlink
(a mismatch exits non-zero: the timing of a wrong codec means nothing).
"""

from __future__ import annotations

import argparse
import asyncio
import gc
import os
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


# ----------------------------------------------------------------------------------------------------------

def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=int, default=31, help="repeats per figure (best is printed)")
    ap.add_argument("--target-ms", type=float, default=5.0, help="length of one repeat's inner loop")
    ap.add_argument("--label", default="", help="a label for this run (e.g. 'under load')")
    args = ap.parse_args(argv)
    R, T = args.repeat, args.target_ms
    t_start = time.perf_counter()

    import pymavlink
    pm_ver = getattr(pymavlink, "__version__", None)
    if pm_ver is None:
        try:
            from importlib.metadata import version
            pm_ver = version("pymavlink")
        except Exception:  # noqa: BLE001
            pm_ver = "?"
    crc_backend = "fastcrc (Rust)" if getattr(mavlink, "mcrf4xx", None) is not None else "pure-Python loop"
    print(f"bench_codec {args.label}".rstrip())
    print(f"  python {sys.version.split()[0]}, pymavlink {pm_ver}, pymavlink x25crc = {mavlink.x25crc.__name__} "
          f"[{crc_backend}], fastcrc {'installed' if _fast_mcrf4xx else 'NOT installed'}; hand paths: {SOURCE}")
    print("  load %.2f %.2f %.2f, %d CPUs; best of %d x ~%g ms" % (*os.getloadavg(), os.cpu_count() or 0, R, T))
    check_correctness()
    print("  correctness: hand paths == pymavlink (bytes and fields): ok")

    rows = []          # (item, variant, us, per_tick_count or None)

    def row(item, variant, fn, count=None):
        us = bench(fn, R, T)
        rows.append((item, variant, us, count))
        return us

    # (a) CRC ------------------------------------------------------------------------------------------------
    pkt = T_LPN.pack(7, 3, 1, lpn_values(2, 1234))
    body = pkt[1:-2]                      # len byte .. end of payload: 9 + 28 bytes
    extra_b = struct.pack("B", T_LPN.crc_extra)
    x25 = mavlink.x25crc

    def crc_pym():
        c = x25(body)
        c.accumulate(struct.pack("B", 185))
        return c.crc

    crc_count = 2 * VEHICLES + FOLLOWERS      # per tick, per process: 202 telemetry + 100 setpoints
    row("a", "hand  wire.mavlink2_crc(body, 32)", lambda: mavlink2_crc(body, 32), crc_count)
    row("a", "pym   x25crc(body).accumulate(extra)", crc_pym, crc_count)
    if _fast_mcrf4xx is not None:
        row("a", "floor mcrf4xx(extra, mcrf4xx(body))", lambda: _fast_mcrf4xx(extra_b, _fast_mcrf4xx(body)), None)

    # (b) setpoint encode ------------------------------------------------------------------------------------
    fr = wire.Framer(SUP_SYSID, SUP_COMPID)
    mav_b = pym_mav(SUP_SYSID, SUP_COMPID)
    sink = Sink()
    mav_s = pym_mav(SUP_SYSID, SUP_COMPID, sink)
    codec_b = MavCodec(SUP_SYSID, SUP_COMPID)
    reused = accel_setpoint(5, 1234, (0.5, -0.25, 0.125))

    def sp_pym_encode():
        data = mav_b.set_position_target_local_ned_encode(1234, 5, 1, 1, ACCEL_MASK, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
                                                          0.5, -0.25, 0.125, 0.0, 0.0).pack(mav_b)
        mav_b.seq = (mav_b.seq + 1) & 0xFF
        return data

    def sp_pym_send():
        mav_s.set_position_target_local_ned_send(1234, 5, 1, 1, ACCEL_MASK, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
                                                 0.5, -0.25, 0.125, 0.0, 0.0)
        return sink.last

    def sp_reused():
        reused.time_boot_ms = 1234
        reused.afx, reused.afy, reused.afz = 0.5, -0.25, 0.125
        return codec_b.encode(reused)

    row("b", "hand  wire.Framer.setpoint", lambda: fr.setpoint(5, 1234, 0.5, -0.25, 0.125), FOLLOWERS)
    row("b", "pym   mav.*_encode(...).pack(mav)", sp_pym_encode, FOLLOWERS)
    row("b", "pym   mav.*_send(...) (list sink)", sp_pym_send, None)
    row("b", "pym   MavCodec.encode(accel_setpoint())",
        lambda: codec_b.encode(accel_setpoint(5, 1234, (0.5, -0.25, 0.125))), None)
    row("b", "pym   MavCodec.encode(reused msg)", sp_reused, None)

    # (c) telemetry pair encode ------------------------------------------------------------------------------
    enc_c = MavCodec(3, 1)
    mav_c = pym_mav(3, 1)
    lv, pv = lpn_values(2, 1234), pt_values(2, 1234)
    o_lpn = mavlink.MAVLink_local_position_ned_message(*lv)
    o_pt = mavlink.MAVLink_position_target_local_ned_message(pv[0], pv[13], pv[12], *pv[1:12])

    def tel_hand():
        return b"".join([enc_c.encode_values(T_LPN, lv), enc_c.encode_values(T_PT, pv)])

    def tel_reused():
        o_lpn.time_boot_ms = 1234
        o_lpn.x, o_lpn.y, o_lpn.z, o_lpn.vx, o_lpn.vy, o_lpn.vz = lv[1:]
        o_pt.time_boot_ms = 1234
        o_pt.afx, o_pt.afy, o_pt.afz = pv[7:10]
        return b"".join([enc_c.encode(o_lpn), enc_c.encode(o_pt)])

    row("c", "hand  MavCodec.encode_values x2", tel_hand, VEHICLES)
    row("c", "pym   mav.*_encode(...).pack(mav) x2", lambda: pym_telemetry(mav_c, 2, 1234), VEHICLES)
    row("c", "pym   MavCodec.encode(reused msgs) x2", tel_reused, None)

    # (d) datagram decode ------------------------------------------------------------------------------------
    mav_d = pym_mav(SUP_SYSID, SUP_COMPID)
    codec_d = MavCodec(SUP_SYSID, SUP_COMPID)
    d2 = datagrams(1234, False)[3]
    d3 = datagrams(1234, True)[3]
    row("d", "hand  wire.split+unpack  [LPN+PT]", lambda: hand_decode(d2), VEHICLES)
    row("d", "pym   parse_buffer+attrs [LPN+PT]", lambda: pym_decode(mav_d, d2), VEHICLES)
    row("d", "pym   MavCodec.decode    [LPN+PT]", lambda: codec_decode(codec_d, d2), None)
    row("d", "hand  wire.split+unpack  [HB+LPN+PT]", lambda: hand_decode(d3), None)
    row("d", "pym   parse_buffer+attrs [HB+LPN+PT]", lambda: pym_decode(mav_d, d3), None)

    # (d') SITL setpoint decode ------------------------------------------------------------------------------
    sp_bytes = wire.Framer(SUP_SYSID, SUP_COMPID).setpoint(5, 1234, 0.5, -0.25, 0.125)
    dec_sp = MavCodec(5, 1)
    row("d'", "hand  decode_setpoint+parse_accel", lambda: parse_accel_setpoint(dec_sp.decode_setpoint(sp_bytes)),
        FOLLOWERS)
    row("d'", "pym   MavCodec.decode+parse_accel", lambda: parse_accel_setpoint(dec_sp.decode(sp_bytes)[0]),
        FOLLOWERS)

    # (f), (g) GCS packers: the removed hand packer vs what publish.py does now -----------------------------
    row58 = [0.001 * k for k in range(58)]
    hand_fr, pub_fr = HandGcsFramer(SUP_SYSID, SUP_COMPID), wire.Framer(SUP_SYSID, SUP_COMPID)
    mav_f = pym_mav(SUP_SYSID, SUP_COMPID)
    dfa = mavlink.MAVLink_debug_float_array_message(0, b"mf_state", 0, [0.0] * 58)
    nvf = mavlink.MAVLink_named_value_float_message(0, b"err17", 0.0)

    def dfa_reused():
        dfa.time_usec, dfa.array_id, dfa.data = 123456, 3, row58
        return pub_fr.pack_msg(dfa)

    def nvf_reused():
        nvf.time_boot_ms, nvf.value = 1234, 0.75
        return pub_fr.pack_msg(nvf)

    def dfa_pym():
        data = mav_f.debug_float_array_encode(123456, b"mf_state", 3, row58).pack(mav_f)
        mav_f.seq = (mav_f.seq + 1) & 0xFF
        return data

    def nvf_pym():
        data = mav_f.named_value_float_encode(1234, b"err17", 0.75).pack(mav_f)
        mav_f.seq = (mav_f.seq + 1) & 0xFF
        return data

    row("f", "hand  (removed) Framer.debug_float_array",
        lambda: hand_fr.debug_float_array(123456, 3, b"mf_state", row58), DFA_PER_TICK)
    row("f", "pym   Framer.pack_msg(reused msg)", dfa_reused, DFA_PER_TICK)
    row("f", "pym   mav.*_encode(...).pack(mav)", dfa_pym, None)
    row("g", "hand  (removed) Framer.named_value_float",
        lambda: hand_fr.named_value_float(1234, b"err17", 0.75), NVF_PER_TICK)
    row("g", "pym   Framer.pack_msg(reused msg)", nvf_reused, NVF_PER_TICK)
    row("g", "pym   mav.*_encode(...).pack(mav)", nvf_pym, None)

    # (e) per-tick totals, whole loops over 101 vehicles -----------------------------------------------------
    grams = datagrams(1234, False)
    mav_e = pym_mav(SUP_SYSID, SUP_COMPID)
    fr_e = wire.Framer(SUP_SYSID, SUP_COMPID)
    mav_eb = pym_mav(SUP_SYSID, SUP_COMPID)
    encs = [MavCodec(i + 1, 1) for i in range(VEHICLES)]
    mavs = [pym_mav(i + 1, 1) for i in range(VEHICLES)]
    lvs = [lpn_values(i, 1234) for i in range(VEHICLES)]
    pvs = [pt_values(i, 1234) for i in range(VEHICLES)]
    acc = [(0.01 * i, -0.02, 0.03) for i in range(FOLLOWERS)]
    sps = [wire.Framer(SUP_SYSID, SUP_COMPID).setpoint(i + 2, 1234, *acc[i]) for i in range(FOLLOWERS)]
    decs = [MavCodec(i + 2, 1) for i in range(FOLLOWERS)]

    def sup_rx_hand():
        for g in grams:
            hand_decode(g)

    def sup_rx_pym():
        for g in grams:
            pym_decode(mav_e, g)

    def sup_tx_hand():
        for i in range(FOLLOWERS):
            fr_e.setpoint(i + 2, 1234, *acc[i])

    def sup_tx_pym():
        m = mav_eb
        for i in range(FOLLOWERS):
            ax, ay, az = acc[i]
            m.set_position_target_local_ned_encode(1234, i + 2, 1, 1, ACCEL_MASK, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
                                                   ax, ay, az, 0.0, 0.0).pack(m)
            m.seq = (m.seq + 1) & 0xFF

    def fleet_tx_hand():
        for i in range(VEHICLES):
            e = encs[i]
            b"".join([e.encode_values(T_LPN, lvs[i]), e.encode_values(T_PT, pvs[i])])

    def fleet_tx_pym():
        for i in range(VEHICLES):
            pym_telemetry(mavs[i], i, 1234)

    def fleet_rx_hand():
        for i in range(FOLLOWERS):
            parse_accel_setpoint(decs[i].decode_setpoint(sps[i]))

    def fleet_rx_pym():
        for i in range(FOLLOWERS):
            parse_accel_setpoint(decs[i].decode(sps[i])[0])

    tick_rows = []     # (item, side, hand_us, pym_us)
    for item, side, fh, fp in (("d", "supervisor rx: 101 telemetry datagrams decoded", sup_rx_hand, sup_rx_pym),
                               ("b", "supervisor tx: 100 setpoints encoded", sup_tx_hand, sup_tx_pym),
                               ("c", "fleet tx: 101 telemetry datagrams encoded", fleet_tx_hand, fleet_tx_pym),
                               ("d'", "fleet rx: 100 setpoints decoded+validated", fleet_rx_hand, fleet_rx_pym)):
        tick_rows.append((item, side, bench(fh, R, T), bench(fp, R, T)))
    udp_101 = udp_loop_us(grams, R)
    udp_100 = udp_loop_us(sps, R)
    aio_101 = asyncio_rx_us(grams, R)

    # ---- print ----------------------------------------------------------------------------------------------
    print()
    print("  per operation (µs, best)                        hand    pymavlink  pym/hand  saving/tick (count)")
    by_item: dict[str, list] = {}
    for item, variant, us, count in rows:
        by_item.setdefault(item, []).append((variant, us, count))
    for item, lst in by_item.items():
        hand = lst[0][1]
        for variant, us, count in lst:
            if variant.startswith("hand"):
                hand = us
                print(f"  ({item:2}) {variant:40s} {us:8.2f}")
            else:
                ratio = us / hand if hand > 0 else float("nan")
                saving = ""
                if count:
                    saving = f"{(us - hand) * count / 1000:6.3f} ms ({count})"
                print(f"  ({item:2}) {variant:40s} {'':8s} {us:9.2f}  {ratio:7.2f}x  {saving}")
    print()
    print(f"  per 100-follower tick (µs, best; % of {TICK_MS:g} ms)           hand            pymavlink        "
          f"pym/hand  saving")
    for item, side, h, p in tick_rows:
        print(f"  ({item:2}) {side:48s} {h:7.1f} {100 * h / (TICK_MS * 1000):5.2f}%  {p:8.1f} "
              f"{100 * p / (TICK_MS * 1000):5.2f}%  {p / h:6.2f}x  {(p - h) / 1000:6.3f} ms")
    print(f"  (e) UDP loopback blocking sendto+recv_into, 101 telemetry datagrams: {udp_101:7.1f} µs "
          f"({udp_101 / VEHICLES:5.2f} µs/datagram, {100 * udp_101 / (TICK_MS * 1000):5.2f}% of tick)")
    print(f"  (e) UDP loopback blocking sendto+recv_into, 100 setpoints:           {udp_100:7.1f} µs "
          f"({udp_100 / FOLLOWERS:5.2f} µs/datagram, {100 * udp_100 / (TICK_MS * 1000):5.2f}% of tick)")
    print(f"  (e) asyncio DatagramProtocol rx (+blocking sendto), 101 datagrams:   {aio_101:7.1f} µs "
          f"({aio_101 / VEHICLES:5.2f} µs/datagram, {100 * aio_101 / (TICK_MS * 1000):5.2f}% of tick)")

    # ---- verdicts -------------------------------------------------------------------------------------------
    tick_by_item = {item: (h, p) for item, _s, h, p in tick_rows}
    names = {"a": "CRC (wire.mavlink2_crc)",
             "b": "setpoint encode (wire.Framer.setpoint, wire.frame_v2)",
             "c": "telemetry encode (wire.PacketTemplate + MavCodec.encode_values)",
             "d": "telemetry decode (wire.split + wire.unpack)",
             "d'": "setpoint decode (wire.decode_setpoint via MavCodec)",
             "f": f"DEBUG_FLOAT_ARRAY encode (removed hand packer), {DFA_PER_TICK}/tick",
             "g": f"NAMED_VALUE_FLOAT encode (removed hand packer), {NVF_PER_TICK}/tick"}
    print()
    print(f"  verdicts (keep iff pym/hand >= {KEEP_RATIO:g}x AND saving >= {KEEP_SAVING_MS:g} ms per 100-follower "
          f"tick):")
    for item in [i for i in ("a", "b", "c", "d", "d'", "f", "g") if i in by_item]:
        if item in tick_by_item:
            h, p = tick_by_item[item]
            ratio, saving_ms, how = p / h, (p - h) / 1000, "measured tick loop"
        else:
            lst = by_item[item]
            hand = next(us for v, us, c in lst if v.startswith("hand"))
            pym, count = next((us, c) for v, us, c in lst if v.startswith("pym"))
            ratio, saving_ms, how = pym / hand, (pym - hand) * count / 1000, f"per-op x {count}/tick"
        keep = ratio >= KEEP_RATIO and saving_ms >= KEEP_SAVING_MS
        print(f"  ({item:2}) {names[item]:66s} {ratio:5.2f}x {saving_ms:6.3f} ms/tick ({how}): "
              f"{'keep' if keep else 'drop (use pymavlink)'}")
    print("  note: (a) is a part of (b)-(d'), not a path of its own: its verdict is whether the kept framers should call\n"
          "  pymavlink's x25crc object instead of wire.mavlink2_crc (both are fastcrc underneath); the saving sits near\n"
          "  the 0.2 ms line, so it may flip between runs.")
    print(f"\n  total {time.perf_counter() - t_start:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
