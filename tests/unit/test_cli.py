"""The command line: clear one-line errors with exit code 2, and the files each command writes."""

import json
import subprocess
import sys

import pytest

from mavform.cli import main


def run(*args, timeout=120):
    return subprocess.run([sys.executable, "-m", "mavform.cli", *args], capture_output=True, text=True,
                          timeout=timeout)


@pytest.mark.parametrize("content, field", [
    ("[funnel]\ndecay_per_s = -1\n", "funnel.decay_per_s"),
    ("[graph]\npinning = [1, 1, 0, 1]\nadjacency = [[0,0,0,0],[0,0,0,0],[0,0,0,0],[0,0,0,0]]\n", "UAV 3"),
    ("[scenario\n", "invalid TOML"),
])
def test_bad_scenario_is_one_line_exit_2(tmp_path, content, field):
    path = tmp_path / "bad.toml"
    if content.startswith("[graph]"):
        # a complete scenario with the graph replaced: everything else from the built-in file
        from mavform.scenario import default_scenario_path
        text = default_scenario_path().read_text()
        start = text.index("[graph]")
        end = text.index("[leader]")
        content = text[:start] + content + "\n" + text[end:]
    path.write_text(content)
    proc = run("reproduce", "--scenario", str(path), "--no-figures", "--out", str(tmp_path / "out"))
    assert proc.returncode == 2
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and field in lines[0], proc.stderr
    assert "Traceback" not in proc.stderr


def test_missing_scenario_file(tmp_path, capsys):
    assert main(["reproduce", "--scenario", str(tmp_path / "nope.toml"), "--out", str(tmp_path)]) == 2
    assert "cannot read" in capsys.readouterr().err


def test_reproduce_writes_the_metrics_schema(tmp_path):
    out = tmp_path / "run"
    assert main(["reproduce", "--gains", "hand", "--duration", "6", "--out", str(out)]) == 0
    assert main(["reproduce", "--gains", "hand", "--duration", "2", "--out", str(tmp_path / "short")]) == 0
    doc = json.loads((out / "metrics.json").read_text())
    assert doc["scenario"] == "paper" and doc["seed"] == 1 and doc["t_final_s"] == pytest.approx(6.0)
    assert doc["departures"] == {"duration_s": 6.0, "control.gains": "hand"}
    assert set(doc["controllers"]) == {"proposed", "baseline_hinf", "baseline_hinf_matched"}
    proposed = doc["controllers"]["proposed"]
    for key in ("per_uav", "settle_time_s", "min_separation_m", "funnel_violations", "fault", "event_trigger"):
        assert key in proposed
    assert {"id", "mean_abs_err_m", "max_abs_err_m", "mean_abs_err_after_5s_m",
            "max_abs_err_after_5s_m"} <= set(proposed["per_uav"][0])
    figures = sorted(p.name for p in out.glob("*.png"))
    assert "fig3_trajectories_3d.png" in figures and "fig6_error_bars.png" in figures and len(figures) == 8
    assert all((out / f).stat().st_size > 20_000 for f in figures)


def test_synthesize_writes_gains_json(tmp_path):
    out = tmp_path / "gains.json"
    proc = run("synthesize", "--json", str(out))
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(out.read_text())
    for key in ("solver", "status", "solve_time_s", "rho", "verified_hinf", "rho_composite", "K1", "K2", "L", "G",
                "s_range", "H", "C", "W", "M", "printed_theorem3"):
        assert key in doc, key
    assert doc["solver"] == "CLARABEL" and doc["status"] == "optimal"
    assert doc["printed_theorem3"]["status"].startswith("infeasible")
    assert doc["verified_hinf"] <= doc["rho"]
    assert "CLARABEL" in proc.stdout


def test_help_explains_every_command():
    proc = run("--help")
    assert proc.returncode == 0
    for cmd in ("demo", "supervise", "reproduce", "synthesize"):
        assert cmd in proc.stdout


def test_supervise_without_a_fleet_is_one_line_exit_2():
    """The discovery timeout is raised inside the supervisor's TaskGroup; the CLI still prints one line."""
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    proc = run("supervise", "--base-port", str(port), "--single-port", "--gcs", "127.0.0.1:9",
               "--discover-timeout", "1", timeout=60)
    assert proc.returncode == 2, proc.stderr
    errors = [line for line in proc.stderr.splitlines() if "error" in line]
    assert len(errors) == 1 and "no HEARTBEAT" in errors[0]
    assert "Traceback" not in proc.stderr
