"""The ``SIM_*`` parameters on the wire (DESIGN §4): the one table of names, defaults, ranges and types, and its
validator. Pure.

Faults and disturbances are injected ArduPilot-style, by parameter, so any ground station can do it
(``param set SIM_FLT_AX 2`` in MAVProxy). The SITL vehicle (``sitl/params.py``) serves these parameters and
refuses what :func:`check_param` refuses; ``gcs_scripts/inject_fault`` checks a request with the same function
before it sends it. A parameter's ``default`` is the value of a vehicle without a scenario; the vehicle takes
``SIM_ACC_MAX`` (the command limit), ``SIM_DIST_MAX`` (d̄, 0 for the leader) and ``SIM_DIST_SEED``
(``mavform.plant.world.wind_seed``) from its scenario (see ``docs/sitl.md``).

Types on the wire: REAL32, or INT32 for the integer parameters (``is_int``), whose value goes in PARAM_VALUE's
float field as the autopilot does it (:class:`ParamEncoding`: PX4 bytewise, ArduPilot C cast; the vehicle's
AUTOPILOT_VERSION capabilities say which, ``MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE`` / ``_C_CAST``).
"""

from __future__ import annotations

import enum
import math
import struct
from dataclasses import dataclass

from mavform.errors import MavformError
from mavform.link.codec import mavlink


class ParamValueError(MavformError, ValueError):
    """A parameter value outside its range, not an integer where one is needed, non-finite, or an unknown name;
    the message names the parameter, its range and the value."""


@dataclass(frozen=True)
class ParamSpec:
    """One parameter: ``minimum <= value <= maximum`` (or one of ``allowed_extra``), an integer if ``is_int``."""

    name: str
    default: float
    minimum: float
    maximum: float
    is_int: bool = False
    doc: str = ""
    allowed_extra: tuple[float, ...] = ()   # values allowed outside [minimum, maximum] (e.g. -1 = "at once")

    @property
    def range_text(self) -> str:
        """The accepted values as a user reads them: ``0 .. 1000000 or -1``."""
        kind = "an integer " if self.is_int else ""
        return f"{kind}{_num(self.minimum)} .. {_num(self.maximum)}" + "".join(f" or {_num(v)}"
                                                                            for v in self.allowed_extra)

    @property
    def mav_type(self) -> int:
        """MAV_PARAM_TYPE of PARAM_VALUE / PARAM_SET."""
        return mavlink.MAV_PARAM_TYPE_INT32 if self.is_int else mavlink.MAV_PARAM_TYPE_REAL32

    def check(self, value: float) -> float:
        """``value`` as a float if accepted; :class:`ParamValueError` otherwise."""
        try:
            v = float(value)
        except (TypeError, ValueError):
            raise ParamValueError(f"{self.name}: expected {self.range_text}, got {value!r}") from None
        if not math.isfinite(v):
            raise ParamValueError(f"{self.name}: expected a finite number, {self.range_text}, got {v}")
        if self.is_int and v != int(v):
            raise ParamValueError(f"{self.name}: expected {self.range_text}, got {v:g}")
        if not (self.minimum <= v <= self.maximum or v in self.allowed_extra):
            raise ParamValueError(f"{self.name}: expected {self.range_text}, got {_num(v)}")
        return v


def _num(v: float) -> str:
    """A value as a user typed it: an integer in full (16777216, not 1.67772e+07), else ``:g``."""
    return str(int(v)) if float(v).is_integer() and abs(v) < 1e15 else f"{v:g}"


#: The simulator's parameters, in PARAM_VALUE order (after the vehicle's own, ``sitl/params.py``).
SIM_PARAMS: dict[str, ParamSpec] = {p.name: p for p in (
    ParamSpec("SIM_ACC_MAX", 30.0, 1.0, 100.0, doc="setpoint magnitude limit ‖u‖, m/s² (larger: clamped, counted)"),
    ParamSpec("SIM_FLT_AX", 0.0, -30.0, 30.0, doc="additive fault u_a, north, m/s²"),
    ParamSpec("SIM_FLT_AY", 0.0, -30.0, 30.0, doc="additive fault u_a, east, m/s²"),
    ParamSpec("SIM_FLT_AZ", 0.0, -30.0, 30.0, doc="additive fault u_a, down, m/s²"),
    ParamSpec("SIM_FLT_DELTA", 0.0, 0.0, 1.0, doc="loss of effectiveness δ ∈ [0, 1] of (4)"),
    ParamSpec("SIM_FLT_SHAPE", 0, 0, 3, True, "0 constant, 1 sine, 2 ramp (per s), 3 one-minus-cos"),
    ParamSpec("SIM_FLT_FREQ", 0.0, 0.0, 10.0, doc="frequency of the sine / one-minus-cos shapes, Hz"),
    ParamSpec("SIM_FLT_START", -1.0, 0.0, 1e6, doc="onset in flight time, s; −1 = at the change",
              allowed_extra=(-1.0,)),
    ParamSpec("SIM_DIST_MAX", 0.0, 0.0, 10.0, doc="wind (disturbance) bound d̄ on ‖d‖, m/s²"),
    ParamSpec("SIM_DIST_SEED", 0, 0, 2 ** 24, True, "seed of the wind (disturbance) generator"),
)}

#: The JSBSim airframes' surface faults: only their vehicles have these (after SIM_PARAMS; sitl/params.py,
#: docs/jsbsim.md).
SURFACE_PARAMS: dict[str, ParamSpec] = {p.name: p for p in (
    ParamSpec("SIM_FLT_AIL_EFF", 1.0, 0.0, 1.0, doc="aileron effectiveness (1 healthy, 0 stuck at trim)"),
    ParamSpec("SIM_FLT_ELV_EFF", 1.0, 0.0, 1.0, doc="elevator effectiveness (1 healthy, 0 stuck at trim)"),
    ParamSpec("SIM_FLT_AIL_BIAS", 0.0, -1.0, 1.0, doc="aileron offset, normalised (a partial hard-over)"),
)}

#: The parameters that together define a vehicle's fault (writing one replaces the fault with all of them).
FAULT_PARAM_NAMES = ("SIM_FLT_AX", "SIM_FLT_AY", "SIM_FLT_AZ", "SIM_FLT_DELTA", "SIM_FLT_SHAPE", "SIM_FLT_FREQ",
                     "SIM_FLT_START")

#: ``SIM_FLT_SHAPE`` codes by the names a user types.
SHAPES = {"const": 0, "constant": 0, "sine": 1, "ramp": 2, "omc": 3, "one-minus-cos": 3}


def param_spec(name: str) -> ParamSpec | None:
    """The spec of a :data:`SIM_PARAMS` or :data:`SURFACE_PARAMS` parameter; None for any other name."""
    return SIM_PARAMS.get(name) or SURFACE_PARAMS.get(name)


def check_param(name: str, value: float) -> float:
    """``value`` as a float if ``name`` (a :data:`SIM_PARAMS` or :data:`SURFACE_PARAMS` name) accepts it;
    :class:`ParamValueError` (a ValueError) naming the parameter, its range and the value otherwise. NaN and ±inf
    are refused."""
    spec = param_spec(name)
    if spec is None:
        raise ParamValueError(f"{name}: not a SIM_ parameter (expected one of "
                              f"{', '.join([*SIM_PARAMS, *SURFACE_PARAMS])})")
    return spec.check(value)


class ParamEncoding(enum.Enum):
    BYTEWISE = "bytewise"     # PX4: an INT32's bytes in the float field
    C_CAST = "c-cast"         # ArduPilot: float(value)


def encode_param(value: float, is_int: bool, encoding: ParamEncoding) -> float:
    """PARAM_VALUE.param_value of ``value``: bytewise INT32 is the float whose bytes are the int32's."""
    if is_int and encoding is ParamEncoding.BYTEWISE:
        return struct.unpack("<f", struct.pack("<i", int(value)))[0]
    return float(value)


def decode_param(raw: float, is_int: bool, encoding: ParamEncoding) -> float:
    """The value a PARAM_SET.param_value carries for a parameter of the vehicle's type (PX4 decodes by its own
    parameter's type, whatever param_type the sender wrote)."""
    if is_int and encoding is ParamEncoding.BYTEWISE:
        return float(struct.unpack("<i", struct.pack("<f", raw))[0])
    return float(raw)


def encoding_of_capabilities(capabilities: int) -> ParamEncoding:
    """The encoding an AUTOPILOT_VERSION.capabilities announces (C cast unless PARAM_ENCODE_BYTEWISE is set)."""
    if capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE:
        return ParamEncoding.BYTEWISE
    return ParamEncoding.C_CAST
