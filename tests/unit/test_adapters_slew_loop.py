"""The ``ardupilot-slew`` chain without sockets: a PD law's acceleration → the adapter's COMMAND_INTs → a
pymavlink peer → ArduPlane's slew rules (``ArduPlaneSlew``: the heading through guidedHeading's bank) and its
speed/height loop (``sitl/tecs.py``) → the realistic airframe, flying a slot on the Section 5 spiral (R 100 m,
16 m/s, climbing 1.5 m/s), as tests/unit/test_adapters_loop.py does for the attitude outputs."""

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as apm

from mavform.adapters import make_adapter
from mavform.adapters.base import FollowerStates
from mavform.link import wire
from mavform.plant.airframe import AirframeParams
from sitl.attitude_inputs import MAV_RESULT_ACCEPTED, ArduPlaneSlew
from sitl.tecs import SlewTecs
from test_adapters_loop import OFFSETS, slot, start_airframe


def fly(seconds=60.0, kp=0.16, kv=0.8, **adapter_options):
    offsets = OFFSETS
    dt, n, params = 0.02, len(offsets), AirframeParams()
    af = start_airframe(params)
    adapter = make_adapter("ardupilot-slew", wire.Framer(1, 190), **adapter_options)
    slew, tecs = ArduPlaneSlew(n), [SlewTecs(params) for _ in range(n)]
    peer, errors, results = apm.MAVLink(None), [], []
    for k in range(int(seconds / dt)):
        t = k * dt
        ref = [slot(t, o) for o in offsets]
        e = af.position_ned - np.array([r[0] for r in ref])
        de = af.velocity_ned - np.array([r[1] for r in ref])
        u = np.array([r[2] for r in ref]) - kp * e - kv * de
        state = FollowerStates(np.array([2, 3]), af.position_ned, af.velocity_ned)
        for row, data in adapter.encode(u, state, int(round(t * 1000))):
            m = peer.parse_buffer(data)[0]
            results.append(slew.handle(row, m.command, m.frame, m.param1, m.param2, m.param3, m.z, True))
        v = af.velocity_ned
        roll = np.where(np.isnan(slew.heading_rad), 0.0, slew.roll(np.arctan2(v[:, 1], v[:, 0])))
        pitch, thr = np.zeros(n), np.zeros(n)
        for i in range(n):
            pitch[i], thr[i] = tecs[i].update(t, slew.airspeed_mps[i], slew.airspeed_slew_mps2[i],
                                              slew.altitude_m[i], slew.climb_rate_mps[i], float(af.airspeed[i]),
                                              float(-af.position_ned[i, 2]), float(-v[i, 2]), float(af.roll[i]))
        af.step(roll, pitch, thr, dt, np.zeros((n, 3)))
        errors.append(np.linalg.norm(e, axis=1))
    return np.array(errors), af, results


#: measured 0.748 m (0.032 m through the attitude outputs: this is the coarsest output, a few targets a second
#: and ArduPlane's 5 s TECS). 1.605 m when one axis per vehicle went every 200 ms and the targets were anchored
#: at the measured state (mavform/adapters/ardupilot_slew.py); deterministic, no socket
SLEW_CHAIN_MAX_M = 1.0


def test_slew_output_flies_the_slot_through_the_wire():
    errors, af, results = fly()
    assert set(results) == {MAV_RESULT_ACCEPTED}
    after = errors[int(20.0 / 0.02):]
    print(f"\nslew chain: max error after 20 s {after.max():.3f} m, at 60 s {errors[-1].max():.3f} m")
    assert after.max() < SLEW_CHAIN_MAX_M
    assert af.stall_events.sum() == 0 and af.overbank_events.sum() == 0 and af.overspeed_events.sum() == 0

