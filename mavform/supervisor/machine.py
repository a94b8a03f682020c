"""The formation supervisor as a sans-I/O state machine: datagrams in, datagrams and events out (DESIGN §1, §4-§5).

It owns phases, follower states, sample-set assembly, dead reckoning, command retries, link loss and
re-admission, and what is published to the GCS; it never touches a socket or a clock. The edge
(:mod:`mavform.supervisor.aio`) feeds it, in the h11/aioquic shape::

    machine.receive_datagram(data, addr, now_s, via)    # a datagram arrived (wall time now_s)
    machine.handle_timer(now_s)                         # when machine.next_timer() is due (wall time)
    machine.datagrams_to_send() -> [Datagram]           # send these, in order
    machine.packets_to_log() -> [bytes]                 # write these to the tlog, in order
    machine.events() -> [StatusText | Discovered | FormationStarted | Finished | Aborted]

Two clocks, never mixed in one function: telemetry time ``T`` (int ms, the vehicles' ``time_boot_ms``), which
drives everything about the formation, and wall time ``now_s`` (float s, the edge's monotonic clock), which only
decides when an incomplete sample set is ticked anyway, when the 1 Hz HEARTBEAT goes out and when a silent link is
announced. So a run is the same at any speedup.

Theory of operation
-------------------
Samples. Every vehicle's LOCAL_POSITION_NED carries ``time_boot_ms`` = simulation time. The machine collects the
*sample set* of one T (the leader, every follower not lost, and the leader's POSITION_TARGET_LOCAL_NED;
:class:`~mavform.supervisor.samples.SampleTable`) and ticks as soon as it is complete, or when a sample of a later
T arrives, or ``set_timeout_s`` of wall time after the set opened (a datagram was lost). A missing sample uses the
vehicle's latest one, carried forward step by step with the acceleration in force (dead reckoning) and counted;
the core gets ``fresh=False`` for that follower.

Applied-command echo. With every sample T a vehicle sends a POSITION_TARGET_LOCAL_NED of the same T: for a
follower, the setpoint it actually applied over the step that ended at T. Over a real-time link a setpoint can miss
its step (the vehicle then flew the previous one); the core is told (``FormationCore.tick(applied=...)``) so that
the detector and the observer do not see the difference as a fault. A sample older than or equal to the latest of
its vehicle is a duplicate or out of order: dropped and counted. Time in the core is ``t = (T − T_r)/1000`` where
T_r is the sample the formation started on.

Phases (a table, STYLE 3)::

    DISCOVER --HEARTBEAT from leader and every follower--> WARMUP
    WARMUP   --setpoints answered for >= warmup_s, then a complete set T_r--> RUN   (arm / OFFBOARD at T_r)
    RUN      --leader silent lost_timeout_s--> HOLD (every follower commanded AUTO.LOITER)
    RUN      --a gap of more than max_catch_up_ticks sample sets--> WARMUP (take-over)
    HOLD     --leader heard again--> WARMUP (take-over: no arming, new formation clock)

Followers, in RUN: ACTIVE (in the graph and its funnel), JOIN (flown into its slot first), OUT (the operator's or a
failsafe's: not in OFFBOARD or disarmed), LOST (silent); the table is in :mod:`mavform.supervisor.followers`.

Signing. Given a :class:`~mavform.link.signing.SigningState` (``signer``), every packet the machine frames is
signed (to the vehicles and to the GCS), and every packet from the vehicles' side must carry a good, fresh
signature (only RADIO_STATUS / RADIO are exempt): an unsigned, badly signed, replayed or stale packet is counted
(``refused_*``), never logged, never a sample, an ACK or a HEARTBEAT, and never teaches a route. The totals are
announced by STATUSTEXT at most once per HEARTBEAT (1 Hz wall) when they changed.

Wire order within one tick (lockstep relies on it): the leader's commands, then per follower one datagram with its
commands before its setpoint; every setpoint's ``time_boot_ms`` is T, the sample it answers. Then the per-tick
GCS packets (:mod:`mavform.supervisor.publish`).
"""

from __future__ import annotations

import dataclasses
import logging
import math

import numpy as np

from mavform.core.formation import FormationCore
from mavform.link.codec import MavCodec, mavlink, statustext
from mavform.adapters import make_adapter
from mavform.adapters.attitude import CLIP_MARGIN_MPS2, profile_for_airframe
from mavform.adapters.realisable import Realisable, SlewRealisable
from mavform.supervisor import autopilots
from mavform.link.ports import Address
from mavform.link.signing import SigningState, Verifier
from mavform.link.textchunks import TextChunks
from mavform.supervisor.lagged import LaggedEstimator
from mavform.supervisor.linkhealth import LinkHealth
from mavform.supervisor.outbox import CommandQueue, Outbox
from mavform.supervisor.publish import Publisher
from mavform.supervisor.fleet_events import FleetEvents
from mavform.supervisor.receive import Receiving
from mavform.supervisor.run import RunPhase
from mavform.supervisor.samples import SampleTable
from mavform.supervisor.state import (
    GCS_LINK, Datagram, Discovered, Finished, FollowerStatus, FState, Phase, StatusText,
    SupervisorCounters, SupervisorOptions, supervisor_sysid,
)

log = logging.getLogger(__name__)

START_SLACK_STEPS = 2      # the formation starts on a set in which every vehicle was heard this recently

#: a datagram longer than one Ethernet MTU's UDP payload is dropped before any parsing. (A MAVLink 2 frame is at
#: most 280 bytes, but autopilots bundle several frames in one datagram, as the fleet and PX4 do.)
MAX_DATAGRAM_BYTES = 1472
HEARTBEAT_PERIOD_S = 1.0           # wall
SILENCE_WARNING_S = 2.0            # wall time without any datagram before the GCS is told
SILENCE_REPEAT_S = 30.0            # and again every this long while the silence lasts (the supervisor waits)


class SupervisorMachine(Receiving, RunPhase, FleetEvents):
    """The formation supervisor without I/O (see the module docstring).

    Parameters
    ----------
    scn:
        The :class:`~mavform.scenario.Scenario` the fleet flies (N followers, graph, gains' context).
    gains:
        A :class:`~mavform.core.gains.GainSet`.
    options:
        :class:`~mavform.supervisor.state.SupervisorOptions` (the network fields are the edge's).
    duration_s:
        Formation time after which :class:`~mavform.supervisor.state.Finished` is emitted (None: never).
    """

    def __init__(self, scn, gains, options: SupervisorOptions = SupervisorOptions(), *,
                 duration_s: float | None = None, variant: str = "proposed", signer: SigningState | None = None):
        options.check()
        options = dataclasses.replace(options, sysid=supervisor_sysid(options.sysid, scn.n_followers))
        self.scn, self.gains, self.options, self.variant = scn, gains, options, variant
        self.n = n = scn.n_followers
        self.v = v = n + 1
        self.dt_ms = int(round(scn.dt_s * 1000))
        self.future_tol_ms = max(3 * self.dt_ms, 60)     # a sample may lead the fleet's clock by this much
        self._route_candidate: dict[int, tuple[int, Address, int]] = {}   # sysid -> (via, addr, samples)
        self.duration_s = duration_s
        self.finished = False                       # --duration reached: no tick after the one that ended it
        self.counters = SupervisorCounters()
        self.extra_vehicles: set[int] = set()      # sysids of vehicles heard beyond the scenario's (not flown)
        self._other_supervisor_at = None            # where a HEARTBEAT with our sysid came from (said once)
        self._two_sources: set[int] = set()         # sysids whose samples also came from a second address (said)
        self.restarted: set[int] = set()        # vehicles k that restarted under us (their clock reset)
        self._wind_said: dict[int, float] = {}  # follower k -> the wind bound above d̄ warned of (FleetEvents)
        self.windy: set[int] = set()            # followers k ever warned of so (the run folder's summary)
        self._restart_run = [(0, -1)] * self.v                  # (old samples in a row, the last one's time)
        self._rx_from: tuple | None = None                       # (via, addr) of the datagram being read
        self.table = SampleTable(v)
        lag = math.ceil(options.estimator_lag_ms / self.dt_ms - 1e-9) if options.estimator_lag_ms > 0 else 0
        self.estimator = LaggedEstimator(v, self.dt_ms, lag) if lag else None
        self.link_health = LinkHealth(n, scn.dt_s)
        self.signer = signer
        self.verifier = Verifier(signer) if signer is not None else None
        self._sig_reported = 0
        self.outbox = Outbox(options.sysid, options.compid, options.gcs_addr, signer)
        #: the output (docs/autopilots.md): None for ``accel`` (the framer's setpoint, as always), else the
        #: adapter, and what it can realise, which the control law clips into (FormationCore realisable=)
        self.output = options.output or scn.control.output
        self.aborted: str | None = None      # why the formation cannot be flown (abort), once
        self.adapter = self.realisable = None
        if self.output != "accel":
            # the airframe's own profile where the scenario names one (docs/jsbsim.md), else the output's default
            profile = profile_for_airframe(scn.control.airframe)
            extra = {} if profile is None else {"profile": profile}
            if self.output == "ardupilot-slew" and options.lockstep:
                extra["answer_samples"] = True
            self.adapter = make_adapter(self.output, self.outbox.framer, **extra)
            kind = SlewRealisable if self.output == "ardupilot-slew" else Realisable
            label = (f"{scn.control.airframe}'s measured profile" if profile is not None else
                     f"the {self.output} output's default profile (no profile is measured for the airframe "
                     f"{scn.control.airframe})")
            self.realisable = kind(self.adapter.profile, label=label,
                                   **({} if profile is None else {"margin_mps2": CLIP_MARGIN_MPS2}))
        #: the envelope-derived law and funnel for an attitude output (mavform.core.envelope; control.design);
        #: self.scn / self.gains are then the designed ones, which the run folder's metrics must use too
        self.design = None
        if self.realisable is not None and scn.control.design == "envelope":
            self.scn, self.gains, self.design = self.realisable.design(scn)
        self.commands = CommandQueue()
        self.publisher = Publisher(n, scn.dt_s, options.gcs_rate_hz)
        self.statustexts: list[StatusText] = []         # every event announced, in order
        self._events: list = []
        self.hb_seen = np.zeros(v, dtype=bool)
        self.armed = np.zeros(v, dtype=bool)
        self.leader_armed_seen = False     # since the formation start (a disarm after it ends the formation)
        self.custom_mode: list[int | None] = [None] * v
        self.autopilot: list[int | None] = [None] * v   # HEARTBEAT autopilot (12 PX4, 3 ArduPilot; None: not heard)
        self.fstate = np.full(n, FState.ACTIVE, dtype=np.int64)
        self.hb_T = np.full(v, -1, dtype=np.int64)       # telemetry time of each vehicle's latest HEARTBEAT
        self.engaged = np.zeros(n, dtype=bool)           # seen in OFFBOARD and armed since admitted
        self.admitted_T = np.zeros(n, dtype=np.int64)
        self.lost_T = np.zeros(n, dtype=np.int64)
        self.join_T = np.zeros(n, dtype=np.int64)
        self.waiting_path = np.zeros(n, dtype=bool)
        # formation
        self.phase = Phase.DISCOVER
        self.core: FormationCore | None = None
        self.T_r: int | None = None
        self.takeover = False
        self.armed_by_us = False
        self.formations = 0
        self.last_result = None                          # the core's last TickResult
        self.f_hat_control = None                        # with a lag: the f̂ its law compensated with (the present)
        self._awaiting_first = np.zeros(n, dtype=bool)   # followers without their sample of T_r (run._first_samples)
        self._flown = np.zeros(n, dtype=bool)            # in the graph or joining at this tick (run._core_tick)
        self._warm_start: int | None = None
        self._last_tick_T: int | None = None
        self._done_T = -1
        self._pre_commands: dict[int, list[str]] = {}
        #: the echoes' watch and the core's last commands (mavform.supervisor.echoes; RunPhase._start, per formation)
        self.echoes = None
        self.held_out = np.zeros(n, dtype=bool)         # taken out and held by the supervisor, not yet seen out of OFFBOARD
        self.lagged = np.zeros(n, dtype=bool)           # followers that fly accel setpoints through attitude loops
        self._unreleased = np.zeros(n, dtype=bool)       # armed at T_r but not yet seen armed (frozen on the rail)
        self._decoders: dict[int, MavCodec] = {}        # pymavlink per endpoint, for the packets off the fast path
        self._texts = TextChunks()                      # long STATUSTEXT from its chunks
        self._hb = mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE, 3)
        # wall-clock timers (the only use of now_s)
        self._deadline_s: float | None = None            # the open set is ticked anyway at this wall time
        self._deadline_T: int | None = None
        self._next_hb_s = float("-inf")                  # the first HEARTBEAT goes out at the first timer call
        self._last_rx_s: float | None = None
        self._silence_next_s = SILENCE_WARNING_S      # the silence (wall s) at which it is reported next
        self.set_opened_s: float | None = None           # wall time of the datagram that opened the last set
        self.sample_rx_s = np.zeros(v)                   # wall time of the datagram with each vehicle's sample

    # ====================================================================================================
    # the edge's interface
    def receive_datagram(self, data: bytes, addr: Address, now_s: float, via: int = 0,
                         now_ts: int | None = None) -> None:
        """One datagram from ``addr`` on local endpoint ``via`` (:data:`~.state.GCS_LINK` for the GCS link), at
        wall time ``now_s`` (monotonic) and, with signing, ``now_ts`` (the wall clock in signing units,
        :func:`mavform.link.signing.timestamp_of_unix_s`). Never raises for what is in ``data``."""
        if now_ts is not None and self.signer is not None:
            self.signer.advance(now_ts)
        self._last_rx_s = now_s
        if via == GCS_LINK:
            self.counters.gcs_datagrams += 1      # nothing is expected from the GCS
            return
        if len(data) > MAX_DATAGRAM_BYTES:
            self.counters.oversize_datagrams += 1
            return
        sampled = self._on_datagram(data, addr, via)
        if sampled:
            self.sample_rx_s[sampled] = now_s
        T = self.table.pending_T
        if T is not None and T != self._deadline_T:
            self._deadline_s, self._deadline_T = now_s + self.options.set_timeout_s, T
            self.set_opened_s = now_s
        if self.table.pending_T is not None and self.table.missing <= 0:
            self._tick_pending()

    def next_timer(self) -> float:
        """Wall time at which :meth:`handle_timer` is next due."""
        if self._deadline_s is not None:
            return min(self._deadline_s, self._next_hb_s)
        return self._next_hb_s

    def handle_timer(self, now_s: float, now_ts: int | None = None) -> None:
        """Wall-clock duties due at ``now_s``: an incomplete sample set past its deadline, the 1 Hz HEARTBEAT
        (and guard counters) to the GCS, the silent-link announcement, the signing refusals (``now_ts``: as in
        :meth:`receive_datagram`)."""
        if now_ts is not None and self.signer is not None:
            self.signer.advance(now_ts)
        if self._deadline_s is not None and now_s >= self._deadline_s:
            if self.table.pending_T == self._deadline_T:
                self._tick_pending()
            self._deadline_s = self._deadline_T = None
        if now_s >= self._next_hb_s:
            self._next_hb_s = now_s + HEARTBEAT_PERIOD_S
            self._heartbeat(now_s)

    def datagrams_to_send(self) -> list[Datagram]:
        return self.outbox.take()

    def packets_to_log(self) -> list[bytes]:
        """Every packet received (split) and sent since the last call, in order, for the tlog."""
        return self.outbox.take_log()

    def events(self) -> list:
        out, self._events = self._events, []
        return out

    def close(self) -> None:
        """A clean stop: the followers are commanded to hold (if ``hold_on_exit`` and flying the formation); the
        signing refusals not yet announced are."""
        self._report_signing()
        if self.options.hold_on_exit and self.phase is Phase.RUN:
            self.hold_followers("supervisor stopping: followers hold (LOITER)")

    # -- what it knows -----------------------------------------------------------------------------------
    @property
    def t_s(self) -> float | None:
        """Formation time of the last tick."""
        if self.T_r is None or self._last_tick_T is None:
            return None
        return (self._last_tick_T - self.T_r) / 1000.0

    @property
    def leader_target_tb(self) -> int:
        return int(self.table.echo_tb[0])

    def missing_vehicles(self) -> list[int]:
        """Vehicle indices k never heard (no HEARTBEAT)."""
        return [k for k in range(self.v) if not self.hb_seen[k]]

    def status(self) -> list[FollowerStatus]:
        out = []
        det = self.core.detector.detected if self.core is not None else np.zeros(self.n, bool)
        frac = self.core.observer.trigger_fraction if self.core is not None else np.zeros(self.n)
        err = self.publisher.err
        for i in range(self.n):
            mode = autopilots.describe(self.autopilot[i + 1], self.custom_mode[i + 1])
            out.append(FollowerStatus(i + 1, i + 2, mode, bool(self.armed[i + 1]),
                                      FState(self.fstate[i]).name, float(err[i]),
                                      "DETECTED" if det[i] else "healthy", float(np.asarray(frac)[i])))
        return out

    def leader_status(self) -> str:
        mode = autopilots.describe(self.autopilot[0], self.custom_mode[0])
        return f"{mode}{' armed' if self.armed[0] else ''}"

    # ====================================================================================================
    # sending
    def _send_vehicle(self, sysid: int, msg) -> None:
        self.outbox.to_vehicle(sysid, self.outbox.pack(msg))

    def _send_gcs(self, msg) -> None:
        self.outbox.to_gcs(self.outbox.pack(msg))

    def event(self, severity: int, text: str) -> None:
        """An event: STATUSTEXT to the GCS, the log and :attr:`statustexts`."""
        self.counters.statustexts += 1
        t = self.t_s if self.t_s is not None else float("nan")
        ev = StatusText(t, severity, text)
        self.statustexts.append(ev)
        self._events.append(ev)
        log.log(logging.WARNING if severity <= mavlink.MAV_SEVERITY_WARNING else logging.INFO, "%s", text)
        self._send_gcs(statustext(severity, text))

    def command(self, sysid: int, command: int, params, what: str, *, urgent: bool = False) -> None:
        """A COMMAND_LONG, retried until ACKed (``urgent``: soon, as the formation's start commands are)."""
        msg = self.commands.add(sysid, command, params, what, self._done_T, urgent=urgent)
        self.counters.commands_sent += 1
        self._send_vehicle(sysid, msg)

    def request_sample_interval(self) -> None:
        """Ask every vehicle for LOCAL_POSITION_NED every T (the scenario's sample period) on this link, as
        MAVSDK's ``set_rate_position`` does: PX4 streams it at 30 Hz on an onboard link by default, and a fleet
        may run at another ``--rate-hz``; a tick without a sample set runs blind (dead-reckoned). Sent once per
        discovery and once at the start, not retried: an autopilot that refuses is met by the start's check of
        the rate that actually arrives (:meth:`RunPhase._check_sample_rate`)."""
        for sysid in range(1, self.v + 1):
            self._send_vehicle(sysid, mavlink.MAVLink_command_long_message(
                sysid, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, float(mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED),
                float(self.dt_ms * 1000), 0.0, 0.0, 0.0, 0.0, 0.0))

    def arm(self, sysid: int, *, urgent: bool = False) -> None:
        self.command(sysid, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, [1.0], "ARM", urgent=urgent)

    def set_mode(self, sysid: int, name: str, *, urgent: bool = False) -> None:
        main, sub = autopilots.set_mode_params(self.autopilot[sysid - 1], name)
        self.command(sysid, mavlink.MAV_CMD_DO_SET_MODE,
                     [float(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), main, sub], name, urgent=urgent)

    def _retry_commands(self, sysid: int, T: int) -> None:
        resend, failed = self.commands.due(sysid, T)
        for pc in failed:
            self.event(mavlink.MAV_SEVERITY_ERROR, f"sysid {sysid}: {pc.what} failed after {pc.attempts} attempts")
        for msg in resend:
            self.counters.commands_sent += 1
            self._send_vehicle(sysid, msg)

    def hold_followers(self, why: str, which=None) -> None:
        self.event(mavlink.MAV_SEVERITY_CRITICAL, why)
        for i in range(self.n) if which is None else which:
            if self.fstate[i] not in (FState.LOST, FState.OUT):       # an out follower is the operator's
                self.set_mode(i + 2, "LOITER")

    def _report_signing(self) -> None:
        """The signing refusals, if they changed since the last report (called at 1 Hz and on close)."""
        if self.verifier is not None and self.verifier.refused_total() != self._sig_reported:
            self._sig_reported = self.verifier.refused_total()
            c = self.counters
            self.event(mavlink.MAV_SEVERITY_WARNING, f"signing refused (unsigned/badsig/replay/stale): {c.refused_unsigned}/"
                       f"{c.refused_bad_signature}/{c.refused_replay}/{c.refused_stale}")

    def _heartbeat(self, now_s: float) -> None:
        self._send_gcs(self._hb)
        if self.phase is Phase.RUN and self.core is not None:
            T = (self._last_tick_T or 0) & 0xFFFFFFFF
            f = self.core.funnels
            self._send_gcs(mavlink.MAVLink_named_value_int_message(T, b"mf_guard", len(f.guard_events)))
            self._send_gcs(mavlink.MAVLink_named_value_int_message(T, b"mf_reinit", len(f.violations)))
        self._report_signing()
        silent = now_s - self._last_rx_s if self._last_rx_s is not None else 0.0
        if silent > self._silence_next_s and self.phase in (Phase.RUN, Phase.HOLD):
            again = self._silence_next_s > SILENCE_WARNING_S
            self.event(mavlink.MAV_SEVERITY_CRITICAL, f"no telemetry for {silent:.0f} s (wall)" + (
                ": still waiting for the fleet (the formation's clock is stopped; SIGTERM or Ctrl-C stops)"
                if again else ""))
            self._silence_next_s = silent + SILENCE_REPEAT_S
        elif silent < SILENCE_WARNING_S:
            self._silence_next_s = SILENCE_WARNING_S

    def _tick_pending(self) -> None:
        missing = self.table.missing
        T = self.table.close_set()
        self._deadline_s = self._deadline_T = None
        if T is None or T <= self._done_T:
            return
        if missing > 0:
            self.counters.incomplete_sets += 1          # ticked on the deadline or on a later sample
        self._done_T = T
        try:
            self._tick(T)
        except Exception:  # noqa: BLE001 - nothing may crash the loop; counted and reported
            self.counters.errors += 1
            n_err = self.counters.errors
            if n_err <= 3 or n_err % 1000 == 0:           # logged, but never once per packet
                log.exception("supervisor tick at time_boot_ms %d failed (error %d)", T, n_err)
            if self.counters.errors in (1, 10, 100):
                self.event(mavlink.MAV_SEVERITY_ERROR, f"supervisor error #{self.counters.errors} (see log)")
        self.outbox.flush_gcs()

    # ====================================================================================================
    # the tick (telemetry time)
    def _tick(self, T: int) -> None:
        self.counters.ticks += 1
        if self.aborted is not None or self.finished:     # abort(), or --duration reached: nothing more is ticked
            return                          # (a lockstep fleet's next sample came before the shell stopped: the
                                            # run's log ended 0.02 s after --duration, a fault at its end "missed")
        phase = self.phase
        if phase is Phase.DISCOVER:
            if self.hb_seen.all():
                if self.wrong_autopilot():
                    return
                self.takeover = bool(self.armed[0])
                self._events.append(Discovered(self.takeover))
                self.phase = Phase.WARMUP
                self._warm_start = T
                kind = "take-over of a fleet in flight" if self.takeover else "fleet on the ground (disarmed)"
                self.event(mavlink.MAV_SEVERITY_INFO, f"{self.v} vehicles found: {kind}")
                self.request_sample_interval()
            self._warm(T)        # the OFFBOARD stream starts with the first samples heard
            return
        if phase is Phase.WARMUP:
            # a start needs every vehicle heard within START_SLACK_STEPS (a lossy, jittery link rarely delivers a
            # complete set on time: waiting for one delayed the start by up to 18 s at 10 % loss)
            if (T - self._warm_start >= self.options.warmup_s * 1000
                    and self._complete(T, START_SLACK_STEPS * self.dt_ms)):
                self._start(T)
            else:
                self._warm(T)
            return
        if phase is Phase.HOLD:
            if self.table.last_tb[0] == T and self.armed[0]:     # heard, and flying (not disarmed by a GCS)
                self.event(mavlink.MAV_SEVERITY_NOTICE, "leader back: restarting the formation")
                self.phase = Phase.WARMUP
                self.takeover = True
                self._warm_start = T
                self._warm(T)
            elif self.duration_s is not None and self.T_r is not None and \
                    (T - self.T_r) / 1000.0 >= self.duration_s - 1e-9:
                self._events.append(Finished((T - self.T_r) / 1000.0))   # the clock ran on: --duration ends it
                self.finished = True
            return
        self._formation_tick(T)

    def _warm(self, T: int) -> None:
        """Answer the sample with a zero setpoint for every follower heard (the OFFBOARD stream)."""
        lt = self.table.last_tb
        out = self.outbox
        if self.adapter is not None:
            self._warm_output(T)
            return
        for i in range(self.n):
            if lt[i + 1] >= 0:
                self._retry_commands(i + 2, T)
                data = out.framer.setpoint(i + 2, T, 0.0, 0.0, 0.0)
                out.log(data)
                self.counters.setpoints_sent += 1
                out.to_vehicle(i + 2, data)
