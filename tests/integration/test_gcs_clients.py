"""Real ground-station clients against the fleet's two autopilot profiles (issue 11): a MAVProxy process changing
a follower's mode, MAVSDK 4.x reading and writing parameters and commanding hold and return-to-launch, and the
README's MAVSDK snippet run as written (only its port changed to one the test chose).

The vehicles stay DISARMED (their physics frozen), so nothing flies and no lockstep is needed; every outcome is read
from the vehicle itself: its HEARTBEAT on the supervisor link (a socket the test holds) and its parameter table.
Ports: MAVProxy binds port 0 and the test reads it from the kernel; MAVSDK's ``udpin`` port is one the kernel just
handed out (bound to 0 and released); the fleet binds ephemeral ports.
"""

from __future__ import annotations

import asyncio
import os
import re
import shutil
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import LOCALHOST, MavClient, accel_responder
from processes import ProcessOutput, stop_process, udp_port_bound_by
from sitl.autopilot import Mode
from sitl.fleet import Fleet, FleetOptions
from sitl.profiles import profile

ROOT = Path(__file__).resolve().parents[2]
MAVPROXY = shutil.which("mavproxy.py")
try:
    import mavsdk
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.param import ParamAsync
    MAVSDK_4 = int(mavsdk.__version__.split(".")[0]) >= 4
except ImportError:          # a third-party client, not a project import
    MAVSDK_4 = False


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind((LOCALHOST, 0))
        return s.getsockname()[1]


def _fleet_options(gcs_port: int, sup: MavClient, autopilot: str) -> FleetOptions:
    return FleetOptions(gcs_addr=(LOCALHOST, gcs_port), gcs_base_port=0, sup_base_port=0,
                        sup_target_base_port=sup.ports[0], sup_single_port=True, followers=1, autopilot=autopilot)


async def _heartbeat_mode(sup: MavClient, sysid: int, custom_mode: int, timeout: float, start: int = 0):
    return await sup.wait_for(lambda r: r.type == "HEARTBEAT" and r.sysid == sysid
                              and r.msg.custom_mode == custom_mode, timeout, start)


@pytest.mark.timeout(90)
@pytest.mark.skipif(MAVPROXY is None, reason="mavproxy.py is not installed (pip install mavproxy)")
@pytest.mark.parametrize("autopilot, modes", [("px4", ("LOITER", "RTL", "OFFBOARD")),
                                              ("ardupilot", ("LOITER", "RTL", "GUIDED"))])
async def test_mavproxy_sets_a_followers_mode(scenario, tmp_path, autopilot, modes):
    """``gcs_scripts/mavproxy_fleet`` (MAVProxy with its console on a pipe) types ``vehicle 2`` and ``mode NAME``;
    the follower's HEARTBEAT shows each mode. PX4's OFFBOARD needs a setpoint stream: the test's supervisor
    stand-in answers every LOCAL_POSITION_NED of sysid 2 with a setpoint from the start."""
    prof = profile(autopilot)
    internal = {"LOITER": Mode.LOITER, "RTL": Mode.RTL, "OFFBOARD": Mode.OFFBOARD, "GUIDED": Mode.OFFBOARD}
    proc = subprocess.Popen(["timeout", "-s", "INT", "80", sys.executable, str(ROOT / "gcs_scripts" / "mavproxy_fleet"),
                             "--master", "udpin:127.0.0.1:0", "--log-dir", str(tmp_path)],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            cwd=tmp_path, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    out = ProcessOutput(proc, "MAVProxy")
    sup = await MavClient.open(1, system_id=251, component_id=191, responder=accel_responder(sysids={2}))

    def type_line(line: str) -> None:
        proc.stdin.write(line + "\n")
        proc.stdin.flush()
    try:
        gcs_port = await asyncio.to_thread(udp_port_bound_by, proc, LOCALHOST, 30.0, "MAVProxy --master")
        async with asyncio.timeout(60), Fleet(scenario, _fleet_options(gcs_port, sup, autopilot)):
            await asyncio.to_thread(out.wait_line, r"Detected vehicle 2:1", 30, "MAVProxy detects sysid 2")
            type_line("vehicle 2")
            await asyncio.to_thread(out.wait_line, r"Set vehicle 2", 10, "MAVProxy selects sysid 2")
            for name in modes:
                start = len(sup.messages)
                type_line(f"mode {name}")
                rec = await _heartbeat_mode(sup, 2, prof.custom_mode(internal[name]), 15, start)
                assert rec.msg.autopilot == prof.mav_autopilot
                await asyncio.to_thread(out.wait_line, rf"Mode {name}\s*$", 10, f"MAVProxy shows Mode {name}")
    finally:
        sup.close()
        stop_process(proc)
    text = "\n".join(out.lines)
    assert "ERROR in command" not in text and "fence breach" not in text, text[-3000:]
    assert len(re.findall(r"DO_SET_MODE: ACCEPTED", text)) >= len(modes), text[-3000:]


@pytest.mark.timeout(60)
@pytest.mark.skipif(not MAVSDK_4, reason="MAVSDK 4.x (pip install 'mavsdk>=4') is not installed")
@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
async def test_mavsdk_params_hold_and_return_to_launch(scenario, autopilot):
    prof = profile(autopilot)
    port = _free_udp_port()
    sup = await MavClient.open(1)
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    try:
        async with asyncio.timeout(45), Fleet(scenario, _fleet_options(port, sup, autopilot)) as fleet, \
                Mavsdk(config) as sdk:
            await sdk.add_any_connection(f"udpin://{LOCALHOST}:{port}")
            system = await sdk.first_autopilot(timeout_s=20.0)
            assert system is not None, "MAVSDK found no autopilot"
            sysid = await system.get_system_id()
            vehicle = fleet.model.vehicles[sysid - 1]
            param, action = ParamAsync(system), ActionAsync(system)
            assert await param.get_param_int("MAV_SYS_ID" if autopilot == "px4" else "SYSID_THISMAV") == sysid
            await param.set_param_int("SIM_DIST_SEED", 4242)
            assert await param.get_param_int("SIM_DIST_SEED") == 4242 and vehicle.params["SIM_DIST_SEED"] == 4242
            radius = prof.loiter_radius_param
            await param.set_param_float(radius, 120.5)
            assert await param.get_param_float(radius) == pytest.approx(120.5) and vehicle.params[radius] == 120.5
            start = len(sup.messages)
            await action.hold()
            assert vehicle.mode is Mode.LOITER
            await _heartbeat_mode(sup, sysid, prof.custom_mode(Mode.LOITER), 5, start)
            start = len(sup.messages)
            await action.return_to_launch()
            assert vehicle.mode is Mode.RTL
            await _heartbeat_mode(sup, sysid, prof.custom_mode(Mode.RTL), 5, start)
    finally:
        sup.close()


def readme_mavsdk_snippet() -> str:
    """The ```python block of README.md's MAVSDK bullet."""
    text = (ROOT / "README.md").read_text()
    m = re.search(r"\* \*\*MAVSDK\*\*.*?```python\n(.*?)```", text, re.S)
    assert m, "README.md: no ```python block after the MAVSDK bullet"
    return m.group(1)


@pytest.mark.timeout(60)
@pytest.mark.skipif(not MAVSDK_4, reason="MAVSDK 4.x (pip install 'mavsdk>=4') is not installed")
async def test_readme_mavsdk_snippet_runs_as_written(scenario, tmp_path):
    code = readme_mavsdk_snippet()
    assert code.count("udpin://0.0.0.0:14550") == 1, code
    port = _free_udp_port()
    script = tmp_path / "snippet.py"
    script.write_text(code.replace("udpin://0.0.0.0:14550", f"udpin://0.0.0.0:{port}"))
    sup = await MavClient.open(1)
    try:
        async with Fleet(scenario, _fleet_options(port, sup, "px4")):
            proc = await asyncio.create_subprocess_exec(
                sys.executable, str(script), stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE,
                cwd=tmp_path)
            try:
                async with asyncio.timeout(40):
                    stdout, stderr = await proc.communicate()
            finally:
                if proc.returncode is None:
                    proc.kill()
                    await proc.wait()
    finally:
        sup.close()
    assert proc.returncode == 0, stderr.decode()[-2000:]
    assert re.search(r"connected to sysid [12]\b", stdout.decode()), stdout.decode()
    assert "latitude_deg" in stdout.decode() and "47.39" in stdout.decode(), stdout.decode()
