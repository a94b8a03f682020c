"""The ``ardupilot-slew`` output: MAV_CMD_GUIDED_CHANGE_HEADING / _SPEED / _ALTITUDE to ArduPlane. Pure.

Wire contract (ArduPlane ``GCS_MAVLINK_Plane::handle_command_int_guided_slew_commands``, built with
``AP_PLANE_OFFBOARD_GUIDED_SLEW_ENABLED``; COMMAND_INT only — sent as COMMAND_LONG they are not executed;
accepted only in GUIDED, else MAV_RESULT_FAILED):

* **43002 CHANGE_HEADING**: param1 heading type, ``HEADING_TYPE_COURSE_OVER_GROUND`` (0) or
  ``HEADING_TYPE_HEADING`` (1), else DENIED; param2 the heading in degrees, ``0 ≤ h < 360`` else DENIED;
  param3 the maximum lateral acceleration, m/s² (``MAX(param3, 0.05)``), which ``ModeGuided::update`` turns
  into the bank limit ``atan(param3/g)`` (and ``ROLL_LIMIT_DEG``). The roll then comes from the
  ``guidedHeading`` PID on the heading error, defaults P = 5000 cd/rad, I = D = 0: bank = 50° per radian of
  error. Sent here: course over ground (the direction the vehicle tracks), the heading that makes that PID ask
  for the mapping's bank, ``χ + φ_cmd[cd]/5000`` rad, and param3 = g·tan(bank limit of the profile).
* **43000 CHANGE_SPEED**: param1 speed type, only ``SPEED_TYPE_AIRSPEED`` (0) (else DENIED); param2 the target
  airspeed, m/s, within ``AIRSPEED_MIN … AIRSPEED_MAX`` (else DENIED: clipped here, and flagged); param3 the
  slew, m/s² (0 = as fast as possible). Sent: ``V_ref + (a·x̂) T_lead`` with the slew ``|Δ|/T_lead``: the
  airspeed demand then moves at the commanded tangential acceleration.
* **43001 CHANGE_ALTITUDE**: ``frame`` the altitude frame (MAV_FRAME_GLOBAL_RELATIVE_ALT (3) here: above
  home); z the altitude, m — −1 and 0 are DENIED (nudged by 1 cm here); param3 the climb/sink **rate**, m/s
  (not an acceleration; 0 = fastest). Sent: ``h_ref + (ḣ_ref + a_up τ_climb) T_lead`` at the rate that reaches
  it in T_lead, so the height demand climbs at ``ḣ_ref + a_up τ_climb``: the climb the command asks for once
  TECS's pitch loop (≈ ``τ_climb`` = 0.5 s) has followed it. (A target ``h + v T + ½ a T²`` asks for the climb
  ``v + a T/2`` at once, an acceleration of ``a T / (2 τ_climb)`` = 2 a: the loop then rang at ≈ 5 rad/s.)

**References, not the measured state.** ArduPlane's TECS flies the airspeed and height *demands* and rejects
what pushes the aircraft off them (its energy feedback and integrator: thrust loss, an additive fault, wind).
Targets anchored at the measured state every update (``V_a + a T``) would hand it an error of at most ``a T``
and so disable that rejection: under the Section 5 faults the followers drifted 20-30 m. So each follower has
references ``V_ref``, ``h_ref``, ``ḣ_ref``, integrated from the commanded tangential and vertical acceleration
and kept within :data:`REFERENCE_BAND` (1.5 m/s, 5 m) of the measured state (no wind-up when the airframe cannot
follow); they restart at the measured state when a follower was not encoded for 0.5 s. For the same reason the
control law does not compensate f̂ along the path or vertically through this output (TECS does;
:class:`mavform.adapters.realisable.SlewRealisable`).

Rate: the slew targets are idempotent and superseded by the next, so nothing waits for an ACK. Each axis is
sent at most every ``min_interval_ms`` (200 ms, 5/s) when its target moved beyond its deadband (heading 1°,
speed 0.3 m/s, altitude 0.5 m), and the stalest axis is re-sent every ``refresh_ms`` (2 s) even unchanged (a
lost datagram is then repaired): at most 15 COMMAND_INT a second per vehicle, ≈ 700 B/s (a 57600-baud radio
carries ≈ 5.7 kB/s for the whole link). Sending one axis per vehicle per 200 ms instead (the first version)
starved the speed and altitude behind the heading (slot error 1.6 against 0.7 m in
``tests/unit/test_adapters_slew_loop.py``). The slew targets do not time out in ArduPlane (unlike
SET_ATTITUDE_TARGET's 3 s), so silence is safe. This is the coarsest output: a heading, a speed and a height a
few times a second, not an acceleration at 50 Hz.

Lockstep: nothing here carries a sample's time, so with ``answer_samples`` every row of every tick also gets a
SYSTEM_TIME (``time_unix_usec`` 0, the sample's ``time_boot_ms``; :func:`~mavform.adapters.base.sample_answer`)
after its commands, which the SITL fleet in ``--lockstep`` waits for as for a setpoint. Only for the SITL: a
real autopilot has no lockstep, and the answers would cost a radio link 24 bytes per vehicle and sample.
"""

from __future__ import annotations

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as apm
from pymavlink.dialects.v20 import common as mavlink

from mavform.adapters.ardupilot_attitude import ARDUPLANE_LIMITS
from mavform.adapters.attitude import AttitudeProfile, accel_to_attitude, flight_path_axes
from mavform.adapters.base import AdapterReport, FollowerStates, command_int, count, rows, sample_answer
from mavform.frames import G_MPS2
from mavform.link import wire

CMD_CHANGE_SPEED = apm.MAV_CMD_GUIDED_CHANGE_SPEED          # 43000
CMD_CHANGE_ALTITUDE = apm.MAV_CMD_GUIDED_CHANGE_ALTITUDE    # 43001
CMD_CHANGE_HEADING = apm.MAV_CMD_GUIDED_CHANGE_HEADING      # 43002
assert (CMD_CHANGE_SPEED, CMD_CHANGE_ALTITUDE, CMD_CHANGE_HEADING) == (43000, 43001, 43002)
HEADING_TYPE_COURSE_OVER_GROUND = 0
SPEED_TYPE_AIRSPEED = 0
ALT_FRAME = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT          # 3
#: ArduPlane's guidedHeading PID default P gain, centidegrees of bank per radian of heading error
GUIDED_HEADING_P_CD_PER_RAD = 5000.0
_AXES = ("heading", "speed", "altitude")
#: how far the speed and height references may run ahead of the measured state: m/s, m (module docstring)
REFERENCE_BAND = (1.5, 5.0)
#: a follower not encoded for this long restarts its references at its measured state, ms
REFERENCE_RESTART_MS = 500
#: ArduPlane's climb limit TECS_CLMB_MAX / TECS_SINK_MAX, m/s (the climb reference stays inside)
CLIMB_LIMIT_MPS = 5.0


class ArdupilotSlewAdapter:
    name = "ardupilot-slew"

    def __init__(self, framer: wire.Framer, profile: AttitudeProfile = AttitudeProfile(**ARDUPLANE_LIMITS),
                 lead_s: float = 2.0, airspeed_range_mps: tuple[float, float] = (9.0, 22.0),
                 deadband=(1.0, 0.3, 0.5), min_interval_ms: int = 200, refresh_ms: int = 2000,
                 answer_samples: bool = False, climb_lead_s: float = 0.5):
        self.framer, self.profile = framer, profile
        self.lead_s, self.climb_lead_s = float(lead_s), float(climb_lead_s)
        self.airspeed_range_mps = tuple(float(v) for v in airspeed_range_mps)   # AIRSPEED_MIN / _MAX defaults
        self.deadband = np.asarray(deadband, dtype=float)                        # deg, m/s, m
        self.min_interval_ms, self.refresh_ms = int(min_interval_ms), int(refresh_ms)
        self.answer_samples = bool(answer_samples)         # a SYSTEM_TIME per row and tick (lockstep, SITL only)
        self.report = AdapterReport()
        self._sent = np.zeros((0, 3))
        self._sent_ms = np.zeros((0, 3), dtype=np.int64)
        #: per follower: airspeed, height (up) and climb references (module docstring), when last advanced
        self.references = np.zeros((0, 3))
        self._ref_ms = np.zeros(0, dtype=np.int64)

    def _ensure(self, n: int) -> None:
        if len(self._sent_ms) != n:
            self._sent = np.full((n, 3), np.nan)
            self._sent_ms = np.full((n, 3), -(10 ** 9), dtype=np.int64)
            self.references = np.zeros((n, 3))
            self._ref_ms = np.full(n, -(10 ** 9), dtype=np.int64)

    def targets(self, accel_ned: np.ndarray, state: FollowerStates, references: np.ndarray | None = None):
        """(heading deg [0, 360), airspeed m/s, altitude m above home, rates (n, 3): accel limit, slew, climb
        rate), the command, the saturated mask — per follower. ``references`` (n, 3): airspeed, height and climb
        references the speed and altitude targets are built on (:meth:`encode` keeps them); None: the measured
        state."""
        p, g, lead = self.profile, G_MPS2, self.lead_s
        cmd = accel_to_attitude(accel_ned, state.velocity_ned, p, state.wind_ned)
        v = np.asarray(state.velocity_ned, dtype=float)
        a = np.asarray(accel_ned, dtype=float)
        x_hat, _, _, airspeed = flight_path_axes(v, state.wind_ned)
        h = -np.asarray(state.position_ned, dtype=float)[:, 2]
        if references is None:
            v_ref, h_ref, c_ref = airspeed, h, -v[:, 2]
        else:
            v_ref, h_ref, c_ref = references.T
        course = np.arctan2(v[:, 1], v[:, 0])
        lead_rad = np.degrees(cmd.roll) * 100.0 / GUIDED_HEADING_P_CD_PER_RAD
        heading = np.mod(np.degrees(course + lead_rad), 360.0)
        heading = np.where(heading >= 360.0, 0.0, heading)
        a_t = np.einsum("ij,ij->i", a, x_hat)
        lo, hi = self.airspeed_range_mps
        speed_raw = v_ref + a_t * lead
        speed = np.clip(speed_raw, lo, hi)
        slew = np.maximum(np.abs(speed - v_ref) / lead, 0.1)
        alt = h_ref + (c_ref - a[:, 2] * self.climb_lead_s) * lead
        alt = np.where(np.isclose(alt, 0.0, atol=1e-3) | np.isclose(alt, -1.0, atol=1e-3), alt + 0.01, alt)
        climb = np.maximum(np.abs(alt - h_ref) / lead, 0.1)
        accel_limit = np.full(len(v), g * np.tan(p.bank_limit_rad))
        saturated = cmd.saturated | (speed != speed_raw)
        return heading, speed, alt, np.column_stack([accel_limit, slew, climb]), cmd, saturated

    def advance_references(self, accel_ned: np.ndarray, state: FollowerStates, t_ms: int,
                           mask: np.ndarray | None = None) -> np.ndarray:
        """The references (n, 3) at ``t_ms``: integrated from the commanded tangential and vertical acceleration
        since the follower's last encode, within :data:`REFERENCE_BAND` of the measured state; restarted at the
        measured state for a follower not encoded for :data:`REFERENCE_RESTART_MS`. Rows outside ``mask`` are
        left as they are."""
        v = np.asarray(state.velocity_ned, dtype=float)
        a = np.asarray(accel_ned, dtype=float)
        x_hat, _, _, airspeed = flight_path_axes(v, state.wind_ned)
        measured = np.column_stack([airspeed, -np.asarray(state.position_ned, dtype=float)[:, 2], -v[:, 2]])
        sel = np.ones(len(v), dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
        age = t_ms - self._ref_ms
        restart = sel & ((age > REFERENCE_RESTART_MS) | (age < 0))
        dt = np.where(sel & ~restart, age, 0) / 1000.0
        ref = self.references
        ref[:, 0] += np.einsum("ij,ij->i", a, x_hat) * dt
        ref[:, 2] -= a[:, 2] * dt
        ref[:, 1] += ref[:, 2] * dt
        ref[restart] = measured[restart]
        dv, dh = REFERENCE_BAND
        ref[sel, 0] = np.clip(ref[sel, 0], measured[sel, 0] - dv, measured[sel, 0] + dv)
        ref[sel, 1] = np.clip(ref[sel, 1], measured[sel, 1] - dh, measured[sel, 1] + dh)
        ref[sel, 2] = np.clip(ref[sel, 2], -CLIMB_LIMIT_MPS, CLIMB_LIMIT_MPS)
        self._ref_ms[sel] = t_ms
        return ref

    def encode(self, accel_ned: np.ndarray, state: FollowerStates, t_ms: int,
               mask: np.ndarray | None = None) -> list[tuple[int, bytes]]:
        ids = np.asarray(state.system_ids)
        n = len(ids)
        self._ensure(n)
        refs = self.advance_references(accel_ned, state, t_ms, mask)
        heading, speed, alt, rates, cmd, saturated = self.targets(accel_ned, state, refs)
        values = np.column_stack([heading, speed, alt])
        change = np.abs(values - self._sent)
        change[:, 0] = np.abs((change[:, 0] + 180.0) % 360.0 - 180.0)         # heading wraps
        ratio = np.where(np.isnan(change), np.inf, change / self.deadband)
        self.report = AdapterReport(saturated, cmd, {})
        out = []
        selected = rows(mask, n)
        for i in selected:
            for k in self._axes_due(i, t_ms, ratio[i]):
                out.append((i, self._command(int(ids[i]), k, values[i], rates[i])))
                self._sent[i, k] = values[i, k]
                self._sent_ms[i, k] = t_ms
                count(self.report, "COMMAND_INT:" + _AXES[k])
            if self.answer_samples:
                out.append((i, sample_answer(self.framer, t_ms)))
        if self.answer_samples:
            count(self.report, "SYSTEM_TIME", len(selected))
        return out

    def _axes_due(self, i: int, t_ms: int, ratio: np.ndarray) -> list[int]:
        """The axes row ``i`` sends now: each beyond its deadband whose own last command is ``min_interval_ms``
        old; with none, the stalest once it is ``refresh_ms`` old."""
        age = t_ms - self._sent_ms[i]
        due = [k for k in range(3) if ratio[k] >= 1.0 and age[k] >= self.min_interval_ms]
        if due:
            return due
        k = int(np.argmin(self._sent_ms[i]))
        return [k] if age[k] >= self.refresh_ms else []

    def _command(self, sysid: int, axis: int, values: np.ndarray, rates: np.ndarray) -> bytes:
        if axis == 0:
            return command_int(self.framer, sysid, CMD_CHANGE_HEADING, 0,
                               (HEADING_TYPE_COURSE_OVER_GROUND, values[0], rates[0], 0.0))
        if axis == 1:
            return command_int(self.framer, sysid, CMD_CHANGE_SPEED, 0,
                               (SPEED_TYPE_AIRSPEED, values[1], rates[1], 0.0))
        return command_int(self.framer, sysid, CMD_CHANGE_ALTITUDE, ALT_FRAME, (0.0, 0.0, rates[2], 0.0),
                           z=values[2])
