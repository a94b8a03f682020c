"""A SITL vehicle's plain data: its configuration, the events it records, its counters, and what each served
command's parameters must be (a NaN or an out-of-range value is DENIED, never acted on). Pure."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from mavform.link.codec import RefusalReason, mavlink
from mavform.link.signing import GcsPolicy, Reason
from sitl.autopilot import Mode

def _finite(v: float) -> bool:
    return math.isfinite(v)


def _uint_upto(top: int):
    def check(v: float) -> bool:
        return math.isfinite(v) and v == int(v) and 0 <= v <= top
    return check


def _zero_or_one(v: float) -> bool:
    return v == 0.0 or v == 1.0


#: The parameters each served command reads, with what they must be (the others are ignored, as MAVLink says of
#: unused parameters): NaN, ±Inf or out of range is MAV_RESULT_DENIED before the command runs.
COMMAND_PARAMS = {
    mavlink.MAV_CMD_COMPONENT_ARM_DISARM: ((1, _zero_or_one, "0/1"), (2, _finite, "finite")),
    mavlink.MAV_CMD_DO_SET_MODE: ((1, _uint_upto(255), "0..255"), (2, _uint_upto(255), "0..255"),
                                  (3, _uint_upto(255), "0..255")),
    mavlink.MAV_CMD_REQUEST_MESSAGE: ((1, _uint_upto(0xFFFFFF), "a message id"),),
    mavlink.MAV_CMD_SET_MESSAGE_INTERVAL: ((1, _uint_upto(0xFFFFFF), "a message id"), (2, _finite, "finite")),
    mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH: (),
    mavlink.MAV_CMD_GET_MESSAGE_INTERVAL: ((1, _uint_upto(0xFFFFFF), "a message id"),),
}


def _bad_command_param(command: int, msg) -> str | None:
    """What is wrong with the parameters ``command`` reads (``param1 nan not 0/1``), None if nothing."""
    for k, ok, what in COMMAND_PARAMS.get(command, ()):
        v = getattr(msg, f"param{k}")
        if not ok(v):
            return f"param{k} {v:g} not {what}"
    return None


@dataclass(frozen=True)
class VehicleConfig:
    """Per-link telemetry rates (Hz) of LOCAL_POSITION_NED and the simulation step; MAVLink 2 signing; the
    autopilot profile (``autopilot``: how the vehicle presents itself, :mod:`sitl.profiles`).

    ``signing_key`` (32 bytes; None: no signing, everything as before): everything sent is signed, and what comes
    in unsigned, badly signed, replayed or stale is refused (but for the exempt messages of ``gcs_policy`` on
    the GCS link, :func:`mavform.link.signing.exempt_msgids`). ``signing_timestamp``: the first timestamp
    (the edge's ``max(saved + margin, wall clock)``).
    """

    dt_s: float = 0.02
    position_rate_supervisor_hz: float = 50.0
    position_rate_gcs_hz: float = 10.0
    signing_key: bytes | None = None
    gcs_policy: GcsPolicy = GcsPolicy.WATCH
    signing_timestamp: int = 0
    autopilot: str = "px4"          # the autopilot profile, sitl.profiles.PROFILES: px4 | ardupilot
    airframe: str = "ideal"         # ideal | realistic | jsbsim:<model> (sitl/airframes.py)


# ----------------------------------------------------------------------------------------------------------
# events (for logs and tests; the datagrams are what goes on the wire)

# events (for logs and tests; the datagrams are what goes on the wire)

@dataclass(frozen=True)
class ModeChanged:
    t_s: float
    armed: bool
    mode: Mode
    failsafe: bool
    by: tuple[int, int] | None = None      # (sysid, compid) of the requester; None: the vehicle itself


@dataclass(frozen=True)
class SetpointRejected:
    t_s: float
    reason: RefusalReason
    detail: str


@dataclass(frozen=True)
class ParamChanged:
    t_s: float
    name: str
    value: float


@dataclass(frozen=True)
class FaultActivated:
    t_s: float
    flight_time_s: float


@dataclass
class Counters:
    """What a vehicle counts (never raises for): refused and clamped setpoints, bad packets, lockstep timeouts."""

    setpoints_accepted: int = 0
    setpoints_clamped: int = 0
    setpoints_wrong_target: int = 0
    refused: dict = field(default_factory=lambda: {r: 0 for r in RefusalReason})
    commands_unsupported: int = 0
    commands_bad_params: int = 0      # a parameter the command uses was NaN, infinite or out of range: DENIED
    commands_nonfinite: int = 0       # the vehicle's own guidance gave a non-finite command: flown as 0 (straight)
    params_refused: int = 0
    params_lists_paced: int = 0       # PARAM_REQUEST_LISTs beyond the pace (sitl/vehicle_ground.py): not answered
    params_unknown: int = 0
    lockstep_timeouts: int = 0
    #: packets refused by signing, per :class:`~mavform.link.signing.Reason` (only with a key)
    signing_refused: dict = field(default_factory=lambda: {r: 0 for r in Reason})

    def refused_total(self) -> int:
        return sum(self.refused.values())


# ----------------------------------------------------------------------------------------------------------
