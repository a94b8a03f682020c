"""A storm of hostile datagrams during a flight (issue: hostile input): no crash, no exception logged more than once
per kind, no NaN or Infinity anywhere (metrics.json included), and the formation error after the storm within
0.05 m.

The storm (:func:`hostile_datagrams`, deterministic for a seed) mixes, in equal parts:

* random bytes (1-300 of them);
* truncated frames (a real packet cut anywhere);
* CRC-valid garbage: a real message id with its CRC extra, a real sysid (the fleet's, the supervisor's, a GCS's)
  and random payload bytes of any length up to 255;
* real messages with NaN / ±Inf / ±1e30 in their float fields and random integers (telemetry the supervisor
  reads, COMMAND_LONG / COMMAND_INT with real command ids, PARAM_SET of real parameter names, SET_MODE, setpoints
  whose acceleration is non-finite, or 1e30 with a random type_mask);
* oversize datagrams (281 B to 64 kB: random bytes or real frames repeated);
* MAVLink 1 frames of real messages (CRC-valid) with the same hostile fields.

Sent at ``rate_hz`` from one socket, round robin to the supervisor's port and to every vehicle's supervisor-link and
GCS-link ports. What it does NOT send are well-formed commands with plausible values (a setpoint of 1e30 m/s²
with the accel-only mask and the right target is clamped to SIM_ACC_MAX and flown, as DESIGN §4 says; an arm,
a LOITER): on an unsigned link anyone may send those, and only MAVLink 2 signing refuses them
(docs/security.md). The full count (100 000 at 10 000/s) is ``benchmarks/bench_hostile.py``.
"""

from __future__ import annotations

import asyncio
import collections
import dataclasses
import json
import logging
import math
import random
import socket
import struct

import numpy as np
from pymavlink.dialects.v10 import common as M1
from pymavlink.dialects.v20 import common as M

from conftest import LOCALHOST, MavClient
from mavform.core.gains import hand_gains
from mavform.metrics import controller_metrics
from mavform.scenario import load_scenario
from mavform.supervisor import SUPERVISOR_SYSID, Supervisor, SupervisorOptions, read_runlog
from sitl.fleet import Fleet, FleetOptions

HOSTILE_VALUES = (math.nan, math.inf, -math.inf, 1e30, -1e30)
PARAM_NAMES = (b"SIM_FLT_AX", b"SIM_FLT_DELTA", b"SIM_FLT_SHAPE", b"SIM_DIST_MAX", b"SIM_DIST_SEED",
               b"COM_OF_LOSS_T", b"NAV_LOITER_RAD", b"SIM_ACC_MAX", b"MAV_SYS_ID")
COMMANDS = (M.MAV_CMD_COMPONENT_ARM_DISARM, M.MAV_CMD_DO_SET_MODE, M.MAV_CMD_REQUEST_MESSAGE,
            M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, M.MAV_CMD_GET_HOME_POSITION,
            M.MAV_CMD_NAV_TAKEOFF)
KINDS = ("random", "truncated", "crc_garbage", "hostile_fields", "oversize", "mavlink1")
#: messages whose fields are made hostile (what the fleet and the supervisor read)
FIELD_TYPES = ("LOCAL_POSITION_NED", "POSITION_TARGET_LOCAL_NED", "HEARTBEAT", "COMMAND_LONG", "COMMAND_INT",
               "PARAM_SET", "SET_MODE", "SET_POSITION_TARGET_LOCAL_NED", "COMMAND_ACK", "NAMED_VALUE_FLOAT",
               "PARAM_REQUEST_READ", "STATUSTEXT")


def _hostile_float(rng: random.Random) -> float:
    return rng.choice(HOSTILE_VALUES)


def _hostile_message(rng: random.Random, sysids) -> M.MAVLink_message:
    """A real message with hostile contents (never a well-formed command with plausible values)."""
    kind = rng.choice(FIELD_TYPES)
    target = rng.choice(sysids)
    f = lambda: _hostile_float(rng)          # noqa: E731
    u32 = lambda: rng.getrandbits(32)        # noqa: E731
    if kind == "LOCAL_POSITION_NED":
        return M.MAVLink_local_position_ned_message(u32(), f(), f(), f(), f(), f(), f())
    if kind == "POSITION_TARGET_LOCAL_NED":
        return M.MAVLink_position_target_local_ned_message(u32(), 1, 3135, *(f() for _ in range(11)))
    if kind == "HEARTBEAT":
        return M.MAVLink_heartbeat_message(rng.getrandbits(8), rng.getrandbits(8), rng.getrandbits(8), u32(),
                                           rng.getrandbits(8), rng.getrandbits(8))
    if kind == "COMMAND_LONG":
        return M.MAVLink_command_long_message(target, rng.choice((0, 1)), rng.choice(COMMANDS), rng.getrandbits(8),
                                              *(f() for _ in range(7)))
    if kind == "COMMAND_INT":
        return M.MAVLink_command_int_message(target, 1, rng.getrandbits(8), rng.choice(COMMANDS), 0, 0,
                                             *(f() for _ in range(4)), rng.getrandbits(31), rng.getrandbits(31), f())
    if kind == "PARAM_SET":
        return M.MAVLink_param_set_message(target, 1, rng.choice(PARAM_NAMES), f(), rng.choice((6, 9)))
    if kind == "SET_MODE":
        return M.MAVLink_set_mode_message(target, rng.getrandbits(8), u32())
    if kind == "SET_POSITION_TARGET_LOCAL_NED":
        nonfinite = rng.random() < 0.5
        mask = 3135 if nonfinite else rng.choice([m for m in range(0, 4096, 7) if m != 3135])
        acc = [rng.choice(HOSTILE_VALUES[:3]) if nonfinite else rng.choice((1e30, -1e30)) for _ in range(3)]
        return M.MAVLink_set_position_target_local_ned_message(u32(), target, 1, 1, mask, f(), f(), f(), f(), f(),
                                                               f(), *acc, f(), f())
    if kind == "COMMAND_ACK":
        return M.MAVLink_command_ack_message(rng.choice(COMMANDS), rng.getrandbits(8), rng.getrandbits(8),
                                             rng.getrandbits(31), SUPERVISOR_SYSID, 191)
    if kind == "NAMED_VALUE_FLOAT":
        return M.MAVLink_named_value_float_message(u32(), bytes(rng.getrandbits(8) for _ in range(10)), f())
    if kind == "PARAM_REQUEST_READ":
        return M.MAVLink_param_request_read_message(target, 1, bytes(rng.getrandbits(8) for _ in range(16)),
                                                    rng.randrange(-32768, 32768))
    return M.MAVLink_statustext_message(rng.getrandbits(8), bytes(rng.getrandbits(8) for _ in range(50)))


def _frame_v2(msgid: int, payload: bytes, sysid: int, compid: int, seq: int) -> bytes:
    crc_extra = M.mavlink_map[msgid].crc_extra
    header = struct.pack("<BBBBBBBHB", 0xFD, len(payload), 0, 0, seq, sysid, compid, msgid & 0xFFFF, msgid >> 16)
    crc = M.x25crc(header[1:] + payload)
    crc.accumulate(bytes([crc_extra]))
    return header + payload + struct.pack("<H", crc.crc)


def _frame_v1(msg: M.MAVLink_message, sysid: int, compid: int, seq: int) -> bytes | None:
    """A MAVLink 1 frame (CRC-valid) of ``msg``'s fields, None if the message has no MAVLink 1 form."""
    cls = M1.mavlink_map.get(msg.get_msgId()) if msg.get_msgId() < 256 else None
    if cls is None:
        return None
    mav = M1.MAVLink(None, sysid, compid)
    mav.seq = seq
    values = [getattr(msg, name) for name in cls.fieldnames]
    return cls(*(v.encode("ascii", "replace") if isinstance(v, str) else v for v in values)).pack(mav)


def hostile_datagrams(count: int, n_vehicles: int, seed: int = 7):
    """``count`` hostile datagrams (bytes) and the kind of each, deterministic for ``seed``."""
    rng = random.Random(seed)
    sysids = list(range(1, n_vehicles + 1)) + [SUPERVISOR_SYSID, 255, 250, 0]
    msgids = sorted(M.mavlink_map)
    out = []
    for k in range(count):
        kind = KINDS[k % len(KINDS)]
        sysid, compid, seq = rng.choice(sysids), rng.choice((1, 190, 191, 0)), rng.getrandbits(8)
        if kind == "random":
            data = rng.randbytes(rng.randint(1, 300))
        elif kind == "truncated":
            whole = _hostile_message(rng, sysids).pack(M.MAVLink(None, sysid, compid))
            data = whole[:rng.randrange(1, len(whole))]
        elif kind == "crc_garbage":
            mid = rng.choice(msgids)
            data = _frame_v2(mid, rng.randbytes(rng.randint(0, 255)), sysid, compid, seq)
        elif kind == "hostile_fields":
            data = _hostile_message(rng, sysids).pack(M.MAVLink(None, sysid, compid))
        elif kind == "oversize":
            if rng.random() < 0.5:
                data = rng.randbytes(rng.randint(281, 65000))
            else:
                frame = _hostile_message(rng, sysids).pack(M.MAVLink(None, sysid, compid))
                data = frame * (rng.randint(281, 20000) // len(frame) + 1)
        else:
            data = None
            while data is None:
                data = _frame_v1(_hostile_message(rng, sysids), sysid, compid, seq)
        out.append((kind, data))
    return out


async def storm(datagrams, targets, rate_hz: float) -> dict:
    """Send ``datagrams`` round robin to ``targets`` at ``rate_hz`` (batches every 5 ms); send errors counted."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setblocking(False)
    sock.bind((LOCALHOST, 0))
    loop = asyncio.get_running_loop()
    sent = errors = 0
    t0 = loop.time()
    batch_s = 0.005
    try:
        k = 0
        while k < len(datagrams):
            due = int((loop.time() - t0 + batch_s) * rate_hz)
            while k < min(due, len(datagrams)):
                try:
                    sock.sendto(datagrams[k][1], targets[k % len(targets)])
                    sent += 1
                except OSError:
                    errors += 1
                k += 1
            await asyncio.sleep(batch_s)
    finally:
        sock.close()
    return {"sent": sent, "send_errors": errors, "wall_s": loop.time() - t0}


class LogKinds(logging.Handler):
    """Every log record at WARNING or above, by kind: (logger, the first :data:`KIND_CHARS` characters of the
    message — the supervisor logs every event through one ``"%s"`` template, so the template alone would make
    one kind of all of them); exceptions apart."""

    KIND_CHARS = 40

    def __init__(self):
        super().__init__(logging.WARNING)
        self.kinds: collections.Counter = collections.Counter()
        self.exceptions: collections.Counter = collections.Counter()
        self.examples: dict = {}

    def emit(self, record):
        key = (record.name, record.getMessage()[:self.KIND_CHARS])
        self.kinds[key] += 1
        self.examples.setdefault(key, record.getMessage()[:300])
        if record.exc_info:
            self.exceptions[key + (record.exc_info[0].__name__,)] += 1
            self.examples.setdefault(("exc",) + key, self.format(record)[-2000:])


async def fly_through_storm(count: int, rate_hz: float, *, tlog_path, duration_s: float = 30.0,
                            storm_at_s: float = 4.0, seed: int = 7) -> dict:
    """A lockstep fleet and a supervisor on 127.0.0.1 fly the paper's formation (no faults) for ``duration_s``;
    at formation time ``storm_at_s`` the storm starts. Returns the figures of the run."""
    scn = dataclasses.replace(load_scenario(), duration_s=duration_s, faults=())
    datagrams = hostile_datagrams(count, scn.n_followers + 1, seed)
    handler = LogKinds()
    root = logging.getLogger()
    root.addHandler(handler)
    gcs = await MavClient.open(1)
    try:
        opts = SupervisorOptions(base_port=0, shared_port=True, gcs_addr=(LOCALHOST, gcs.ports[0]),
                                 set_timeout_s=1.0)
        async with Supervisor(scn, hand_gains(), opts, tlog_path=tlog_path, duration_s=duration_s) as sup:
            fopts = FleetOptions(gcs_addr=(LOCALHOST, gcs.ports[0]), gcs_base_port=0, sup_base_port=0,
                                 sup_target_base_port=sup.ports[0], sup_single_port=True, speedup=50.0,
                                 lockstep=True, lockstep_timeout_s=2.0)
            async with Fleet(scn, fopts) as fleet:
                targets = ([(LOCALHOST, p) for p in sup.ports] + [(LOCALHOST, p) for p in fleet.sup_ports]
                           + [(LOCALHOST, p) for p in fleet.gcs_ports])
                run = asyncio.create_task(sup.run())
                await gcs.wait_for(lambda r: r.type == "DEBUG_FLOAT_ARRAY" and r.sysid == SUPERVISOR_SYSID
                                   and r.msg.time_usec >= storm_at_s * 1e6, timeout=120)
                t_start = sup.t_s
                sent = await storm(datagrams, targets, rate_hz)
                t_end = sup.t_s
                await run
                status = sup.status()
                counters = dict(vars(sup.counters))
                fleet_errors = fleet.stats.handler_errors
                fleet_finite = bool(np.isfinite(fleet.model.state.position).all()
                                    and np.isfinite(fleet.model.state.velocity).all())
                modes = [v.mode.value for v in fleet.model.vehicles]
                armed = [v.autopilot.armed for v in fleet.model.vehicles]
                vehicle_bad = sum(v.bad_packets for v in fleet.model.vehicles)
                bad_params = sum(v.counters.commands_bad_params for v in fleet.model.vehicles)
    finally:
        gcs.close()
        root.removeHandler(handler)
    log = read_runlog(tlog_path, scn)
    metrics = controller_metrics(log, scn)
    err = log.position_error                                   # (K, n), m
    after = log.t >= t_end
    return {"scn": scn, "sent": sent, "t_storm_s": (t_start, t_end), "metrics": metrics, "log": log,
            "max_err_after_storm_m": float(err[after].max()) if after.any() else math.nan,
            "max_err_during_storm_m": float(err[(log.t >= t_start) & ~after].max()),
            "final_err_m": err[-1].tolist(), "status_err_m": [s.error_m for s in status],
            "counters": counters, "fleet_handler_errors": fleet_errors, "fleet_state_finite": fleet_finite,
            "modes": modes, "armed": armed, "vehicle_bad_packets": vehicle_bad,
            "vehicle_bad_command_params": bad_params, "log_kinds": handler.kinds,
            "log_exceptions": handler.exceptions, "log_examples": handler.examples,
            "kinds": collections.Counter(k for k, _ in datagrams)}


#: what the acceptance asks of the formation error once the storm is over, m
ERR_AFTER_STORM_M = 0.05
#: the supervisor takes a follower OUT on a HEARTBEAT naming its sysid from ANY address (a CRC-valid spoofed one
#: says "not OFFBOARD"); it rejoins at the vehicle's next real HEARTBEAT, and the error of the rejoin is > 0.05 m
#: for ~3 s. Without spoofed HEARTBEATs in the storm the error after it is 0.005 m. To be fixed in the supervisor
#: (a HEARTBEAT counts only from the vehicle's learned route), not here.
SPOOFED_HEARTBEAT = "spoofed HEARTBEATs (real sysid, foreign address) take followers OUT of the formation"


def check(result: dict) -> None:
    """The robustness acceptance of the storm (shared with the benchmark): no exception logged, no log message of
    one kind twice, no handler error in the fleet, every state and metric finite, every follower still armed
    and in OFFBOARD (flown by the supervisor) at the end."""
    examples = result["log_examples"]
    repeated = {k: n for k, n in result["log_kinds"].items() if n > 1}
    assert not result["log_exceptions"], {k: examples.get(("exc",) + k[:2]) for k in result["log_exceptions"]}
    assert not repeated, {k: (n, examples[k]) for k, n in repeated.items()}
    assert result["fleet_handler_errors"] == 0
    assert result["fleet_state_finite"]
    json.dumps(result["metrics"], allow_nan=False)                 # no NaN or Infinity in metrics.json
    assert all(math.isfinite(e) for e in result["status_err_m"] + result["final_err_m"])
    assert result["modes"][1:] == ["OFFBOARD"] * (len(result["modes"]) - 1) and all(result["armed"])


def error_verdict(result: dict) -> str | None:
    """None if the formation error after the storm is within :data:`ERR_AFTER_STORM_M`, else why not."""
    err = result["max_err_after_storm_m"]
    if err <= ERR_AFTER_STORM_M:
        return None
    why = f" ({SPOOFED_HEARTBEAT}: {result['counters']['out_events']})" if result["counters"]["out_events"] else ""
    return f"formation error after the storm {err:.3f} m > {ERR_AFTER_STORM_M} m{why}"


async def test_hostile_storm_during_a_flight(tmp_path):
    async with asyncio.timeout(240):
        result = await fly_through_storm(5000, 10_000.0, tlog_path=tmp_path / "sup.tlog")
    t0, t1 = result["t_storm_s"]
    print(f"storm: {result['sent']} over formation t = {t0:.2f}..{t1:.2f} s; max error during "
          f"{result['max_err_during_storm_m']:.4f} m, after {result['max_err_after_storm_m']:.4f} m; "
          f"vehicles: {result['vehicle_bad_packets']} bad packets, {result['vehicle_bad_command_params']} bad "
          f"command parameters; supervisor: {result['counters']}; warnings: {dict(result['log_kinds'])}")
    assert result["sent"]["sent"] + result["sent"]["send_errors"] == 5000
    check(result)
    verdict = error_verdict(result)
    assert verdict is None, verdict
    assert result["counters"]["out_events"] == 0         # a spoofed HEARTBEAT takes nobody out
