"""Autopilot profiles: how a SITL vehicle presents itself to ground stations, as PX4 or as ArduPlane; pure data
and small functions (no clock, no I/O).

A profile fixes what a ground station keys on (``mavform-sitl --autopilot px4|ardupilot``, ``FleetConfig.autopilot``,
``VehicleConfig.autopilot``; default ``px4``):

* HEARTBEAT ``autopilot`` (MAV_AUTOPILOT_PX4 = 12, MAV_AUTOPILOT_ARDUPILOTMEGA = 3) and ``type`` (FIXED_WING).
  MAVProxy and pymavlink pick their mode table from the autopilot field (``mavutil.mavfile.mode_mapping``: PX4 →
  ``px4_map``, anything else → the ArduPilot table of the vehicle type), QGroundControl its firmware plugin,
  MAVSDK its mode and parameter handling.
* The mode numbering: PX4 packs (main, sub) into custom_mode bytes 2 and 3 (``px4_custom_mode.h``;
  :func:`mavform.link.modes.px4_custom_mode`), ArduPlane's custom_mode is the plane mode number
  (:data:`mavform.link.modes.ARDUPLANE_MODES`). MAV_CMD_DO_SET_MODE carries PX4's (main, sub) in param2/param3
  and ArduPilot's mode number in param2 (pymavlink ``set_mode_px4`` / ``set_mode_apm``).
* The mode rules: PX4 enters OFFBOARD only while setpoints stream and fails safe into LOITER after
  ``COM_OF_LOSS_T`` without one; ArduPlane enters GUIDED at any time and, without a fresh setpoint, loiters about
  the point where it is (it stays in GUIDED: ``GUIDED_TIMEOUT``, 3 s, after the last one; issue 11).
* Arming: MAV_CMD_COMPONENT_ARM_DISARM; param2 21196 forces a disarm in flight on both autopilots
  (PX4 ``Commander::handle_command``, ArduPilot ``GCS_MAVLINK::handle_command_component_arm_disarm``, whose
  ``magic_force_arm_value`` 2989 also forces an arm). Neither autopilot disarms a flying fixed-wing without it.
* The parameters: the autopilot's own names for the vehicle's limits (PX4 ``FW_R_LIM`` …, ArduPlane
  ``ROLL_LIMIT_DEG`` …) with the autopilots' documented defaults, then the ``SIM_*`` ones of
  :data:`mavform.link.params.SIM_PARAMS` on both.
* The parameter value encoding: PX4 puts an INT32 parameter's bytes in PARAM_VALUE's float field ("bytewise",
  ``MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE``; MAVSDK reads every non-ArduPilot autopilot so, hence
  MAV_SYS_ID = 1084227584 when a vehicle sent 5.0), ArduPilot converts the integer to a float ("C cast",
  ``_PARAM_ENCODE_C_CAST``). AUTOPILOT_VERSION announces the one in use.

Only the limits the SITL actually uses act on it (``COM_OF_LOSS_T`` / ``GUIDED_TIMEOUT``, ``NAV_LOITER_RAD`` /
``WP_LOITER_RAD``); the attitude limits and time constants are served so ground stations and the supervisor's
output adapters (issue 11 part B) read the same figures a real autopilot would give them.
"""

from __future__ import annotations

from dataclasses import dataclass

from mavform.errors import MavformError
from mavform.link.codec import mavlink
from mavform.link.modes import (
    ARDUPLANE_MODES, PX4_MODES, mode_name, plane_custom_mode_of, plane_mode_name,
    plane_mode_of, px4_custom_mode, px4_split_custom_mode,
)
from mavform.link.params import ParamEncoding, ParamSpec, decode_param, encode_param  # noqa: F401 (re-exported)
from sitl.autopilot import Mode
from sitl.autopilot import mode_from_px4 as mode_of_px4


class ProfileError(MavformError, ValueError):
    """An unknown autopilot profile name."""


_CAPS_COMMON = (mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                | mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
                | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT)


def _px4_params(sysid: int) -> tuple[ParamSpec, ...]:
    """PX4's names and defaults (PX4 parameter reference, fixed-wing attitude controller ``fw_att_control_params.c``,
    commander ``commander_params.c``, navigator ``navigator_params.c``)."""
    fw = mavlink.MAV_TYPE_FIXED_WING
    return (
        ParamSpec("MAV_SYS_ID", sysid, sysid, sysid, True, "system id (read-only: the port plan fixes it)"),
        ParamSpec("MAV_TYPE", fw, fw, fw, True, "vehicle type (read-only)"),
        ParamSpec("COM_OF_LOSS_T", 1.0, 0.02, 60.0, doc="offboard setpoint loss timeout, s"),
        ParamSpec("NAV_LOITER_RAD", 80.0, 25.0, 1000.0, doc="loiter radius, m"),
        ParamSpec("FW_R_LIM", 50.0, 35.0, 65.0, doc="maximum bank angle, deg"),
        ParamSpec("FW_P_LIM_MAX", 30.0, 0.0, 60.0, doc="maximum pitch, deg"),
        ParamSpec("FW_P_LIM_MIN", -30.0, -60.0, 0.0, doc="minimum pitch, deg"),
        ParamSpec("FW_THR_MAX", 1.0, 0.0, 1.0, doc="maximum throttle, norm"),
        ParamSpec("FW_R_TC", 0.4, 0.4, 1.0, doc="roll time constant, s"),
        ParamSpec("FW_P_TC", 0.4, 0.2, 1.0, doc="pitch time constant, s"),
    )


def _ardupilot_params(sysid: int) -> tuple[ParamSpec, ...]:
    """ArduPlane's names and defaults (ArduPlane ``Parameters.cpp``; ``GUIDED_TIMEOUT`` as issue 11 names the
    per-axis attitude-target timeout of newer builds, 3 s)."""
    return (
        ParamSpec("SYSID_THISMAV", sysid, sysid, sysid, True, "system id (read-only: the port plan fixes it)"),
        ParamSpec("GUIDED_TIMEOUT", 3.0, 0.1, 60.0, doc="GUIDED: loiter after this long without a setpoint, s"),
        ParamSpec("WP_LOITER_RAD", 80.0, 25.0, 1000.0, doc="loiter radius, m"),
        ParamSpec("ROLL_LIMIT_DEG", 45.0, 0.0, 90.0, doc="maximum bank angle, deg"),
        ParamSpec("PTCH_LIM_MAX_DEG", 20.0, 0.0, 90.0, doc="maximum pitch, deg"),
        ParamSpec("PTCH_LIM_MIN_DEG", -25.0, -90.0, 0.0, doc="minimum pitch, deg"),
        ParamSpec("THR_MAX", 100, 0, 100, True, "maximum throttle, %"),
        ParamSpec("THR_MIN", 0, -100, 100, True, "minimum throttle, %"),
        ParamSpec("TRIM_THROTTLE", 45, 0, 100, True, "cruise throttle, %"),
    )


@dataclass(frozen=True)
class Profile:
    """What one autopilot looks like on the wire (see the module docstring)."""

    name: str
    mav_autopilot: int
    param_encoding: ParamEncoding
    offboard_needs_stream: bool          # PX4: OFFBOARD only with a setpoint stream; ArduPlane GUIDED: always
    setpoint_loss_failsafe: bool         # PX4: LOITER failsafe on loss; ArduPlane: loiters in GUIDED
    loss_timeout_param: str
    loiter_radius_param: str
    force_arm_codes: frozenset
    force_disarm_codes: frozenset
    mav_type: int = mavlink.MAV_TYPE_FIXED_WING

    @property
    def capabilities(self) -> int:
        """AUTOPILOT_VERSION.capabilities: the common ones and this profile's parameter encoding."""
        enc = (mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE if self.param_encoding is ParamEncoding.BYTEWISE
               else mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST)
        return _CAPS_COMMON | enc

    @property
    def is_px4(self) -> bool:
        return self.mav_autopilot == mavlink.MAV_AUTOPILOT_PX4

    def own_params(self, sysid: int) -> tuple[ParamSpec, ...]:
        return _px4_params(sysid) if self.is_px4 else _ardupilot_params(sysid)

    def custom_mode(self, mode: Mode) -> int:
        """HEARTBEAT.custom_mode of ``mode``."""
        if self.is_px4:
            return px4_custom_mode(*PX4_MODES[mode.value])
        return plane_custom_mode_of(mode.value)

    def mode_text(self, mode: Mode) -> str:
        """The name a ground station shows for ``mode`` (PX4: ``LOITER``; ArduPlane: ``GUIDED`` for OFFBOARD)."""
        return mode.value if self.is_px4 else ARDUPLANE_MODES[mode.value].name

    def mode_of_custom(self, custom_mode: int) -> Mode | None:
        """The mode of a SET_MODE.custom_mode; None if the vehicle does not fly it."""
        if self.is_px4:
            return mode_of_px4(*px4_split_custom_mode(custom_mode))
        name = plane_mode_of(custom_mode)
        return None if name is None else Mode(name)

    def mode_of_command(self, param2: float, param3: float) -> Mode | None:
        """The mode of MAV_CMD_DO_SET_MODE's param2 (PX4 main mode / ArduPilot mode number) and param3 (PX4 sub)."""
        if self.is_px4:
            return mode_of_px4(param2, param3)
        return self.mode_of_custom(int(param2))

    def describe(self, custom_mode: int) -> str:
        """A custom_mode as this autopilot's ground stations name it (for refusal texts)."""
        return mode_name(custom_mode) if self.is_px4 else plane_mode_name(custom_mode)


PX4 = Profile("px4", mavlink.MAV_AUTOPILOT_PX4, ParamEncoding.BYTEWISE, True, True, "COM_OF_LOSS_T",
              "NAV_LOITER_RAD", frozenset({21196.0}), frozenset({21196.0}))
ARDUPILOT = Profile("ardupilot", mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, ParamEncoding.C_CAST, False, False,
                    "GUIDED_TIMEOUT", "WP_LOITER_RAD", frozenset({2989.0, 21196.0}), frozenset({21196.0}))

#: The profiles by the names of ``--autopilot``.
PROFILES: dict[str, Profile] = {p.name: p for p in (PX4, ARDUPILOT)}
DEFAULT = "px4"


def profile(name: str) -> Profile:
    """The profile called ``name`` (``px4`` or ``ardupilot``); :class:`ProfileError` naming the choices otherwise."""
    try:
        return PROFILES[name]
    except KeyError:
        raise ProfileError(f"--autopilot: expected one of {', '.join(PROFILES)}, got {name!r}") from None
