"""The vehicle side of the attitude outputs: what ArduPlane and PX4 do with each message; pure (``now`` in s).

Per vehicle (arrays (n,), one message at a time addressed by the vehicle's index), this module holds the
attitude targets an external controller set, with each autopilot's rules, and tells the vehicle what to fly at
``now`` (:meth:`ArduPlaneInputs.targets`, :meth:`Px4OffboardInputs.targets`); axes it does not force are NaN:
the vehicle's own guidance flies them. It decides, it does not fly: the vehicle (``sitl/vehicle.py``) calls it
and feeds the targets to its airframe (:class:`mavform.plant.airframe.Airframe`).

ArduPlane, GUIDED (``ArduPlane/GCS_MAVLink_Plane.cpp`` ``handle_set_attitude_target``,
``handle_set_position_target_local_ned``, ``handle_set_position_target_global_int``;
``ArduPlane/mode_guided.cpp`` ``ModeGuided::update``):

* outside GUIDED every one of these messages is ignored;
* SET_ATTITUDE_TARGET: the mask is inverted (``type_mask ^ 0xFF``), ``attitude_mask = inverted & 0b10000111``;
  roll is forced when ``attitude_mask & 0b10000001`` or ``attitude_mask == 0b10000000`` (all angles), pitch
  with bit 1, yaw with bit 2, throttle when ``inverted & 0b01000000``. So 132 = roll + pitch + throttle,
  198 = roll only, 134 = roll + throttle, and **7 or 0 force the yaw angle too, which ArduPlane sends to the
  rudder**. As ArduPlane, the message is applied; the yaw is recorded (``rudder_yaw`` count and a
  :class:`RudderYawForced` event: a point mass has no rudder, so the vehicle refuses to fly it and says so);
* roll = ``get_euler_roll(q)`` clamped to ``ROLL_LIMIT_DEG``, pitch to ``PTCH_LIM_MIN_DEG …
  PTCH_LIM_MAX_DEG``;
  throttle = ``thrust · 100`` %, clamped to ``THR_MIN … THR_MAX``, used only when ``TRIM_THROTTLE`` > 1;
* each forced axis is flown while ``now − last < GUIDED_TIMEOUT`` (3 s) after its own last update, then
  reverts to guided navigation (L1/TECS loitering about the guided point): per axis, not per message;
* SET_POSITION_TARGET_LOCAL_NED: ignored unless ``coordinate_frame`` is MAV_FRAME_LOCAL_OFFSET_NED (7) —
  an acceleration-only setpoint in MAV_FRAME_LOCAL_NED (mavform's ``accel`` output) does nothing — and in
  frame 7 only the altitude moves: the guided altitude rises by ``−z`` (m), whatever the mask says;
* SET_POSITION_TARGET_GLOBAL_INT: only the altitude is used (``alt`` m, in the message's global frame).
* MAV_CMD_GUIDED_CHANGE_SPEED / _ALTITUDE / _HEADING (COMMAND_INT): validated and stored as
  ``handle_command_int_guided_slew_commands`` does, with the MAV_RESULT it answers (:class:`ArduPlaneSlew`).

PX4, OFFBOARD (``src/modules/mavlink/mavlink_receiver.cpp`` ``handle_message_set_attitude_target``):

* attitude used when bit 128 is clear (q → roll, pitch, yaw), thrust when bit 64 is clear (fixed wing:
  ``thrust_body[0]``); mask 7 (body rates ignored) is the normal one; attitude ignored with roll and pitch
  rates set would be a rate setpoint, which this SITL does not fly (refused, counted);
* every accepted message refreshes the offboard signal (``offboard_control_mode``) whether or not the vehicle
  is in OFFBOARD; the targets are flown in OFFBOARD only; the signal is lost ``COM_OF_LOSS_T`` (1.0 s) after
  the last one: :meth:`Px4OffboardInputs.lost` (the mode machine fails safe to LOITER on it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mavform.adapters.attitude import quaternion_to_euler

MAV_FRAME_LOCAL_NED = 1
MAV_FRAME_LOCAL_OFFSET_NED = 7
ATTITUDE_IGNORE = 128
THROTTLE_IGNORE = 64
THRUST_BODY_SET = 32
ROLL_RATE_IGNORE, PITCH_RATE_IGNORE, YAW_RATE_IGNORE = 1, 2, 4
_NEVER = -np.inf


@dataclass(frozen=True)
class AttitudeApplied:
    """A SET_ATTITUDE_TARGET taken: which of roll, pitch, yaw, throttle it forced."""

    vehicle: int
    roll: bool
    pitch: bool
    yaw: bool
    throttle: bool


@dataclass(frozen=True)
class RudderYawForced:
    """ArduPlane would put this message's yaw angle on the rudder (mask with the yaw bit, e.g. 7 or 0)."""

    vehicle: int
    type_mask: int


@dataclass(frozen=True)
class Ignored:
    """A message the autopilot ignores, and why (``not-guided``, ``not-offset-frame``, ``rates``)."""

    vehicle: int
    message: str
    reason: str


@dataclass(frozen=True)
class AltitudeChanged:
    """The guided altitude moved: ``altitude_m`` (up, the message's frame) now, ``offset_m`` (None:
    absolute)."""

    vehicle: int
    altitude_m: float
    offset_m: float | None


@dataclass(frozen=True)
class ArduPlaneLimits:
    """The ArduPlane parameters these rules read (ArduPlane ``Parameters.cpp`` defaults)."""

    roll_limit_deg: float = 45.0          # ROLL_LIMIT_DEG
    pitch_min_deg: float = -25.0          # PTCH_LIM_MIN_DEG
    pitch_max_deg: float = 20.0           # PTCH_LIM_MAX_DEG
    throttle_min_pct: float = 0.0         # THR_MIN
    throttle_max_pct: float = 100.0       # THR_MAX
    trim_throttle_pct: float = 45.0       # TRIM_THROTTLE (aparm.throttle_cruise); forced throttle needs > 1
    guided_timeout_s: float = 3.0         # GUIDED_TIMEOUT (g2.guided_timeout)


class ArduPlaneInputs:
    """ArduPlane's external-control state in GUIDED, for ``n`` vehicles (module docstring)."""

    def __init__(self, n: int, limits: ArduPlaneLimits = ArduPlaneLimits()):
        self.n, self.limits = int(n), limits
        self.rpy_rad = np.zeros((n, 3))                 # forced roll, pitch, yaw (as received, before clamps)
        self.last_rpy_s = np.full((n, 3), _NEVER)       # last update per axis
        self.throttle_pct = np.zeros(n)
        self.last_throttle_s = np.full(n, _NEVER)
        self.guided_alt_m = np.full(n, np.nan)          # the guided altitude (up); NaN: the vehicle's own
        self.rudder_yaw = np.zeros(n, dtype=np.int64)
        self.ignored = np.zeros(n, dtype=np.int64)

    def handle_set_attitude_target(self, i: int, q, thrust: float, type_mask: int, now: float, guided: bool):
        """One SET_ATTITUDE_TARGET to vehicle ``i``; returns the events (a list of the dataclasses above)."""
        if not guided:
            self.ignored[i] += 1
            return [Ignored(i, "SET_ATTITUDE_TARGET", "not-guided")]
        inverted = (int(type_mask) ^ 0xFF) & 0xFF
        att = inverted & 0b10000111
        every = att == 0b10000000
        forced = (bool(att & 0b10000001) or every, bool(att & 0b10000010) or every,
                  bool(att & 0b10000100) or every)
        roll, pitch, yaw = (float(x) for x in quaternion_to_euler(np.asarray(q, dtype=float)))
        for k, (on, value) in enumerate(zip(forced, (roll, pitch, yaw))):
            if on:
                self.rpy_rad[i, k] = value
                self.last_rpy_s[i, k] = now
        throttle = bool(inverted & 0b01000000)
        if throttle:
            self.throttle_pct[i] = float(thrust) * 100.0
            self.last_throttle_s[i] = now
        events = [AttitudeApplied(i, *forced, throttle)]
        if forced[2]:
            self.rudder_yaw[i] += 1
            events.append(RudderYawForced(i, int(type_mask)))
        return events

    def handle_set_position_target_local_ned(self, i: int, coordinate_frame: int, type_mask: int, z: float,
                                             now: float, guided: bool, current_alt_m: float):
        """One SET_POSITION_TARGET_LOCAL_NED: ignored unless GUIDED and MAV_FRAME_LOCAL_OFFSET_NED; then only
        the altitude: the guided altitude (``current_alt_m`` if none yet) rises by −z. ``type_mask`` is not
        read (ArduPlane does not)."""
        if not guided:
            self.ignored[i] += 1
            return [Ignored(i, "SET_POSITION_TARGET_LOCAL_NED", "not-guided")]
        if int(coordinate_frame) != MAV_FRAME_LOCAL_OFFSET_NED:
            self.ignored[i] += 1
            return [Ignored(i, "SET_POSITION_TARGET_LOCAL_NED", "not-offset-frame")]
        if not math.isfinite(z):
            self.ignored[i] += 1
            return [Ignored(i, "SET_POSITION_TARGET_LOCAL_NED", "non-finite")]
        base = current_alt_m if np.isnan(self.guided_alt_m[i]) else self.guided_alt_m[i]
        self.guided_alt_m[i] = base - float(z)
        return [AltitudeChanged(i, float(self.guided_alt_m[i]), -float(z))]

    def handle_set_position_target_global_int(self, i: int, type_mask: int, alt_m: float, guided: bool):
        """One SET_POSITION_TARGET_GLOBAL_INT: only the altitude, and only when ArduPlane's test
        ``type_mask & 0b1111111111111011`` is non-zero (it is for every usual mask)."""
        if not guided:
            self.ignored[i] += 1
            return [Ignored(i, "SET_POSITION_TARGET_GLOBAL_INT", "not-guided")]
        if not int(type_mask) & 0b1111111111111011:
            return []
        if not math.isfinite(alt_m):
            self.ignored[i] += 1
            return [Ignored(i, "SET_POSITION_TARGET_GLOBAL_INT", "non-finite")]
        self.guided_alt_m[i] = float(alt_m)
        return [AltitudeChanged(i, float(alt_m), None)]

    def reset(self, i: int) -> None:
        """A mode change (ArduPlane's ``Mode::enter``): nothing forced any more, the guided altitude the vehicle's."""
        self.last_rpy_s[i] = _NEVER
        self.last_throttle_s[i] = _NEVER
        self.guided_alt_m[i] = np.nan

    def forced(self, now: float) -> np.ndarray:
        """(n, 4) bool: roll, pitch, yaw, throttle currently forced (``0 < now − last < GUIDED_TIMEOUT``, as
        ``ModeGuided::update``; the throttle also needs ``TRIM_THROTTLE`` > 1)."""
        timeout = self.limits.guided_timeout_s
        rpy = (now - self.last_rpy_s) < timeout
        thr = ((now - self.last_throttle_s) < timeout) & (self.limits.trim_throttle_pct > 1)
        return np.column_stack([rpy, thr])

    def targets(self, now: float):
        """(roll rad, pitch rad, throttle 0..1) per vehicle at ``now``, clamped as ArduPlane; NaN where the
        axis is not forced (guided navigation flies it). The yaw is never flown (no rudder): see
        ``rudder_yaw``."""
        lim = self.limits
        on = self.forced(now)
        roll = np.clip(self.rpy_rad[:, 0], -np.deg2rad(lim.roll_limit_deg), np.deg2rad(lim.roll_limit_deg))
        pitch = np.clip(self.rpy_rad[:, 1], np.deg2rad(lim.pitch_min_deg), np.deg2rad(lim.pitch_max_deg))
        thr = np.clip(self.throttle_pct, lim.throttle_min_pct, lim.throttle_max_pct) / 100.0
        return (np.where(on[:, 0], roll, np.nan), np.where(on[:, 1], pitch, np.nan),
                np.where(on[:, 3], thr, np.nan))


# ----------------------------------------------------------------------------------------------------------
# ArduPlane's guided slew commands (GCS_MAVLINK_Plane::handle_command_int_guided_slew_commands)

MAV_RESULT_ACCEPTED, MAV_RESULT_DENIED, MAV_RESULT_UNSUPPORTED, MAV_RESULT_FAILED = 0, 2, 3, 4
CMD_GUIDED_CHANGE_SPEED, CMD_GUIDED_CHANGE_ALTITUDE, CMD_GUIDED_CHANGE_HEADING = 43000, 43001, 43002
#: MAV_FRAMEs ``mavlink_coordinate_frame_to_location_alt_frame`` accepts: GLOBAL(_INT) 0/5 absolute,
#: GLOBAL_RELATIVE_ALT(_INT) 3/6 above home, GLOBAL_TERRAIN_ALT(_INT) 10/11 above terrain
ALT_FRAMES = {0: "absolute", 5: "absolute", 3: "above-home", 6: "above-home", 10: "above-terrain",
              11: "above-terrain"}
#: AP_Common Location.h: an altitude beyond ±83 km is DENIED
LOCATION_ALT_MAX_M = 83000.0
#: guidedHeading PID default P (ArduPlane Parameters.h: ``AC_PID guidedHeading{5000.0, 0.0, 0.0, ...}``)
GUIDED_HEADING_P_CD_PER_RAD = 5000.0


class ArduPlaneSlew:
    """ArduPlane's slew targets (heading / airspeed / altitude) for ``n`` vehicles, as the source validates
    them: outside GUIDED → FAILED; CHANGE_SPEED: param1 ≠ 0 (airspeed) → DENIED, param2 outside
    AIRSPEED_MIN…MAX → DENIED, param3 = slew (0 → 1000); CHANGE_ALTITUDE: z −1 or 0 → DENIED, a frame
    without an altitude frame → DENIED, param3 = climb rate (0 → 1000); CHANGE_HEADING: param2 outside
    [0, 360) → DENIED, param1 0 course over ground / 1 heading (else DENIED), accel limit
    ``MAX(param3, 0.05)``."""

    def __init__(self, n: int, airspeed_range_mps=(9.0, 22.0), roll_limit_deg: float = 45.0):
        self.airspeed_range_mps, self.roll_limit_deg = tuple(airspeed_range_mps), float(roll_limit_deg)
        self.heading_rad = np.full(n, np.nan)
        self.heading_type = np.full(n, -1, dtype=np.int64)        # 0 course over ground, 1 heading
        self.accel_limit_mps2 = np.full(n, 0.05)
        self.airspeed_mps = np.full(n, np.nan)
        self.airspeed_slew_mps2 = np.zeros(n)
        self.altitude_m = np.full(n, np.nan)
        self.altitude_frame = [""] * n
        self.climb_rate_mps = np.zeros(n)

    def handle(self, i: int, command: int, frame: int, param1: float, param2: float, param3: float, z: float,
               guided: bool) -> int:
        """One COMMAND_INT; returns the MAV_RESULT ArduPlane answers. A parameter the command reads that is NaN or
        infinite (or an altitude beyond :data:`LOCATION_ALT_MAX_M`) is DENIED: nothing non-finite is stored."""
        if command not in (CMD_GUIDED_CHANGE_SPEED, CMD_GUIDED_CHANGE_ALTITUDE, CMD_GUIDED_CHANGE_HEADING):
            return MAV_RESULT_UNSUPPORTED
        if not guided:
            return MAV_RESULT_FAILED
        altitude = command == CMD_GUIDED_CHANGE_ALTITUDE
        if not all(math.isfinite(v) for v in ((param3, z) if altitude else (param1, param2, param3))) \
                or (altitude and abs(z) > LOCATION_ALT_MAX_M):
            return MAV_RESULT_DENIED
        if command == CMD_GUIDED_CHANGE_SPEED:
            lo, hi = self.airspeed_range_mps
            if int(param1) != 0 or not lo <= param2 <= hi:
                return MAV_RESULT_DENIED
            self.airspeed_mps[i] = param2
            self.airspeed_slew_mps2[i] = 1000.0 if param3 == 0 else abs(param3)
            return MAV_RESULT_ACCEPTED
        if command == CMD_GUIDED_CHANGE_ALTITUDE:
            if z in (-1.0, 0.0) or int(frame) not in ALT_FRAMES:
                return MAV_RESULT_DENIED
            self.altitude_m[i], self.altitude_frame[i] = z, ALT_FRAMES[int(frame)]
            self.climb_rate_mps[i] = 1000.0 if param3 == 0 else abs(param3)
            return MAV_RESULT_ACCEPTED
        if param2 < 0.0 or param2 >= 360.0 or int(param1) not in (0, 1):
            return MAV_RESULT_DENIED
        self.heading_rad[i] = np.deg2rad((param2 + 180.0) % 360.0 - 180.0)       # radians(wrap_180(param2))
        self.heading_type[i] = int(param1)
        self.accel_limit_mps2[i] = max(param3, 0.05)
        return MAV_RESULT_ACCEPTED

    def reset(self, i: int) -> None:
        """A mode change (ArduPlane's ``Mode::enter``): no heading, airspeed or altitude target any more."""
        self.heading_rad[i] = self.airspeed_mps[i] = self.altitude_m[i] = np.nan
        self.heading_type[i] = -1

    def roll(self, course_or_heading_rad: np.ndarray) -> np.ndarray:
        """The bank ``ModeGuided::update`` commands for the heading targets (rad, NaN where none): the P term
        of guidedHeading on the wrapped heading error, limited to ``atan(accel_limit/g)`` and ROLL_LIMIT_DEG
        (the PID's error filter and its zero I/D defaults are left out)."""
        error = np.mod(self.heading_rad - course_or_heading_rad + np.pi, 2 * np.pi) - np.pi
        bank_cd = GUIDED_HEADING_P_CD_PER_RAD * error
        limit_cd = np.minimum(np.degrees(np.arctan(self.accel_limit_mps2 / 9.80665)) * 100.0,
                              self.roll_limit_deg * 100.0)
        return np.deg2rad(np.clip(bank_cd, -limit_cd, limit_cd) / 100.0)


@dataclass(frozen=True)
class Px4Limits:
    """The PX4 parameters these rules read (PX4 defaults)."""

    roll_limit_deg: float = 50.0          # FW_R_LIM
    pitch_min_deg: float = -30.0          # FW_P_LIM_MIN
    pitch_max_deg: float = 30.0           # FW_P_LIM_MAX
    throttle_min: float = 0.0             # FW_THR_MIN
    throttle_max: float = 1.0             # FW_THR_MAX
    loss_timeout_s: float = 1.0           # COM_OF_LOSS_T


class Px4OffboardInputs:
    """PX4's offboard attitude setpoint and the offboard signal, for ``n`` vehicles (module docstring)."""

    def __init__(self, n: int, limits: Px4Limits = Px4Limits()):
        self.n, self.limits = int(n), limits
        self.rpy_rad = np.full((n, 3), np.nan)
        self.thrust = np.full(n, np.nan)
        self.last_s = np.full(n, _NEVER)
        self.refused = np.zeros(n, dtype=np.int64)

    def handle_set_attitude_target(self, i: int, q, thrust: float, type_mask: int, now: float):
        mask = int(type_mask)
        if mask & ATTITUDE_IGNORE:
            self.refused[i] += 1
            rates = not (mask & ROLL_RATE_IGNORE) and not (mask & PITCH_RATE_IGNORE)
            return [Ignored(i, "SET_ATTITUDE_TARGET", "rates" if rates else "no-attitude")]
        self.rpy_rad[i] = [float(x) for x in quaternion_to_euler(np.asarray(q, dtype=float))]
        if not mask & THROTTLE_IGNORE and not mask & THRUST_BODY_SET:
            self.thrust[i] = float(thrust)
        self.last_s[i] = now
        return [AttitudeApplied(i, True, True, True, not mask & THROTTLE_IGNORE)]

    def signal(self, now: float) -> np.ndarray:
        """(n,) bool: the offboard signal is present (a setpoint within COM_OF_LOSS_T)."""
        return (now - self.last_s) < self.limits.loss_timeout_s

    def lost(self, now: float) -> np.ndarray:
        """(n,) bool: had a signal, and it is older than COM_OF_LOSS_T now (fail safe)."""
        return np.isfinite(self.last_s) & ~self.signal(now)

    def targets(self, now: float):
        """(roll, pitch, throttle) clamped to FW_R_LIM, FW_P_LIM_*, FW_THR_*; NaN without a signal."""
        lim = self.limits
        on = self.signal(now)
        roll = np.clip(self.rpy_rad[:, 0], -np.deg2rad(lim.roll_limit_deg), np.deg2rad(lim.roll_limit_deg))
        pitch = np.clip(self.rpy_rad[:, 1], np.deg2rad(lim.pitch_min_deg), np.deg2rad(lim.pitch_max_deg))
        thr = np.clip(self.thrust, lim.throttle_min, lim.throttle_max)
        return np.where(on, roll, np.nan), np.where(on, pitch, np.nan), np.where(on, thr, np.nan)
