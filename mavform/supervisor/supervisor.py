"""The formation supervisor: telemetry in, one :class:`~mavform.core.formation.FormationCore` tick per sample set,
acceleration setpoints out, over MAVLink 2 / UDP (DESIGN §1, §4-§5; issue 5).

Theory of operation
-------------------
Samples. Every vehicle's LOCAL_POSITION_NED carries ``time_boot_ms`` = simulation time. The supervisor collects
the *sample set* of one ``time_boot_ms`` T (the leader, every follower not lost, and the leader's
POSITION_TARGET_LOCAL_NED) and ticks as soon as it is complete, or when a sample of a later T arrives, or after
``set_timeout_s`` of wall time (a datagram was lost). A missing sample uses the vehicle's latest one, carried
forward with the acceleration in force (:func:`~mavform.supervisor.tlog.propagate_samples`) and is counted;
the core gets ``fresh=False`` for that follower. A sample older than or equal to the latest of its vehicle is a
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
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mavform.core.formation import FormationCore
from mavform.errors import MavformError
from mavform.frames import enu_to_ned, ned_to_enu
from mavform.link.codec import (
    MavCodec, Px4AutoSubMode, Px4MainMode, accel_setpoint, mavlink, px4_split_custom_mode, statustext,
)
from mavform.supervisor.tlog import FOLLOWERS_PER_CHUNK, STATE_FIELDS, STATE_NAME, TlogWriter, propagate_samples
from mavform.supervisor.transport import Address, DatagramEndpoint, PortPlan, Routes, open_endpoint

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


@dataclass(frozen=True)
class SupervisorOptions:
    """Network, identity and timing options (the ``mavform supervise`` options)."""

    bind_host: str = "127.0.0.1"
    base_port: int = 14540
    shared_port: bool | None = None            # None: automatic (more than 10 vehicles)
    gcs_addr: Address = ("127.0.0.1", 14550)
    sysid: int = 245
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
        self.codec = MavCodec(options.sysid, options.compid)
        self.endpoints: list[DatagramEndpoint] = []
        self.gcs: DatagramEndpoint | None = None
        self.events: list[tuple[float, str]] = []       # (t formation s or nan, text)
        # vehicle tables (index k = sysid - 1)
        self.last_tb = np.full(v, -1, dtype=np.int64)
        self.xi_enu = np.zeros((v, 6))
        self.accel_enu = np.zeros((v, 3))               # in force: leader's target, followers' last command
        self.leader_target_tb = -1
        self.leader_target_enu = np.zeros(3)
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
        self._cmds: dict[tuple[int, int], _PendingCommand] = {}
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
        self._sp_msgs = [accel_setpoint(i + 2, 0, (0.0, 0.0, 0.0)) for i in range(n)]
        self._hb = mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE, 3)
        self._decoders: dict[int, MavCodec] = {}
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
        data = self.codec.encode(msg)
        if self.tlog is not None:
            self.tlog.write(data)
        return data

    def _send_vehicle(self, sysid: int, msg) -> None:
        self.routes.send(sysid, self._pack(msg))

    def _send_gcs(self, msg) -> None:
        data = self._pack(msg)
        if self.gcs is not None:
            self.gcs.sendto(data, self.options.gcs_addr)

    def _event(self, severity: int, text: str) -> None:
        """An event: STATUSTEXT to the GCS, the log and :attr:`events`."""
        self.counters.statustexts += 1
        self.events.append((self.t_s if self.t_s is not None else float("nan"), text))
        log.log(logging.WARNING if severity <= mavlink.MAV_SEVERITY_WARNING else logging.INFO, "%s", text)
        self._send_gcs(statustext(severity, text))

    def _command(self, sysid: int, command: int, params, what: str) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        msg = mavlink.MAVLink_command_long_message(sysid, 1, command, 0, *p)
        T = self._done_T
        self._cmds[(sysid, command)] = _PendingCommand(sysid, command, msg, what, T)
        self.counters.commands_sent += 1
        self._send_vehicle(sysid, msg)

    def _arm(self, sysid: int) -> None:
        self._command(sysid, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, [1.0], "ARM")

    def _set_mode(self, sysid: int, main: int, sub: int = 0) -> None:
        self._command(sysid, mavlink.MAV_CMD_DO_SET_MODE,
                      [float(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(main), float(sub)],
                      mode_name((main << 16) | (sub << 24)))

    def _retry_commands(self, sysid: int, T: int) -> None:
        if not self._cmds:
            return
        for key in [k for k in self._cmds if k[0] == sysid]:
            pc = self._cmds[key]
            if T - pc.sent_T < CMD_ACK_TIMEOUT_MS:
                continue
            if pc.attempts >= CMD_RETRIES:
                del self._cmds[key]
                self._event(mavlink.MAV_SEVERITY_ERROR,
                            f"sysid {sysid}: {pc.what} failed after {pc.attempts} attempts")
                continue
            pc.attempts += 1
            pc.sent_T = T
            self.counters.commands_sent += 1
            self._send_vehicle(sysid, pc.msg)

    def _hold_followers(self, why: str, which=None) -> None:
        self._event(mavlink.MAV_SEVERITY_CRITICAL, why)
        for i in range(self.n) if which is None else which:
            if self.fstate[i] != FState.LOST:
                self._set_mode(i + 2, Px4MainMode.AUTO, Px4AutoSubMode.LOITER)

    # -- receiving ---------------------------------------------------------------------------------------
    def _on_gcs_datagram(self, data: bytes, addr: Address, ep: DatagramEndpoint) -> None:
        pass    # nothing is expected from the GCS; the datagram is counted by the endpoint

    def _on_datagram(self, data: bytes, addr: Address, ep: DatagramEndpoint) -> None:
        if self.record_latency:
            self._last_rx_perf = time.perf_counter()
        msgs = self._decoders[id(ep)].decode(data)
        self._last_rx_wall = time.monotonic()
        if self.tlog is not None:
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
            if mtype == "LOCAL_POSITION_NED":
                self._on_sample(k, msg)
            elif mtype == "POSITION_TARGET_LOCAL_NED":
                if k == 0 and msg.time_boot_ms > self.leader_target_tb:
                    self.leader_target_tb = int(msg.time_boot_ms)
                    self.leader_target_enu = ned_to_enu(np.array([msg.afx, msg.afy, msg.afz]))
            elif mtype == "HEARTBEAT":
                self._on_heartbeat(k, msg)
            elif mtype == "COMMAND_ACK":
                self._on_ack(src, msg)
            elif mtype == "STATUSTEXT":
                log.info("sysid %d: %s", src, msg.text)
        if self._pending_T is not None and self._complete(self._pending_T):
            self._tick_pending()

    def _on_heartbeat(self, k: int, msg) -> None:
        if msg.type in (mavlink.MAV_TYPE_GCS, mavlink.MAV_TYPE_ONBOARD_CONTROLLER):
            return
        self.hb_seen[k] = True
        self.armed[k] = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
        self.custom_mode[k] = int(msg.custom_mode)

    def _on_ack(self, sysid: int, msg) -> None:
        pc = self._cmds.get((sysid, msg.command))
        if pc is None:
            return
        if msg.result == mavlink.MAV_RESULT_ACCEPTED:
            del self._cmds[(sysid, msg.command)]
        elif msg.result == mavlink.MAV_RESULT_IN_PROGRESS:
            return
        else:
            self.counters.commands_refused += 1
            result = mavlink.enums["MAV_RESULT"].get(msg.result)
            self._event(mavlink.MAV_SEVERITY_WARNING, f"sysid {sysid}: {pc.what} refused "
                        f"({result.name.replace('MAV_RESULT_', '') if result else msg.result}), retrying")
            # retried soon (an OFFBOARD refusal usually means the vehicle has not seen 1 s of setpoints yet)
            pc.sent_T = self._done_T - CMD_ACK_TIMEOUT_MS + CMD_RETRY_AFTER_REFUSAL_MS

    def _on_sample(self, k: int, msg) -> None:
        tb = int(msg.time_boot_ms)
        if tb <= self.last_tb[k]:
            self.counters.samples_dropped += 1
            return
        if tb > self._done_T:
            if self._pending_T is None:
                self._open_set(tb)
            elif tb > self._pending_T:
                self._tick_pending()            # the set of the earlier T is incomplete: tick it now
                self._open_set(tb)
        self.counters.samples += 1
        self.last_tb[k] = tb
        self.xi_enu[k, :3] = ned_to_enu(np.array([msg.x, msg.y, msg.z]))
        self.xi_enu[k, 3:] = ned_to_enu(np.array([msg.vx, msg.vy, msg.vz]))

    def _open_set(self, T: int) -> None:
        self._pending_T = T
        if self.record_latency:
            self._set_first_rx = time.perf_counter()
        loop = asyncio.get_running_loop()
        self._timer = loop.call_later(self.options.set_timeout_s, self._on_set_timeout, T)

    def _on_set_timeout(self, T: int) -> None:
        if self._pending_T == T:
            self.counters.incomplete_sets += 1
            self._tick_pending()

    def _complete(self, T: int) -> bool:
        lt = self.last_tb
        if self.phase is not Phase.HOLD and lt[0] < T:
            return False
        if self.phase is Phase.RUN and self.leader_target_tb >= 0 and self.leader_target_tb < T:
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
        if not self._complete(T) and self.phase is Phase.RUN:
            self.counters.incomplete_sets += 0     # counted on the deadline; a later sample also lands here
        self._done_T = T
        try:
            self._tick(T)
        except Exception:  # noqa: BLE001 - nothing may crash the loop; counted and reported
            self.counters.errors += 1
            log.exception("supervisor tick at time_boot_ms %d failed (error %d)", T, self.counters.errors)
            if self.counters.errors in (1, 10, 100):
                self._event(mavlink.MAV_SEVERITY_ERROR, f"supervisor error #{self.counters.errors} (see log)")
        if self.record_latency and self._set_first_rx is not None:
            now = time.perf_counter()
            self.latencies_us.append((now - self._set_first_rx) * 1e6)
            self.processing_us.append((now - t_last_rx) * 1e6)
        if self.tlog is not None and self.counters.ticks % 10 == 0:
            self.tlog.flush()

    # -- the tick ----------------------------------------------------------------------------------------
    def _tick(self, T: int) -> None:
        self.counters.ticks += 1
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
        msg = self._sp_msgs[i]
        msg.time_boot_ms = T
        msg.afx, msg.afy, msg.afz = accel_ned
        self.counters.setpoints_sent += 1
        self._send_vehicle(i + 2, msg)

    def _start(self, T: int) -> None:
        """Sample set T is the formation's t = 0: arm / switch modes and send the first commands."""
        self.core = FormationCore(self.scn, self.gains, self.variant)
        self.T_r = T
        self._last_tick_T = None
        self.formations += 1
        self.phase = Phase.RUN
        self.fstate[:] = FState.ACTIVE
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
        core = self.core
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
        # 1. the leader's pending commands first (lockstep: before any follower's setpoint)
        self._retry_commands(1, T)
        # 2. per follower: its commands, then its setpoint
        for i in range(self.n):
            st = self.fstate[i]
            if st == FState.ACTIVE or st == FState.REWARM:
                self._follower_commands(i)
                self._retry_commands(i + 2, T)
                self._send_setpoint(i, T, u_ned[i] if st == FState.ACTIVE else (0.0, 0.0, 0.0))
        self._after_tick(T, res)

    def _core_tick(self, T: int, *, blind: bool):
        core = self.core
        t = (T - self.T_r) / 1000.0
        age = (T - self.last_tb) / 1000.0
        xi = propagate_samples(self.xi_enu, np.maximum(age, 0.0), self.accel_enu)
        if blind:
            fresh = np.zeros(self.n, dtype=bool)
            la = None
        else:
            fresh = (self.last_tb[1:] == T) & (self.fstate == FState.ACTIVE)
            miss = int(np.count_nonzero((self.fstate == FState.ACTIVE) & ~fresh))
            self.counters.samples_missing += miss
            if self.last_tb[0] != T:
                self.counters.leader_missing += 1
            la = self.leader_target_enu if self.leader_target_tb == T else None
        if la is not None:
            self.accel_enu[0] = la
        res = core.tick(t, xi[1:], xi[0], leader_accel=la, fresh=fresh)
        self._last_tick_T = T
        self._last_res = res
        self._publish_state(t, res)
        return res

    def _publish_state(self, t: float, res) -> None:
        n = self.n
        trig = np.zeros(n)
        for ev in res.triggers:
            trig[ev.uav - 1] = 1.0
        block = np.column_stack([res.f_hat, res.residual, trig, self.core.detector.detected.astype(float)])
        flat = block.ravel()
        t_us = int(round(t * 1e6))
        per = FOLLOWERS_PER_CHUNK * STATE_FIELDS
        for c, msg in enumerate(self._state_msgs):
            chunk = flat[c * per:(c + 1) * per]
            msg.time_usec = t_us
            msg.data = chunk.tolist() + [0.0] * (58 - chunk.size)
            self._send_gcs(msg)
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
        if self.counters.ticks % self._gcs_every == 0:
            window = self._gcs_every * self.scn.dt_s
            self._trig_rate = self._trig_window / self._gcs_every
            self._trig_window[:] = 0.0
            t_ms = T & 0xFFFFFFFF
            for i in range(self.n):
                for name, value in ((f"err{i + 1}", self._err[i]), (f"fhat{i + 1}", self._fhat_norm[i]),
                                    (f"trig{i + 1}", self._trig_rate[i] / window * self.scn.dt_s)):
                    self._send_gcs(mavlink.MAVLink_named_value_float_message(t_ms, name.encode(), float(value)))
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
        changed = False
        for i in range(self.n):
            st = self.fstate[i]
            silent = T - self.last_tb[i + 1]
            if st in (FState.ACTIVE, FState.REWARM) and silent >= lost_ms:
                self.fstate[i] = FState.LOST
                self.counters.lost_events += 1
                self._event(mavlink.MAV_SEVERITY_CRITICAL, f"UAV {i + 1}: lost (no telemetry for "
                            f"{silent / 1000:.1f} s)")
                changed = True
            elif st == FState.LOST and silent < 2 * self.dt_ms:
                self.counters.back_events += 1
                self._event(mavlink.MAV_SEVERITY_NOTICE, f"UAV {i + 1}: back, re-admitting")
                self.fstate[i] = FState.REWARM
                self.rewarm_since[i] = T
            elif st == FState.REWARM and T - self.rewarm_since[i] >= self.options.warmup_s * 1000:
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
        age = (T - self.last_tb) / 1000.0
        xi_all = propagate_samples(self.xi_enu, np.maximum(age, 0.0), self.accel_enu)
        core = self.core
        core.readmit(i + 1, xi_all[1:])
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
