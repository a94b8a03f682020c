"""Deployment: docker-compose.yml is valid, its command lines fly as plain processes, and the fleet and the
supervisor fly across a link between two network namespaces (multi-host).

The process-level tests run exactly the ``command`` of the compose services, with the ``${VAR:-default}``
variables set to loopback (or namespace) addresses and free ports instead of service names and the defaults;
``localhost`` stands for the supervisor's service name, so the fleet resolves a name as it does in compose.
The supervisor is stopped with SIGINT (compose's ``stop_signal``) and writes its run folder, which is checked.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from conftest import free_udp_port, free_udp_ports, stop_process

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


def _check_run_folder(run_dir: Path, min_time_s: float) -> dict:
    doc = json.loads((run_dir / "metrics.json").read_text())
    m = doc["controllers"]["proposed"]
    assert doc["t_final_s"] >= min_time_s, doc["t_final_s"]
    assert m["settle_time_s"] is not None, m
    for p in m["per_uav"]:
        assert p["max_abs_err_after_5s_m"] < 1.0, m["per_uav"]
    assert m["min_separation_m"] > 10.0
    return doc


def _monitor(prefix: list[str], listen: str, seconds: float) -> dict[int, str]:
    """gcs_scripts/monitor --once as the GCS for ``seconds``: its rows by sysid."""
    res = subprocess.run([*prefix, sys.executable, str(ROOT / "gcs_scripts" / "monitor"), "--listen", listen, "--once",
                          "--duration", str(seconds)], capture_output=True, text=True, timeout=seconds + 30)
    assert "Traceback" not in res.stderr, res.stderr
    return {int(line.split()[0]): line for line in res.stdout.splitlines() if re.match(r"\s*\d+\s", line)}


def _formation_flies(rows: dict[int, str]) -> bool:
    """Every vehicle seen; every follower armed in OFFBOARD with the supervisor's err<i> below 1 m."""
    if set(rows) != {1, 2, 3, 4, 5}:
        return False
    for sysid in range(2, 6):
        fields = rows[sysid].split()
        if not (fields[1] == "OFFBOARD" and fields[2] == "yes" and fields[4] != "-" and float(fields[4]) < 1.0):
            return False
    return True


def _wait_formation(prefix: list[str], listen: str, procs, timeout: float = 60) -> dict[int, str]:
    """Watch as a GCS until the formation flies (start-up, discovery and warm-up take a few seconds)."""
    deadline = time.monotonic() + timeout
    rows: dict[int, str] = {}
    while time.monotonic() < deadline:
        for p in procs:
            assert p.poll() is None, f"{p.args[:6]} exited with {p.returncode}: {p.stderr.read()[-2000:]}"
        rows = _monitor(prefix, listen, 2.5)
        if _formation_flies(rows):
            return rows
    pytest.fail(f"the formation did not fly within {timeout} s; last table: {rows}")


# ----------------------------------------------------------------------------------------------------------
@pytest.mark.skipif(DOCKER_COMPOSE is None, reason="docker-compose is not installed (apt-get install "
                                                   "docker-compose; .ci/run does it)")
@pytest.mark.parametrize("profile", [[], ["--profile", "mavproxy"]], ids=["default", "mavproxy"])
def test_compose_config_is_valid(profile):
    res = subprocess.run([DOCKER_COMPOSE, "-f", str(COMPOSE), *profile, "config", "-q"], capture_output=True,
                         text=True, timeout=60, cwd=ROOT)
    assert res.returncode == 0, res.stderr
    services = subprocess.run([DOCKER_COMPOSE, "-f", str(COMPOSE), *profile, "config", "--services"],
                              capture_output=True, text=True, timeout=60, cwd=ROOT).stdout.split()
    assert {"sitl", "supervisor", "mavproxy"} <= set(services)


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


@pytest.mark.timeout(120)
def test_compose_command_lines_fly_as_processes(tmp_path):
    gcs_port = free_udp_port()
    sup_base = free_udp_ports(5, consecutive=True)[0]
    gcs_base = free_udp_ports(5, consecutive=True)[0]
    sitl_sup_base = free_udp_ports(5, consecutive=True)[0]
    env = {"SUPERVISOR_BIND": "127.0.0.1", "SITL_BIND": "127.0.0.1", "SUPERVISOR_HOST": "localhost",
           "SUPERVISOR_PORT": str(sup_base), "GCS_HOST": "127.0.0.1", "GCS_PORT": str(gcs_port),
           "SITL_GCS_BASE_PORT": str(gcs_base), "SITL_SUP_BASE_PORT": str(sitl_sup_base), "SPEEDUP": "2",
           "DISCOVER_TIMEOUT_S": "40", "RUN_DIR": str(tmp_path / "run")}
    cmds = compose_commands(env)
    penv = {**os.environ, "PYTHONUNBUFFERED": "1"}
    procs = []
    try:
        sup = subprocess.Popen(["timeout", "-s", "INT", "100", *cmds["supervisor"]], stdout=subprocess.PIPE,
                               stderr=subprocess.PIPE, text=True, env=penv)
        procs.append(sup)
        fleet = subprocess.Popen(["timeout", "-s", "INT", "100", *cmds["sitl"]], stdout=subprocess.DEVNULL,
                                 stderr=subprocess.PIPE, text=True, env=penv)
        procs.append(fleet)
        _wait_formation([], f"127.0.0.1:{gcs_port}", procs)
        time.sleep(3.0)            # > 5 s of formation time at speedup 2, for the errors after 5 s
        assert sup.poll() is None and fleet.poll() is None
        _stop(sup)
        out, err = sup.communicate(timeout=30)
        assert sup.returncode == 130 and "Traceback" not in err, err
        _check_run_folder(tmp_path / "run", 6.0)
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
    # fresh namespaces: no port can be taken, but stay off the defaults anyway
    env = {"SITL_BIND": fleet_addr, "SUPERVISOR_BIND": sup_addr, "SUPERVISOR_HOST": sup_addr,
           "SUPERVISOR_PORT": "24540", "GCS_HOST": sup_addr, "GCS_PORT": "24550", "SITL_GCS_BASE_PORT": "28570",
           "SITL_SUP_BASE_PORT": "24580", "SPEEDUP": "2", "DISCOVER_TIMEOUT_S": "40",
           "RUN_DIR": str(tmp_path / "run")}
    cmds = compose_commands(env)
    penv = {**os.environ, "PYTHONUNBUFFERED": "1"}
    procs = []
    try:
        sup = subprocess.Popen(["ip", "netns", "exec", ns_sup, "timeout", "-s", "INT", "120", *cmds["supervisor"]],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=penv)
        procs.append(sup)
        fleet = subprocess.Popen(["ip", "netns", "exec", ns_fleet, "timeout", "-s", "INT", "120", *cmds["sitl"]],
                                 stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=penv)
        procs.append(fleet)
        # the GCS sits with the supervisor: the vehicles' GCS link crosses the veth too
        _wait_formation(["ip", "netns", "exec", ns_sup], f"{sup_addr}:24550", procs)
        time.sleep(3.0)
        assert sup.poll() is None and fleet.poll() is None
        _stop(sup)
        out, err = sup.communicate(timeout=30)
        assert sup.returncode == 130 and "Traceback" not in err, err
        assert f"listening on udp {sup_addr}:24540" in out
        doc = _check_run_folder(tmp_path / "run", 6.0)
        assert doc["link"]["samples_missing"] < 0.05 * doc["link"]["ticks"] * 4
    finally:
        for p in reversed(procs):
            _stop(p)
