"""The SITL fleet on real UDP sockets (127.0.0.1, ephemeral ports), issue 4."""

from __future__ import annotations

import asyncio
import math
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from mavform.link.codec import accel_setpoint
from mavform.link.modes import px4_custom_mode
from mavform.link.params import ParamEncoding, decode_param
from sitl.autopilot import CUSTOM_MODE, Mode

M = mavlink
EXPECTED_RATES_HZ = {
    "supervisor": {"HEARTBEAT": 1, "LOCAL_POSITION_NED": 50, "POSITION_TARGET_LOCAL_NED": 50,
                   "GLOBAL_POSITION_INT": 10, "ATTITUDE": 10, "SYS_STATUS": 1, "GPS_RAW_INT": 1, "VFR_HUD": 4},
    "gcs": {"HEARTBEAT": 1, "LOCAL_POSITION_NED": 10, "POSITION_TARGET_LOCAL_NED": 10,
            "GLOBAL_POSITION_INT": 10, "ATTITUDE": 10, "SYS_STATUS": 1, "GPS_RAW_INT": 1, "VFR_HUD": 4},
}
OFFBOARD = px4_custom_mode(6)


def isclose32(a: float, b: float) -> bool:
    """Equal up to the float32 rounding of the wire."""
    return math.isclose(a, b, rel_tol=1e-6, abs_tol=1e-6)


def _rate_hz(recs, window_ms):
    """Messages per simulated second over [window_ms[0], window_ms[1]) by their datagram's sample time."""
    t0, t1 = window_ms
    n = sum(1 for r in recs if t0 <= r.t_ms < t1)
    return n / ((t1 - t0) / 1000.0)


async def test_every_sysid_heartbeat_and_rates(fleet_env):
    async with asyncio.timeout(60), fleet_env(speedup=8.0) as env:
        await env.fleet.wait_time(5.5)
        n = len(env.fleet.model)
        for client in (env.sup, env.gcs):           # everything sent up to 5.5 s has been read (a loaded machine)
            for sysid in range(1, n + 1):
                await client.wait_for(lambda r, s=sysid: r.type == "LOCAL_POSITION_NED" and r.sysid == s
                                      and r.msg.time_boot_ms >= 5500, timeout=30)
        for client, name in ((env.sup, "supervisor"), (env.gcs, "gcs")):
            assert client.sysids() == set(range(1, n + 1))
            for sysid in range(1, n + 1):
                hb = client.of("HEARTBEAT", sysid)[-1].msg
                assert hb.type == M.MAV_TYPE_FIXED_WING and hb.autopilot == M.MAV_AUTOPILOT_PX4
                assert hb.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
                assert not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
                assert hb.system_status == M.MAV_STATE_STANDBY
                assert hb.custom_mode == CUSTOM_MODE[Mode.MISSION if sysid == 1 else Mode.POSCTL]
                assert hb.get_srcComponent() == 1
                for type_, rate in EXPECTED_RATES_HZ[name].items():
                    measured = _rate_hz(client.of(type_, sysid), (500, 5500))
                    assert measured == pytest.approx(rate, rel=0.1), (name, sysid, type_, measured)
                stamps = [r.msg.time_boot_ms for r in client.of("LOCAL_POSITION_NED", sysid)]
                assert stamps == sorted(stamps) and all(s % 20 == 0 for s in stamps)
        # arming: armed flag and ACTIVE
        ack = await env.sup.command(env.sup_addr(2), 2, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        assert ack.result == M.MAV_RESULT_ACCEPTED
        start = len(env.sup.messages)
        rec = await env.sup.wait_for(lambda r: r.type == "HEARTBEAT" and r.sysid == 2, 5, start)
        assert rec.msg.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED and rec.msg.system_status == M.MAV_STATE_ACTIVE


async def test_services_on_the_gcs_link(fleet_env):
    async with asyncio.timeout(20), fleet_env(speedup=4.0) as env:
        await env.fleet.wait_time(0.1)
        addr = env.gcs_addr(3)
        ack = await env.gcs.command(addr, 3, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        assert ack.result == M.MAV_RESULT_ACCEPTED
        av = (await env.gcs.wait_for(lambda r: r.type == "AUTOPILOT_VERSION" and r.sysid == 3)).msg
        for cap in (M.MAV_PROTOCOL_CAPABILITY_MAVLINK2, M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED,
                    M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT, M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT,
                    M.MAV_PROTOCOL_CAPABILITY_MISSION_INT):
            assert av.capabilities & cap
        ack = await env.gcs.command(addr, 3, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION)
        assert ack.result == M.MAV_RESULT_ACCEPTED
        await env.gcs.wait_for(lambda r: r.type == "HOME_POSITION" and r.sysid == 3)
        ack = await env.gcs.command(addr, 3, M.MAV_CMD_DO_FLIGHTTERMINATION, 1)
        assert ack.result == M.MAV_RESULT_UNSUPPORTED
        start = len(env.gcs.messages)
        env.gcs.send(M.MAVLink_mission_request_list_message(3, 1, 0), addr)
        mc = (await env.gcs.wait_for(lambda r: r.type == "MISSION_COUNT" and r.sysid == 3, 5, start)).msg
        assert mc.count == 0
        # SET_MESSAGE_INTERVAL: ATTITUDE at 2 Hz on the GCS link
        ack = await env.gcs.command(addr, 3, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, 500000)
        assert ack.result == M.MAV_RESULT_ACCEPTED
        t0 = env.fleet.t_s
        await env.fleet.wait_time(t0 + 3.2)
        lo = int(t0 * 1000) + 100
        assert _rate_hz(env.gcs.of("ATTITUDE", 3), (lo, lo + 3000)) == pytest.approx(2.0, rel=0.1)


async def test_parameter_list_complete_and_consistent(fleet_env):
    async with asyncio.timeout(20), fleet_env(speedup=4.0) as env:
        await env.fleet.wait_time(0.1)
        for sysid in (1, 2):
            start = len(env.gcs.messages)
            env.gcs.send(M.MAVLink_param_request_list_message(sysid, 1), env.gcs_addr(sysid))
            first = await env.gcs.wait_for(lambda r: r.type == "PARAM_VALUE" and r.sysid == sysid, 5, start)
            count = first.msg.param_count
            await env.gcs.wait_for(lambda r: r.type == "PARAM_VALUE" and r.sysid == sysid
                                   and r.msg.param_index == count - 1, 5, start)
            values = [r.msg for r in env.gcs.messages[start:] if r.type == "PARAM_VALUE" and r.sysid == sysid]
            assert {v.param_count for v in values} == {count}
            assert sorted(v.param_index for v in values) == list(range(count))
            names = {v.param_id: v for v in values}
            for name in ("SIM_FLT_AX", "SIM_FLT_AY", "SIM_FLT_AZ", "SIM_FLT_DELTA", "SIM_FLT_SHAPE",
                         "SIM_FLT_FREQ", "SIM_FLT_START", "SIM_DIST_MAX", "SIM_DIST_SEED", "COM_OF_LOSS_T",
                         "MAV_SYS_ID"):
                assert name in names
            # PX4 sends integer parameters bytewise in the float field (MAV_PARAM_TYPE_INT32)
            assert decode_param(names["MAV_SYS_ID"].param_value, True, ParamEncoding.BYTEWISE) == sysid
            assert names["COM_OF_LOSS_T"].param_value == 1.0
            assert names["SIM_DIST_MAX"].param_value == pytest.approx(0.0 if sysid == 1 else 0.6)
            # read by index and by name agree with the list
            start = len(env.gcs.messages)
            env.gcs.send(M.MAVLink_param_request_read_message(sysid, 1, b"", 3), env.gcs_addr(sysid))
            env.gcs.send(M.MAVLink_param_request_read_message(sysid, 1, b"SIM_FLT_DELTA", -1), env.gcs_addr(sysid))
            by_index = await env.gcs.wait_for(lambda r: r.type == "PARAM_VALUE" and r.msg.param_index == 3,
                                              5, start)
            by_name = await env.gcs.wait_for(lambda r: r.type == "PARAM_VALUE"
                                             and r.msg.param_id == "SIM_FLT_DELTA", 5, start)
            assert by_index.msg.param_id == [v.param_id for v in values if v.param_index == 3][0]
            assert by_name.msg.param_index == names["SIM_FLT_DELTA"].param_index
        # out of range: refused, answered with the value in force
        start = len(env.gcs.messages)
        env.gcs.send(M.MAVLink_param_set_message(2, 1, b"SIM_FLT_DELTA", 1.5, M.MAV_PARAM_TYPE_REAL32),
                     env.gcs_addr(2))
        pv = await env.gcs.wait_for(lambda r: r.type == "PARAM_VALUE" and r.sysid == 2, 5, start)
        assert pv.msg.param_id == "SIM_FLT_DELTA" and pv.msg.param_value == 0.0
        await env.gcs.wait_for(lambda r: r.type == "STATUSTEXT" and r.sysid == 2 and "refused" in r.msg.text,
                               5, start)


def _arm_all(client, env, n):
    for sysid in range(1, n + 1):
        client.send(M.MAVLink_command_long_message(sysid, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0,
                                                   0, 0), env.sup_addr(sysid))


async def test_param_set_fault_changes_that_vehicles_motion(fleet_env, scenario):
    """Deterministic in lockstep: arm at 0.2 s, SIM_FLT_AZ=-6 on sysid 3 at 0.5 s; compare with the pure model."""
    from sitl.fleet_model import FleetModel

    env_box = {}

    def respond(rec):
        if rec.type != "LOCAL_POSITION_NED":
            return None
        t = rec.msg.time_boot_ms
        env = env_box["env"]
        if rec.sysid == 2 and t == 200:
            _arm_all(env.sup, env, 5)
        if rec.sysid == 2 and t == 500:
            env.sup.send(M.MAVLink_param_set_message(3, 1, b"SIM_FLT_AZ", -6.0, M.MAV_PARAM_TYPE_REAL32),
                         env.sup_addr(3))
        return [accel_setpoint(rec.sysid, t, (0.0, 0.0, 0.0))] if rec.sysid > 1 else None

    async with asyncio.timeout(30), fleet_env(responder=respond, lockstep=True, lockstep_wait_all=True) as env:
        env_box["env"] = env
        await env.fleet.wait_time(2.6)
        assert env.fleet.stats.lockstep_timeouts == 0
        wire = {s: [r.msg for r in env.sup.of("LOCAL_POSITION_NED", s) if r.msg.time_boot_ms == 2500][0]
                for s in (3, 4)}
        assert env.fleet.model.vehicles[2].params["SIM_FLT_AZ"] == -6.0

    twin = FleetModel(scenario)          # the same run without the fault
    for k in range(126):
        twin.begin_sample()
        if k == 10:
            for v in twin.vehicles:
                v.autopilot.armed = True
        if k < 125:
            twin.advance()
    ned = lambda i: (twin.state.position[i, 1], twin.state.position[i, 0], -twin.state.position[i, 2])
    assert all(isclose32(a, b) for a, b in zip((wire[4].x, wire[4].y, wire[4].z), ned(3)))
    assert ned(2)[2] - wire[3].z > 3.0          # the faulty vehicle (sysid 3) climbed: z down is smaller


async def test_setpoint_applied_echoed_and_bad_ones_refused(fleet_env, accel_responder):
    accel = {"value": (1.0, -0.5, -2.0)}
    resp = accel_responder(lambda rec: accel["value"], sysids={2})
    async with asyncio.timeout(30), fleet_env(responder=resp, lockstep=True, lockstep_timeout_s=0.2) as env:
        addr = env.sup_addr(2)
        env.sup.send(M.MAVLink_param_set_message(2, 1, b"SIM_DIST_MAX", 0.0, M.MAV_PARAM_TYPE_REAL32), addr)
        await env.fleet.wait_time(1.2)
        ack = await env.sup.command(addr, 2, M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 6, 0)
        assert ack.result == M.MAV_RESULT_ACCEPTED
        ack = await env.sup.command(addr, 2, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        assert ack.result == M.MAV_RESULT_ACCEPTED
        t_arm = env.fleet.t_s
        await env.fleet.wait_time(t_arm + 1.5)
        lp = {r.msg.time_boot_ms: r.msg for r in env.sup.of("LOCAL_POSITION_NED", 2)}
        pt = {r.msg.time_boot_ms: r.msg for r in env.sup.of("POSITION_TARGET_LOCAL_NED", 2)}
        t0 = int(round(t_arm * 1000)) + 100
        t1 = t0 + 1000
        # echoed with the same time_boot_ms as the sample, frame/mask of the contract
        assert set(lp) == set(pt)
        echo = pt[t1]
        assert echo.coordinate_frame == 1 and echo.type_mask == 3135
        assert all(isclose32(a, b) for a, b in zip((echo.afx, echo.afy, echo.afz), accel["value"]))
        # applied: inside the envelope the airframe produces u exactly (a double integrator)
        dv = np.array([lp[t1].vx - lp[t0].vx, lp[t1].vy - lp[t0].vy, lp[t1].vz - lp[t0].vz])
        np.testing.assert_allclose(dv, accel["value"], atol=2e-3)

        # wrong mask, wrong frame, NaN: each refused whole, counted, said, and the setpoint in force unchanged
        vehicle = env.fleet.model.vehicles[1]
        bad = []
        m1 = accel_setpoint(2, 0, (5.0, 5.0, 5.0)); m1.type_mask = 0b110111111000; bad.append(m1)
        m2 = accel_setpoint(2, 0, (5.0, 5.0, 5.0)); m2.coordinate_frame = M.MAV_FRAME_BODY_NED; bad.append(m2)
        bad.append(accel_setpoint(2, 0, (math.nan, 0.0, 0.0)))
        start = len(env.sup.messages)
        for m in bad:
            env.sup.send(m, addr)
        for word in ("type_mask", "frame", "non-finite"):
            await env.sup.wait_for(lambda r: r.type == "STATUSTEXT" and r.sysid == 2 and word in r.msg.text,
                                   5, start)
        assert [vehicle.counters.refused[k] for k in vehicle.counters.refused] == [1, 1, 1]
        t_now = env.fleet.t_s
        await env.fleet.wait_time(t_now + 0.1)
        last = env.sup.of("POSITION_TARGET_LOCAL_NED", 2)[-1].msg
        assert all(isclose32(a, b) for a, b in zip((last.afx, last.afy, last.afz), accel["value"]))


async def test_offboard_entry_rules_and_loss_failsafe(fleet_env):
    state = {"stream": set(), "every": 1}

    def respond(rec):
        if rec.type == "LOCAL_POSITION_NED" and rec.sysid in state["stream"]:
            if (rec.msg.time_boot_ms // 20) % state["every"] == 0:
                return [accel_setpoint(rec.sysid, rec.msg.time_boot_ms, (0.0, 0.0, 0.0))]
        return None

    async with asyncio.timeout(40), fleet_env(responder=respond, lockstep=True, lockstep_timeout_s=0.03) as env:
        await env.fleet.wait_time(0.2)
        sup = env.sup
        # no setpoints: refused, and said
        start = len(sup.messages)
        ack = await sup.command(env.sup_addr(2), 2, M.MAV_CMD_DO_SET_MODE, 1, 6, 0)
        assert ack.result == M.MAV_RESULT_TEMPORARILY_REJECTED
        await sup.wait_for(lambda r: r.type == "STATUSTEXT" and r.sysid == 2, 5, start)
        # a 1 Hz stream (< 2 Hz) for 2.5 s: still refused
        state["every"] = 50
        state["stream"] = {2, 3}
        t = env.fleet.t_s
        await env.fleet.wait_time(t + 2.5)
        ack = await sup.command(env.sup_addr(2), 2, M.MAV_CMD_DO_SET_MODE, 1, 6, 0)
        assert ack.result == M.MAV_RESULT_TEMPORARILY_REJECTED
        # 50 Hz for 0.5 s: refused; after >= 1 s: accepted (SET_MODE for sysid 3 too)
        state["every"] = 1
        t = env.fleet.t_s
        await env.fleet.wait_time(t + 0.5)
        ack = await sup.command(env.sup_addr(2), 2, M.MAV_CMD_DO_SET_MODE, 1, 6, 0)
        assert ack.result == M.MAV_RESULT_TEMPORARILY_REJECTED
        await env.fleet.wait_time(t + 1.1)
        ack = await sup.command(env.sup_addr(2), 2, M.MAV_CMD_DO_SET_MODE, 1, 6, 0)
        assert ack.result == M.MAV_RESULT_ACCEPTED
        start = len(sup.messages)
        sup.send(M.MAVLink_set_mode_message(3, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, OFFBOARD), env.sup_addr(3))
        ack = (await sup.wait_for(lambda r: r.type == "COMMAND_ACK" and r.sysid == 3, 5, start)).msg
        assert ack.result == M.MAV_RESULT_ACCEPTED
        for sysid in (2, 3):
            ack = await sup.command(env.sup_addr(sysid), sysid, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
            assert ack.result == M.MAV_RESULT_ACCEPTED
        start = len(sup.messages)
        hb = await sup.wait_for(lambda r: r.type == "HEARTBEAT" and r.sysid == 2, 5, start)
        assert hb.msg.custom_mode == OFFBOARD and hb.msg.system_status == M.MAV_STATE_ACTIVE
        # setpoint loss on sysid 2 only
        await env.fleet.wait_time(env.fleet.t_s + 0.3)
        state["stream"] = {3}
        start = len(sup.messages)
        failsafe = await sup.wait_for(lambda r: r.type == "HEARTBEAT" and r.sysid == 2
                                      and r.msg.custom_mode == CUSTOM_MODE[Mode.LOITER], 10, start)
        assert failsafe.msg.system_status == M.MAV_STATE_CRITICAL
        last_sp_ms = env.fleet.model.vehicles[1].setpoint_time_boot_ms
        delay_s = (failsafe.t_ms - last_sp_ms) / 1000.0
        assert 1.0 <= delay_s <= 1.2, delay_s
        assert any(r.type == "STATUSTEXT" and r.sysid == 2 and "lost" in r.msg.text for r in sup.messages[start:])
        # sysid 3 still in OFFBOARD
        await env.fleet.wait_time(env.fleet.t_s + 1.1)
        assert sup.of("HEARTBEAT", 3)[-1].msg.custom_mode == OFFBOARD


def _lockstep_run_factory(fleet_env):
    async def run():
        def respond(rec):
            if rec.type != "LOCAL_POSITION_NED":
                return None
            t, s, m = rec.msg.time_boot_ms, rec.sysid, rec.msg
            out = []
            if t == 100 and s == 2:
                _arm_all(env_box["env"].sup, env_box["env"], 5)
            if t == 1200 and s > 1:
                out.append(M.MAVLink_set_mode_message(s, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, OFFBOARD))
            if s > 1:  # a damped-speed law from the telemetry itself (float32 on the wire)
                out.append(accel_setpoint(s, t, (-0.3 * (m.vx - 20.0), -0.3 * m.vy, -0.5 * m.vz)))
            return out
        env_box = {}
        async with asyncio.timeout(30), fleet_env(responder=respond, lockstep=True, lockstep_wait_all=True) as env:
            env_box["env"] = env
            await env.fleet.wait_time(3.0)
            assert env.fleet.stats.lockstep_timeouts == 0
            return [(r.sysid, r.msg.get_msgbuf()[10:]) for r in env.sup.messages
                    if r.type in ("LOCAL_POSITION_NED", "POSITION_TARGET_LOCAL_NED", "HEARTBEAT")
                    and r.t_ms < 3000]
    return run


async def test_lockstep_same_seed_same_telemetry_twice(fleet_env):
    run = _lockstep_run_factory(fleet_env)
    first = await run()
    second = await run()
    per = lambda recs, s: [p for q, p in recs if q == s]
    for sysid in range(1, 6):
        assert per(first, sysid) == per(second, sysid)
        assert len(per(first, sysid)) >= 2 * 150
    # the run actually moved (armed at 0.1 s) and entered OFFBOARD
    assert per(first, 2)[0] != per(first, 2)[-1]


async def test_a_lockstep_fleet_whose_supervisor_left_waits_once_then_paces(fleet_env):
    """The responder streams setpoints until 2.0 s and then goes (a supervisor that stopped): the fleet waits
    for one sample, times out once, and then paces at its speedup with its HEARTBEATs. Before, every step
    waited the whole timeout until the stream was 0.5 s of simulation time old: 25 timeouts (25 s of wall at
    the default 1 s, the fleet's HEARTBEATs gone meanwhile), and every further step in OFFBOARD too."""
    def respond(rec):
        if rec.type != "LOCAL_POSITION_NED" or rec.sysid == 1 or rec.msg.time_boot_ms >= 2000:
            return None
        return [accel_setpoint(rec.sysid, rec.msg.time_boot_ms, (0.0, 0.0, 0.0))]
    async with asyncio.timeout(60), fleet_env(responder=respond, lockstep=True, lockstep_timeout_s=0.2,
                                              speedup=10.0) as env:
        await env.fleet.wait_time(1.9)
        assert env.fleet.model.lockstep_waiting() == [1, 2, 3, 4]      # all four streaming: waited for
        assert env.fleet.stats.lockstep_timeouts == 0
        await env.fleet.wait_time(5.5)
        assert env.fleet.stats.lockstep_timeouts == 1
        assert env.fleet.model.lockstep_waiting() == []
        beats = [r.t_ms for r in env.sup.of("HEARTBEAT", 2) if r.t_ms > 2000]
        assert len(beats) >= 2


async def test_paced_fleet_time_is_the_last_sample_sent(fleet_env):
    """Paced (real time .. speedup 4) the sample is computed ahead of its tick, but the fleet's time is the last
    sample actually sent: its telemetry is already on the wire, and the model is at most one sample ahead."""
    async with asyncio.timeout(20), fleet_env(speedup=2.0) as env:
        await env.fleet.wait_time(0.3)
        ahead = set()
        for _ in range(25):
            t_ms = round(env.fleet.t_s * 1000)
            ahead.add(env.fleet.model.time_boot_ms - t_ms)
            await env.sup.wait_for(lambda r: r.type == "LOCAL_POSITION_NED" and r.sysid == 1
                                   and r.msg.time_boot_ms == t_ms, 5.0)
            # a phase offset between two looks (the period is 10 ms), not a wait for anything: the claim holds
            # at every moment, this only spreads the looks over the tick, into the lead before it
            await asyncio.sleep(0.007)
        assert ahead <= {0, 20}
        assert len(env.fleet.tick_lateness_s) > 0          # the precise path ran
        stamps = [r.msg.time_boot_ms for r in env.sup.of("LOCAL_POSITION_NED", 2)]
        assert stamps == list(range(stamps[0], stamps[-1] + 20, 20))       # every sample, in order


def test_mavform_sitl_sigterm_is_a_clean_stop_like_ctrl_c():
    """``kill`` / ``docker stop`` send SIGTERM: the fleet closes its sockets and exits 0, as on Ctrl-C. Ephemeral
    ports only (base ports 0, telemetry to the discard port 9), never the default plan."""
    proc = subprocess.Popen([sys.executable, "-m", "sitl.cli", "--gcs-base-port", "0", "--sup-base-port", "0",
                             "--gcs", "127.0.0.1:9", "--sup-target", "127.0.0.1:9", "--sup-single-port"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert "vehicles" in proc.stdout.readline()     # running: the signal handler is installed
        t0 = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=15)
        elapsed_s = time.monotonic() - t0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)
    assert proc.returncode == 0, err
    assert elapsed_s < 10.0
    assert "sockets closed" in err and "Traceback" not in err
