"""Issue 14's acceptance over real UDP on 127.0.0.1: 1 + 4 JSBSim J3Cubs (``scenarios/jsbsim-cub.toml``) flown by
the supervisor through ``px4-attitude`` with the envelope-derived funnel designed for the Cub's own profile, the
fleet in lockstep: 0 funnel violations, 0 false alarms, the scenario's faults detected, and two runs with the
same seed write the same vehicle telemetry into their tlogs (the MAVLink payloads; a tlog record's 8-byte header
is the wall clock, which differs by nature). Then a surface fault injected by PARAM_SET (``SIM_FLT_AIL_BIAS``,
an aileron offset on a healthy follower, no scheduled fault) is detected by the supervisor.
The numbers are printed for docs/jsbsim.md."""

from __future__ import annotations

import asyncio
import dataclasses
import math

import numpy as np
import pytest
from pymavlink import mavutil

from conftest import LOCALHOST
from mavform.core.gains import hand_gains
from mavform.metrics import controller_metrics
from mavform.scenario import load_scenario
from mavform.supervisor import Supervisor, SupervisorOptions, read_runlog
from sitl.fleet import Fleet, FleetOptions
from sitl.fleet_model import Link

pytest.importorskip("jsbsim", reason="JSBSim airframes need the jsbsim package: pip install 'mavform[jsbsim]'")

CUB = "scenarios/jsbsim-cub.toml"
TELEMETRY = {"LOCAL_POSITION_NED", "ATTITUDE", "GLOBAL_POSITION_INT", "VFR_HUD", "POSITION_TARGET_LOCAL_NED"}


async def fly(tmp_path, duration_s: float, scn=None, during=None):
    scn = scn or dataclasses.replace(load_scenario(CUB), duration_s=duration_s)
    opts = SupervisorOptions(base_port=0, shared_port=True, gcs_addr=(LOCALHOST, 9), set_timeout_s=1.0,
                             output="px4-attitude")
    async with asyncio.timeout(120):
        async with Supervisor(scn, hand_gains(), opts, tlog_path=tmp_path / "sup.tlog",
                              duration_s=duration_s) as sup:
            fopts = FleetOptions(gcs_addr=(LOCALHOST, 9), gcs_base_port=0, sup_base_port=0,
                                 sup_target_base_port=sup.ports[0], sup_single_port=True, speedup=50.0,
                                 lockstep=True, lockstep_timeout_s=2.0, autopilot="px4")
            async with Fleet(scn, fopts) as fleet:
                task = None if during is None else asyncio.create_task(during(fleet))
                await sup.run()
                if task is not None:
                    await task
    return scn, sup, fleet


def numbers(scn, sup, fleet, tmp_path) -> dict:
    designed = sup.machine.scn                          # the envelope-derived funnel (the metrics must use it)
    met = controller_metrics(read_runlog(tmp_path / "sup.tlog", designed), designed)
    core = sup.machine.core
    onset = {f.uav: f.onset_s for f in reversed(scn.faults)}
    detect = core.detector.detect_time
    out = {"violations": len(core.funnels.violations), "tlog_violations": met["funnel_violations"],
           "min_separation_m": round(met["min_separation_m"], 1),
           "max_err_after_5s": [round(p["max_abs_err_after_5s_m"], 2) for p in met["per_uav"]],
           "detect_s": [round(float(x), 2) for x in detect],
           "detect_delay_s": {i + 1: round(float(detect[i] - onset[i + 1]), 2) for i in range(scn.n_followers)
                              if i + 1 in onset and np.isfinite(detect[i]) and detect[i] >= onset[i + 1]},
           "false_alarms": [i + 1 for i in range(scn.n_followers)
                            if np.isfinite(detect[i]) and detect[i] < onset.get(i + 1, np.inf)],
           "saturated_s": round(sup.counters.saturated_ticks * scn.dt_s, 2), "design": sup.machine.design,
           "stalls": fleet.stats.stalls, "overbanks": fleet.stats.overbanks,
           "lockstep_timeouts": fleet.stats.lockstep_timeouts}
    print(f"\njsbsim:J3Cub px4-attitude: {out}")
    return out


def vehicle_telemetry(path) -> list[bytes]:
    """The MAVLink payloads (with their headers: sequence, system, component) of every vehicle telemetry record
    of the tlog, in order; the record headers (wall-clock µs) are left out."""
    log = mavutil.mavlink_connection(str(path), dialect="common")
    out = []
    while (m := log.recv_match()) is not None:
        if m.get_type() in TELEMETRY and m.get_srcSystem() <= 5:
            out.append(bytes(m.get_msgbuf()))
    return out


async def test_1_plus_4_j3cubs_hold_the_funnel_in_lockstep_and_two_runs_log_the_same_telemetry(tmp_path):
    duration = 22.0                           # the faults at 10, 15 and 20 s
    runs = []
    for k in range(2):
        out = tmp_path / f"run{k}"
        out.mkdir()
        scn, sup, fleet = await fly(out, duration)
        runs.append((scn, sup, fleet, out))
    scn, sup, fleet, out = runs[0]
    num = numbers(scn, sup, fleet, out)
    assert sup.counters.errors == 0 and fleet.stats.handler_errors == 0
    assert num["lockstep_timeouts"] == 0 and num["stalls"] == 0 and num["overbanks"] == 0
    assert sup.machine.design is not None and sup.machine.adapter.profile.bank_limit_rad == pytest.approx(
        math.radians(45.0))                                            # designed for the Cub, not the Skywalker
    assert num["violations"] == 0 == num["tlog_violations"] and num["false_alarms"] == []
    assert num["min_separation_m"] > scn.safe_distance_m
    assert set(num["detect_delay_s"]) == {1, 2, 3} and max(num["detect_delay_s"].values()) < 2.0
    a, b = (vehicle_telemetry(r[3] / "sup.tlog") for r in runs)
    assert len(a) > 5 * 50 * duration and a == b                     # every vehicle record the same, byte for byte


async def test_an_aileron_fault_set_by_param_set_is_detected(tmp_path):
    from pymavlink.dialects.v20 import common as M

    scn = dataclasses.replace(load_scenario(CUB), duration_s=12.0, faults=())
    onset = 6.0                                                        # formation time of the PARAM_SET

    async def inject(fleet):
        model = fleet.model
        while model.t_s < onset + 1.2:                                 # + the warm-up (T_r = 1.2 s)
            await asyncio.sleep(0.005)
        gcs = M.MAVLink(None, srcSystem=255, srcComponent=M.MAV_COMP_ID_MISSIONPLANNER)
        data = M.MAVLink_param_set_message(4, 1, b"SIM_FLT_AIL_BIAS", 0.4, M.MAV_PARAM_TYPE_REAL32).pack(gcs)
        model.receive(3, Link.GCS, data, (LOCALHOST, 9))             # the fleet's GCS-link entry for UAV 3
        assert model.vehicles[3].params["SIM_FLT_AIL_BIAS"] == pytest.approx(0.4)
        inject.at = model.t_s
    scn, sup, fleet = await fly(tmp_path, 12.0, scn, inject)
    num = numbers(scn, sup, fleet, tmp_path)
    assert num["violations"] == 0 and sup.counters.errors == 0
    detect = sup.machine.core.detector.detect_time
    assert np.isnan(detect[[0, 1, 3]]).all()                           # no false alarm on the others
    assert np.isfinite(detect[2]) and detect[2] >= onset - 0.05, detect
    print(f"aileron bias 0.4 at {inject.at:.2f} s fleet time: detected at {detect[2]:.2f} s formation time")
