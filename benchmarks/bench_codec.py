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

import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from codec_cases import *  # noqa: E402,F401,F403  (the cases, fixtures and constants)
from codec_cases import _fast_mcrf4xx  # noqa: E402,F401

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
