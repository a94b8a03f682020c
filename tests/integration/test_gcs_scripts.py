"""The ground-station scripts of ``gcs_scripts/`` as real processes against a running fleet and supervisor.

* MAVProxy started by ``gcs_scripts/mavproxy_fleet`` detects every vehicle; a fault injected by
  ``gcs_scripts/inject_fault`` (parameter protocol, confirmed by read-back) makes the supervisor send a STATUSTEXT,
  which MAVProxy receives (forwarded to its ``--monitor-port`` output and written to its tlog);
  ``gcs_scripts/monitor --once`` on that output lists every sysid; ``plot_tlog`` draws the MAVProxy tlog.
* ``plot_tlog`` turns the tlog of ``mavform demo`` into non-trivial PNGs.
* Bad input: one line, exit 2, no traceback.

Every process runs under a wall-clock bound and is killed in ``finally``; every socket binds port 0 and the port
comes back from its owner (see ``tests/conftest.py``); waits are for a message, a line or a table, bounded.
"""

from __future__ import annotations

import contextlib
import os
import re
import select
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mavlink

from processes import ProcessOutput, stop_process, udp_port_bound_by, wait_monitor_table

ROOT = Path(__file__).resolve().parents[2]
SCRIPTS = ROOT / "gcs_scripts"
MAVPROXY = shutil.which("mavproxy.py")
from mavform.supervisor.state import SUPERVISOR_SYSID  # noqa: E402
OFFBOARD = 6 << 16
FIGURES = ("fig3_trajectories_3d.png", "fig4_proposed.png", "fig7_funnel.png", "fig8_faults.png",
           "fig_triggers.png", "fig6_error_bars.png")


def script(name: str, *args: str) -> list[str]:
    return [sys.executable, str(SCRIPTS / name), *args]


def run_script(name: str, *args: str, timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run(script(name, *args), capture_output=True, text=True, timeout=timeout, cwd=ROOT)


class Listener:
    """A raw pymavlink UDP listener on 127.0.0.1 port 0 (the test's own eyes, independent of the scripts).

    A thread reads the socket all the time, so nothing is dropped while the test is blocked (MAVProxy forwards
    some 500 datagrams/s: a socket left unread for a second, during ``inject_fault``, overflowed and lost the very
    STATUSTEXT awaited). :meth:`close` reads what is still queued before closing.
    """

    def __init__(self, port: int = 0):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        with contextlib.suppress(OSError):
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
        self.sock.bind(("127.0.0.1", port))
        self.sock.setblocking(False)
        self.port = self.sock.getsockname()[1]
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True
        self.messages: list = []                  # (arrival time.time(), message)
        self._cond = threading.Condition()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"listener :{self.port}", daemon=True)
        self._thread.start()

    def _drain(self) -> None:
        while True:
            try:
                data, _ = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return
            now = time.time()
            msgs = [m for m in self.parser.parse_buffer(data) or [] if m.get_type() != "BAD_DATA"]
            with self._cond:
                self.messages.extend((now, m) for m in msgs)
                self._cond.notify_all()

    def _run(self) -> None:
        while not self._stop.is_set():
            ready, _, _ = select.select([self.sock], [], [], 0.1)
            if ready:
                self._drain()
        self._drain()

    def texts(self) -> list[str]:
        with self._cond:
            return [_text(m.text) for _, m in self.messages if m.get_type() == "STATUSTEXT"]

    def wait(self, predicate, timeout: float, what: str, procs=()):
        deadline = time.monotonic() + timeout
        i = 0
        with self._cond:
            while True:
                while i < len(self.messages):
                    if predicate(self.messages[i][1]):
                        return self.messages[i]
                    i += 1
                for p in procs:
                    if p.poll() is not None:
                        err = p.stderr.read()[-1500:] if p.stderr is not None else ""
                        pytest.fail(f"{what}: {' '.join(map(str, p.args[3:6]))} exited early with {p.returncode}: "
                                    f"{err}")
                left = deadline - time.monotonic()
                if left <= 0:
                    break
                self._cond.wait(min(left, 0.5))
            modes = {m.get_srcSystem(): (m.custom_mode, m.base_mode) for _, m in self.messages
                     if m.get_type() == "HEARTBEAT"}
            texts = [_text(m.text) for _, m in self.messages if m.get_type() == "STATUSTEXT"][-8:]
        pytest.fail(f"timed out after {timeout} s waiting for {what}; heartbeats (custom_mode, base_mode) {modes}; "
                    f"last texts {texts}")

    def close(self):
        if not self._stop.is_set():
            self._stop.set()
            self._thread.join(5)
            self.sock.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def _stop(proc: subprocess.Popen, sig=signal.SIGINT, timeout: float = 10) -> None:
    stop_process(proc, sig, timeout)


def _text(value) -> str:
    return (value.decode("ascii", "replace") if isinstance(value, (bytes, bytearray)) else value).rstrip("\x00")


def assert_good_png(path: Path) -> None:
    """The file exists, is a sizeable PNG and is not blank (enough non-background pixels, some contrast)."""
    import matplotlib.image as mpimg
    import numpy as np

    assert path.is_file(), f"{path} missing"
    assert path.stat().st_size > 15_000, f"{path}: only {path.stat().st_size} bytes"
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    img = mpimg.imread(path)
    assert img.ndim == 3 and img.shape[0] > 200 and img.shape[1] > 200
    rgb = img[..., :3]
    ink = np.mean(np.any(rgb < 0.9, axis=-1))
    assert ink > 0.01 and rgb.std() > 0.05, f"{path}: looks blank (ink {ink:.3f}, std {rgb.std():.3f})"


# ----------------------------------------------------------------------------------------------------------
@pytest.mark.timeout(120)
@pytest.mark.skipif(MAVPROXY is None, reason="mavproxy.py is not installed (pip install mavproxy)")
def test_mavproxy_fleet_sees_every_vehicle_and_the_supervisor_fault_text(tmp_path):
    """Every process binds port 0 where it listens and the port comes back from it: ``monitor`` and
    ``mavform supervise`` print theirs, ``mavform-sitl`` lists its vehicles' ports, MAVProxy's is read from the
    kernel's socket table (it prints none); MAVProxy's outputs go to sockets the test holds or monitor bound."""
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    procs: list[subprocess.Popen] = []
    listener = Listener(0)                       # the test's own eyes on MAVProxy's --monitor-port output
    try:
        # monitor first (MAVProxy forwards to it with --out), then MAVProxy, which owns the GCS port
        mon = subprocess.Popen(["timeout", "-s", "INT", "100", *script(
            "monitor", "--listen", "127.0.0.1:0", "--interval", "0.5")],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT, env=env)
        procs.append(mon)
        mon_out = ProcessOutput(mon, "monitor")
        mon_port = int(mon_out.wait_line(r"listening on udp 127\.0\.0\.1:(\d+)", 30, "monitor's port").group(1))
        mp = subprocess.Popen(["timeout", "-s", "INT", "100", *script(
            "mavproxy_fleet", "--master", "udpin:127.0.0.1:0", "--log-dir", str(tmp_path / "mavproxy"),
            "--monitor-port", str(listener.port), "--out", f"udp:127.0.0.1:{mon_port}", "--headless")],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=tmp_path, env=env)
        procs.append(mp)
        mp_out = ProcessOutput(mp, "MAVProxy")
        gcs_port = udp_port_bound_by(mp, "127.0.0.1", 30, "MAVProxy --master udpin:127.0.0.1:0")
        sup = subprocess.Popen(["timeout", "-s", "INT", "100", "mavform", "supervise", "--base-port", "0",
                                "--single-port", "--gcs", f"127.0.0.1:{gcs_port}", "--out", str(tmp_path / "sup"),
                                "--duration", "25", "--no-figures", "--discover-timeout", "30"],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
        procs.append(sup)
        sup_port = int(ProcessOutput(sup, "mavform supervise").wait_line(
            r"listening on udp 127\.0\.0\.1:(\d+)", 30, "the supervisor's port").group(1))
        fleet = subprocess.Popen(["timeout", "-s", "INT", "100", "mavform-sitl", "--gcs", f"127.0.0.1:{gcs_port}",
                                  "--gcs-base-port", "0", "--sup-base-port", "0", "--sup-target",
                                  f"127.0.0.1:{sup_port}", "--sup-single-port", "--duration", "60"],
                                 stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
        procs.append(fleet)
        m = ProcessOutput(fleet, "mavform-sitl").wait_line(r"listening on udp .*GCS link ports ([\d,]+);", 30,
                                                           "the vehicles' GCS-link ports")
        vehicle_gcs_ports = [int(p) for p in m.group(1).split(",")]          # in sysid order
        assert len(vehicle_gcs_ports) == 5

        # the formation runs: the followers are in OFFBOARD and the supervisor publishes their errors
        listener.wait(lambda m: m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 5
                      and m.custom_mode == OFFBOARD, 40, "sysid 5 in OFFBOARD", procs)
        listener.wait(lambda m: m.get_type() == "NAMED_VALUE_FLOAT" and m.get_srcSystem() == SUPERVISOR_SYSID
                      and _text(m.name) == "err4", 10, "the supervisor's err4", procs)
        # inject into a follower the supervisor has not reported yet (it reports a detection once per follower);
        # UAV 4 (sysid 5) has no scheduled fault in the paper scenario, so prefer it
        early = listener.texts()
        healthy = [u for u in (4, 3, 2, 1) if not any(f"UAV {u}: fault" in t for t in early)]
        assert healthy, f"the supervisor reported every follower faulty before any injection: {early}"
        uav = healthy[0]

        t_inject = time.time()
        res = run_script("inject_fault", "--sysid", str(uav + 1), "--port", str(vehicle_gcs_ports[uav]),
                         "--accel", "3", "0", "0", timeout=30)
        assert res.returncode == 0, res.stdout + res.stderr
        assert "confirmed" in res.stdout and re.search(r"SIM_FLT_AX\s+=\s+3\s+ok", res.stdout), res.stdout

        t_seen, text = listener.wait(lambda m: m.get_type() == "STATUSTEXT" and m.get_srcSystem() == SUPERVISOR_SYSID
                                     and f"UAV {uav}: fault detected" in _text(m.text), 15,
                                     "the supervisor's STATUSTEXT through MAVProxy", procs)
        assert t_seen >= t_inject

        # monitor, on MAVProxy's other output, shows it too (a table printed after the detection)
        rows = wait_monitor_table(mon_out, lambda rows: "DETECTED" in rows.get(uav + 1, ""), 15,
                                  f"a monitor table with UAV {uav} (sysid {uav + 1}) DETECTED")
        assert set(rows) == {1, 2, 3, 4, 5}, mon_out.text(20)
        assert "OFFBOARD" in rows[uav + 1] and "DETECTED" in rows[uav + 1], mon_out.text(20)
        assert "MISSION" in rows[1], mon_out.text(20)
        _stop(mon)
        mon_out.wait_eof()
        assert "Traceback" not in mon.stderr.read()

        _stop(mp)
        mp_out.wait_eof()
        mp_lines = mp_out.lines
        detected = {int(s) for s, c in re.findall(r"Detected vehicle (\d+):(\d+)", "\n".join(mp_lines)) if c == "1"}
        assert {1, 2, 3, 4, 5} <= detected, mp_out.text(30)
        assert "mavproxy.py" in mp_lines[0] and "--source-system=250" in mp_lines[0]   # the printed command

        # MAVProxy's own tlog holds the supervisor's STATUSTEXT, and plot_tlog draws it
        from mavform.supervisor.tlog import iter_tlog

        tlog = tmp_path / "mavproxy" / "fleet.tlog"
        texts = [_text(m.text) for _, m in iter_tlog(tlog)
                 if m.get_type() == "STATUSTEXT" and m.get_srcSystem() == SUPERVISOR_SYSID]
        assert any(f"UAV {uav}: fault detected" in t for t in texts), texts
        plot = run_script("plot_tlog", str(tlog), "--out", str(tmp_path / "mp-figs"), timeout=60)
        assert plot.returncode == 0, plot.stdout + plot.stderr
        assert "missing: the setpoints" in plot.stdout
        for name in ("fig4_proposed.png", "fig7_funnel.png", "fig8_faults.png"):
            assert_good_png(tmp_path / "mp-figs" / name)
    finally:
        listener.close()
        for p in reversed(procs):
            _stop(p)


@pytest.mark.timeout(90)
def test_plot_tlog_draws_the_figures_of_a_demo_run(tmp_path):
    run_dir = tmp_path / "demo"
    with Listener(0) as gcs:                     # the demo only sends to its GCS: a socket held here
        demo = subprocess.run(["mavform", "demo", "--duration", "6", "--lockstep", "--no-figures", "--out",
                               str(run_dir), "--gcs", f"127.0.0.1:{gcs.port}"], capture_output=True, text=True,
                              timeout=60)
    assert demo.returncode == 0, demo.stdout[-2000:] + demo.stderr
    assert not list(run_dir.glob("*.png"))
    assert {m.get_srcSystem() for _, m in gcs.messages} >= {1, 2, 3, 4, 5, SUPERVISOR_SYSID}
    res = run_script("plot_tlog", str(run_dir / "supervisor.tlog"), "--out", str(tmp_path / "figs"))
    assert res.returncode == 0, res.stdout + res.stderr
    for name in FIGURES:
        assert_good_png(tmp_path / "figs" / name)
    assert "missing" not in res.stdout


@pytest.mark.parametrize("name, args, word", [
    ("monitor", ["--listen", "nowhere"], "HOST:PORT"),
    ("monitor", ["--duration", "-1"], "--duration"),
    ("inject_fault", ["--sysid", "2", "--accel", "99", "0", "0"], "SIM_FLT_AX"),
    ("inject_fault", ["--sysid", "2", "--shape", "zigzag"], "--shape"),
    ("inject_fault", ["--sysid", "2", "--clear", "--delta", "0.2"], "--clear"),
    ("inject_fault", ["--sysid", "2"], "nothing to do"),
    ("inject_fault", ["--accel", "1", "0", "0"], "--sysid"),
    ("mavproxy_fleet", ["--source-system", "200", "--dry-run"], "--source-system"),
    ("mavproxy_fleet", ["--master", "udpin:h:99999", "--dry-run"], "HOST:PORT"),
    ("plot_tlog", ["/nonexistent.tlog"], "no such file"),
    # a user's probe: these misnamed the cause, exited 1, or were silently accepted
    ("monitor", ["--listen", "nohost.invalid:36552", "--once"], "'nohost.invalid' does not resolve"),
    ("monitor", ["--listen", "udpout:127.0.0.1:36552"], "monitor listens"),
    ("monitor", ["--expect", "2"], "only with --once"),
    ("inject_fault", ["--host", "nohost.invalid", "--sysid", "2", "--accel", "1", "0", "0"], "--host"),
    ("inject_fault", ["--source-system", "200", "--sysid", "2", "--accel", "1", "0", "0"], "--source-system"),
    ("inject_fault", ["--source-system", "3", "--sysid", "3", "--accel", "1", "0", "0"], "the vehicle's 3"),
    ("inject_fault", ["--sysid", "2", "--dist-seed", "99999999"], "0 .. 16777216, got 99999999"),
])
def test_bad_input_is_one_line_and_exit_2(name, args, word):
    res = run_script(name, *args, timeout=30)
    assert res.returncode == 2, res.stdout + res.stderr
    assert len(res.stderr.strip().splitlines()) == 1 and word in res.stderr, res.stderr
    assert "Traceback" not in res.stderr


def test_inject_fault_without_a_vehicle_says_so_and_does_not_hang():
    with Listener(0) as silent:                  # a "vehicle" that hears and never answers
        t0 = time.monotonic()
        res = run_script("inject_fault", "--sysid", "2", "--port", str(silent.port), "--delta", "0.3",
                         "--timeout", "0.2", "--retries", "2", timeout=30)
    assert res.returncode == 1 and "no PARAM_VALUE" in res.stderr and "Traceback" not in res.stderr, res.stderr
    assert time.monotonic() - t0 < 15
    sets = [m for _, m in silent.messages if m.get_type() == "PARAM_SET"]
    assert len(sets) == 2 and all(m.target_system == 2 for m in sets), sets       # --retries 2, then gave up


def test_plot_tlog_rejects_a_file_that_is_not_a_tlog(tmp_path):
    bad = tmp_path / "x.tlog"
    bad.write_bytes(b"this is not a telemetry log at all" * 4)
    res = run_script("plot_tlog", str(bad))
    assert res.returncode == 2 and "no MAVLink record" in res.stderr and "Traceback" not in res.stderr, res.stderr


def test_every_script_has_help_and_a_shebang():
    for name in ("mavproxy_fleet", "monitor", "inject_fault", "plot_tlog"):
        path = SCRIPTS / name
        assert path.read_text().startswith("#!/usr/bin/env python3\n") and os.access(path, os.X_OK)
        res = subprocess.run([str(path), "--help"], capture_output=True, text=True, timeout=30)
        assert res.returncode == 0 and "usage:" in res.stdout and len(res.stdout) > 400, res.stderr


@pytest.mark.timeout(60)
@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
async def test_inject_fault_writes_integer_parameters_in_the_vehicles_encoding(scenario, autopilot):
    """``--shape sine`` and ``--dist-seed`` are INT32 parameters: bytewise on a px4 vehicle, C cast on an ardupilot
    one; inject_fault learns which from AUTOPILOT_VERSION, and the vehicle holds exactly the values asked."""
    import asyncio

    from sitl.fleet import Fleet, FleetOptions

    with Listener(0) as sink:
        opts = FleetOptions(gcs_addr=("127.0.0.1", sink.port), gcs_base_port=0, sup_base_port=0,
                            sup_target_base_port=sink.port, sup_single_port=True, followers=1, autopilot=autopilot)
        async with asyncio.timeout(45), Fleet(scenario, opts) as fleet:
            proc = await asyncio.create_subprocess_exec(
                *script("inject_fault", "--sysid", "2", "--port", str(fleet.gcs_ports[1]), "--accel", "1", "0", "0",
                        "--shape", "sine", "--freq", "0.2", "--dist-seed", "4321"),
                stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE, cwd=ROOT)
            out, err = await proc.communicate()
            params = dict(fleet.model.vehicles[1].params)
    assert proc.returncode == 0, out.decode() + err.decode()
    assert "confirmed" in out.decode() and re.search(r"SIM_FLT_SHAPE\s+=\s+1\s+ok", out.decode()), out.decode()
    assert params["SIM_FLT_SHAPE"] == 1.0 and params["SIM_DIST_SEED"] == 4321.0 and params["SIM_FLT_AX"] == 1.0


@pytest.mark.timeout(90)
@pytest.mark.parametrize("airframe", ["jsbsim", "ideal"])
async def test_inject_fault_sets_a_jsbsim_surface_fault_and_says_when_the_airframe_has_none(scenario, airframe):
    """``--aileron-eff 0 --elevator-eff 0.5`` on a JSBSim follower: both in force and read back. On the ideal
    airframe, which has no surfaces, one line saying so (before, there was no option, and `param set` by hand
    waited out three attempts for an answer that never comes)."""
    import asyncio
    import dataclasses

    pytest.importorskip("jsbsim")
    from mavform.scenario import load_scenario
    from sitl.fleet import Fleet, FleetOptions

    scn = scenario if airframe == "ideal" else load_scenario(str(ROOT / "scenarios" / "jsbsim-cub.toml"))
    scn = dataclasses.replace(scn, faults=())
    with Listener(0) as sink:
        opts = FleetOptions(gcs_addr=("127.0.0.1", sink.port), gcs_base_port=0, sup_base_port=0,
                            sup_target_base_port=sink.port, sup_single_port=True, followers=1)
        async with asyncio.timeout(60), Fleet(scn.with_followers(1), opts) as fleet:
            proc = await asyncio.create_subprocess_exec(
                *script("inject_fault", "--sysid", "2", "--port", str(fleet.gcs_ports[1]), "--aileron-eff", "0",
                        "--elevator-eff", "0.5"),
                stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE, cwd=ROOT)
            out, err = await proc.communicate()
            params = dict(fleet.model.vehicles[1].params)
    if airframe == "jsbsim":
        assert proc.returncode == 0, out.decode() + err.decode()
        assert params["SIM_FLT_AIL_EFF"] == 0.0 and params["SIM_FLT_ELV_EFF"] == 0.5
        assert re.search(r"SIM_FLT_ELV_EFF\s+=\s+0.5\s+ok", out.decode()), out.decode()
    else:
        assert proc.returncode == 1 and "SIM_FLT_AIL_EFF" not in params
        assert err.decode().strip() == ("inject_fault: error: sysid 2 has no parameter SIM_FLT_AIL_EFF (surface "
                                        "faults are the JSBSim airframes': mavform-sitl --airframe jsbsim:MODEL)")
