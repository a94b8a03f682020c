"""What the supervisor machine receives: datagrams split and checked, samples, echoes, HEARTBEATs, ACKs, in
telemetry time only. Pure; mixed into :class:`~mavform.supervisor.machine.SupervisorMachine` (whose attributes it
uses), so that the machine's file reads as its interface and its phases, and this one as what an input does.

The two 50 Hz messages (LOCAL_POSITION_NED, POSITION_TARGET_LOCAL_NED) are unpacked with ``struct``
(:mod:`mavform.link.wire`), the rest by pymavlink. With a signing key, only packets that verify are used.
"""

from __future__ import annotations

import logging

import numpy as np

from mavform.link import wire
from mavform.link.codec import MavCodec, mavlink
from mavform.link.ports import Address
from mavform.link.signing import ALWAYS_EXEMPT, Reason
from mavform.supervisor.state import FState, Phase
from mavform.supervisor.tlog import WIND_BOUND_PARAM

log = logging.getLogger("mavform.supervisor.machine")     # one logger for the machine

#: a sample this much older than the vehicle's latest (ms) counts toward a restart of it, and this many of them in
#: a row (each newer than the one before) are one: late packets are a few hundred ms old, not seconds
RESTART_BACK_MS = 3000
RESTART_SAMPLES = 10
#: how a vehicle of mavform's SITL says it does not fly the attitude output (sitl/vehicle_attitude.py: the ideal
#: airframe, a point mass that takes accelerations, has no attitude loop)
OUTPUT_REFUSED = "SET_ATTITUDE_TARGET refused: the ideal airframe"
#: how it says it flies acceleration setpoints through attitude loops (sitl.vehicle.ACCEL_LAGGED_TEXT: the
#: realistic and JSBSim airframes), where the paper's law, designed for the point mass, diverges
ACCEL_LAGGED = "accel setpoints flown through the attitude loops"
#: decoded by pymavlink: HEARTBEAT, COMMAND_ACK, STATUSTEXT, PARAM_VALUE (answers and changes; rare), and -1 (not
#: MAVLink 2: MAVLink 1, garbage)
SLOW_MSGIDS = frozenset({-1, mavlink.MAVLINK_MSG_ID_HEARTBEAT, mavlink.MAVLINK_MSG_ID_COMMAND_ACK,
                         mavlink.MAVLINK_MSG_ID_STATUSTEXT, mavlink.MAVLINK_MSG_ID_PARAM_VALUE})
ROUTE_CONFIRM = 3                  # accepted samples from a new address before a vehicle's route moves there
ROUTE_SILENT_S = 0.5               # ... and only once its route has sent no accepted sample for this long (wall)


class Receiving:
    """The receiving methods of :class:`~mavform.supervisor.machine.SupervisorMachine`."""

    def _on_datagram(self, data: bytes, addr: Address, via: int) -> list[int]:
        """The two 50 Hz messages are unpacked with ``struct`` (:mod:`mavform.link.wire`), the rest by pymavlink.
        Returns the vehicles whose sample it carried."""
        packets, bad = wire.split(data)
        self._rx_from = (via, addr)                 # for what only a vehicle's own route may do (_restart_evidence)
        if bad:
            self.counters.bad_packets += bad
        if self.verifier is not None:
            packets = self._verified(packets)
        out = self.outbox
        out.log_many([p[3] for p in packets if p[0] >= 0])
        v = self.v
        slow = None
        sampled = []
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
            if msgid == wire.ID_LOCAL_POSITION_NED:
                if self._foreign_sample(src, via, addr):
                    continue
                if self._on_sample(src - 1, wire.unpack(wire.LOCAL_POSITION, payload)):
                    sampled.append(src - 1)
                    self._learn(src, via, addr)
            elif self._from_route(src, via, addr):
                self._on_target(src - 1, wire.unpack(wire.POSITION_TARGET, payload))
        if slow is not None:
            self._on_slow(b"".join(slow), via, addr, logged=all(p[0] >= 0 for p in packets))
        return sampled

    _REFUSED = {Reason.UNSIGNED: "refused_unsigned", Reason.BAD_SIGNATURE: "refused_bad_signature",
                Reason.REPLAY: "refused_replay", Reason.STALE: "refused_stale"}

    def _verified(self, packets: list) -> list:
        """The packets with a good, fresh signature (or exempt: RADIO_STATUS / RADIO); the others counted."""
        check, c = self.verifier.check, self.counters
        good = []
        for p in packets:
            why = check(p[3], p[0], ALWAYS_EXEMPT)
            if why is None:
                good.append(p)
            else:
                name = self._REFUSED[why]
                setattr(c, name, getattr(c, name) + 1)
        return good

    def _on_slow(self, data: bytes, via: int, addr: Address, *, logged: bool) -> None:
        decoder = self._decoders.get(via)
        if decoder is None:
            decoder = self._decoders[via] = MavCodec(self.options.sysid, self.options.compid)
        msgs = decoder.decode(data)
        if not logged:
            self.outbox.log_many([m.get_msgbuf() for m in msgs])
        v = self.v
        for msg in msgs:
            src = msg.get_srcSystem()
            if not 1 <= src <= v:
                self.counters.unknown_sysid += 1
                if msg.get_type() == "HEARTBEAT" and src == self.options.sysid:
                    self._another_supervisor(addr)
                elif (msg.get_type() == "HEARTBEAT"
                        and msg.type not in (mavlink.MAV_TYPE_GCS, mavlink.MAV_TYPE_ONBOARD_CONTROLLER)):
                    self.extra_vehicles.add(src)        # a vehicle the scenario does not have (said at the start)
                continue
            mtype = msg.get_type()
            k = src - 1
            if mtype != "LOCAL_POSITION_NED" and not self._from_route(src, via, addr):
                continue
            if (mtype == "HEARTBEAT" and self.verifier is None and self.aborted is None
                    and msg.get_msgbuf()[0] == mavlink.PROTOCOL_MARKER_V2
                    and msg.get_msgbuf()[2] & mavlink.MAVLINK_IFLAG_SIGNED):
                self.signed_fleet(src)
            if mtype == "HEARTBEAT":
                self._on_heartbeat(k, msg)
            elif mtype == "COMMAND_ACK":
                self._on_ack(src, msg)
            elif mtype == "STATUSTEXT":
                text = self._texts.add(src, getattr(msg, "id", 0), getattr(msg, "chunk_seq", 0), msg.text)
                if text is None:                         # a chunk of a longer text (mavform.link.textchunks)
                    continue
                log.info("sysid %d: %s", src, text)
                if src >= 2 and self.adapter is not None and text.startswith(OUTPUT_REFUSED):
                    self.output_refused(k, text)
                elif src >= 2 and self.adapter is None and text.startswith(ACCEL_LAGGED):
                    self.accel_lagged(k)
            elif mtype == "LOCAL_POSITION_NED":          # MAVLink 1 from some other autopilot
                if self._foreign_sample(src, via, addr):
                    continue
                if self._on_sample(k, (msg.time_boot_ms, msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz)):
                    self._learn(src, via, addr)
            elif mtype == "PARAM_VALUE":
                if (src >= 2 and msg.param_id == WIND_BOUND_PARAM and msg.param_type == mavlink.MAV_PARAM_TYPE_REAL32
                        and msg.param_value == msg.param_value):     # not NaN
                    self.wind_bound(k, float(msg.param_value))
            elif mtype == "POSITION_TARGET_LOCAL_NED":
                self._on_target(k, (msg.time_boot_ms, msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz, msg.afx,
                                    msg.afy, msg.afz, msg.yaw, msg.yaw_rate, msg.type_mask, msg.coordinate_frame))

    def _another_supervisor(self, addr: Address) -> None:
        """A HEARTBEAT with our own sysid: another supervisor is on this link (this one listening on a GCS port a
        flying supervisor's telemetry reaches). Both would command the followers, and the second's stop would
        loiter the first's formation: said once, at WARNING (a probe had a second `supervise` on the GCS port
        take the fleet over as "a fleet in flight", without a word)."""
        if self._other_supervisor_at is None:
            self._other_supervisor_at = addr
            self.event(mavlink.MAV_SEVERITY_WARNING,
                       f"another supervisor (sysid {self.options.sysid}, from {addr[0]}:{addr[1]}) is on this link: "
                       f"two supervisors would command the same followers; stop one (or give this one "
                       f"--sysid and the fleet's supervisor link)")

    def _foreign_sample(self, sysid: int, via: int, addr: Address) -> bool:
        """Whether a sample of ``sysid`` comes from another address than its route while the route streams (an
        accepted sample from it within :data:`ROUTE_SILENT_S` of wall time): then it is not taken, only counted,
        and the first is said (a probe on an unsigned link: a forger's samples at 200 Hz moved a follower's route
        and took its setpoints, all four detectors fired; two samples an hour ahead ended the run). A route that
        has gone quiet (a fleet restarted on another port, a NAT rebinding) moves after :data:`ROUTE_CONFIRM`
        samples from the new address, as before. Signing refuses forged samples outright (docs/security.md)."""
        route = self.outbox.routes.get(sysid)
        if route is None or route == (via, addr) or self._last_rx_s - self.sample_rx_s[sysid - 1] > ROUTE_SILENT_S:
            return False
        self.counters.foreign_source += 1
        if sysid not in self._two_sources:
            self._two_sources.add(sysid)
            self.event(mavlink.MAV_SEVERITY_WARNING,
                       f"sysid {sysid} heard from two addresses ({route[1][0]}:{route[1][1]}, its samples' route, and "
                       f"{addr[0]}:{addr[1]}): the second's samples are ignored while the first streams (a second "
                       f"fleet, or a forger: sign the link, docs/security.md)")
        return True

    def _from_route(self, sysid: int, via: int, addr: Address) -> bool:
        """Whether a HEARTBEAT, an ACK or an echo of ``sysid`` comes from where its samples come from (any address
        until a route is known). Samples themselves are judged on their values and times, and move the route only
        after ROUTE_CONFIRM of them; everything else from another address is counted and ignored, so one packet
        naming a follower cannot take it out of the formation or change what it is said to have flown."""
        route = self.outbox.routes.get(sysid)
        if route is None or route == (via, addr):
            return True
        self.counters.foreign_source += 1
        return False

    def _learn(self, sysid: int, via: int, addr: Address) -> None:
        """A vehicle's route is where its accepted samples come from; it moves to a new address only after
        :data:`ROUTE_CONFIRM` accepted samples from there (a restart on a new port, a NAT rebinding), never on one
        packet that names its sysid."""
        route = self.outbox.routes.get(sysid)
        if route is None:
            self.outbox.learn(sysid, via, addr)
            return
        if route == (via, addr):
            self._route_candidate.pop(sysid, None)
            return
        cand = self._route_candidate.get(sysid)
        count = cand[2] + 1 if cand is not None and cand[:2] == (via, addr) else 1
        if count >= ROUTE_CONFIRM:
            self._route_candidate.pop(sysid, None)
            self.outbox.learn(sysid, via, addr)
            self.counters.routes_moved += 1
        else:
            self._route_candidate[sysid] = (via, addr, count)

    def _on_heartbeat(self, k: int, msg) -> None:
        if msg.type in (mavlink.MAV_TYPE_GCS, mavlink.MAV_TYPE_ONBOARD_CONTROLLER):
            return
        self.hb_seen[k] = True
        self.hb_T[k] = self.table.last_tb[k]
        self.armed[k] = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
        self.custom_mode[k] = int(msg.custom_mode)
        self.autopilot[k] = int(msg.autopilot)

    def _on_ack(self, sysid: int, msg) -> None:
        pc = self.commands.acked(sysid, msg.command, msg.result, self._done_T)
        if pc is None:
            return
        self.counters.commands_refused += 1
        result = mavlink.enums["MAV_RESULT"].get(msg.result)
        self.event(mavlink.MAV_SEVERITY_WARNING, f"sysid {sysid}: {pc.what} refused "
                   f"({result.name.replace('MAV_RESULT_', '') if result else msg.result}), retrying")

    def _on_sample(self, k: int, vals: tuple) -> bool:
        """LOCAL_POSITION_NED ``vals`` = (time_boot_ms, x, y, z, vx, vy, vz) NED of vehicle k; True if taken."""
        table = self.table
        if k in self.restarted:                 # its clock is not the fleet's any more (_restart_evidence)
            self.counters.samples_dropped += 1
            return False
        why = table.refusal(k, vals, self.future_tol_ms)
        est = self.estimator
        if why is not None:
            c = self.counters
            if why == "dropped" and vals[0] < table.last_tb[k] - RESTART_BACK_MS:
                self._restart_evidence(k, int(vals[0]))
            if why == "dropped":
                if est is not None and vals[0] < table.last_tb[k] and self.phase is Phase.RUN:
                    before = est.late_samples
                    est.add_sample(k, vals, late=True, last_ned=table.xi_ned[k], last_tb=int(table.last_tb[k]))
                    if est.late_samples > before:
                        c.samples_late += 1
                        return False
                c.samples_dropped += 1
            elif why == "time":
                c.samples_future += 1
            else:
                c.samples_invalid += 1
            return False
        tb = vals[0]
        if tb > self._done_T:
            pending = table.pending_T
            if pending is None:
                self._open_set(tb)
            elif tb > pending:
                self._tick_pending()            # the set of the earlier T is incomplete: tick it now
                self._open_set(tb)
        self.counters.samples += 1
        table.add_sample(k, vals)
        if est is not None and self.phase is Phase.RUN:
            est.add_sample(k, vals, late=False, last_ned=None, last_tb=-1)
        return True

    def _restart_evidence(self, k: int, tb: int) -> None:
        """A sample far older than vehicle k's latest. One is a replay or a stray packet; a run of
        :data:`RESTART_SAMPLES` of them, each newer than the one before, is a vehicle that restarted (its
        time_boot_ms begins again at 0: a fleet restarted under the supervisor, an autopilot reboot), if they come
        from the vehicle's route (one sender elsewhere naming it cannot end the formation). Its samples
        were dropped as old until the new clock passed the old one, and then read as a jump of every state (a
        trial: 19 s blind, then 3 false alarms and 139 funnel violations)."""
        route = self.outbox.routes.get(k + 1)
        if route is not None and route != self._rx_from:     # not from where its samples come: a stray, counted
            return
        run, last = self._restart_run[k]
        run = run + 1 if tb > last else 1
        self._restart_run[k] = (run, tb)
        if run >= RESTART_SAMPLES:
            self.vehicle_restarted(k, int(self.table.last_tb[k]), tb)

    def _on_target(self, k: int, vals: tuple) -> None:
        """POSITION_TARGET_LOCAL_NED of vehicle k (an acceleration target; others are ignored)."""
        if not vals[12] & wire.ACCEL_IGNORED:
            self.table.add_target(k, vals[0], vals[7:10])
            if self.estimator is not None and k > 0 and self.phase is Phase.RUN:
                self.estimator.add_echo(k, vals[0], vals[7:10])

    def _open_set(self, T: int) -> None:
        """Sample set T opens: it waits for the leader unless HOLD, every follower not lost, and the leader's
        target once it has been seen in RUN."""
        self.table.open_set(T, wait_leader=self.phase is not Phase.HOLD,
                            wait_followers=self.fstate != FState.LOST, wait_target=self.phase is Phase.RUN)

    def _complete(self, T: int, slack_ms: int = 0) -> bool:
        """Whether every vehicle the set waits for has a sample of T (or of at most ``slack_ms`` before it)."""
        lt, table = self.table.last_tb, self.table
        T_min = T - slack_ms
        if self.phase is not Phase.HOLD and lt[0] < T_min:
            return False
        if self.phase is Phase.RUN and 0 <= table.echo_tb[0] < T_min:
            return False
        waiting = self.fstate != FState.LOST
        return bool(np.all(lt[1:][waiting] >= T_min))
