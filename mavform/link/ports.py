"""The port plan (DESIGN §4): every port number and address rule of the wire, in one place. Pure.

Vehicle k = 0..N (k = 0 is the leader, sysid k + 1), PX4's multi-vehicle layout:

* GCS link: the vehicle binds ``VEHICLE_GCS_BASE + k`` (18570+k) and sends to the GCS at ``GCS_PORT`` (14550).
* Supervisor link: the vehicle binds ``VEHICLE_SUP_BASE + k`` (14580+k) and sends to ``SUP_BASE + k``
  (14540+k), where the supervisor listens.
* A fleet of more than :data:`MAX_PER_VEHICLE_PORTS` vehicles would reach 14550 with that plan, so then (or when
  asked) every vehicle sends to the single port ``SUP_BASE`` and the supervisor demultiplexes by sysid. The
  supervisor always demultiplexes by sysid, never by the port a packet came in on.

Addresses on the command line are ``HOST:PORT``, optionally with a MAVSDK/MAVProxy scheme
(``udpin://0.0.0.0:14550``, ``udp:HOST:PORT``): :func:`parse_host_port`.
"""

from __future__ import annotations

from dataclasses import dataclass

Address = tuple[str, int]

GCS_PORT = 14550             #: where QGroundControl / MAVProxy listen
SUP_BASE = 14540             #: the supervisor listens on SUP_BASE + k (or SUP_BASE alone, shared)
VEHICLE_SUP_BASE = 14580     #: vehicle k binds its supervisor link to VEHICLE_SUP_BASE + k
VEHICLE_GCS_BASE = 18570     #: vehicle k binds its GCS link to VEHICLE_GCS_BASE + k
DEFAULT_HOST = "127.0.0.1"
DEFAULT_GCS: Address = (DEFAULT_HOST, GCS_PORT)
DEFAULT_SUP_TARGET: Address = (DEFAULT_HOST, SUP_BASE)

#: Largest fleet (leader included) that gets one supervisor port per vehicle by default (14540..14549).
MAX_PER_VEHICLE_PORTS = 10

_SCHEMES = ("udpin://", "udpout://", "udp://", "udpin:", "udpout:", "udp:")


def is_shared(n_vehicles: int, shared: bool | None = None) -> bool:
    """Whether every vehicle sends to one supervisor port: ``shared`` if given, else automatic by fleet size."""
    return n_vehicles > MAX_PER_VEHICLE_PORTS if shared is None else bool(shared)


def supervisor_port(base_port: int, k: int, shared: bool) -> int:
    """The supervisor port vehicle k sends to."""
    return base_port if shared else base_port + k


@dataclass(frozen=True)
class PortPlan:
    """Where the supervisor listens: ``bind_host`` and either one port per vehicle or one shared port."""

    bind_host: str = DEFAULT_HOST
    base_port: int = SUP_BASE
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
        return is_shared(self.n_vehicles, self.shared)

    @property
    def ports(self) -> list[int]:
        """The ports to bind (``[base_port]`` when shared or ephemeral)."""
        if self.is_shared or self.base_port == 0:
            return [self.base_port]
        return [supervisor_port(self.base_port, k, False) for k in range(self.n_vehicles)]


def parse_port(text: str, *, allow_zero: bool = True) -> int:
    """A port number (0 = ephemeral when ``allow_zero``); ValueError naming what came."""
    lo = 0 if allow_zero else 1
    s = str(text).strip()
    if not s.isdigit() or not lo <= int(s) <= 65535:
        raise ValueError(f"expected a port {lo}..65535, got {text!r}")
    return int(s)


def parse_host_port(text: str, default_host: str | None = None) -> Address:
    """``HOST:PORT`` (or ``udpin://HOST:PORT``, ``udp:HOST:PORT``; ``:PORT`` or ``PORT`` when ``default_host``
    is given) -> (host, port). ValueError with a one-line message naming what came."""
    s = str(text).strip()
    for scheme in _SCHEMES:
        if s.startswith(scheme):
            s = s[len(scheme):]
            break
    host, sep, port = s.rpartition(":")
    if not sep:
        host, port = "", s
    example = "127.0.0.1:14550"
    if not host and default_host is None:
        raise ValueError(f"expected HOST:PORT (e.g. {example}), got {text!r}")
    if not port.isdigit() or not 0 < int(port) <= 65535:
        raise ValueError(f"expected HOST:PORT with a port 1..65535 (e.g. {example}), got {text!r}")
    return (host or default_host), int(port)


def format_host_port(addr: Address) -> str:
    """(host, port) as a user types it."""
    return f"{addr[0]}:{addr[1]}"
