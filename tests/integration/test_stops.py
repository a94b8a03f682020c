"""Stopping a run: SIGTERM is the clean stop Ctrl-C is, kill -9 never leaves half a tlog record, a run folder is
never overwritten, and a fault injected live from a GCS is in the metrics as a detection (issue: "SIGTERM loses
the run").

Real processes on 127.0.0.1, ephemeral ports only: ``mavform supervise --base-port 0 --single-port`` and
``mavform-sitl`` print the ports they bound (:class:`conftest.ProcessOutput`); the GCS address of both is a socket
this test holds (:class:`GcsListener`), which sees the vehicles' STATUSTEXTs — "ARMED LOITER by 200/191 at
12.34 s" names the simulation time of the hold — and the supervisor's ``mf_state`` (formation time). Every wait
is bounded.
"""

from __future__ import annotations

import asyncio
import dataclasses
import json
import os
import re
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as M

from conftest import LOCALHOST, MavClient
from processes import ProcessOutput
from mavform.core.gains import hand_gains
from mavform.metrics import controller_metrics
from mavform.scenario import load_scenario
from mavform.supervisor import SUPERVISOR_SYSID, Supervisor, SupervisorOptions, read_runlog
from sitl.fleet import Fleet, FleetOptions

ENV = {**os.environ, "PYTHONUNBUFFERED": "1"}
DT_S = 0.02
HOLD_TEXT = re.compile(r"ARMED LOITER by (\d+)/(\d+) at ([\d.]+) s")


class GcsListener:
    """A UDP socket on 127.0.0.1:0 read by a thread with raw pymavlink: every message and its arrival time."""

    def __init__(self):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((LOCALHOST, 0))
        self.sock.settimeout(0.2)
        self.port = self.sock.getsockname()[1]
        self.messages: list = []
        self._cond = threading.Condition()
        self._stop = False
        self._mav = M.MAVLink(None)
        self._mav.robust_parsing = True
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def _read(self):
        while not self._stop:
            try:
                data = self.sock.recv(65535)
            except (TimeoutError, socket.timeout):
                continue
            except OSError:
                return
            msgs = [m for m in (self._mav.parse_buffer(data) or []) if m.get_type() != "BAD_DATA"]
            with self._cond:
                self.messages.extend(msgs)
                self._cond.notify_all()

    def wait(self, predicate, timeout: float, what: str, procs=()):
        deadline = time.monotonic() + timeout
        i = 0
        with self._cond:
            while True:
                while i < len(self.messages):
                    if predicate(self.messages[i]):
                        return self.messages[i]
                    i += 1
                for p in procs:
                    if p.poll() is not None:
                        raise AssertionError(f"{' '.join(p.args[:3])} exited with {p.returncode} while waiting "
                                             f"for {what}")
                left = deadline - time.monotonic()
                if left <= 0:
                    raise AssertionError(f"timed out after {timeout:g} s waiting for {what}")
                self._cond.wait(min(left, 0.5))

    def hold_times(self, sysids) -> dict[int, float]:
        """Simulation time (s) at which each vehicle of ``sysids`` announced it took LOITER from the supervisor."""
        out = {}
        with self._cond:
            for m in self.messages:
                if m.get_type() == "STATUSTEXT" and m.get_srcSystem() in sysids:
                    hit = HOLD_TEXT.search(m.text)
                    if hit and int(hit.group(1)) == SUPERVISOR_SYSID:
                        out.setdefault(m.get_srcSystem(), float(hit.group(3)))
        return out

    def close(self):
        self._stop = True
        self.sock.close()
        self._thread.join(2)


def formation_at(t_s: float):
    """The supervisor's mf_state at formation time >= t_s."""
    return lambda m: (m.get_type() == "DEBUG_FLOAT_ARRAY" and m.get_srcSystem() == SUPERVISOR_SYSID
                      and m.time_usec >= t_s * 1e6)


#: the longest tlog record: 8-byte stamp + a signed MAVLink 2 frame with a 255-byte payload
MAX_RECORD = 8 + 12 + 255 + 13


def tlog_records(path: Path, *, torn_tail: bool = False) -> list[tuple[int, bytes]]:
    """Every record of a tlog as (timestamp µs, frame), walked by the frame lengths; fails on a partial record.

    ``torn_tail``: the file was cut by ``kill -9`` during a write, which Linux may stop at a page boundary
    (mavform/supervisor/tlog.py, TlogWriter): a last record cut short is then allowed only if the file ends on a
    page boundary and less than one record is missing; anything else still fails.
    """
    data = path.read_bytes()
    out, i = [], 0
    while i < len(data):
        if torn_tail and len(data) - i < MAX_RECORD:
            j = i + 8
            whole = (len(data) - i > 8 + 10 and data[j] == 0xFD
                     and j + 12 + data[j + 1] + (13 if data[j + 2] & 0x01 else 0) <= len(data))
            if not whole:
                assert len(data) % os.sysconf("SC_PAGE_SIZE") == 0, \
                    f"{path}: a torn last record ({len(data) - i} bytes) not at a page boundary ({len(data)} bytes)"
                return out
        assert len(data) - i > 8 + 10, f"{path}: a partial record at byte {i} of {len(data)}"
        (ts,) = struct.unpack_from(">Q", data, i)
        j = i + 8
        assert data[j] == 0xFD, f"{path}: not a MAVLink 2 frame at byte {j}"
        length = 12 + data[j + 1] + (13 if data[j + 2] & 0x01 else 0)
        assert j + length <= len(data), f"{path}: the last record is cut ({len(data) - j} of {length} bytes)"
        out.append((ts, data[j:j + length]))
        i = j + length
    return out


def pymavlink_types(path: Path) -> dict[str, int]:
    conn = mavutil.mavlink_connection(str(path), dialect="common")
    counts: dict[str, int] = {}
    try:
        while (msg := conn.recv_match()) is not None:
            counts[msg.get_type()] = counts.get(msg.get_type(), 0) + 1
    finally:
        conn.close()
    return counts


def last_setpoint_ms(path: Path, followers: int) -> dict[int, int]:
    """time_boot_ms (the sample it answers) of the last setpoint the supervisor sent each follower."""
    conn = mavutil.mavlink_connection(str(path), dialect="common")
    last: dict[int, int] = {}
    try:
        while (msg := conn.recv_match(type="SET_POSITION_TARGET_LOCAL_NED")) is not None:
            if msg.get_srcSystem() == SUPERVISOR_SYSID and 2 <= msg.target_system <= followers + 1:
                last[msg.target_system] = msg.time_boot_ms
    finally:
        conn.close()
    return last


def stop(proc: subprocess.Popen, sig=signal.SIGINT, timeout: float = 10) -> None:
    if proc.poll() is None:
        proc.send_signal(sig)
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)


def start_pair(tmp_path: Path, gcs: GcsListener, procs: list, out: Path):
    """``mavform supervise`` (free port) and a lockstep ``mavform-sitl`` aimed at it, both reporting to ``gcs``."""
    sup = subprocess.Popen(["timeout", "-s", "KILL", "150", "mavform", "supervise", "--base-port", "0",
                            "--single-port", "--gcs", f"{LOCALHOST}:{gcs.port}", "--out", str(out), "--gains",
                            "hand", "--no-figures", "--discover-timeout", "60"],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV)
    procs.append(sup)
    sup_out = ProcessOutput(sup, "mavform supervise")
    port = int(sup_out.wait_line(r"listening on udp 127\.0\.0\.1:(\d+)", 60, "the supervisor's port").group(1))
    fleet = subprocess.Popen(["timeout", "-s", "KILL", "150", "mavform-sitl", "--gcs", f"{LOCALHOST}:{gcs.port}",
                              "--gcs-base-port", "0", "--sup-base-port", "0", "--sup-target", f"{LOCALHOST}:{port}",
                              "--sup-single-port", "--lockstep", "--speedup", "4"],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV)
    procs.append(fleet)
    ProcessOutput(fleet, "mavform-sitl").wait_line(r"listening on udp", 60, "the fleet's ports")
    return sup, sup_out, fleet


def check_hold(gcs: GcsListener, tlog: Path, n: int) -> float:
    """Every follower announced LOITER from the supervisor within 0.1 s of simulation time of the last setpoint it
    was sent; returns the worst delay, s."""
    last = last_setpoint_ms(tlog, n)
    assert sorted(last) == list(range(2, n + 2)), last
    followers = set(range(2, n + 2))
    gcs.wait(lambda m: len(gcs.hold_times(followers)) == n, 10, "every follower's LOITER announcement")
    holds = gcs.hold_times(followers)
    delays = {s: holds[s] - last[s] / 1000.0 for s in followers}
    assert all(-1e-6 <= d <= 0.1 + 1e-6 for d in delays.values()), delays
    return max(delays.values())


@pytest.mark.timeout(180)
def test_supervise_sigterm_mid_flight_is_a_clean_stop(tmp_path):
    gcs, procs = GcsListener(), []
    out = tmp_path / "sup"
    try:
        sup, sup_out, fleet = start_pair(tmp_path, gcs, procs, out)
        gcs.wait(formation_at(3.0), 90, "formation time 3 s", procs)
        t_stop_us = time.time_ns() // 1000
        sup.send_signal(signal.SIGTERM)
        _, err = sup.communicate(timeout=60)
        assert sup.returncode == 0, err
        assert "Traceback" not in err and "SIGTERM: stopping" in err, err
        doc = json.loads((out / "metrics.json").read_text())
        assert doc["interrupted"] is True and doc["t_final_s"] >= 3.0
        tlog = out / "supervisor.tlog"
        records = tlog_records(tlog)                              # whole records to the last byte
        counts = pymavlink_types(tlog)
        assert counts.get("BAD_DATA", 0) == 0 and sum(counts.values()) == len(records)
        # the last record is the stop itself (the hold commands), at most a tick after the last tick's records
        last_ts = records[-1][0]
        tick_ts = [ts for ts, frame in records if frame[7:10] == struct.pack("<I", 350)[:3]]   # DEBUG_FLOAT_ARRAY
        gap_s = (last_ts - tick_ts[-1]) / 1e6
        after_stop_s = (last_ts - t_stop_us) / 1e6
        assert 0.0 <= after_stop_s <= 5.0 and gap_s <= DT_S, (gap_s, after_stop_s)
        worst = check_hold(gcs, tlog, 4)
        print(f"supervise SIGTERM: hold {worst * 1000:.0f} ms sim after the last setpoint; last tlog record "
              f"{gap_s * 1000:.1f} ms after the last tick, {after_stop_s * 1000:.0f} ms after the signal")
    finally:
        for p in reversed(procs):
            stop(p)
        gcs.close()


REPEAT_AFTER_LOOP = """
import asyncio, os, signal, sys, time
from mavform.cli.live import StopSignals

stop = StopSignals("probe")

async def main():
    stop.install(asyncio.get_running_loop(), None)     # no formation yet: the first signal cancels the run
    os.kill(os.getpid(), signal.SIGTERM)
    await asyncio.sleep(30)

with stop.outside_loop():
    assert stop.run_loop(main()) is None
    for sig in (signal.SIGTERM, signal.SIGINT):          # the repeats while the run folder is written
        os.kill(os.getpid(), sig)
    time.sleep(0.2)
    print("run folder written", flush=True)
sys.exit(stop.exit_status())
"""


@pytest.mark.timeout(60)
def test_a_repeat_stop_signal_after_the_loop_closed_does_not_abort_the_run_folder():
    """``timeout`` signals its child and then the child's whole process group: the repeat can land after the
    event loop closed, which restores Python's default handlers (SIGTERM would kill, SIGINT raise). Within the
    grace period it is ignored there too, and the run folder gets written."""
    res = subprocess.run([sys.executable, "-c", REPEAT_AFTER_LOOP], capture_output=True, text=True, timeout=50,
                         env=ENV)
    assert res.returncode == 0 and "run folder written" in res.stdout, (res.returncode, res.stderr)
    assert res.stderr.count("still stopping") == 2 and "Traceback" not in res.stderr, res.stderr


@pytest.mark.timeout(180)
def test_supervise_kill_9_leaves_no_partial_record(tmp_path):
    gcs, procs = GcsListener(), []
    out = tmp_path / "sup"
    try:
        sup, _, fleet = start_pair(tmp_path, gcs, procs, out)
        gcs.wait(formation_at(2.5), 90, "formation time 2.5 s", procs)
        # kill -9 the supervisor itself: ``sup`` is its ``timeout`` wrapper, the leader of their process group
        # (killing the wrapper alone left the supervisor running, and writing, for ever)
        os.killpg(sup.pid, signal.SIGKILL)
        sup.wait(10)
        records = tlog_records(out / "supervisor.tlog", torn_tail=True)     # fails on half a record, but for a
        # last one cut at a page boundary: the kernel can stop a write there on SIGKILL (see tlog_records)
        assert len(records) > 1000
        assert pymavlink_types(out / "supervisor.tlog").get("BAD_DATA", 0) == 0
    finally:
        for p in reversed(procs):
            stop(p)
        gcs.close()


@pytest.mark.timeout(240)
def test_demo_sigterm_mid_flight_is_a_clean_stop_and_a_second_run_gets_a_fresh_folder(tmp_path):
    gcs = GcsListener()
    out = tmp_path / "demo"
    demo = None
    try:
        demo = subprocess.Popen(["timeout", "-s", "KILL", "200", "mavform", "demo", "--lockstep", "--gains", "hand",
                                 "--duration", "600", "--gcs", f"{LOCALHOST}:{gcs.port}", "--out", str(out)],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV)
        gcs.wait(formation_at(3.0), 90, "formation time 3 s", [demo])
        demo.send_signal(signal.SIGTERM)
        _, err = demo.communicate(timeout=120)
        assert demo.returncode == 0, err
        assert "Traceback" not in err, err
        doc = json.loads((out / "metrics.json").read_text())
        assert doc["interrupted"] is True and doc["t_final_s"] >= 3.0
        assert list(out.glob("*.png")), "no figures written"
        tlog = out / "supervisor.tlog"
        records = tlog_records(tlog)
        assert pymavlink_types(tlog).get("BAD_DATA", 0) == 0 and records
        worst = check_hold(gcs, tlog, 4)
        print(f"demo SIGTERM: hold {worst * 1000:.0f} ms sim after the last setpoint")
        # the same --out again: the first run is kept whole, the second goes to a fresh folder, said in one line
        first = (out / "metrics.json").read_bytes()
        res = subprocess.run(["mavform", "demo", "--lockstep", "--gains", "hand", "--duration", "2", "--no-figures",
                              "--gcs", f"{LOCALHOST}:{gcs.port}", "--out", str(out)],
                             capture_output=True, text=True, env=ENV, timeout=120)
        assert res.returncode == 0, res.stderr
        notes = [line for line in res.stderr.splitlines() if "never overwritten" in line]
        assert len(notes) == 1 and str(tmp_path / "demo-2") in notes[0], res.stderr
        assert (out / "metrics.json").read_bytes() == first
        assert json.loads((tmp_path / "demo-2" / "metrics.json").read_text())["t_final_s"] >= 1.9
    finally:
        if demo is not None:
            stop(demo)
        gcs.close()


# ----------------------------------------------------------------------------------------------------------
async def test_a_live_fault_from_a_gcs_is_a_detection_in_the_metrics(tmp_path):
    """A SIM_FLT_AX set from a third MAVLink client during the flight: the vehicle sends the PARAM_VALUE on every
    link, so the supervisor's tlog has the onset and the metrics count a "live step" detection, no false alarm."""
    scn = dataclasses.replace(load_scenario(), duration_s=9.0, faults=())
    injector = await MavClient.open(1, system_id=252)
    gcs = await MavClient.open(1)
    try:
        async with asyncio.timeout(90):
            opts = SupervisorOptions(base_port=0, shared_port=True, gcs_addr=(LOCALHOST, gcs.ports[0]),
                                     set_timeout_s=1.0)
            async with Supervisor(scn, hand_gains(), opts, tlog_path=tmp_path / "sup.tlog", duration_s=9.0) as sup:
                fopts = FleetOptions(gcs_addr=(LOCALHOST, gcs.ports[0]), gcs_base_port=0, sup_base_port=0,
                                     sup_target_base_port=sup.ports[0], sup_single_port=True, speedup=50.0,
                                     lockstep=True, lockstep_timeout_s=2.0)
                async with Fleet(scn, fopts) as fleet:
                    await gcs.wait_for(lambda r: r.type == "DEBUG_FLOAT_ARRAY" and r.sysid == SUPERVISOR_SYSID
                                       and r.msg.time_usec >= 4_000_000, timeout=60)
                    injector.send(M.MAVLink_param_set_message(2, 1, b"SIM_FLT_AX", 2.0, M.MAV_PARAM_TYPE_REAL32),
                                  (LOCALHOST, fleet.gcs_ports[1]))
                    await injector.wait_for(lambda r: r.type == "PARAM_VALUE" and r.sysid == 2, timeout=10)
                    await sup.run()
    finally:
        injector.close()
        gcs.close()
    log = read_runlog(tmp_path / "sup.tlog", scn)
    assert [f["param"] for f in log.meta["live_faults"]] == ["SIM_FLT_AX"]
    fault = controller_metrics(log, scn)["fault"]
    assert fault["false_alarms"] == 0
    live = [ev for ev in fault["events"] if ev["kind"] == "live step"]
    assert len(live) == 1 and live[0]["uav"] == 1
    assert live[0]["detect_delay_s"] is not None and 0.0 <= live[0]["detect_delay_s"] <= 0.5
    # not in the scenario's replay: its size is unknown, not that of "a fault of size 0"
    assert live[0]["magnitude"] is None and live[0]["estimate_rms_after_detect"] is None
