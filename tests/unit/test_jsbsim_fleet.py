"""The JSBSim fleet's echo, profile and surface-fault parameters (issue 14; docs/jsbsim.md): the echo is a healthy
twin's acceleration (equal to the vehicle's until its fault, not after), the J3Cub profile the supervisor designs
for matches the model, and the SIM_FLT_AIL_* parameters reach the aircraft's surfaces."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from mavform.adapters.attitude import accel_bounds, jsbsim_j3cub_profile, profile_for_airframe
from mavform.scenario import load_scenario
from sitl.fleet_model import FleetConfig, FleetModel

pytest.importorskip("jsbsim")
CUB = "scenarios/jsbsim-cub.toml"


def _model(**faults):
    scn = dataclasses.replace(load_scenario(CUB), faults=())
    return FleetModel(scn, FleetConfig(autopilot="px4"))


def _fly(model, steps, before=None):
    for v in model.vehicles:
        v.autopilot.armed = True
    for k in range(steps):
        if before is not None:
            before(k)
        model.begin_sample()
        model.advance()


def test_the_echo_is_the_healthy_twin_so_a_delta_fault_shows_and_a_healthy_vehicle_is_its_twin():
    model = _model()
    js = model.airframes
    assert js.airframe.has_additive_force            # the fleet's copy of J3Cub takes u_a and d

    def fault(k):
        if k == 50:
            model.faults.set(2, amplitude=np.zeros(3), shape=(0, 0, 0), omega=(0.0,) * 3, delta=0.5, onset=0.0)
    _fly(model, 150, fault)
    produced = js.airframe.velocity_ned - js.twin.velocity_ned
    assert np.array_equal(js.airframe.state[[0, 1, 3, 4]], js.twin.state[[0, 1, 3, 4]])   # healthy: bit for bit
    assert np.linalg.norm(produced[2]) > 0.1                                             # the faulty one left it
    assert model.airframe == "jsbsim:J3Cub" and 0 < np.linalg.norm(js.echo_enu[1]) < 20


def test_the_surface_fault_parameters_reach_the_aileron():
    model = _model()
    v = model.vehicles[3]
    assert {"SIM_FLT_AIL_EFF", "SIM_FLT_ELV_EFF", "SIM_FLT_AIL_BIAS"} <= set(v.params)
    assert v.set_param("SIM_FLT_AIL_BIAS", 0.3, 0.0) and not v.set_param("SIM_FLT_AIL_EFF", 1.5, 0.0)
    _fly(model, 50)
    js = model.airframes
    assert js.airframe.aileron_bias[3] == 0.3 and js.airframe.aileron_bias[2] == 0.0
    assert js.twin.aileron_bias[3] == 0.0                    # the twin stays healthy
    assert abs(js.airframe.roll[3] - js.twin.roll[3]) > np.deg2rad(1)    # (the roll integrator takes it back)


def test_the_j3cub_profile_matches_the_model():
    from sitl.jsbsim_airframe import JsbsimAirframe

    p = profile_for_airframe("jsbsim:J3Cub")
    assert p == jsbsim_j3cub_profile() and profile_for_airframe("realistic") is None
    a = JsbsimAirframe([[0.0, 0.0, -100.0]], 25.0, 0.0)
    assert abs(p.alpha_rad(25.0, 1.0) - a.trim.alpha_rad[0]) < 0.003           # lift line at the trim
    assert abs(p.trim_throttle_at(25.0) - a.trim.throttle[0]) < 0.03            # polar and T/W at the trim lever
    assert abs(p.stall_speed_mps(1.0) - a.stall_speed_mps[0]) < 0.2
    f = a._fdm[0]
    assert abs(p.wing_loading_npm2 - f["inertia/weight-lbs"] * 4.44822 / (f["metrics/Sw-sqft"] * 0.092903)) < 1
    b = accel_bounds(np.array([[25.0, 0.0, 0.0]]), p)
    assert 0.5 < b.tangential_max[0] < 0.7 and abs(b.lateral_max[0] - 9.80665) < 1e-6


def test_the_jsbsim_fleet_starts_trimmed_in_its_leader_s_turn():
    """As the realistic fleet: the formation is on the leader's circle at t = 0 (150 m at 25 m/s, 4.17 m/s²), so
    every Cub and its twin start in JSBSim's coordinated-turn trim at that bank, not wings level. Before, the
    leader's acceleration rose from 0 over ≈ 1 s (and overshot to −4.9 m/s²) and the start-up errors were
    3.3-4.8 m; trimmed, −4.1 m/s² from the first step and 1.8-2.3 m (docs/jsbsim.md)."""
    model = _model()
    js = model.airframes
    bank = -np.degrees(np.arctan(25.0 ** 2 / 150.0 / 9.80665))          # left: negative NED roll
    np.testing.assert_allclose(np.degrees(js.airframe.roll), bank, atol=1.0)
    np.testing.assert_allclose(np.degrees(js.twin.roll), bank, atol=1.0)
    v0 = model.state.velocity[0].copy()
    _fly(model, 1)
    a = (model.state.velocity[0] - v0) / model.dt
    assert np.hypot(a[0], a[1]) == pytest.approx(25.0 ** 2 / 150.0, abs=0.5)


@pytest.mark.parametrize("model", ["c172x", "pa28"])
def test_a_wheel_model_whose_engine_is_shared_loads_and_trims(model, tmp_path):
    """Most of the wheel's aircraft name their engine and propeller in its shared engine/ folder (c172x's
    eng_io320; only J3Cub carries its own): the fleet's copy of the model (with the additive force) used to
    hold aircraft/ only, and `--airframe jsbsim:c172x` failed with "not found or not loadable"."""
    from sitl.jsbsim_airframe import JsbsimAirframe, JsbsimConfig
    from sitl.jsbsim_fleet import _with_additive_force

    root = _with_additive_force(model, tmp_path)
    a = JsbsimAirframe([[0.0, 0.0, -400.0]], 45.0, 0.0, config=JsbsimConfig(model=model, root_dir=root))
    assert a.has_additive_force and 0.3 < a.trim.throttle[0] < 1.0


def test_an_aircraft_without_a_measured_profile_is_warned_of_before_the_flight(capsys):
    from mavform.cli.options import warn_unprofiled_airframe

    scn = load_scenario(CUB)
    assert warn_unprofiled_airframe(scn, "demo") is None                   # J3Cub: measured
    assert warn_unprofiled_airframe(scn, "demo", "accel", "jsbsim:c172p") is None     # no envelope designed
    line = warn_unprofiled_airframe(scn, "demo", None, "jsbsim:c172p")
    assert line.startswith("mavform demo: warning: no attitude profile is measured for jsbsim:c172p")
    assert "its tuned attitude-loop gains" in line and line in capsys.readouterr().err
    assert "PX4 default attitude-loop gains" in warn_unprofiled_airframe(scn, "demo", None, "jsbsim:c172x")
