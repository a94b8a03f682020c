"""Everything the supervisor sends, as data: framed packets, the route to each vehicle, per-vehicle batching, GCS
bundling, the tlog feed, and commands with their retries and ACKs in telemetry time. Pure.

Routes. A vehicle's address is *learned* from the packets it sends, so the supervisor replies to where the vehicle
really is (NAT, another host, an ephemeral port), whatever the port plan says; ``via`` is the local supervisor
endpoint it was heard on, so the reply leaves from the port the vehicle sends to.

Batching. While a tick's setpoints go out, a vehicle's commands are held and sent in the same datagram as, and
before, its setpoint (one datagram per vehicle; lockstep relies on the order). Per-tick GCS packets (``mf_state``,
NAMED_VALUE_FLOAT) are bundled into datagrams of at most :data:`GCS_DATAGRAM_BYTES` after the setpoints.
"""

from __future__ import annotations

from dataclasses import dataclass

from mavform.link import wire
from mavform.link.codec import mavlink
from mavform.link.ports import Address
from mavform.supervisor.state import GCS_LINK, Datagram

GCS_DATAGRAM_BYTES = 1400          # per-tick GCS packets are bundled into datagrams of at most this size
CMD_RETRIES = 5
CMD_RETRY_AFTER_REFUSAL_MS = 300
CMD_ACK_TIMEOUT_MS = 1000
#: the formation's start commands (ARM, MISSION / OFFBOARD at T_r) are sent again every sample (20 ms at 50 Hz),
#: :data:`START_CMD_FAST_ATTEMPTS` times, before the usual timeout applies: a vehicle whose ARM was lost stays frozen
#: on its launch rail while the others fly, and a leader frozen for a 1 s retry is a 20 m error for every follower.
#: A duplicate is harmless (an ARM of an armed vehicle, a mode it is already in: both ACCEPTED, nothing changes).
START_CMD_RESEND_MS = 20
START_CMD_FAST_ATTEMPTS = 8


class Outbox:
    """Framed packets queued for sending (:meth:`take`) and for the tlog (:meth:`take_log`), in wire order."""

    def __init__(self, sysid: int, compid: int, gcs_addr: Address, signer=None):
        #: every packet framed here is signed when given a signer (mavform.link.signing.SigningState)
        self.framer = wire.Framer(sysid, compid, signer)
        self.gcs_addr = gcs_addr
        self.routes: dict[int, tuple[int, Address]] = {}      # sysid -> (via, address)
        self.routes_moved = 0
        self.logging = True              # whether packets are kept for the tlog
        self._out: list[Datagram] = []
        self._log: list[bytes] = []
        self._batch: dict[int, list[bytes]] | None = None
        self._gcs: list[bytes] = []
        #: the edge's send-now, ``sink(data, addr, via, sysid)``, or None (everything is queued for :meth:`take`).
        #: With a sink, a tick's vehicle datagrams (:meth:`send_with`) go out as they are made, each after what was
        #: queued before it: the wire order is the same, the first setpoint leaves before the last is computed.
        self.sink = None

    # -- routes ------------------------------------------------------------------------------------------
    def learn(self, sysid: int, via: int, addr: Address) -> None:
        old = self.routes.get(sysid)
        if old is None or old[1] != addr or old[0] != via:
            if old is not None:
                self.routes_moved += 1
            self.routes[sysid] = (via, addr)

    # -- queueing ----------------------------------------------------------------------------------------
    def log(self, packet: bytes) -> None:
        if self.logging:
            self._log.append(packet)

    def log_many(self, packets) -> None:
        if self.logging:
            self._log.extend(packets)

    def pack(self, msg) -> bytes:
        """A pymavlink message framed with the supervisor's identity (logged)."""
        data = self.framer.pack_msg(msg)
        self.log(data)
        return data

    def to_vehicle(self, sysid: int, data: bytes) -> bool:
        """Send framed ``data`` to a vehicle now (or hold it for that vehicle's datagram of this tick)."""
        if self._batch is not None:
            self._batch.setdefault(sysid, []).append(data)
            return True
        route = self.routes.get(sysid)
        if route is None:
            return False
        self._out.append(Datagram(data, route[1], route[0], sysid))
        return True

    def to_gcs(self, data: bytes) -> None:
        self._out.append(Datagram(data, self.gcs_addr, GCS_LINK))

    def queue_gcs(self, data: bytes) -> None:
        """A per-tick GCS packet: logged now, sent bundled by :meth:`flush_gcs`."""
        self.log(data)
        self._gcs.append(data)

    def flush_gcs(self) -> None:
        out, self._gcs = self._gcs, []
        chunk, size = [], 0
        for data in out:            # several packets per datagram, as PX4 does; below a typical MTU
            if size + len(data) > GCS_DATAGRAM_BYTES and chunk:
                self.to_gcs(b"".join(chunk))
                chunk, size = [], 0
            chunk.append(data)
            size += len(data)
        if chunk:
            self.to_gcs(b"".join(chunk))

    # -- one datagram per vehicle during a tick ----------------------------------------------------------
    def begin_batch(self) -> None:
        self._batch = {}

    def held(self, sysid: int) -> list[bytes] | None:
        """The packets held for ``sysid`` so far in this batch (removed)."""
        return self._batch.pop(sysid, None)

    def send_with(self, sysid: int, held: list[bytes] | None, data: bytes) -> None:
        """One datagram to ``sysid``: the ``held`` packets then ``data`` (during a batch, bypassing it)."""
        route = self.routes.get(sysid)
        if route is None:
            return
        data = b"".join(held) + data if held else data
        sink = self.sink
        if sink is None:
            self._out.append(Datagram(data, route[1], route[0], sysid))
            return
        if self._out:                      # what was queued before goes first
            queued, self._out = self._out, []
            for d in queued:
                sink(d.data, d.addr, d.via, d.sysid)
        sink(data, route[1], route[0], sysid)

    def end_batch(self) -> None:
        batch, self._batch = self._batch, None
        for sysid, chunks in (batch or {}).items():
            self.to_vehicle(sysid, b"".join(chunks))

    # -- the edge's side ---------------------------------------------------------------------------------
    def take(self) -> list[Datagram]:
        out, self._out = self._out, []
        return out

    def take_log(self) -> list[bytes]:
        out, self._log = self._log, []
        return out


@dataclass
class PendingCommand:
    sysid: int
    command: int
    msg: object
    what: str
    sent_T: int
    attempts: int = 1
    fast: int = 0            # the first this many attempts are :data:`START_CMD_RESEND_MS` apart

    @property
    def timeout_ms(self) -> int:
        return START_CMD_RESEND_MS if self.attempts < self.fast else CMD_ACK_TIMEOUT_MS


class CommandQueue:
    """COMMAND_LONGs awaiting their ACK, retried in telemetry time (``T`` ms): after :data:`CMD_ACK_TIMEOUT_MS`
    without an answer, up to :data:`CMD_RETRIES` attempts; a refusal is retried after
    :data:`CMD_RETRY_AFTER_REFUSAL_MS` (an OFFBOARD refusal usually means the vehicle has not seen 1 s of
    setpoints yet)."""

    def __init__(self):
        self.pending: dict[int, dict[int, PendingCommand]] = {}     # sysid -> command -> pending

    def __bool__(self) -> bool:
        return bool(self.pending)

    def add(self, sysid: int, command: int, params, what: str, T: int, *, urgent: bool = False):
        """A new COMMAND_LONG to ``sysid`` (replacing a pending one of the same command); returns the message.
        ``urgent``: first sent again every :data:`START_CMD_RESEND_MS`, :data:`START_CMD_FAST_ATTEMPTS` times."""
        p = list(params) + [0.0] * (7 - len(params))
        msg = mavlink.MAVLink_command_long_message(sysid, 1, command, 0, *p)
        pc = PendingCommand(sysid, command, msg, what, T, fast=START_CMD_FAST_ATTEMPTS if urgent else 0)
        self.pending.setdefault(sysid, {})[command] = pc
        return msg

    def due(self, sysid: int, T: int) -> tuple[list, list[PendingCommand]]:
        """(messages to send again, commands given up) for ``sysid`` at telemetry time T."""
        pending = self.pending.get(sysid)
        if not pending:
            return [], []
        resend, failed = [], []
        for command, pc in list(pending.items()):
            if T - pc.sent_T < pc.timeout_ms:
                continue
            if pc.attempts >= CMD_RETRIES + pc.fast:
                del pending[command]
                failed.append(pc)
                continue
            pc.attempts += 1
            pc.sent_T = T
            resend.append(pc.msg)
        if not pending:
            self.pending.pop(sysid, None)
        return resend, failed

    def acked(self, sysid: int, command: int, result: int, T: int) -> PendingCommand | None:
        """A COMMAND_ACK: the command it refuses (rescheduled for a retry soon), else None."""
        pending = self.pending.get(sysid)
        pc = pending.get(command) if pending else None
        if pc is None or result == mavlink.MAV_RESULT_IN_PROGRESS:
            return None
        if result == mavlink.MAV_RESULT_ACCEPTED:
            del pending[command]
            if not pending:
                del self.pending[sysid]
            return None
        pc.sent_T = T - pc.timeout_ms + CMD_RETRY_AFTER_REFUSAL_MS
        return pc
