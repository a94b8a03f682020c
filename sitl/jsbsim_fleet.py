"""``mavform-sitl --airframe jsbsim:<model>`` (issue 14): the fleet's vehicles as JSBSim aircraft behind the same
wrapper as :class:`sitl.airframes.RealisticFleet`; pure but for JSBSim itself (no clock: time advances only by
the caller's ``dt``; the turbulence generators are seeded from the scenario's seed, so a lockstep run is the
same bit for bit for a seed).

Imported only for a ``jsbsim:`` airframe (``jsbsim`` is an optional extra: without it the fleet stops with one
line, ``pip install 'mavform[jsbsim]'``, :class:`sitl.jsbsim_airframe.JsbsimMissing`).

What each aircraft flies, per axis: the attitude targets an external controller forced, else its command u
(its own guidance, or an ``accel`` setpoint) mapped to roll, pitch and throttle once per step by
:func:`mavform.adapters.attitude.accel_to_attitude` with the default profile (the mapping's aerodynamic
estimates are the point mass's, not the model's: the vehicle's own guidance is only a fallback here).

Differences from the realistic point mass, stated:

* the aircraft fly from t = 0 (no launch rail: a JSBSim aircraft cannot be held in the air); disarmed ones fly
  their own guidance;
* faults: δ is a thrust loss and a surface effectiveness loss (:meth:`JsbsimAirframe.set_faults`); the additive
  fault u_a and the paper's disturbance d are applied only to a model that declares the additive force
  (:func:`sitl.jsbsim_airframe.additive_force_xml`), not to the stock models;
* the echo is the acceleration the aircraft produced over the step less the additive part applied (there is no
  healthy twin of a JSBSim aircraft): a δ fault is then in the echo, and the fault detector does not see it.
"""

from __future__ import annotations

import numpy as np

from mavform.adapters.attitude import AttitudeProfile, accel_to_attitude
from mavform.frames import enu_to_ned, ned_to_enu
from mavform.plant import physics
from sitl.jsbsim_airframe import JsbsimAirframe, JsbsimConfig


class JsbsimFleet:
    """Every vehicle a JSBSim ``model`` aircraft, trimmed at its scenario initial state (module docstring)."""

    def __init__(self, model: str, state: physics.State, scn, physics_rate_hz: float = 100.0):
        pos = enu_to_ned(state.position)
        yaw = np.pi / 2 - state.phi                                   # NED heading from the ENU azimuth
        n = pos.shape[0]
        self.airframe = JsbsimAirframe(pos, state.speed, yaw,
                                       config=JsbsimConfig(model=model, physics_rate_hz=physics_rate_hz),
                                       seeds=[int(scn.seed) * 1000 + k for k in range(n)])
        self.profile = AttitudeProfile()
        self._n = n
        self.state = physics.State.from_position_velocity(ned_to_enu(self.airframe.position_ned),
                                                          ned_to_enu(self.airframe.velocity_ned))
        self.echo_enu = np.zeros((n, 3))

    @property
    def n(self) -> int:
        return self._n

    def step(self, u_enu, targets, faults: physics.Faults, wind: physics.Wind, tau, released, dt: float):
        af = self.airframe
        v0 = af.velocity_ned.copy()
        own = accel_to_attitude(enu_to_ned(u_enu), v0, self.profile)
        roll, pitch, thr = (np.where(np.isfinite(targets[:, k]), targets[:, k], x)
                            for k, x in enumerate((own.roll, own.pitch, own.throttle)))
        delta = np.clip(faults.loss(tau), 0.0, 1.0)
        af.set_faults(delta, 1.0 - delta, 1.0 - delta)
        extra = None
        if af.has_additive_force:
            extra = enu_to_ned(faults.additive(tau) + wind.value(tau))
        af.step(roll, pitch, thr, dt, extra_accel_ned=extra)
        produced = (af.velocity_ned - v0) / dt
        self.echo_enu = ned_to_enu(produced if extra is None else produced - extra)
        self.state = physics.State.from_position_velocity(ned_to_enu(af.position_ned),
                                                          ned_to_enu(af.velocity_ned))
        return self.state

    def attitude(self):
        af = self.airframe
        return af.roll, af.pitch, af.yaw, af.airspeed, af.throttle * 100.0

    @property
    def stall_events(self) -> np.ndarray:
        return self.airframe.stall_events

    @property
    def overbank_events(self) -> np.ndarray:
        return self.airframe.overbank_events
