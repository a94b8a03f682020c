"""The autopilot mode machine of one SITL vehicle, as a table; pure (no clock, no I/O).

Theory of operation
-------------------
As on PX4, *armed* and the *flight mode* are separate: a mode can be selected while disarmed (it is the mode the
vehicle flies when released) and the HEARTBEAT reports both (base_mode armed flag, custom_mode).

* Every vehicle starts DISARMED, "on the launch rail": airborne at its scenario initial state with its physics
  frozen. ARM releases it; DISARM freezes it again. As on PX4, a vehicle *in flight* (armed and released from the
  rail, which the caller knows: :class:`Guards`) is disarmed only with the force code (MAV_CMD_COMPONENT_ARM_DISARM
  param2 = 21196, :data:`FORCE_DISARM_MAGIC`); without it the DISARM is DENIED (a fixed-wing disarmed in the air
  falls, and here would freeze in mid-air).
* The leader's default mode is MISSION (PX4 AUTO.MISSION): it flies the scenario's reference trajectory
  (``mavform/plant/trajectory.py``), so arming the leader is enough to start the formation's reference.
* A follower's default mode is POSCTL (PX4 POSCTL, fixed-wing "position" flight): straight and level along its
  heading at its speed, holding the altitude at which it entered the mode. Followers have no mission: MISSION is
  refused for them.
* LOITER (PX4 AUTO.LOITER): a counter-clockwise circle of radius NAV_LOITER_RAD through the point where the
  mode was entered.
* OFFBOARD (PX4 OFFBOARD): the vehicle flies the acceleration setpoints it receives. Entry (by a mode request,
  or by arming with OFFBOARD selected) needs the setpoint stream to be *ready*: valid setpoints at >= 2 Hz for
  >= 1 s (PX4's rule); the caller evaluates that guard (:class:`Guards`). While armed in OFFBOARD, a silence
  of COM_OF_LOSS_T seconds is the event SETPOINT_LOSS: the vehicle falls back to LOITER in *failsafe*
  (system_status CRITICAL) until a new mode is accepted or it is disarmed.
* RTL (PX4 AUTO.RTL, ArduPlane RTL; MAV_CMD_NAV_RETURN_TO_LAUNCH too): a circle of radius NAV_LOITER_RAD about
  home (the local origin) at the altitude of entry, as a fixed-wing RTL ends in a loiter above home.

The autopilot profile (:mod:`sitl.profiles`) changes two rules: with ``offboard_needs_stream`` False (ArduPlane)
OFFBOARD — ArduPlane's GUIDED — is entered at any time, without a setpoint stream (ArduPlane accepts GUIDED at once
and loiters about the guided point until it is told otherwise); and the profile says how modes are numbered.

The machine itself only decides; it does not know about time, MAVLink or physics. :meth:`Autopilot.handle`
applies one :class:`Event` and returns an :class:`Outcome`. The mode names and their PX4 encoding are those of
the one mode table, :data:`mavform.link.modes.PX4_MODES`.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

from mavform.link.codec import mavlink
from mavform.link.modes import PX4_MODES, Px4AutoSubMode, Px4MainMode, custom_mode_of, px4_split_custom_mode


class Mode(enum.Enum):
    """The modes the vehicle flies; the values are the names of :data:`~mavform.link.modes.PX4_MODES`."""

    POSCTL = "POSCTL"
    MISSION = "MISSION"
    LOITER = "LOITER"
    OFFBOARD = "OFFBOARD"
    RTL = "RTL"


assert {m.value for m in Mode} == set(PX4_MODES), "Mode and mavform.link.modes.PX4_MODES must name the same modes"


class Event(enum.Enum):
    ARM = "arm"
    DISARM = "disarm"
    SET_POSCTL = "set POSCTL"
    SET_MISSION = "set MISSION"
    SET_LOITER = "set LOITER"
    SET_OFFBOARD = "set OFFBOARD"
    SET_RTL = "set RTL"
    SETPOINT_LOSS = "setpoint loss"


class Guard(enum.Enum):
    NONE = "always"
    HAS_MISSION = "the vehicle has a mission (leader only)"
    OFFBOARD_READY = "setpoints streaming >= 2 Hz for >= 1 s"
    MODE_READY = "the selected mode can be entered"   # for ARM: the guard of the selected mode
    ARMED_IN_OFFBOARD = "armed and in OFFBOARD"
    NOT_IN_FLIGHT_OR_FORCED = "on rail or force 21196"


class Result(enum.Enum):
    ACCEPTED = "accepted"
    DENIED = "denied"                    # never possible in this state (e.g. MISSION on a follower)
    TEMPORARILY_REJECTED = "rejected"    # the guard may pass later (e.g. setpoints not streaming yet)
    IGNORED = "ignored"                  # nothing to do (event does not apply)


#: MAV_CMD_COMPONENT_ARM_DISARM param2 that forces an arm/disarm (PX4's and ArduPilot's magic number).
FORCE_DISARM_MAGIC = 21196

#: HEARTBEAT custom_mode of each mode (PX4 encoding, from :data:`~mavform.link.modes.PX4_MODES`).
CUSTOM_MODE = {mode: custom_mode_of(mode.value) for mode in Mode}

#: The event that requests each mode.
SET_EVENT = {Mode.POSCTL: Event.SET_POSCTL, Mode.MISSION: Event.SET_MISSION, Mode.LOITER: Event.SET_LOITER,
             Mode.OFFBOARD: Event.SET_OFFBOARD, Mode.RTL: Event.SET_RTL}


@dataclass(frozen=True)
class Rule:
    """One row: when ``event`` happens and ``guard`` holds, arm/disarm and/or enter ``mode``."""

    guard: Guard
    mode: Mode | None = None        # None: keep the mode
    armed: bool | None = None       # None: keep
    failsafe: bool | None = None    # None: keep


#: The transition table. Mode requests are accepted armed or disarmed; the guard decides.
TABLE: dict[Event, Rule] = {
    Event.ARM: Rule(Guard.MODE_READY, armed=True, failsafe=False),
    Event.DISARM: Rule(Guard.NOT_IN_FLIGHT_OR_FORCED, armed=False, failsafe=False),
    Event.SET_POSCTL: Rule(Guard.NONE, mode=Mode.POSCTL, failsafe=False),
    Event.SET_MISSION: Rule(Guard.HAS_MISSION, mode=Mode.MISSION, failsafe=False),
    Event.SET_LOITER: Rule(Guard.NONE, mode=Mode.LOITER, failsafe=False),
    Event.SET_OFFBOARD: Rule(Guard.OFFBOARD_READY, mode=Mode.OFFBOARD, failsafe=False),
    Event.SET_RTL: Rule(Guard.NONE, mode=Mode.RTL, failsafe=False),
    Event.SETPOINT_LOSS: Rule(Guard.ARMED_IN_OFFBOARD, mode=Mode.LOITER, failsafe=True),
}

#: The guard of entering each mode (used by ARM's MODE_READY).
ENTRY_GUARD = {Mode.POSCTL: Guard.NONE, Mode.MISSION: Guard.HAS_MISSION, Mode.LOITER: Guard.NONE,
               Mode.OFFBOARD: Guard.OFFBOARD_READY, Mode.RTL: Guard.NONE}

#: What a failing guard answers.
GUARD_FAILURE = {Guard.HAS_MISSION: Result.DENIED, Guard.OFFBOARD_READY: Result.TEMPORARILY_REJECTED,
                 Guard.ARMED_IN_OFFBOARD: Result.IGNORED, Guard.NOT_IN_FLIGHT_OR_FORCED: Result.DENIED}


@dataclass(frozen=True)
class Guards:
    """The facts the guards need, evaluated by the caller at the time of the event: the setpoint stream is ready;
    the vehicle is in flight (armed and released from the rail); the request carries the force code."""

    offboard_ready: bool = False
    in_flight: bool = False
    forced: bool = False


@dataclass(frozen=True)
class Outcome:
    result: Result
    event: Event
    changed: bool = False          # armed or mode changed
    reason: str = ""


class Autopilot:
    """Mode machine of one vehicle (see the module's theory of operation)."""

    def __init__(self, *, has_mission: bool, offboard_needs_stream: bool = True):
        self.has_mission = bool(has_mission)
        self.offboard_needs_stream = bool(offboard_needs_stream)
        self.armed = False
        self.mode = Mode.MISSION if has_mission else Mode.POSCTL
        self.failsafe = False

    def _guard_ok(self, guard: Guard, guards: Guards) -> bool:
        if guard is Guard.NONE:
            return True
        if guard is Guard.HAS_MISSION:
            return self.has_mission
        if guard is Guard.OFFBOARD_READY:
            return guards.offboard_ready or not self.offboard_needs_stream
        if guard is Guard.ARMED_IN_OFFBOARD:
            return self.armed and self.mode is Mode.OFFBOARD
        if guard is Guard.NOT_IN_FLIGHT_OR_FORCED:
            return not guards.in_flight or guards.forced
        if guard is Guard.MODE_READY:
            return self._guard_ok(ENTRY_GUARD[self.mode], guards)
        raise AssertionError(guard)

    def handle(self, event: Event, guards: Guards = Guards()) -> Outcome:
        """Apply ``event``; returns whether it was accepted and whether anything changed."""
        rule = TABLE[event]
        if event is Event.ARM and self.armed:
            return Outcome(Result.ACCEPTED, event, False, "already armed")
        if event is Event.DISARM and not self.armed:
            return Outcome(Result.ACCEPTED, event, False, "already disarmed")
        if not self._guard_ok(rule.guard, guards):
            guard = ENTRY_GUARD[self.mode] if rule.guard is Guard.MODE_READY else rule.guard
            return Outcome(GUARD_FAILURE[guard], event, False, f"needs: {guard.value}")
        before = (self.armed, self.mode, self.failsafe)
        if rule.armed is not None:
            self.armed = rule.armed
        if rule.mode is not None:
            self.mode = rule.mode
        if rule.failsafe is not None:
            self.failsafe = rule.failsafe
        return Outcome(Result.ACCEPTED, event, (self.armed, self.mode) != before[:2])

    def request_mode(self, mode: Mode, guards: Guards = Guards()) -> Outcome:
        return self.handle(SET_EVENT[mode], guards)

    # -- what the HEARTBEAT says -------------------------------------------------------------------------
    @property
    def custom_mode(self) -> int:
        """The PX4 custom_mode of the mode (the HEARTBEAT sends the profile's,
        :meth:`sitl.profiles.Profile.custom_mode`)."""
        return CUSTOM_MODE[self.mode]

    @property
    def base_mode(self) -> int:
        flags = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if self.mode is Mode.MISSION or self.mode is Mode.LOITER or self.mode is Mode.RTL:
            flags |= mavlink.MAV_MODE_FLAG_AUTO_ENABLED | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
        elif self.mode is Mode.OFFBOARD:
            flags |= mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
        else:
            flags |= mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
        if self.armed:
            flags |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        return flags

    @property
    def system_status(self) -> int:
        if not self.armed:
            return mavlink.MAV_STATE_STANDBY
        return mavlink.MAV_STATE_CRITICAL if self.failsafe else mavlink.MAV_STATE_ACTIVE


def mode_from_px4(main: int, sub: int) -> Mode | None:
    """The :class:`Mode` of a PX4 (main, sub) pair, or None if this autopilot does not implement it.

    AUTO without a sub-mode (or AUTO.READY) means MISSION, as PX4's DO_SET_MODE with only main=AUTO does.
    """
    main, sub = int(main), int(sub)
    if main == Px4MainMode.AUTO and sub in (Px4AutoSubMode.NONE, Px4AutoSubMode.READY):
        sub = Px4AutoSubMode.MISSION
    for mode in Mode:
        m, s = PX4_MODES[mode.value]
        if m == main and (s == sub or main != Px4MainMode.AUTO):
            return mode
    return None


def mode_from_custom_mode(custom_mode: int) -> Mode | None:
    return mode_from_px4(*px4_split_custom_mode(custom_mode))
