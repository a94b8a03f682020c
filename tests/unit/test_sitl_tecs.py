"""ArduPlane GUIDED's speed/height loop for the slew targets (sitl/tecs.py) on the realistic airframe."""

import math

import numpy as np

from mavform.plant.airframe import AirframeParams, PointMassAirframe
from sitl.tecs import SlewTecs

DT = 0.02


def run(seconds, targets, roll=lambda t: 0.0):
    p = AirframeParams()
    af = PointMassAirframe(np.array([[0.0, 0.0, -100.0]]), np.array([[16.0, 0.0, 0.0]]), p)
    tecs, out = SlewTecs(p), []
    for k in range(int(seconds / DT)):
        t = k * DT
        pitch, thr = tecs.update(t, *targets(t), float(af.airspeed[0]), float(-af.position_ned[0, 2]),
                                 float(-af.velocity_ned[0, 2]), float(af.roll[0]))
        af.step([roll(t)], [pitch], [thr], DT, None)
        out.append((t, float(af.airspeed[0]), float(-af.position_ned[0, 2]), pitch, thr))
    return np.array(out), af, tecs


def test_without_targets_it_holds_trim():
    out, af, _ = run(10.0, lambda t: (math.nan, 0.0, math.nan, 0.0))
    assert np.abs(out[:, 1] - 16.0).max() < 0.05 and np.abs(out[:, 2] - 100.0).max() < 0.05


def test_airspeed_slews_at_the_commanded_rate_and_height_at_the_commanded_climb_rate():
    out, af, tecs = run(30.0, lambda t: (18.0 if t >= 2 else math.nan, 1.0, 110.0 if t >= 10 else math.nan, 2.0),
                        roll=lambda t: math.radians(20.0) if t >= 20 else 0.0)
    t, v, h = out[:, 0], out[:, 1], out[:, 2]
    assert abs(np.interp(3.0, t, v) - 17.0) < 0.1 and abs(np.interp(4.5, t, v) - 18.0) < 0.1   # 1 m/s² slew
    assert abs(np.interp(14.0, t, h) - 108.0) < 0.5                                              # 2 m/s climb
    late = t >= 17
    assert np.abs(h[late] - 110.0).max() < 1.5 and np.abs(v[late] - 18.0).max() < 0.7           # 20° turn too
    assert np.all(out[:, 4] >= 0.0) and np.all(out[:, 4] <= 1.0)
    assert np.all(np.degrees(out[:, 3]) <= 15.0 + 1e-9) and np.all(np.degrees(out[:, 3]) >= -25.0 - 1e-9)
    assert af.stall_events.sum() == 0


def test_the_speed_demand_rate_is_limited_by_the_energy_rates():
    """TECS's _update_speed_demand: at most 0.5·CLMB_MAX·g/V up (1.5 m/s² at 16 m/s), whatever the slew."""
    out, _, _ = run(3.0, lambda t: (22.0, 1000.0, math.nan, 0.0))
    t, v = out[:, 0], out[:, 1]
    rate = (np.interp(2.0, t, v) - np.interp(1.0, t, v))
    assert 1.2 < rate < 1.6
