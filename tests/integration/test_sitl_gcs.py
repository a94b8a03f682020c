"""Real ground-station and command-line checks of the SITL fleet: MAVProxy as a process, the per-vehicle port
plan, and ``mavform-sitl`` itself."""

from __future__ import annotations

import asyncio
import os
import re
import shutil
import signal
import subprocess
import sys

import pytest
from pymavlink.dialects.v20 import common as mavlink

from sitl.fleet import Fleet, FleetOptions

MAVPROXY = shutil.which("mavproxy.py")


@pytest.mark.skipif(MAVPROXY is None, reason="mavproxy.py is not installed (pip install mavproxy)")
async def test_mavproxy_detects_every_vehicle(scenario, tmp_path):
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        gcs_port = s.getsockname()[1]
    opts = FleetOptions(gcs_addr=("127.0.0.1", gcs_port), gcs_base_port=0, sup_base_port=0,
                        sup_target_base_port=gcs_port + 1 if gcs_port < 65000 else 1024, sup_single_port=True)
    proc = await asyncio.create_subprocess_exec(
        "timeout", "-s", "INT", "40", MAVPROXY, f"--master=udpin:127.0.0.1:{gcs_port}", "--daemon",
        "--non-interactive", "--source-system=250", "--cmd=set param_ftp False", "--state-basedir", str(tmp_path),
        stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.STDOUT, cwd=tmp_path,
        env={**os.environ, "PYTHONUNBUFFERED": "1"})
    detected: set[int] = set()
    lines = []
    try:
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
        if proc.returncode is None:
            proc.send_signal(signal.SIGINT)
            try:
                async with asyncio.timeout(10):
                    await proc.wait()
            except TimeoutError:
                proc.kill()
                await proc.wait()
    assert detected == set(range(1, 6)), "".join(lines[-30:])


def _free_block(n):
    import socket

    for _ in range(100):
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.bind(("127.0.0.1", 0))
            base = s.getsockname()[1]
        if base + 2 * n > 65000 or 14500 <= base <= 18700:
            continue
        socks = []
        try:
            for p in range(base, base + 2 * n):
                sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                socks.append(sock)
                sock.bind(("127.0.0.1", p))
            return base
        except OSError:
            continue
        finally:
            for sock in socks:
                sock.close()
    pytest.skip("no block of free consecutive UDP ports")


class _Collect(asyncio.DatagramProtocol):
    def __init__(self):
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True
        self.sysids = set()

    def datagram_received(self, data, addr):
        for m in self.parser.parse_buffer(data) or []:
            if m.get_type() != "BAD_DATA":
                self.sysids.add(m.get_srcSystem())


async def test_port_plan_per_vehicle(scenario):
    n = 5
    base = _free_block(n)
    loop = asyncio.get_running_loop()
    receivers = []
    try:
        for k in range(n):
            t, p = await loop.create_datagram_endpoint(_Collect, local_addr=("127.0.0.1", base + k))
            receivers.append((t, p))
        opts = FleetOptions(gcs_addr=("127.0.0.1", base), gcs_base_port=0, sup_base_port=base + n,
                            sup_target_base_port=base, speedup=4.0)
        async with asyncio.timeout(20), Fleet(scenario, opts) as fleet:
            assert fleet.sup_ports == [base + n + k for k in range(n)]
            assert not fleet.single_sup_port
            await fleet.wait_time(1.0)
            await asyncio.sleep(0.05)
        for k, (_, p) in enumerate(receivers):
            # port base+k hears vehicle k on the supervisor link (port base also gets the GCS link of all)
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
                "--rt-priority"):
        assert opt in res.stdout


@pytest.mark.parametrize("args, word", [
    (["--speedup", "0"], "--speedup"),
    (["--scenario", "/nonexistent.toml"], "scenario"),
    (["--followers", "0"], "followers"),
    (["--rate-hz", "-5"], "--rate-hz"),
    (["--rt-priority", "100"], "--rt-priority"),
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
