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
  slew, m/s² (0 = as fast as possible). Sent: ``V_a + (a·x̂) T_lead`` with the slew ``|Δ|/T_lead``, i.e. the
  commanded tangential acceleration. An unchanged speed is ACCEPTED and ignored by ArduPlane.
* **43001 CHANGE_ALTITUDE**: ``frame`` the altitude frame (MAV_FRAME_GLOBAL_RELATIVE_ALT (3) here: above
  home); z the altitude, m — −1 and 0 are DENIED (nudged by 1 cm here); param3 the climb/sink **rate**, m/s
  (not an acceleration; 0 = fastest). Sent: ``h + v_up T_lead + ½ a_up T_lead²`` at the rate that reaches it
  in T_lead.

Rate: the command path carries one COMMAND_INT (and its COMMAND_ACK) per vehicle at a time; this output sends
at most one command per vehicle every ``min_interval_ms`` (200 ms, 5/s), choosing the axis whose target moved
most beyond its deadband (heading 1°, speed 0.3 m/s, altitude 0.5 m), and re-sends the stalest axis every
``refresh_ms`` (2 s) even unchanged (a lost datagram is then repaired). The slew targets do not time out in
ArduPlane (unlike SET_ATTITUDE_TARGET's 3 s), so silence is safe. This is the coarsest output: a heading, a
speed and a height a few times a second, not an acceleration at 50 Hz.
"""

from __future__ import annotations

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as apm
from pymavlink.dialects.v20 import common as mavlink

from mavform.adapters.ardupilot_attitude import ARDUPLANE_LIMITS
from mavform.adapters.attitude import AttitudeProfile, accel_to_attitude, flight_path_axes
from mavform.adapters.base import AdapterReport, FollowerStates, command_int, count, rows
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


class ArdupilotSlewAdapter:
    name = "ardupilot-slew"

    def __init__(self, framer: wire.Framer, profile: AttitudeProfile = AttitudeProfile(**ARDUPLANE_LIMITS),
                 lead_s: float = 2.0, airspeed_range_mps: tuple[float, float] = (9.0, 22.0),
                 deadband=(1.0, 0.3, 0.5), min_interval_ms: int = 200, refresh_ms: int = 2000):
        self.framer, self.profile = framer, profile
        self.lead_s = float(lead_s)
        self.airspeed_range_mps = tuple(float(v) for v in airspeed_range_mps)   # AIRSPEED_MIN / _MAX defaults
        self.deadband = np.asarray(deadband, dtype=float)                        # deg, m/s, m
        self.min_interval_ms, self.refresh_ms = int(min_interval_ms), int(refresh_ms)
        self.report = AdapterReport()
        self._sent = np.zeros((0, 3))
        self._sent_ms = np.zeros((0, 3), dtype=np.int64)
        self._last_any_ms = np.zeros(0, dtype=np.int64)

    def _ensure(self, n: int) -> None:
        if len(self._last_any_ms) != n:
            self._sent = np.full((n, 3), np.nan)
            self._sent_ms = np.full((n, 3), -(10 ** 9), dtype=np.int64)
            self._last_any_ms = np.full(n, -(10 ** 9), dtype=np.int64)

    def targets(self, accel_ned: np.ndarray, state: FollowerStates):
        """(heading deg [0, 360), airspeed m/s, altitude m above home, rates (n, 3): accel limit, slew, climb
        rate), the command, the saturated mask — per follower."""
        p, g, lead = self.profile, G_MPS2, self.lead_s
        cmd = accel_to_attitude(accel_ned, state.velocity_ned, p, state.wind_ned)
        v = np.asarray(state.velocity_ned, dtype=float)
        a = np.asarray(accel_ned, dtype=float)
        x_hat, _, _, airspeed = flight_path_axes(v, state.wind_ned)
        course = np.arctan2(v[:, 1], v[:, 0])
        lead_rad = np.degrees(cmd.roll) * 100.0 / GUIDED_HEADING_P_CD_PER_RAD
        heading = np.mod(np.degrees(course + lead_rad), 360.0)
        heading = np.where(heading >= 360.0, 0.0, heading)
        a_t = np.einsum("ij,ij->i", a, x_hat)
        lo, hi = self.airspeed_range_mps
        speed_raw = airspeed + a_t * lead
        speed = np.clip(speed_raw, lo, hi)
        slew = np.maximum(np.abs(speed - airspeed) / lead, 0.1)
        h = -np.asarray(state.position_ned, dtype=float)[:, 2]
        alt = h - v[:, 2] * lead - 0.5 * a[:, 2] * lead * lead
        alt = np.where(np.isclose(alt, 0.0, atol=1e-3) | np.isclose(alt, -1.0, atol=1e-3), alt + 0.01, alt)
        climb = np.maximum(np.abs(alt - h) / lead, 0.1)
        accel_limit = np.full(len(v), g * np.tan(p.bank_limit_rad))
        saturated = cmd.saturated | (speed != speed_raw)
        return heading, speed, alt, np.column_stack([accel_limit, slew, climb]), cmd, saturated

    def encode(self, accel_ned: np.ndarray, state: FollowerStates, t_ms: int,
               mask: np.ndarray | None = None) -> list[tuple[int, bytes]]:
        ids = np.asarray(state.system_ids)
        n = len(ids)
        self._ensure(n)
        heading, speed, alt, rates, cmd, saturated = self.targets(accel_ned, state)
        values = np.column_stack([heading, speed, alt])
        change = np.abs(values - self._sent)
        change[:, 0] = np.abs((change[:, 0] + 180.0) % 360.0 - 180.0)         # heading wraps
        ratio = np.where(np.isnan(change), np.inf, change / self.deadband)
        self.report = AdapterReport(saturated, cmd, {})
        out = []
        for i in rows(mask, n):
            if t_ms - self._last_any_ms[i] < self.min_interval_ms:
                continue
            k = int(np.argmax(ratio[i]))
            if ratio[i, k] < 1.0:
                k = int(np.argmin(self._sent_ms[i]))
                if t_ms - self._sent_ms[i, k] < self.refresh_ms:
                    continue
            out.append((i, self._command(int(ids[i]), k, values[i], rates[i])))
            self._sent[i, k] = values[i, k]
            self._sent_ms[i, k] = t_ms
            self._last_any_ms[i] = t_ms
            count(self.report, "COMMAND_INT:" + _AXES[k])
        return out

    def _command(self, sysid: int, axis: int, values: np.ndarray, rates: np.ndarray) -> bytes:
        if axis == 0:
            return command_int(self.framer, sysid, CMD_CHANGE_HEADING, 0,
                               (HEADING_TYPE_COURSE_OVER_GROUND, values[0], rates[0], 0.0))
        if axis == 1:
            return command_int(self.framer, sysid, CMD_CHANGE_SPEED, 0,
                               (SPEED_TYPE_AIRSPEED, values[1], rates[1], 0.0))
        return command_int(self.framer, sysid, CMD_CHANGE_ALTITUDE, ALT_FRAME, (0.0, 0.0, rates[2], 0.0),
                           z=values[2])
