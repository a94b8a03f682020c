"""UDP endpoints of the supervisor (the edge: sockets live here and in ``supervisor.py`` only).

One :class:`DatagramEndpoint` (a non-blocking socket read by an event-loop reader that drains it) per supervisor
port. The endpoints know nothing about MAVLink: they hand every datagram to a callback with its source address and
count what they see. The
vehicle's address is *learned* from the packets it sends (:class:`Routes`), so the supervisor always replies to
where a vehicle really is (NAT, another host, an ephemeral port), whatever the port plan says.

Port plan (DESIGN §4): vehicle k = 0..N sends to ``base_port + k`` (PX4's multi-vehicle layout), or, for fleets
of more than :data:`MAX_PER_VEHICLE_PORTS` vehicles (the plan would reach the GCS port 14550) or when asked, all
vehicles send to the single ``base_port`` and the supervisor demultiplexes by sysid. Either way the supervisor
demultiplexes by the MAVLink sysid, never by the port a packet came in on.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import socket
from dataclasses import dataclass, field

log = logging.getLogger(__name__)

#: Largest fleet (leader included) that gets one supervisor port per vehicle by default (14540..14549).
MAX_PER_VEHICLE_PORTS = 10
#: datagrams read per reader callback (then the loop gets a turn); a 100-follower sample set is 101
MAX_DRAIN = 512
RECV_SIZE = 65535

Address = tuple[str, int]


@dataclass(frozen=True)
class PortPlan:
    """Where the supervisor listens: ``bind_host`` and either one port per vehicle or one shared port."""

    bind_host: str = "127.0.0.1"
    base_port: int = 14540
    n_vehicles: int = 5
    shared: bool | None = None          # None: shared iff n_vehicles > MAX_PER_VEHICLE_PORTS

    def __post_init__(self):
        if not 0 <= self.base_port <= 65535:
            raise ValueError(f"base_port: expected 0..65535, got {self.base_port}")
        if self.n_vehicles < 1:
            raise ValueError(f"n_vehicles: expected >= 1, got {self.n_vehicles}")
        if not self.is_shared and self.base_port + self.n_vehicles - 1 > 65535:
            raise ValueError("port plan: base_port + n_vehicles - 1 exceeds 65535")

    @property
    def is_shared(self) -> bool:
        return self.n_vehicles > MAX_PER_VEHICLE_PORTS if self.shared is None else bool(self.shared)

    @property
    def ports(self) -> list[int]:
        """The ports to bind (``[base_port]`` when shared)."""
        if self.is_shared or self.base_port == 0:
            return [self.base_port]
        return [self.base_port + k for k in range(self.n_vehicles)]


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

    def __init__(self, name: str, on_datagram, sock: socket.socket):
        self.name = name
        self._on_datagram = on_datagram
        self.sock = sock
        self.counters = EndpointCounters()
        self.closed = asyncio.Event()
        self._loop: asyncio.AbstractEventLoop | None = None

    def start(self, loop: asyncio.AbstractEventLoop) -> None:
        self._loop = loop
        loop.add_reader(self.sock.fileno(), self._read_ready)

    def _read_ready(self) -> None:
        sock, c, handler = self.sock, self.counters, self._on_datagram
        for _ in range(MAX_DRAIN):
            try:
                data, addr = sock.recvfrom(RECV_SIZE)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:          # ICMP port unreachable from an earlier sendto, etc.: counted, not fatal
                c.socket_errors += 1
                continue
            c.rx_datagrams += 1
            c.rx_bytes += len(data)
            try:
                handler(data, addr, self)
            except Exception:  # noqa: BLE001 - a bad packet or a bug in a handler must never stop the loop
                c.handler_errors += 1
                if c.handler_errors <= 10 or c.handler_errors % 1000 == 0:
                    log.exception("%s: error handling a datagram from %s (count %d)", self.name, addr,
                                  c.handler_errors)

    # -- use ---------------------------------------------------------------------------------------------
    @property
    def local_address(self) -> Address:
        if self.sock.fileno() < 0:
            return ("", 0)
        return self.sock.getsockname()[:2]

    def sendto(self, data: bytes, addr: Address) -> bool:
        """Send one datagram; False (and counted) if the socket refused it."""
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
        self.closed.set()


async def open_endpoint(name: str, host: str, port: int, on_datagram) -> DatagramEndpoint:
    """Bind ``host:port`` (0 = any free port) and return the endpoint, reading in the running loop."""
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
    ep = DatagramEndpoint(name, on_datagram, sock)
    ep.start(loop)
    return ep


@dataclass
class Routes:
    """sysid -> (endpoint, address) learned from the packets each vehicle sends."""

    table: dict[int, tuple[DatagramEndpoint, Address]] = field(default_factory=dict)
    moved: int = 0          # a vehicle's source address changed (a restart on a new port, a NAT rebinding)

    def learn(self, sysid: int, endpoint: DatagramEndpoint, addr: Address) -> None:
        old = self.table.get(sysid)
        if old is None or old[1] != addr or old[0] is not endpoint:
            if old is not None:
                self.moved += 1
            self.table[sysid] = (endpoint, addr)

    def send(self, sysid: int, data: bytes) -> bool:
        route = self.table.get(sysid)
        if route is None:
            return False
        return route[0].sendto(data, route[1])
