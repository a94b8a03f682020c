"""What a SITL vehicle does with the attitude-level messages real autopilots accept (issue 11); pure.

A mixin of :class:`sitl.vehicle.Vehicle` (its handlers table names these methods), so that ``vehicle.py`` keeps
the endpoint and this file the per-profile rules of :mod:`sitl.attitude_inputs`:

* SET_ATTITUDE_TARGET: PX4 (``Px4OffboardInputs``: mask 7, attitude + thrust, refreshes the offboard signal,
  flown in OFFBOARD, lost after ``COM_OF_LOSS_T`` — the existing setpoint-loss failsafe) or ArduPlane
  (``ArduPlaneInputs``: only in GUIDED, inverted mask 132 / 198 / 134, each axis reverts to the guided loiter
  ``GUIDED_TIMEOUT`` (3 s) after its own last update). An accepted target answers its sample in lockstep
  (:meth:`Vehicle.answered`: the message carries ``time_boot_ms`` like a setpoint) and keeps the stream alive.
* SET_POSITION_TARGET_LOCAL_NED to an ArduPlane flying a realistic airframe: ignored unless
  MAV_FRAME_LOCAL_OFFSET_NED, where only the guided altitude moves (mavform's ``accel`` setpoint does
  nothing, as on a real ArduPlane). On the ideal airframe (the paper's plant, which only takes accelerations)
  both profiles keep flying mavform's acceleration extension, as before.
* COMMAND_INT to an ArduPlane: MAV_CMD_DO_REPOSITION (192) moves the guided point (the loiter centre and
  altitude; a position out of range, an altitude not finite or beyond 83 km, or a non-global frame DENIED; ACCEPTED
  in GUIDED, or with the CHANGE_MODE flag after switching to GUIDED, else FAILED, as
  ``handle_command_int_do_reposition``), MAV_CMD_GUIDED_CHANGE_HEADING / _SPEED / _ALTITUDE (43000-43002) are
  validated by :class:`sitl.attitude_inputs.ArduPlaneSlew` and ACKed with its MAV_RESULT; the heading's bank
  (``ArduPlaneSlew.roll``) is flown as the roll target; once a speed or altitude was ACCEPTED, pitch and
  throttle come from ArduPlane's TECS on them (:class:`sitl.tecs.SlewTecs`), where the airframe wrapper gives
  the vehicle its state (``airframe_probe``: the realistic airframe; elsewhere the guided loiter flies them).
  Anything else goes to the common command handler.
* SYSTEM_TIME on the supervisor link with ``time_unix_usec`` 0 (no UTC: an autopilot sets its clock only from a
  plausible one) answers the sample of its ``time_boot_ms`` in lockstep (:meth:`Vehicle.answered`). An output
  that does not stream (``ardupilot-slew``: a few commands a second) sends it every sample when asked
  (``SupervisorOptions.answer_samples``), so the fleet can wait for it as for a setpoint. It keeps no stream
  alive and flies nothing; a GCS's SYSTEM_TIME (on the GCS link, or with a UTC time) answers nothing.

On the ideal airframe a SET_ATTITUDE_TARGET is refused (counted, a STATUSTEXT at most once a second): a point
mass that takes accelerations has no attitude loop to give it to.
"""

from __future__ import annotations

import math

import numpy as np

from mavform.link.codec import mavlink
from sitl.attitude_inputs import (
    ALT_FRAMES, LOCATION_ALT_MAX_M, ArduPlaneInputs, ArduPlaneLimits, ArduPlaneSlew, Px4Limits, Px4OffboardInputs,
)
from sitl.autopilot import Mode
from sitl.tecs import SlewTecs
from sitl.telemetry import EARTH_RADIUS_M, ORIGIN_ALT_M, ORIGIN_LAT_DEG, ORIGIN_LON_DEG, Link

STREAM_MAX_GAP_S = 0.5
GUIDED_COMMANDS = (43000, 43001, 43002)
PLANE_GUIDED = 15                       # ArduPlane's GUIDED custom mode


def _global_altitude_up(frame: int, z: float) -> float | None:
    """A global frame's altitude z as metres above home (the terrain is flat at home; the frames are ArduPlane's,
    :data:`~sitl.attitude_inputs.ALT_FRAMES`); None for a z that is not finite or beyond LOCATION_ALT_MAX_M, or a
    frame without an altitude frame."""
    kind = ALT_FRAMES.get(int(frame))
    if kind is None or not (math.isfinite(z) and abs(z) <= LOCATION_ALT_MAX_M):
        return None
    return float(z) - ORIGIN_ALT_M if kind == "absolute" else float(z)


class AttitudeEndpoint:
    """The attitude-level handlers of :class:`sitl.vehicle.Vehicle` (module docstring)."""

    def _init_attitude(self, airframe: str) -> None:
        self.airframe_kind = airframe
        self.attitude_time_boot_ms = -1
        self.attitude_refused = 0
        self.tick_time_boot_ms = -1         # the latest SYSTEM_TIME answer (lockstep without a stream)
        self._tick_last = -math.inf
        p = self.params
        if self.profile.is_px4:
            self.att_inputs = Px4OffboardInputs(1, Px4Limits(
                roll_limit_deg=p["FW_R_LIM"], pitch_min_deg=p["FW_P_LIM_MIN"], pitch_max_deg=p["FW_P_LIM_MAX"],
                throttle_max=p["FW_THR_MAX"], loss_timeout_s=p["COM_OF_LOSS_T"]))
            self.slew = None
        else:
            self.att_inputs = ArduPlaneInputs(1, ArduPlaneLimits(
                roll_limit_deg=p["ROLL_LIMIT_DEG"], pitch_min_deg=p["PTCH_LIM_MIN_DEG"],
                pitch_max_deg=p["PTCH_LIM_MAX_DEG"], throttle_min_pct=p["THR_MIN"], throttle_max_pct=p["THR_MAX"],
                trim_throttle_pct=p["TRIM_THROTTLE"], guided_timeout_s=p["GUIDED_TIMEOUT"]))
            self.slew = ArduPlaneSlew(1, roll_limit_deg=p["ROLL_LIMIT_DEG"])
        self.tecs = None                    # ArduPlane's speed/height loop for the slew targets (sitl/tecs.py)
        #: () -> (airspeed, height up, climb up, roll) of this vehicle's airframe now, set by the airframe
        #: wrapper that can tell (sitl/airframes.py RealisticFleet.bind); None: the slew's speed and altitude
        #: are stored, and the guided loiter flies pitch and throttle
        self.airframe_probe = None
        self.guided_centre_enu = None       # ArduPlane's guided point (DO_REPOSITION), None: where it entered
        self.guided_alt_m = None            # its altitude (up, m above home), None: the altitude of entry
        self.current_alt_m = 0.0            # the latest sample's altitude (up), set by the fleet model
        #: SET_POSITION_TARGET_LOCAL_NED may take the fast path (decoded without pymavlink) as an accel setpoint
        self._fast_setpoints = self.profile.is_px4 or not self.flies_attitude

    @property
    def flies_attitude(self) -> bool:
        """The airframe has attitude loops (``realistic``, ``jsbsim:…``): the profiles' attitude rules apply."""
        return self.airframe_kind != "ideal"

    @property
    def guided(self) -> bool:
        return self.autopilot.mode is Mode.OFFBOARD

    def ticking(self, now: float) -> bool:
        """The supervisor answers samples with SYSTEM_TIME (the last at most 0.5 s ago): lockstep waits for it."""
        return now - self._tick_last <= STREAM_MAX_GAP_S + 1e-9

    def _on_system_time(self, msg, link, addr, now, out):
        if link != Link.SUPERVISOR or msg.time_unix_usec != 0:       # a clock source answers nothing
            return
        self.tick_time_boot_ms = int(msg.time_boot_ms)
        self._tick_last = now

    def _stream_alive(self, now: float) -> None:
        if self._sp_last is None or now - self._sp_last > STREAM_MAX_GAP_S + 1e-9:
            self._sp_stream_start = now
        self._sp_last = now

    def _on_attitude_target(self, msg, link, addr, now, out):
        if msg.target_system != self.sysid:
            self.counters.setpoints_wrong_target += 1
            return
        if not self.flies_attitude:
            self.attitude_refused += 1
            self._refusal(out, now, "attitude on ideal", "SET_ATTITUDE_TARGET refused: the ideal airframe "
                          "flies accelerations (--airframe realistic)", link, addr)
            return
        q = tuple(msg.q)
        if not all(math.isfinite(x) for x in q + (msg.thrust,)):
            self.attitude_refused += 1
            self._refusal(out, now, "attitude non-finite", "SET_ATTITUDE_TARGET refused: non-finite", link, addr)
            return
        if self.profile.is_px4:
            events = self.att_inputs.handle_set_attitude_target(0, q, msg.thrust, msg.type_mask, now)
        else:
            events = self.att_inputs.handle_set_attitude_target(0, q, msg.thrust, msg.type_mask, now, self.guided)
        taken = any(type(e).__name__ == "AttitudeApplied" for e in events)
        # ArduPlane ignores it outside GUIDED (not a refusal), but the sample was answered: lockstep waits for the
        # stream (the supervisor's warm-up), as it does for PX4's pre-OFFBOARD stream
        ignored_outside_guided = not self.profile.is_px4 and not self.guided
        if not taken and not ignored_outside_guided:
            self.attitude_refused += 1
            return
        self.attitude_time_boot_ms = int(msg.time_boot_ms)
        self._stream_alive(now)
        if any(type(e).__name__ == "RudderYawForced" for e in events):
            self._refusal(out, now, "rudder yaw", f"SET_ATTITUDE_TARGET mask {msg.type_mask}: yaw angle on "
                          "the rudder (not flown)", link, addr)

    def _on_position_target(self, msg, link, addr, now, out):
        """SET_POSITION_TARGET_LOCAL_NED: ArduPlane's rules on an airframe with attitude loops, else the
        acceleration setpoint (:meth:`Vehicle._on_setpoint`)."""
        if self.profile.is_px4 or not self.flies_attitude:
            self._on_setpoint(msg, link, addr, now, out)
            return
        if msg.target_system != self.sysid:
            self.counters.setpoints_wrong_target += 1
            return
        alt = self.guided_alt_m if self.guided_alt_m is not None else self.current_alt_m
        events = self.att_inputs.handle_set_position_target_local_ned(
            0, msg.coordinate_frame, msg.type_mask, msg.z, now, self.guided, alt)
        if events and type(events[0]).__name__ == "AltitudeChanged":
            self.guided_alt_m = events[0].altitude_m
            self.command_dirty = True

    def _on_command_int(self, msg, link, addr, now, out):
        cmd = msg.command
        if self.profile.is_px4 or (cmd not in GUIDED_COMMANDS and cmd != mavlink.MAV_CMD_DO_REPOSITION):
            self._on_command(msg, link, addr, now, out)
            return
        if not self._for_me(msg):
            return
        if cmd == mavlink.MAV_CMD_DO_REPOSITION:
            result = self._reposition(msg, now, out, link, addr)
        else:
            result = self.slew.handle(0, cmd, msg.frame, msg.param1, msg.param2, msg.param3, msg.z, self.guided)
            if result == mavlink.MAV_RESULT_ACCEPTED and cmd == 43001:
                self.guided_alt_m = float(msg.z)
                self.command_dirty = True
        self._ack(out, link, addr, msg, cmd, result)

    def _reposition(self, msg, now, out, link, addr) -> int:
        """MAV_CMD_DO_REPOSITION as ``handle_command_int_do_reposition``: a latitude or longitude out of range
        (``check_latlng``), an altitude that is not finite or beyond ``LOCATION_ALT_MAX_M``, or a frame other than
        a global one → DENIED; then in GUIDED, or with the CHANGE_MODE flag (the vehicle switches to GUIDED first:
        QGroundControl's "go to location", MAVSDK's ``goto_location``), the guided point moves there → ACCEPTED;
        else FAILED."""
        up = _global_altitude_up(msg.frame, msg.z)
        if not (abs(msg.x) <= 90e7 and abs(msg.y) <= 180e7) or up is None:
            return mavlink.MAV_RESULT_DENIED
        flags = int(msg.param2) if math.isfinite(msg.param2) else 0
        if not self.guided:
            if not flags & mavlink.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE:
                return mavlink.MAV_RESULT_FAILED
            guided = self.profile.mode_of_custom(PLANE_GUIDED)
            if self._set_mode(guided, now, out, link, addr, "GUIDED",
                              (msg.get_srcSystem(), msg.get_srcComponent())) != mavlink.MAV_RESULT_ACCEPTED:
                return mavlink.MAV_RESULT_FAILED
        north = math.radians(msg.x / 1e7 - ORIGIN_LAT_DEG) * EARTH_RADIUS_M
        east = math.radians(msg.y / 1e7 - ORIGIN_LON_DEG) * EARTH_RADIUS_M * math.cos(math.radians(ORIGIN_LAT_DEG))
        self.guided_centre_enu = (east, north)
        self.guided_alt_m = up
        self.command_dirty = True
        return mavlink.MAV_RESULT_ACCEPTED

    def _entered_mode(self) -> None:
        """Every mode change: ArduPlane's GUIDED starts at the point where it is entered (``ModeGuided::_enter``),
        not at an earlier DO_REPOSITION's, and ``Mode::enter`` clears the slew targets and the forced attitude."""
        self.guided_centre_enu = self.guided_alt_m = None
        if self.slew is not None:               # ArduPlane: no target and no forced attitude survives it
            self.slew.reset(0)
            self.att_inputs.reset(0)
            if self.tecs is not None:
                self.tecs.reset()

    # -- what the airframe flies ------------------------------------------------------------------------
    def attitude_targets(self, now: float, course_rad: float) -> tuple[float, float, float]:
        """(roll, pitch, throttle) forced by an external controller at ``now``; NaN on the axes the vehicle's
        own guidance flies. PX4: in OFFBOARD with the signal; ArduPlane: per axis in GUIDED, or the roll of a
        guided heading (``course_rad``: the course over ground, rad from north)."""
        nan = (math.nan, math.nan, math.nan)
        if not self.guided or not self.flies_attitude:
            if self.tecs is not None:
                self.tecs.reset()
            return nan
        roll, pitch, thr = (float(x[0]) for x in self.att_inputs.targets(now))
        if self.slew is not None and math.isnan(roll) and not math.isnan(self.slew.heading_rad[0]):
            roll = float(self.slew.roll(np.array([course_rad]))[0])
        if self.slew is not None and math.isnan(pitch) and math.isnan(thr):
            pitch, thr = self._slew_speed_height(now)
        return roll, pitch, thr

    def _slew_speed_height(self, now: float) -> tuple[float, float]:
        """TECS on the slew's airspeed and altitude targets (:class:`sitl.tecs.SlewTecs`), once either was
        ACCEPTED and where the airframe wrapper gives the state; else (NaN, NaN): the guided loiter flies them."""
        s = self.slew
        if self.airframe_probe is None or (math.isnan(s.airspeed_mps[0]) and math.isnan(s.altitude_m[0])):
            return math.nan, math.nan
        if self.tecs is None:
            self.tecs = SlewTecs(self.airframe_params)
        airspeed, height, climb, roll = self.airframe_probe()
        return self.tecs.update(now, float(s.airspeed_mps[0]), float(s.airspeed_slew_mps2[0]),
                                float(s.altitude_m[0]), float(s.climb_rate_mps[0]), airspeed, height, climb, roll)

    def guided_overrides(self):
        """(loiter centre ENU or None, altitude or None) of ArduPlane's guided navigation."""
        if self.profile.is_px4 or not self.guided:
            return None, None
        return self.guided_centre_enu, self.guided_alt_m
