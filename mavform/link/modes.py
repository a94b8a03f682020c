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
==========  =====================  =====================================================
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
