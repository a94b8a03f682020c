"""Deployment: docker-compose.yml is valid, its command lines fly as plain processes, and the fleet and the
supervisor fly across a link between two network namespaces (multi-host).

The process-level tests run exactly the ``command`` of the compose services, with the ``${VAR:-default}``
variables set to loopback (or namespace) addresses and to ports the processes bound (0, read back from their
output; the supervisor's per-vehicle block: see :func:`_start_supervisor`) instead of service names and the defaults;
``localhost`` stands for the supervisor's service name, so the fleet resolves a name as it does in compose.
``gcs_scripts/monitor`` is the GCS. Once the formation flies (a monitor table) and the supervisor's tlog shows
6 s of formation time, the supervisor is stopped with SIGINT (compose's ``stop_signal``) and writes its run
folder, which is checked.
"""

from __future__ import annotations

import json
import os
import random
import re
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mavlink

from processes import ProcessOutput, stop_process, wait_monitor_table, wait_until
from mavform.cli.runfolder import SUPERVISOR_TLOG

ROOT = Path(__file__).resolve().parents[2]
COMPOSE = ROOT / "docker-compose.yml"
DOCKER_COMPOSE = shutil.which("docker-compose")
_VAR = re.compile(r"\$\{(\w+)(?::-([^}]*))?\}")


def compose_commands(env: dict[str, str]) -> dict[str, list[str]]:
    """Every service's command line with the compose variables interpolated from ``env`` (else the defaults)."""
    yaml = pytest.importorskip("yaml", reason="PyYAML is needed to read docker-compose.yml")
    doc = yaml.safe_load(COMPOSE.read_text())

    def sub(text: str) -> str:
        return _VAR.sub(lambda m: env.get(m.group(1), m.group(2) or ""), text)

    return {name: [sub(str(a)) for a in svc["command"]] for name, svc in doc["services"].items()}


def _stop(proc: subprocess.Popen, sig=signal.SIGINT, timeout: float = 30) -> None:
    stop_process(proc, sig, timeout)


def _check_run_folder(run_dir: Path, min_time_s: float, stderr: str) -> dict:
    assert (run_dir / "metrics.json").exists(), f"no metrics.json; the supervisor's stderr:\n{stderr[-3000:]}"
    doc = json.loads((run_dir / "metrics.json").read_text())
    m = doc["controllers"]["proposed"]
    assert doc["t_final_s"] >= min_time_s, doc["t_final_s"]
    assert m["settle_time_s"] is not None, m
    for p in m["per_uav"]:
        assert p["max_abs_err_after_5s_m"] < 1.0, m["per_uav"]
    assert m["min_separation_m"] > 10.0
    return doc


def _start_monitor(prefix: list[str], host: str, procs: list) -> tuple[ProcessOutput, int]:
    """gcs_scripts/monitor as the GCS, listening on ``host`` port 0 for the whole test: its output and its port."""
    mon = subprocess.Popen([*prefix, "timeout", "-s", "INT", "150", sys.executable,
                            str(ROOT / "gcs_scripts" / "monitor"), "--listen", f"{host}:0", "--interval", "0.5"],
                           stdout=subprocess.PIPE,
                           stderr=subprocess.PIPE, text=True, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    procs.append(mon)
    out = ProcessOutput(mon, "monitor")
    port = int(out.wait_line(rf"listening on udp {re.escape(host)}:(\d+)", 30, "the monitor's port").group(1))
    return out, port


def _formation_flies(rows: dict[int, str]) -> bool:
    """Every vehicle seen; every follower armed in OFFBOARD with the supervisor's err<i> below 1 m."""
    if set(rows) != {1, 2, 3, 4, 5}:
        return False
    for sysid in range(2, 6):
        fields = rows[sysid].split()
        if not (fields[1] == "OFFBOARD" and fields[2] == "yes" and fields[4] != "-" and float(fields[4]) < 1.0):
            return False
    return True


class FormationClock:
    """The formation time t reached by a running supervisor, read from its tlog as it grows (the supervisor
    flushes as it goes): the last DEBUG_FLOAT_ARRAY ``mf_state``, whose ``time_usec`` is t. Only the bytes
    appended since the last look are parsed (records as in :func:`mavform.supervisor.tlog.iter_tlog`)."""

    def __init__(self, path: Path):
        self.path, self.offset, self.t_s = path, 0, 0.0
        self.mav = mavlink.MAVLink(None)
        self.mav.robust_parsing = True

    def read(self) -> float:
        if not self.path.exists():
            return self.t_s
        with open(self.path, "rb") as f:
            f.seek(self.offset)
            data = f.read()
        i, n = 0, len(data)
        while i + 8 + 10 <= n:
            j = i + 8
            if data[j] != mavlink.PROTOCOL_MARKER_V2:
                raise AssertionError(f"{self.path}: not a MAVLink 2 record at byte {self.offset + j}")
            length = 12 + data[j + 1] + (13 if data[j + 2] & mavlink.MAVLINK_IFLAG_SIGNED else 0)
            if j + length > n:
                break                                   # the record is still being written
            msgid = int.from_bytes(data[j + 7:j + 10], "little")
            if msgid == mavlink.MAVLINK_MSG_ID_DEBUG_FLOAT_ARRAY:
                msg = self.mav.decode(bytearray(data[j:j + length]))
                if msg.name.rstrip("\x00") == "mf_state":
                    self.t_s = max(self.t_s, msg.time_usec / 1e6)
            i = j + length
        self.offset += i
        return self.t_s


def _fly_until(mon: ProcessOutput, tlog: Path, procs, t_min_s: float) -> dict[int, str]:
    """Watch as a GCS until the formation flies (start-up, discovery and warm-up take a few seconds), then until
    the supervisor's formation time reaches ``t_min_s`` (so that the run folder has errors after 5 s)."""
    rows = wait_monitor_table(mon, _formation_flies, 60, "every follower armed in OFFBOARD with err < 1 m",
                              procs)
    clock = FormationClock(tlog)
    wait_until(lambda: clock.read() >= t_min_s, 60, f"formation time {t_min_s:g} s in {tlog}", procs=procs,
               poll_s=0.25)
    return rows


def _start_supervisor(prefix: list[str], env: dict[str, str], penv, procs: list, *, fixed_port: bool = False):
    """The compose supervisor command, started with SUPERVISOR_PORT from ``env``; waits for its line
    ``listening on udp HOST:P,P+1,...`` and returns (process, ports).

    The compose command listens on one port per vehicle, base..base+4 (the default port plan, no
    --single-port), and the fleet's command sends to base+k: a block of consecutive ports, which binding port 0
    cannot give. So the supervisor binds the block itself: a port someone holds makes its bind fail at once
    (exit 2, "cannot bind"), and another block is tried. Bases are drawn below the kernel's ephemeral range, where
    no bind to port 0 (any other test's) lands. Never a port reserved by the test, released and rebound."""
    low, high = map(int, Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split())
    below, above = (low - 12000, low - 8), (high + 1, 65530)
    span = below if below[0] >= 19000 else above                # never the 14540+ / 18570+ plan
    rng = random.Random()
    for _attempt in range(1 if fixed_port else 20):
        if not fixed_port:
            env["SUPERVISOR_PORT"] = str(rng.randrange(span[0], span[1], 8))
        cmds = compose_commands(env)
        sup = subprocess.Popen([*prefix, "timeout", "-s", "INT", "120", *cmds["supervisor"]],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=penv)
        out = ProcessOutput(sup, "mavform supervise")
        try:
            m = out.wait_line(r"listening on udp (\S+):([\d,]+) ", 60, "the supervisor's ports")
        except AssertionError as exc:
            err = sup.stderr.read() if sup.poll() is not None else ""
            if sup.returncode == 2 and "cannot bind" in err and not fixed_port:
                continue                                  # a port of that block is taken: another block
            _stop(sup)
            raise AssertionError(f"{exc}\nstderr: {err[-2000:]}") from None
        procs.append(sup)
        ports = [int(p) for p in m.group(2).split(",")]
        assert ports == [int(env["SUPERVISOR_PORT"]) + k for k in range(5)], m.group(0)
        return sup, out, cmds
    pytest.fail("no block of 5 consecutive free UDP ports for the supervisor in 20 attempts")


# ----------------------------------------------------------------------------------------------------------
@pytest.mark.skipif(DOCKER_COMPOSE is None, reason="docker-compose is not installed (apt-get install "
                                                   "docker-compose; .ci/run does it)")
@pytest.mark.parametrize("profile", [[], ["--profile", "mavproxy"], ["--profile", "campaign"]],
                         ids=["default", "mavproxy", "campaign"])
def test_compose_config_is_valid(profile):
    res = subprocess.run([DOCKER_COMPOSE, "-f", str(COMPOSE), *profile, "config", "-q"], capture_output=True,
                         text=True, timeout=60, cwd=ROOT)
    assert res.returncode == 0, res.stderr
    services = subprocess.run([DOCKER_COMPOSE, "-f", str(COMPOSE), *profile, "config", "--services"],
                              capture_output=True, text=True, timeout=60, cwd=ROOT).stdout.split()
    assert {"sitl", "supervisor", "mavproxy", "dask-scheduler", "dask-worker"} <= set(services)


def test_compose_file_uses_service_names_and_variables():
    cmds = compose_commands({})
    sitl, sup = " ".join(cmds["sitl"]), " ".join(cmds["supervisor"])
    assert "--sup-target supervisor:14540" in sitl and "--bind 0.0.0.0" in sitl
    assert "--bind 0.0.0.0" in sup and "--base-port 14540" in sup
    assert "127.0.0.1" not in sitl + sup and "localhost" not in sitl + sup
    import yaml

    doc = yaml.safe_load(COMPOSE.read_text())
    assert doc["services"]["mavproxy"]["profiles"] == ["mavproxy"]
    assert all("profiles" not in doc["services"][s] for s in ("sitl", "supervisor"))
    assert all(doc["services"][s]["networks"] == ["mavnet"] for s in ("sitl", "supervisor", "mavproxy"))
    text = COMPOSE.read_text()
    for var in ("SUPERVISOR_HOST", "SUPERVISOR_PORT", "GCS_HOST", "GCS_PORT", "SITL_BIND", "SUPERVISOR_BIND",
                "SITL_GCS_BASE_PORT", "SITL_SUP_BASE_PORT", "SPEEDUP"):
        assert "${" + var + ":-" in text, var
    assert (ROOT / "Dockerfile").read_text().startswith("# ") and "python:3.11-slim" in (ROOT / "Dockerfile").read_text()


def test_compose_dask_services_use_service_names_and_variables():
    import yaml

    cmds = compose_commands({})
    assert cmds["dask-scheduler"] == ["dask", "scheduler", "--host", "0.0.0.0", "--port", "8786",
                                      "--dashboard-address", "0.0.0.0:8787"]
    assert cmds["dask-worker"][:3] == ["dask", "worker", "tcp://dask-scheduler:8786"]
    doc = yaml.safe_load(COMPOSE.read_text())["services"]
    assert all(doc[s]["profiles"] == ["campaign"] and doc[s]["networks"] == ["mavnet"]
               for s in ("dask-scheduler", "dask-worker"))
    assert doc["dask-worker"]["environment"]["MAVFORM_CACHE_DIR"].startswith("${WORKER_CACHE_DIR:-/runs/")
    text = COMPOSE.read_text()
    for var in ("DASK_SCHEDULER_HOST", "DASK_SCHEDULER_PORT", "DASK_DASHBOARD_PORT", "DASK_SCHEDULER_BIND"):
        assert "${" + var + ":-" in text, var


def _free_tcp_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.skipif(shutil.which("dask") is None, reason="the campaign extra (dask[distributed]) is not installed")
@pytest.mark.timeout(120)
def test_compose_dask_command_lines_run_as_processes():
    """The scheduler and a worker exactly as compose runs them, on loopback and free ports (never 8786/8787)."""
    env = {"DASK_SCHEDULER_BIND": "127.0.0.1", "DASK_SCHEDULER_HOST": "127.0.0.1",
           "DASK_SCHEDULER_PORT": str(_free_tcp_port()), "DASK_DASHBOARD_PORT": str(_free_tcp_port())}
    cmds = compose_commands(env)
    penv = {**os.environ, "PYTHONUNBUFFERED": "1"}
    procs = []
    try:
        ready = {"dask-scheduler": rf"Scheduler at:\s+tcp://127\.0\.0\.1:{env['DASK_SCHEDULER_PORT']}",
                 "dask-worker": r"Registered to:"}
        for name, line in ready.items():
            proc = subprocess.Popen(cmds[name], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                    env=penv)
            procs.append(proc)
            out = ProcessOutput(proc, name)
            match = out.wait_line(line, 60, f"the {name} service's process")
            assert match is not None and proc.poll() is None, f"{name} exited: {out.lines[-5:]}"
        # the worker registered to the scheduler the compose file names, and both keep running
        assert all(p.poll() is None for p in procs)
    finally:
        for proc in reversed(procs):
            _stop(proc, signal.SIGTERM, 20)


@pytest.mark.timeout(150)
def test_compose_command_lines_fly_as_processes(tmp_path):
    penv = {**os.environ, "PYTHONUNBUFFERED": "1"}
    procs = []
    try:
        mon, gcs_port = _start_monitor([], "127.0.0.1", procs)
        # the fleet binds ephemeral ports (base 0) and sends to the supervisor's block and to the monitor; real
        # time as compose flies it (speedup 2 lost the leader for a second at load 6: a real-time supervisor
        # starved, which holds and restarts by design, and its run folder then described one second)
        env = {"SUPERVISOR_BIND": "127.0.0.1", "SITL_BIND": "127.0.0.1", "SUPERVISOR_HOST": "localhost",
               "GCS_HOST": "127.0.0.1", "GCS_PORT": str(gcs_port), "SITL_GCS_BASE_PORT": "0",
               "SITL_SUP_BASE_PORT": "0", "SPEEDUP": "1", "DISCOVER_TIMEOUT_S": "40",
               "RUN_DIR": str(tmp_path / "run")}
        sup, sup_out, cmds = _start_supervisor([], env, penv, procs)
        fleet = subprocess.Popen(["timeout", "-s", "INT", "120", *cmds["sitl"]], stdout=subprocess.DEVNULL,
                                 stderr=subprocess.PIPE, text=True, env=penv)
        procs.append(fleet)
        _fly_until(mon, tmp_path / "run" / SUPERVISOR_TLOG, procs, 6.0)
        assert sup.poll() is None and fleet.poll() is None
        _stop(sup)
        sup_out.wait_eof()
        err = sup.stderr.read()
        assert sup.returncode == 130 and "Traceback" not in err, err
        _check_run_folder(tmp_path / "run", 6.0, err)
    finally:
        for p in reversed(procs):
            _stop(p)


# ----------------------------------------------------------------------------------------------------------
def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    res = subprocess.run(["ip", *args], capture_output=True, text=True, timeout=20)
    if check and res.returncode != 0:
        raise RuntimeError(f"ip {' '.join(args)}: {res.stderr.strip()}")
    return res


@pytest.fixture
def two_namespaces():
    """Two network namespaces joined by a veth pair on a private /30 that exists inside them only."""
    if shutil.which("ip") is None:
        pytest.skip("the `ip` command (iproute2) is not installed")
    if os.geteuid() != 0:
        print("skip: network namespaces need root (CAP_SYS_ADMIN / CAP_NET_ADMIN)")
        pytest.skip("network namespaces need root (CAP_SYS_ADMIN / CAP_NET_ADMIN)")
    tag = f"{os.getpid() % 100000}"
    ns_a, ns_b = f"mfA{tag}", f"mfB{tag}"
    veth_a, veth_b = f"mfa{tag}", f"mfb{tag}"
    addr_a, addr_b = "10.213.7.1", "10.213.7.2"
    try:
        res = _ip("netns", "add", ns_a, check=False)
        if res.returncode != 0:
            reason = f"cannot create a network namespace here: {res.stderr.strip()}"
            print("skip: " + reason)
            pytest.skip(reason)
        _ip("netns", "add", ns_b)
        _ip("link", "add", veth_a, "type", "veth", "peer", "name", veth_b)
        _ip("link", "set", veth_a, "netns", ns_a)
        _ip("link", "set", veth_b, "netns", ns_b)
        for ns, dev, addr in ((ns_a, veth_a, addr_a), (ns_b, veth_b, addr_b)):
            _ip("-n", ns, "addr", "add", f"{addr}/30", "dev", dev)
            _ip("-n", ns, "link", "set", dev, "up")
            _ip("-n", ns, "link", "set", "lo", "up")
        yield (ns_a, addr_a), (ns_b, addr_b)
    finally:
        for ns in (ns_a, ns_b):
            _ip("netns", "del", ns, check=False)          # deleting a namespace deletes its end of the veth
        _ip("link", "del", veth_a, check=False)


@pytest.mark.timeout(150)
def test_formation_converges_across_two_namespaces(two_namespaces, tmp_path):
    (ns_fleet, fleet_addr), (ns_sup, sup_addr) = two_namespaces
    penv = {**os.environ, "PYTHONUNBUFFERED": "1"}
    procs = []
    try:
        # the GCS sits with the supervisor: the vehicles' GCS link crosses the veth too
        mon, gcs_port = _start_monitor(["ip", "netns", "exec", ns_sup], sup_addr, procs)
        # fresh namespaces: nothing else can hold a port there, so the supervisor's block is fixed (off the
        # defaults anyway); the fleet binds ephemeral ports
        env = {"SITL_BIND": fleet_addr, "SUPERVISOR_BIND": sup_addr, "SUPERVISOR_HOST": sup_addr,
               "SUPERVISOR_PORT": "24540", "GCS_HOST": sup_addr, "GCS_PORT": str(gcs_port),
               "SITL_GCS_BASE_PORT": "0", "SITL_SUP_BASE_PORT": "0", "SPEEDUP": "1", "DISCOVER_TIMEOUT_S": "40",
               "RUN_DIR": str(tmp_path / "run")}
        sup, sup_out, cmds = _start_supervisor(["ip", "netns", "exec", ns_sup], env, penv, procs, fixed_port=True)
        fleet = subprocess.Popen(["ip", "netns", "exec", ns_fleet, "timeout", "-s", "INT", "120", *cmds["sitl"]],
                                 stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=penv)
        procs.append(fleet)
        _fly_until(mon, tmp_path / "run" / SUPERVISOR_TLOG, procs, 6.0)
        assert sup.poll() is None and fleet.poll() is None
        _stop(sup)
        sup_out.wait_eof()
        err = sup.stderr.read()
        assert sup.returncode == 130 and "Traceback" not in err, err
        assert any(f"listening on udp {sup_addr}:24540" in line for line in sup_out.lines)
        doc = _check_run_folder(tmp_path / "run", 6.0, err)
        # every vehicle's samples cross the veth: received (on time or late for their tick) for ≥ 95 % of the
        # ticks. (On time is the scheduler's business: at load 6 on 2 cores 5 % of them miss their tick, which
        # the supervisor flies through by design; the link, not the load, is what this test is about.)
        link = doc["link"]
        assert link["samples"] + link["samples_late"] >= 0.95 * link["ticks"] * 5, link
    finally:
        for p in reversed(procs):
            _stop(p)
