"""Flight modes on the wire: PX4's ``custom_mode`` encoding and the one table of mode names. Pure.

PX4 packs its mode into HEARTBEAT.custom_mode as ``main_mode << 16 | sub_mode << 24`` (``px4_custom_mode.h``).
The names are PX4's as MAVProxy and pymavlink (``mavutil.px4_map``) show them, so a mode typed in a ground station
(``mode LOITER``), printed by ``gcs_scripts/monitor`` and written in a STATUSTEXT is the same word everywhere.

The fleet flies these modes (``sitl/autopilot.py`` says what each does):

==========  =====================  =====================================================
name        PX4 (main, sub)        what the SITL vehicle does
==========  =====================  =====================================================
POSCTL      POSCTL                 straight and level (a follower's default)
MISSION     AUTO.MISSION           the scenario's reference trajectory (leader only)
LOITER      AUTO.LOITER            a circle through the point where it was entered
OFFBOARD    OFFBOARD               the acceleration setpoints it receives
RTL         AUTO.RTL               a loiter circle about home (the local origin)
==========  =====================  =====================================================

ArduPlane (``MAV_AUTOPILOT_ARDUPILOTMEGA``) numbers its modes instead: HEARTBEAT.custom_mode is the plane mode
number (``ArduPlane/mode.h`` ``enum class Number``; pymavlink ``mavutil.mode_mapping_apm``), set by
MAV_CMD_DO_SET_MODE param2 or SET_MODE.custom_mode. :data:`ARDUPLANE_MODES` maps the same internal names to the
Plane modes that behave alike: MISSION ≈ AUTO, LOITER = LOITER, OFFBOARD ≈ GUIDED (the mode in which a companion
computer steers), RTL = RTL, POSCTL ≈ CRUISE (heading and altitude hold).
"""

from __future__ import annotations

import enum


class Px4MainMode(enum.IntEnum):
    MANUAL = 1
    ALTCTL = 2
    POSCTL = 3
    AUTO = 4
    ACRO = 5
    OFFBOARD = 6
    STABILIZED = 7
    RATTITUDE = 8


class Px4AutoSubMode(enum.IntEnum):
    NONE = 0
    READY = 1
    TAKEOFF = 2
    LOITER = 3
    MISSION = 4
    RTL = 5
    LAND = 6


def px4_custom_mode(main: int, sub: int = 0) -> int:
    """``custom_mode`` of HEARTBEAT / SET_MODE for a PX4 (main, sub) mode."""
    return (int(main) << 16) | (int(sub) << 24)


def px4_split_custom_mode(custom_mode: int) -> tuple[int, int]:
    """(main_mode, sub_mode) of a PX4 ``custom_mode``."""
    return (int(custom_mode) >> 16) & 0xFF, (int(custom_mode) >> 24) & 0xFF


#: The modes the fleet flies: name -> PX4 (main_mode, sub_mode). The one table of mode names.
PX4_MODES: dict[str, tuple[Px4MainMode, Px4AutoSubMode]] = {
    "POSCTL": (Px4MainMode.POSCTL, Px4AutoSubMode.NONE),
    "MISSION": (Px4MainMode.AUTO, Px4AutoSubMode.MISSION),
    "LOITER": (Px4MainMode.AUTO, Px4AutoSubMode.LOITER),
    "OFFBOARD": (Px4MainMode.OFFBOARD, Px4AutoSubMode.NONE),
    "RTL": (Px4MainMode.AUTO, Px4AutoSubMode.RTL),
}
_NAME_OF = {(int(m), int(s)): name for name, (m, s) in PX4_MODES.items()}


def custom_mode_of(name: str) -> int:
    """PX4 ``custom_mode`` of a mode name of :data:`PX4_MODES` (KeyError for another name)."""
    return px4_custom_mode(*PX4_MODES[name])


def mode_name(custom_mode: int | None) -> str:
    """The name of a PX4 ``custom_mode``: :data:`PX4_MODES`' name, else PX4's (``AUTO.RTL``, ``ALTCTL``), else
    ``custom:N``; ``?`` when unknown (None)."""
    if custom_mode is None:
        return "?"
    main, sub = px4_split_custom_mode(custom_mode)
    name = _NAME_OF.get((main, sub))
    if name is not None:
        return name
    try:
        main_name = Px4MainMode(main).name
    except ValueError:
        return f"custom:{int(custom_mode)}"
    if main == Px4MainMode.AUTO:
        try:
            return f"AUTO.{Px4AutoSubMode(sub).name}"
        except ValueError:
            return f"AUTO.{sub}"
    return main_name


class PlaneMode(enum.IntEnum):
    """ArduPlane's mode numbers (``ArduPlane/mode.h``, ``enum class Number``; the names MAVProxy shows)."""

    MANUAL = 0
    CIRCLE = 1
    STABILIZE = 2
    TRAINING = 3
    ACRO = 4
    FBWA = 5
    FBWB = 6
    CRUISE = 7
    AUTOTUNE = 8
    AUTO = 10
    RTL = 11
    LOITER = 12
    TAKEOFF = 13
    AVOID_ADSB = 14
    GUIDED = 15
    INITIALISING = 16
    THERMAL = 24


#: The modes the fleet flies, ArduPlane side: name of :data:`PX4_MODES` -> the Plane mode that behaves alike.
ARDUPLANE_MODES: dict[str, PlaneMode] = {
    "POSCTL": PlaneMode.CRUISE,
    "MISSION": PlaneMode.AUTO,
    "LOITER": PlaneMode.LOITER,
    "OFFBOARD": PlaneMode.GUIDED,
    "RTL": PlaneMode.RTL,
}
assert set(ARDUPLANE_MODES) == set(PX4_MODES), "ARDUPLANE_MODES and PX4_MODES must name the same modes"
_PLANE_NAME_OF = {int(n): name for name, n in ARDUPLANE_MODES.items()}


def plane_custom_mode_of(name: str) -> int:
    """ArduPlane ``custom_mode`` (the mode number) of a mode name of :data:`ARDUPLANE_MODES`."""
    return int(ARDUPLANE_MODES[name])


def plane_mode_of(custom_mode: int) -> str | None:
    """The internal name (:data:`ARDUPLANE_MODES`) of an ArduPlane mode number; None if the fleet does not fly it."""
    return _PLANE_NAME_OF.get(int(custom_mode))


def plane_mode_name(custom_mode: int | None) -> str:
    """ArduPlane's own name of a mode number (``GUIDED``, ``FBWA``), else ``Mode(N)``; ``?`` when unknown (None)."""
    if custom_mode is None:
        return "?"
    try:
        return PlaneMode(int(custom_mode)).name
    except ValueError:
        return f"Mode({int(custom_mode)})"
