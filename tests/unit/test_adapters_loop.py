"""The chain end to end, without sockets: a PD law's acceleration → an attitude adapter's bytes → a pymavlink
peer → the vehicle-side rules (sitl/attitude_inputs.py) → the realistic airframe, flying a slot on the
Section 5 spiral (R 100 m, 16 m/s, climbing 1.5 m/s). It is the wiring the SITL vehicle will do, in a test."""

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as apm

from mavform.adapters import make_adapter
from mavform.adapters.base import FollowerStates
from mavform.link import wire
from mavform.plant.airframe import AirframeParams, PointMassAirframe
from sitl.attitude_inputs import ArduPlaneInputs, Px4OffboardInputs

R_M, SPEED, CLIMB = 100.0, 16.0, 1.5
OMEGA = SPEED / R_M


def slot(t, offset):
    """Position, velocity, acceleration (NED) of the slot: the leader's spiral plus a constant offset."""
    c, s = np.cos(OMEGA * t), np.sin(OMEGA * t)
    p = np.array([R_M * c, R_M * s, -100.0 - CLIMB * t]) + offset
    v = np.array([-SPEED * s, SPEED * c, -CLIMB])
    a = np.array([-SPEED * OMEGA * c, -SPEED * OMEGA * s, 0.0])
    return p, v, a


#: the two followers' slot offsets (NED, m) from the leader's spiral
OFFSETS = np.array([[-30.0, 30.0, 0.0], [-30.0, -30.0, 0.0]])


def start_airframe(params):
    """The followers' airframe at t = 0: off their slots by (4, -3, 2) m and (1, 1, 0) m/s."""
    start = [slot(0.0, o) for o in OFFSETS]
    return PointMassAirframe(np.array([s[0] + [4.0, -3.0, 2.0] for s in start]),
                             np.array([s[1] + [1.0, 1.0, 0.0] for s in start]), params)


def fly(output, params=AirframeParams(), profile=None, seconds=60.0, energy=0.5):
    offsets = OFFSETS
    dt, n = 0.02, len(offsets)
    af = start_airframe(params)
    options = {"energy_gain_per_s": energy}
    if profile is not None:
        options["profile"] = profile
    adapter = make_adapter(output, wire.Framer(1, 190), **options)
    inputs = ArduPlaneInputs(n) if output.startswith("ardupilot") else Px4OffboardInputs(n)
    peer, errors, sat = apm.MAVLink(None), [], 0
    for k in range(int(seconds / dt)):
        t = k * dt
        ref = [slot(t, o) for o in offsets]
        e = af.position_ned - np.array([r[0] for r in ref])
        de = af.velocity_ned - np.array([r[1] for r in ref])
        u = np.array([r[2] for r in ref]) - 0.16 * e - 0.8 * de
        state = FollowerStates(np.array([2, 3]), af.position_ned, af.velocity_ned,
                               slot_ned=np.array([r[0] for r in ref]))
        for row, data in adapter.encode(u, state, int(round(t * 1000))):
            m = peer.parse_buffer(data)[0]
            if m.get_type() == "SET_ATTITUDE_TARGET":
                if isinstance(inputs, ArduPlaneInputs):
                    inputs.handle_set_attitude_target(row, m.q, m.thrust, m.type_mask, t, True)
                else:
                    inputs.handle_set_attitude_target(row, m.q, m.thrust, m.type_mask, t)
        sat += int(adapter.report.saturated.sum())
        roll, pitch, thr = inputs.targets(t)
        assert not (np.isnan(roll).any() or np.isnan(pitch).any() or np.isnan(thr).any())
        af.step(roll, pitch, thr, dt, np.zeros((n, 3)))
        errors.append(np.linalg.norm(e, axis=1))
    return np.array(errors), af, sat


@pytest.mark.parametrize("output", ["px4-attitude", "ardupilot-attitude"])
def test_attitude_output_flies_the_slot_through_the_wire(output):
    errors, af, sat = fly(output)
    after = errors[int(20.0 / 0.02):]
    assert after.max() < 0.5                          # measured: 0.032 m for both
    assert af.stall_events.sum() == 0 and af.overbank_events.sum() == 0 and af.overspeed_events.sum() == 0
    assert sat == 0


def test_the_energy_loop_absorbs_a_drag_polar_that_is_only_an_estimate():
    """The sender believes C_D0 = 0.07 while the airframe has 0.1 (30 % less drag than real): max error after
    20 s, measured, 0.09 m with the loop, 5.5 m without."""
    wrong = AirframeParams().attitude_profile(cd0=0.07)
    with_loop, _, _ = fly("px4-attitude", profile=wrong, seconds=40.0, energy=0.5)
    without, _, _ = fly("px4-attitude", profile=wrong, seconds=40.0, energy=0.0)
    late = slice(int(20.0 / 0.02), None)
    assert with_loop[late].max() < 0.6 * without[late].max()
