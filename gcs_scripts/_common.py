"""Shared pieces of the ground-station scripts in ``gcs_scripts/`` (see docs/gcs.md).

The scripts stay thin; what they share lives here:

* :class:`ScriptError` and :func:`run` — one clear line on stderr, exit 2 for bad input / 1 for a failure at run
  time, never a traceback; Ctrl-C exits 130.
* :func:`parse_endpoint` — ``udpin:HOST:PORT`` / ``udp:HOST:PORT`` / ``HOST:PORT`` / ``PORT``.
* :func:`mode_name` — the PX4 ``custom_mode`` table of docs/sitl.md (main_mode << 16 | sub_mode << 24).
* :class:`FleetView` — the pure state behind ``monitor``: feed it messages with a time, ask it for rows.
* :class:`UdpMav` — a blocking UDP socket with a pymavlink parser per peer and receive timeouts.
* :data:`FAULT_PARAMS` — the ``SIM_`` fault parameters (names, ranges, types) of DESIGN §4 / docs/sitl.md.
"""

from __future__ import annotations

import argparse
import math
import os
import select
import socket
import sys
import time
from collections import deque
from dataclasses import dataclass, field

# The scripts run from a checkout (``gcs_scripts/monitor``) or an installed package; make the checkout importable.
_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if _ROOT not in sys.path:
    sys.path.insert(0, _ROOT)

from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from mavform.link.modes import Px4AutoSubMode, Px4MainMode, px4_split_custom_mode  # noqa: E402
from mavform.supervisor.tlog import FOLLOWERS_PER_CHUNK as STATE_PER_CHUNK  # noqa: E402
from mavform.supervisor.supervisor import SUPERVISOR_SYSID  # noqa: E402,F401  (the supervisor's default sysid)
from mavform.supervisor.tlog import STATE_FIELDS  # noqa: E402  (f̂ x, y, z, ‖z‖, trigger, detected)

EXIT_USAGE = 2
EXIT_FAILURE = 1


class ScriptError(Exception):
    """A user-facing error: printed as one line; ``code`` 2 = bad input, 1 = failure at run time."""

    def __init__(self, message: str, code: int = EXIT_USAGE):
        super().__init__(message)
        self.code = code


def run(prog: str, main, argv=None) -> int:
    """Call ``main(argv)``; turn every expected error into one line on stderr and an exit code."""
    try:
        return int(main(argv) or 0)
    except ScriptError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return exc.code
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return 130
    except OSError as exc:      # a socket that cannot be bound, a file that cannot be written ...
        print(f"{prog}: error: {exc.strerror or exc}" + (f": {exc.filename}" if exc.filename else ""),
              file=sys.stderr)
        return EXIT_FAILURE


class ArgParser(argparse.ArgumentParser):
    """argparse with a one-line error (``prog: error: ...``, exit 2) instead of usage + error."""

    def error(self, message):
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message} (see --help)\n")


def parse_endpoint(text: str, default_host: str = "127.0.0.1") -> tuple[str, int]:
    """``udpin:0.0.0.0:14550``, ``udp:h:p``, ``h:p``, ``:p`` or ``p`` -> (host, port)."""
    s = text.strip()
    for prefix in ("udpin:", "udpout:", "udp:", "udpin://", "udp://"):
        if s.startswith(prefix):
            s = s[len(prefix):].lstrip("/")
            break
    host, sep, port = s.rpartition(":")
    if not sep:
        host, port = "", s
    if not port.isdigit() or not 0 < int(port) <= 65535:
        raise ScriptError(f"expected [udpin:]HOST:PORT with a port 1..65535 (e.g. udpin:0.0.0.0:14550), got {text!r}")
    return (host or default_host), int(port)


# ----------------------------------------------------------------------------------------------------------
# PX4 modes (docs/sitl.md "Modes")

_MODE_TABLE = {
    (Px4MainMode.AUTO, Px4AutoSubMode.MISSION): "MISSION",
    (Px4MainMode.AUTO, Px4AutoSubMode.LOITER): "LOITER",
    (Px4MainMode.POSCTL, 0): "HOLD",            # followers' default: straight and level (PX4 POSCTL)
    (Px4MainMode.OFFBOARD, 0): "OFFBOARD",
}


def mode_name(base_mode: int, custom_mode: int) -> str:
    """The mode of a HEARTBEAT: the docs/sitl.md names, else PX4's (``AUTO.RTL``), else the raw number."""
    if not base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        return f"base:{base_mode}"
    main, sub = px4_split_custom_mode(custom_mode)
    if (main, sub) in _MODE_TABLE:
        return _MODE_TABLE[(main, sub)]
    try:
        m = Px4MainMode(main).name
    except ValueError:
        return f"custom:{custom_mode}"
    if main == Px4MainMode.AUTO:
        try:
            return f"AUTO.{Px4AutoSubMode(sub).name}"
        except ValueError:
            return f"AUTO.{sub}"
    return m


def _text(value) -> str:
    if isinstance(value, (bytes, bytearray)):
        value = value.decode("ascii", "replace")
    return str(value).rstrip("\x00")


# ----------------------------------------------------------------------------------------------------------
# the monitor's state (pure: time is a parameter)

RATE_WINDOW_S = 2.0


@dataclass
class VehicleRow:
    sysid: int
    mode: str = "?"
    armed: bool = False
    status: str = "?"
    err_m: float = math.nan
    fhat: float = math.nan
    fault: str = "-"
    age_s: float = math.nan
    rate_hz: float = 0.0
    lpos_hz: float = 0.0


@dataclass
class _Seen:
    first_t: float = math.inf
    last_t: float = -math.inf
    heartbeat: object = None
    times: deque = field(default_factory=deque)       # arrival times (all messages), last RATE_WINDOW_S
    lpos: deque = field(default_factory=deque)        # arrival times of LOCAL_POSITION_NED


class FleetView:
    """Everything ``monitor`` shows, built from the messages seen on a GCS port.

    Vehicles are the sysids that sent an autopilot HEARTBEAT (not a GCS nor an onboard controller). The
    supervisor (sysid ``supervisor_sysid``) adds, per follower UAV i = sysid − 1: NAMED_VALUE_FLOAT ``err<i>``
    (position error, m), ``fhat<i>`` (‖f̂‖, m/s²), the detector's flag from DEBUG_FLOAT_ARRAY ``mf_state``
    (per follower [f̂ x, y, z, ‖z‖, trigger, detected], 9 followers per ``array_id``; a state, so a monitor started
    late still sees it) and the link state from its STATUSTEXTs ("UAV i: fault detected", "lost", "re-admitted",
    "cut off", "back").
    """

    def __init__(self, supervisor_sysid: int = SUPERVISOR_SYSID):
        self.supervisor_sysid = supervisor_sysid
        self.seen: dict[int, _Seen] = {}
        self.err: dict[int, float] = {}
        self.fhat: dict[int, float] = {}
        self.fault: dict[int, str] = {}             # from STATUSTEXT: DETECTED / LOST / HELD / REWARM / ACTIVE
        self.detected: dict[int, bool] = {}         # from mf_state
        self.texts: deque = deque(maxlen=5)          # (sysid, text), newest last
        self.messages = 0

    def feed(self, msg, now: float) -> None:
        self.messages += 1
        src = msg.get_srcSystem()
        s = self.seen.setdefault(src, _Seen())
        s.first_t = min(s.first_t, now)
        s.last_t = now
        s.times.append(now)
        mtype = msg.get_type()
        if mtype == "HEARTBEAT":
            s.heartbeat = msg
        elif mtype == "LOCAL_POSITION_NED":
            s.lpos.append(now)
        elif mtype == "STATUSTEXT":
            text = _text(msg.text)
            self.texts.append((src, text))
            if src == self.supervisor_sysid:
                self._supervisor_text(text)
        elif mtype == "NAMED_VALUE_FLOAT" and src == self.supervisor_sysid:
            name = _text(msg.name)
            for prefix, table in (("err", self.err), ("fhat", self.fhat)):
                if name.startswith(prefix) and name[len(prefix):].isdigit():
                    table[int(name[len(prefix):]) + 1] = float(msg.value)
        elif mtype == "DEBUG_FLOAT_ARRAY" and src == self.supervisor_sysid and _text(msg.name) == "mf_state":
            data = msg.data
            for j in range(STATE_PER_CHUNK):
                if (j + 1) * STATE_FIELDS <= len(data):
                    uav = msg.array_id * STATE_PER_CHUNK + j + 1
                    if uav in self.err or any(data[j * STATE_FIELDS:(j + 1) * STATE_FIELDS]):
                        self.detected[uav + 1] = data[j * STATE_FIELDS + 5] > 0.5

    def _supervisor_text(self, text: str) -> None:
        if not text.startswith("UAV "):
            if text.startswith("formation start"):
                self.fault.clear()
                self.detected.clear()
            return
        head, _, rest = text[4:].partition(":")
        rest = rest.strip()
        for word, state in (("fault detected", "DETECTED"), ("lost", "LOST"), ("re-admitted", "ACTIVE"),
                            ("back", "REWARM"), ("cut off", "HELD")):
            if rest.startswith(word):
                for uav in head.replace(",", " ").split():
                    if uav.isdigit():
                        self.fault[int(uav) + 1] = state
                return

    @staticmethod
    def _rate(s: _Seen, times: deque, now: float) -> float:
        """Messages per second over the last RATE_WINDOW_S (or since first seen, if shorter)."""
        while times and times[0] < now - RATE_WINDOW_S:
            times.popleft()
        span = min(RATE_WINDOW_S, now - s.first_t)
        return len(times) / span if span > 0.2 else 0.0

    def is_vehicle(self, sysid: int) -> bool:
        hb = self.seen.get(sysid, _Seen()).heartbeat
        return (hb is not None and hb.autopilot != mavlink.MAV_AUTOPILOT_INVALID
                and hb.type not in (mavlink.MAV_TYPE_GCS, mavlink.MAV_TYPE_ONBOARD_CONTROLLER))

    def vehicles(self) -> list[int]:
        return sorted(k for k in self.seen if self.is_vehicle(k))

    def supervisor_seen(self) -> bool:
        return self.supervisor_sysid in self.seen

    def rows(self, now: float) -> list[VehicleRow]:
        out = []
        for sysid in self.vehicles():
            s = self.seen[sysid]
            hb = s.heartbeat
            status = mavlink.enums["MAV_STATE"].get(hb.system_status)
            fault = self.fault.get(sysid, "-")
            if fault not in ("LOST", "HELD", "REWARM"):
                if self.detected.get(sysid) or (fault == "DETECTED" and sysid not in self.detected):
                    fault = "DETECTED"
                elif sysid in self.err or sysid in self.detected:
                    fault = "healthy"
            out.append(VehicleRow(
                sysid, mode_name(hb.base_mode, hb.custom_mode), bool(hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED),
                status.name.replace("MAV_STATE_", "") if status else str(hb.system_status),
                self.err.get(sysid, math.nan), self.fhat.get(sysid, math.nan), fault, now - s.last_t,
                self._rate(s, s.times, now), self._rate(s, s.lpos, now)))
        return out

    def table(self, now: float) -> list[str]:
        """The lines of the table (a header, one line per vehicle, the supervisor and its last messages)."""
        lines = [f"{'sysid':>5s} {'mode':<9s} {'armed':<5s} {'state':<9s} {'err[m]':>7s} {'|fhat|':>6s} "
                 f"{'fault':<9s} {'age[s]':>6s} {'msg/s':>6s} {'LPOS Hz':>7s}"]
        for r in self.rows(now):
            err = "-" if math.isnan(r.err_m) else f"{r.err_m:.3f}"
            fh = "-" if math.isnan(r.fhat) else f"{r.fhat:.2f}"
            lines.append(f"{r.sysid:5d} {r.mode:<9s} {'yes' if r.armed else 'no':<5s} {r.status:<9s} {err:>7s} "
                         f"{fh:>6s} {r.fault:<9s} {r.age_s:6.2f} {r.rate_hz:6.1f} {r.lpos_hz:7.1f}")
        sup = self.seen.get(self.supervisor_sysid)
        if sup is None:
            lines.append(f"supervisor (sysid {self.supervisor_sysid}): not seen")
        else:
            lines.append(f"supervisor (sysid {self.supervisor_sysid}): age {now - sup.last_t:.2f} s, "
                         f"{self._rate(sup, sup.times, now):.1f} msg/s")
        for src, text in self.texts:
            lines.append(f"  [{src}] {text}")
        return lines


# ----------------------------------------------------------------------------------------------------------
# a small blocking MAVLink-over-UDP socket

class UdpMav:
    """A UDP socket speaking MAVLink 2 with pymavlink: ``send(msg, addr)``, ``recv(timeout)`` -> [(msg, addr)].

    Datagrams carry whole packets, so each peer address gets its own parser (no cross-talk between vehicles).
    """

    def __init__(self, bind=("0.0.0.0", 0), *, source_system: int = 250, source_component: int = 190):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.bind(bind)
        except OSError as exc:
            self.sock.close()
            raise ScriptError(f"cannot listen on udp {bind[0]}:{bind[1]}: {exc.strerror or exc} "
                              f"(is another ground station already on that port?)", EXIT_FAILURE) from None
        self.sock.setblocking(False)
        self._mav = mavlink.MAVLink(None, srcSystem=source_system, srcComponent=source_component)
        self._parsers: dict[tuple, mavlink.MAVLink] = {}
        self.bad = 0

    @property
    def local_address(self) -> tuple[str, int]:
        return self.sock.getsockname()[:2]

    def send(self, msg, addr) -> None:
        data = msg.pack(self._mav)
        self._mav.seq = (self._mav.seq + 1) & 0xFF
        self.sock.sendto(data, addr)

    def recv(self, timeout: float) -> list[tuple[object, tuple]]:
        """Messages of the datagrams that arrive within ``timeout`` s (at least one datagram, or none)."""
        ready, _, _ = select.select([self.sock], [], [], max(0.0, timeout))
        out = []
        while ready:
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                break
            except ConnectionRefusedError:      # an ICMP port unreachable from an earlier send
                continue
            parser = self._parsers.get(addr)
            if parser is None:
                parser = self._parsers[addr] = mavlink.MAVLink(None)
                parser.robust_parsing = True
            try:
                msgs = parser.parse_buffer(data) or []
            except Exception:  # noqa: BLE001 - hostile bytes: counted, never raised
                self.bad += 1
                continue
            for m in msgs:
                if m.get_type() == "BAD_DATA":
                    self.bad += 1
                else:
                    out.append((m, addr))
            ready, _, _ = select.select([self.sock], [], [], 0)
        return out

    def close(self) -> None:
        self.sock.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def monotonic() -> float:
    return time.monotonic()


# ----------------------------------------------------------------------------------------------------------
# the SIM_ fault parameters (DESIGN §4, docs/sitl.md "Parameters")

@dataclass(frozen=True)
class FaultParam:
    name: str
    minimum: float
    maximum: float
    is_int: bool
    meaning: str
    allowed_extra: tuple = ()

    def check(self, value: float) -> None:
        if not math.isfinite(value):
            raise ScriptError(f"{self.name}: expected a finite number, got {value}")
        if self.is_int and value != int(value):
            raise ScriptError(f"{self.name}: expected an integer, got {value}")
        if not (self.minimum <= value <= self.maximum or value in self.allowed_extra):
            extra = "".join(f" or {v:g}" for v in self.allowed_extra)
            raise ScriptError(f"{self.name}: expected {self.minimum:g} .. {self.maximum:g}{extra}, got {value:g}")

    @property
    def param_type(self) -> int:
        return mavlink.MAV_PARAM_TYPE_INT32 if self.is_int else mavlink.MAV_PARAM_TYPE_REAL32


FAULT_PARAMS = {p.name: p for p in (
    FaultParam("SIM_FLT_AX", -30.0, 30.0, False, "additive fault u_a, north, m/s²"),
    FaultParam("SIM_FLT_AY", -30.0, 30.0, False, "additive fault u_a, east, m/s²"),
    FaultParam("SIM_FLT_AZ", -30.0, 30.0, False, "additive fault u_a, down, m/s²"),
    FaultParam("SIM_FLT_DELTA", 0.0, 1.0, False, "loss of effectiveness δ ∈ [0, 1]"),
    FaultParam("SIM_FLT_SHAPE", 0, 3, True, "0 constant, 1 sine, 2 ramp (per s), 3 one-minus-cos"),
    FaultParam("SIM_FLT_FREQ", 0.0, 10.0, False, "frequency of the sine / one-minus-cos, Hz"),
    FaultParam("SIM_FLT_START", 0.0, 1e6, False, "onset in flight time, s; −1 = at the change", (-1.0,)),
    FaultParam("SIM_DIST_MAX", 0.0, 10.0, False, "wind bound d̄ on ‖d‖, m/s²"),
    FaultParam("SIM_DIST_SEED", 0, 2 ** 24, True, "seed of the wind generator"),
)}

SHAPES = {"const": 0, "constant": 0, "sine": 1, "ramp": 2, "omc": 3, "one-minus-cos": 3}
