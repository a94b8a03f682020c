"""The formation supervisor: telemetry in, one :class:`~mavform.core.formation.FormationCore` tick per sample set,
acceleration setpoints out, over MAVLink 2 / UDP (DESIGN §1, §4-§5; issue 5).

Theory of operation
-------------------
Samples. Every vehicle's LOCAL_POSITION_NED carries ``time_boot_ms`` = simulation time. The supervisor collects
the *sample set* of one ``time_boot_ms`` T (the leader, every follower not lost, and the leader's
POSITION_TARGET_LOCAL_NED) and ticks as soon as it is complete, or when a sample of a later T arrives, or after
``set_timeout_s`` of wall time (a datagram was lost). A missing sample uses the vehicle's latest one, carried
forward step by step with the acceleration in force (dead reckoning, :meth:`Supervisor._carry`) and is counted;
the core gets ``fresh=False`` for that follower.

Applied-command echo. With every LOCAL_POSITION_NED sample T a vehicle sends a POSITION_TARGET_LOCAL_NED of the
same ``time_boot_ms``: for a follower, the setpoint it actually applied over the step that ended at T. Over a
real-time link a setpoint can miss its step (the vehicle then flew the previous one); the core is told
(``FormationCore.tick(applied=...)``) so that the detector and the observer do not see the difference as a fault.
A follower without an echo at T gets the command the core computed (no correction). In lockstep the echo equals
the command sent, to float32 rounding, and nothing changes. A sample older than or equal to the latest of its vehicle is a
duplicate or out of order: dropped and counted. Time in the core is ``t = (T − T_r)/1000`` where T_r is the
sample the formation started on: telemetry time, never the wall clock, so a run is the same at any speedup.

Phases (a table, STYLE 3)::

    DISCOVER --HEARTBEAT from leader and every follower--> WARMUP
    WARMUP   --setpoints answered for >= warmup_s, then a complete set T_r--> RUN   (arm / OFFBOARD at T_r)
    RUN      --leader silent lost_timeout_s--> HOLD (every follower commanded AUTO.LOITER)
    HOLD     --leader heard again--> WARMUP (take-over: no arming, new formation clock)

Followers, in RUN (a table)::

    ACTIVE --silent lost_timeout_s--> LOST         (set_active, Assumption 1 re-checked, GCS told)
    ACTIVE --unreachable from the leader after a loss--> HELD (commanded AUTO.LOITER)
    LOST / HELD --heard again and reachable--> REWARM (setpoints streamed for warmup_s)
    REWARM --warmup_s of setpoints--> ACTIVE       (readmit, funnel reopened, DO_SET_MODE OFFBOARD)

Wire order within one tick (lockstep relies on it): the leader's commands, then per follower its commands
before its setpoint; every setpoint's ``time_boot_ms`` is T, the sample it answers.

GCS link: HEARTBEAT (MAV_TYPE_ONBOARD_CONTROLLER) at 1 Hz, STATUSTEXT per event, NAMED_VALUE_FLOAT
``err<i>``/``fhat<i>``/``trig<i>`` per follower i at ``gcs_rate_hz``, DEBUG_FLOAT_ARRAY ``mf_state`` every
tick (what the tlog reader rebuilds f̂, residuals and trigger instants from) and NAMED_VALUE_INT ``mf_t0``,
``mf_armed``, ``mf_guard``, ``mf_reinit``.
"""

from __future__ import annotations

import asyncio
import enum
import logging
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mavform.core.formation import FormationCore
from mavform.errors import MavformError
from mavform.frames import enu_to_ned, ned_to_enu
from mavform.link.codec import MavCodec, mavlink, statustext
from mavform.link.modes import Px4AutoSubMode, Px4MainMode, px4_split_custom_mode
from mavform.supervisor import wire
from mavform.supervisor.tlog import (
    CHUNK_FLOATS, FOLLOWERS_PER_CHUNK, STATE_FIELDS, STATE_NAME, TlogWriter, propagate_samples,
)
from mavform.supervisor.transport import Address, DatagramEndpoint, PortPlan, Routes, open_endpoint

#: the supervisor's own MAVLink system id: not QGroundControl's/MAVProxy's 255 nor MAVSDK's ground-station
#: default 245 (MavsdkImpl::DEFAULT_SYSTEM_ID_GCS), so a GCS of any kind can share the network with it
SUPERVISOR_SYSID = 200

log = logging.getLogger(__name__)


class SupervisorError(MavformError, RuntimeError):
    """The supervisor cannot do its job (a vehicle never showed up, a port cannot be bound ...)."""


class Phase(enum.Enum):
    DISCOVER = "discover"
    WARMUP = "warmup"
    RUN = "run"
    HOLD = "hold"


class FState(enum.IntEnum):
    ACTIVE = 0
    LOST = 1
    HELD = 2
    REWARM = 3


MODE_NAMES = {(Px4MainMode.OFFBOARD, 0): "OFFBOARD", (Px4MainMode.AUTO, Px4AutoSubMode.MISSION): "MISSION",
              (Px4MainMode.AUTO, Px4AutoSubMode.LOITER): "LOITER", (Px4MainMode.POSCTL, 0): "POSCTL"}
CMD_RETRIES = 5
CMD_RETRY_AFTER_REFUSAL_MS = 300
CMD_ACK_TIMEOUT_MS = 1000
ECHO_TOLERANCE_MPS2 = 1e-3         # echo vs command computed: beyond float32 rounding, the setpoint was late
#: decoded by pymavlink: HEARTBEAT, COMMAND_ACK, STATUSTEXT, and -1 (not MAVLink 2: MAVLink 1, garbage)
SLOW_MSGIDS = frozenset({-1, mavlink.MAVLINK_MSG_ID_HEARTBEAT, mavlink.MAVLINK_MSG_ID_COMMAND_ACK,
                         mavlink.MAVLINK_MSG_ID_STATUSTEXT})
GCS_DATAGRAM_BYTES = 1400          # per-tick GCS packets are bundled into datagrams of at most this size


@dataclass(frozen=True)
class SupervisorOptions:
    """Network, identity and timing options (the ``mavform supervise`` options)."""

    bind_host: str = "127.0.0.1"
    base_port: int = 14540
    shared_port: bool | None = None            # None: automatic (more than 10 vehicles)
    gcs_addr: Address = ("127.0.0.1", 14550)
    sysid: int = SUPERVISOR_SYSID
    compid: int = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER   # 191
    warmup_s: float = 1.2                       # setpoints streamed before OFFBOARD (PX4 needs >= 1 s)
    lost_timeout_s: float = 1.0                 # telemetry time without a sample -> lost
    set_timeout_s: float = 0.010                # wall time to wait for the rest of a sample set
    discover_timeout_s: float = 15.0            # wall time to wait for every vehicle
    gcs_rate_hz: float = 4.0                    # NAMED_VALUE_FLOAT per follower
    hold_on_exit: bool = True                   # command AUTO.LOITER to the followers when stopped cleanly
    max_catch_up_ticks: int = 50                # whole sample sets missed that are integrated blind

    def check(self) -> None:
        for name in ("warmup_s", "lost_timeout_s", "set_timeout_s", "discover_timeout_s", "gcs_rate_hz"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise SupervisorError(f"{name}: expected a finite number > 0, got {v!r}")
        if not 1 <= self.sysid <= 255:
            raise SupervisorError(f"sysid: expected 1..255, got {self.sysid}")
        if not 0 <= self.base_port <= 65535:
            raise SupervisorError(f"base port: expected 0..65535, got {self.base_port}")


@dataclass
class SupervisorCounters:
    ticks: int = 0
    samples: int = 0
    samples_missing: int = 0          # follower-samples replaced by the latest (fresh=False)
    leader_missing: int = 0
    samples_dropped: int = 0          # duplicates / out of order
    samples_invalid: int = 0          # non-finite position/velocity: refused, treated as missing
    incomplete_sets: int = 0          # ticked on deadline or on a later sample
    dropped_ticks: int = 0            # whole sample sets never seen (integrated blind)
    setpoints_sent: int = 0
    commands_sent: int = 0
    commands_refused: int = 0
    unknown_sysid: int = 0
    errors: int = 0                   # exceptions in the tick (counted, reported, never raised)
    lost_events: int = 0
    back_events: int = 0
    detections: int = 0
    statustexts: int = 0
    bad_packets: int = 0              # CRC errors, unknown messages, garbage (fast path + pymavlink)
    echoes_used: int = 0              # follower-ticks corrected by the applied-command echo
    echoes_missing: int = 0           # active follower-ticks with a fresh sample but no echo (last sent used)
    late_releases: int = 0            # followers whose ARM took effect after the first formation step
    echo_mismatch: int = 0            # echoes that differ from the command computed for that step (it was late)


@dataclass
class FollowerStatus:
    uav: int
    sysid: int
    mode: str
    armed: bool
    state: str
    error_m: float
    fault: str
    trigger_rate: float


@dataclass
class _PendingCommand:
    sysid: int
    command: int
    msg: object
    what: str
    sent_T: int
    attempts: int = 1


def mode_name(custom_mode: int | None) -> str:
    if custom_mode is None:
        return "?"
    main, sub = px4_split_custom_mode(custom_mode)
    return MODE_NAMES.get((main, sub), f"{main}/{sub}")


class Supervisor:
    """The formation supervisor as an ``async with`` object.

    Parameters
    ----------
    scn:
        The :class:`~mavform.scenario.Scenario` the fleet flies (N followers, graph, gains' context).
    gains:
        A :class:`~mavform.core.gains.GainSet`; None: ``mavform.gains_default.default_gains(scn)`` (or the hand
        design if the synthesis is unavailable).
    options:
        :class:`SupervisorOptions`.
    tlog_path:
        Where to write the tlog (None: no log).
    duration_s:
        Formation time after which :meth:`run` returns (None: run until stopped).

    Example::

        async with Supervisor(scn, options=SupervisorOptions(), tlog_path="run.tlog", duration_s=40) as sup:
            await sup.run()
    """

    def __init__(self, scn, gains=None, options: SupervisorOptions = SupervisorOptions(), *,
                 tlog_path=None, duration_s: float | None = None, variant: str = "proposed"):
        options.check()
        self.scn, self.options, self.variant = scn, options, variant
        self.gains = gains if gains is not None else _default_gains(scn)
        self.n = n = scn.n_followers
        self.v = v = n + 1
        self.dt_ms = int(round(scn.dt_s * 1000))
        self.duration_s = duration_s
        self.plan = PortPlan(options.bind_host, options.base_port, v, options.shared_port)
        self.tlog_path = Path(tlog_path) if tlog_path is not None else None
        self.tlog: TlogWriter | None = None
        self.counters = SupervisorCounters()
        self.routes = Routes()
        self.endpoints: list[DatagramEndpoint] = []
        self.gcs: DatagramEndpoint | None = None
        self.events: list[tuple[float, str]] = []       # (t formation s or nan, text)
        # vehicle tables (index k = sysid - 1)
        self.last_tb = np.full(v, -1, dtype=np.int64)
        self.xi_ned = np.zeros((v, 6))                  # latest sample as on the wire (NED), written per datagram
        self.xi_enu = np.zeros((v, 6))                  # the same in ENU, converted once per tick
        self.echo_ned = np.zeros((v, 3))                # latest POSITION_TARGET_LOCAL_NED acceleration (NED)
        self.echo_tb = np.full(v, -1, dtype=np.int64)
        self.accel_enu = np.zeros((v, 3))               # in force: leader's target, followers' last command
        self._dr = np.zeros((v, 6))                     # Ξ used at the last tick (ENU; dead-reckoned if missing)
        self._dr_tb = np.full(v, -1, dtype=np.int64)
        self.hb_seen = np.zeros(v, dtype=bool)
        self.armed = np.zeros(v, dtype=bool)
        self.custom_mode: list[int | None] = [None] * v
        self.fstate = np.full(n, FState.ACTIVE, dtype=np.int64)
        self.rewarm_since = np.zeros(n, dtype=np.int64)
        # formation
        self.phase = Phase.DISCOVER
        self.core: FormationCore | None = None
        self.T_r: int | None = None
        self.takeover = False
        self.armed_by_us = False
        self.formations = 0
        self._warm_start: int | None = None
        self._last_tick_T: int | None = None
        self._done_T = -1
        self._pending_T: int | None = None
        self._timer: asyncio.TimerHandle | None = None
        self._cmds: dict[int, dict[int, _PendingCommand]] = {}     # sysid -> command -> pending
        self._pre_commands: dict[int, list] = {}
        self._u_ned = np.zeros((n, 3))
        self._last_res = None
        self._err = np.zeros(n)
        self._fhat_norm = np.zeros(n)
        self._trig_window = np.zeros(n)
        self._trig_rate = np.zeros(n)
        self._detected_reported = np.zeros(n, dtype=bool)
        self._gcs_every = max(1, int(round(1.0 / (options.gcs_rate_hz * scn.dt_s))))
        self._state_msgs = [mavlink.MAVLink_debug_float_array_message(0, STATE_NAME.encode(), c, [0.0] * 58)
                            for c in range((n + FOLLOWERS_PER_CHUNK - 1) // FOLLOWERS_PER_CHUNK)]
        self.wire = wire.Framer(options.sysid, options.compid)
        self._prev_u: np.ndarray | None = None         # the core's last command (ENU), for rows without an echo
        self._unreleased = np.zeros(n, dtype=bool)       # armed at T_r but not yet seen armed (frozen on the rail)
        # the open sample set: which vehicles it waits for and how many are still missing
        self._need = [False] * (v + 1)                  # index k = vehicle; index v = the leader's target
        self._set_missing = 0
        self._gcs_out: list[bytes] = []
        self._vehicle_out: dict[int, list[bytes]] | None = None
        self._nv_names = [(f"err{i + 1}".encode(), f"fhat{i + 1}".encode(), f"trig{i + 1}".encode())
                          for i in range(n)]
        self._sent_any = False
        self._last_sent_perf = 0.0
        self._hb = mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE, 3)
        self._decoders: dict[int, MavCodec] = {}        # pymavlink, for the packets off the fast path
        self._done: asyncio.Event | None = None
        self._discovered: asyncio.Event | None = None
        self._tg: asyncio.TaskGroup | None = None
        self._tasks: list[asyncio.Task] = []
        self._last_rx_wall = time.monotonic()
        self.latencies_us: list[float] = []           # first datagram of a set -> its last setpoint sent (wall)
        self.processing_us: list[float] = []          # datagram completing a set -> its last setpoint sent
        self._last_rx_perf = 0.0
        self._set_first_rx: float | None = None
        self.record_latency = False
        self.vehicle_latency_us: list[np.ndarray] = []  # per tick, per follower: its sample received -> its setpoint
        self._rx_perf = np.zeros(v)
        self._sent_perf = np.zeros(n)

    # -- lifetime ----------------------------------------------------------------------------------------
    async def __aenter__(self) -> "Supervisor":
        self._done = asyncio.Event()
        self._discovered = asyncio.Event()
        try:
            if self.tlog_path is not None:
                self.tlog = TlogWriter(self.tlog_path)
            for port in self.plan.ports:
                ep = await open_endpoint(f"supervisor:{port}", self.plan.bind_host, port, self._on_datagram)
                self._decoders[id(ep)] = MavCodec(self.options.sysid, self.options.compid)
                self.endpoints.append(ep)
            self.gcs = await open_endpoint("gcs", self.plan.bind_host, 0, self._on_gcs_datagram)
            self._tg = asyncio.TaskGroup()
            await self._tg.__aenter__()
            self._tasks = [self._tg.create_task(self._heartbeat_loop(), name="supervisor-heartbeat"),
                           self._tg.create_task(self._flush_loop(), name="supervisor-flush")]
        except BaseException:
            self._close()
            raise
        return self

    async def __aexit__(self, exc_type, exc, tb):
        try:
            if self.options.hold_on_exit and self.phase is Phase.RUN:
                self._hold_followers("supervisor stopping: followers hold (LOITER)")
            for task in self._tasks:
                task.cancel()
            if self._tg is not None:
                await self._tg.__aexit__(exc_type, exc, tb)
        finally:
            self._close()
        return False

    def _close(self) -> None:
        if self._timer is not None:
            self._timer.cancel()
        for ep in self.endpoints:
            ep.close()
        if self.gcs is not None:
            self.gcs.close()
        if self.tlog is not None:
            self.tlog.close()

    @property
    def ports(self) -> list[int]:
        """The supervisor ports actually bound (useful with base port 0)."""
        return [ep.local_address[1] for ep in self.endpoints]

    @property
    def t_s(self) -> float | None:
        """Formation time of the last tick."""
        if self.T_r is None or self._last_tick_T is None:
            return None
        return (self._last_tick_T - self.T_r) / 1000.0

    async def run(self) -> None:
        """Wait for the vehicles (timeout: a :class:`SupervisorError` naming the missing ones), then fly until
        ``duration_s`` of formation time (or until cancelled)."""
        try:
            async with asyncio.timeout(self.options.discover_timeout_s):
                await self._discovered.wait()
        except TimeoutError:
            raise SupervisorError(self._missing_text()) from None
        await self._done.wait()

    def stop(self) -> None:
        if self._done is not None:
            self._done.set()

    def _missing_text(self) -> str:
        missing = [k for k in range(self.v) if not self.hb_seen[k]]
        names = ", ".join("leader (sysid 1)" if k == 0 else f"UAV {k} (sysid {k + 1})" for k in missing)
        where = ", ".join(f"{self.plan.bind_host}:{p}" for p in self.ports)
        return (f"no HEARTBEAT within {self.options.discover_timeout_s:g} s from: {names} "
                f"(listening on udp {where}; is the fleet running with the same scenario and ports?)")

    # -- periodic tasks ----------------------------------------------------------------------------------
    async def _heartbeat_loop(self) -> None:
        warned = False
        while True:
            self._send_gcs(self._hb)
            if self.phase is Phase.RUN and self.core is not None:
                self._send_counters()
            silent = time.monotonic() - self._last_rx_wall
            if silent > 2.0 and self.phase in (Phase.RUN, Phase.HOLD) and not warned:
                self._event(mavlink.MAV_SEVERITY_CRITICAL, f"no telemetry for {silent:.0f} s (wall)")
                warned = True
            elif silent < 2.0:
                warned = False
            await asyncio.sleep(1.0)

    async def _flush_loop(self) -> None:
        while True:
            await asyncio.sleep(0.25)
            if self.tlog is not None:
                self.tlog.flush()

    # -- sending -----------------------------------------------------------------------------------------
    def _pack(self, msg) -> bytes:
        data = self.wire.pack_msg(msg)
        if self.tlog is not None:
            self.tlog.write(data)
        return data

    def _send_vehicle(self, sysid: int, msg) -> None:
        """Send a (pymavlink) message to a vehicle. While a tick's setpoints are being sent it is queued and goes
        in the same datagram as, and before, that vehicle's setpoint (one ``sendto`` per vehicle)."""
        data = self._pack(msg)
        out = self._vehicle_out
        if out is not None:
            out.setdefault(sysid, []).append(data)
        else:
            self.routes.send(sysid, data)

    def _send_gcs(self, msg) -> None:
        data = self._pack(msg)
        if self.gcs is not None:
            self.gcs.sendto(data, self.options.gcs_addr)

    def _queue_gcs(self, data: bytes) -> None:
        """A per-tick GCS packet (mf_state, NAMED_VALUE_FLOAT): logged now, sent bundled after the setpoints."""
        if self.tlog is not None:
            self.tlog.write(data)
        self._gcs_out.append(data)

    def _flush_gcs(self) -> None:
        out, self._gcs_out = self._gcs_out, []
        if not out or self.gcs is None:
            return
        chunk, size = [], 0
        for data in out:            # several packets per datagram, as PX4 does; below a typical MTU
            if size + len(data) > GCS_DATAGRAM_BYTES and chunk:
                self.gcs.sendto(b"".join(chunk), self.options.gcs_addr)
                chunk, size = [], 0
            chunk.append(data)
            size += len(data)
        self.gcs.sendto(b"".join(chunk), self.options.gcs_addr)

    def _event(self, severity: int, text: str) -> None:
        """An event: STATUSTEXT to the GCS, the log and :attr:`events`."""
        self.counters.statustexts += 1
        t = self.t_s if self.t_s is not None else float("nan")
        self.events.append((t, text))
        log.log(logging.WARNING if severity <= mavlink.MAV_SEVERITY_WARNING else logging.INFO, "%s", text)
        self._send_gcs(statustext(severity, text))

    def _command(self, sysid: int, command: int, params, what: str) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        msg = mavlink.MAVLink_command_long_message(sysid, 1, command, 0, *p)
        T = self._done_T
        self._cmds.setdefault(sysid, {})[command] = _PendingCommand(sysid, command, msg, what, T)
        self.counters.commands_sent += 1
        self._send_vehicle(sysid, msg)

    def _arm(self, sysid: int) -> None:
        self._command(sysid, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, [1.0], "ARM")

    def _set_mode(self, sysid: int, main: int, sub: int = 0) -> None:
        self._command(sysid, mavlink.MAV_CMD_DO_SET_MODE,
                      [float(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(main), float(sub)],
                      mode_name((main << 16) | (sub << 24)))

    def _retry_commands(self, sysid: int, T: int) -> None:
        pending = self._cmds.get(sysid)
        if not pending:
            return
        for command, pc in list(pending.items()):
            if T - pc.sent_T < CMD_ACK_TIMEOUT_MS:
                continue
            if pc.attempts >= CMD_RETRIES:
                del pending[command]
                self._event(mavlink.MAV_SEVERITY_ERROR,
                            f"sysid {sysid}: {pc.what} failed after {pc.attempts} attempts")
                continue
            pc.attempts += 1
            pc.sent_T = T
            self.counters.commands_sent += 1
            self._send_vehicle(sysid, pc.msg)
        if not pending:
            self._cmds.pop(sysid, None)

    def _hold_followers(self, why: str, which=None) -> None:
        self._event(mavlink.MAV_SEVERITY_CRITICAL, why)
        for i in range(self.n) if which is None else which:
            if self.fstate[i] != FState.LOST:
                self._set_mode(i + 2, Px4MainMode.AUTO, Px4AutoSubMode.LOITER)

    # -- receiving ---------------------------------------------------------------------------------------
    def _on_gcs_datagram(self, data: bytes, addr: Address, ep: DatagramEndpoint) -> None:
        pass    # nothing is expected from the GCS; the datagram is counted by the endpoint

    def _on_datagram(self, data: bytes, addr: Address, ep: DatagramEndpoint) -> None:
        """One datagram: the two 50 Hz messages are unpacked here with ``struct`` (:mod:`.wire`), the rest by
        pymavlink. The open sample set is ticked as soon as its last sample is in."""
        rec = self.record_latency
        if rec:
            rx = self._last_rx_perf = time.perf_counter()
        self._last_rx_wall = time.monotonic()
        packets, bad = wire.split(data)
        if bad:
            self.counters.bad_packets += bad
        tlog = self.tlog
        if tlog is not None:
            tlog.write_many([p[3] for p in packets if p[0] >= 0])
        v = self.v
        slow = None
        learned = 0
        for msgid, src, payload, raw in packets:
            if not (msgid == wire.ID_LOCAL_POSITION_NED or msgid == wire.ID_POSITION_TARGET_LOCAL_NED):
                if msgid in SLOW_MSGIDS:                # the rest (GLOBAL_POSITION_INT, ATTITUDE ...) is only logged
                    if slow is None:
                        slow = []
                    slow.append(raw)
                continue
            if not 1 <= src <= v:
                self.counters.unknown_sysid += 1
                continue
            if src != learned:
                self.routes.learn(src, ep, addr)
                learned = src
            if msgid == wire.ID_LOCAL_POSITION_NED:
                self._on_sample(src - 1, wire.unpack(wire.LOCAL_POSITION, payload))
                if rec:
                    self._rx_perf[src - 1] = rx
            else:
                self._on_target(src - 1, wire.unpack(wire.POSITION_TARGET, payload))
        if slow is not None:
            self._on_slow(b"".join(slow), ep, addr, raw_logged=tlog is None or all(p[0] >= 0 for p in packets))
        if self._pending_T is not None and self._set_missing <= 0:
            self._tick_pending()

    def _on_slow(self, data: bytes, ep: DatagramEndpoint, addr: Address, *, raw_logged: bool) -> None:
        msgs = self._decoders[id(ep)].decode(data)
        if not raw_logged:
            self.tlog.write_many([m.get_msgbuf() for m in msgs])
        v = self.v
        for msg in msgs:
            src = msg.get_srcSystem()
            if not 1 <= src <= v:
                self.counters.unknown_sysid += 1
                continue
            self.routes.learn(src, ep, addr)
            mtype = msg.get_type()
            k = src - 1
            if mtype == "HEARTBEAT":
                self._on_heartbeat(k, msg)
            elif mtype == "COMMAND_ACK":
                self._on_ack(src, msg)
            elif mtype == "STATUSTEXT":
                log.info("sysid %d: %s", src, msg.text)
            elif mtype == "LOCAL_POSITION_NED":          # MAVLink 1 from some other autopilot
                self._on_sample(k, (msg.time_boot_ms, msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz))
            elif mtype == "POSITION_TARGET_LOCAL_NED":
                self._on_target(k, (msg.time_boot_ms, msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz, msg.afx,
                                    msg.afy, msg.afz, msg.yaw, msg.yaw_rate, msg.type_mask, msg.coordinate_frame))

    def _on_heartbeat(self, k: int, msg) -> None:
        if msg.type in (mavlink.MAV_TYPE_GCS, mavlink.MAV_TYPE_ONBOARD_CONTROLLER):
            return
        self.hb_seen[k] = True
        self.armed[k] = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
        self.custom_mode[k] = int(msg.custom_mode)

    def _on_ack(self, sysid: int, msg) -> None:
        pending = self._cmds.get(sysid)
        pc = pending.get(msg.command) if pending else None
        if pc is None:
            return
        if msg.result == mavlink.MAV_RESULT_ACCEPTED:
            del pending[msg.command]
            if not pending:
                del self._cmds[sysid]
        elif msg.result == mavlink.MAV_RESULT_IN_PROGRESS:
            return
        else:
            self.counters.commands_refused += 1
            result = mavlink.enums["MAV_RESULT"].get(msg.result)
            self._event(mavlink.MAV_SEVERITY_WARNING, f"sysid {sysid}: {pc.what} refused "
                        f"({result.name.replace('MAV_RESULT_', '') if result else msg.result}), retrying")
            # retried soon (an OFFBOARD refusal usually means the vehicle has not seen 1 s of setpoints yet)
            pc.sent_T = self._done_T - CMD_ACK_TIMEOUT_MS + CMD_RETRY_AFTER_REFUSAL_MS

    def _on_sample(self, k: int, vals: tuple) -> None:
        """LOCAL_POSITION_NED ``vals`` = (time_boot_ms, x, y, z, vx, vy, vz) NED of vehicle k."""
        tb = vals[0]
        if tb <= self.last_tb[k]:
            self.counters.samples_dropped += 1
            return
        if not all(map(math.isfinite, vals[1:])):
            self.counters.samples_invalid += 1      # never into a state: the sample counts as missing
            return
        if tb > self._done_T:
            pending = self._pending_T
            if pending is None:
                self._open_set(tb)
            elif tb > pending:
                self._tick_pending()            # the set of the earlier T is incomplete: tick it now
                self._open_set(tb)
        self.counters.samples += 1
        self.last_tb[k] = tb
        self.xi_ned[k] = vals[1:]
        if tb == self._pending_T and self._need[k]:
            self._need[k] = False
            self._set_missing -= 1

    def _on_target(self, k: int, vals: tuple) -> None:
        """POSITION_TARGET_LOCAL_NED of vehicle k: the leader's guidance acceleration for the step starting at
        its time_boot_ms (feed-forward), a follower's applied command over the step that ended there (echo)."""
        tb = vals[0]
        if tb <= self.echo_tb[k] or vals[12] & wire.ACCEL_IGNORED or not all(map(math.isfinite, vals[7:10])):
            return
        self.echo_tb[k] = tb
        self.echo_ned[k] = vals[7:10]
        if k == 0 and tb == self._pending_T and self._need[self.v]:
            self._need[self.v] = False
            self._set_missing -= 1

    @property
    def leader_target_tb(self) -> int:
        return int(self.echo_tb[0])

    def _open_set(self, T: int) -> None:
        """Sample set T opens: note which samples it waits for (the leader unless HOLD, every follower not lost,
        the leader's target once it has been seen in RUN)."""
        self._pending_T = T
        lt = self.last_tb
        wait = (self.fstate != FState.LOST) & (lt[1:] < T)
        need = [self.phase is not Phase.HOLD and bool(lt[0] < T)] + wait.tolist()
        need.append(self.phase is Phase.RUN and 0 <= self.echo_tb[0] < T)
        self._need = need
        self._set_missing = sum(need)
        if self.record_latency:
            self._set_first_rx = time.perf_counter()
        self._timer = asyncio.get_running_loop().call_later(self.options.set_timeout_s, self._on_set_timeout, T)

    def _on_set_timeout(self, T: int) -> None:
        if self._pending_T == T:
            self._tick_pending()

    def _complete(self, T: int) -> bool:
        lt = self.last_tb
        if self.phase is not Phase.HOLD and lt[0] < T:
            return False
        if self.phase is Phase.RUN and 0 <= self.echo_tb[0] < T:
            return False
        waiting = self.fstate != FState.LOST
        return bool(np.all(lt[1:][waiting] >= T))

    def _tick_pending(self) -> None:
        T = self._pending_T
        self._pending_T = None
        t_last_rx = self._last_rx_perf
        if self._timer is not None:
            self._timer.cancel()
            self._timer = None
        if T is None or T <= self._done_T:
            return
        if self._set_missing > 0:
            self.counters.incomplete_sets += 1          # ticked on the deadline or on a later sample
        self._done_T = T
        try:
            self._tick(T)
        except Exception:  # noqa: BLE001 - nothing may crash the loop; counted and reported
            self.counters.errors += 1
            log.exception("supervisor tick at time_boot_ms %d failed (error %d)", T, self.counters.errors)
            if self.counters.errors in (1, 10, 100):
                self._event(mavlink.MAV_SEVERITY_ERROR, f"supervisor error #{self.counters.errors} (see log)")
        if self.record_latency and self._set_first_rx is not None and self._sent_any:
            now = self._last_sent_perf
            self.latencies_us.append((now - self._set_first_rx) * 1e6)
            self.processing_us.append((now - t_last_rx) * 1e6)
            sent = self._sent_perf
            self.vehicle_latency_us.append((sent - self._rx_perf[1:]) * 1e6)
        self._flush_gcs()
        if self.tlog is not None and self.counters.ticks % 10 == 0:
            self.tlog.flush()

    # -- the tick ----------------------------------------------------------------------------------------
    def _tick(self, T: int) -> None:
        self.counters.ticks += 1
        self._sent_any = False
        phase = self.phase
        if phase is Phase.DISCOVER:
            if self.hb_seen.all():
                self.takeover = bool(self.armed[0])
                self._discovered.set()
                self.phase = Phase.WARMUP
                self._warm_start = T
                kind = "take-over of a fleet in flight" if self.takeover else "fleet on the ground (disarmed)"
                self._event(mavlink.MAV_SEVERITY_INFO, f"{self.v} vehicles found: {kind}")
            self._warm(T)        # the OFFBOARD stream starts with the first samples heard
            return
        if phase is Phase.WARMUP:
            if T - self._warm_start >= self.options.warmup_s * 1000 and self._complete(T):
                self._start(T)
            else:
                self._warm(T)
            return
        if phase is Phase.HOLD:
            if self.last_tb[0] == T:
                self._event(mavlink.MAV_SEVERITY_NOTICE, "leader back: restarting the formation")
                self.phase = Phase.WARMUP
                self.takeover = True
                self._warm_start = T
                self._warm(T)
            return
        self._formation_tick(T, send=True)

    def _warm(self, T: int) -> None:
        """Answer the sample with a zero setpoint for every follower heard (the OFFBOARD stream)."""
        for i in range(self.n):
            if self.last_tb[i + 1] >= 0:
                self._retry_commands(i + 2, T)
                self._send_setpoint(i, T, (0.0, 0.0, 0.0))

    def _send_setpoint(self, i: int, T: int, accel_ned) -> None:
        data = self.wire.setpoint(i + 2, T, *accel_ned)
        if self.tlog is not None:
            self.tlog.write(data)
        self.counters.setpoints_sent += 1
        self.routes.send(i + 2, data)

    def _start(self, T: int) -> None:
        """Sample set T is the formation's t = 0: arm / switch modes and send the first commands."""
        self.core = FormationCore(self.scn, self.gains, self.variant)
        self.T_r = T
        self._last_tick_T = None
        self._prev_u = None
        self.formations += 1
        self.phase = Phase.RUN
        self.fstate[:] = FState.ACTIVE
        self._unreleased = ~self.armed[1:]            # on the launch rail until a HEARTBEAT says armed
        lost = self.last_tb[1:] < T - self.options.lost_timeout_s * 1000
        self._send_gcs(mavlink.MAVLink_named_value_int_message(T & 0xFFFFFFFF, b"mf_t0", T))
        self.armed_by_us = not self.takeover
        self._send_gcs(mavlink.MAVLink_named_value_int_message(T & 0xFFFFFFFF, b"mf_armed",
                                                               int(self.armed_by_us)))
        if not self.takeover:
            self._arm(1)
            self._set_mode(1, Px4MainMode.AUTO, Px4AutoSubMode.MISSION)
        self._pre_commands = {}
        for i in range(self.n):
            if lost[i]:
                continue
            cmds = []
            if not self.armed[i + 1] or not self.takeover:
                cmds.append(("arm",))
            cmds.append(("offboard",))
            self._pre_commands[i] = cmds
        self._event(mavlink.MAV_SEVERITY_INFO,
                    f"formation start at {T} ms ({'take-over' if self.takeover else 'armed'})")
        self._formation_tick(T, send=True)
        self._pre_commands = {}
        if lost.any():
            for i in np.flatnonzero(lost):
                self.fstate[i] = FState.LOST
            self._apply_graph(T)

    def _follower_commands(self, i: int) -> None:
        for c in self._pre_commands.get(i, ()):
            if c[0] == "arm":
                self._arm(i + 2)
            else:
                self._set_mode(i + 2, Px4MainMode.OFFBOARD)

    def _formation_tick(self, T: int, *, send: bool) -> None:
        dt_ms = self.dt_ms
        if self._last_tick_T is not None and T - self._last_tick_T > 1.5 * dt_ms:
            missed = int(round((T - self._last_tick_T) / dt_ms)) - 1
            if missed > self.options.max_catch_up_ticks:
                self._event(mavlink.MAV_SEVERITY_CRITICAL, f"telemetry gap of {missed} samples: restarting")
                self.phase, self.takeover, self._warm_start = Phase.WARMUP, True, T
                self._warm(T)
                return
            for j in range(missed):
                self.counters.dropped_ticks += 1
                self._core_tick(self._last_tick_T + dt_ms, blind=True)
        res = self._core_tick(T, blind=False)
        active = self.fstate == FState.ACTIVE
        u_ned = enu_to_ned(res.u)
        self._u_ned = u_ned
        self.accel_enu[1:] = np.where(active[:, None], res.u, 0.0)
        if send:
            self._send_setpoints(T, u_ned)
        self._after_tick(T, res)

    def _send_setpoints(self, T: int, u_ned: np.ndarray) -> None:
        """The leader's pending commands first (lockstep: before any follower's setpoint), then per follower one
        datagram: its commands, then its setpoint (ACTIVE: the command; REWARM: zero, the OFFBOARD stream)."""
        fs = self.fstate
        sending = (fs == FState.ACTIVE) | (fs == FState.REWARM)
        rewarm = fs == FState.REWARM
        u = (np.where(rewarm[:, None], 0.0, u_ned) if rewarm.any() else u_ned).tolist()
        rec = self.record_latency
        sent_perf = self._sent_perf
        framer, table, perf = self.wire, self.routes.table, time.perf_counter
        out = self._vehicle_out = {}
        packets = []
        try:
            self._retry_commands(1, T)
            pre = out.pop(1, None)
            if pre:
                self.routes.send(1, b"".join(pre))
            with_cmds = bool(self._cmds) or bool(self._pre_commands)
            for i in np.flatnonzero(sending).tolist():
                sysid = i + 2
                pre = None
                if with_cmds:
                    self._follower_commands(i)
                    self._retry_commands(sysid, T)
                    pre = out.pop(sysid, None)
                ax, ay, az = u[i]
                sp = framer.setpoint(sysid, T, ax, ay, az)
                packets.append(sp)
                route = table.get(sysid)
                if route is not None:
                    route[0].sendto(b"".join(pre) + sp if pre else sp, route[1])
                if rec:
                    sent_perf[i] = perf()
        finally:
            self._vehicle_out = None
            for sysid, chunks in out.items():
                self.routes.send(sysid, b"".join(chunks))
        self.counters.setpoints_sent += len(packets)
        if packets:
            self._sent_any = True
            self._last_sent_perf = perf()
        if self.tlog is not None:
            self.tlog.write_many(packets)

    def _core_tick(self, T: int, *, blind: bool):
        core = self.core
        t = (T - self.T_r) / 1000.0
        prev_dr = self._dr
        xi = self._carry(T)
        applied = None
        if blind:
            fresh = np.zeros(self.n, dtype=bool)
            la = None
        else:
            active = self.fstate == FState.ACTIVE
            fresh = (self.last_tb[1:] == T) & active
            self.counters.samples_missing += int(np.count_nonzero(active & ~fresh))
            if self.last_tb[0] != T:
                self.counters.leader_missing += 1
            la = ned_to_enu(self.echo_ned[0]) if self.echo_tb[0] == T else None
            # the command each follower applied over the step that ended at T (its echo); the last command
            # computed where there is none (then the core sees no difference)
            if self._prev_u is not None:
                echo = (self.echo_tb[1:] == T) & active
                n_echo = int(np.count_nonzero(echo))
                self.counters.echoes_missing += int(np.count_nonzero(fresh & ~echo))
                if n_echo:
                    applied = self._prev_u.copy()
                    applied[echo] = ned_to_enu(self.echo_ned[1:][echo])
                    self.counters.echoes_used += n_echo
                    self.counters.echo_mismatch += int(np.count_nonzero(
                        np.abs(applied - self._prev_u).max(axis=1) > ECHO_TOLERANCE_MPS2))
            if self._unreleased.any() and T != self.T_r:
                fresh = self._check_release(T, prev_dr, fresh)
        if la is not None:
            self.accel_enu[0] = la
        res = core.tick(t, xi[1:], xi[0], leader_accel=la, fresh=fresh, applied=applied)
        self._prev_u = res.u
        self._last_tick_T = T
        self._last_res = res
        self._publish_state(t, res)
        return res

    def _check_release(self, T: int, prev_dr: np.ndarray, fresh: np.ndarray) -> np.ndarray:
        """Followers armed at T_r that are still frozen on the launch rail.

        In lockstep the ARM sent with the setpoint of T_r is processed before the fleet's step T_r -> T_r + dt. Over
        a real-time link it can arrive after it: the vehicle then stays frozen for a step or more while the
        observers predict it moving (|z| = v·dt ≈ 0.4 m > γ: a false alarm). A vehicle announces its arming by a
        HEARTBEAT in the datagram of its next sample, so armed at the tick of T means it moved over [T − dt, T].
        Until then its samples are not measured (``fresh=False``); released later than T_r + dt, its observer rows
        restart at the prediction from its frozen sample of T − dt with the command sent then.
        """
        armed = self.armed[1:]
        released = self._unreleased & armed
        frozen = self._unreleased & ~armed
        if released.any() and T - self.T_r > self.dt_ms:
            pred = propagate_samples(prev_dr, np.full(self.v, self.dt_ms / 1000.0), self.accel_enu)
            for i in np.flatnonzero(released).tolist():
                self.core.readmit(i + 1, pred[1:])
            self.counters.late_releases += int(np.count_nonzero(released))
        self._unreleased = frozen
        return fresh & ~frozen

    def _carry(self, T: int) -> np.ndarray:
        """Ξ (v, 6) ENU of every vehicle at T: its sample of T, or its latest one carried forward.

        Dead reckoning, one step at a time with the acceleration in force over that step (a follower's last
        command, the leader's last target): a state carried over several ticks is moved on by each step's own
        command. (Re-propagating the old sample over the whole age with only the newest command would feed the
        command back into the state it is computed from, with a gain growing as age²; a follower silent for half
        a second then drives itself and its neighbours out of their funnels.) A sample newer than the carried
        state, fresh or late, replaces it.
        """
        xn = self.xi_ned
        self.xi_enu = np.hstack([ned_to_enu(xn[:, :3]), ned_to_enu(xn[:, 3:])])
        lt = self.last_tb
        newer = lt > self._dr_tb
        from_sample = propagate_samples(self.xi_enu, np.maximum(T - lt, 0) / 1000.0, self.accel_enu)
        if newer.all():
            dr = from_sample
        else:
            step = propagate_samples(self._dr, np.maximum(T - self._dr_tb, 0) / 1000.0, self.accel_enu)
            dr = np.where(newer[:, None], from_sample, step)
        self._dr = dr
        self._dr_tb[:] = T
        return dr

    def _publish_state(self, t: float, res) -> None:
        """DEBUG_FLOAT_ARRAY ``mf_state`` chunks of this tick (queued; sent after the setpoints)."""
        n = self.n
        trig = np.zeros(n)
        for ev in res.triggers:
            trig[ev.uav - 1] = 1.0
        block = np.column_stack([res.f_hat, res.residual, trig, self.core.detector.detected.astype(float)])
        chunks = len(self._state_msgs)
        per = FOLLOWERS_PER_CHUNK * STATE_FIELDS
        flat = np.zeros(chunks * per)
        flat[:block.size] = block.ravel()
        data = np.zeros((chunks, CHUNK_FLOATS))
        data[:, :per] = flat.reshape(chunks, per)
        t_us = int(round(t * 1e6))
        name = STATE_NAME.encode()
        for c, row in enumerate(data.tolist()):
            self._queue_gcs(self.wire.debug_float_array(t_us, c, name, row))
        self._trig_window += trig

    def _after_tick(self, T: int, res) -> None:
        t = (T - self.T_r) / 1000.0
        core = self.core
        self._err = np.linalg.norm(res.h[:, :3], axis=1)
        self._fhat_norm = np.linalg.norm(res.f_hat, axis=1)
        for ev in res.detections:
            i = ev.uav - 1
            self.counters.detections += 1
            if not self._detected_reported[i]:
                self._detected_reported[i] = True
                self._event(mavlink.MAV_SEVERITY_WARNING,
                            f"UAV {ev.uav}: fault detected |z|={float(res.residual[i]):.2f} > "
                            f"gamma={core.detector.gamma:.2f}")
        every = self._gcs_every
        phase = self.counters.ticks % every
        if phase == 0:
            self._trig_rate = self._trig_window / every      # fraction of samples with an event
            self._trig_window[:] = 0.0
        # NAMED_VALUE_FLOAT: each follower every `every` ticks (gcs_rate_hz), spread over the ticks
        t_ms = T & 0xFFFFFFFF
        framer, names = self.wire, self._nv_names
        err, fhat, trig = self._err, self._fhat_norm, self._trig_rate
        for i in range(phase, self.n, every):
            e, f, r = names[i]
            self._queue_gcs(framer.named_value_float(t_ms, e, float(err[i])))
            self._queue_gcs(framer.named_value_float(t_ms, f, float(fhat[i])))
            self._queue_gcs(framer.named_value_float(t_ms, r, float(trig[i])))
        self._check_links(T)
        if self.duration_s is not None and t >= self.duration_s - 1e-9:
            self._done.set()

    def _send_counters(self) -> None:
        core = self.core
        T = (self._last_tick_T or 0) & 0xFFFFFFFF
        self._send_gcs(mavlink.MAVLink_named_value_int_message(T, b"mf_guard", len(core.funnels.guard_events)))
        self._send_gcs(mavlink.MAVLink_named_value_int_message(T, b"mf_reinit", len(core.funnels.violations)))

    # -- real-link behaviour -----------------------------------------------------------------------------
    def _check_links(self, T: int) -> None:
        lost_ms = self.options.lost_timeout_s * 1000
        if T - self.last_tb[0] >= lost_ms:
            self.phase = Phase.HOLD
            self._hold_followers("leader lost: followers hold (LOITER)")
            return
        st = self.fstate
        silent = T - self.last_tb[1:]
        live = (st == FState.ACTIVE) | (st == FState.REWARM)
        lost_now = live & (silent >= lost_ms)
        back_now = (st == FState.LOST) & (silent < 2 * self.dt_ms)
        warm_done = (st == FState.REWARM) & (T - self.rewarm_since >= self.options.warmup_s * 1000)
        flagged = lost_now | back_now | warm_done
        if not flagged.any():
            return
        changed = False
        for i in np.flatnonzero(flagged).tolist():
            if lost_now[i]:
                self.fstate[i] = FState.LOST
                self.counters.lost_events += 1
                self._event(mavlink.MAV_SEVERITY_CRITICAL, f"UAV {i + 1}: lost (no telemetry for "
                            f"{silent[i] / 1000:.1f} s)")
                changed = True
            elif back_now[i]:
                self.counters.back_events += 1
                self._event(mavlink.MAV_SEVERITY_NOTICE, f"UAV {i + 1}: back, re-admitting")
                self.fstate[i] = FState.REWARM
                self.rewarm_since[i] = T
            elif warm_done[i]:
                if self._readmit(i, T):
                    changed = True
        if changed:
            self._apply_graph(T)

    def _readmit(self, i: int, T: int) -> bool:
        trial = self.fstate.copy()
        trial[i] = FState.ACTIVE
        active = trial == FState.ACTIVE
        if i in self.core.topology.restricted(active).unreachable(active):
            return False                     # still cut off: keep streaming, try again next tick
        xi_all = self._dr                        # Ξ at T, as the tick used it
        core = self.core
        # The tick at T has already propagated the observers to T + dt: start the row there too, with the command
        # the core assumed for it (0, it was inactive); the echo at T + dt corrects that by what it really flew.
        core.readmit(i + 1, propagate_samples(xi_all, np.full(self.v, self.scn.dt_s), self.accel_enu)[1:])
        # reopen its funnel around the present error (as at a start: Definition 2 needs h(0) inside)
        h = xi_all[i + 1] - xi_all[0] - core.offsets[i]
        f = core.funnels
        f.rho0[i] = np.maximum(f.spec.rho0, np.abs(h) / (f.spec.M * 0.8))
        f.t0[i] = (T - self.T_r) / 1000.0
        self.fstate[i] = FState.ACTIVE
        self._detected_reported[i] = False
        if not self.armed[i + 1]:
            self._arm(i + 2)
        self._set_mode(i + 2, Px4MainMode.OFFBOARD)
        self._event(mavlink.MAV_SEVERITY_NOTICE, f"UAV {i + 1}: re-admitted (OFFBOARD)")
        return True

    def _apply_graph(self, T: int) -> None:
        """Use only the active followers; hold those the leader can no longer reach (Assumption 1)."""
        for _ in range(self.n):
            active = self.fstate == FState.ACTIVE
            unreachable = self.core.set_active(active)
            if not unreachable:
                break
            names = ", ".join(str(j + 1) for j in unreachable)
            for j in unreachable:
                self.fstate[j] = FState.HELD
            self._hold_followers(f"UAV {names}: cut off from the leader, hold (LOITER)", unreachable)
        # held followers whose path to the leader is back get the OFFBOARD sequence again
        for j in np.flatnonzero(self.fstate == FState.HELD):
            trial = self.fstate == FState.ACTIVE
            trial[j] = True
            if j not in self.core.topology.restricted(trial).unreachable(trial):
                self.fstate[j] = FState.REWARM
                self.rewarm_since[j] = T

    # -- status ------------------------------------------------------------------------------------------
    def status(self) -> list[FollowerStatus]:
        out = []
        det = self.core.detector.detected if self.core is not None else np.zeros(self.n, bool)
        frac = self.core.observer.trigger_fraction if self.core is not None else np.zeros(self.n)
        for i in range(self.n):
            out.append(FollowerStatus(i + 1, i + 2, mode_name(self.custom_mode[i + 1]), bool(self.armed[i + 1]),
                                      FState(self.fstate[i]).name, float(self._err[i]),
                                      "DETECTED" if det[i] else "healthy", float(np.asarray(frac)[i])))
        return out

    def leader_status(self) -> str:
        return f"{mode_name(self.custom_mode[0])}{' armed' if self.armed[0] else ''}"


def _default_gains(scn):
    try:
        from mavform.gains_default import default_gains
        return default_gains(scn)
    except ImportError as exc:
        from mavform.core.gains import hand_gains
        log.warning("gains: synthesis unavailable (%s); using the hand design", exc)
        return hand_gains()
