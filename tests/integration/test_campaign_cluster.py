"""mavform campaign on Dask: 200 draws on an embedded LocalCluster give the same table as the same draws run
serially; a real ``dask scheduler`` with two ``dask worker`` processes on 127.0.0.1 (free ports, no dashboards)
loses one worker to SIGKILL mid-campaign and every run is still in the table exactly once.

The families are short so that the tests stay bounded: the 200-draw comparison flies 0.5 s runs of 3-4 followers
with hand gains and the proposed law only; the scheduler test flies 2 s runs with all three controllers.
"""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time

import pyarrow.compute as pc
import pytest

from processes import ProcessOutput, stop_process, wait_until
from mavform.campaign.family import parse_family
from mavform.campaign.progress import Progress
from mavform.campaign.rows import comparable, to_table
from mavform.campaign.runner import open_client, run_campaign
from mavform.campaign.store import CampaignDir
from mavform.campaign.task import run_serial
from mavform.scenario import load_scenario

LOCALHOST = "127.0.0.1"
SHORT = {"family": {"name": "short", "duration_s": 0.5, "gains": "hand", "controllers": ["proposed"]},
         "followers": {"count": [3, 4]}, "faults": {"onset_first_s": 0.1, "onset_before_end_s": 0.1}}
FAMILY_TOML = """[family]
name = "short-all"
duration_s = 2.0
gains = "hand"
[followers]
count = [3, 5]
[faults]
onset_first_s = 0.5
onset_before_end_s = 0.5
"""


def free_port() -> int:
    """A TCP port free on 127.0.0.1 now (bound to 0 and released): never Dask's 8786/8787 defaults."""
    with socket.socket() as s:
        s.bind((LOCALHOST, 0))
        return s.getsockname()[1]


@pytest.mark.timeout(240)
def test_200_draws_on_a_local_cluster_equal_the_same_draws_run_serially(tmp_path):
    family = parse_family(SHORT, "short.toml")
    base = load_scenario()
    cdir = CampaignDir(tmp_path / "c")
    cdir.create("[family]\n", base, {"runs": 200})
    client, cluster = open_client(None, 2)
    try:
        outcome = run_campaign(client, family, base, cdir, range(200), stop=threading.Event(),
                               progress=Progress(200, 0, open(os.devnull, "w"), time.monotonic()))
    finally:
        client.close()
        cluster.close()
    assert (outcome.ran, outcome.errors, outcome.stopped) == (200, 0, False)
    table = cdir.consolidate()
    serial = to_table([row for r in run_serial(family, base, range(200)) for row in r["rows"]])
    assert table.num_rows == serial.num_rows >= 600
    assert set(table["controller"].to_pylist()) == {"proposed"}
    assert comparable(table).equals(comparable(serial))
    assert len(list(cdir.scenarios.glob("*.toml"))) == 200


def _start(cmd: list[str], procs: list, env: dict) -> subprocess.Popen:
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
    procs.append(proc)
    return proc


@pytest.mark.timeout(240)
def test_a_worker_killed_mid_campaign_loses_and_duplicates_nothing(tmp_path):
    env = {**os.environ, "PYTHONUNBUFFERED": "1", "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
    family = tmp_path / "family.toml"
    family.write_text(FAMILY_TOML)
    procs: list[subprocess.Popen] = []
    try:
        for _attempt in range(5):                     # a port taken between free_port() and the bind: another
            port = free_port()
            sched = _start(["dask", "scheduler", "--host", LOCALHOST, "--port", str(port), "--no-dashboard",
                            "--dashboard-address", f"{LOCALHOST}:{free_port()}"], procs, env)
            out = ProcessOutput(sched, "dask scheduler")
            try:
                out.wait_line(r"Scheduler at:\s+tcp://127\.0\.0\.1:" + str(port), 60, "the scheduler")
                break
            except AssertionError:
                stop_process(sched, signal.SIGTERM)
        else:
            pytest.fail("no free port for the dask scheduler in 5 attempts")
        address = f"tcp://{LOCALHOST}:{port}"
        workers = [_start(["dask", "worker", address, "--nthreads", "1", "--no-nanny", "--no-dashboard",
                           "--host", LOCALHOST, "--name", f"w{k}"], procs, env) for k in range(2)]
        outs = [ProcessOutput(w, f"worker {k}") for k, w in enumerate(workers)]
        for o in outs:
            o.wait_line(r"Registered to:", 60, "the worker's registration")
        runs, cdir = 30, CampaignDir(tmp_path / "c")
        campaign = _start([sys.executable, "-m", "mavform.cli", "campaign", "--family", str(family), "--runs",
                           str(runs), "--scheduler", address, "--out", str(cdir.root)], procs, env)
        camp_out = ProcessOutput(campaign, "mavform campaign")
        wait_until(lambda: cdir.scenarios.is_dir() and len(list(cdir.scenarios.glob("r*.toml"))) >= 6, 120,
                   "6 runs done", procs=[campaign])
        done_at_kill = len(list(cdir.scenarios.glob("r*.toml")))
        workers[0].send_signal(signal.SIGKILL)
        assert campaign.wait(180) == 0, camp_out.text(30)
        assert done_at_kill < runs
        table = cdir.consolidate()
        assert sorted(set(table["run"].to_pylist())) == list(range(runs))
        assert table.filter(pc.invert(pc.is_null(table["error"]))).num_rows == 0
        keys = list(zip(*(table[c].to_pylist() for c in ("run", "controller", "uav"))))
        parts = cdir.read_parts()                      # as written, before any de-duplication
        assert len(keys) == len(set(keys)) == parts.num_rows
        assert set(table["controller"].to_pylist()) == {"proposed", "baseline_hinf", "baseline_hinf_matched"}
        assert re.search(r"30/30 runs", camp_out.text())
    finally:
        for p in reversed(procs):
            stop_process(p, signal.SIGTERM, 10)
