"""MAVLink 2 signing over real UDP on 127.0.0.1: the in-process lockstep fleet and the supervisor share a key; an
attacker on the network sends 1000 forged, unsigned, wrongly signed, randomly signed, replayed and stale commands
and setpoints to the vehicles' ports (both links) during a short flight. None may take effect, and the signed
formation must still meet the Section 5 numbers.

"Took effect" is read from the vehicles themselves: every setpoint a vehicle applies and every command, mode
change and parameter write it handles is recorded (a tap on its handlers), and compared with what the supervisor
really sent (a tap on its ``sendto``): a forged setpoint has a foreign source or an out-of-envelope value, a
replayed one answers a sample a second time; a handled command must be a genuine packet, handled once.
"""

from __future__ import annotations

import asyncio
import dataclasses
import os
import socket

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as M

from mavform import keyfile
from mavform.core.gains import hand_gains
from mavform.link import signing, wire
from mavform.link.signing import Reason, SigningState, resign
from mavform.metrics import controller_metrics
from mavform.scenario import load_scenario
from mavform.supervisor import Supervisor, SupervisorOptions, read_runlog
from mavform.supervisor.state import SupervisorError
from sitl.autopilot import Mode
from sitl.fleet import Fleet, FleetOptions
from sitl.telemetry import Link
from sitl.vehicle import ParamChanged, Vehicle

GAINS = hand_gains()
HOST = "127.0.0.1"
FORGED = 1000
FORGED_AT_SUPERVISOR = 200
FORGED_ACCEL_NED = (20.0, 15.0, 0.0)        # 25 m/s², a value the supervisor never sends
POSCTL = 3                                   # PX4 main mode: the supervisor never commands it


def _tap_vehicles(monkeypatch):
    """Record what every vehicle applies: setpoints (sysid, src, T, accel) and handled commands (sysid, raw)."""
    applied, handled = [], []
    orig_sp = Vehicle._on_setpoint

    def on_setpoint(self, msg, link, addr, now, out):
        before = self.counters.setpoints_accepted
        orig_sp(self, msg, link, addr, now, out)
        if self.counters.setpoints_accepted != before:
            src = msg.src_system if isinstance(msg, wire.SetpointFields) else msg.get_srcSystem()
            applied.append((self.sysid, src, msg.time_boot_ms, (msg.afx, msg.afy, msg.afz)))

    monkeypatch.setattr(Vehicle, "_on_setpoint", on_setpoint)
    monkeypatch.setitem(Vehicle._HANDLERS, "SET_POSITION_TARGET_LOCAL_NED", on_setpoint)
    for mtype in ("COMMAND_LONG", "COMMAND_INT", "SET_MODE", "PARAM_SET"):
        orig = Vehicle._HANDLERS[mtype]

        def handler(self, msg, link, addr, now, out, orig=orig):
            handled.append((self.sysid, bytes(msg.get_msgbuf())))
            orig(self, msg, link, addr, now, out)
        monkeypatch.setitem(Vehicle._HANDLERS, mtype, handler)
    return applied, handled


def _tap_supervisor(sup):
    """Every packet the supervisor sends to a vehicle: {sysid: [raw, ...]} in order."""
    sent: dict[int, list[bytes]] = {}
    for ep in sup.endpoints:
        orig = ep.sendto

        def sendto(data, addr, orig=orig):
            for msgid, _src, _payload, raw in wire.split(data)[0]:
                if msgid in (M.MAVLINK_MSG_ID_COMMAND_LONG, wire.ID_SET_POSITION_TARGET_LOCAL_NED):
                    target = raw[wire.HEADER_V2 + (30 if msgid == M.MAVLINK_MSG_ID_COMMAND_LONG else 51)]
                    sent.setdefault(target, []).append(raw)
            return orig(data, addr)
        ep.sendto = sendto
    return sent


def _forged_messages(target: int, t_ms: int):
    """What an attacker asks of follower ``target``: each message with its crc_extra."""
    setpoint = M.MAVLink_set_position_target_local_ned_message(
        t_ms, target, 1, wire.FRAME_LOCAL_NED, wire.ACCEL_ONLY_TYPE_MASK, 0, 0, 0, 0, 0, 0, *FORGED_ACCEL_NED, 0, 0)
    return [
        setpoint,
        M.MAVLink_command_long_message(target, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 21196, 0, 0, 0, 0, 0),
        M.MAVLink_command_long_message(target, 1, M.MAV_CMD_DO_SET_MODE, 0,
                                       M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, POSCTL, 0, 0, 0, 0, 0),
        M.MAVLink_set_mode_message(target, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, POSCTL << 16),
        M.MAVLink_param_set_message(target, 1, b"SIM_FLT_AX", 2.0, M.MAV_PARAM_TYPE_REAL32),
        M.MAVLink_command_long_message(target, 1, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                       M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, -1, 0, 0, 0, 0, 0),
    ]


class Attacker:
    """Makes forged packets of every kind, in turn."""

    def __init__(self, key: bytes, captured: dict):
        self.key, self.captured = key, captured
        self.i = 0
        self.kinds: dict[str, int] = {}

    def packet(self, target: int, t_ms: int) -> bytes:
        i = self.i
        self.i += 1
        msgs = _forged_messages(target, t_ms)
        msg = msgs[i % len(msgs)]
        src = (66, 1) if (i // len(msgs)) % 2 else (200, 191)            # a foreign sysid, or the supervisor's
        unsigned = msg.pack(M.MAVLink(None, *src))
        kind = ("unsigned", "wrong_key", "random_signature", "replay", "stale")[(i // 12) % 5]
        self.kinds[kind] = self.kinds.get(kind, 0) + 1
        if kind == "unsigned":
            return unsigned
        if kind == "wrong_key":
            return resign(unsigned, msg.crc_extra, SigningState(os.urandom(32), 0, signing.timestamp_of_unix_s(2e9)))
        if kind == "random_signature":
            return resign(unsigned, msg.crc_extra, SigningState(os.urandom(32)))[:-13] + os.urandom(13)
        if kind == "stale":
            # the real key, two minutes old, on a stream the vehicle never saw (a capture from an earlier session)
            old = SigningState(self.key, 0, signing.timestamp_of_unix_s(__import__("time").time() - 120))
            return resign(msg.pack(M.MAVLink(None, 255, 190)), msg.crc_extra, old)
        pool = self.captured.get(target) or [p for ps in self.captured.values() for p in ps]
        return pool[(i * 7919) % max(1, len(pool) - 1)]           # a genuine signed packet, already delivered


async def test_forged_packets_take_no_effect_and_the_signed_formation_flies(tmp_path, monkeypatch):
    key_path = keyfile.generate_key(tmp_path / "fleet.key")
    assert (key_path.stat().st_mode & 0o777) == 0o600 and len(key_path.read_bytes()) == 32
    key = keyfile.load_key(key_path)
    scn = dataclasses.replace(load_scenario(), duration_s=10.0)
    applied, handled = _tap_vehicles(monkeypatch)
    opts = SupervisorOptions(base_port=0, shared_port=True, gcs_addr=(HOST, 9), set_timeout_s=0.1)
    attack = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    async with asyncio.timeout(60):
        async with Supervisor(scn, GAINS, opts, tlog_path=tmp_path / "sup.tlog", duration_s=scn.duration_s,
                              signing_key=key_path) as sup:
            sent = _tap_supervisor(sup)
            fopts = FleetOptions(gcs_addr=(HOST, 9), gcs_base_port=0, sup_base_port=0,
                                 sup_target_base_port=sup.ports[0], sup_single_port=True, speedup=50.0,
                                 lockstep=True, lockstep_timeout_s=0.25, signing_key=str(key_path))
            async with Fleet(scn, fopts) as fleet:
                run = asyncio.create_task(sup.run())
                vehicles = fleet.model.vehicles
                attacker = Attacker(key, sent)
                t, n_sup = 2.5, 0
                while attacker.i < FORGED:
                    await fleet.wait_time(t)
                    for j in range(25):
                        k = 1 + (attacker.i % (len(vehicles) - 1))
                        ports = fleet.sup_ports if attacker.i % 2 else fleet.gcs_ports
                        attack.sendto(attacker.packet(k + 1, fleet.model.time_boot_ms), (HOST, ports[k]))
                    if n_sup < FORGED_AT_SUPERVISOR:       # and forged telemetry at the supervisor
                        for _ in range(10):
                            lpn = M.MAVLink_local_position_ned_message(fleet.model.time_boot_ms, 500.0, 0, -50, 0, 0, 0)
                            pkt = lpn.pack(M.MAVLink(None, 2 + n_sup % 4, 1))
                            if n_sup % 2:
                                pkt = resign(pkt, lpn.crc_extra, SigningState(os.urandom(32)))
                            attack.sendto(pkt, (HOST, sup.ports[0]))
                            n_sup += 1
                    t += 0.15
                await run
                # still flying the formation, nothing changed by the attacker
                for v in vehicles[1:]:
                    assert v.autopilot.armed and v.mode is Mode.OFFBOARD, (v.sysid, v.mode)
                    assert v.params["SIM_FLT_AX"] != 2.0          # (the scenario schedules its own fault)
                    assert not [e for e in v.events if isinstance(e, ParamChanged)]
                    assert v.streams[Link.SUPERVISOR][M.MAVLINK_MSG_ID_LOCAL_POSITION_NED].interval_ms == 20.0
                refused = {r: sum(v.counters.signing_refused[r] for v in vehicles) for r in Reason}
                sup_counters = sup.counters
    attack.close()
    assert attacker.i == FORGED and set(attacker.kinds) == {"unsigned", "wrong_key", "random_signature",
                                                             "replay", "stale"}
    # every forged packet was refused, by kind
    assert sum(refused.values()) == FORGED, refused
    assert refused[Reason.UNSIGNED] == attacker.kinds["unsigned"]
    assert refused[Reason.BAD_SIGNATURE] == attacker.kinds["wrong_key"] + attacker.kinds["random_signature"]
    assert refused[Reason.REPLAY] == attacker.kinds["replay"] and refused[Reason.STALE] == attacker.kinds["stale"]
    # and none took effect
    assert {src for _, src, _, _ in applied} == {200}
    assert not [a for *_, a in applied if np.allclose(a, FORGED_ACCEL_NED)]
    answered = [(sysid, T) for sysid, _, T, _ in applied]
    assert len(answered) == len(set(answered)), "a replayed setpoint was applied twice"
    genuine = {raw for raws in sent.values() for raw in raws}
    assert handled and all(raw in genuine for _, raw in handled)
    assert len(handled) == len({raw for _, raw in handled})
    # the supervisor refused the forged telemetry and said so
    assert sup_counters.refused_unsigned + sup_counters.refused_bad_signature == FORGED_AT_SUPERVISOR
    assert sup_counters.samples_invalid == 0 and sup_counters.errors == 0
    assert any("unsigned/badsig/replay/stale" in text for _, text in sup.events)      # at 1 Hz, or at close
    # the signed formation meets the Section 5 numbers
    metrics = controller_metrics(read_runlog(tmp_path / "sup.tlog", scn), scn)
    assert all(u["max_abs_err_after_5s_m"] < 0.5 for u in metrics["per_uav"]), metrics["per_uav"]
    assert metrics["funnel_violations"] == 0
    # the timestamp survives: saved next to the key, and a restart starts after it
    saved = keyfile.read_timestamp(key_path)
    assert saved > 0 and keyfile.start_timestamp(key_path, unix_s=0.0) == saved + signing.TICKS_PER_S


@pytest.mark.parametrize("fleet_key", [None, "other"])
async def test_a_supervisor_whose_key_the_fleet_does_not_share_says_why_nothing_was_heard(tmp_path, fleet_key):
    """Every packet refused by signing: the error names the refusals and the remedy, not "is the fleet
    running?" (it was, 3175 packets were heard and refused in 30 s)."""
    key_path = keyfile.generate_key(tmp_path / "sup.key")
    fleet_key_path = None if fleet_key is None else str(keyfile.generate_key(tmp_path / "fleet.key"))
    scn = load_scenario()
    opts = SupervisorOptions(base_port=0, shared_port=True, gcs_addr=(HOST, 9), discover_timeout_s=1.5)
    async with asyncio.timeout(30):
        async with Supervisor(scn, GAINS, opts, tlog_path=tmp_path / "sup.tlog", signing_key=key_path) as sup:
            fopts = FleetOptions(gcs_addr=(HOST, 9), gcs_base_port=0, sup_base_port=0,
                                 sup_target_base_port=sup.ports[0], sup_single_port=True, speedup=5.0,
                                 signing_key=fleet_key_path)
            async with Fleet(scn, fopts):
                with pytest.raises(SupervisorError) as err:
                    await sup.run()
    text = str(err.value)
    assert "no HEARTBEAT within 1.5 s" in text and "is the fleet running" not in text
    if fleet_key is None:
        assert "unsigned packets refused" in text and "--signing-key" in text
    else:
        assert "signed with another key" in text and "same --signing-key" in text
