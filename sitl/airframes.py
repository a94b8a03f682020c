"""The fleet's airframe choice (``mavform-sitl --airframe ideal|realistic|jsbsim:<model>``); pure.

* ``ideal`` — the paper's point mass (:mod:`mavform.plant.physics`), stepped by :class:`sitl.fleet_model.
  FleetModel` itself: today's fleet, bit for bit (the default).
* ``realistic`` — :class:`mavform.plant.airframe.PointMassAirframe` for every vehicle in one vectorised
  object (:class:`RealisticFleet`): attitude loops with time constants and rate limits, thrust, drag polar,
  stall. What each vehicle flies, per axis: the attitude targets an external controller forced
  (:meth:`sitl.vehicle_attitude.AttitudeEndpoint.attitude_targets`), else its command u (an ``accel``
  setpoint or its own guidance) through the vehicle's own inner loop (the airframe's accel mapping).
* ``jsbsim:<model>`` — :class:`sitl.jsbsim_airframe.JsbsimAirframe` behind the same wrapper (lazy import).

**Faults and wind where they act.** The scenario's / ``SIM_FLT_*`` loss factor δ becomes a thrust loss δ and an
attitude-loop effectiveness 1 − δ (the airframe's :meth:`set_faults`); the additive fault u_a and the paper's
disturbance d (an acceleration, m/s²) enter as ``extra_accel_ned``. The air mass is still (no wind velocity):
the paper's d is already the wind's effect.

**The echo** (POSITION_TARGET_LOCAL_NED of each sample): for an attitude-flown airframe there is no commanded
acceleration to echo, so each follower echoes the inertial acceleration its attitude and throttle actually
produced over the step that ended at the sample, **as a healthy airframe in still air would have produced
it**: a twin of the airframe, without faults and without u_a + d, is stepped from the same state with the same
commands (Δv/dt, ENU). The fault detector then sees, in the sample against the echo, exactly the fault and the
disturbance (f + d of (4)), never the airframe's own lag. The leader echoes its command, as on the ideal
airframe (the followers' feed-forward).
"""

from __future__ import annotations

import numpy as np

from mavform.errors import MavformError
from mavform.frames import enu_to_ned, ned_to_enu
from mavform.plant import physics
from mavform.plant.airframe import AirframeParams, PointMassAirframe

AIRFRAMES = ("ideal", "realistic", "jsbsim:<model>")
JSBSIM_PREFIX = "jsbsim:"


class AirframeError(MavformError, ValueError):
    """An unknown airframe name."""


def check_airframe(name: str) -> str:
    """``name`` if it is an airframe this SITL flies; :class:`AirframeError` naming the choices otherwise."""
    if name in ("ideal", "realistic") or (name.startswith(JSBSIM_PREFIX) and len(name) > len(JSBSIM_PREFIX)):
        return name
    raise AirframeError(f"--airframe: expected one of {', '.join(AIRFRAMES)}, got {name!r}")


class RealisticFleet:
    """Every vehicle's realistic airframe (one vectorised :class:`PointMassAirframe`) and its twin for the echo.

    ``step`` advances one fleet step; afterwards ``state`` (:class:`mavform.plant.physics.State`, ENU) is what
    the vehicles' guidance and telemetry read, ``echo_enu`` (n, 3) the healthy acceleration of that step,
    ``stall_events`` / ``overbank_events`` (n,) the airframe's counters.
    """

    def __init__(self, state: physics.State, params: AirframeParams = AirframeParams(), accel_enu=None):
        """``accel_enu`` (n, 3) or (3,): the acceleration each vehicle is flying at the start, which its attitude
        and throttle are trimmed for (None: straight and level; the fleet gives its leader's path's)."""
        pos, vel = enu_to_ned(state.position), enu_to_ned(state.velocity)
        n = self._n = pos.shape[0]
        accel = None if accel_enu is None else enu_to_ned(np.broadcast_to(accel_enu, (n, 3)))
        #: rows 0..n-1 the vehicles, rows n..2n-1 their healthy twins (one vectorised call steps both)
        self.airframe = PointMassAirframe(np.vstack([pos, pos]), np.vstack([vel, vel]), params,
                                          accel_ned=None if accel is None else np.vstack([accel, accel]))
        self.state = state
        self.echo_enu = np.zeros((n, 3))
        self._twins = np.arange(2 * n) >= n

    @property
    def n(self) -> int:
        return self._n

    def bind(self, fleet_model) -> None:
        """Give each of ``fleet_model.vehicles`` its airframe's state (``Vehicle.airframe_probe``: airspeed,
        height up, climb up, roll) and polar (``airframe_params``), which ArduPlane's guided speed/height loop
        for the slew targets reads (sitl/tecs.py). The fleet model binds itself once its vehicles exist."""
        af = self.airframe
        for i, v in enumerate(fleet_model.vehicles[:self._n]):
            v.airframe_params = af.params
            v.airframe_probe = (lambda i=i: (float(af.airspeed[i]), float(-af.position_ned[i, 2]),
                                             float(-af.velocity_ned[i, 2]), float(af.roll[i])))

    def step(self, u_enu: np.ndarray, targets: np.ndarray, faults: physics.Faults, wind: physics.Wind,
             tau: np.ndarray, released: np.ndarray, dt: float) -> physics.State:
        """One step of ``dt`` s: ``u_enu`` (n, 3) the commands in force, ``targets`` (n, 3) roll, pitch, throttle
        forced (NaN: from u), faults and wind at the flight times ``tau`` (n,); vehicles not ``released`` stay."""
        af, n = self.airframe, self._n
        snap = af.snapshot()
        af.restore(tuple(np.concatenate([x[:n], x[:n]]) for x in snap), self._twins)   # twins := vehicles
        snap = af.snapshot()
        v0 = af.velocity_ned[:n].copy()
        delta = np.clip(faults.loss(tau), 0.0, 1.0)
        healthy = np.zeros(n)
        af.set_faults(np.concatenate([delta, healthy]), np.concatenate([1.0 - delta, healthy + 1.0]),
                      np.concatenate([1.0 - delta, healthy + 1.0]))
        extra = enu_to_ned(faults.additive(tau) + wind.value(tau))
        accel = enu_to_ned(u_enu)
        tt = np.vstack([targets, targets])
        af.step_mixed(tt[:, 0], tt[:, 1], tt[:, 2], np.vstack([accel, accel]), dt,
                      extra_accel_ned=np.vstack([extra, np.zeros((n, 3))]))
        healthy_ned = (af.velocity_ned[n:] - v0) / dt
        if not released.all():
            af.restore(snap, np.concatenate([~released, ~released]))
            healthy_ned[~released] = 0.0
        self.echo_enu = ned_to_enu(healthy_ned)
        self.state = physics.State.from_position_velocity(ned_to_enu(af.position_ned[:n]),
                                                          ned_to_enu(af.velocity_ned[:n]))
        return self.state

    def attitude(self):
        """Telemetry of the airframe: roll, pitch, yaw (rad, NED), airspeed (m/s), throttle (%), each (n,)."""
        af, n = self.airframe, self._n
        return af.roll[:n], af.pitch[:n], af.yaw[:n], af.airspeed[:n], af.throttle[:n] * 100.0

    @property
    def stall_events(self) -> np.ndarray:
        return self.airframe.stall_events[:self._n]

    @property
    def overbank_events(self) -> np.ndarray:
        return self.airframe.overbank_events[:self._n]
