"""``mavform-sitl --airframe jsbsim:<model>`` (issue 14): the fleet's vehicles as JSBSim aircraft behind the same
wrapper as :class:`sitl.airframes.RealisticFleet`; pure but for JSBSim itself (no clock: time advances only by
the caller's ``dt``; the turbulence generators are seeded from the scenario's seed, so a lockstep run is the
same bit for bit for a seed).

Imported only for a ``jsbsim:`` airframe (``jsbsim`` is an optional extra: without it the fleet stops with one
line, ``pip install 'mavform[jsbsim]'``, :class:`sitl.jsbsim_airframe.JsbsimMissing`).

What each aircraft flies, per axis: the attitude targets an external controller forced, else its command u
(its own guidance, or an ``accel`` setpoint) mapped to roll, pitch and throttle once per step by
:func:`mavform.adapters.attitude.accel_to_attitude` with the model's profile where there is one
(:func:`mavform.adapters.attitude.profile_for_airframe`).

**The additive force.** A stock model declares no external force, so the fleet loads a copy of the wheel's
model with :func:`sitl.jsbsim_airframe.additive_force_xml` added (built in a temporary directory, read when
the aircraft are built, removed after): the paper's additive fault u_a and disturbance d act on every vehicle,
as on the point masses. A user's model that is not in the wheel is loaded as it is (no u_a, no d).

**The echo** (POSITION_TARGET_LOCAL_NED): the acceleration a *healthy* aircraft would have produced over the
step, in still air. JSBSim's state cannot be copied into another ``FGFDMExec`` (the integrators' history, the
engine, the actuators), so each vehicle has a **healthy twin** built identically (same model, trim, seed) and
stepped with the same attitude and throttle commands and the same disturbance d, without the faults (δ, the
surface faults, u_a); the echo is the twin's Δv/dt less d. Until a vehicle's fault the twin is the vehicle bit
for bit, so the residual the detector sees is d exactly (f + d of (4) with f = 0), never the airframe's lag;
after it the vehicle leaves its twin by the fault's effect, which is what the detector is for. (d is given to
the twin so that a healthy twin does not drift from its vehicle by ∫∫d; the twin without d would make the
echo's error grow without bound.) The cost is a second aircraft per vehicle (≈ 6 µs per JSBSim step).

**The first step.** The fleet reports the scenario's initial state until the first step (the vehicles wait
DISARMED, not stepped); JSBSim trims each aircraft level at that speed and heading, so the scenario's initial
climb-rate error is gone after the first step: that step's echo is measured from the reported velocity, so
the jump is an echoed acceleration, not a fault.

**Surface faults by parameter** (:data:`mavform.link.params.SURFACE_PARAMS`, JSBSim scenarios):
``SIM_FLT_AIL_EFF`` / ``SIM_FLT_ELV_EFF`` ∈ [0, 1] (1 healthy; 0 = the surface stuck at its trim) multiply
the aileron / elevator effectiveness 1 − δ; ``SIM_FLT_AIL_BIAS`` ∈ [−1, 1] an aileron offset (a partial
hard-over). The fleet reads them from the vehicles' parameters at every step (:meth:`JsbsimFleet.bind`).

Differences from the realistic point mass, stated: the aircraft are not held on a launch rail (they are not
stepped until someone is armed; from then all fly, disarmed ones their own guidance).
"""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

import numpy as np

from mavform.adapters.attitude import AttitudeProfile, accel_to_attitude, profile_for_airframe
from mavform.frames import enu_to_ned, ned_to_enu
from mavform.link.params import SURFACE_PARAMS
from mavform.plant import physics
from mavform.plant.trajectory import Reference
from sitl.jsbsim_airframe import JsbsimAirframe, JsbsimConfig, additive_force_xml, load_jsbsim

#: the surface-fault parameters (sitl/params.py adds them to a JSBSim scenario's table) and their healthy values
SURFACE_DEFAULTS = {name: spec.default for name, spec in SURFACE_PARAMS.items()}


def _with_additive_force(model: str, into: Path) -> str | None:
    """A root directory under ``into`` holding the wheel's ``model`` with the additive force, and the wheel's
    shared ``engine/`` and ``systems/`` folders (most models name their engine and propeller there: c172x's
    ``eng_io320``; only J3Cub carries its own); None if the wheel has no such model."""
    wheel = Path(load_jsbsim().get_default_root_dir())
    stock = wheel / "aircraft" / model
    xml = stock / f"{model}.xml"
    if not xml.is_file():
        return None
    shutil.copytree(stock, into / "aircraft" / model)
    for shared in ("engine", "systems"):
        if (wheel / shared).is_dir():
            try:
                (into / shared).symlink_to(wheel / shared, target_is_directory=True)
            except OSError:                       # no symlinks here: a copy (a few MB, once per fleet)
                shutil.copytree(wheel / shared, into / shared)
    copy = into / "aircraft" / model / f"{model}.xml"
    copy.write_text(xml.read_text().replace("</fdm_config>", additive_force_xml() + "</fdm_config>"))
    return str(into)


class JsbsimFleet:
    """Every vehicle a JSBSim ``model`` aircraft, trimmed at its scenario initial state, and its healthy twin
    (module docstring)."""

    def __init__(self, model: str, state: physics.State, scn, physics_rate_hz: float = 100.0):
        pos = enu_to_ned(state.position)
        yaw = np.pi / 2 - state.phi                                   # NED heading from the ENU azimuth
        n = pos.shape[0]
        seeds = [int(scn.seed) * 1000 + k for k in range(n)]
        profile = profile_for_airframe(f"jsbsim:{model}") or AttitudeProfile()
        # on the leader's path at t = 0 (as sitl.airframes.RealisticFleet): each aircraft starts in the turn's
        # bank, the attitude mapping's roll for the path's acceleration at its velocity, not wings level
        a0 = np.broadcast_to(Reference.from_leader(scn.leader).at(0.0)[2], (n, 3))
        roll = accel_to_attitude(enu_to_ned(a0), enu_to_ned(state.velocity), profile).roll
        with tempfile.TemporaryDirectory(prefix="mavform-jsbsim-") as tmp:
            root = _with_additive_force(model, Path(tmp))
            config = JsbsimConfig(model=model, root_dir=root, physics_rate_hz=physics_rate_hz)
            self.airframe = JsbsimAirframe(pos, state.speed, yaw, config=config, seeds=seeds, roll_rad=roll)
            self.twin = JsbsimAirframe(pos, state.speed, yaw, config=config, seeds=seeds, roll_rad=roll)
        self.profile = profile
        self._n = n
        self._reported_v = enu_to_ned(state.velocity).copy()        # what the fleet reports before step 1
        self.state = physics.State.from_position_velocity(ned_to_enu(self.airframe.position_ned),
                                                          ned_to_enu(self.airframe.velocity_ned))
        self.echo_enu = np.zeros((n, 3))
        self._vehicles: list = []                 # the fleet model's vehicles (bind), whose parameters are read

    def bind(self, fleet_model) -> None:
        """Read the surface-fault parameters from ``fleet_model.vehicles`` (the fleet model binds itself once its
        vehicles exist; unbound: no such faults)."""
        self._vehicles = fleet_model.vehicles[:self._n]

    @property
    def n(self) -> int:
        return self._n

    def _surface_params(self) -> dict[str, np.ndarray]:
        out = {k: np.full(self._n, v) for k, v in SURFACE_DEFAULTS.items()}
        for i, v in enumerate(self._vehicles):
            for k in SURFACE_DEFAULTS:
                out[k][i] = v.params.get(k, SURFACE_DEFAULTS[k])
        return out

    def step(self, u_enu, targets, faults: physics.Faults, wind: physics.Wind, tau, released, dt: float):
        af, twin = self.airframe, self.twin
        v0 = af.velocity_ned.copy()
        own = accel_to_attitude(enu_to_ned(u_enu), v0, self.profile)
        roll, pitch, thr = (np.where(np.isfinite(targets[:, k]), targets[:, k], x)
                            for k, x in enumerate((own.roll, own.pitch, own.throttle)))
        delta = np.clip(faults.loss(tau), 0.0, 1.0)
        surf = self._surface_params()
        af.set_faults(delta, (1.0 - delta) * surf["SIM_FLT_AIL_EFF"], (1.0 - delta) * surf["SIM_FLT_ELV_EFF"])
        if (surf["SIM_FLT_AIL_BIAS"] != 0).any() or af.aileron_bias.any():
            af.set_surface_faults(aileron_bias=surf["SIM_FLT_AIL_BIAS"])
        d = enu_to_ned(wind.value(tau))
        extra_vehicle = extra_twin = None
        if af.has_additive_force:
            extra_vehicle, extra_twin = enu_to_ned(faults.additive(tau)) + d, d
        tv0 = twin.velocity_ned.copy() if self._reported_v is None else self._reported_v
        self._reported_v = None
        af.step(roll, pitch, thr, dt, extra_accel_ned=extra_vehicle)
        twin.step(roll, pitch, thr, dt, extra_accel_ned=extra_twin)
        healthy = (twin.velocity_ned - tv0) / dt
        self.echo_enu = ned_to_enu(healthy if extra_twin is None else healthy - extra_twin)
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
