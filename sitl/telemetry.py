"""What a SITL vehicle sends and when: the telemetry schedule, the packed messages, the one-off replies; pure.

Every vehicle streams on both links (:class:`Link`) at the DESIGN §4 rates (:data:`DEFAULT_RATES_HZ`; the rate of
LOCAL_POSITION_NED is per link, and POSITION_TARGET_LOCAL_NED follows it unless given its own interval).
MAV_CMD_SET_MESSAGE_INTERVAL changes a stream (:meth:`Telemetry.set_interval`), MAV_CMD_REQUEST_MESSAGE asks for
a message once (:meth:`Telemetry.one_off`). A sample packs bytes directly from field values
(:class:`~mavform.link.wire.PacketTemplate`), not from pymavlink message objects: the hot path of the fleet.

The fleet-wide sample rows (:func:`basic_rows`, :func:`telemetry_rows`) are computed once per sample for every
vehicle, vectorised, from the physics state (ENU) and the commands in force; a vehicle reads its own row.
"""

from __future__ import annotations

import enum
import math
from typing import NamedTuple

import numpy as np

from mavform.frames import G_MPS2, enu_to_ned, rotation_D
from mavform.link.codec import ACCEL_ONLY_TYPE_MASK, FRAME_LOCAL_NED, mavlink
from mavform.link.wire import PacketTemplate
from sitl.profiles import PX4, Profile


class Link(enum.IntEnum):
    """The two MAVLink links of every vehicle."""

    GCS = 0
    SUPERVISOR = 1


class Outgoing(NamedTuple):
    """A datagram to send on ``link``; ``addr`` None means the link's configured target."""

    link: Link
    data: bytes
    addr: tuple | None = None


#: Geodetic origin of the local frame (ENU origin): PX4 SITL's default home, a field in Zurich; altitude AMSL.
ORIGIN_LAT_DEG = 47.397742
ORIGIN_LON_DEG = 8.545594
ORIGIN_ALT_M = 488.0
EARTH_RADIUS_M = 6378137.0

FLIGHT_SW_VERSION = (0 << 24) | (1 << 16) | (0 << 8) | 255   # 0.1.0, FIRMWARE_VERSION_TYPE_OFFICIAL

#: SYS_STATUS: what the vehicle has (present), uses (enabled: all of it, the motor outputs only when armed, as
#: ArduPilot reports them) and how it is (health: a bit is set unless that item has failed — present or not, as
#: ArduPilot's ``GCS::update_sensor_status_flags`` sets MAV_SYS_STATUS_GEOFENCE healthy when no fence is breached).
#: No fence, no RC receiver, no battery monitor: not present. The health of MAV_SYS_STATUS_GEOFENCE was 0 before,
#: which MAVProxy's fence module (healthy until told otherwise) announced as "fence breach".
SENSORS = (mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
           | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE | mavlink.MAV_SYS_STATUS_SENSOR_GPS
           | mavlink.MAV_SYS_STATUS_AHRS | mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
           | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION | mavlink.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
           | mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
           | mavlink.MAV_SYS_STATUS_PREARM_CHECK)
SENSORS_HEALTH = SENSORS | mavlink.MAV_SYS_STATUS_GEOFENCE


def sensor_bits(armed: bool) -> tuple[int, int, int]:
    """SYS_STATUS (present, enabled, health) of a vehicle (armed or not)."""
    enabled = SENSORS if armed else SENSORS & ~mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    return SENSORS, enabled, SENSORS_HEALTH

MSG = mavlink  # short alias for message ids
#: Streamed messages and their default rates (Hz) per link; LOCAL_POSITION_NED's supervisor rate is configurable.
#: POSITION_TARGET_LOCAL_NED goes with every LOCAL_POSITION_NED unless given its own interval.
DEFAULT_RATES_HZ = {
    MSG.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    MSG.MAVLINK_MSG_ID_LOCAL_POSITION_NED: None,      # per link: FleetConfig
    MSG.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: None,
    MSG.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 10.0,
    MSG.MAVLINK_MSG_ID_ATTITUDE: 10.0,
    MSG.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    MSG.MAVLINK_MSG_ID_GPS_RAW_INT: 1.0,
    MSG.MAVLINK_MSG_ID_VFR_HUD: 4.0,
}
#: Messages sent once on MAV_CMD_REQUEST_MESSAGE (besides the streamed ones).
ON_REQUEST = (MSG.MAVLINK_MSG_ID_AUTOPILOT_VERSION, MSG.MAVLINK_MSG_ID_HOME_POSITION,
              MSG.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN)

#: The packer of every streamed message (field values in wire order -> bytes).
TEMPLATES = {mid: PacketTemplate(mavlink.mavlink_map[mid]) for mid in DEFAULT_RATES_HZ}
_LPN, _PT = MSG.MAVLINK_MSG_ID_LOCAL_POSITION_NED, MSG.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED
_GPI, _ATT = MSG.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, MSG.MAVLINK_MSG_ID_ATTITUDE
_GPS, _VFR = MSG.MAVLINK_MSG_ID_GPS_RAW_INT, MSG.MAVLINK_MSG_ID_VFR_HUD
_HB, _SYS = MSG.MAVLINK_MSG_ID_HEARTBEAT, MSG.MAVLINK_MSG_ID_SYS_STATUS
#: Messages filled from the basic row (NED position and velocity) alone.
_CHEAP = {_HB, _LPN, _PT, MSG.MAVLINK_MSG_ID_SYS_STATUS}


class _Stream:
    """One scheduled message on one link: interval (ms, None = off) and next due time."""

    __slots__ = ("interval_ms", "next_ms", "explicit")

    def __init__(self, interval_ms):
        self.interval_ms = interval_ms
        self.next_ms = 0.0
        self.explicit = False


class Row:
    """A vehicle's sample row: the basic part at once, the full row on demand (call)."""

    __slots__ = ("basic", "full")

    def __init__(self, basic, full):
        self.basic, self.full = basic, full

    def __call__(self):
        return self.full()


def _interval_ms(rate_hz):
    return None if not rate_hz or rate_hz <= 0 else 1000.0 / rate_hz


def _initial_messages() -> dict:
    m = mavlink
    return {
        _HB: m.MAVLink_heartbeat_message(m.MAV_TYPE_FIXED_WING, m.MAV_AUTOPILOT_GENERIC, 0, 0, 0, 3),
        _LPN: m.MAVLink_local_position_ned_message(0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
        _PT: m.MAVLink_position_target_local_ned_message(
            0, FRAME_LOCAL_NED, ACCEL_ONLY_TYPE_MASK, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
        _GPI: m.MAVLink_global_position_int_message(0, 0, 0, 0, 0, 0, 0, 0, 0),
        _ATT: m.MAVLink_attitude_message(0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
        MSG.MAVLINK_MSG_ID_SYS_STATUS: m.MAVLink_sys_status_message(*sensor_bits(False), 100, 12600, 500,
                                                                    100, 0, 0, 0, 0, 0, 0),
        _GPS: m.MAVLink_gps_raw_int_message(0, m.GPS_FIX_TYPE_3D_FIX, 0, 0, 0, 80, 120, 0, 0, 14),
        _VFR: m.MAVLink_vfr_hud_message(0.0, 0.0, 0, 50, 0.0, 0.0),
    }


class Telemetry:
    """The telemetry of one vehicle: streams per link, the latest sample's field values, the packers.

    ``autopilot`` is read for the HEARTBEAT (mode, base_mode, system_status) and SYS_STATUS (armed);
    ``profile`` (:class:`sitl.profiles.Profile`) gives the HEARTBEAT's autopilot and custom_mode and
    AUTOPILOT_VERSION's capabilities; ``encoders`` are the vehicle's codecs per link (shared with its replies: one
    sequence number per link).
    """

    def __init__(self, sysid: int, autopilot, encoders: dict, position_rate_supervisor_hz: float,
                 position_rate_gcs_hz: float, profile: Profile = PX4):
        self.sysid = sysid
        self.autopilot = autopilot
        self.profile = profile
        self._enc = encoders
        self.position_rate_hz = {Link.SUPERVISOR: position_rate_supervisor_hz, Link.GCS: position_rate_gcs_hz}
        self.heartbeat_now = False          # a mode change: send a HEARTBEAT with the next sample
        rates = {link: dict(DEFAULT_RATES_HZ) for link in Link}
        for link, rate in self.position_rate_hz.items():
            rates[link][_LPN] = rate
            rates[link][_PT] = rate
        self.streams = {link: {mid: _Stream(_interval_ms(r)) for mid, r in rates[link].items()} for link in Link}
        #: mid -> field values in wire order (the latest sample's; answered by MAV_CMD_REQUEST_MESSAGE too)
        self.stream_values = {mid: TEMPLATES[mid].values_of(msg) for mid, msg in _initial_messages().items()}
        self._link_next = {link: 0.0 for link in Link}
        self._stream_items = tuple((link, tuple(self.streams[link].items())) for link in Link)

    # -- services ----------------------------------------------------------------------------------------
    def set_interval(self, link: Link, mid: int, interval_us: float, now: float) -> int:
        """MAV_CMD_SET_MESSAGE_INTERVAL: -1 off, 0 default, > 0 µs; the MAV_RESULT."""
        streams = self.streams[link]
        if mid not in streams:
            return mavlink.MAV_RESULT_DENIED
        stream = streams[mid]
        if interval_us == -1:
            stream.interval_ms = None
        elif interval_us == 0:
            rate = DEFAULT_RATES_HZ[mid]
            stream.interval_ms = _interval_ms(self.position_rate_hz[link] if rate is None else rate)
        elif interval_us > 0 and math.isfinite(interval_us):
            stream.interval_ms = interval_us / 1000.0
        else:
            return mavlink.MAV_RESULT_DENIED
        stream.explicit = interval_us != 0
        stream.next_ms = now * 1000.0
        if mid == _LPN:
            target = streams[_PT]
            if not target.explicit:
                target.interval_ms = stream.interval_ms
                target.next_ms = stream.next_ms
        self._update_link_next(link)
        return mavlink.MAV_RESULT_ACCEPTED

    def stream_message(self, mid: int):
        """The streamed message ``mid`` with the latest sample's values (a new pymavlink message object)."""
        if mid == _HB:
            self._fill_heartbeat()
        elif mid == _SYS:
            self._fill_sys_status()
        return TEMPLATES[mid].message(self.stream_values[mid])

    def one_off(self, mid: int, now: float):
        """The message sent once for MAV_CMD_REQUEST_MESSAGE (None: not available)."""
        m = mavlink
        lat, lon, alt = int(ORIGIN_LAT_DEG * 1e7), int(ORIGIN_LON_DEG * 1e7), int(ORIGIN_ALT_M * 1000)
        if mid == MSG.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return m.MAVLink_autopilot_version_message(self.profile.capabilities, FLIGHT_SW_VERSION, 0, 0, 1,
                                                       [0] * 8, [0] * 8,
                                                       [0] * 8, 0, 0, self.sysid)
        if mid == MSG.MAVLINK_MSG_ID_HOME_POSITION:
            return m.MAVLink_home_position_message(lat, lon, alt, 0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0,
                                                   int(now * 1e6))
        if mid == MSG.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN:
            return m.MAVLink_gps_global_origin_message(lat, lon, alt, int(now * 1e6))
        if mid in self.stream_values and mid != _PT:
            return self.stream_message(mid)    # the latest sample's values
        return None

    # -- the sample --------------------------------------------------------------------------------------
    def _fill_heartbeat(self) -> None:
        ap, prof = self.autopilot, self.profile
        self.stream_values[_HB] = (prof.custom_mode(ap.mode), prof.mav_type, prof.mav_autopilot,
                                   ap.base_mode, ap.system_status, 3)

    def _fill_sys_status(self) -> None:
        present, enabled, health = sensor_bits(self.autopilot.armed)
        self.stream_values[_SYS] = (present, enabled, health) + self.stream_values[_SYS][3:]

    def _update_link_next(self, link) -> None:
        self._link_next[link] = min((st.next_ms for st in self.streams[link].values()
                                     if st.interval_ms is not None), default=math.inf)

    def due(self, t_ms: int, row, accel_ned) -> list[Outgoing]:
        """The telemetry due at sample ``t_ms``: one datagram per link with every message due (bundled).

        ``row`` is this vehicle's sample: a :class:`Row` (the full row of :func:`telemetry_rows` evaluated only
        when a message needs it), ``accel_ned`` the command in force over the step that starts at this sample
        (echoed in POSITION_TARGET_LOCAL_NED).
        """
        hb_now = self.heartbeat_now
        self.heartbeat_now = False
        dues = []
        needs_row = has_hb = has_sys = False
        link_next = self._link_next
        for link, items in self._stream_items:
            due = []
            if t_ms >= link_next[link] - 1e-6:      # else no stream of this link is due (the earliest is later)
                nxt = math.inf
                for mid, stream in items:
                    interval = stream.interval_ms
                    if interval is None:
                        continue
                    next_ms = stream.next_ms
                    if t_ms >= next_ms - 1e-6:
                        due.append(mid)
                        if mid not in _CHEAP:
                            needs_row = True
                        elif mid == _HB:
                            has_hb = True
                        elif mid == _SYS:
                            has_sys = True
                        next_ms += interval
                        if next_ms <= t_ms:
                            next_ms = t_ms + interval
                        stream.next_ms = next_ms
                    if next_ms < nxt:
                        nxt = next_ms
                link_next[link] = nxt
            if hb_now and _HB not in due:
                due.insert(0, _HB)
            if due:
                dues.append((link, due))
        if not dues:
            return []
        self._fill(t_ms, row() if needs_row else row.basic, accel_ned, needs_row)
        if hb_now or has_hb:
            self._fill_heartbeat()
        if has_sys:
            self._fill_sys_status()
        values = self.stream_values
        out = []
        for link, due in dues:
            encode = self._enc[link].encode_values
            if len(due) == 1:
                mid = due[0]
                out.append(Outgoing(link, encode(TEMPLATES[mid], values[mid])))
            else:
                out.append(Outgoing(link, b"".join([encode(TEMPLATES[mid], values[mid]) for mid in due])))
        return out

    def _fill(self, t_ms: int, row: list, accel_ned, full: bool) -> None:
        north, east, down, vn, ve, vd = row[:6]
        values = self.stream_values
        values[_LPN] = (t_ms, north, east, down, vn, ve, vd)
        afx, afy, afz = accel_ned
        values[_PT] = (t_ms, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, afx, afy, afz, 0.0, 0.0, ACCEL_ONLY_TYPE_MASK,
                       FRAME_LOCAL_NED)
        if not full:
            return
        lat, lon, alt_mm, rel_mm, hdg_cdeg, roll, pitch, yaw, yawspeed, speed = row[6:16]
        airspeed, throttle = (row[16], row[17]) if len(row) > 16 else (speed, 50)
        values[_GPI] = (t_ms, lat, lon, alt_mm, rel_mm, int(vn * 100), int(ve * 100), int(vd * 100), hdg_cdeg)
        values[_ATT] = (t_ms, roll, pitch, yaw, 0.0, 0.0, yawspeed)
        values[_GPS] = (t_ms * 1000, lat, lon, alt_mm, 80, 120, int(speed * 100), hdg_cdeg,
                        mavlink.GPS_FIX_TYPE_3D_FIX, 14, 0, 0, 0, 0, 0, 0)
        values[_VFR] = (airspeed, speed, alt_mm / 1000.0, -vd, hdg_cdeg // 100, throttle)


# ----------------------------------------------------------------------------------------------------------
# the fleet's sample rows (vectorised over vehicles)

def basic_rows(state, u: np.ndarray):
    """NED position and velocity of every vehicle (lists), and the commands ``u`` (ENU, (n, 3)) in NED."""
    pos, vel = state.position, state.velocity
    basic = np.column_stack([pos[:, 1], pos[:, 0], -pos[:, 2], vel[:, 1], vel[:, 0], -vel[:, 2]]).tolist()
    return basic, enu_to_ned(u).tolist()


def telemetry_rows(s, u: np.ndarray, attitude=None) -> list[list]:
    """Full telemetry rows of every vehicle from the state ``s`` and the commands ``u`` (ENU, (n, 3)):
    NED pos/vel, lat, lon, alt_mm, rel_mm, hdg_cdeg, roll, pitch, yaw, yawspeed, speed. With ``attitude``
    (roll, pitch, yaw, airspeed, throttle %: an airframe's own state, :mod:`sitl.airframes`) the attitude is
    the airframe's and two columns follow: airspeed, throttle (VFR_HUD); without it the ideal point mass's
    attitude is the one that realises u (roll from ς of (3), pitch = μ)."""
    pos, vel = s.position, s.velocity
    north, east, up = pos[:, 1], pos[:, 0], pos[:, 2]
    lat = np.round((ORIGIN_LAT_DEG + np.degrees(north / EARTH_RADIUS_M)) * 1e7).astype(np.int64)
    lon = np.round((ORIGIN_LON_DEG + np.degrees(east / (EARTH_RADIUS_M * math.cos(math.radians(
        ORIGIN_LAT_DEG))))) * 1e7).astype(np.int64)
    alt_mm = np.round((ORIGIN_ALT_M + up) * 1000).astype(np.int64)
    rel_mm = np.round(up * 1000).astype(np.int64)
    yaw = np.mod(np.pi / 2 - s.phi + np.pi, 2 * np.pi) - np.pi          # NED yaw from the ENU azimuth
    hdg_cdeg = np.round(np.mod(np.degrees(yaw), 360.0) * 100).astype(np.int64) % 36000
    varsigma = np.einsum("nji,nj->ni", rotation_D(s.phi, s.mu), u + np.array([0.0, 0.0, G_MPS2]))
    roll = np.arctan2(-varsigma[:, 1], varsigma[:, 2])
    yawspeed = -varsigma[:, 1] / (s.speed * np.cos(s.mu))
    cols = [north, east, -up, vel[:, 1], vel[:, 0], -vel[:, 2]]
    pitch, extra = s.mu, []
    if attitude is not None:
        roll, pitch, yaw, airspeed, throttle = attitude
        hdg_cdeg = np.round(np.mod(np.degrees(yaw), 360.0) * 100).astype(np.int64) % 36000
        yawspeed = G_MPS2 * np.tan(roll) / np.maximum(airspeed, 1.0)     # coordinated turn
        extra = [airspeed, np.round(throttle)]
    table = np.column_stack(cols + [roll, pitch, yaw, yawspeed, s.speed] + extra).tolist()
    ints = np.column_stack([lat, lon, alt_mm, rel_mm, hdg_cdeg]).tolist()
    if extra:
        return [t[:6] + g + t[6:-1] + [int(t[-1])] for t, g in zip(table, ints)]
    return [t[:6] + g + t[6:] for t, g in zip(table, ints)]
