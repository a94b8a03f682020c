"""mavform campaign --scheduler at an address that is no Dask scheduler: a listener that accepts and never
answers, an HTTP server (a scheduler's dashboard port), a refused port. Each is one line naming --scheduler and
exit code 2 within the connect timeout, SIGTERM while the handshake waits ends the command at once, and --out is
never written (the same command with the right address then runs). Real sockets on 127.0.0.1, ports bound to 0
by the test; the commands run as subprocesses so that a hang is a bounded failure, not a stuck test."""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import threading

import pytest

from processes import LOCALHOST, stop_process

ENV = {**os.environ, "PYTHONUNBUFFERED": "1"}


def _campaign(out, address: str, *extra: str) -> list[str]:
    return [sys.executable, "-m", "mavform.cli", "campaign", "--runs", "2", "--out", str(out), "--scheduler",
            address, *extra]


@contextlib.contextmanager
def _listener(reply: bytes | None = None):
    """A TCP listener on 127.0.0.1:0 that accepts every connection; with ``reply``: reads what comes, sends
    ``reply`` and hangs up (an HTTP server's answer to bytes it cannot parse), else keeps it open in silence.
    Yields (address, accepted: threading.Event)."""
    server = socket.socket()
    server.bind((LOCALHOST, 0))
    server.listen(8)
    accepted, conns = threading.Event(), []

    def serve():
        while True:
            try:
                conn, _ = server.accept()
            except OSError:                           # closed by the test
                return
            accepted.set()
            if reply is None:
                conns.append(conn)
                continue
            with conn:
                conn.settimeout(5)
                with contextlib.suppress(OSError):
                    conn.recv(65536)
                    conn.sendall(reply)

    thread = threading.Thread(target=serve, name="listener", daemon=True)
    thread.start()
    try:
        yield f"tcp://{LOCALHOST}:{server.getsockname()[1]}", accepted
    finally:
        server.close()
        thread.join(5)
        for conn in conns:
            conn.close()


def _one_error_line(stderr: str) -> str:
    lines = [line for line in stderr.splitlines() if line.strip()]
    assert len(lines) == 1, stderr[-3000:]
    return lines[0]


@pytest.mark.timeout(60)
def test_a_listener_that_never_answers_is_one_line_within_the_connect_timeout(tmp_path):
    """Was: a hang forever (the TCP connect succeeded; Dask's handshake read has no timeout)."""
    with _listener() as (address, accepted):
        # timeout=40: the hang it replaces fails here; the time itself is not asserted (a shared machine)
        done = subprocess.run(_campaign(tmp_path / "c", address, "--connect-timeout", "2"), capture_output=True,
                              text=True, env=ENV, timeout=40)
        assert accepted.is_set()
    line = _one_error_line(done.stderr)
    assert done.returncode == 2, done.stderr[-3000:]
    assert line.startswith(f"mavform campaign: error: --scheduler {address}: no answer in Dask's protocol within 2 s")
    assert not (tmp_path / "c").exists()


@pytest.mark.timeout(60)
def test_sigterm_while_the_handshake_waits_stops_at_once(tmp_path):
    """Was: SIGTERM ignored (the handler only sets a flag; Client() waited on) and the process alive 120 s later.
    The default 30 s timeout: the stop, not the timeout, must end it."""
    with _listener() as (address, accepted):
        proc = subprocess.Popen(_campaign(tmp_path / "c", address), stdout=subprocess.PIPE,
                                stderr=subprocess.STDOUT, text=True, env=ENV)
        try:
            assert accepted.wait(30), "the campaign never connected"      # it waits in the handshake now
            proc.send_signal(signal.SIGTERM)
            # within 20 s, before the 30 s connect timeout could have ended it: the stop did (and says so below)
            assert proc.wait(20) == 128 + signal.SIGTERM
        finally:
            stop_process(proc, signal.SIGKILL, 5)
        out = proc.stdout.read()
    assert "stopped before the first draw; nothing written" in out, out[-3000:]
    assert "Traceback" not in out and not (tmp_path / "c").exists()


@pytest.mark.timeout(60)
def test_an_http_server_is_named_not_dask_and_out_is_not_written(tmp_path):
    """Was: 'out of memory (Unable to allocate 3.07 EiB ...); a shorter --duration ...' (the bytes 'HTTP/1.1' read
    as a frame length), with --out already written, so the corrected command said 'not empty; add --resume'."""
    out = tmp_path / "c"
    out.mkdir()                                       # an empty folder given as --out stays empty
    with _listener(b"HTTP/1.1 400 Bad Request\r\nContent-Length: 0\r\nConnection: close\r\n\r\n") as (address, _):
        done = subprocess.run(_campaign(out, address), capture_output=True, text=True, env=ENV, timeout=40)
    line = _one_error_line(done.stderr)
    assert done.returncode == 2, done.stderr[-3000:]
    assert line.startswith(f"mavform campaign: error: --scheduler {address}: does not speak Dask's protocol"), line
    assert "8786" in line and "dashboard" in line and "memory" not in line and "--duration" not in line
    assert list(out.iterdir()) == []


@pytest.mark.timeout(60)
def test_a_refused_port_is_one_line_and_out_is_not_written(tmp_path):
    with socket.socket() as held:                     # bound, not listening: connections to it are refused
        held.bind((LOCALHOST, 0))
        address = f"tcp://{LOCALHOST}:{held.getsockname()[1]}"
        done = subprocess.run(_campaign(tmp_path / "c", address, "--connect-timeout", "1"), capture_output=True,
                              text=True, env=ENV, timeout=40)
    line = _one_error_line(done.stderr)
    assert done.returncode == 2, done.stderr[-3000:]
    assert line.startswith(f"mavform campaign: error: --scheduler {address}: cannot connect"), line
    assert not (tmp_path / "c").exists()
