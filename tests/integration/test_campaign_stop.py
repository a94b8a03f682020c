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
