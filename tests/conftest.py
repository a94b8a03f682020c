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
* ``tests/processes.py`` — subprocesses: :class:`ProcessOutput` (stdout lines, ``wait_line``),
  :func:`udp_port_bound_by`, :func:`wait_until`, :func:`wait_monitor_table`, :func:`stop_process`.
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
from dataclasses import dataclass, field

import pytest
from pymavlink.dialects.v20 import common as mavlink

from mavform.scenario import load_scenario
from mavform.supervisor.aio import open_endpoint
from processes import LOCALHOST

CACHE_ENV = "MAVFORM_CACHE_DIR"


def pytest_configure(config):
    """One gains cache per test session, in a temporary folder (inherited by every subprocess): the tests never
    read or fill the user's cache, and within a session a scenario is solved once."""
    if not os.environ.get(CACHE_ENV):
        import tempfile
        os.environ[CACHE_ENV] = tempfile.mkdtemp(prefix="mavform-test-cache-")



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
        # the supervisor's endpoint, which reads every datagram waiting at each readiness (up to a bound), not
        # asyncio's datagram transport, which reads one per loop iteration: an in-process fleet running behind its
        # schedule yields once a step and sends several datagrams a step, and such a client fell behind until the
        # kernel dropped datagrams from its receive buffer (a test counted 2 of 5 HEARTBEATs under load)
        for i, port in enumerate(ports if ports is not None else [0] * n_ports):
            ep = await open_endpoint("test client", i, LOCALHOST, port,
                                     lambda data, addr, ep: client._on_datagram(ep.index, data, addr))
            client.transports.append(ep)
            client.ports.append(ep.local_address[1])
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
