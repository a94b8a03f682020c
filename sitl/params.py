"""A SITL vehicle's parameter set: the table (its own parameters, then the ``SIM_*`` ones of
:mod:`mavform.link.params`), the values in force, their PARAM_VALUE encoding, and the mapping between the
``SIM_FLT_*`` parameters and the vehicle's row of :class:`~mavform.plant.physics.Faults`; pure.

The order of :func:`param_specs` is the PARAM_VALUE index (docs/sitl.md "Parameters"): the autopilot profile's own
parameters (:meth:`sitl.profiles.Profile.own_params`), then the ``SIM_*`` ones. Values are REAL32, or INT32 for
the integer parameters, encoded as the profile says (PX4 bytewise, ArduPilot C cast:
:func:`sitl.profiles.encode_param`; a PARAM_SET is decoded by the vehicle's own type of the parameter, as PX4 does).
Every value is validated by
:meth:`mavform.link.params.ParamSpec.check`, the same check ``gcs_scripts/inject_fault`` makes before it sends.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from mavform.frames import enu_to_ned, ned_to_enu
from mavform.link.codec import mavlink
from mavform.link.params import FAULT_PARAM_NAMES, SIM_PARAMS, SURFACE_PARAMS, ParamSpec, ParamValueError
from mavform.plant.world import wind_seed
from sitl.profiles import PX4, ParamEncoding, Profile, decode_param, encode_param

__all__ = ["FAULT_PARAM_NAMES", "ParamSpec", "Parameters", "fault_of_params", "param_specs", "params_of_fault"]


def param_specs(index: int, scn, profile: Profile = PX4) -> tuple[ParamSpec, ...]:
    """The parameter table of vehicle ``index`` (0 = leader); the order is the PARAM_VALUE index.

    The ``SIM_*`` rows are :data:`~mavform.link.params.SIM_PARAMS` with the scenario's defaults: SIM_ACC_MAX the
    command limit, SIM_DIST_MAX the disturbance bound d̄ (0 for the leader), SIM_DIST_SEED the wind seed."""
    own = profile.own_params(index + 1)
    from_scenario = {
        "SIM_ACC_MAX": float(scn.command_limit_mps2),
        "SIM_DIST_MAX": 0.0 if index == 0 else float(scn.disturbance.d_bar_mps2),
        "SIM_DIST_SEED": wind_seed(scn, index),
    }
    sim = tuple(replace(spec, default=from_scenario[name]) if name in from_scenario else spec
                for name, spec in SIM_PARAMS.items())
    if str(scn.control.airframe).startswith("jsbsim:"):
        sim += tuple(SURFACE_PARAMS.values())      # read by sitl/jsbsim_fleet.py at every step
    return own + sim


class Parameters:
    """The parameters of one vehicle: ``values`` (name -> float, in force), the table, the PARAM_VALUE encoding."""

    def __init__(self, specs: tuple[ParamSpec, ...], encoding: ParamEncoding = ParamEncoding.BYTEWISE):
        self.specs = specs
        self.encoding = encoding
        self._index = {s.name: (i, s) for i, s in enumerate(specs)}
        self.values = {s.name: float(s.default) for s in specs}

    def __contains__(self, name: str) -> bool:
        return name in self._index

    def __len__(self) -> int:
        return len(self.specs)

    def spec(self, name: str) -> ParamSpec:
        return self._index[name][1]

    def name_at(self, index: int) -> str | None:
        """The name of PARAM_VALUE index ``index`` (None out of range)."""
        return self.specs[index].name if 0 <= index < len(self.specs) else None

    def value_message(self, name: str):
        """PARAM_VALUE of ``name`` with the value in force."""
        i, spec = self._index[name]
        return mavlink.MAVLink_param_value_message(
            name.encode(), encode_param(self.values[name], spec.is_int, self.encoding), spec.mav_type,
            len(self.specs), i)

    def decode(self, name: str, raw: float) -> float:
        """The value a PARAM_SET of ``name`` carries (``raw``: its param_value field)."""
        return decode_param(raw, self.spec(name).is_int, self.encoding)

    def accept(self, name: str, value: float) -> bool:
        """Set ``name`` to ``value`` if its spec accepts it (read-only ones keep their value); False otherwise,
        and nothing changed."""
        spec = self.spec(name)
        try:
            v = spec.check(value)
        except ParamValueError:
            return False
        if spec.minimum == spec.maximum and v != spec.default:
            return False
        self.values[name] = v
        return True


def fault_of_params(p: dict, flight_time_s: float) -> dict:
    """The keyword arguments of :meth:`~mavform.plant.physics.Faults.set` for the fault the ``SIM_FLT_*``
    values ``p`` define; SIM_FLT_START −1 is the flight time of the change, ``flight_time_s``."""
    start = p["SIM_FLT_START"]
    omega = 2.0 * math.pi * p["SIM_FLT_FREQ"]
    return dict(amplitude=ned_to_enu(np.array([p["SIM_FLT_AX"], p["SIM_FLT_AY"], p["SIM_FLT_AZ"]])),
                shape=(int(p["SIM_FLT_SHAPE"]),) * 3, omega=(omega,) * 3, delta=p["SIM_FLT_DELTA"],
                onset=flight_time_s if start < 0 else start)


def params_of_fault(faults, i: int) -> dict:
    """The ``SIM_FLT_*`` values of row ``i`` of ``faults``, where expressible: amplitude (NED), δ and start
    always; shape and frequency only if every active axis shares them."""
    p = {}
    for name, a in zip(("SIM_FLT_AX", "SIM_FLT_AY", "SIM_FLT_AZ"), enu_to_ned(faults.amplitude[i]).tolist()):
        p[name] = a
    p["SIM_FLT_DELTA"] = float(faults.delta[i])
    p["SIM_FLT_START"] = float(faults.onset[i])
    used = faults.amplitude[i] != 0
    shapes = set(faults.shape[i][used].tolist())
    omegas = set(faults.omega[i][used & (faults.shape[i] % 2 == 1)].tolist())
    if len(shapes) == 1:
        p["SIM_FLT_SHAPE"] = float(shapes.pop())
    if len(omegas) == 1:
        p["SIM_FLT_FREQ"] = omegas.pop() / (2.0 * math.pi)
    return p
