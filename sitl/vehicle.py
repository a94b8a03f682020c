"""SITL vehicles as MAVLink endpoints, and the fleet model that steps their physics; pure (no sockets, no clock).

Two classes:

* :class:`Vehicle` — one vehicle's MAVLink endpoint and autopilot: ``receive(data, link, addr, now)`` takes a
  datagram and returns the datagrams to send (:class:`Outgoing`); it keeps the parameters (``SIM_*`` faults and
  wind, ``COM_OF_LOSS_T`` ...), the services (commands, parameters, mission, message requests), the offboard
  rules, the telemetry schedule, and the command ``u`` (ENU, m/s²) it wants for the next physics step. It does
  **not** integrate its physics.
* :class:`FleetModel` — the whole fleet: the vectorised physics state of every vehicle (``mavform.plant.physics``), their
  faults and wind, and the simulation clock as an integer step counter (``t = k·dt``,
  ``time_boot_ms = round(k·dt·1000)``). One physics call per step for all vehicles (the hot path).

The asyncio edge (``sitl/fleet.py``) moves bytes between sockets and :meth:`FleetModel.receive`, and drives the
clock with :meth:`FleetModel.begin_sample` (telemetry of the current sample) and :meth:`FleetModel.advance`
(one physics step)::

    model = FleetModel(load_scenario())
    while True:
        send(model.begin_sample())          # timers, commands, telemetry of sample k
        ... deliver datagrams: send(model.receive(i, link, data, addr)) ...
        model.advance()                     # physics k -> k+1 with the commands in force

Start-up: every vehicle is DISARMED at its scenario initial state (``mavform.plant.world.fleet_state``), its physics
frozen but its telemetry streaming. ARM releases it from the next step on; from then its flight time
τ = (number of released steps)·dt drives the leader's reference, the fault schedule and the wind.
"""

from __future__ import annotations

import collections
import enum
import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from mavform.frames import G_MPS2, enu_to_ned, ned_to_enu, rotation_D
from mavform.link.codec import (
    ACCEL_ONLY_TYPE_MASK, FRAME_LOCAL_NED, AccelSetpoint, MavCodec, PacketTemplate, RefusalReason, mavlink,
    parse_accel_setpoint, statustext,
)
from mavform.plant import physics
from sitl.autopilot import Autopilot, Event, Guards, Mode, Result, mode_from_custom_mode, mode_from_px4
from mavform.plant.trajectory import Reference, tracking_accel
from mavform.plant.world import fleet_faults, fleet_state, fleet_wind, wind_seed


class Link(enum.IntEnum):
    """The two MAVLink links of every vehicle."""

    GCS = 0
    SUPERVISOR = 1


_SETPOINT_PACKET_LEN = 65          # MAVLink 2 SET_POSITION_TARGET_LOCAL_NED, unsigned, full payload
_CLAMP_MARGIN = 1.0 - 1e-9         # below this fraction of SIM_ACC_MAX² a setpoint is surely not clamped


class Outgoing(NamedTuple):
    """A datagram to send on ``link``; ``addr`` None means the link's configured target."""

    link: Link
    data: bytes
    addr: tuple | None = None


# ----------------------------------------------------------------------------------------------------------
# constants of the vehicle

#: Geodetic origin of the local frame (ENU origin): PX4 SITL's default home, a field in Zurich; altitude AMSL.
ORIGIN_LAT_DEG = 47.397742
ORIGIN_LON_DEG = 8.545594
ORIGIN_ALT_M = 488.0
EARTH_RADIUS_M = 6378137.0

STREAM_MAX_GAP_S = 0.5          # >= 2 Hz: a gap longer than this restarts the stream
OFFBOARD_STREAM_MIN_S = 1.0     # the stream must have lasted this long before OFFBOARD is accepted
REFUSAL_TEXT_INTERVAL_S = 1.0   # STATUSTEXT about refused setpoints at most once per second per reason
FORCE_ARM_MAGIC = 21196

# hold / loiter guidance gains (documented in docs/sitl.md)
K_VEL_PER_S = 0.5               # horizontal velocity loop
K_ALT_PER_S2 = 0.2              # altitude loop (ω_n ≈ 0.45 rad/s, ζ ≈ 0.9 with K_VZ)
K_VZ_PER_S = 0.8
K_RADIAL_PER_S = 0.3            # loiter: radial error -> radial velocity

CAPABILITIES = (
    mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
    | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
)
FLIGHT_SW_VERSION = (0 << 24) | (1 << 16) | (0 << 8) | 255   # 0.1.0, FIRMWARE_VERSION_TYPE_OFFICIAL

SENSORS = (mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
           | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE | mavlink.MAV_SYS_STATUS_SENSOR_GPS)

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


@dataclass(frozen=True)
class VehicleConfig:
    """Per-link telemetry rates (Hz) of LOCAL_POSITION_NED and the simulation step."""

    dt_s: float = 0.02
    position_rate_supervisor_hz: float = 50.0
    position_rate_gcs_hz: float = 10.0


# ----------------------------------------------------------------------------------------------------------
# parameters

class ParamType(enum.Enum):
    FLOAT = mavlink.MAV_PARAM_TYPE_REAL32
    INT = mavlink.MAV_PARAM_TYPE_INT32


@dataclass(frozen=True)
class ParamSpec:
    name: str
    default: float
    minimum: float
    maximum: float
    kind: ParamType = ParamType.FLOAT
    doc: str = ""
    allowed_extra: tuple[float, ...] = ()   # values allowed outside [minimum, maximum] (e.g. -1 = "at once")

    def accepts(self, value: float) -> bool:
        if not math.isfinite(value):
            return False
        if self.kind is ParamType.INT and value != int(value):
            return False
        return self.minimum <= value <= self.maximum or value in self.allowed_extra


def param_specs(index: int, scn) -> tuple[ParamSpec, ...]:
    """The parameter table of vehicle ``index`` (0 = leader); the order is the PARAM_VALUE index."""
    sysid = index + 1
    d_bar = 0.0 if index == 0 else float(scn.disturbance.d_bar_mps2)
    return (
        ParamSpec("MAV_SYS_ID", sysid, sysid, sysid, ParamType.INT, "system id (read-only: the port plan fixes it)"),
        ParamSpec("MAV_TYPE", mavlink.MAV_TYPE_FIXED_WING, mavlink.MAV_TYPE_FIXED_WING,
                  mavlink.MAV_TYPE_FIXED_WING, ParamType.INT, "vehicle type (read-only)"),
        ParamSpec("COM_OF_LOSS_T", 1.0, 0.02, 60.0, doc="offboard setpoint loss timeout, s"),
        ParamSpec("NAV_LOITER_RAD", 80.0, 25.0, 1000.0, doc="loiter radius, m"),
        ParamSpec("SIM_ACC_MAX", float(scn.command_limit_mps2), 1.0, 100.0,
                  doc="setpoint magnitude limit ‖u‖, m/s² (larger setpoints are clamped and counted)"),
        ParamSpec("SIM_FLT_AX", 0.0, -30.0, 30.0, doc="additive fault u_a, north, m/s²"),
        ParamSpec("SIM_FLT_AY", 0.0, -30.0, 30.0, doc="additive fault u_a, east, m/s²"),
        ParamSpec("SIM_FLT_AZ", 0.0, -30.0, 30.0, doc="additive fault u_a, down, m/s²"),
        ParamSpec("SIM_FLT_DELTA", 0.0, 0.0, 1.0, doc="loss of effectiveness δ of (4)"),
        ParamSpec("SIM_FLT_SHAPE", 0, 0, 3, ParamType.INT, "0 const, 1 sine, 2 ramp (per s), 3 one-minus-cos"),
        ParamSpec("SIM_FLT_FREQ", 0.0, 0.0, 10.0, doc="frequency of the sine / one-minus-cos shapes, Hz"),
        ParamSpec("SIM_FLT_START", -1.0, 0.0, 1e6, doc="flight time of the fault onset, s; -1 = at once",
                  allowed_extra=(-1.0,)),
        ParamSpec("SIM_DIST_MAX", d_bar, 0.0, 10.0, doc="disturbance bound d̄ on ‖d‖, m/s²"),
        ParamSpec("SIM_DIST_SEED", wind_seed(scn, index), 0, 2 ** 24, ParamType.INT,
                  "seed of the disturbance generator"),
    )


_FAULT_PARAMS = ("SIM_FLT_AX", "SIM_FLT_AY", "SIM_FLT_AZ", "SIM_FLT_DELTA", "SIM_FLT_SHAPE", "SIM_FLT_FREQ",
                 "SIM_FLT_START")


# ----------------------------------------------------------------------------------------------------------
# events (for logs and tests; the datagrams are what goes on the wire)

@dataclass(frozen=True)
class ModeChanged:
    t_s: float
    armed: bool
    mode: Mode
    failsafe: bool


@dataclass(frozen=True)
class SetpointRejected:
    t_s: float
    reason: RefusalReason
    detail: str


@dataclass(frozen=True)
class ParamChanged:
    t_s: float
    name: str
    value: float


@dataclass(frozen=True)
class FaultActivated:
    t_s: float
    flight_time_s: float


@dataclass
class Counters:
    """What a vehicle counts (never raises for): refused and clamped setpoints, bad packets, lockstep timeouts."""

    setpoints_accepted: int = 0
    setpoints_clamped: int = 0
    setpoints_wrong_target: int = 0
    refused: dict = field(default_factory=lambda: {r: 0 for r in RefusalReason})
    commands_unsupported: int = 0
    params_refused: int = 0
    params_unknown: int = 0
    lockstep_timeouts: int = 0

    def refused_total(self) -> int:
        return sum(self.refused.values())


class _Stream:
    """One scheduled message on one link: interval (ms, None = off) and next due time."""

    __slots__ = ("interval_ms", "next_ms", "explicit")

    def __init__(self, interval_ms):
        self.interval_ms = interval_ms
        self.next_ms = 0.0
        self.explicit = False


class _Row:
    """A vehicle's sample row: the basic part at once, the full row on demand (call)."""

    __slots__ = ("basic", "full")

    def __init__(self, basic, full):
        self.basic, self.full = basic, full

    def __call__(self):
        return self.full()


def _interval_ms(rate_hz):
    return None if not rate_hz or rate_hz <= 0 else 1000.0 / rate_hz


# ----------------------------------------------------------------------------------------------------------

class Vehicle:
    """One vehicle's MAVLink endpoint and autopilot (pure).

    Parameters
    ----------
    index:
        k = 0 (leader) .. N; sysid = k + 1, compid = 1.
    scn:
        The :class:`~mavform.scenario.Scenario` (reference, parameter defaults).
    faults, wind:
        The fleet's :class:`~mavform.plant.physics.Faults` and :class:`~mavform.plant.physics.Wind`; the vehicle owns row ``index``
        of both (its ``SIM_`` parameters write there).
    config:
        :class:`VehicleConfig`.

    Time: every method takes ``now`` (simulation seconds of the current sample); ``flight_time_s`` is supplied
    by the fleet model (released steps · dt).
    """

    def __init__(self, index: int, scn, faults: physics.Faults, wind: physics.Wind,
                 config: VehicleConfig = VehicleConfig()):
        self.index = int(index)
        self.sysid = self.index + 1
        self.is_leader = self.index == 0
        self.config = config
        self.reference = Reference.from_leader(scn.leader)
        self.autopilot = Autopilot(has_mission=self.is_leader)
        self.faults = faults
        self.wind = wind
        self.counters = Counters()
        self.events: collections.deque = collections.deque(maxlen=1000)
        self.specs = param_specs(self.index, scn)
        self._spec = {s.name: (i, s) for i, s in enumerate(self.specs)}
        self.params = {s.name: float(s.default) for s in self.specs}
        self._enc = {link: MavCodec(self.sysid, 1) for link in Link}
        self._dec = {link: MavCodec(self.sysid, 1) for link in Link}
        self.flight_time_s = 0.0
        # offboard setpoint stream
        self.setpoint_enu = np.zeros(3)
        self.setpoint_ned = (0.0, 0.0, 0.0)
        self.setpoint_time_boot_ms = -1
        self._sp_last = None
        self._sp_stream_start = None
        self._refusal_text_at = {r: -math.inf for r in RefusalReason}
        # guidance latched at mode entry (hold / loiter)
        self._latch_pending = True
        self._hold_velocity = (0.0, 0.0)
        self._hold_speed = 0.0
        self._hold_alt = 0.0
        self._loiter_centre = (0.0, 0.0)
        self.command_dirty = True         # mode changed: the fleet must recompute the own command
        self._heartbeat_now = False
        # the scenario's fault schedule for this vehicle (already in the Faults row; reflected in params)
        onset = float(faults.onset[self.index])
        self._schedule_onset = onset if math.isfinite(onset) and self._row_has_fault() else None
        # telemetry schedule and pre-built messages
        rates = {
            Link.SUPERVISOR: dict(DEFAULT_RATES_HZ), Link.GCS: dict(DEFAULT_RATES_HZ)}
        for link, rate in ((Link.SUPERVISOR, config.position_rate_supervisor_hz),
                           (Link.GCS, config.position_rate_gcs_hz)):
            rates[link][MSG.MAVLINK_MSG_ID_LOCAL_POSITION_NED] = rate
            rates[link][MSG.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED] = rate
        self.streams = {link: {mid: _Stream(_interval_ms(r)) for mid, r in rates[link].items()} for link in Link}
        self._build_messages()

    # -- identity / state --------------------------------------------------------------------------------
    @property
    def released(self) -> bool:
        """True when the physics runs (armed)."""
        return self.autopilot.armed

    @property
    def mode(self) -> Mode:
        return self.autopilot.mode

    def param_count(self) -> int:
        return len(self.specs)

    def streaming(self, now: float) -> bool:
        """Valid setpoints arrive at >= 2 Hz (the last one is at most 0.5 s old)."""
        return self._sp_last is not None and now - self._sp_last <= STREAM_MAX_GAP_S + 1e-9

    def offboard_ready(self, now: float) -> bool:
        """PX4's OFFBOARD entry rule: valid setpoints at >= 2 Hz for >= 1 s."""
        return self.streaming(now) and now - self._sp_stream_start >= OFFBOARD_STREAM_MIN_S - 1e-9

    def answered(self, sample_ms: int) -> bool:
        """Lockstep: the latest valid setpoint answers the sample with this time_boot_ms."""
        return self.setpoint_time_boot_ms == sample_ms

    # -- receive -----------------------------------------------------------------------------------------
    def receive(self, data: bytes, link: Link, addr, now: float) -> list[Outgoing]:
        """Process one datagram received on ``link`` from ``addr`` at sample time ``now``; the datagrams to send."""
        out: list[Outgoing] = []
        if len(data) == _SETPOINT_PACKET_LEN:      # the hot path: one setpoint, decoded without pymavlink
            fields = self._dec[link].decode_setpoint(data)
            if fields is not None:
                self._on_setpoint(fields, link, addr, now, out)
                return out
        for msg in self._dec[link].decode(data):
            handler = self._HANDLERS.get(msg.get_type())
            if handler is not None:
                handler(self, msg, link, addr, now, out)
        return out

    @property
    def bad_packets(self) -> int:
        return sum(d.bad_packets for d in self._dec.values())

    def _for_me(self, msg) -> bool:
        return msg.target_system in (0, self.sysid) and getattr(msg, "target_component", 0) in (0, 1)

    def _send(self, out, link, msg, addr=None):
        out.append(Outgoing(link, self._enc[link].encode(msg), addr))

    def _text(self, out, severity, text, link=None, addr=None):
        """STATUSTEXT to one requester, or (link None) on both links' targets."""
        msg = statustext(severity, text)
        if link is None:
            for lk in Link:
                self._send(out, lk, msg)
        else:
            self._send(out, link, msg, addr)

    def _on_setpoint(self, msg, link, addr, now, out):
        if msg.target_system != self.sysid:
            self.counters.setpoints_wrong_target += 1
            return
        sp = parse_accel_setpoint(msg)
        if not isinstance(sp, AccelSetpoint):
            self.counters.refused[sp.reason] += 1
            self.events.append(SetpointRejected(now, sp.reason, sp.detail))
            if now - self._refusal_text_at[sp.reason] >= REFUSAL_TEXT_INTERVAL_S:
                self._refusal_text_at[sp.reason] = now
                self._text(out, mavlink.MAV_SEVERITY_WARNING, f"setpoint refused: {sp.detail}", link, addr)
            return
        n, e, d = sp.accel_ned
        limit = self.params["SIM_ACC_MAX"]
        if n * n + e * e + d * d < _CLAMP_MARGIN * limit * limit:     # clearly inside: no numpy needed
            self.setpoint_enu = np.array((e, n, -d))                     # = ned_to_enu, exactly
            self.setpoint_ned = (n, e, d)
        else:
            u = ned_to_enu(np.array(sp.accel_ned))
            norm = float(np.linalg.norm(u))
            if norm > limit:
                u = u * (limit / norm)
                self.counters.setpoints_clamped += 1
            self.setpoint_enu = u
            self.setpoint_ned = tuple(enu_to_ned(u).tolist())
        self.counters.setpoints_accepted += 1
        self.setpoint_time_boot_ms = sp.time_boot_ms
        if self._sp_last is None or now - self._sp_last > STREAM_MAX_GAP_S + 1e-9:
            self._sp_stream_start = now
        self._sp_last = now

    def _ack(self, out, link, addr, msg, command, result):
        self._send(out, link, mavlink.MAVLink_command_ack_message(
            command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()), addr)

    def _on_command(self, msg, link, addr, now, out):
        if not self._for_me(msg):
            return
        cmd = msg.command
        if cmd == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            event = Event.ARM if msg.param1 >= 0.5 else Event.DISARM
            result = self._apply(event, now, out, link, addr)
        elif cmd == mavlink.MAV_CMD_DO_SET_MODE:
            if not int(msg.param1) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                result = mavlink.MAV_RESULT_DENIED
                self._text(out, mavlink.MAV_SEVERITY_WARNING, "mode: only custom modes (PX4 encoding)", link, addr)
            else:
                result = self._set_mode(mode_from_px4(msg.param2, msg.param3), now, out, link, addr,
                                        f"{int(msg.param2)}/{int(msg.param3)}")
        elif cmd in (mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
                     mavlink.MAV_CMD_GET_HOME_POSITION):
            mid = {mavlink.MAV_CMD_REQUEST_MESSAGE: None,
                   mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: MSG.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                   mavlink.MAV_CMD_GET_HOME_POSITION: MSG.MAVLINK_MSG_ID_HOME_POSITION}[cmd]
            mid = int(msg.param1) if mid is None else mid
            reply = self._one_off(mid, now)
            self._ack(out, link, addr, msg, cmd,
                      mavlink.MAV_RESULT_ACCEPTED if reply is not None else mavlink.MAV_RESULT_DENIED)
            if reply is not None:
                self._send(out, link, reply, addr)
            return
        elif cmd == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            result = self._set_interval(link, int(msg.param1), msg.param2, now)
        else:
            self.counters.commands_unsupported += 1
            result = mavlink.MAV_RESULT_UNSUPPORTED
        self._ack(out, link, addr, msg, cmd, result)

    def _on_set_mode(self, msg, link, addr, now, out):
        if msg.target_system != self.sysid:
            return
        if not msg.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            result = mavlink.MAV_RESULT_DENIED
        else:
            result = self._set_mode(mode_from_custom_mode(msg.custom_mode), now, out, link, addr,
                                    f"custom_mode {msg.custom_mode}")
        # SET_MODE has no reply of its own; acknowledged as DO_SET_MODE (as ArduPilot does)
        self._ack(out, link, addr, msg, mavlink.MAV_CMD_DO_SET_MODE, result)

    _RESULT = {Result.ACCEPTED: mavlink.MAV_RESULT_ACCEPTED, Result.DENIED: mavlink.MAV_RESULT_DENIED,
               Result.TEMPORARILY_REJECTED: mavlink.MAV_RESULT_TEMPORARILY_REJECTED,
               Result.IGNORED: mavlink.MAV_RESULT_ACCEPTED}

    def _set_mode(self, mode, now, out, link, addr, what) -> int:
        if mode is None:
            self._text(out, mavlink.MAV_SEVERITY_WARNING, f"mode {what}: not supported", link, addr)
            return mavlink.MAV_RESULT_DENIED
        return self._apply(self._set_event(mode), now, out, link, addr)

    @staticmethod
    def _set_event(mode: Mode) -> Event:
        return {Mode.POSCTL: Event.SET_POSCTL, Mode.MISSION: Event.SET_MISSION, Mode.LOITER: Event.SET_LOITER,
                Mode.OFFBOARD: Event.SET_OFFBOARD}[mode]

    def _apply(self, event: Event, now: float, out, link=None, addr=None) -> int:
        """Run an event through the mode machine; STATUSTEXT on refusal and on change; MAV_RESULT."""
        ap = self.autopilot
        mode_before = ap.mode
        outcome = ap.handle(event, Guards(offboard_ready=self.offboard_ready(now)))
        if outcome.result in (Result.DENIED, Result.TEMPORARILY_REJECTED):
            self._text(out, mavlink.MAV_SEVERITY_WARNING, f"{event.value} refused: {outcome.reason}", link, addr)
        elif outcome.changed:
            if ap.mode is not mode_before or event is Event.ARM:
                self._latch_pending = True
            self.command_dirty = True
            self._heartbeat_now = True
            self.events.append(ModeChanged(now, ap.armed, ap.mode, ap.failsafe))
            if event is Event.SETPOINT_LOSS:
                self._text(out, mavlink.MAV_SEVERITY_CRITICAL, "offboard setpoints lost: failsafe LOITER")
            else:
                state = "ARMED" if ap.armed else "DISARMED"
                self._text(out, mavlink.MAV_SEVERITY_INFO, f"{state} {ap.mode.value}")
        return self._RESULT[outcome.result]

    def _set_interval(self, link, mid, interval_us, now) -> int:
        streams = self.streams[link]
        if mid not in streams:
            return mavlink.MAV_RESULT_DENIED
        stream = streams[mid]
        if interval_us == -1:
            stream.interval_ms = None
        elif interval_us == 0:
            rate = DEFAULT_RATES_HZ[mid]
            if rate is None:
                rate = (self.config.position_rate_supervisor_hz if link is Link.SUPERVISOR
                        else self.config.position_rate_gcs_hz)
            stream.interval_ms = _interval_ms(rate)
        elif interval_us > 0 and math.isfinite(interval_us):
            stream.interval_ms = interval_us / 1000.0
        else:
            return mavlink.MAV_RESULT_DENIED
        stream.explicit = interval_us != 0
        stream.next_ms = now * 1000.0
        if mid == MSG.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            target = streams[MSG.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED]
            if not target.explicit:
                target.interval_ms = stream.interval_ms
                target.next_ms = stream.next_ms
        self._update_link_next(link)
        return mavlink.MAV_RESULT_ACCEPTED

    # -- parameters --------------------------------------------------------------------------------------
    def _param_value(self, name: str):
        i, spec = self._spec[name]
        return mavlink.MAVLink_param_value_message(name.encode(), float(self.params[name]), spec.kind.value,
                                                   len(self.specs), i)

    def _on_param_list(self, msg, link, addr, now, out):
        if not self._for_me(msg):
            return
        for spec in self.specs:
            self._send(out, link, self._param_value(spec.name), addr)

    def _on_param_read(self, msg, link, addr, now, out):
        if not self._for_me(msg):
            return
        if msg.param_index >= 0:
            if msg.param_index < len(self.specs):
                self._send(out, link, self._param_value(self.specs[msg.param_index].name), addr)
            else:
                self.counters.params_unknown += 1
        elif msg.param_id in self._spec:
            self._send(out, link, self._param_value(msg.param_id), addr)
        else:
            self.counters.params_unknown += 1

    def _on_param_set(self, msg, link, addr, now, out):
        if not self._for_me(msg):
            return
        name = msg.param_id
        if name not in self._spec:
            self.counters.params_unknown += 1
            self._text(out, mavlink.MAV_SEVERITY_WARNING, f"unknown parameter {name}", link, addr)
            return
        ok = self.set_param(name, float(msg.param_value), now)
        if not ok:
            _, spec = self._spec[name]
            self._text(out, mavlink.MAV_SEVERITY_WARNING,
                       f"{name}: {msg.param_value:g} refused [{spec.minimum:g}, {spec.maximum:g}]", link, addr)
        self._send(out, link, self._param_value(name), addr)

    def set_param(self, name: str, value: float, now: float) -> bool:
        """Set a parameter (takes effect at once); False (and nothing changed) if the value is refused."""
        _, spec = self._spec[name]
        if not spec.accepts(value) or (spec.minimum == spec.maximum and value != spec.default):
            self.counters.params_refused += 1
            return False
        self.params[name] = float(value)
        self.events.append(ParamChanged(now, name, value))
        i = self.index
        if name in _FAULT_PARAMS:
            self._write_fault_from_params()
            self._schedule_onset = None     # a fault set by parameter replaces the scheduled one
        elif name == "SIM_DIST_MAX":
            self.wind.d_bar[i] = value
        elif name == "SIM_DIST_SEED":
            self.wind.reseed(i, int(value))
        elif name == "NAV_LOITER_RAD" and self.mode is Mode.LOITER:
            self._latch_pending = True
            self.command_dirty = True
        return True

    def _write_fault_from_params(self) -> None:
        p = self.params
        start = p["SIM_FLT_START"]
        omega = 2.0 * math.pi * p["SIM_FLT_FREQ"]
        self.faults.set(self.index, amplitude=ned_to_enu(np.array([p["SIM_FLT_AX"], p["SIM_FLT_AY"],
                                                                   p["SIM_FLT_AZ"]])),
                        shape=(int(p["SIM_FLT_SHAPE"]),) * 3, omega=(omega,) * 3, delta=p["SIM_FLT_DELTA"],
                        onset=self.flight_time_s if start < 0 else start)

    def _row_has_fault(self) -> bool:
        i = self.index
        return bool(np.any(self.faults.amplitude[i] != 0) or self.faults.delta[i] != 0)

    def _reflect_scheduled_fault(self) -> None:
        """Mirror an activated scheduled fault in the SIM_FLT_* parameters, where it is expressible."""
        i, f = self.index, self.faults
        a_ned = enu_to_ned(f.amplitude[i])
        for name, a in zip(("SIM_FLT_AX", "SIM_FLT_AY", "SIM_FLT_AZ"), a_ned.tolist()):
            self.params[name] = a
        self.params["SIM_FLT_DELTA"] = float(f.delta[i])
        self.params["SIM_FLT_START"] = float(f.onset[i])
        used = f.amplitude[i] != 0
        shapes = set(f.shape[i][used].tolist())
        omegas = set(f.omega[i][used & (f.shape[i] % 2 == 1)].tolist())
        if len(shapes) == 1:
            self.params["SIM_FLT_SHAPE"] = float(shapes.pop())
        if len(omegas) == 1:
            self.params["SIM_FLT_FREQ"] = omegas.pop() / (2.0 * math.pi)

    # -- mission -----------------------------------------------------------------------------------------
    def _on_mission_list(self, msg, link, addr, now, out):
        if not self._for_me(msg):
            return
        self._send(out, link, mavlink.MAVLink_mission_count_message(
            msg.get_srcSystem(), msg.get_srcComponent(), 0, msg.mission_type), addr)

    _HANDLERS = {
        "SET_POSITION_TARGET_LOCAL_NED": _on_setpoint,
        "COMMAND_LONG": _on_command,
        "COMMAND_INT": _on_command,
        "SET_MODE": _on_set_mode,
        "PARAM_REQUEST_LIST": _on_param_list,
        "PARAM_REQUEST_READ": _on_param_read,
        "PARAM_SET": _on_param_set,
        "MISSION_REQUEST_LIST": _on_mission_list,
    }

    # -- timers (called by the fleet model at every sample) ----------------------------------------------
    def check_timers(self, now: float) -> list[Outgoing]:
        """Setpoint-loss failsafe and scheduled fault activation at sample time ``now``."""
        out: list[Outgoing] = []
        ap = self.autopilot
        if ap.armed and ap.mode is Mode.OFFBOARD:
            if self._sp_last is None or now - self._sp_last > self.params["COM_OF_LOSS_T"] + 1e-9:
                self._apply(Event.SETPOINT_LOSS, now, out)
        if self._schedule_onset is not None and ap.armed and self.flight_time_s >= self._schedule_onset:
            self._schedule_onset = None
            self._reflect_scheduled_fault()
            self.events.append(FaultActivated(now, self.flight_time_s))
            self._text(out, mavlink.MAV_SEVERITY_NOTICE, f"scheduled fault active at {self.flight_time_s:.2f} s")
        return out

    # -- guidance ----------------------------------------------------------------------------------------
    def own_command(self, position: np.ndarray, velocity: np.ndarray) -> np.ndarray:
        """The command u (ENU, m/s²) of the vehicle's own guidance in its mode (not OFFBOARD), from the state
        of the current sample; MISSION: :func:`~mavform.plant.trajectory.tracking_accel` at the flight time."""
        self.command_dirty = False
        mode = self.autopilot.mode
        if mode is Mode.MISSION:
            return tracking_accel(self.reference, self.flight_time_s, position, velocity)
        px, py, pz = position.tolist()
        vx, vy, vz = velocity.tolist()
        if self._latch_pending:
            self._latch_pending = False
            speed_h = math.hypot(vx, vy) or 1.0
            self._hold_speed = math.sqrt(vx * vx + vy * vy + vz * vz)
            self._hold_velocity = (self._hold_speed * vx / speed_h, self._hold_speed * vy / speed_h)
            self._hold_alt = pz
            radius = self.params["NAV_LOITER_RAD"]
            self._loiter_centre = (px - radius * vy / speed_h, py + radius * vx / speed_h)   # left: CCW
        uz = K_ALT_PER_S2 * (self._hold_alt - pz) - K_VZ_PER_S * vz
        if mode is Mode.LOITER:
            radius = self.params["NAV_LOITER_RAD"]
            rx, ry = px - self._loiter_centre[0], py - self._loiter_centre[1]
            dist = math.hypot(rx, ry) or 1e-6
            ex, ey = rx / dist, ry / dist
            speed = self._hold_speed
            radial = max(-0.5 * speed, min(0.5 * speed, -K_RADIAL_PER_S * (dist - radius)))
            vdx, vdy = -ey * speed + radial * ex, ex * speed + radial * ey
            centripetal = speed * speed / max(dist, radius)
            ux = -centripetal * ex + K_VEL_PER_S * (vdx - vx)
            uy = -centripetal * ey + K_VEL_PER_S * (vdy - vy)
        else:   # POSCTL, and OFFBOARD's fallback before any setpoint
            ux = K_VEL_PER_S * (self._hold_velocity[0] - vx)
            uy = K_VEL_PER_S * (self._hold_velocity[1] - vy)
        return np.array([ux, uy, uz])

    # -- telemetry ---------------------------------------------------------------------------------------
    def _build_messages(self) -> None:
        """The streamed messages' field values (wire order) and their packers; the values are updated in place
        of message objects at every sample (a sample packs bytes directly, :class:`PacketTemplate`)."""
        m = mavlink
        initial = {
            MSG.MAVLINK_MSG_ID_HEARTBEAT: m.MAVLink_heartbeat_message(
                m.MAV_TYPE_FIXED_WING, m.MAV_AUTOPILOT_GENERIC, 0, 0, 0, 3),
            MSG.MAVLINK_MSG_ID_LOCAL_POSITION_NED: m.MAVLink_local_position_ned_message(0, 0.0, 0.0, 0.0, 0.0, 0.0,
                                                                                        0.0),
            MSG.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: m.MAVLink_position_target_local_ned_message(
                0, FRAME_LOCAL_NED, ACCEL_ONLY_TYPE_MASK, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
            MSG.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: m.MAVLink_global_position_int_message(0, 0, 0, 0, 0, 0, 0, 0, 0),
            MSG.MAVLINK_MSG_ID_ATTITUDE: m.MAVLink_attitude_message(0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
            MSG.MAVLINK_MSG_ID_SYS_STATUS: m.MAVLink_sys_status_message(SENSORS, SENSORS, SENSORS, 100, 12600, 500,
                                                                        100, 0, 0, 0, 0, 0, 0),
            MSG.MAVLINK_MSG_ID_GPS_RAW_INT: m.MAVLink_gps_raw_int_message(0, m.GPS_FIX_TYPE_3D_FIX, 0, 0, 0, 80, 120,
                                                                          0, 0, 14),
            MSG.MAVLINK_MSG_ID_VFR_HUD: m.MAVLink_vfr_hud_message(0.0, 0.0, 0, 50, 0.0, 0.0),
        }
        #: mid -> field values in wire order (the latest sample's; answered by MAV_CMD_REQUEST_MESSAGE too)
        self.stream_values = {mid: _TEMPLATES[mid].values_of(msg) for mid, msg in initial.items()}
        self._link_next = {link: 0.0 for link in Link}
        self._stream_items = tuple((link, tuple(self.streams[link].items())) for link in Link)

    def stream_message(self, mid: int):
        """The streamed message ``mid`` with the latest sample's values (a new pymavlink message object)."""
        if mid == MSG.MAVLINK_MSG_ID_HEARTBEAT:
            self._fill_heartbeat()
        return _TEMPLATES[mid].message(self.stream_values[mid])

    def _one_off(self, mid: int, now: float):
        """The message sent once for MAV_CMD_REQUEST_MESSAGE (None: not available)."""
        m = mavlink
        lat, lon, alt = int(ORIGIN_LAT_DEG * 1e7), int(ORIGIN_LON_DEG * 1e7), int(ORIGIN_ALT_M * 1000)
        if mid == MSG.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return m.MAVLink_autopilot_version_message(CAPABILITIES, FLIGHT_SW_VERSION, 0, 0, 1, [0] * 8, [0] * 8,
                                                       [0] * 8, 0, 0, self.sysid)
        if mid == MSG.MAVLINK_MSG_ID_HOME_POSITION:
            return m.MAVLink_home_position_message(lat, lon, alt, 0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0,
                                                   int(now * 1e6))
        if mid == MSG.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN:
            return m.MAVLink_gps_global_origin_message(lat, lon, alt, int(now * 1e6))
        if mid in self.stream_values and mid != MSG.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED:
            return self.stream_message(mid)    # the latest sample's values
        return None

    def _fill_heartbeat(self) -> None:
        ap = self.autopilot
        self.stream_values[MSG.MAVLINK_MSG_ID_HEARTBEAT] = (
            ap.custom_mode, mavlink.MAV_TYPE_FIXED_WING, mavlink.MAV_AUTOPILOT_GENERIC, ap.base_mode,
            ap.system_status, 3)

    def _update_link_next(self, link) -> None:
        self._link_next[link] = min((st.next_ms for st in self.streams[link].values()
                                     if st.interval_ms is not None), default=math.inf)

    def telemetry(self, t_ms: int, row, accel_ned) -> list[Outgoing]:
        """The telemetry due at sample ``t_ms``: one datagram per link with every message due (bundled).

        ``row`` is this vehicle's sample: a callable returning the row of :meth:`FleetModel._telemetry_rows`
        (evaluated only when a message needs it), ``accel_ned`` the command in force over the step that starts at
        this sample (echoed in POSITION_TARGET_LOCAL_NED).
        """
        hb_now = self._heartbeat_now
        self._heartbeat_now = False
        dues = []
        needs_row = False
        link_next = self._link_next
        for link, items in self._stream_items:
            due = []
            if t_ms >= link_next[link] - 1e-6:      # else no stream of this link is due (the earliest is later)
                nxt = math.inf
                for mid, stream in items:
                    if stream.interval_ms is None:
                        continue
                    if t_ms >= stream.next_ms - 1e-6:
                        due.append(mid)
                        if mid not in _CHEAP:
                            needs_row = True
                        stream.next_ms += stream.interval_ms
                        if stream.next_ms <= t_ms:
                            stream.next_ms = t_ms + stream.interval_ms
                    if stream.next_ms < nxt:
                        nxt = stream.next_ms
                link_next[link] = nxt
            if hb_now and MSG.MAVLINK_MSG_ID_HEARTBEAT not in due:
                due.insert(0, MSG.MAVLINK_MSG_ID_HEARTBEAT)
            if due:
                dues.append((link, due))
        if not dues:
            return []
        self._fill(t_ms, row() if needs_row else row.basic, accel_ned, needs_row)
        if hb_now or any(MSG.MAVLINK_MSG_ID_HEARTBEAT in due for _, due in dues):
            self._fill_heartbeat()
        values = self.stream_values
        out = []
        for link, due in dues:
            enc = self._enc[link]
            if len(due) == 1:
                mid = due[0]
                out.append(Outgoing(link, enc.encode_values(_TEMPLATES[mid], values[mid])))
            else:
                out.append(Outgoing(link, b"".join([enc.encode_values(_TEMPLATES[mid], values[mid])
                                                    for mid in due])))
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
        lat, lon, alt_mm, rel_mm, hdg_cdeg, roll, pitch, yaw, yawspeed, speed = row[6:]
        values[_GPI] = (t_ms, lat, lon, alt_mm, rel_mm, int(vn * 100), int(ve * 100), int(vd * 100), hdg_cdeg)
        values[_ATT] = (t_ms, roll, pitch, yaw, 0.0, 0.0, yawspeed)
        values[_GPS] = (t_ms * 1000, lat, lon, alt_mm, 80, 120, int(speed * 100), hdg_cdeg,
                        mavlink.GPS_FIX_TYPE_3D_FIX, 14, 0, 0, 0, 0, 0, 0)
        values[_VFR] = (speed, speed, alt_mm / 1000.0, -vd, hdg_cdeg // 100, 50)


_TEMPLATES = {mid: PacketTemplate(mavlink.mavlink_map[mid]) for mid in DEFAULT_RATES_HZ}
_LPN, _PT = MSG.MAVLINK_MSG_ID_LOCAL_POSITION_NED, MSG.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED
_GPI, _ATT = MSG.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, MSG.MAVLINK_MSG_ID_ATTITUDE
_GPS, _VFR = MSG.MAVLINK_MSG_ID_GPS_RAW_INT, MSG.MAVLINK_MSG_ID_VFR_HUD
_CHEAP = {MSG.MAVLINK_MSG_ID_HEARTBEAT, MSG.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
          MSG.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED, MSG.MAVLINK_MSG_ID_SYS_STATUS}


# ----------------------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class FleetConfig:
    """What the fleet model needs beyond the scenario."""

    followers: int | None = None               # None: the scenario's N
    position_rate_supervisor_hz: float = 50.0
    position_rate_gcs_hz: float = 10.0


class FleetModel:
    """The fleet's vehicles, their vectorised physics and the simulation clock (pure).

    Attributes: ``vehicles`` (leader first), ``state`` (:class:`mavform.plant.physics.State` of every vehicle),
    ``faults``, ``wind``, ``step_index`` k, ``t_s`` = k·dt, ``time_boot_ms`` = round(k·dt·1000).
    """

    def __init__(self, scn, config: FleetConfig = FleetConfig()):
        if config.followers is not None:
            scn = scn.with_followers(int(config.followers))
        self.scenario = scn
        self.config = config
        self.dt = float(scn.dt_s)
        self.state = fleet_state(scn)
        self.faults = fleet_faults(scn)
        self.wind = fleet_wind(scn)
        n = len(self.state)
        vcfg = VehicleConfig(self.dt, config.position_rate_supervisor_hz, config.position_rate_gcs_hz)
        self.vehicles = [Vehicle(k, scn, self.faults, self.wind, vcfg) for k in range(n)]
        self.step_index = 0
        self.released_steps = np.zeros(n, dtype=np.int64)
        self.u = np.zeros((n, 3))                 # command in force for the step that starts at this sample
        self.saturated_steps = np.zeros(n, dtype=np.int64)
        self._sampled = False

    def __len__(self) -> int:
        return len(self.vehicles)

    @property
    def t_s(self) -> float:
        return self.step_index * self.dt

    @property
    def time_boot_ms(self) -> int:
        return round(self.step_index * self.dt * 1000)

    def flight_times(self) -> np.ndarray:
        """τ of every vehicle, s: released steps · dt."""
        return self.released_steps * self.dt

    # -- the loop ----------------------------------------------------------------------------------------
    def receive(self, index: int, link: Link, data: bytes, addr=None) -> list[tuple[int, Outgoing]]:
        """A datagram for vehicle ``index`` on ``link``; returns (index, :class:`Outgoing`) pairs."""
        return [(index, o) for o in self.vehicles[index].receive(data, link, addr, self.t_s)]

    def _commands(self, only_dirty: bool) -> None:
        pos, vel = self.state.position, self.state.velocity
        for i, v in enumerate(self.vehicles):
            if v.autopilot.mode is Mode.OFFBOARD and v.setpoint_time_boot_ms >= 0:
                self.u[i] = v.setpoint_enu
            elif not only_dirty or v.command_dirty:
                self.u[i] = v.own_command(pos[i], vel[i])

    def begin_sample(self) -> list[tuple[int, Outgoing]]:
        """Timers, commands and the telemetry of the current sample k (call once per sample)."""
        now = self.t_s
        t_ms = self.time_boot_ms
        out: list[tuple[int, Outgoing]] = []
        tau = self.flight_times()
        for i, v in enumerate(self.vehicles):
            v.flight_time_s = float(tau[i])
            for o in v.check_timers(now):
                out.append((i, o))
        self._commands(only_dirty=False)
        basic, accel_ned = self._basic_rows()
        cache = {}

        def row_of(i):
            def row():
                if "full" not in cache:
                    cache["full"] = self._telemetry_rows()
                return cache["full"][i]
            return row
        for i, v in enumerate(self.vehicles):
            for o in v.telemetry(t_ms, _Row(basic[i], row_of(i)), accel_ned[i]):
                out.append((i, o))
        self._sampled = True
        return out

    def _basic_rows(self):
        """NED position and velocity of every vehicle (lists), and the commands in force in NED."""
        pos, vel = self.state.position, self.state.velocity
        basic = np.column_stack([pos[:, 1], pos[:, 0], -pos[:, 2], vel[:, 1], vel[:, 0], -vel[:, 2]]).tolist()
        return basic, enu_to_ned(self.u).tolist()

    def _telemetry_rows(self):
        """Full telemetry rows: NED pos/vel, lat, lon, alt_mm, rel_mm, hdg_cdeg, roll, pitch, yaw, yawspeed, speed."""
        s = self.state
        pos, vel = s.position, s.velocity
        north, east, up = pos[:, 1], pos[:, 0], pos[:, 2]
        lat = np.round((ORIGIN_LAT_DEG + np.degrees(north / EARTH_RADIUS_M)) * 1e7).astype(np.int64)
        lon = np.round((ORIGIN_LON_DEG + np.degrees(east / (EARTH_RADIUS_M * math.cos(math.radians(
            ORIGIN_LAT_DEG))))) * 1e7).astype(np.int64)
        alt_mm = np.round((ORIGIN_ALT_M + up) * 1000).astype(np.int64)
        rel_mm = np.round(up * 1000).astype(np.int64)
        yaw = np.mod(np.pi / 2 - s.phi + np.pi, 2 * np.pi) - np.pi          # NED yaw from the ENU azimuth
        hdg_cdeg = np.round(np.mod(np.degrees(yaw), 360.0) * 100).astype(np.int64) % 36000
        varsigma = np.einsum("nji,nj->ni", rotation_D(s.phi, s.mu), self.u + np.array([0.0, 0.0, G_MPS2]))
        roll = np.arctan2(-varsigma[:, 1], varsigma[:, 2])
        yawspeed = -varsigma[:, 1] / (s.speed * np.cos(s.mu))
        cols = [north, east, -up, vel[:, 1], vel[:, 0], -vel[:, 2]]
        table = np.column_stack(cols + [roll, s.mu, yaw, yawspeed, s.speed]).tolist()
        ints = np.column_stack([lat, lon, alt_mm, rel_mm, hdg_cdeg]).tolist()
        return [t[:6] + g + t[6:] for t, g in zip(table, ints)]

    def lockstep_waiting(self, wait_all: bool = False) -> list[int]:
        """Followers that must answer the current sample in lockstep (OFFBOARD or streaming; all if asked)."""
        now = self.t_s
        return [i for i, v in enumerate(self.vehicles[1:], start=1)
                if wait_all or v.autopilot.mode is Mode.OFFBOARD or v.streaming(now)]

    def advance(self) -> None:
        """One physics step k -> k+1 for the whole fleet, with the commands in force (one vectorised call)."""
        if not self._sampled:
            self.begin_sample_silent()
        self._commands(only_dirty=True)
        released = np.fromiter((v.autopilot.armed for v in self.vehicles), bool, len(self.vehicles))
        if released.any():
            tau = self.flight_times()
            u = self.u
            accel = u + self.faults.total(u, tau) + self.wind.value(tau)
            old = self.state
            new, saturated = physics.step(old, accel, self.dt)
            if not released.all():
                frozen = ~released
                new.position[frozen] = old.position[frozen]
                new.speed[frozen] = old.speed[frozen]
                new.phi[frozen] = old.phi[frozen]
                new.mu[frozen] = old.mu[frozen]
            self.state = new
            self.saturated_steps += saturated & released
            self.wind.advance(self.dt, mask=released)
            self.released_steps += released
            tau = self.flight_times()
            for i, v in enumerate(self.vehicles):
                v.flight_time_s = float(tau[i])
        self.step_index += 1
        self._sampled = False

    def begin_sample_silent(self) -> None:
        """Run a sample's timers and commands without telemetry (a model stepped without the edge)."""
        self.begin_sample()
