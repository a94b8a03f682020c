"""Issue 11 end to end over real UDP on 127.0.0.1: each output adapter of the supervisor against the SITL profile
that accepts it, on the realistic airframe, the fleet in lockstep.

Between the fleet and the supervisor sits a pass-through relay (:class:`TapRelay`, no loss, no delay) that keeps
every datagram either way; a pymavlink parser (the peer) reads them back and checks what went on the wire: the
messages, masks, frames, units, COMMAND_INT fields and rates each autopilot expects (ArduPlane never gets mask 7
or 0, and no output but ``accel`` sends an acceleration setpoint). The same run's formation numbers (funnel
violations, max error after 5 s per follower, saturation, detections, false alarms, stalls) are printed for
``docs/autopilots.md``; the assertions are on the wire contract and on soundness (no false alarm, no stall or
over-bank, the formation flown and bounded), not on the control law's accuracy, which is the core's (issue 11:
"report the numbers whatever they are").
"""

from __future__ import annotations

import asyncio
import dataclasses
import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as M

from conftest import LOCALHOST, UdpRelay
from mavform.adapters.realisable import SLEW_TC_S
from mavform.core.gains import hand_gains
from mavform.metrics import controller_metrics
from mavform.scenario import load_scenario
from mavform.supervisor import Supervisor, SupervisorOptions, read_runlog
from sitl.fleet import Fleet, FleetOptions
from sitl.telemetry import ORIGIN_LAT_DEG, ORIGIN_LON_DEG

GAINS = hand_gains()

PROFILE_OF = {"px4-attitude": "px4", "ardupilot-attitude": "ardupilot", "ardupilot-slew": "ardupilot"}
REALISTIC = "scenarios/paper-realistic.toml"
#: the closed-loop ardupilot-slew run in lockstep, seed 1 (docs/autopilots.md §5b): measured 0 funnel violations
#: (the envelope funnel, 6 m at its end), max error after 5 s 4.07 / 4.28 / 6.73 / 3.24 m, min separation 35.0 m;
#: deterministic (lockstep). Seeds 2 and 3 are not held (UAV 3's sine fault): this pins the scenario's seed
SLEW_RUN_S = 40.0
SLEW_MAX_ERR_AFTER_5S_M = 8.0


class TapRelay(UdpRelay):
    """UDP pass-through between the fleet and the supervisor that keeps every datagram: ``down[k]`` what the
    supervisor sent vehicle k (with the fleet's sample time when it passed), ``up[k]`` what vehicle k sent."""

    def __init__(self):
        super().__init__()
        self.fleet = None
        self.down: dict[int, list] = {}     # vehicle -> (fleet time, datagram, the supervisor's last tick T)
        self.sup = None
        self.up: dict[int, list] = {}

    def to_supervisor(self, k: int, data: bytes, out) -> None:
        self.up.setdefault(k, []).append(data)
        super().to_supervisor(k, data, out)

    def to_vehicle(self, k: int, data: bytes, vehicle) -> None:
        sup_T = self.sup.machine._last_tick_T if self.sup is not None else None
        self.down.setdefault(k, []).append((self.fleet.model.time_boot_ms, data, sup_T))
        super().to_vehicle(k, data, vehicle)

    async def connect(self, fleet, sup_addr) -> None:
        self.fleet = fleet
        await super().connect(fleet.sup_ports, sup_addr)


def parse(datagrams) -> list:
    """The pymavlink peer: every message in the datagrams (MAVLink 2, CRC checked by pymavlink)."""
    mav = M.MAVLink(None)
    mav.robust_parsing = False
    out = []
    for d in datagrams:
        out += mav.parse_buffer(d) or []
    return out


async def fly(output: str, tmp_path, duration_s: float, scenario=REALISTIC, airframe="realistic",
              speedup: float = 50.0, estimator_lag_ms: float = 0.0, seed: int | None = None):
    scn = dataclasses.replace(load_scenario(scenario), duration_s=duration_s)
    if seed is not None:
        scn = dataclasses.replace(scn, seed=seed)
    relay = TapRelay()
    relay_port = await relay.open()
    opts = SupervisorOptions(base_port=0, shared_port=True, gcs_addr=(LOCALHOST, 9), set_timeout_s=1.0,
                             output=output, estimator_lag_ms=estimator_lag_ms, lockstep=True)
    try:
        async with asyncio.timeout(120):
            async with Supervisor(scn, GAINS, opts, tlog_path=tmp_path / "sup.tlog", duration_s=duration_s) as sup:
                fopts = FleetOptions(gcs_addr=(LOCALHOST, 9), gcs_base_port=0, sup_base_port=0,
                                     sup_target_base_port=relay_port, sup_single_port=True, speedup=speedup,
                                     lockstep=True, lockstep_timeout_s=2.0, autopilot=PROFILE_OF.get(output, "px4"),
                                     airframe=airframe)
                async with Fleet(scn, fopts) as fleet:
                    relay.sup = sup
                    await relay.connect(fleet, (LOCALHOST, sup.ports[0]))
                    await sup.run()
    finally:
        relay.close()
    return scn, sup, fleet, relay


def numbers(scn, sup, fleet, tmp_path) -> dict:
    """The formation numbers of a run (printed for docs/autopilots.md)."""
    designed = sup.machine.scn                       # the envelope-derived funnel of an attitude output
    met = controller_metrics(read_runlog(tmp_path / "sup.tlog", designed), designed)
    core = sup.machine.core
    onset = {f.uav: f.onset_s for f in reversed(scn.faults)}
    detect = core.detector.detect_time
    false_alarms = [i + 1 for i in range(scn.n_followers)
                    if np.isfinite(detect[i]) and detect[i] < onset.get(i + 1, np.inf)]
    delays = {i + 1: round(float(detect[i] - onset[i + 1]), 2) for i in range(scn.n_followers)
              if i + 1 in onset and np.isfinite(detect[i]) and detect[i] >= onset[i + 1]}
    out = {"violations": len(core.funnels.violations),
           "max_err_after_5s": [round(p["max_abs_err_after_5s_m"], 3) for p in met["per_uav"]],
           "saturated_s": round(sup.counters.saturated_ticks * scn.dt_s, 2),
           "detect_delay_s": delays, "false_alarms": false_alarms,
           "stalls": fleet.stats.stalls, "overbanks": fleet.stats.overbanks,
           "lockstep_timeouts": fleet.stats.lockstep_timeouts,
           "min_separation_m": round(met["min_separation_m"], 2)}
    print(f"\n{sup.machine.output}: {out}")
    return out


def _sound(scn, sup, fleet, num, *, holds: bool = True) -> None:
    """The run was sound: no error, no false alarm, no stall, lockstep held; and, for an attitude output (whose
    law and funnel come from the envelope, mavform.core.envelope), the formation held its funnel and d_s."""
    if holds:
        assert num["violations"] == 0 and num["min_separation_m"] >= scn.safe_distance_m, num
    assert sup.counters.errors == 0 and fleet.stats.handler_errors == 0
    assert num["false_alarms"] == [] and num["stalls"] == 0 and num["overbanks"] == 0
    assert num["lockstep_timeouts"] == 0                       # every sample answered: lockstep held
    assert all(math.isfinite(e) for e in num["max_err_after_5s"])


def _follower_msgs(relay, k, clock: str = "fleet"):
    """(time, message) of what reached vehicle k: the fleet's time when it passed, or (``clock="supervisor"``)
    the supervisor's last tick when it was sent."""
    return [(t if clock == "fleet" else T, m) for t, d, T in relay.down.get(k, []) for m in parse([d])]


async def test_px4_attitude_on_the_wire_and_flown_by_the_px4_profile(tmp_path):
    scn, sup, fleet, relay = await fly("px4-attitude", tmp_path, 8.0)
    num = numbers(scn, sup, fleet, tmp_path)
    _sound(scn, sup, fleet, num)
    for k in range(1, scn.n_followers + 1):
        msgs = _follower_msgs(relay, k)
        types = {m.get_type() for _, m in msgs}
        assert "SET_POSITION_TARGET_LOCAL_NED" not in types            # no acceleration setpoint, ever
        att = [(t, m) for t, m in msgs if m.get_type() == "SET_ATTITUDE_TARGET"]
        assert {m.type_mask for _, m in att} == {7}                    # body rates ignored, q + thrust used
        assert {(m.target_system, m.target_component) for _, m in att} == {(k + 1, 1)}
        for _, m in att:
            assert abs(np.linalg.norm(m.q) - 1.0) < 1e-5 and 0.0 <= m.thrust <= 1.0
            roll = math.atan2(2 * (m.q[0] * m.q[1] + m.q[2] * m.q[3]), 1 - 2 * (m.q[1] ** 2 + m.q[2] ** 2))
            assert abs(roll) <= math.radians(50.0) + 1e-6               # FW_R_LIM
        # 50 Hz: one per sample, each answering it (time_boot_ms = the sample the fleet was waiting on)
        stamps = [m.time_boot_ms for _, m in att]
        late = [(t, m.time_boot_ms) for t, m in att if t != m.time_boot_ms]
        # (before the stream is established the fleet does not wait: the warm-up's first answers come late)
        assert np.all(np.diff(stamps) == 20) and all(ms < sup.machine.T_r for _, ms in late), late
    modes = [m for _, m in _follower_msgs(relay, 1) if m.get_type() == "COMMAND_LONG"
             and m.command == M.MAV_CMD_DO_SET_MODE]
    assert [(m.param2, m.param3) for m in modes] == [(6.0, 0.0)]        # PX4 OFFBOARD
    assert all(v.mode.value == "OFFBOARD" for v in fleet.model.vehicles[1:])


async def test_px4_attitude_holds_the_papers_20_mps_start_up(tmp_path):
    """The paper's own scenario (20 m/s, 4 m/s² turn) on the realistic airframe, seed 6: with the loop's ω
    bounded by the jerk alone (ω = J / a_min = 1.42 rad/s, α 0.71) the start-up overshot, 2 violations at
    2.7-3.8 s and 6.2 m; the amplitude bound (ω² ρ0 ≤ 1.2 a_min: α 0.53) holds the funnel (docs/autopilots.md)."""
    scn, sup, fleet, relay = await fly("px4-attitude", tmp_path, 6.0, scenario=None, seed=6)
    num = numbers(scn, sup, fleet, tmp_path)
    _sound(scn, sup, fleet, num)
    assert sup.machine.design.gain_scale < 0.6
    assert max(num["max_err_after_5s"]) < 1.5, num


async def test_ardupilot_attitude_on_the_wire_and_flown_by_the_ardupilot_profile(tmp_path):
    scn, sup, fleet, relay = await fly("ardupilot-attitude", tmp_path, 8.0)
    num = numbers(scn, sup, fleet, tmp_path)
    _sound(scn, sup, fleet, num)
    leader = [m for _, m in _follower_msgs(relay, 0) if m.get_type() == "COMMAND_LONG"]
    assert {m.param2 for m in leader if m.command == M.MAV_CMD_DO_SET_MODE} == {10.0}   # AUTO: the mission
    for k in range(1, scn.n_followers + 1):
        msgs = _follower_msgs(relay, k)
        assert "SET_POSITION_TARGET_LOCAL_NED" not in {m.get_type() for _, m in msgs}
        att = [m for _, m in msgs if m.get_type() == "SET_ATTITUDE_TARGET"]
        assert {m.type_mask for m in att} == {132}                      # never 7 or 0 (yaw on the rudder)
        assert all(0.0 <= m.thrust <= 1.0 for m in att)
        modes = [m for _, m in msgs if m.get_type() == "COMMAND_LONG" and m.command == M.MAV_CMD_DO_SET_MODE]
        assert {m.param2 for m in modes} == {15.0}                      # GUIDED
        rep = [(t, m) for t, m in msgs if m.get_type() == "COMMAND_INT"]
        assert {m.command for _, m in rep} == {M.MAV_CMD_DO_REPOSITION}
        for _, m in rep:
            assert m.frame == M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT and (m.param1, m.param2, m.param3) == (-1, 0, 0)
            assert abs(m.x / 1e7 - ORIGIN_LAT_DEG) < 0.01 and abs(m.y / 1e7 - ORIGIN_LON_DEG) < 0.01
            assert 50.0 < m.z < 200.0                                  # the slot's altitude above home, m
        gaps = np.diff([t for t, _ in rep])
        assert len(rep) >= 3 and np.all(np.abs(gaps[1:] - 2000) <= 20), gaps   # one every 2 s (the first: warm-up)
        acks = [m for m in parse(relay.up.get(k, [])) if m.get_type() == "COMMAND_ACK"
                and m.command == M.MAV_CMD_DO_REPOSITION]
        # FAILED before GUIDED (ArduPlane moves the guided point only in GUIDED without the CHANGE_MODE flag)
        assert {a.result for a in acks} <= {M.MAV_RESULT_FAILED, M.MAV_RESULT_ACCEPTED}
        assert acks[-1].result == M.MAV_RESULT_ACCEPTED
        assert fleet.model.vehicles[k].att_inputs.rudder_yaw[0] == 0
    assert all(v.mode.value == "OFFBOARD" for v in fleet.model.vehicles[1:])   # GUIDED


async def test_ardupilot_slew_on_the_wire_accepted_by_the_ardupilot_profile(tmp_path):
    # the slew commands go a few a second; in lockstep each sample is answered by a SYSTEM_TIME after them
    scn, sup, fleet, relay = await fly("ardupilot-slew", tmp_path, 6.0)
    assert sup.counters.errors == 0 and fleet.stats.handler_errors == 0
    assert fleet.stats.lockstep_timeouts == 0
    for k in range(1, scn.n_followers + 1):
        msgs = _follower_msgs(relay, k)
        types = {m.get_type() for _, m in msgs}
        assert "SET_POSITION_TARGET_LOCAL_NED" not in types and "SET_ATTITUDE_TARGET" not in types
        answers = [m for _, m in msgs if m.get_type() == "SYSTEM_TIME"]
        assert answers and all(m.time_unix_usec == 0 for m in answers)        # never a clock source
        cmds = [(t, m) for t, m in msgs if m.get_type() == "COMMAND_INT"]
        assert {m.command for _, m in cmds} == {43000, 43001, 43002}
        for _, m in cmds:
            if m.command == 43002:
                assert m.param1 == 0 and 0.0 <= m.param2 < 360.0 and m.param3 > 0
            elif m.command == 43000:
                assert m.param1 == 0 and 9.0 <= m.param2 <= 22.0
            else:
                assert m.frame == 3 and m.z not in (0.0, -1.0)
        # the adapter's rate, in the supervisor's (telemetry) time: each axis at most every 200 ms
        for cmd in (43000, 43001, 43002):
            sent = [T for T, m in _follower_msgs(relay, k, "supervisor")
                    if m.get_type() == "COMMAND_INT" and m.command == cmd and T is not None]
            assert np.diff(sent).min() >= 200
        acks = [m for m in parse(relay.up.get(k, [])) if m.get_type() == "COMMAND_ACK" and m.command >= 43000]
        # never DENIED (every field as ArduPlane validates it); FAILED only before GUIDED, in the warm-up
        assert {a.result for a in acks} <= {M.MAV_RESULT_ACCEPTED, M.MAV_RESULT_FAILED}
        accepted = [a for a in acks if a.result == M.MAV_RESULT_ACCEPTED]
        assert len(accepted) >= len(cmds) // 2 and acks[-1].result == M.MAV_RESULT_ACCEPTED
    assert all(not math.isnan(v.slew.heading_rad[0]) for v in fleet.model.vehicles[1:])


@pytest.mark.parametrize("mask,axes", [(132, (True, True, True)), (198, (True, False, False))])
async def test_arduplane_over_udp_ignores_accel_and_reverts_axes_after_3_s(tmp_path, mask, axes):
    """A pymavlink peer in GUIDED: an accel-only setpoint does nothing, LOCAL_OFFSET_NED moves only the
    altitude, an attitude target holds its axes for GUIDED_TIMEOUT and then each reverts to the loiter."""
    from conftest import MavClient
    scn = load_scenario(REALISTIC)
    fopts = FleetOptions(gcs_addr=(LOCALHOST, 9), gcs_base_port=0, sup_base_port=0, sup_target_base_port=9,
                         sup_single_port=True, speedup=5.0, autopilot="ardupilot", airframe="realistic")
    async with asyncio.timeout(60):
        async with Fleet(scn, fopts) as fleet:
            client = await MavClient.open()
            try:
                addr = (LOCALHOST, fleet.gcs_ports[1])
                v = fleet.model.vehicles[1]
                await client.command(addr, 2, M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 15)
                await client.command(addr, 2, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
                await fleet.wait_time(fleet.t_s + 0.2)
                client.send(M.MAVLink_set_position_target_local_ned_message(
                    fleet.model.time_boot_ms, 2, 1, 1, 3135, 0, 0, 0, 0, 0, 0, 5.0, 5.0, -5.0, 0, 0), addr)
                alt = v.current_alt_m
                client.send(M.MAVLink_set_position_target_local_ned_message(
                    fleet.model.time_boot_ms, 2, 1, 7, 3135, 50.0, 50.0, -20.0, 0, 0, 0, 5.0, 5.0, -5.0, 0, 0),
                    addr)
                await fleet.wait_time(fleet.t_s + 0.2)
                assert v.counters.setpoints_accepted == 0 and not v.flies_setpoint(fleet.t_s)
                assert v.guided_alt_m == pytest.approx(alt + 20.0, abs=1.0) and v.guided_centre_enu is None
                q = [math.cos(0.15), math.sin(0.15), 0.0, 0.0]                 # 0.3 rad of bank
                client.send(M.MAVLink_set_attitude_target_message(fleet.model.time_boot_ms, 2, 1, mask, q,
                                                                  0, 0, 0, 0.6), addr)
                await fleet.wait_time(fleet.t_s + 0.1)
                sent = v.att_inputs.last_rpy_s[0, 0]
                assert tuple(np.isfinite(v.attitude_targets(fleet.t_s, 0.0))) == axes
                await fleet.wait_time(sent + 2.8)
                assert tuple(np.isfinite(v.attitude_targets(fleet.t_s, 0.0))) == axes
                await fleet.wait_time(sent + 3.1)
                assert not np.isfinite(v.attitude_targets(fleet.t_s, 0.0)).any()     # back on the guided loiter
                assert v.mode.value == "OFFBOARD"                               # still GUIDED
            finally:
                client.close()


async def test_ardupilot_slew_flies_the_formation_with_the_ardupilot_profile_in_lockstep(tmp_path):
    """Issue 11's closed loop for the coarsest output, in lockstep (each sample answered by a SYSTEM_TIME):
    43002 / 43000 / 43001 at ≤ 5/s per axis, the heading flown through the bank (guidedHeading P), the speed
    and altitude through the SITL's TECS (sitl/tecs.py) on the adapter's references, the law and funnel from
    this output's envelope (mavform.adapters.realisable.SlewRealisable), f̂ compensated across the path only.
    The Section 5 faults and wind, seed 1: sound (no false alarm, every fault detected, no stall), the
    envelope funnel and d_s held, the errors bounded; on seeds 2-3 the funnel is not held (docs/autopilots.md
    §5b)."""
    scn, sup, fleet, relay = await fly("ardupilot-slew", tmp_path, SLEW_RUN_S)
    num = numbers(scn, sup, fleet, tmp_path)
    _sound(scn, sup, fleet, num)
    assert sup.machine.design is not None and sup.machine.design.attitude_tc_s == SLEW_TC_S
    assert max(num["max_err_after_5s"]) <= SLEW_MAX_ERR_AFTER_5S_M
    assert sorted(num["detect_delay_s"]) == sorted({f.uav for f in scn.faults})     # every fault detected
    for k in range(1, scn.n_followers + 1):
        v = fleet.model.vehicles[k]
        acks = [m for m in parse(relay.up.get(k, [])) if m.get_type() == "COMMAND_ACK" and m.command >= 43000]
        in_guided = [a for a in acks[next(i for i, a in enumerate(acks) if a.result == M.MAV_RESULT_ACCEPTED):]]
        assert {a.result for a in in_guided} == {M.MAV_RESULT_ACCEPTED}          # every one once in GUIDED
        assert {a.command for a in in_guided} == {43000, 43001, 43002}           # all three axes flown
        assert v.tecs is not None and math.isfinite(v.tecs.v_dem) and math.isfinite(v.tecs.h_dem)
        assert not math.isnan(v.slew.airspeed_mps[0]) and not math.isnan(v.slew.altitude_m[0])
