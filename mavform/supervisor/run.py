"""The RUN phase of the supervisor machine: the formation's start, its tick and its setpoints, in telemetry time.
Pure; mixed into :class:`~mavform.supervisor.machine.SupervisorMachine` (whose attributes it uses) so that the
machine's file reads as its interface and its phases, and this one as what one formation tick does:

1. Ξ of every vehicle at T, fresh or dead-reckoned (:meth:`SampleTable.carry`);
2. the applied-command echoes and the followers still on the launch rail decide what the core may measure;
3. one :meth:`FormationCore.tick` for all followers (vectorised);
4. one datagram per follower: its pending commands, then its setpoint; then the GCS packets and the link checks.
"""

from __future__ import annotations

import numpy as np

from mavform.adapters.base import FollowerStates
from mavform.core.formation import FormationCore
from mavform.frames import enu_to_ned, ned_to_enu
from mavform.link.codec import mavlink
from mavform.supervisor import followers
from mavform.supervisor.echoes import EchoWatch, same
from mavform.supervisor.samples import propagate_samples
from mavform.supervisor.saturation import SaturationWatch
from mavform.supervisor.tlog import FAULT_STATE_PARAMS, WIND_BOUND_PARAM, WIND_SEED_PARAM
from mavform.supervisor.state import Finished, FormationStarted, FState, Phase

# the states as plain ints for the per-tick array comparisons (an IntEnum member is looked up through
# EnumType.__getattr__ and converted by numpy every time; the same booleans)
_ACTIVE, _LOST, _JOIN, _OUT = (int(s) for s in (FState.ACTIVE, FState.LOST, FState.JOIN, FState.OUT))

LATE_RELEASE_JOIN_STEPS = 5        # a follower released this many samples after T_r or later may have to join
RATE_CHECK_TICKS = 50              # sample sets after the start over which the telemetry rate is judged


class RunPhase:
    """The RUN-phase methods of :class:`~mavform.supervisor.machine.SupervisorMachine`."""

    def _start(self, T: int) -> None:
        """Sample set T is the formation's t = 0: arm / switch modes and send the first commands."""
        if self.extra_vehicles and self.formations == 0:
            extra = sorted(self.extra_vehicles)
            self.event(mavlink.MAV_SEVERITY_WARNING,
                       f"{len(extra)} more vehicle(s) heard (sysid {extra[0]}..{extra[-1]}) than the scenario's "
                       f"{self.v} vehicles: not flown (supervise --followers {extra[-1] - 1} flies a fleet that large)")
        self.core = FormationCore(self.scn, self.gains, self.variant, realisable=self.realisable)
        self.T_r = T
        self._last_tick_T = None
        self.echoes = EchoWatch(self.n, self.scn.dt_s)            # the echoes' verdicts (late, clamped, not ours)
        self.saturation = SaturationWatch(self.n, self.scn.dt_s)  # followers the law cannot hold
        self._rate_check = [0, 0]                     # sample sets ticked, blind ticks between them
        self.formations += 1
        self.phase = Phase.RUN
        self.leader_armed_seen = False
        self.fstate[:] = FState.ACTIVE
        self.engaged[:] = False
        self.admitted_T[:] = T
        self.waiting_path[:] = False
        self._unreleased = ~self.armed[1:]            # on the launch rail until a HEARTBEAT says armed
        if self.estimator is not None:
            self.estimator.reset(T, self._unreleased)
        lost = self.table.last_tb[1:] < T - self.options.lost_timeout_s * 1000
        self.request_sample_interval()
        self._request_params(lost, (WIND_SEED_PARAM, WIND_BOUND_PARAM) + (FAULT_STATE_PARAMS if self.takeover else ()))
        self._send_gcs(mavlink.MAVLink_named_value_int_message(T & 0xFFFFFFFF, b"mf_t0", T))
        self.publisher.funnel_spec(self.outbox, self.core.funnels.spec)
        # the estimator's lag in samples: mf_state's estimator fields (f̂, ‖z‖, trigger, detected) are of that
        # many samples earlier (read_runlog shifts them back)
        self._send_gcs(mavlink.MAVLink_named_value_int_message(
            T & 0xFFFFFFFF, b"mf_lag", self.estimator.lag if self.estimator is not None else 0))
        self.armed_by_us = not self.takeover
        self._send_gcs(mavlink.MAVLink_named_value_int_message(T & 0xFFFFFFFF, b"mf_armed",
                                                               int(self.armed_by_us)))
        if not self.takeover:
            self.arm(1, urgent=True)
            self.set_mode(1, "MISSION", urgent=True)
        self._pre_commands = {}
        for i in range(self.n):
            if lost[i]:
                continue
            cmds = []
            if not self.armed[i + 1] or not self.takeover:
                cmds.append("arm")
            cmds.append("offboard")
            self._pre_commands[i] = cmds
        self._events.append(FormationStarted(T, self.takeover))
        self.event(mavlink.MAV_SEVERITY_INFO,
                   f"formation start at {T} ms ({'take-over' if self.takeover else 'armed'})")
        xi = self.table.latest_enu()                  # the samples of T: who is outside the funnel start joins
        h0 = xi[1:] - xi[0] - self.core.offsets
        join = self.core.needs_join(h0) & ~lost
        if join.any():
            for i in np.flatnonzero(join).tolist():
                followers.start_join(self, i, T, h0[i])
            followers.apply_graph(self, T)
        self._formation_tick(T)
        self._pre_commands = {}
        if lost.any():
            for i in np.flatnonzero(lost):
                self.fstate[i] = FState.LOST
            followers.apply_graph(self, T)

    def _request_params(self, lost: np.ndarray, names: tuple[str, ...]) -> None:
        """Ask every follower heard for these parameters at the start; the answers are logged, and read by
        read_runlog (docs/supervisor.md "tlog and metrics"). Every start: SIM_DIST_SEED, the SITL's wind seed, so
        that the true wind is replayed only for a fleet of this scenario's seed; SIM_DIST_MAX, checked against
        the scenario's d̄ as it arrives (:meth:`FleetEvents.wind_bound`). A take-over's: the fault
        parameters (SIM_FLT_*: non-zero while a fault acts, SIM_FLT_START its onset in the vehicle's flight time,
        the clock of its scheduled faults), the faults acting at t = 0. An autopilot without them does not
        answer, and nothing is checked."""
        for i in np.flatnonzero(~lost).tolist():
            for name in names:
                self._send_vehicle(i + 2, mavlink.MAVLink_param_request_read_message(i + 2, 1, name.encode(), -1))

    def _follower_commands(self, i: int) -> None:
        for c in self._pre_commands.get(i, ()):
            if c == "arm":
                self.arm(i + 2, urgent=True)
            else:
                self.set_mode(i + 2, "OFFBOARD", urgent=True)

    def _formation_tick(self, T: int) -> None:
        dt_ms = self.dt_ms
        if self._last_tick_T is not None and T - self._last_tick_T > 1.5 * dt_ms:
            missed = int(round((T - self._last_tick_T) / dt_ms)) - 1
            if missed > self.options.max_catch_up_ticks:
                self.event(mavlink.MAV_SEVERITY_CRITICAL, f"telemetry gap of {missed} samples: restarting")
                self.phase, self.takeover, self._warm_start = Phase.WARMUP, True, T
                self._warm(T)
                return
            self._rate_check[1] += missed
            for _ in range(missed):
                self.counters.dropped_ticks += 1
                T_blind = self._last_tick_T + dt_ms
                self._tick_events(T_blind, self._core_tick(T_blind, blind=True))
                self._publish_funnel_changes(T_blind)
        self._rate_check[0] += 1
        if self._rate_check[0] == RATE_CHECK_TICKS:
            self._check_sample_rate(T)
        res = self._core_tick(T, blind=False)
        self.table.accel_enu[1:] = np.where(self._flown[:, None], res.u + (self.f_hat_control if self.estimator is not None
                                                                    else 0.0), 0.0)
        self._send_setpoints(T, enu_to_ned(res.u))
        self._after_tick(T, res)

    def _check_sample_rate(self, T: int) -> None:
        """Once, :data:`RATE_CHECK_TICKS` sample sets after the start: say so if sets arrive slower than T (a
        vehicle that kept its own LOCAL_POSITION_NED rate, or a fleet stepping at another period). The ticks
        between them then run blind, and the gains and the detector's threshold, designed for T, no longer
        describe the loop."""
        seen, blind = self._rate_check
        if blind * 4 < seen:
            return
        period_ms = (T - self.T_r) / max(seen - 1, 1)
        hz = 1000.0 / self.dt_ms
        self.event(mavlink.MAV_SEVERITY_WARNING,
                   f"telemetry every {period_ms:.0f} ms, not every {self.dt_ms} ms (the scenario's T): {blind} of "
                   f"the first {seen + blind} ticks ran blind; the gains and the detector assume T. Stream "
                   f"LOCAL_POSITION_NED at {hz:g} Hz (mavform-sitl --rate-hz {hz:g}) or fly a scenario with "
                   f"dt_s = {period_ms / 1000:g}")

    def _send_setpoints(self, T: int, u_ned: np.ndarray) -> None:
        """The leader's pending commands first (lockstep: before any follower's setpoint), then per follower one
        datagram: its commands, then its setpoint (ACTIVE, JOIN: the command; OUT: zero, the stream that lets the
        operator switch it back to OFFBOARD)."""
        fs = self.fstate
        out_ = fs == _OUT
        sending = (fs == _ACTIVE) | (fs == _JOIN) | out_
        u = np.where(out_[:, None], 0.0, u_ned) if out_.any() else u_ned
        out = self.outbox
        framer = out.framer
        packets = []
        adapter = self.adapter
        if adapter is not None:              # an attitude / slew output (mavform.adapters): its packets per row
            by_row = self._encode(u, T, sending)
            self.counters.saturated_ticks += int(np.count_nonzero(adapter.report.saturated & sending & ~out_))
        else:
            u = u.tolist()
        out.begin_batch()
        try:
            self._retry_commands(1, T)
            held = out.held(1)
            if held:
                out.send_with(1, held, b"")
            with_cmds = bool(self.commands) or bool(self._pre_commands)
            for i in np.flatnonzero(sending).tolist():
                sysid = i + 2
                held = None
                if with_cmds:
                    self._follower_commands(i)
                    self._retry_commands(sysid, T)
                    held = out.held(sysid)
                if adapter is None:
                    ax, ay, az = u[i]
                    sp = framer.setpoint(sysid, T, ax, ay, az)
                    packets.append(sp)
                else:
                    mine = by_row.get(i, ())
                    packets.extend(mine)
                    sp = b"".join(mine)
                out.send_with(sysid, held, sp)
        finally:
            out.end_batch()
        self.counters.setpoints_sent += len(packets)
        out.log_many(packets)

    def _warm_output(self, T: int) -> None:
        """WARMUP with an attitude / slew output: its packets for level, unaccelerated flight to every follower
        heard (PX4's OFFBOARD needs the stream before the switch, as with ``accel``'s zero setpoints)."""
        heard = self.table.last_tb[1:] >= 0
        xn = self.table.xi_ned[1:]
        vel = np.where(heard[:, None], xn[:, 3:], [15.0, 0.0, 0.0])      # rows never heard: not sent
        state = FollowerStates(np.arange(2, self.n + 2), xn[:, :3], vel)
        by_row = self._by_row(np.zeros((self.n, 3)), state, T, heard)
        out = self.outbox
        for i in np.flatnonzero(heard).tolist():
            self._retry_commands(i + 2, T)
            mine = by_row.get(i, ())
            out.log_many(list(mine))
            self.counters.setpoints_sent += len(mine)
            if mine:
                out.to_vehicle(i + 2, b"".join(mine))

    def _encode(self, u_ned: np.ndarray, T: int, sending: np.ndarray) -> dict:
        """The output adapter's packets of the tick, by follower row (a follower's go in one datagram)."""
        xi = self._xi
        state = FollowerStates(np.arange(2, self.n + 2), enu_to_ned(xi[1:, :3]), enu_to_ned(xi[1:, 3:]),
                               slot_ned=enu_to_ned(xi[0, :3] + self.core.offsets[:, :3]))
        return self._by_row(u_ned, state, T, sending)

    def _by_row(self, u_ned: np.ndarray, state: FollowerStates, T: int, mask: np.ndarray) -> dict:
        by_row: dict = {}
        for i, data in self.adapter.encode(u_ned, state, T, mask=mask):
            by_row.setdefault(i, []).append(data)
        return by_row

    def _core_tick(self, T: int, *, blind: bool):
        core, table = self.core, self.table
        t = (T - self.T_r) / 1000.0
        prev_dr = table.dr
        xi = self._xi = table.carry(T)
        applied = None
        active = self._flown = (self.fstate == _ACTIVE) | (self.fstate == _JOIN)    # in the graph or joining
        if blind:
            fresh = np.zeros(self.n, dtype=bool)
            la = None
        else:
            fresh = (table.last_tb[1:] == T) & active
            self.counters.samples_missing += int(np.count_nonzero(active & ~fresh))
            for i, worse, frac in self.link_health.update(t, fresh, active):
                if worse:
                    self.counters.link_degraded += 1
                    self.event(mavlink.MAV_SEVERITY_WARNING,
                               f"UAV {i + 1}: link degraded ({frac:.0%} of samples late or lost)")
                else:
                    self.event(mavlink.MAV_SEVERITY_INFO, f"UAV {i + 1}: link recovered")
            if table.last_tb[0] != T:
                self.counters.leader_missing += 1
            la = table.leader_accel_enu(T)
            # the command each follower applied over the step that ended at T (its echo); the last command
            # computed where there is none (then the core sees no difference)
            if self._last_tick_T is not None:
                prev_u = self.echoes.history[0]           # the command computed at the last tick
                echo = (table.echo_tb[1:] == T) & active
                n_echo = int(np.count_nonzero(echo))
                self.counters.echoes_missing += int(np.count_nonzero(fresh & ~echo))
                if n_echo:
                    applied = prev_u.copy()
                    applied[echo] = ned_to_enu(table.echo_ned[1:][echo])
                    self.counters.echoes_used += n_echo
                    late = echo & ~same(applied, prev_u)
                    self.counters.echo_mismatch += int(np.count_nonzero(late))
                    if self.adapter is None:      # an attitude output's echo is what the attitude realised,
                        if self.lagged.any():         # as is the echo of an airframe with attitude loops
                            echo, late = echo & ~self.lagged, late & ~self.lagged
                        self.echoes.watch(self, t, applied, echo, late, xi[1:, 3:])
            if self._unreleased.any() and T != self.T_r:
                fresh = self._check_release(T, prev_dr, fresh)
        if la is not None:
            table.accel_enu[0] = la
        est = self.estimator
        if est is None:
            self._first_samples(T, xi, fresh)
            res = core.tick(t, xi[1:], xi[0], leader_accel=la, fresh=fresh, applied=applied)
        else:
            res = self._lagged_tick(T, t, xi, la, blind)
        self.echoes.push(res.u)
        self._last_tick_T = T
        self.last_result = res
        self.publisher.state(self.outbox, t, res, core.detector.detected, self.fstate == _ACTIVE)
        return res

    def _first_samples(self, T: int, xi: np.ndarray, fresh: np.ndarray) -> None:
        """A follower whose sample of T_r was lost starts the detector and the observer from its dead-reckoned
        state, which runs ahead of a vehicle frozen on its launch rail by v·dt ≈ 0.4 m (a false alarm at the
        next sample: 4 starts in 10 at 10 % telemetry loss); its rows restart at its first sample instead (as
        the lagged estimator's do)."""
        if T == self.T_r:
            self._awaiting_first = ~fresh
            return
        first = self._awaiting_first & fresh
        if first.any():
            for i in np.flatnonzero(first).tolist():
                self.core.readmit(i + 1, xi[1:])
            self._awaiting_first = self._awaiting_first & ~first

    def _lagged_tick(self, T: int, t: float, xi: np.ndarray, la, blind: bool):
        """The tick with the estimator ``lag`` samples behind (:mod:`mavform.supervisor.lagged`): the estimator
        step of the past sample first (its f̂ and fault state are what the law compensates with now), then the
        control from the present state."""
        est, core = self.estimator, self.core
        est.begin_tick(T, self._flown, xi[1:])        # (the launch rail: LaggedEstimator.release)
        detections, triggers, cleared = est.run(core, self.T_r)
        f_now = est.present_f_hat(core) if self.options.present_f_hat else None
        res = core.tick(t, xi[1:], xi[0], leader_accel=la, estimate=False, f_hat=f_now)
        self.f_hat_control = res.f_hat if f_now is None else f_now
        est.end_tick(T, res.u)
        res.detections, res.triggers, res.cleared = detections, triggers, list(cleared)
        c = self.counters
        c.inputs_chosen, c.estimator_resyncs = est.chosen, est.resyncs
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
            pred = propagate_samples(prev_dr, np.full(self.v, self.dt_ms / 1000.0), self.table.accel_enu)
            if self.estimator is None:
                for i in np.flatnonzero(released).tolist():
                    self.core.readmit(i + 1, pred[1:])
            self.counters.late_releases += int(np.count_nonzero(released))
        if self.estimator is not None:        # it judges from the sample the HEARTBEAT came with, not the tick
            for i in np.flatnonzero(released).tolist():
                self.estimator.release(i, int(self.hb_T[i + 1]))
        if released.any() and T - self.T_r > LATE_RELEASE_JOIN_STEPS * self.dt_ms:
            # an ARM lost on the link leaves a follower on the rail while the leader flies on: released far from
            # its slot, it joins first (as an admission does) instead of chasing it at the command cap
            h = prev_dr[1:] - prev_dr[0] - self.core.offsets
            late = released & (self.fstate == _ACTIVE) & self.core.needs_join(h)
            if late.any():
                for i in np.flatnonzero(late).tolist():
                    followers.start_join(self, i, T, h[i], " (released late)")
                followers.apply_graph(self, T)
        self._unreleased = frozen
        return fresh & ~frozen

    def _after_tick(self, T: int, res) -> None:
        t = (T - self.T_r) / 1000.0
        pub = self.publisher
        pub.summarise(res)
        self._tick_events(T, res, values=True)
        if self.echoes.clamped_out:
            self._take_out_clamped(T)
        beyond = self.saturation.update(self, res)
        if beyond:                      # out of the graph, still flown (to its slot, clear of the others)
            for i in beyond:
                followers.start_join(self, i, T, res.h[i], " (beyond its control authority)")
            followers.apply_graph(self, T)
            self.counters.saturated_out += len(beyond)
        followers.update(self, T)
        self._publish_funnel_changes(T)
        if self.duration_s is not None and t >= self.duration_s - 1e-9:
            self._events.append(Finished(t))
            self.finished = True

    def _take_out_clamped(self, T: int) -> None:
        """The followers the echoes found flying clamped commands (:mod:`mavform.supervisor.echoes`): out of the
        graph and held; back through the join when the operator switches them to OFFBOARD again."""
        rows, self.echoes.clamped_out = self.echoes.clamped_out, []
        for i in rows:
            if self.fstate[i] in (_ACTIVE, _JOIN):
                followers.leave(self, i, FState.OUT)
                self.held_out[i] = True
                self.counters.clamped_out += 1
                self.set_mode(i + 2, "LOITER")
        followers.apply_graph(self, T)

    def _tick_events(self, T: int, res, *, values: bool = False) -> None:
        """What a tick found, announced: detections, clearings, joins done. Also for a blind tick (a missed set
        integrated without samples), where the lagged estimator still measures past samples and a join can end:
        a join done there and not handed to :func:`followers.joined` left its follower neither joining nor in
        the graph, with a zero command, for good (a take-over over a jittery link)."""
        core = self.core
        pub = self.publisher
        for ev in res.detections:
            i = ev.uav - 1
            self.counters.detections += 1
            if not pub.detected_reported[i]:
                pub.detected_reported[i] = True
                self.event(mavlink.MAV_SEVERITY_WARNING,
                           f"UAV {ev.uav}: fault detected |z|={float(res.residual[i]):.2f} > "
                           f"gamma={core.detector.gamma:.2f}")
        if values:
            pub.values(self.outbox, T, self.counters.ticks)
        for ev in res.cleared:
            self.counters.clearings += 1
            pub.detected_reported[ev.uav - 1] = False
            self.event(mavlink.MAV_SEVERITY_NOTICE, f"UAV {ev.uav}: fault cleared |z|={ev.residual:.2f}")
        if res.joined:
            followers.joined(self, res.joined, T)

    def _publish_funnel_changes(self, T: int) -> None:
        """``mf_funnel`` for every funnel changed in the tick of T, once at its end: by the core step (a funnel
        reopened, frozen) and after it (a join done, an entry, a follower back). Each applies from the next tick
        (read_runlog). Published by the core step, the ones opened after it went out with the next tick's, were
        read one tick late, and the entry tick was counted against the old funnel: a false violation per join in
        the metrics (9 in a real-time take-over of 9 followers), never in the supervisor's own count."""
        self.publisher.funnels(self.outbox, (T - self.T_r) / 1000.0, self.core.funnels)
