"""mavform campaign stopped by SIGTERM (the signal a service manager or ``kill`` sends; a background process
ignores SIGINT) leaves a consistent table, and ``--resume`` finishes the campaign without running any draw
twice. A short family (1 s runs, hand gains, 3-5 followers, all three controllers) on one LocalCluster worker."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time

import pytest

from processes import ProcessOutput, stop_process, wait_until
from mavform.campaign.store import CampaignDir

FAMILY_TOML = """[family]
name = "short-stop"
duration_s = 1.0
gains = "hand"
[followers]
count = [3, 5]
[faults]
onset_first_s = 0.2
onset_before_end_s = 0.2
"""
RUNS = 24
#: draws of 80 s flights (about 7 s of a worker's time each): at the stop the worker is always mid-draw
LONG_TOML = FAMILY_TOML.replace("short-stop", "long-stop").replace("duration_s = 1.0", "duration_s = 80.0")


def _keys(table) -> list[tuple]:
    return list(zip(*(table[c].to_pylist() for c in ("run", "controller", "uav"))))


@pytest.mark.timeout(240)
def test_sigterm_leaves_a_consistent_table_and_resume_finishes_it(tmp_path):
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    family = tmp_path / "family.toml"
    family.write_text(FAMILY_TOML)
    cdir = CampaignDir(tmp_path / "c")
    cmd = [sys.executable, "-m", "mavform.cli", "campaign", "--out", str(cdir.root), "--workers", "1"]
    proc = subprocess.Popen([*cmd, "--family", str(family), "--runs", str(RUNS)], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, env=env)
    out = ProcessOutput(proc, "mavform campaign")
    try:
        wait_until(lambda: cdir.scenarios.is_dir() and len(list(cdir.scenarios.glob("r*.toml"))) >= 4, 120,
                   "4 runs done", procs=[proc])
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(60) == 128 + signal.SIGTERM, out.text(30)
    finally:
        stop_process(proc, signal.SIGTERM)
    out.wait_eof()
    assert "--resume" in out.text()
    state = json.loads((cdir.root / "campaign.json").read_text())
    table = cdir.consolidate()
    runs = set(table["run"].to_pylist())
    assert state["status"] == "interrupted" and state["done"] == len(runs) < RUNS
    assert len(_keys(table)) == len(set(_keys(table))) == cdir.read_parts().num_rows
    assert runs == cdir.done_runs() and all(cdir.scenario_path(f"r{r:06d}").exists() for r in runs)

    resumed = subprocess.run([*cmd, "--resume", "--no-report"], capture_output=True, text=True, env=env, timeout=180)
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    assert re.search(rf"{RUNS - len(runs)} of {RUNS} draws to run \({len(runs)} done\)", resumed.stderr)
    final = cdir.consolidate()
    assert sorted(set(final["run"].to_pylist())) == list(range(RUNS))
    parts = cdir.read_parts()                         # every part as written: a run done twice would show here
    assert len(_keys(parts)) == len(set(_keys(parts))) == final.num_rows
    assert json.loads((cdir.root / "campaign.json").read_text())["status"] == "complete"


@pytest.mark.timeout(120)
def test_sigterm_with_a_draw_in_flight_ends_quickly_and_quietly(tmp_path):
    """Was 4.5-6.4 s with Dask's warnings ('... ended with CancelledError', 'Worker process still alive after
    4.0 seconds, killing'): the nanny gave the worker process, busy with its draw, 4 s before it killed it."""
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    family = tmp_path / "family.toml"
    family.write_text(LONG_TOML.replace("count = [3, 5]", "count = [3, 3]"))
    cdir = CampaignDir(tmp_path / "c")
    proc = subprocess.Popen([sys.executable, "-m", "mavform.cli", "campaign", "--out", str(cdir.root), "--workers",
                             "1", "--family", str(family), "--runs", "50"], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, env=env)
    out = ProcessOutput(proc, "mavform campaign")
    try:                               # the first draw done: the worker has started the second (4 queued on it)
        wait_until(lambda: cdir.scenarios.is_dir() and any(cdir.scenarios.glob("r*.toml")), 90, "a run done",
                   procs=[proc])
        t0 = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(30) == 128 + signal.SIGTERM, out.text(30)
        stop_s = time.monotonic() - t0
    finally:
        stop_process(proc, signal.SIGKILL)
    out.wait_eof()
    # a bound on a hang, not a measurement (0.8-1.5 s measured, docs/campaigns.md; was 4.5-6.4 s): what the old
    # stop could not do is the quiet below, Dask's 'Worker process still alive after 4.0 seconds, killing'
    assert stop_s < 20, (stop_s, out.text(30))
    assert not [line for line in out.lines if "distributed." in line or "WARNING" in line], out.text(30)
    assert "--resume" in out.text() and json.loads((cdir.root / "campaign.json").read_text())["done"] >= 1
