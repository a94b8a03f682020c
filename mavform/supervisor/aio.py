"""The supervisor's asyncio edge: sockets, the wall clock, the timer and the tlog file around the pure
:class:`~mavform.supervisor.machine.SupervisorMachine` (aioquic's ``asyncio/protocol.py`` shape). Nothing else:
every decision is the machine's.

One :class:`DatagramEndpoint` (a non-blocking socket drained by an event-loop reader) per supervisor port of the
port plan (:class:`mavform.link.ports.PortPlan`) and one for the GCS link. After every datagram and every timer
the shell *pumps* the machine: sends what it queued, writes what it wants logged, reacts to its events and
re-arms the one timer at :meth:`SupervisorMachine.next_timer`.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import socket
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mavform import keyfile
from mavform.gains_default import default_gains
from mavform.hostnames import HostNames
from mavform.link.signing import SigningState, timestamp_of_unix_s
from mavform.link.ports import Address, PortPlan
from mavform.supervisor.machine import SupervisorMachine
from mavform.supervisor.state import (GCS_LINK, Aborted, Discovered, Finished, SupervisorError, SupervisorOptions,
                                     supervisor_sysid)
from mavform.supervisor.tlog import TlogWriter

log = logging.getLogger(__name__)

#: datagrams read per reader callback (then the loop gets a turn); a 100-follower sample set is 101
MAX_DRAIN = 512
RECV_SIZE = 65535


@dataclass
class EndpointCounters:
    rx_datagrams: int = 0
    rx_bytes: int = 0
    tx_datagrams: int = 0
    tx_bytes: int = 0
    handler_errors: int = 0     # the callback raised (counted, logged, never propagated)
    socket_errors: int = 0      # error_received / sendto failures


class DatagramEndpoint:
    """One bound, non-blocking UDP socket; ``on_datagram(data, addr, endpoint)`` is called for every datagram.

    Not an ``asyncio.DatagramProtocol``: asyncio's datagram transport reads ONE datagram per event-loop
    iteration, so a burst of 101 telemetry datagrams (100 followers) costs 101 selector round trips. Here the
    reader callback drains the socket (up to :data:`MAX_DRAIN` datagrams), which also means a sample set that
    arrived in one burst is handled in one go and ticked as soon as its last datagram is read. ``sendto`` goes
    straight to the socket (UDP never queues in user space here: a full socket buffer is a counted drop).
    """

    def __init__(self, name: str, index: int, on_datagram, sock: socket.socket, on_drained=None):
        self.name, self.index = name, index
        self._on_datagram = on_datagram
        self._on_drained = on_drained         # called once after each drain that read something
        self.sock = sock
        self.counters = EndpointCounters()
        self._loop: asyncio.AbstractEventLoop | None = None
        self.names: HostNames | None = None   # target host names to look up (mavform.hostnames), if any

    def start(self, loop: asyncio.AbstractEventLoop) -> None:
        self._loop = loop
        loop.add_reader(self.sock.fileno(), self._read_ready)

    def _read_ready(self) -> None:
        sock, c, handler = self.sock, self.counters, self._on_datagram
        recv = sock.recvfrom
        read = 0
        for _ in range(MAX_DRAIN):
            try:
                data, addr = recv(RECV_SIZE)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:          # ICMP port unreachable from an earlier sendto, etc.: counted, not fatal
                c.socket_errors += 1
                continue
            read += 1
            c.rx_datagrams += 1
            c.rx_bytes += len(data)
            try:
                handler(data, addr, self)
            except Exception:  # noqa: BLE001 - a bad packet or a bug in a handler must never stop the loop
                self._handler_error(addr)
        if read and self._on_drained is not None:
            try:
                self._on_drained()
            except Exception:  # noqa: BLE001 - as above
                self._handler_error(None)

    def _handler_error(self, addr) -> None:
        c = self.counters
        c.handler_errors += 1
        if c.handler_errors <= 10 or c.handler_errors % 1000 == 0:
            log.exception("%s: error handling a datagram from %s (count %d)", self.name, addr, c.handler_errors)

    @property
    def local_address(self) -> Address:
        if self.sock.fileno() < 0:
            return ("", 0)
        return self.sock.getsockname()[:2]

    def sendto(self, data: bytes, addr: Address) -> bool:
        """Send one datagram; False (and counted) if the socket refused it (or its target's name does not
        resolve: :attr:`names`, the GCS's, looked up once per TTL, not at every datagram)."""
        if self.names is not None and (addr := self.names.address(addr)) is None:
            self.counters.socket_errors += 1
            return False
        try:
            self.sock.sendto(data, addr)
        except OSError:
            self.counters.socket_errors += 1
            return False
        self.counters.tx_datagrams += 1
        self.counters.tx_bytes += len(data)
        return True

    def close(self) -> None:
        if self.sock.fileno() >= 0:
            if self._loop is not None and not self._loop.is_closed():
                self._loop.remove_reader(self.sock.fileno())
            self.sock.close()


async def open_endpoint(name: str, index: int, host: str, port: int, on_datagram,
                        on_drained=None) -> DatagramEndpoint:
    """Bind ``host:port`` (0 = any free port) and return the endpoint, reading in the running loop
    (``on_drained``: called after each drain of the socket that read something)."""
    loop = asyncio.get_running_loop()
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_DGRAM)
    try:
        sock.setblocking(False)
        with contextlib.suppress(OSError):
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 21)   # a 100-vehicle burst is ~15 kB
        sock.bind((host, port))
    except OSError as exc:
        sock.close()
        raise OSError(exc.errno, f"{name}: cannot bind udp {host}:{port}: {exc.strerror}") from None
    ep = DatagramEndpoint(name, index, on_datagram, sock, on_drained)
    ep.start(loop)
    return ep


class Supervisor:
    """The formation supervisor on UDP, as an ``async with`` object.

    Parameters are those of :class:`~mavform.supervisor.machine.SupervisorMachine` (``gains`` None: the
    scenario's default gains, :func:`mavform.gains_default.default_gains`), plus ``tlog_path`` (None: no log)
    and ``signing_key`` (a key file, :mod:`mavform.keyfile`; None: no signing): everything sent is signed,
    everything from the vehicles must be signed, and the timestamp is kept in ``KEY.ts`` (saved every
    :data:`~mavform.keyfile.SAVE_PERIOD_S` and on exit).

    Example::

        async with Supervisor(scn, options=SupervisorOptions(), tlog_path="run.tlog", duration_s=40) as sup:
            await sup.run()
    """

    def __init__(self, scn, gains=None, options: SupervisorOptions = SupervisorOptions(), *,
                 tlog_path=None, duration_s: float | None = None, variant: str = "proposed", signing_key=None):
        options.check()
        supervisor_sysid(options.sysid, scn.n_followers)    # not a vehicle's (DESIGN §4): one line, before anything
        gains = gains if gains is not None else default_gains(scn)
        self.signing_key = signing_key
        signer = None
        if signing_key is not None:
            signer = SigningState(keyfile.load_key(signing_key), 0, keyfile.start_timestamp(signing_key))
        self._ts_saved_at = -float("inf")
        self.machine = SupervisorMachine(scn, gains, options, duration_s=duration_s, variant=variant,
                                         signer=signer)
        self.scn, self.options, self.gains = scn, self.machine.options, gains     # the sysid resolved
        self.plan = PortPlan(options.bind_host, options.base_port, self.machine.v, options.shared_port)
        self.tlog_path = Path(tlog_path) if tlog_path is not None else None
        self.tlog: TlogWriter | None = None
        self.abort_reason: str | None = None      # the machine's Aborted: why the formation stopped
        self.machine.outbox.logging = self.tlog_path is not None
        self.endpoints: list[DatagramEndpoint] = []
        self.gcs: DatagramEndpoint | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._timer: asyncio.TimerHandle | None = None
        self._timer_at = float("inf")
        self._done = asyncio.Event()
        self._discovered = asyncio.Event()
        self._ticks_seen = 0
        self._tick_rx_s: float | None = None
        self._sent_s = np.zeros(self.machine.n)     # wall time each follower's datagram left this tick (benchmarks)
        self.machine.outbox.sink = self._send_now
        #: wall-clock latencies (µs), recorded when ``record_latency`` is set (benchmarks): first datagram of a
        #: set -> its last setpoint sent, datagram completing a set -> the same, and per tick per follower its
        #: sample received -> its setpoint sent
        self.record_latency = False
        self.latencies_us: list[float] = []
        self.processing_us: list[float] = []
        self.vehicle_latency_us: list[np.ndarray] = []

    # -- the machine's view ------------------------------------------------------------------------------
    counters = property(lambda self: self.machine.counters)
    phase = property(lambda self: self.machine.phase)
    core = property(lambda self: self.machine.core)
    t_s = property(lambda self: self.machine.t_s, doc="Formation time of the last tick.")
    fstate = property(lambda self: self.machine.fstate)

    @property
    def events(self) -> list[tuple[float, str]]:
        """Every event announced: (formation time s or NaN, text)."""
        return [(e.t_s, e.text) for e in self.machine.statustexts]

    def status(self):
        return self.machine.status()

    def leader_status(self) -> str:
        return self.machine.leader_status()

    @property
    def ports(self) -> list[int]:
        """The supervisor ports actually bound (useful with base port 0)."""
        return [ep.local_address[1] for ep in self.endpoints]

    # -- lifetime ----------------------------------------------------------------------------------------
    async def __aenter__(self) -> "Supervisor":
        self._loop = asyncio.get_running_loop()
        try:
            if self.tlog_path is not None:
                self.tlog = TlogWriter(self.tlog_path)
            for index, port in enumerate(self.plan.ports):
                self.endpoints.append(await open_endpoint(f"supervisor:{port}", index, self.plan.bind_host, port,
                                                          self._on_datagram, self._on_drained))
            self.gcs = await open_endpoint("gcs", GCS_LINK, self.plan.bind_host, 0, self._on_datagram,
                                           self._on_drained)
            self.gcs.names = HostNames([self.options.gcs_addr[0]]) or None
        except BaseException:
            self._close()
            raise
        self._on_timer()            # the first HEARTBEAT, and the timer armed
        return self

    async def __aexit__(self, exc_type, exc, tb):
        try:
            self.machine.close()
            self._pump()
        finally:
            self._close()
            self._save_timestamp()
        return False

    def _now_ts(self) -> int | None:
        return timestamp_of_unix_s(time.time()) if self.signing_key is not None else None

    def _save_timestamp(self, every_s: float = 0.0) -> None:
        """Persist the signing timestamp next to the key (at most every ``every_s`` wall seconds)."""
        if self.signing_key is None:
            return
        now = time.monotonic()
        if now - self._ts_saved_at >= every_s:
            self._ts_saved_at = now
            keyfile.save_timestamp(self.signing_key, self.machine.signer.timestamp)

    def _close(self) -> None:
        if self._timer is not None:
            self._timer.cancel()
            self._timer = None
        for ep in self.endpoints:
            ep.close()
        if self.gcs is not None:
            self.gcs.close()
        if self.tlog is not None:
            self.tlog.close()

    async def run(self) -> None:
        """Wait for the vehicles (timeout: a :class:`SupervisorError` naming the missing ones), then fly until
        ``duration_s`` of formation time (or until cancelled)."""
        try:
            async with asyncio.timeout(self.options.discover_timeout_s):
                await self._discovered.wait()
        except TimeoutError:
            raise SupervisorError(self._missing_text()) from None
        await self._done.wait()
        if self.abort_reason is not None and self.machine.t_s is None:
            raise SupervisorError(self.abort_reason)      # nothing flown: one line (a run that flew is written)

    def stop(self) -> None:
        self._done.set()

    def _missing_text(self) -> str:
        names = ", ".join("leader (sysid 1)" if k == 0 else f"UAV {k} (sysid {k + 1})"
                          for k in self.machine.missing_vehicles())
        where = ", ".join(f"{self.plan.bind_host}:{p}" for p in self.ports)
        c = self.machine.counters
        if c.refused_unsigned or c.refused_bad_signature:
            # packets did arrive, and signing refused them: say so, not "is the fleet running?"
            if c.refused_unsigned >= c.refused_bad_signature:
                why = (f"{c.refused_unsigned} unsigned packets refused (the fleet does not sign: start "
                       f"mavform-sitl with the same --signing-key FILE, or supervise without one)")
            else:
                why = (f"{c.refused_bad_signature} packets refused as signed with another key (the fleet and "
                       f"supervise need the same --signing-key FILE)")
            return f"no HEARTBEAT within {self.options.discover_timeout_s:g} s from: {names}: {why}"
        return (f"no HEARTBEAT within {self.options.discover_timeout_s:g} s from: {names} "
                f"(listening on udp {where}; is the fleet running with the same scenario and ports?)")

    # -- driving the machine -----------------------------------------------------------------------------
    def _on_datagram(self, data: bytes, addr: Address, ep: DatagramEndpoint) -> None:
        """One datagram into the machine; what it queued goes out when the socket is drained (:meth:`_on_drained`):
        a sample set that arrived in one burst costs one pump, not one per datagram."""
        now_s = self._loop.time()
        m = self.machine
        ticks = m.counters.ticks
        m.receive_datagram(data, addr, now_s, ep.index, self._now_ts())
        if m.counters.ticks != ticks:
            self._tick_rx_s = now_s          # the datagram that completed (or forced) the last tick

    def _on_drained(self) -> None:
        rx_s, self._tick_rx_s = self._tick_rx_s, None
        self._pump(rx_s)

    def _on_timer(self) -> None:
        self._timer, self._timer_at = None, float("inf")
        now_s = self._loop.time()
        self.machine.handle_timer(now_s, self._now_ts())
        self._pump(now_s)

    def _pump(self, rx_s: float | None = None) -> None:
        """Send what the machine queued, log it, react to its events, re-arm the timer."""
        m = self.machine
        self._save_timestamp(keyfile.SAVE_PERIOD_S)
        out = m.datagrams_to_send()
        if out or (self.record_latency and m.counters.ticks != self._ticks_seen):
            self._send(out, rx_s)
        if self.tlog is not None:
            packets = m.packets_to_log()
            if packets:
                self.tlog.write_many(packets)
            if m.counters.ticks != self._ticks_seen:
                self.tlog.flush()           # whole records, every tick: a kill loses at most this tick
        self._ticks_seen = m.counters.ticks
        for ev in m.events():
            if isinstance(ev, Discovered):
                self._discovered.set()
            elif isinstance(ev, Finished):
                self._done.set()
            elif isinstance(ev, Aborted):
                self.abort_reason = ev.reason
                self._discovered.set()
                self._done.set()
        # re-armed only when the machine needs it EARLIER than armed: a later wish (a tick closed the set's
        # deadline, the next set opened 1 ms later) keeps the armed timer, which then fires early, finds nothing
        # due and re-arms here (two call_at and cancels per tick in lockstep otherwise, for nothing)
        when = m.next_timer()
        if when < self._timer_at and self._loop is not None and not self._loop.is_closed():
            if self._timer is not None:
                self._timer.cancel()
            self._timer_at = when
            self._timer = self._loop.call_at(max(when, 0.0), self._on_timer)

    def _send_now(self, data: bytes, addr: Address, via: int, sysid: int) -> None:
        """The outbox's sink: one datagram sent at once (a tick's setpoints, as they are made)."""
        (self.gcs if via == GCS_LINK else self.endpoints[via]).sendto(data, addr)
        if self.record_latency and sysid >= 2:
            self._sent_s[sysid - 2] = self._loop.time()

    def _send(self, out, rx_s: float | None) -> None:
        endpoints, gcs = self.endpoints, self.gcs
        rec = self.record_latency and self.machine.counters.ticks != self._ticks_seen
        sent = self._sent_s
        for d in out:
            ep = gcs if d.via == GCS_LINK else endpoints[d.via]
            ep.sendto(d.data, d.addr)
            if rec and d.sysid >= 2:
                sent[d.sysid - 2] = self._loop.time()
        if rec and rx_s is not None:
            now = float(sent.max()) if sent.size and sent.max() > 0 else self._loop.time()
            m = self.machine
            if m.set_opened_s is not None:
                self.latencies_us.append((now - m.set_opened_s) * 1e6)
            self.processing_us.append((now - rx_s) * 1e6)
            self.vehicle_latency_us.append((sent - m.sample_rx_s[1:]) * 1e6)
        if rec:
            self._sent_s = np.zeros(self.machine.n)
