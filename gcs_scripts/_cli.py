"""The command-line plumbing the ground-station scripts of ``gcs_scripts/`` share (see docs/gcs.md).

* :class:`ScriptError` and :func:`run` — one clear line on stderr, exit 2 for bad input / 1 for a failure at run
  time, never a traceback; Ctrl-C exits 130.
* :class:`ArgParser` — argparse with a one-line error.
* :func:`parse_endpoint` — ``udpin:HOST:PORT`` / ``udp:HOST:PORT`` / ``HOST:PORT`` / ``:PORT`` / ``PORT``
  (:func:`mavform.link.ports.parse_host_port`).
* :func:`check_param` — a ``SIM_*`` value checked against the one table (:mod:`mavform.link.params`).
* :class:`UdpMav` — a blocking UDP socket with a pymavlink parser per peer and receive timeouts.

The pure state behind ``monitor`` is in ``_fleetview.py``.
"""

from __future__ import annotations

import argparse
import errno
import select
import socket
import sys
import time

import _checkout  # noqa: F401  (the checkout on sys.path, before the mavform imports)
from pymavlink.dialects.v20 import common as mavlink

from mavform.link import params, ports
from mavform.supervisor.state import SUPERVISOR_SYSID  # noqa: F401  (the supervisor's default sysid)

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


#: The GCS port as a listening endpoint (where the fleet's GCS link sends by default).
GCS_LISTEN = f"udpin:0.0.0.0:{ports.GCS_PORT}"


def parse_endpoint(text: str, default_host: str = ports.DEFAULT_HOST) -> tuple[str, int]:
    """``udpin:0.0.0.0:14550``, ``udp:h:p``, ``h:p``, ``:p`` or ``p`` -> (host, port)."""
    try:
        return ports.parse_host_port(text, default_host)
    except ValueError:
        raise ScriptError(f"expected [udpin:]HOST:PORT with a port 1..65535 (e.g. {GCS_LISTEN}), "
                          f"got {text!r}") from None


def check_param(name: str, value: float) -> float:
    """A ``SIM_*`` value as the vehicle will accept it (:func:`mavform.link.params.check_param`), else a
    :class:`ScriptError` naming the parameter, its range and the value."""
    try:
        return params.check_param(name, value)
    except ValueError as exc:
        raise ScriptError(str(exc)) from None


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
        except socket.gaierror as exc:          # a host name that does not resolve: the user's input
            self.sock.close()
            raise ScriptError(f"cannot listen on udp {bind[0]}:{bind[1]}: host {bind[0]!r} does not resolve "
                              f"({exc.strerror or exc})") from None
        except OSError as exc:
            self.sock.close()
            hint = " (is another ground station already on that port?)" if exc.errno == errno.EADDRINUSE else ""
            raise ScriptError(f"cannot listen on udp {bind[0]}:{bind[1]}: {exc.strerror or exc}{hint}",
                              EXIT_FAILURE) from None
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
