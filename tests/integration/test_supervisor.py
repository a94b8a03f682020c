"""The formation supervisor's asyncio shell against the SITL fleet over real UDP on 127.0.0.1 (issue 5).

The protocol's behaviour (loss and re-admission, leader loss, take-over, failsafe timing) is tested exactly, without
sockets, in ``tests/unit/test_supervisor_machine.py``; these tests cover the shell, the sockets and the real peers.

Every test runs the fleet in lockstep in-process, on ephemeral ports (never the 14540+/14550 plan), bounded by
``asyncio.timeout``. Short scenarios (12-20 s) where the claim allows.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import random

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as M

from conftest import LOCALHOST, MavClient
from mavform.cli.runfolder import summary_table, write_run_folder
from mavform.core.gains import hand_gains
from mavform.metrics import controller_metrics
from mavform.reproduce import simulate
from mavform.scenario import load_scenario
from mavform.supervisor import Supervisor, SupervisorOptions, read_runlog
from mavform.supervisor import SUPERVISOR_SYSID
from sitl.autopilot import Mode
from sitl.fleet import Fleet, FleetOptions

GAINS = hand_gains()


def short(scn, duration_s: float, *, faults=None):
    scn = dataclasses.replace(scn, duration_s=duration_s)
    return scn if faults is None else dataclasses.replace(scn, faults=tuple(faults))


@contextlib.asynccontextmanager
async def flying(scn, tmp_path, *, duration_s=None, target_port=None, gcs=None, name="sup",
                 fleet=None, lockstep_timeout_s=2.0, **sup_kw):
    """A supervisor (shared ephemeral port) and, unless given, a lockstep fleet aimed at it (or at target_port).

    In lockstep the fleet waits for the supervisor, so a sample set always completes unless a datagram is lost:
    the supervisor's wall-clock set deadline is long (0.1 s) so that a loaded machine does not split sets.
    """
    gcs_addr = (LOCALHOST, gcs.ports[0]) if gcs is not None else (LOCALHOST, 9)
    sup_kw.setdefault("set_timeout_s", 1.0)
    opts = SupervisorOptions(base_port=0, shared_port=True, gcs_addr=gcs_addr, **sup_kw)
    duration_s = scn.duration_s if duration_s is None else duration_s
    async with Supervisor(scn, GAINS, opts, tlog_path=tmp_path / f"{name}.tlog", duration_s=duration_s) as sup:
        if fleet is not None:
            yield sup, fleet
            return
        fopts = FleetOptions(gcs_addr=gcs_addr, gcs_base_port=0, sup_base_port=0,
                             sup_target_base_port=target_port or sup.ports[0], sup_single_port=True,
                             speedup=50.0, lockstep=True, lockstep_timeout_s=lockstep_timeout_s)
        async with Fleet(scn, fopts) as f:
            yield sup, f


async def test_formation_converges_and_agrees_with_reproduce(tmp_path):
    scn = short(load_scenario(), 14.0)
    async with asyncio.timeout(60):
        async with flying(scn, tmp_path) as (sup, fleet):
            await sup.run()
    assert sup.counters.errors == 0 and sup.counters.samples_missing == 0
    demo = controller_metrics(read_runlog(tmp_path / "sup.tlog", scn), scn)
    ref = controller_metrics(simulate(scn, GAINS), scn)
    for a, b in zip(demo["per_uav"], ref["per_uav"], strict=True):
        assert abs(a["max_abs_err_m"] - b["max_abs_err_m"]) <= 0.2
        assert a["max_abs_err_after_5s_m"] < 0.5          # converged
    assert demo["settle_time_s"] is not None and abs(demo["settle_time_s"] - ref["settle_time_s"]) <= 0.5
    assert demo["funnel_violations"] == 0
    # the scheduled fault of UAV 1 at 10 s is detected as offline
    ev_d, ev_r = demo["fault"]["events"][0], ref["fault"]["events"][0]
    assert ev_d["detect_delay_s"] is not None and abs(ev_d["detect_delay_s"] - ev_r["detect_delay_s"]) < 0.05
    assert demo["fault"]["false_alarms"] == 0


async def test_tlog_parses_with_pymavlink_and_holds_every_setpoint(tmp_path):
    scn = short(load_scenario(), 4.0)
    async with asyncio.timeout(60):
        async with flying(scn, tmp_path) as (sup, fleet):
            await sup.run()
    conn = mavutil.mavlink_connection(str(tmp_path / "sup.tlog"), dialect="common")
    counts: dict[str, int] = {}
    while (msg := conn.recv_match()) is not None:
        counts[msg.get_type()] = counts.get(msg.get_type(), 0) + 1
    conn.close()
    assert counts.get("BAD_DATA", 0) == 0
    assert counts["SET_POSITION_TARGET_LOCAL_NED"] == sup.counters.setpoints_sent > 0
    assert counts["LOCAL_POSITION_NED"] == sup.counters.samples
    assert counts["DEBUG_FLOAT_ARRAY"] >= 200 and counts["HEARTBEAT"] > 0


async def test_param_set_fault_is_detected_and_announced(tmp_path):
    scn = short(load_scenario(), 9.0, faults=())
    gcs = await MavClient.open(1)
    injector = await MavClient.open(1, system_id=252)
    try:
        async with asyncio.timeout(60):
            async with flying(scn, tmp_path, gcs=gcs) as (sup, fleet):
                # formation time t >= 4 s, as the supervisor publishes it (mf_state's time_usec is t in µs)
                await gcs.wait_for(lambda r: r.type == "DEBUG_FLOAT_ARRAY" and r.sysid == SUPERVISOR_SYSID
                                   and r.msg.time_usec >= 4_000_000, timeout=30)
                assert sup.t_s >= 4.0
                # a third MAVLink client (a GCS) injects an additive fault on UAV 1 (sysid 2): 2 m/s² north
                injector.send(M.MAVLink_param_set_message(2, 1, b"SIM_FLT_AX", 2.0, M.MAV_PARAM_TYPE_REAL32),
                              (LOCALHOST, fleet.gcs_ports[1]))
                await injector.wait_for(lambda r: r.type == "PARAM_VALUE" and r.sysid == 2, timeout=10)
                onset = float(fleet.model.faults.onset[1])           # flight time τ = formation time t
                rec = await gcs.wait_for(lambda r: r.type == "STATUSTEXT" and r.sysid == SUPERVISOR_SYSID
                                         and "fault detected" in r.msg.text, timeout=20)
                await sup.run()
        detect = float(sup.core.detector.detect_time[0])
        assert np.isfinite(onset) and 0.0 <= detect - onset <= 0.5
        assert rec.msg.text.startswith("UAV 1:") and "gamma" in rec.msg.text
        assert not sup.core.detector.detected[1:].any()              # nobody else
        names = {r.msg.name for r in gcs.of("NAMED_VALUE_FLOAT", SUPERVISOR_SYSID)}
        assert {"err1", "fhat1", "trig1", "err4"} <= names
    finally:
        gcs.close()
        injector.close()


async def test_stopped_supervisor_followers_loiter_then_restart_recovers(tmp_path):
    """The fleet keeps sending to one supervisor address; a first supervisor dies there, a second one starts
    there. That address is a relay socket this test holds for the whole run (each supervisor binds port 0 and the
    relay forwards to the one alive), so no port is released by one and bound again by the other."""
    scn = short(load_scenario(), 40.0, faults=())
    relay = LossyRelay(0.0)
    relay_port = await relay.open()
    try:
        async with asyncio.timeout(90):
            fopts = FleetOptions(gcs_addr=(LOCALHOST, 9), gcs_base_port=0, sup_base_port=0,
                                 sup_target_base_port=relay_port, sup_single_port=True, speedup=20.0, lockstep=True,
                                 lockstep_timeout_s=0.2)   # long enough for a loaded machine while a supervisor
                                                           # is alive; each of the dead one's 25 streaming steps
                                                           # waits this long
            async with Fleet(scn, fopts) as fleet:
                # 1. fly 5 s, then the supervisor dies without a word (no hold-on-exit): the fleet's failsafe acts
                async with flying(scn, tmp_path, duration_s=5.0, fleet=fleet, name="first",
                                  hold_on_exit=False) as (sup, _):
                    await relay.connect(fleet.sup_ports, (LOCALHOST, sup.ports[0]))
                    await sup.run()
                relay.sup_addr = None                   # nobody there: the fleet's datagrams go nowhere
                # (the failsafe's timing, 1.0 s of simulation time, is checked exactly without sockets in
                # tests/unit/test_supervisor_machine.py; here: it happens, and a new supervisor takes over)
                followers = fleet.model.vehicles[1:]
                await fleet.wait_time(fleet.t_s + 1.5)
                assert all(v.mode is Mode.LOITER for v in followers), [v.mode for v in followers]
                # 2. a new supervisor at the same address takes over the flying fleet: no arming, OFFBOARD again,
                # back into the funnel
                async with flying(scn, tmp_path, duration_s=12.0, fleet=fleet, name="second") as (sup2, _):
                    relay.sup_addr = (LOCALHOST, sup2.ports[0])
                    await sup2.run()
                    assert all(v.mode is Mode.OFFBOARD for v in followers)     # before its hold-on-exit
                assert sup2.machine.takeover and not sup2.machine.armed_by_us
    finally:
        relay.close()
    log = read_runlog(tmp_path / "second.tlog", scn)
    assert log.f_true is None                       # no truth replay for a take-over (documented)
    m = controller_metrics(log, scn)
    assert m["funnel_violations"] == 0
    assert max(p["max_abs_err_m"] for p in m["per_uav"]) > 2.0     # it really had drifted away
    late = log.t >= 10.0
    assert log.position_error[late].max() < 1.0



async def test_takeover_counts_a_fault_active_before_it_as_a_detection(tmp_path):
    """A supervisor restarted mid-flight: UAV 1's scheduled fault (τ = 4 s of the vehicle's flight time) acts
    before the second supervisor exists, UAV 3's (τ = 11 s) after its formation start. The metrics place both on
    the second run's clock: the first is detected, active at the start, no false alarm; the second's delay is
    measured from its onset in the run (the vehicle's activation STATUSTEXT), not from 11 s of run time."""
    paper = load_scenario()
    faults = (dataclasses.replace(paper.faults[0], onset_s=4.0), dataclasses.replace(paper.faults[0], uav=3,
                                                                                      onset_s=11.0))
    scn = short(paper, 8.0, faults=faults)
    relay = LossyRelay(0.0)
    relay_port = await relay.open()
    try:
        async with asyncio.timeout(60):
            fopts = FleetOptions(gcs_addr=(LOCALHOST, 9), gcs_base_port=0, sup_base_port=0,
                                 sup_target_base_port=relay_port, sup_single_port=True, speedup=50.0, lockstep=True,
                                 lockstep_timeout_s=0.1)
            async with Fleet(scn, fopts) as fleet:
                async with flying(scn, tmp_path, duration_s=3.0, fleet=fleet, name="first") as (sup, _):
                    await relay.connect(fleet.sup_ports, (LOCALHOST, sup.ports[0]))
                    await sup.run()                 # its hold-on-exit loiters the followers
                # nobody listens (the fleet's datagrams go to the discard port, the relay's backlog is dropped)
                # until UAV 1's fault has acted for 0.5 s: its activation STATUSTEXT is never heard
                relay.sup_addr, aimed = None, list(fleet.sup_targets)
                fleet.sup_targets[:] = [(LOCALHOST, 9)] * len(aimed)
                await fleet.wait_time(fleet.t_s + 4.5 - float(fleet.model.flight_times()[1]))
                await asyncio.sleep(0.05)
                fleet.sup_targets[:] = aimed
                tau = fleet.model.flight_times()
                assert tau[1] > 4.4 and tau[3] < 9.0        # UAV 1's fault acts already, UAV 3's not yet
                async with flying(scn, tmp_path, duration_s=7.0, fleet=fleet, name="second") as (sup2, _):
                    relay.sup_addr = (LOCALHOST, sup2.ports[0])
                    await sup2.run()
                assert sup2.machine.takeover and not sup2.machine.armed_by_us
    finally:
        relay.close()
    log = read_runlog(tmp_path / "second.tlog", scn)
    fault = controller_metrics(log, scn)["fault"]
    assert fault["false_alarms"] == 0
    first, third = fault["events"]
    assert first["detection"] == "detected" and first["active_at_start"] is True
    assert first["onset_clock"] == "fault parameters at the start" and first["onset_run_s"] is None
    assert fault["unattributed_detections"] == 0
    start = log.meta["flight_time_at_start_s"]         # τ at t = 0, known for UAV 3 from its announcement
    assert start[0] is None and tau[3] < start[2] < tau[3] + 3.0   # (discovery and warm-up since tau)
    assert 0.0 <= first["detect_delay_s"] < 1.0                   # from the formation start
    assert third["detection"] == "detected" and third["active_at_start"] is False
    assert 0.0 < third["onset_run_s"] < log.t[-1] and abs(third["onset_run_s"] - (11.0 - start[2])) < 1e-6
    assert 0.0 <= third["detect_delay_s"] < 0.5
    # the summary printed at the end of the run (print_summary) says the same
    doc = write_run_folder(tmp_path / "folder", scn, {"proposed": log}, gains_source="test", extra={},
                           figures=False)
    summary = summary_table({"proposed": doc["controllers"]["proposed"]}, doc["detect_time_s"])
    assert "false alarms 0\n" in summary and "after the end of the run" not in summary
    assert (f"UAV 1 step      (active at the start, onset before it, at 4.0 s of its flight time): detected "
            f"after {first['detect_delay_s']:.2f} s") in summary
    assert (f"UAV 3 step      at {third['onset_run_s']:5.1f} s on the run's clock (11.0 s of its flight time): "
            f"detected after {third['detect_delay_s']:.2f} s") in summary


class LossyRelay:
    """UDP relay fleet -> supervisor that drops a fraction of the telemetry datagrams; replies pass through.

    The fleet sends every vehicle to ``port``; each vehicle gets its own outgoing socket toward the supervisor,
    so the supervisor's replies (to the address it learned) come back to that socket and go to that vehicle.
    """

    def __init__(self, drop: float, seed: int = 7, mangle=None):
        self.drop, self.rng = drop, random.Random(seed)
        self.mangle = mangle                    # optional bytes -> bytes applied to forwarded telemetry
        self.dropped = self.forwarded = self.blocked_count = 0
        self.inbound = None
        self.out: dict[tuple, asyncio.DatagramTransport] = {}
        self.sup_addr = None
        self.sysid_of: dict[tuple, int] = {}
        self.blocked: set[int] = set()          # sysids whose telemetry is cut (the vehicle goes silent)

    def block(self, sysid: int) -> None:
        self.blocked.add(sysid)

    def unblock(self, sysid: int) -> None:
        self.blocked.discard(sysid)

    async def open(self):
        loop = asyncio.get_running_loop()
        relay = self

        class In(asyncio.DatagramProtocol):
            def datagram_received(self, data, addr):
                out = relay.out.get(addr)
                if out is None or relay.sup_addr is None:
                    return
                if relay.sysid_of.get(addr) in relay.blocked:
                    relay.blocked_count += 1
                    return
                if relay.drop and relay.rng.random() < relay.drop:
                    relay.dropped += 1
                    return
                relay.forwarded += 1
                out.sendto(relay.mangle(data) if relay.mangle else data, relay.sup_addr)

        self.inbound, _ = await loop.create_datagram_endpoint(In, local_addr=(LOCALHOST, 0))
        return self.inbound.get_extra_info("sockname")[1]

    async def connect(self, vehicle_ports, sup_addr):
        loop = asyncio.get_running_loop()
        relay = self
        for k, p in enumerate(vehicle_ports):
            vehicle = (LOCALHOST, p)
            self.sysid_of[vehicle] = k + 1

            class Out(asyncio.DatagramProtocol):
                def datagram_received(self, data, addr, vehicle=vehicle):
                    relay.inbound.sendto(data, vehicle)

            t, _ = await loop.create_datagram_endpoint(Out, local_addr=(LOCALHOST, 0))
            self.out[vehicle] = t
        self.sup_addr = sup_addr

    def close(self):
        for t in [self.inbound, *self.out.values()]:
            if t is not None:
                t.close()


async def fly_through(relay: "LossyRelay", scn, tmp_path):
    """Fly ``scn`` with the fleet's telemetry passing through ``relay``; returns the supervisor after the run."""
    relay_port = await relay.open()
    try:
        async with asyncio.timeout(90):
            async with flying(scn, tmp_path, target_port=relay_port, set_timeout_s=0.004) as (sup, fleet):
                await relay.connect(fleet.sup_ports, (LOCALHOST, sup.ports[0]))
                await sup.run()
    finally:
        relay.close()
    return sup


async def test_ten_percent_telemetry_loss_keeps_the_funnel(tmp_path):
    scn = short(load_scenario(), 16.0)
    relay = LossyRelay(0.10)
    sup = await fly_through(relay, scn, tmp_path)
    assert relay.dropped > 200
    c = sup.counters
    assert c.samples_missing > 100 and c.errors == 0 and c.lost_events == 0
    assert len(sup.core.funnels.violations) == 0
    m = controller_metrics(read_runlog(tmp_path / "sup.tlog", scn), scn)
    assert m["funnel_violations"] == 0
    assert max(p["max_abs_err_after_5s_m"] for p in m["per_uav"]) < 0.5
    ev = m["fault"]["events"][0]
    assert ev["detect_delay_s"] is not None and ev["detect_delay_s"] < 0.5


def nan_positions(fraction: float, seed: int = 3):
    """A relay ``mangle``: rewrites ``fraction`` of the LOCAL_POSITION_NED packets with x = NaN (valid CRC)."""
    rng = random.Random(seed)
    parsers: dict[int, M.MAVLink] = {}
    counts = {"mangled": 0}

    def mangle(data: bytes) -> bytes:
        reader = M.MAVLink(None)
        reader.robust_parsing = True
        out = b""
        for msg in reader.parse_buffer(data) or []:
            if msg.get_type() == "LOCAL_POSITION_NED" and rng.random() < fraction:
                msg.x = float("nan")
                counts["mangled"] += 1
            src = msg.get_srcSystem()
            mav = parsers.setdefault(src, M.MAVLink(None, srcSystem=src, srcComponent=msg.get_srcComponent()))
            mav.seq = msg.get_seq()
            out += msg.pack(mav)
        return out

    return mangle, counts


async def test_non_finite_telemetry_is_refused_never_integrated(tmp_path):
    """5 % of the samples carry x = NaN: refused and counted, treated as missing; no NaN reaches any state."""
    scn = short(load_scenario(), 12.0)
    mangle, counts = nan_positions(0.05)
    relay = LossyRelay(0.0, mangle=mangle)
    sup = await fly_through(relay, scn, tmp_path)
    c = sup.counters
    assert counts["mangled"] > 50 and c.samples_invalid == counts["mangled"], (counts, c)
    assert c.errors == 0 and c.lost_events == 0
    assert np.isfinite(sup.core.observer.x).all() and np.isfinite(sup.core.detector.x_hat).all()
    assert len(sup.core.funnels.violations) == 0
    assert not sup.core.detector.detected[1:].any()          # only UAV 1's scheduled fault (10 s) may show


async def test_an_attitude_output_against_the_ideal_airframe_is_one_error_and_nothing_armed(tmp_path):
    """Over UDP: the fleet's ideal airframe refuses SET_ATTITUDE_TARGET; the supervisor's run ends in one
    SupervisorError that says what to do, before the formation starts, and no vehicle was armed."""
    from mavform.supervisor.state import SupervisorError

    scn = short(load_scenario(), 10.0)
    async with asyncio.timeout(60):
        async with flying(scn, tmp_path, output="px4-attitude") as (sup, fleet):
            with pytest.raises(SupervisorError, match="--airframe realistic") as exc:
                await sup.run()
            assert "\n" not in str(exc.value)
            assert sup.t_s is None
            assert not any(v.autopilot.armed for v in fleet.model.vehicles)
