"""Target host names looked up once per :data:`TTL_S`, not at every datagram. Edge code (it calls the resolver).

``sendto`` given a name asks the resolver each time. That costs about 4 µs through /etc/hosts for ``localhost``
here, a DNS round trip on a container network at every datagram, and, when DNS is down, the resolver's whole
timeout at every send. The fleet (``sitl/fleet.py``) and the supervisor (``mavform/supervisor/aio.py``) keep
their configured targets as given and map the names among them through :class:`HostNames`:

* a name is looked up again after :data:`TTL_S`, so a GCS or a container that appears later, or moves, is
  followed within that time;
* one that does not resolve sends nothing until it does (the callers count those datagrams as refused;
  :func:`warn_unresolved` says so at start-up).

Numeric addresses never come here.
"""

from __future__ import annotations

import ipaddress
import socket
import sys
import time

TTL_S = 5.0


def is_numeric(host: str) -> bool:
    """Whether ``host`` is an IP address (v4 or v6), not a name."""
    try:
        ipaddress.ip_address(host)
    except ValueError:
        return False
    return True


def resolve_ipv4(host: str) -> tuple[str | None, str | None]:
    """(the first IPv4 address of ``host``, None) or (None, why not, in a few words)."""
    try:
        return socket.getaddrinfo(host, None, socket.AF_INET, socket.SOCK_DGRAM)[0][4][0], None
    except (OSError, UnicodeError, IndexError) as exc:
        return None, getattr(exc, "strerror", None) or str(exc) or type(exc).__name__


def lookup_ipv4(host: str) -> str | None:
    """The first IPv4 address of ``host``; None if it has none (now)."""
    return resolve_ipv4(host)[0]


def warn_unresolved(prog: str, targets) -> list[str]:
    """At start-up, one stderr line per (option, host) of ``targets`` whose host does not resolve now (a
    warning, not an error: the senders look it up again every :data:`TTL_S`). Returns the lines."""
    lines = []
    for option, host in targets:
        why = resolve_ipv4(host)[1]
        if why is not None:
            lines.append(f"{prog}: warning: {option} host {host!r} does not resolve ({why}): nothing sent there "
                         f"arrives until it does")
    for line in lines:
        print(line, file=sys.stderr, flush=True)
    return lines


class HostNames:
    """The names among ``hosts`` (``hosts``: only those); :meth:`address` gives a target's numeric address.

    ``clock`` and ``lookup`` are arguments for the tests (a fake resolver and time)."""

    def __init__(self, hosts, ttl_s: float = TTL_S, clock=time.monotonic, lookup=lookup_ipv4):
        self.hosts = frozenset(h for h in hosts if not is_numeric(h))
        self.ttl_s, self._clock, self._lookup = float(ttl_s), clock, lookup
        self._cache: dict[str, tuple[str | None, float]] = {}

    def __bool__(self) -> bool:
        return bool(self.hosts)

    def address(self, addr):
        """``addr`` (host, port) to send to: itself when its host is not one of the names (:attr:`hosts`), else
        with the name replaced by its address, or None while the name does not resolve."""
        host = addr[0]
        if host not in self.hosts:
            return addr
        now = self._clock()
        hit = self._cache.get(host)
        if hit is None or now >= hit[1]:
            hit = self._cache[host] = (self._lookup(host), now + self.ttl_s)
        return None if hit[0] is None else (hit[0],) + tuple(addr[1:])
