"""One SITL vehicle as a MAVLink endpoint and autopilot; pure (no sockets, no clock).

:class:`Vehicle` — ``receive(data, link, addr, now)`` takes a datagram and returns the datagrams to send
(:class:`~sitl.telemetry.Outgoing`). It serves the commands (arm, modes, message requests and intervals), the
parameter protocol (:mod:`sitl.params`: ``SIM_*`` faults and wind, ``COM_OF_LOSS_T`` ...) and the mission
protocol (no mission); it applies its autopilot profile's rules (:mod:`sitl.profiles`: PX4's offboard stream and
loss failsafe, or ArduPlane's GUIDED) to the setpoint stream and runs the mode machine (:mod:`sitl.autopilot`).
It says what it wants to fly, ``own_command`` (its guidance, :mod:`sitl.guidance`) or
the offboard setpoint, and what it sends at a sample (:mod:`sitl.telemetry`). It does **not** integrate its
physics: the fleet model (:mod:`sitl.fleet_model`) does that for every vehicle at once.

Time: every method takes ``now`` (simulation seconds of the current sample); ``flight_time_s`` is supplied by the
fleet model (released steps · dt).
"""

from __future__ import annotations

import collections
import math

import numpy as np

from mavform.frames import enu_to_ned, ned_to_enu
from mavform.link import wire
from mavform.link.codec import AccelSetpoint, MavCodec, RefusalReason, mavlink, parse_accel_setpoint
from mavform.link.signing import Reason, SigningState, Verifier, exempt_msgids
from mavform.plant import physics
from mavform.plant.trajectory import Reference
from sitl.autopilot import SET_EVENT, Autopilot, Event, Guards, Mode, Result
from sitl.guidance import Guidance
from sitl.params import FAULT_PARAM_NAMES, Parameters, fault_of_params, param_specs, params_of_fault
from sitl.profiles import profile as profile_named
from sitl.statustext import ChunkIds, statustext_chunks
from sitl.telemetry import MSG, Link, Outgoing, Telemetry
from sitl.vehicle_attitude import AttitudeEndpoint
from sitl.vehicle_ground import MISSION_HANDLERS, GroundEndpoint
from sitl.vehicle_data import (  # noqa: F401  (re-exported: the vehicle's data types)
    Counters, FaultActivated, ModeChanged, ParamChanged, SetpointRejected, VehicleConfig, _bad_command_param,
)

_CLAMP_MARGIN = 1.0 - 1e-9         # below this fraction of SIM_ACC_MAX² a setpoint is surely not clamped

STREAM_MAX_GAP_S = 0.5          # >= 2 Hz: a gap longer than this restarts the stream
#: what a vehicle with attitude loops (not the ideal point mass) says when an acceleration-setpoint stream starts:
#: it flies them through those loops, lagged (mavform.supervisor.receive.ACCEL_LAGGED matches it)
ACCEL_LAGGED_TEXT = "accel setpoints flown through the attitude loops"
OFFBOARD_STREAM_MIN_S = 1.0     # the stream must have lasted this long before OFFBOARD is accepted
REFUSAL_TEXT_INTERVAL_S = 1.0   # STATUSTEXT about refused setpoints at most once per second per reason
SIGNING_TEXT_INTERVAL_S = 1.0   # STATUSTEXT about refused (unsigned, badly signed ...) packets at most this often


class Vehicle(AttitudeEndpoint, GroundEndpoint):
    """One vehicle's MAVLink endpoint and autopilot (pure).

    Parameters
    ----------
    index:
        k = 0 (leader) .. N; sysid = k + 1, compid = 1.
    scn:
        The :class:`~mavform.scenario.Scenario` (reference, parameter defaults).
    faults, wind:
        The fleet's :class:`~mavform.plant.physics.Faults` and :class:`~mavform.plant.physics.Wind`; the vehicle
        owns row ``index`` of both (its ``SIM_`` parameters write there).
    config:
        :class:`VehicleConfig`.
    """

    def __init__(self, index: int, scn, faults: physics.Faults, wind: physics.Wind,
                 config: VehicleConfig = VehicleConfig()):
        self.index = int(index)
        self.sysid = self.index + 1
        self.is_leader = self.index == 0
        self.config = config
        self.profile = prof = profile_named(config.autopilot)
        self.autopilot = Autopilot(has_mission=self.is_leader, offboard_needs_stream=prof.offboard_needs_stream)
        self.guidance = Guidance(Reference.from_leader(scn.leader))
        self.faults = faults
        self.wind = wind
        self.counters = Counters()
        self.events: collections.deque = collections.deque(maxlen=1000)
        self.parameters = Parameters(param_specs(self.index, scn, prof), prof.param_encoding)
        self.params = self.parameters.values            # name -> value in force
        #: one signer for both links (one timestamp sequence: a packet of one link replayed on the other is a
        #: replay), one table of the streams seen for both links (a command replayed on the other link too)
        self.signer = self.verifier = None
        self._exempt = {}
        if config.signing_key is not None:
            self.signer = SigningState(config.signing_key, 0, config.signing_timestamp)
            self.verifier = Verifier(self.signer, refused=self.counters.signing_refused)
            self._exempt = {Link.GCS: exempt_msgids(config.gcs_policy, True),
                            Link.SUPERVISOR: exempt_msgids(config.gcs_policy, False)}
        self._sig_text_at = -math.inf
        self._sig_reported = 0
        self._enc = {link: MavCodec(self.sysid, 1, self.signer) for link in Link}
        self._dec = {link: MavCodec(self.sysid, 1) for link in Link}
        self.tele = Telemetry(self.sysid, self.autopilot, self._enc, config.position_rate_supervisor_hz,
                              config.position_rate_gcs_hz, prof)
        self._text_ids = ChunkIds()
        self._guided_fresh = False        # ArduPlane GUIDED: flying a fresh setpoint (else its own loiter)
        self.flight_time_s = 0.0
        # offboard setpoint stream
        self.setpoint_enu = np.zeros(3)
        self.setpoint_ned = (0.0, 0.0, 0.0)
        self.setpoint_time_boot_ms = -1
        self._sp_last = None
        self._sp_stream_start = None
        self._refusal_text_at = {r: -math.inf for r in RefusalReason}
        self._text_at: dict = {}          # refusal kind -> simulation time of its last STATUSTEXT
        self._armed_at_flight_s = 0.0     # flight time τ at the last arm (τ beyond it: off the rail, in flight)
        self.command_dirty = True         # mode changed: the fleet must recompute the own command
        # the scenario's fault schedule for this vehicle (already in the Faults row; reflected in params)
        onset = float(faults.onset[self.index])
        self._schedule_onset = onset if math.isfinite(onset) and self._row_has_fault() else None
        self._init_attitude(config.airframe)      # the attitude-level messages (sitl/vehicle_attitude.py)
        self._init_ground()                       # parameters, missions, protocol version (sitl/vehicle_ground.py)

    # -- identity / state --------------------------------------------------------------------------------
    @property
    def released(self) -> bool:
        """True when the physics runs (armed)."""
        return self.autopilot.armed

    @property
    def mode(self) -> Mode:
        return self.autopilot.mode

    @property
    def specs(self):
        """The parameter table (PARAM_VALUE order)."""
        return self.parameters.specs

    def param_count(self) -> int:
        return len(self.parameters)

    @property
    def answer_marks(self) -> tuple:
        """When the latest setpoint (or attitude target) and SYSTEM_TIME arrived: moves whenever one does."""
        return self._sp_last, self._tick_last

    def streaming(self, now: float) -> bool:
        """Valid setpoints arrive at >= 2 Hz (the last one is at most 0.5 s old)."""
        return self._sp_last is not None and now - self._sp_last <= STREAM_MAX_GAP_S + 1e-9

    def offboard_ready(self, now: float) -> bool:
        """PX4's OFFBOARD entry rule: valid setpoints at >= 2 Hz for >= 1 s."""
        return self.streaming(now) and now - self._sp_stream_start >= OFFBOARD_STREAM_MIN_S - 1e-9

    def answered(self, sample_ms: int) -> bool:
        """Lockstep: the latest valid setpoint, attitude target or SYSTEM_TIME answer has this time_boot_ms."""
        return sample_ms in (self.setpoint_time_boot_ms, self.attitude_time_boot_ms, self.tick_time_boot_ms)

    # -- receive -----------------------------------------------------------------------------------------
    def receive(self, data: bytes, link: Link, addr, now: float, now_ts: int | None = None) -> list[Outgoing]:
        """Process one datagram received on ``link`` from ``addr`` at sample time ``now``; the datagrams to send.

        With signing, ``now_ts`` is the edge's wall clock in signing units (:mod:`mavform.link.signing`): every
        packet is checked before it is handled, and a refused one is counted
        (:attr:`Counters.signing_refused`), never answered."""
        out: list[Outgoing] = []
        verifier = self.verifier
        if verifier is None:
            if self._fast_setpoints and len(data) == wire.SETPOINT_PACKET_LEN:  # the hot path: one setpoint
                fields = self._dec[link].decode_setpoint(data)
                if fields is not None:
                    self._on_setpoint(fields, link, addr, now, out)
                    return out
            for msg in self._dec[link].decode(data):
                handler = self._HANDLERS.get(msg.get_type())
                if handler is not None:
                    handler(self, msg, link, addr, now, out)
            return out
        if now_ts is not None:
            self.signer.advance(now_ts)
        exempt = self._exempt[link]
        if self._fast_setpoints and len(data) == wire.SIGNED_SETPOINT_PACKET_LEN:   # the hot path, signed
            fields = self._dec[link].decode_setpoint(data, signed=True)
            if fields is not None:
                if verifier.check(data, wire.ID_SET_POSITION_TARGET_LOCAL_NED, exempt) is None:
                    self._on_setpoint(fields, link, addr, now, out)
                return out
        for msg in self._dec[link].decode(data):
            if verifier.check(msg.get_msgbuf(), msg.get_msgId(), exempt) is not None:
                continue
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
        """STATUSTEXT to one requester, or (link None) on both links' targets; longer than 50 characters in
        MAVLink 2 chunks (:func:`sitl.statustext.statustext_chunks`)."""
        for msg in statustext_chunks(severity, text, self._text_ids):
            for lk in (Link if link is None else (link,)):
                self._send(out, lk, msg, addr if link is not None else None)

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
            if self.airframe_kind != "ideal":        # said at each stream's start (a supervisor restarted hears it)
                self._text(out, mavlink.MAV_SEVERITY_WARNING, f"{ACCEL_LAGGED_TEXT} ({self.airframe_kind} "
                           f"airframe; an attitude output flies it as designed)", link, addr)
        self._sp_last = now

    def _ack(self, out, link, addr, msg, command, result):
        self._send(out, link, mavlink.MAVLink_command_ack_message(
            command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()), addr)

    def _on_command(self, msg, link, addr, now, out):
        """COMMAND_LONG and COMMAND_INT (the same handler: only param1..3 are read). A parameter the command uses
        that is NaN, infinite or out of its range (:data:`COMMAND_PARAMS`) is DENIED before anything runs."""
        if not self._for_me(msg):
            return
        cmd = msg.command
        bad = _bad_command_param(cmd, msg)
        if bad is not None:
            self.counters.commands_bad_params += 1
            self._refusal(out, now, ("command params", cmd), f"cmd {cmd} refused: {bad}", link, addr)
            self._ack(out, link, addr, msg, cmd, mavlink.MAV_RESULT_DENIED)
            return
        who = (msg.get_srcSystem(), msg.get_srcComponent())
        if cmd == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            event = Event.ARM if msg.param1 == 1.0 else Event.DISARM
            codes = self.profile.force_arm_codes if event is Event.ARM else self.profile.force_disarm_codes
            result = self._apply(event, now, out, link, addr, who, forced=msg.param2 in codes)
        elif cmd == mavlink.MAV_CMD_DO_SET_MODE:
            if not int(msg.param1) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                result = mavlink.MAV_RESULT_DENIED
                self._refusal(out, now, "mode not custom", "mode: only custom modes", link, addr)
            else:
                result = self._set_mode(self.profile.mode_of_command(msg.param2, msg.param3), now, out, link, addr,
                                        f"{int(msg.param2)}/{int(msg.param3)}", who)
        elif cmd == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:      # MAVSDK's return_to_launch(), QGC's RTL
            result = self._set_mode(Mode.RTL, now, out, link, addr, "RTL", who)
        elif cmd in (mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
                     mavlink.MAV_CMD_GET_HOME_POSITION):
            mid = {mavlink.MAV_CMD_REQUEST_MESSAGE: None,
                   mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: MSG.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                   mavlink.MAV_CMD_GET_HOME_POSITION: MSG.MAVLINK_MSG_ID_HOME_POSITION}[cmd]
            mid = int(msg.param1) if mid is None else mid
            if mid == wire.ID_PROTOCOL_VERSION:
                self._ack(out, link, addr, msg, cmd, self._protocol_version(out, link, addr))
                return
            reply = self.tele.one_off(mid, now)
            self._ack(out, link, addr, msg, cmd,
                      mavlink.MAV_RESULT_ACCEPTED if reply is not None else mavlink.MAV_RESULT_DENIED)
            if reply is not None:
                self._send(out, link, reply, addr)
            return
        elif cmd == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            result = self.tele.set_interval(link, int(msg.param1), msg.param2, now)
        elif cmd == mavlink.MAV_CMD_REQUEST_PROTOCOL_VERSION:
            self._ack(out, link, addr, msg, cmd, mavlink.MAV_RESULT_ACCEPTED)   # the ACK first, as PX4
            self._protocol_version(out, link, addr)
            return
        elif cmd == mavlink.MAV_CMD_GET_MESSAGE_INTERVAL:
            self._ack(out, link, addr, msg, cmd, mavlink.MAV_RESULT_ACCEPTED)
            self._message_interval(int(msg.param1), out, link, addr)
            return
        else:
            self.counters.commands_unsupported += 1
            result = mavlink.MAV_RESULT_UNSUPPORTED
        self._ack(out, link, addr, msg, cmd, result)

    def _on_set_mode(self, msg, link, addr, now, out):
        if msg.target_system != self.sysid:
            return
        if not msg.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            result = mavlink.MAV_RESULT_DENIED
            self._refusal(out, now, "mode not custom", "mode: only custom modes", link, addr)
        else:
            result = self._set_mode(self.profile.mode_of_custom(msg.custom_mode), now, out, link, addr,
                                    f"{self.profile.describe(msg.custom_mode)}",
                                    (msg.get_srcSystem(), msg.get_srcComponent()))
        # SET_MODE has no reply of its own; acknowledged as DO_SET_MODE (as ArduPilot does)
        self._ack(out, link, addr, msg, mavlink.MAV_CMD_DO_SET_MODE, result)

    _RESULT = {Result.ACCEPTED: mavlink.MAV_RESULT_ACCEPTED, Result.DENIED: mavlink.MAV_RESULT_DENIED,
               Result.TEMPORARILY_REJECTED: mavlink.MAV_RESULT_TEMPORARILY_REJECTED,
               Result.IGNORED: mavlink.MAV_RESULT_ACCEPTED}

    def _set_mode(self, mode, now, out, link, addr, what, who) -> int:
        if mode is None:
            self._refusal(out, now, "mode unsupported", f"mode {what}: not supported", link, addr)
            return mavlink.MAV_RESULT_DENIED
        return self._apply(SET_EVENT[mode], now, out, link, addr, who)

    @property
    def in_flight(self) -> bool:
        """Armed and released from the launch rail (at least one physics step flown since the last arm)."""
        return self.autopilot.armed and self.flight_time_s > self._armed_at_flight_s

    def _apply(self, event: Event, now: float, out, link=None, addr=None, who=None, *, forced=False) -> int:
        """Run an event through the mode machine; a STATUSTEXT on refusal (to the requester, at most one per
        :data:`REFUSAL_TEXT_INTERVAL_S` per kind) and on every change (on both links: who changed it — the
        requester's sysid/compid — and the simulation time); the MAV_RESULT."""
        ap = self.autopilot
        mode_before, armed_before = ap.mode, ap.armed
        outcome = ap.handle(event, Guards(offboard_ready=self.offboard_ready(now), in_flight=self.in_flight,
                                          forced=forced))
        if outcome.result in (Result.DENIED, Result.TEMPORARILY_REJECTED):
            self._refusal(out, now, ("event", event), f"{event.value} refused: {outcome.reason}", link, addr)
        elif outcome.changed:
            if ap.mode is not mode_before or event is Event.ARM:
                self.guidance.relatch()
            if ap.mode is not mode_before:
                self._entered_mode()
            if ap.mode is Mode.MISSION and mode_before is not Mode.MISSION and self.flight_time_s > 0.0:
                self.guidance.resume_mission()          # back on the mission from where it is (sitl/guidance.py)
            if ap.armed and not armed_before:
                self._armed_at_flight_s = self.flight_time_s
            self.command_dirty = True
            self.tele.heartbeat_now = True
            self.events.append(ModeChanged(now, ap.armed, ap.mode, ap.failsafe, who))
            if event is Event.SETPOINT_LOSS:
                self._text(out, mavlink.MAV_SEVERITY_CRITICAL, "offboard setpoints lost: failsafe LOITER")
            else:
                state = "ARMED" if ap.armed else ("DISARMED (forced)" if forced else "DISARMED")
                by = f" by {who[0]}/{who[1]}" if who is not None else ""
                self._text(out, mavlink.MAV_SEVERITY_NOTICE if forced else mavlink.MAV_SEVERITY_INFO,
                           f"{state} {self.profile.mode_text(ap.mode)}{by} at {now:.2f} s")
        return self._RESULT[outcome.result]

    def _refusal(self, out, now, kind, text, link, addr) -> None:
        """A refusal's STATUSTEXT to the requester, at most one per :data:`REFUSAL_TEXT_INTERVAL_S` of simulation
        time per ``kind`` (a flood of bad requests is answered by its ACKs, not by a flood of texts)."""
        if now - self._text_at.get(kind, -math.inf) >= REFUSAL_TEXT_INTERVAL_S - 1e-9:
            self._text_at[kind] = now
            self._text(out, mavlink.MAV_SEVERITY_WARNING, text, link, addr)

    # -- parameters (the ground-station handlers: sitl/vehicle_ground.py) ---------------------------------
    def set_param(self, name: str, value: float, now: float) -> bool:
        """Set a parameter (takes effect at once); False (and nothing changed) if the value is refused."""
        if not self.parameters.accept(name, value):
            self.counters.params_refused += 1
            return False
        self.events.append(ParamChanged(now, name, value))
        i = self.index
        if name in FAULT_PARAM_NAMES:
            self.faults.set(i, **fault_of_params(self.params, self.flight_time_s))
            self._schedule_onset = None     # a fault set by parameter replaces the scheduled one
        elif name == "SIM_DIST_MAX":
            self.wind.d_bar[i] = value
        elif name == "SIM_DIST_SEED":
            self.wind.reseed(i, int(value))
        elif name == self.profile.loiter_radius_param and self.mode in (Mode.LOITER, Mode.RTL):
            self.guidance.relatch()
            self.command_dirty = True
        return True

    def _row_has_fault(self) -> bool:
        i = self.index
        return bool(np.any(self.faults.amplitude[i] != 0) or self.faults.delta[i] != 0)

    _HANDLERS = {
        "SET_POSITION_TARGET_LOCAL_NED": AttitudeEndpoint._on_position_target,
        "SET_ATTITUDE_TARGET": AttitudeEndpoint._on_attitude_target,
        "COMMAND_LONG": _on_command,
        "COMMAND_INT": AttitudeEndpoint._on_command_int,
        "SET_MODE": _on_set_mode,
        "PARAM_REQUEST_LIST": GroundEndpoint._on_param_list,
        "PARAM_REQUEST_READ": GroundEndpoint._on_param_read,
        "PARAM_SET": GroundEndpoint._on_param_set,
        **MISSION_HANDLERS,
        "SYSTEM_TIME": AttitudeEndpoint._on_system_time,
    }

    # -- timers (called by the fleet model at every sample) ----------------------------------------------
    def check_timers(self, now: float) -> list[Outgoing]:
        """Setpoint-loss failsafe and scheduled fault activation at sample time ``now``."""
        out: list[Outgoing] = []
        ap = self.autopilot
        if ap.armed and ap.mode is Mode.OFFBOARD and self.profile.setpoint_loss_failsafe:
            if self._sp_last is None or now - self._sp_last > self.params[self.profile.loss_timeout_param] + 1e-9:
                self._apply(Event.SETPOINT_LOSS, now, out)
        if self._schedule_onset is not None and ap.armed and self.flight_time_s >= self._schedule_onset:
            self._schedule_onset = None
            self.params.update(params_of_fault(self.faults, self.index))   # mirrored where expressible
            self.events.append(FaultActivated(now, self.flight_time_s))
            self._text(out, mavlink.MAV_SEVERITY_NOTICE, f"scheduled fault active at {self.flight_time_s:.2f} s")
        if self.verifier is not None:
            self._report_signing(now, out)
        return out

    def _report_signing(self, now: float, out) -> None:
        """At most one STATUSTEXT per :data:`SIGNING_TEXT_INTERVAL_S` (simulation time), on both links, when
        packets were refused since the last one: the totals per reason."""
        total = self.verifier.refused_total()
        if total == self._sig_reported or now - self._sig_text_at < SIGNING_TEXT_INTERVAL_S - 1e-9:
            return
        self._sig_reported, self._sig_text_at = total, now
        r = self.verifier.refused
        self._text(out, mavlink.MAV_SEVERITY_WARNING,
                   f"unsigned/badsig/replay/stale: {r[Reason.UNSIGNED]}/{r[Reason.BAD_SIGNATURE]}/"
                   f"{r[Reason.REPLAY]}/{r[Reason.STALE]}")

    # -- guidance ----------------------------------------------------------------------------------------
    def flies_setpoint(self, now: float) -> bool:
        """Whether the offboard setpoint (``setpoint_enu``) flies the vehicle at sample ``now``; else
        :meth:`own_command` does. The one place that decides (``FleetModel._commands``): PX4 OFFBOARD flies the
        last setpoint (its loss is a mode change, :meth:`check_timers`); ArduPlane GUIDED flies a setpoint at
        most ``GUIDED_TIMEOUT`` old and loiters about where it is otherwise, staying in GUIDED."""
        if self.autopilot.mode is not Mode.OFFBOARD or self.setpoint_time_boot_ms < 0:
            return False
        if self.profile.setpoint_loss_failsafe:
            return True
        fresh = now - self._sp_last <= self.params[self.profile.loss_timeout_param] + 1e-9
        if fresh != self._guided_fresh:
            self._guided_fresh = fresh
            self.guidance.relatch()           # the loiter starts where the setpoints stopped
        return fresh

    def own_command(self, position: np.ndarray, velocity: np.ndarray) -> np.ndarray:
        """The command u (ENU, m/s²) of the vehicle's own guidance in its mode, from the state of the current
        sample (:meth:`sitl.guidance.Guidance.command`); in OFFBOARD without a setpoint to fly, PX4's fallback
        (straight and level, before the first setpoint) or ArduPlane GUIDED's loiter."""
        self.command_dirty = False
        mode = self.autopilot.mode
        if mode is Mode.OFFBOARD and not self.profile.setpoint_loss_failsafe:
            mode = Mode.LOITER
        return self.guidance.command(mode, self.flight_time_s, position, velocity,
                                     self.params[self.profile.loiter_radius_param], *self.guided_overrides())

    # -- telemetry ---------------------------------------------------------------------------------------
    @property
    def streams(self):
        """link -> message id -> stream (interval, next due time)."""
        return self.tele.streams

    def stream_message(self, mid: int):
        """The streamed message ``mid`` with the latest sample's values (a new pymavlink message object)."""
        return self.tele.stream_message(mid)

    def telemetry(self, t_ms: int, row, accel_ned) -> list[Outgoing]:
        """The telemetry due at sample ``t_ms`` (:meth:`sitl.telemetry.Telemetry.due`)."""
        return self.tele.due(t_ms, row, accel_ned)
