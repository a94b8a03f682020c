"""Shared fixtures: a raw pymavlink client, a running in-process SITL fleet, and ways to learn the ports that
peers actually bound.

Ports. Every socket of a test is bound to port 0 (the kernel picks a free one) and the port is read back from
its owner; nothing reserves a port, releases it and hopes it is still free when a peer binds it:

* in-process peers expose what they bound: ``Fleet.gcs_ports`` / ``Fleet.sup_ports``, ``Supervisor.ports``,
  :attr:`MavClient.ports`; an address a peer only *sends* to is a socket the test keeps open (a
  :class:`MavClient` on port 0);
* subprocesses print the ports they bound on one line, read with :class:`ProcessOutput` (``mavform-sitl`` and
  ``mavform supervise``: ``listening on udp ...``; ``gcs_scripts/monitor``: ``monitor: listening on udp ...``);
* MAVProxy prints nothing of the kind, so :func:`udp_port_bound_by` reads its socket from the kernel's table
  (``/proc/<pid>/fd`` and ``/proc/net/udp``, Linux).

Contents:

* :class:`MavClient` — an asyncio UDP client that parses with **raw pymavlink** (not our codec), records every
  message with its source sysid and the sample time of its datagram, can answer messages (``responder``) and
  waits for conditions. Open it with ``await MavClient.open(n_ports)``.
* :class:`ProcessOutput` — a subprocess's stdout lines, read by a thread; ``wait_line(pattern, timeout, what)``.
* :func:`udp_port_bound_by` — the UDP port a process (or a descendant) bound on a host, waited for.
* :func:`wait_until` — poll a condition on something observable (a file), bounded, with a message.
* :func:`wait_monitor_table` — the first table of a running ``gcs_scripts/monitor`` that satisfies a condition.
* ``scenario`` — the built-in paper scenario.
* ``fleet_env`` — a factory: ``async with fleet_env(**fleet_options) as env:`` starts a GCS client, a supervisor
  client (single supervisor port, demultiplexed by sysid) and a :class:`sitl.fleet.Fleet` aimed at them;
  ``env.fleet``, ``env.gcs``, ``env.sup``. Everything is closed on exit.

Waiting. No test sleeps "long enough": it waits for a message, a line or a file, bounded by a timeout whose error
says what was awaited (simulation time is awaited with ``Fleet.wait_time``).
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import os
import re
import socket
import struct
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mavlink

from mavform.scenario import load_scenario

CACHE_ENV = "MAVFORM_CACHE_DIR"


def pytest_configure(config):
    """One gains cache per test session, in a temporary folder (inherited by every subprocess): the tests never
    read or fill the user's cache, and within a session a scenario is solved once."""
    if not os.environ.get(CACHE_ENV):
        import tempfile
        os.environ[CACHE_ENV] = tempfile.mkdtemp(prefix="mavform-test-cache-")

LOCALHOST = "127.0.0.1"


@dataclass
class Received:
    """One message as a client saw it: source sysid, the message, the sample time of its datagram (ms, the
    first ``time_boot_ms`` in the datagram, else the last one seen from that sysid), the local socket index and
    the sender's address."""

    sysid: int
    msg: object
    t_ms: int
    sock: int
    addr: tuple

    @property
    def type(self) -> str:
        return self.msg.get_type()


class _ClientProtocol(asyncio.DatagramProtocol):
    def __init__(self, client: "MavClient", sock: int):
        self.client, self.sock = client, sock

    def datagram_received(self, data, addr):
        self.client._on_datagram(self.sock, data, addr)


@dataclass
class MavClient:
    """A raw pymavlink UDP client (GCS or supervisor stand-in) on one or more local ports.

    ``responder(received) -> list[message] | None`` is called for every message; what it returns is sent back to
    the address the message came from (an *instant responder* answers LOCAL_POSITION_NED with a setpoint).
    """

    system_id: int = 250
    component_id: int = 190
    transports: list = field(default_factory=list)
    ports: list = field(default_factory=list)
    messages: list = field(default_factory=list)
    responder: object = None
    bad: int = 0
    _last_t: dict = field(default_factory=dict)
    _event: asyncio.Event | None = None

    @classmethod
    async def open(cls, n_ports: int = 1, ports: list[int] | None = None, **kw) -> "MavClient":
        client = cls(**kw)
        client._mav = mavlink.MAVLink(None, srcSystem=client.system_id, srcComponent=client.component_id)
        client._mav.robust_parsing = True
        client._parser = mavlink.MAVLink(None)
        client._parser.robust_parsing = True
        client._event = asyncio.Event()
        loop = asyncio.get_running_loop()
        for i, port in enumerate(ports if ports is not None else [0] * n_ports):
            transport, _ = await loop.create_datagram_endpoint(lambda i=i: _ClientProtocol(client, i),
                                                               local_addr=(LOCALHOST, port))
            client.transports.append(transport)
            client.ports.append(transport.get_extra_info("sockname")[1])
        return client

    def close(self) -> None:
        for t in self.transports:
            t.close()

    def _on_datagram(self, sock, data, addr):
        try:
            msgs = self._parser.parse_buffer(data) or []
        except Exception:  # noqa: BLE001 - count, a test asserts on it
            self.bad += 1
            return
        t_first = next((m.time_boot_ms for m in msgs if hasattr(m, "time_boot_ms")), None)
        for m in msgs:
            if m.get_type() == "BAD_DATA":
                self.bad += 1
                continue
            sysid = m.get_srcSystem()
            if t_first is not None:
                self._last_t[sysid] = t_first
            rec = Received(sysid, m, self._last_t.get(sysid, -1), sock, addr)
            self.messages.append(rec)
            if self.responder is not None:
                for reply in self.responder(rec) or ():
                    self.send(reply, addr, sock)
        self._event.set()

    def send(self, msg, addr, sock: int = 0) -> None:
        data = msg.pack(self._mav)
        self._mav.seq = (self._mav.seq + 1) & 0xFF
        self.transports[sock].sendto(data, addr)

    def of(self, type_: str, sysid: int | None = None) -> list[Received]:
        return [r for r in self.messages if r.type == type_ and (sysid is None or r.sysid == sysid)]

    def sysids(self) -> set[int]:
        return {r.sysid for r in self.messages}

    def address_of(self, sysid: int, sock: int = 0) -> tuple:
        """The address vehicle ``sysid`` sends from (to this client), for replies."""
        for r in reversed(self.messages):
            if r.sysid == sysid and r.sock == sock:
                return r.addr
        raise LookupError(f"no message from sysid {sysid} yet")

    async def wait_for(self, predicate, timeout: float = 5.0, start: int = 0):
        """Wait until ``predicate(received)`` is true for a message at index >= ``start``; returns it."""
        async with asyncio.timeout(timeout):
            i = start
            while True:
                while i < len(self.messages):
                    if predicate(self.messages[i]):
                        return self.messages[i]
                    i += 1
                self._event.clear()
                await self._event.wait()

    async def command(self, addr, target: int, command: int, *params, timeout: float = 5.0):
        """COMMAND_LONG to ``target`` at ``addr``; returns its COMMAND_ACK."""
        p = list(params) + [0.0] * (7 - len(params))
        start = len(self.messages)
        self.send(mavlink.MAVLink_command_long_message(target, 1, command, 0, *p), addr)
        rec = await self.wait_for(lambda r: r.type == "COMMAND_ACK" and r.sysid == target
                                  and r.msg.command == command, timeout, start)
        return rec.msg


def accel_responder(accel_ned=(0.0, 0.0, 0.0), sysids=None):
    """An instant responder: answers each LOCAL_POSITION_NED with an acceleration setpoint for its sample."""
    from mavform.link.codec import accel_setpoint

    def respond(rec: Received):
        if rec.type == "LOCAL_POSITION_NED" and rec.sysid > 1 and (sysids is None or rec.sysid in sysids):
            a = accel_ned(rec) if callable(accel_ned) else accel_ned
            if a is not None:
                return [accel_setpoint(rec.sysid, rec.msg.time_boot_ms, a)]
        return None
    return respond


@pytest.fixture(name="accel_responder")
def accel_responder_fixture():
    """:func:`accel_responder` (the instant-responder factory) as a fixture."""
    return accel_responder


@pytest.fixture
def scenario():
    return load_scenario()


@dataclass
class FleetEnv:
    fleet: object
    gcs: MavClient
    sup: MavClient

    def sup_addr(self, sysid: int) -> tuple:
        """The supervisor-link address of vehicle ``sysid`` (where to send its setpoints and commands)."""
        return (LOCALHOST, self.fleet.sup_ports[sysid - 1])

    def gcs_addr(self, sysid: int) -> tuple:
        return (LOCALHOST, self.fleet.gcs_ports[sysid - 1])


@pytest.fixture
def fleet_env(scenario):
    """Factory of a running fleet with a GCS client and a supervisor client (see the module docstring)."""
    from sitl.fleet import Fleet, FleetOptions

    @contextlib.asynccontextmanager
    async def start(scn=None, responder=None, **options):
        gcs = await MavClient.open(1)
        sup = await MavClient.open(1, system_id=251, component_id=191, responder=responder)
        try:
            opts = FleetOptions(gcs_addr=(LOCALHOST, gcs.ports[0]), gcs_base_port=0, sup_base_port=0,
                                sup_target_host=LOCALHOST, sup_target_base_port=sup.ports[0],
                                sup_single_port=True, **options)
            async with Fleet(scn if scn is not None else scenario, opts) as fleet:
                yield FleetEnv(fleet, gcs, sup)
        finally:
            gcs.close()
            sup.close()
    return start


def isclose32(a: float, b: float) -> bool:
    """Equal up to the float32 rounding of the wire."""
    return math.isclose(a, b, rel_tol=1e-6, abs_tol=1e-6)


def stop_process(proc, sig=None, timeout: float = 10) -> None:
    """Stop a subprocess: ``sig`` (default SIGINT, so it can write its files), then SIGKILL after ``timeout``."""
    import signal
    import subprocess

    if proc.poll() is None:
        proc.send_signal(signal.SIGINT if sig is None else sig)
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)


# ----------------------------------------------------------------------------------------------------------
# subprocesses: what they print, what they bound

class ProcessOutput:
    """The stdout lines of a subprocess (``stdout=PIPE, text=True``), read by a daemon thread as they come, so
    that a test can wait for one with a timeout and the pipe never fills up.

    ``wait_line(pattern, timeout, what)`` returns the :class:`re.Match` of the first line at index >= ``start``
    that matches; it fails (AssertionError) naming ``what`` and showing the last lines if the timeout passes or
    the process ends first.
    """

    def __init__(self, proc, name: str | None = None):
        self.proc = proc
        self.name = name or " ".join(map(str, proc.args[:6]))
        self.lines: list[str] = []
        self.eof = False
        self._cond = threading.Condition()
        self._thread = threading.Thread(target=self._read, name=f"stdout of {self.name}", daemon=True)
        self._thread.start()

    def _read(self) -> None:
        for line in iter(self.proc.stdout.readline, ""):
            with self._cond:
                self.lines.append(line.rstrip("\n"))
                self._cond.notify_all()
        with self._cond:
            self.eof = True
            self._cond.notify_all()

    def text(self, last: int | None = None) -> str:
        with self._cond:
            return "\n".join(self.lines if last is None else self.lines[-last:])

    def _fail(self, why: str, what: str) -> None:
        raise AssertionError(f"{self.name}: {why} while waiting for {what}; last lines:\n{self.text(30)}")

    def wait_line(self, pattern: str, timeout: float, what: str, start: int = 0) -> re.Match:
        """The first line at index >= ``start`` matching ``pattern`` (``re.search``); its index is
        :attr:`last_index` afterwards."""
        rx = re.compile(pattern)
        deadline = time.monotonic() + timeout
        i = start
        with self._cond:
            while True:
                while i < len(self.lines):
                    m = rx.search(self.lines[i])
                    if m:
                        self.last_index = i
                        return m
                    i += 1
                if self.eof:
                    self.proc.wait(5)
                    self._fail(f"exited with {self.proc.returncode}", what)
                left = deadline - time.monotonic()
                if left <= 0:
                    self._fail(f"timed out after {timeout:g} s", what)
                self._cond.wait(left)

    def wait_eof(self, timeout: float = 10) -> None:
        """After the process was stopped: wait until every line it printed has been read."""
        self._thread.join(timeout)
        if self._thread.is_alive():
            raise AssertionError(f"{self.name}: stdout still open {timeout:g} s after the process was stopped")


def _descendants(pid: int) -> list[int]:
    """``pid`` and every process below it (Linux ``/proc``), parents first."""
    children: dict[int, list[int]] = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            stat = Path(f"/proc/{entry}/stat").read_text()
        except OSError:
            continue
        ppid = int(stat.rpartition(")")[2].split()[1])       # the field after the state, past "(comm)"
        children.setdefault(ppid, []).append(int(entry))
    out, todo = [], [pid]
    while todo:
        p = todo.pop(0)
        out.append(p)
        todo.extend(children.get(p, ()))
    return out


def _socket_inodes(pids) -> set[int]:
    inodes = set()
    for pid in pids:
        try:
            fds = os.listdir(f"/proc/{pid}/fd")
        except OSError:
            continue
        for fd in fds:
            with contextlib.suppress(OSError):
                target = os.readlink(f"/proc/{pid}/fd/{fd}")
                if target.startswith("socket:["):
                    inodes.add(int(target[8:-1]))
    return inodes


def _udp_table() -> list[tuple[str, int, int]]:
    """(local IPv4 address, local port, inode) of every UDP socket of this network namespace."""
    rows = []
    for line in Path("/proc/net/udp").read_text().splitlines()[1:]:
        fields = line.split()
        addr_hex, port_hex = fields[1].split(":")
        addr = socket.inet_ntoa(struct.pack("=I", int(addr_hex, 16)))   # the kernel prints the raw be32 as %08X
        rows.append((addr, int(port_hex, 16), int(fields[9])))
    return rows


def udp_port_bound_by(proc, host: str = LOCALHOST, timeout: float = 30.0, what: str = "") -> int:
    """The UDP port that process ``proc`` (a ``Popen`` or an asyncio ``Process``; or one of its descendants,
    e.g. below ``timeout``) has bound on ``host``, waited for until it appears.

    For MAVProxy, which binds ``--master udpin:HOST:0`` but never says which port it got: the port is read from
    the kernel's socket table, not guessed. Exactly one socket on ``host`` is expected (MAVProxy's ``udpout``
    outputs are bound to 0.0.0.0 by their first send), else the error lists them.
    """
    deadline = time.monotonic() + timeout
    while True:
        pids = _descendants(proc.pid)
        inodes = _socket_inodes(pids)
        found = sorted({port for addr, port, inode in _udp_table() if inode in inodes and addr == host})
        if len(found) == 1:
            return found[0]
        if len(found) > 1:
            raise AssertionError(f"{what or proc.pid}: several UDP sockets on {host}: {found}")
        if (proc.poll() if hasattr(proc, "poll") else proc.returncode) is not None:      # Popen / asyncio
            raise AssertionError(f"{what or proc.pid} exited with {proc.returncode} before binding a UDP "
                                 f"port on {host}")
        if time.monotonic() > deadline:
            raise AssertionError(f"{what or proc.pid}: no UDP socket bound on {host} after {timeout:g} s "
                                 f"(processes {pids})")
        time.sleep(0.05)            # polling the kernel's table: nothing to be notified by


def wait_until(predicate, timeout: float, what: str, *, procs=(), poll_s: float = 0.2):
    """Poll ``predicate()`` (something observable: a file, a process table) until it returns a true value, which
    is returned; AssertionError naming ``what`` after ``timeout`` s, or as soon as one of ``procs`` exits."""
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        for p in procs:
            if p.poll() is not None:
                raise AssertionError(f"{' '.join(map(str, p.args[:6]))} exited with {p.returncode} while waiting "
                                     f"for {what}")
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout:g} s waiting for {what}")
        time.sleep(poll_s)


def monitor_rows(lines) -> dict[int, str]:
    """The vehicle rows of one ``gcs_scripts/monitor`` table, by sysid."""
    return {int(line.split()[0]): line for line in lines if re.match(r"\s*\d+\s", line)}


def wait_monitor_table(out: ProcessOutput, predicate, timeout: float, what: str, procs=()) -> dict[int, str]:
    """The rows of the first table that a running ``monitor`` (plain lines: ``--- t = ...`` then the table;
    use ``--interval 0.5``) prints for which ``predicate(rows)`` holds; a table is complete when the next one
    starts. Fails naming ``what`` after ``timeout`` s, or when one of ``procs`` exits."""
    deadline = time.monotonic() + timeout
    out.wait_line(r"^--- t = ", timeout, f"monitor's first table (awaiting {what})")
    begin = out.last_index
    while True:
        for p in procs:
            if p.poll() is not None:
                err = p.stderr.read()[-2000:] if p.stderr is not None else ""
                raise AssertionError(f"{' '.join(map(str, p.args[:6]))} exited with {p.returncode} while waiting "
                                     f"for {what}: {err}")
        left = deadline - time.monotonic()
        if left <= 0:
            raise AssertionError(f"timed out after {timeout:g} s waiting for {what}; last table:\n"
                                 + "\n".join(out.lines[begin:]))
        out.wait_line(r"^--- t = ", left, what, begin + 1)
        end = out.last_index
        rows = monitor_rows(out.lines[begin + 1:end])
        if predicate(rows):
            return rows
        begin = end


# ----------------------------------------------------------------------------------------------------------
# a UDP relay between the fleet's supervisor links and the supervisor

class UdpRelay:
    """One inbound socket the fleet sends its supervisor traffic to, and one socket per vehicle toward the
    supervisor (so the supervisor's replies, to the address it learned, come back to that socket and go to that
    vehicle). What passes is the subclass's: :meth:`to_supervisor` / :meth:`to_vehicle` (default: everything,
    at once). ``open()`` returns the inbound port; ``connect(vehicle_ports, sup_addr)`` once the fleet has bound."""

    def __init__(self):
        self.inbound = None
        self.out: dict[tuple, asyncio.DatagramTransport] = {}      # vehicle address -> its socket
        self.index: dict[tuple, int] = {}                          # vehicle address -> vehicle k
        self.sup_addr = None

    def to_supervisor(self, k: int, data: bytes, out) -> None:
        out.sendto(data, self.sup_addr)

    def to_vehicle(self, k: int, data: bytes, vehicle) -> None:
        self.inbound.sendto(data, vehicle)

    async def open(self) -> int:
        loop, relay = asyncio.get_running_loop(), self

        class In(asyncio.DatagramProtocol):                  # vehicles -> supervisor
            def datagram_received(self, data, addr):
                out = relay.out.get(addr)
                if out is not None and relay.sup_addr is not None:
                    relay.to_supervisor(relay.index[addr], data, out)

        self.inbound, _ = await loop.create_datagram_endpoint(In, local_addr=(LOCALHOST, 0))
        return self.inbound.get_extra_info("sockname")[1]

    async def connect(self, vehicle_ports, sup_addr) -> None:
        loop, relay = asyncio.get_running_loop(), self
        for k, p in enumerate(vehicle_ports):
            vehicle = (LOCALHOST, p)
            self.index[vehicle] = k

            class Out(asyncio.DatagramProtocol):            # supervisor -> this vehicle
                def datagram_received(self, data, addr, vehicle=vehicle, k=k):
                    relay.to_vehicle(k, data, vehicle)

            t, _ = await loop.create_datagram_endpoint(Out, local_addr=(LOCALHOST, 0))
            self.out[vehicle] = t
        self.sup_addr = sup_addr

    def close(self) -> None:
        for t in [self.inbound, *self.out.values()]:
            if t is not None:
                t.close()
