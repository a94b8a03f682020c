"""Subprocess helpers for the integration tests: stop a process cleanly, read its stdout lines, find the UDP port
it bound, wait for a condition or a ``gcs_scripts/monitor`` table. Linux (``/proc``) for the port lookup.

:class:`ProcessOutput` — a subprocess's stdout lines, read by a thread; ``wait_line(pattern, timeout, what)``.
:func:`udp_port_bound_by` — the UDP port a process (or a descendant) bound on a host, waited for.
:func:`wait_until` — poll a condition on something observable (a file), bounded, with a message.
:func:`wait_monitor_table` — the first table of a running ``gcs_scripts/monitor`` that satisfies a condition.
"""

from __future__ import annotations

import contextlib
import os
import re
import socket
import struct
import threading
import time
from pathlib import Path

LOCALHOST = "127.0.0.1"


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
        try:
            for line in iter(self.proc.stdout.readline, ""):
                with self._cond:
                    self.lines.append(line.rstrip("\n"))
                    self._cond.notify_all()
        except (ValueError, OSError):       # the pipe closed under us (communicate() or the test's cleanup)
            pass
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
