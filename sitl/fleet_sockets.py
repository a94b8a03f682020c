"""The fleet's UDP sockets (sitl/fleet.py's I/O edge): one bound, non-blocking socket per vehicle link, drained by
an event-loop reader, and how it is opened."""

from __future__ import annotations

import socket

from sitl.fleet_model import Link

MAX_DRAIN = 64                 # datagrams read from one socket per reader callback (then the loop gets a turn)
RECV_SIZE = 65535


class Endpoint:
    """One bound, non-blocking UDP socket of a vehicle's link, read by an event-loop reader that drains it.

    Not an ``asyncio.DatagramProtocol``: its transport costs one selector round trip and ~20-30 µs of Python per
    datagram, and 250 followers' setpoints arrive within a few milliseconds. The fleet's step also reads every
    socket that epoll says is readable directly (:meth:`Fleet._drain`), without yielding to the loop. ``sendto``
    goes straight to the socket: a refusal (a full buffer, ICMP unreachable) is a counted drop, as the transport
    counted it through ``error_received``."""

    __slots__ = ("fleet", "index", "link", "sock", "fd", "port")

    def __init__(self, fleet, index: int, link: Link, sock: socket.socket):
        self.fleet, self.index, self.link, self.sock = fleet, index, link, sock
        self.fd = sock.fileno()
        self.port = sock.getsockname()[1]

    def read(self) -> int:
        """Handle every datagram waiting (at most MAX_DRAIN); how many were read."""
        recv, on, stats = self.sock.recvfrom, self.fleet._on_datagram, self.fleet.stats
        index, link = self.index, self.link
        for count in range(MAX_DRAIN):
            try:
                data, addr = recv(RECV_SIZE)
            except (BlockingIOError, InterruptedError):
                return count
            except OSError:         # ICMP port unreachable from an earlier sendto, etc.: counted, not fatal
                stats.socket_errors += 1
                continue
            on(index, link, data, addr)
        return MAX_DRAIN

    def close(self) -> None:
        if self.sock.fileno() >= 0:
            self.sock.close()


def open_socket(host: str, port: int) -> socket.socket:
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_DGRAM)
    try:
        sock.setblocking(False)
        sock.bind((host, port))
    except OSError:
        sock.close()
        raise
    return sock
