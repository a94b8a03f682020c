"""Which autopilot each vehicle is, from its HEARTBEAT, and its mode numbering; pure.

The supervisor names modes by the one internal table (:data:`mavform.link.modes.PX4_MODES`: POSCTL, MISSION,
LOITER, OFFBOARD, RTL). A vehicle's HEARTBEAT ``autopilot`` field says how to number them:

* ``MAV_AUTOPILOT_PX4`` (12), and any vehicle not heard yet: PX4's custom_mode (main << 16 | sub << 24), and
  MAV_CMD_DO_SET_MODE with param2 = main mode, param3 = sub mode;
* ``MAV_AUTOPILOT_ARDUPILOTMEGA`` (3): ArduPlane's mode numbers (:data:`mavform.link.modes.ARDUPLANE_MODES`:
  OFFBOARD → GUIDED 15, LOITER 12, MISSION → AUTO 10, RTL 11, POSCTL → CRUISE 7), and DO_SET_MODE with
  param2 = the mode number (pymavlink ``set_mode_apm``).
"""

from __future__ import annotations

from mavform.link.codec import mavlink
from mavform.link.modes import (
    ARDUPLANE_MODES, PX4_MODES, custom_mode_of, mode_name, plane_custom_mode_of, plane_mode_name,
)

PX4 = mavlink.MAV_AUTOPILOT_PX4
ARDUPILOT = mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
#: custom_mode of OFFBOARD per autopilot (PX4 OFFBOARD, ArduPlane GUIDED)
OFFBOARD_MODES = {PX4: custom_mode_of("OFFBOARD"), ARDUPILOT: plane_custom_mode_of("OFFBOARD")}


#: the autopilot each attitude-level output is the interface of (``accel`` is both's); its name for messages
OUTPUT_AUTOPILOT = {"px4-attitude": PX4, "ardupilot-attitude": ARDUPILOT, "ardupilot-slew": ARDUPILOT}
NAMES = {PX4: "PX4", ARDUPILOT: "ArduPilot"}


def is_ardupilot(autopilot: int | None) -> bool:
    return autopilot == ARDUPILOT


def offboard_mode(autopilot: int | None) -> int:
    """custom_mode of OFFBOARD (GUIDED on ArduPlane) for a vehicle of this autopilot."""
    return OFFBOARD_MODES[ARDUPILOT if is_ardupilot(autopilot) else PX4]


def set_mode_params(autopilot: int | None, name: str) -> tuple[float, float]:
    """MAV_CMD_DO_SET_MODE (param2, param3) for the mode ``name`` of :data:`PX4_MODES`."""
    if is_ardupilot(autopilot):
        return float(ARDUPLANE_MODES[name]), 0.0
    main, sub = PX4_MODES[name]
    return float(main), float(sub)


def describe(autopilot: int | None, custom_mode: int | None) -> str:
    """A custom_mode as the vehicle's own ground stations name it."""
    if is_ardupilot(autopilot):
        return "?" if custom_mode is None else plane_mode_name(custom_mode)
    return mode_name(custom_mode)
