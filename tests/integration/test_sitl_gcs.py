"""Real ground-station and command-line checks of the SITL fleet: MAVProxy as a process, the per-vehicle port
plan, and ``mavform-sitl`` itself."""

from __future__ import annotations

import asyncio
import contextlib
import os
import re
import shutil
import signal
import subprocess
import sys

import pytest
from pymavlink.dialects.v20 import common as mavlink

from conftest import LOCALHOST, MavClient
from processes import udp_port_bound_by
from sitl.fleet import Fleet, FleetError, FleetOptions

MAVPROXY = shutil.which("mavproxy.py")


@pytest.mark.skipif(MAVPROXY is None, reason="mavproxy.py is not installed (pip install mavproxy)")
async def test_mavproxy_detects_every_vehicle(scenario, tmp_path):
    # MAVProxy binds its own --master socket: on port 0, read back from the kernel's table (it does not print it);
    # the supervisor link goes to a socket this test keeps open (nobody answers: the vehicles stay DISARMED)
    proc = await asyncio.create_subprocess_exec(
        "timeout", "-s", "INT", "40", MAVPROXY, "--master=udpin:127.0.0.1:0", "--daemon",
        "--non-interactive", "--source-system=250", "--cmd=set param_ftp False", "--state-basedir", str(tmp_path),
        stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.STDOUT, cwd=tmp_path,
        env={**os.environ, "PYTHONUNBUFFERED": "1"})
    sup_sink = await MavClient.open(1)
    detected: set[int] = set()
    lines = []
    try:
        gcs_port = await asyncio.to_thread(udp_port_bound_by, proc, LOCALHOST, 30.0, "MAVProxy --master")
        opts = FleetOptions(gcs_addr=(LOCALHOST, gcs_port), gcs_base_port=0, sup_base_port=0,
                            sup_target_base_port=sup_sink.ports[0], sup_single_port=True)
        async with asyncio.timeout(35), Fleet(scenario, opts) as fleet:
            n = len(fleet.model)
            while detected != set(range(1, n + 1)):
                line = (await proc.stdout.readline()).decode(errors="replace")
                if not line:
                    break
                lines.append(line)
                m = re.search(r"Detected vehicle (\d+):(\d+)", line)
                if m and m.group(2) == "1":
                    detected.add(int(m.group(1)))
    finally:
        sup_sink.close()
        if proc.returncode is None:
            proc.send_signal(signal.SIGINT)
            try:
                async with asyncio.timeout(10):
                    await proc.wait()
            except TimeoutError:
                proc.kill()
                await proc.wait()
    assert detected == set(range(1, 6)), "".join(lines[-30:])
    assert sup_sink.sysids() == set(range(1, 6))       # and the supervisor link reached the test's socket


async def _open_consecutive(n: int, protocol_factory, attempts: int = 50):
    """``n`` UDP endpoints on 127.0.0.1 ports base..base+n-1, kept open: base is a port the kernel gave (bound to
    0), the next ones are bound directly; if one is taken, everything is closed and another base is tried."""
    loop = asyncio.get_running_loop()
    for _ in range(attempts):
        first = await loop.create_datagram_endpoint(protocol_factory, local_addr=(LOCALHOST, 0))
        base = first[0].get_extra_info("sockname")[1]
        opened = [first]
        try:
            if base + n - 1 > 65535:
                continue
            for p in range(base + 1, base + n):
                opened.append(await loop.create_datagram_endpoint(protocol_factory, local_addr=(LOCALHOST, p)))
            return base, opened
        except OSError:
            continue
        finally:
            if len(opened) < n:
                for t, _ in opened:
                    t.close()
    raise AssertionError(f"no block of {n} consecutive free UDP ports on {LOCALHOST} in {attempts} attempts")


class _Collect(asyncio.DatagramProtocol):
    def __init__(self):
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True
        self.sysids = set()
        self.changed = asyncio.Event()

    def datagram_received(self, data, addr):
        for m in self.parser.parse_buffer(data) or []:
            if m.get_type() != "BAD_DATA" and m.get_srcSystem() not in self.sysids:
                self.sysids.add(m.get_srcSystem())
                self.changed.set()


async def test_port_plan_per_vehicle(scenario):
    """Vehicle k sends to target+k and binds base+k. The targets are a block this test holds; the fleet's own
    block cannot be held for it (it binds the ports itself), so the fleet's bind is the check: a base where some
    port is taken fails with FleetError at once and the next block is tried, never a port released and hoped."""
    n = 5
    target_base, receivers = await _open_consecutive(n, _Collect)
    try:
        fleet = None
        async with contextlib.AsyncExitStack() as stack:
            for attempt in range(50):
                # a base the kernel just handed out (held while the fleet binds the n ports above it)
                probe, _ = await asyncio.get_running_loop().create_datagram_endpoint(
                    asyncio.DatagramProtocol, local_addr=(LOCALHOST, 0))
                base = probe.get_extra_info("sockname")[1] + 1
                try:
                    if base + n - 1 > 65535:
                        continue
                    opts = FleetOptions(gcs_addr=(LOCALHOST, target_base), gcs_base_port=0, sup_base_port=base,
                                        sup_target_base_port=target_base, speedup=4.0)
                    fleet = await stack.enter_async_context(Fleet(scenario, opts))
                    break
                except FleetError:
                    continue
                finally:
                    probe.close()
            assert fleet is not None, "no block of 5 free consecutive UDP ports for the fleet in 50 attempts"
            assert fleet.sup_ports == [base + k for k in range(n)]
            assert not fleet.single_sup_port
            async with asyncio.timeout(20):
                await fleet.wait_time(1.0)
                for k, (_, p) in enumerate(receivers):      # every target port hears its vehicle
                    while k + 1 not in p.sysids:
                        p.changed.clear()
                        await p.changed.wait()
        for k, (_, p) in enumerate(receivers):
            # port target+k hears vehicle k on the supervisor link (port target also gets the GCS link of all)
            assert k + 1 in p.sysids
            if k > 0:
                assert p.sysids == {k + 1}
    finally:
        for t, _ in receivers:
            t.close()


def test_single_port_above_ten_vehicles(scenario):
    fleet = Fleet(scenario, FleetOptions(followers=11))
    assert fleet.single_sup_port and {t[1] for t in fleet.sup_targets} == {14540}
    fleet = Fleet(scenario, FleetOptions(followers=9))
    assert not fleet.single_sup_port and fleet.sup_targets[9][1] == 14549


def _cli(*args, timeout=30):
    return subprocess.run([sys.executable, "-m", "sitl.cli", *args], capture_output=True, text=True,
                          timeout=timeout)


def test_cli_help_explains_every_option():
    res = _cli("--help")
    assert res.returncode == 0
    for opt in ("--scenario", "--followers", "--speedup", "--lockstep", "--lockstep-timeout", "--bind", "--gcs",
                "--gcs-base-port", "--sup-base-port", "--sup-target", "--rate-hz", "--duration", "--seed",
                "--rt-priority", "--autopilot"):
        assert opt in res.stdout


@pytest.mark.parametrize("args, word", [
    (["--speedup", "0"], "--speedup"),
    (["--scenario", "/nonexistent.toml"], "scenario"),
    (["--followers", "0"], "followers"),
    (["--rate-hz", "-5"], "--rate-hz"),
    (["--rt-priority", "100"], "--rt-priority"),
    (["--autopilot", "inav"], "--autopilot"),
])
def test_cli_bad_input_one_line_exit_2(args, word):
    res = _cli(*args)
    assert res.returncode == 2
    assert len(res.stderr.strip().splitlines()) == 1 and word in res.stderr
    assert "Traceback" not in res.stderr


def test_cli_runs_for_a_duration_and_closes():
    res = _cli("--gcs-base-port", "0", "--sup-base-port", "0", "--gcs", "127.0.0.1:9", "--sup-target",
               "127.0.0.1:9", "--sup-single-port", "--speedup", "20", "--duration", "1")
    assert res.returncode == 0, res.stderr
    assert "stopped at t=1.00" in res.stdout


def test_cli_says_a_gcs_host_that_does_not_resolve_and_what_was_lost():
    """A typo in --gcs (a name that does not resolve: .invalid never does, RFC 2606) ran silently before, the
    GCS never receiving a datagram: now one warning line at start-up, and the stop line counts the datagrams
    the system refused. A name is still looked up at every send (a GCS container that starts later is
    reached), so it is a warning, not an error; sup-target 127.0.0.1 resolves and is not named."""
    res = _cli("--gcs-base-port", "0", "--sup-base-port", "0", "--gcs", "no-such-gcs.invalid:14550",
               "--sup-target", "127.0.0.1:9", "--sup-single-port", "--speedup", "20", "--duration", "1")
    assert res.returncode == 0, res.stderr
    warned = [line for line in res.stderr.splitlines() if "does not resolve" in line]
    assert warned == [line for line in res.stderr.splitlines() if line.strip()]
    assert len(warned) == 1 and "--gcs host 'no-such-gcs.invalid'" in warned[0], res.stderr
    stop = [line for line in res.stdout.splitlines() if "stopped at t=1.00" in line]
    assert stop and "datagrams the system refused to send" in stop[0]
    assert "refused" not in _cli("--gcs-base-port", "0", "--sup-base-port", "0", "--gcs", "localhost:9",
                                 "--sup-target", "127.0.0.1:9", "--sup-single-port", "--speedup", "20",
                                 "--duration", "0.5").stdout


def test_cli_ardupilot_profile_announces_itself():
    res = _cli("--gcs-base-port", "0", "--sup-base-port", "0", "--gcs", "127.0.0.1:9", "--sup-target",
               "127.0.0.1:9", "--sup-single-port", "--speedup", "20", "--duration", "0.5", "--autopilot", "ardupilot")
    assert res.returncode == 0, res.stderr
    assert "autopilot ardupilot" in res.stdout.splitlines()[0]
    assert "px4" in _cli("--help").stdout and "ardupilot" in _cli("--help").stdout


def test_cli_ctrl_c_is_clean():
    proc = subprocess.Popen([sys.executable, "-m", "sitl.cli", "--gcs-base-port", "0", "--sup-base-port", "0",
                             "--gcs", "127.0.0.1:9", "--sup-target", "127.0.0.1:9", "--sup-single-port"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert "vehicles" in proc.stdout.readline()
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=15)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0 and "Traceback" not in err
