"""The JSBSim airframe (sitl/jsbsim_airframe.py): trim, frames, determinism, faults, counters, the
missing-extra error. Bounds are the ones docs/jsbsim.md states; everything flies the default J3Cub at 25 m/s,
300 m."""

import importlib
import shutil
from pathlib import Path

import numpy as np
import pytest

from mavform.errors import MavformError
from mavform.plant.airframe import Airframe
from sitl import jsbsim_airframe
from sitl.jsbsim_airframe import (JsbsimAirframe, JsbsimConfig, JsbsimMissing, JsbsimModelError,
                                  JsbsimTrimFailed, NedOrigin, additive_force_xml, load_jsbsim)

DEG = np.pi / 180.0
DT = 0.02


def fly(a: JsbsimAirframe, seconds: float, roll=0.0, pitch=None, throttle=None, wind=(0.0, 0.0, 0.0)):
    """Hold the commands (pitch and throttle default to the trim) for ``seconds``; returns the airframe."""
    n = a.n
    pitch = a.trim.pitch_rad if pitch is None else pitch
    throttle = a.trim.throttle if throttle is None else throttle
    wind = np.tile(np.asarray(wind, dtype=float), (n, 1))
    for _ in range(int(round(seconds / DT))):
        a.step(np.broadcast_to(roll, (n,)), np.broadcast_to(pitch, (n,)), np.broadcast_to(throttle, (n,)), DT,
               wind)
    return a


def test_it_is_an_airframe_and_starts_where_and_how_it_was_asked():
    start = np.array([[100.0, -50.0, -20.0], [0.0, 40.0, 0.0]])
    a = JsbsimAirframe(start, [25.0, 28.0], [0.5, -2.0])
    assert isinstance(a, Airframe) and a.n == 2
    np.testing.assert_allclose(a.position_ned, start, atol=1e-6)
    np.testing.assert_allclose(a.airspeed, [25.0, 28.0], atol=1e-6)
    np.testing.assert_allclose(a.yaw, [0.5, -2.0], atol=1e-6)
    v = a.velocity_ned
    np.testing.assert_allclose(np.arctan2(v[:, 1], v[:, 0]), [0.5, -2.0], atol=1e-4)
    np.testing.assert_allclose(np.linalg.norm(v, axis=1), [25.0, 28.0], atol=1e-3)
    assert (a.trim.throttle > 0.3).all() and (a.trim.throttle < 0.8).all()


def test_flat_earth_ned_round_trips_and_has_the_wgs84_scale():
    origin = NedOrigin(47.0, 8.0, 300.0)
    ned = np.array([[1000.0, -2000.0, -50.0], [0.0, 0.0, 0.0], [-3000.0, 3000.0, 120.0]])
    lat, lon, alt = origin.to_geodetic(ned)
    np.testing.assert_allclose(origin.to_ned(lat, lon, alt), ned, atol=1e-9)
    # one degree of latitude at 47° N is 111.2 km (WGS-84 meridian arc), one of longitude 76.0 km
    one = origin.to_ned(np.deg2rad(np.array([48.0, 47.0])), np.deg2rad(np.array([8.0, 9.0])),
                        np.full(2, 300.0))
    assert one[0, 0] == pytest.approx(111_229, rel=2e-3)
    assert one[1, 1] == pytest.approx(75_960, rel=2e-3)


def test_trim_holds_altitude_within_1_m_and_speed_within_0_3_mps_for_10_s():
    a = JsbsimAirframe(np.zeros((1, 3)), 25.0, 0.0)
    fly(a, 10.0)
    assert abs(a.position_ned[0, 2]) < 1.0, a.position_ned
    assert abs(a.airspeed[0] - 25.0) < 0.3, a.airspeed
    assert abs(a.roll[0]) < 0.5 * DEG and abs(a.yaw[0]) < 0.5 * DEG
    assert a.position_ned[0, 0] == pytest.approx(250.0, abs=3.0)      # 10 s at 25 m/s, no wind
    assert a.stall_events[0] == 0 and a.overbank_events[0] == 0


def test_an_aircraft_started_in_wind_drifts_with_the_air_mass_and_a_wind_step_is_a_gust():
    calm = fly(JsbsimAirframe(np.zeros((1, 3)), 25.0, 0.0), 6.0)
    windy = JsbsimAirframe(np.zeros((1, 3)), 25.0, 0.0, wind_ned=[[0.0, 5.0, 0.0]])
    np.testing.assert_allclose(windy.velocity_ned[0, :2], [25.0, 5.0], atol=0.01)
    fly(windy, 6.0, wind=(0.0, 5.0, 0.0))
    drift = windy.position_ned[0, 1] - calm.position_ned[0, 1]
    assert drift == pytest.approx(30.0, abs=1.0), drift
    assert windy.airspeed[0] == pytest.approx(25.0, abs=0.3) and abs(windy.yaw[0]) < 1 * DEG
    # the same wind as a step at t = 0: sideslip first, the weathercock turns the nose into it
    gust = fly(JsbsimAirframe(np.zeros((1, 3)), 25.0, 0.0), 6.0, wind=(0.0, 5.0, 0.0))
    assert gust.yaw[0] < -3 * DEG


def test_same_seed_same_state_bit_for_bit_and_another_seed_differs():
    cfg = JsbsimConfig(turbulence_severity=3, turbulence_wind_20ft_mps=6.0)

    def run(seeds):
        a = JsbsimAirframe(np.array([[0.0, 0.0, 0.0], [0.0, 40.0, 0.0]]), 25.0, 0.0, config=cfg, seeds=seeds)
        fly(a, 4.0, roll=np.array([20 * DEG, -10 * DEG]), wind=(2.0, -3.0, 0.0))
        return a.state.copy(), a.position_ned

    s1, p1 = run([7, 8])
    s2, p2 = run([7, 8])
    s3, _ = run([9, 8])
    assert np.array_equal(s1, s2) and np.array_equal(p1, p2)
    assert not np.array_equal(s1[0], s3[0])
    assert np.array_equal(s1[1], s3[1])          # each aircraft's turbulence is its own stream


def test_one_step_of_dt_is_the_same_as_its_physics_steps_one_by_one():
    whole, parts = (JsbsimAirframe(np.zeros((1, 3)), 25.0, 0.0) for _ in range(2))
    wind = np.array([[1.0, -2.0, 0.0]])
    for _ in range(50):
        whole.step([0.3], [0.05], [0.6], 0.02, wind)
        for _ in range(2):
            parts.step([0.3], [0.05], [0.6], 0.01, wind)
    assert np.array_equal(whole.state, parts.state) and whole.t_s == pytest.approx(parts.t_s)


def test_a_stuck_aileron_stops_the_bank_step_and_a_hard_over_rolls_uncommanded():
    healthy = fly(JsbsimAirframe(np.zeros((1, 3)), 25.0, 0.0), 3.0, roll=30 * DEG)
    stuck = JsbsimAirframe(np.zeros((1, 3)), 25.0, 0.0)
    stuck.set_surface_faults(aileron_stuck=stuck.trim.aileron)
    fly(stuck, 3.0, roll=30 * DEG)
    assert healthy.roll[0] > 27 * DEG
    assert abs(stuck.roll[0]) < 8 * DEG, np.rad2deg(stuck.roll)     # the rudder alone rolls it a little
    over = JsbsimAirframe(np.zeros((1, 3)), 25.0, 0.0)
    over.set_surface_faults(aileron_stuck=1.0)
    fly(over, 3.0)
    assert over.roll[0] > 55 * DEG and over.overbank_events[0] == 1


def test_thrust_loss_scales_the_full_throttle_thrust_and_costs_speed():
    thrust = {}
    for loss in (0.0, 0.5, 1.0):
        a = JsbsimAirframe(np.zeros((1, 3)), 30.0, 0.0)
        a.set_faults([loss], [1.0], [1.0])
        fly(a, 3.0, throttle=1.0)
        thrust[loss] = a.thrust_lbf()[0]
    assert thrust[0.5] / thrust[0.0] == pytest.approx(0.5, abs=0.06)
    assert thrust[1.0] <= 0.0                                   # the propeller windmills
    healthy = fly(JsbsimAirframe(np.zeros((1, 3)), 25.0, 0.0), 8.0)
    weak = JsbsimAirframe(np.zeros((1, 3)), 25.0, 0.0)
    weak.set_faults([0.5], [1.0], [1.0])
    fly(weak, 8.0)                                              # same pitch, same throttle lever
    assert weak.airspeed[0] < healthy.airspeed[0] - 1.0, (weak.airspeed, healthy.airspeed)


def test_a_stuck_elevator_stops_the_pitch_step():
    a = JsbsimAirframe(np.zeros((1, 3)), 25.0, 0.0)
    a.set_surface_faults(elevator_stuck=a.trim.elevator)
    theta0 = a.trim.pitch_rad[0]
    fly(a, 1.5, pitch=theta0 + 5 * DEG)
    assert a.pitch[0] - theta0 < 1 * DEG


def test_the_stall_counter_counts_entries_into_a_stall():
    a = JsbsimAirframe(np.zeros((1, 3)), 25.0, 0.0)
    assert a.stall_speed_mps[0] == pytest.approx(16.4, abs=0.3)
    fly(a, 6.0)
    assert a.stall_events[0] == 0
    a.set_surface_faults(elevator_stuck=-1.0)          # full up elevator stuck, full power: it stalls
    fly(a, 4.0, throttle=1.0)
    assert a.alpha.max() > a.stall_alpha_rad or a.stall_events[0] >= 1
    assert 1 <= a.stall_events[0] <= 10 and a.stall_events.dtype.kind == "i"


def test_the_additive_acceleration_is_a_force_declared_in_a_user_aircraft_directory(tmp_path):
    # a user's aircraft directory: the wheel's J3Cub with the one external force added
    stock = Path(load_jsbsim().get_default_root_dir()) / "aircraft" / "J3Cub"
    shutil.copytree(stock, tmp_path / "aircraft" / "J3Cub")
    xml = tmp_path / "aircraft" / "J3Cub" / "J3Cub.xml"
    xml.write_text(xml.read_text().replace("</fdm_config>", additive_force_xml() + "</fdm_config>"))
    cfg = JsbsimConfig(root_dir=str(tmp_path))

    def east_after_3_s(extra):
        a = JsbsimAirframe(np.zeros((1, 3)), 25.0, 0.0, config=cfg)
        assert a.has_additive_force
        for _ in range(150):
            a.step([0.0], a.trim.pitch_rad, a.trim.throttle, DT, None, np.array([extra]))
        return a.position_ned[0, 1]

    assert abs(east_after_3_s((0.0, 0.0, 0.0))) < 0.1
    # 2 m/s² east for 3 s: ½ a t² = 9 m, less what the weathercock turn gives back
    assert 7.0 < east_after_3_s((0.0, 2.0, 0.0)) < 9.5
    stock_model = JsbsimAirframe(np.zeros((1, 3)), 25.0, 0.0)
    assert not stock_model.has_additive_force
    stock_model.step([0.0], [0.0], [0.5], DT, None, np.zeros((1, 3)))       # zero is fine without the force
    with pytest.raises(JsbsimModelError, match="declares no force"):
        stock_model.step([0.0], [0.0], [0.5], DT, None, np.array([[0.0, 1.0, 0.0]]))


def test_commands_are_clamped_never_refused_and_inputs_are_checked():
    a = JsbsimAirframe(np.zeros((1, 3)), 25.0, 0.0)
    fly(a, 2.0, roll=np.nan, throttle=7.0)
    assert abs(a.roll[0]) < 1 * DEG and a.throttle[0] == 1.0
    with pytest.raises(ValueError, match="multiple of the physics step"):
        a.step([0.0], [0.0], [0.5], 0.0123, np.zeros((1, 3)))
    with pytest.raises(ValueError, match=r"wind_ned: expected a finite \(1, 3\)"):
        a.step([0.0], [0.0], [0.5], DT, np.zeros((2, 3)))
    with pytest.raises(ValueError, match="thrust_loss"):
        a.set_faults([1.5], [1.0], [1.0])
    with pytest.raises(ValueError, match="physics_rate_hz"):
        JsbsimConfig(physics_rate_hz=0.0)


def test_trim_below_the_stall_speed_fails_with_a_typed_error():
    with pytest.raises(JsbsimTrimFailed, match="trim failed at 14.0 m/s"):
        JsbsimAirframe(np.zeros((1, 3)), 14.0, 0.0)
    with pytest.raises(MavformError, match="no-such-plane"):
        JsbsimAirframe(np.zeros((1, 3)), 25.0, 0.0, config=JsbsimConfig(model="no-such-plane"))


def test_missing_jsbsim_is_one_line_saying_how_to_install_it(monkeypatch):
    real = importlib.import_module

    def fake(name, *args, **kwargs):
        if name == "jsbsim":
            raise ModuleNotFoundError("No module named 'jsbsim'")
        return real(name, *args, **kwargs)

    monkeypatch.setattr(jsbsim_airframe.importlib, "import_module", fake)
    with pytest.raises(JsbsimMissing) as info:
        load_jsbsim()
    message = str(info.value)
    assert "pip install 'mavform[jsbsim]'" in message and "\n" not in message
    assert isinstance(info.value, MavformError) and isinstance(info.value, ImportError)
    assert info.value.__cause__ is None and info.value.__suppress_context__
    with pytest.raises(JsbsimMissing):
        JsbsimAirframe(np.zeros((1, 3)), 25.0, 0.0)


def test_the_turn_trim_writes_nothing_on_stdout(capfd):
    """JSBSim's turn trim prints its target load factor and turn rate on std::cout (file descriptor 1, under
    Python's sys.stdout): 42 lines of numbers on a 1 + 20 fleet's terminal. Silenced; Python's own output kept."""
    print("before")
    JsbsimAirframe(np.zeros((2, 3)), 25.0, 0.0, roll_rad=np.array([20 * DEG, -15 * DEG]))
    print("after")
    assert capfd.readouterr().out == "before\nafter\n"


def test_an_unknown_model_is_one_line_listing_the_models_there():
    with pytest.raises(JsbsimModelError) as err:
        JsbsimAirframe([[0.0, 0.0, -300.0]], 25.0, 0.0, config=JsbsimConfig(model="Nope"))
    msg = str(err.value)
    assert msg.startswith("model 'Nope': not found or not loadable") and "\n" not in msg
    listed = msg.split("; the models there: ")[1].split(", ")
    assert {"J3Cub", "c172x", "c172p", "pa28"} <= set(listed) and "Nope" not in listed
