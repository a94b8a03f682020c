"""``--airframe jsbsim:<model>`` through the same path as ``realistic`` (issue 14, partial): the supervisor's
px4-attitude output flies 1 + 4 JSBSim aircraft with the machine and the fleet model joined without sockets, and
two runs with the same seed are the same bit for bit (on the paper's scenario; the formation on the Cub's own
scenario and design is tests/integration/test_jsbsim_formation.py)."""

from __future__ import annotations

import dataclasses
import hashlib

import numpy as np
import pytest

from mavform.core.gains import hand_gains
from mavform.scenario import load_scenario
from mavform.supervisor import SupervisorOptions
from peer_pair import PeerPair
from sitl.autopilot import Mode
from sitl.fleet_model import FleetConfig, FleetModel

pytest.importorskip("jsbsim")


def _run():
    scn = dataclasses.replace(load_scenario(), duration_s=2.0)
    pair = PeerPair(scn, hand_gains(), options=SupervisorOptions(set_timeout_s=0.01, output="px4-attitude"),
                    duration_s=2.0)
    pair.fleet = FleetModel(scn, FleetConfig(autopilot="px4", airframe="jsbsim:J3Cub"))
    digest = hashlib.sha256()
    step = pair.fleet.begin_sample

    def sampled(*a, **kw):
        out = step(*a, **kw)
        for _, o in out:
            digest.update(o.data)
        return out
    pair.fleet.begin_sample = sampled
    pair.run_until(3.2)
    return pair, digest.hexdigest()


def test_jsbsim_fleet_flies_px4_attitude_and_is_deterministic():
    a, da = _run()
    b, db = _run()
    assert a.machine.counters.errors == 0 and a.machine.counters.setpoints_sent > 0
    assert all(v.mode is Mode.OFFBOARD for v in a.fleet.vehicles[1:])
    assert all(v.attitude_time_boot_ms > 0 for v in a.fleet.vehicles[1:])      # flown by attitude targets
    assert np.array_equal(a.fleet.state.x, b.fleet.state.x)
    assert da == db != hashlib.sha256().hexdigest()                          # every telemetry byte the same
