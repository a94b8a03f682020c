"""The command line: clear one-line errors with exit code 2, help that shows defaults as typed, the live status
block of ``supervise``, and the files each command writes."""

import json
import os
import re
import select
import subprocess
import sys
import time

import pytest

from mavform.cli import build_parser, main
from mavform.cli.live import StatusDisplay, status_lines
from mavform.core.gains import hand_gains
from mavform.scenario import load_scenario
from mavform.supervisor import Supervisor, SupervisorOptions

COMMANDS = ("demo", "supervise", "reproduce", "synthesize")


def run(*args, timeout=120):
    return subprocess.run([sys.executable, "-m", "mavform.cli", *args], capture_output=True, text=True,
                          timeout=timeout)


@pytest.mark.parametrize("content, field", [
    ('base = "paper"\n[funnel]\ndecay_per_s = -1\n', "funnel.decay_per_s"),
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


def test_synthesize_refuses_a_json_path_it_cannot_write_before_solving(tmp_path):
    """Before, it solved for seconds and then failed on the missing folder."""
    proc = run("synthesize", "--json", str(tmp_path / "missing" / "gains.json"))
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [f"mavform synthesize: error: --json {tmp_path / 'missing' / 'gains.json'}"
                                                f": no such folder {tmp_path / 'missing'}"]
    assert "total (synthesis" not in proc.stdout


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


def test_supervise_without_a_fleet_is_one_line_exit_2(tmp_path):
    """The discovery timeout is raised inside the supervisor's TaskGroup; the CLI still prints one line."""
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    proc = run("supervise", "--base-port", str(port), "--single-port", "--gcs", "127.0.0.1:9",
               "--discover-timeout", "1", "--out", str(tmp_path / "run"), timeout=60)
    assert proc.returncode == 2, proc.stderr
    errors = [line for line in proc.stderr.splitlines() if "error" in line]
    assert len(errors) == 1 and "no HEARTBEAT" in errors[0]
    assert "Traceback" not in proc.stderr
    assert not (tmp_path / "run").exists()          # nothing heard: no folder holding a tlog of our HEARTBEATs
    assert f"nothing heard from any vehicle: {tmp_path / 'run'} not kept" in proc.stderr


def test_a_run_folder_of_a_supervisor_that_heard_something_is_kept(tmp_path):
    from mavform.cli.supervise import _discard_if_nothing_heard
    from mavform.link.codec import MavCodec, mavlink
    from mavform.supervisor.tlog import TlogWriter

    hb = mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_FIXED_WING, mavlink.MAV_AUTOPILOT_PX4, 0, 0, 0, 3)
    for who, kept in ((200, False), (77, True)):       # only our own HEARTBEATs; a stray vehicle's too
        out = tmp_path / f"run-{who}"
        out.mkdir()
        with TlogWriter(out / "supervisor.tlog") as tlog:
            tlog.write_many([MavCodec(200, 191).encode(hb)], 1)
            tlog.write_many([MavCodec(who, 1).encode(hb)], 2)
        assert _discard_if_nothing_heard(out, 200) is not kept and out.exists() is kept


# ---------------------------------------------------------------------------------------------- argparse
@pytest.mark.parametrize("argv", [
    ["bogus"],
    ["--nope"],
    ["demo", "--speedup", "x"],
    ["demo", "--speedup", "-3"],
    ["demo", "--gcs", "localhost"],
    ["demo", "--nope"],
    ["supervise", "--gcs", "127.0.0.1:99999"],
    ["supervise", "--base-port", "0"],
    ["supervise", "--sysid", "300"],
    ["supervise", "--discover-timeout"],
    ["reproduce", "--duration", "-1"],
    ["reproduce", "--seed", "-3"],
    ["reproduce", "extra"],
    ["synthesize", "--json"],
    ["synthesize", "--seed", "one"],
], ids=" ".join)
def test_an_argparse_error_is_one_line_exit_2(argv, capsys):
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    captured = capsys.readouterr()
    lines = captured.err.splitlines()
    assert len(lines) == 1 and "error:" in lines[0], captured.err
    assert lines[0].startswith(f"mavform {argv[0]}: error:" if argv[0] in COMMANDS else "mavform: error:")
    assert captured.out == ""


def test_an_argparse_error_is_one_line_in_a_real_process():
    proc = run("demo", "--speedup", "x", timeout=60)
    assert proc.returncode == 2
    assert proc.stderr.splitlines() == [
        "mavform demo: error: argument --speedup: expected a number, got 'x' (see mavform demo --help)"]


def _help(argv, capsys, monkeypatch) -> str:
    monkeypatch.setenv("COLUMNS", "100")
    with pytest.raises(SystemExit) as exc:
        main([*argv, "--help"])
    assert exc.value.code == 0
    return capsys.readouterr().out


def _option_blocks(text: str) -> list[str]:
    """Every option's help, continuation lines joined."""
    blocks = []
    for line in text.split("options:", 1)[1].splitlines():
        if re.match(r"\s{2}-", line):
            blocks.append(line.strip())
        elif line.strip() and blocks:
            blocks[-1] += " " + line.strip()
    return blocks


@pytest.mark.parametrize("command", COMMANDS)
def test_help_shows_defaults_as_typed_once(command, capsys, monkeypatch):
    text = _help([command], capsys, monkeypatch)
    assert "(default: None)" not in text and "(default: False)" not in text
    assert "('" not in text                       # no tuple repr of an address
    blocks = _option_blocks(text)
    assert blocks[0].startswith("-h, --help") and any(b.startswith("--scenario FILE") for b in blocks)
    for block in blocks:
        assert block.count("(default") <= 1, block
    if command in ("demo", "supervise"):
        gcs = next(b for b in blocks if b.startswith("--gcs"))
        assert gcs.startswith("--gcs HOST:PORT") and gcs.endswith("(default: 127.0.0.1:14550)"), gcs
    if command == "supervise":
        ports = {b.split()[0]: b for b in blocks}
        assert ports["--base-port"].endswith("(default: 14540)")
        assert ports["--bind"].endswith("(default: 127.0.0.1)")
        assert ports["--discover-timeout"].endswith("(default: 30)")


def test_defaults_typed_as_text_are_parsed_values():
    ns = build_parser().parse_args(["supervise"])
    assert ns.gcs == ("127.0.0.1", 14550) and ns.base_port == 14540 and ns.discover_timeout == 30.0
    assert build_parser().parse_args(["demo"]).speedup == 1.0


# ----------------------------------------------------------------------------------------- status block
def test_status_lines_from_the_supervisor_alone():
    scn = load_scenario(None)
    # constructed, not entered: no socket is opened
    sup = Supervisor(scn, hand_gains(), SupervisorOptions(base_port=0, shared_port=True), tlog_path=None)
    lines = status_lines(sup)
    assert len(lines) == 1 + scn.n_followers
    head = lines[0]
    assert "discover" in head and "leader" in head and "ticks 0" in head and "missing 0" in head
    assert "sim" not in head                     # no fleet in this process: only what the supervisor knows
    for k, line in enumerate(lines[1:], start=1):
        assert line.startswith(f"  UAV {k} (sysid {k + 1})") and "err" in line and "trigger" in line


def test_status_display_redraws_in_place_on_a_terminal():
    master, slave = os.openpty()
    with open(slave, "w") as stream, open(master, "rb", buffering=0) as reader:
        display = StatusDisplay(stream, period_plain=None)
        assert display.tty
        display.refresh(["a", "b"], 0.0)
        display.refresh(["c", "d"], 0.1)
        out = ""
        while out.count("\x1b[J") < 2 and select.select([reader], [], [], 5)[0]:
            out += reader.read(4096).decode()
    assert "\x1b[2A" in out and out.index("a") < out.index("\x1b[2A") < out.index("c")


def test_status_display_plain_output_off_when_asked(capsys):
    display = StatusDisplay(sys.stdout, period_plain=None)
    display.refresh(["a"], 0.0, final=True)
    assert capsys.readouterr().out == ""


def test_supervise_on_a_terminal_shows_the_status_block(tmp_path):
    """``mavform supervise`` with its stdout on a pty: the status block (here in the discovery phase, no fleet)
    is drawn in place, then the discovery timeout is one error line on stderr."""
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    master, slave = os.openpty()
    proc = subprocess.Popen([sys.executable, "-m", "mavform.cli", "supervise", "--gains", "hand", "--base-port",
                             str(port), "--single-port", "--gcs", "127.0.0.1:9", "--discover-timeout", "1",
                             "--out", str(tmp_path / "run")], stdout=slave, stderr=subprocess.PIPE, text=True)
    os.close(slave)
    out = b""
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        ready, _, _ = select.select([master], [], [], 0.5)
        if ready:
            try:
                chunk = os.read(master, 65536)
            except OSError:                       # the child closed the pty
                break
            if not chunk:
                break
            out += chunk
        elif proc.poll() is not None:
            break
    os.close(master)
    err = proc.communicate(timeout=30)[1]
    text = out.decode(errors="replace")
    assert proc.returncode == 2, err
    assert "listening on udp" in text
    assert "\x1b[2K" in text and "discover" in text and "leader" in text
    assert "UAV 1 (sysid 2)" in text and "UAV 4 (sysid 5)" in text
    errors = [line for line in err.splitlines() if "error" in line]
    assert len(errors) == 1 and "no HEARTBEAT" in errors[0] and "Traceback" not in err


def test_a_run_too_long_to_hold_in_memory_is_one_line(monkeypatch, capsys):
    """``reproduce --duration 1e12`` asked numpy for 364 TiB: a MemoryError traceback, exit 1."""
    import mavform.cli.reproduce

    def too_big(ns):
        raise MemoryError("Unable to allocate 364. TiB for an array with shape (50000000000001,)")

    monkeypatch.setattr(mavform.cli.reproduce, "run", too_big)
    assert main(["reproduce", "--duration", "1e12"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("mavform reproduce: error: out of memory (Unable to allocate 364. TiB") and "--duration" in err
    assert err.count("\n") == 1


def test_a_run_that_wrote_nothing_leaves_no_empty_run_folder(monkeypatch, capsys, tmp_path):
    """Was: the out-of-memory line, and an empty --out folder left behind; a folder the user had is kept."""
    import mavform.cli.reproduce

    def too_big(ns, inputs, out):
        raise MemoryError("Unable to allocate 364. TiB")

    monkeypatch.setattr(mavform.cli.reproduce, "_reproduce", too_big)
    assert main(["reproduce", "--out", str(tmp_path / "new")]) == 2
    assert not (tmp_path / "new").exists()
    (tmp_path / "mine").mkdir()
    assert main(["reproduce", "--out", str(tmp_path / "mine")]) == 2
    assert (tmp_path / "mine").is_dir()


@pytest.mark.parametrize("command", ["reproduce", "supervise", "demo"])
def test_an_out_that_is_a_file_is_one_line_naming_out(command, tmp_path, capsys):
    """``supervise --out /etc/passwd`` said 'is not empty' and wrote /etc/passwd-2/; reproduce said
    '[Errno 17] File exists' after the synthesis."""
    afile = tmp_path / "notes.txt"
    afile.write_text("mine\n")
    assert main([command, "--gains", "hand", "--out", str(afile)]) == 2
    assert capsys.readouterr().err == f"mavform {command}: error: --out {afile}: exists and is not a folder\n"
    assert not (tmp_path / "notes.txt-2").exists() and afile.read_text() == "mine\n"
    assert main([command, "--gains", "hand", "--out", str(afile / "run")]) == 2
    assert "cannot create the folder" in capsys.readouterr().err


def test_a_supervisor_sysid_that_is_a_vehicles_is_refused(tmp_path, capsys):
    """``--sysid 3`` flew with UAV 2's sysid: its STATUSTEXTs and commands looked like UAV 2's to a GCS."""
    assert main(["supervise", "--gains", "hand", "--sysid", "3", "--base-port", "0", "--single-port",
                 "--discover-timeout", "0.1", "--out", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("mavform supervise: error: --sysid 3: that is a vehicle's (the fleet is sysids 1..5)"), err


def _children(pid: int) -> list[int]:
    try:
        with open(f"/proc/{pid}/task/{pid}/children") as f:
            return [int(c) for c in f.read().split()]
    except OSError:
        return []


@pytest.mark.skipif(not os.path.exists("/proc/self/task"), reason="needs Linux /proc")
def test_sigterm_on_reproduce_leaves_no_orphan_worker(tmp_path):
    """``kill -TERM`` on reproduce killed it outright while its forked baseline worker waited for work for ever
    (orphans sleeping under init, one per interrupted run)."""
    proc = subprocess.Popen([sys.executable, "-m", "mavform.cli", "reproduce", "--gains", "hand", "--no-figures",
                             "--duration", "40", "--out", str(tmp_path / "r")],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    while not (kids := _children(proc.pid)) and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.02)
    assert kids, "the baselines' worker never started"
    time.sleep(0.3)
    proc.terminate()
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 143 and "Traceback" not in err, err
    gone = time.monotonic() + 30
    while any(os.path.exists(f"/proc/{k}") for k in kids) and time.monotonic() < gone:
        time.sleep(0.05)
    left = [k for k in kids if os.path.exists(f"/proc/{k}")]
    for k in left:
        os.kill(k, 15)
    assert not left, f"orphan worker(s) {left}"


@pytest.mark.parametrize("doc, says", [
    ([1, 2], "expected a JSON object with K1, K2, L, G, s_range, got a list"),
    ({"K1": "a", "K2": [], "L": [], "G": [], "s_range": 5}, "gains.K1: expected a matrix of numbers"),
    ("s_range=[1, 'x']", "gains.s_range: expected [lo, hi] (two numbers)"),
    ("K1=[[1, 2], [3, 4]]", "gains.K1: expected shape (3, 6), got (2, 2)"),
    ("s_range=[2, 1]", "gains.s_range: expected 0 <= lo <= hi"),
    ("-K2", "missing key 'K2'"),
])
def test_a_gains_file_that_is_not_a_gain_set_is_one_line(doc, says, tmp_path, capsys):
    """``--gains list.json`` (a JSON list, or wrong types) ended in a TypeError traceback."""
    import json

    if isinstance(doc, str):                 # a change to a valid gains.json
        good = hand_gains().to_json()
        key, _, value = doc.lstrip("-").partition("=")
        if doc.startswith("-"):
            del good[key]
        else:
            good[key] = eval(value)          # noqa: S307  (the test's own literals)
        doc = {k: (v.tolist() if hasattr(v, "tolist") else v) for k, v in good.items()}
    path = tmp_path / "gains.json"
    path.write_text(json.dumps(doc))
    assert main(["reproduce", "--gains", str(path), "--out", str(tmp_path / "run"), "--no-figures"]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"mavform reproduce: error: gains file {str(path)!r}: {says}") and err.count("\n") == 1


@pytest.mark.parametrize("command, option", [("demo", ["--airframe", "foo"]), ("demo", ["--signing-key", "NOKEY"]),
                                             ("supervise", ["--signing-key", "NOKEY"])])
def test_a_bad_airframe_or_key_is_refused_before_the_run_folder_is_made(command, option, tmp_path, capsys):
    """``demo --airframe foo`` and ``--signing-key /nonexist`` were refused after the run folder was created,
    leaving it empty."""
    option = [str(tmp_path / "missing.key") if o == "NOKEY" else o for o in option]
    out = tmp_path / "run"
    assert main([command, "--gains", "hand", "--out", str(out), *option]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and ("--airframe" in err or "cannot read" in err)
    assert not out.exists()


def test_a_port_in_use_is_one_line_without_pythons_errno(tmp_path, capsys):
    """``supervise`` on a port another program holds: one line, without Python's '[Errno 98]' prefix."""
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as held:
        held.bind(("127.0.0.1", 0))
        port = held.getsockname()[1]
        assert main(["supervise", "--gains", "hand", "--bind", "127.0.0.1", "--base-port", str(port),
                     "--single-port", "--discover-timeout", "0.1", "--out", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("mavform supervise: error: ") and err.count("\n") == 1
    assert f"cannot bind udp 127.0.0.1:{port}" in err and "Errno" not in err


def test_off_a_terminal_the_supervisors_events_are_printed_one_per_line(capsys, monkeypatch):
    """Not on a terminal (a log file, a pipe) only warnings reached stderr: a take-over's `join starts` / `join
    done` and a fault's clearing (INFO) were never seen. They are printed, unless logging is configured."""
    import logging

    from mavform.cli.live import routed_logs

    monkeypatch.setattr(logging.getLogger(), "handlers", [])      # as in the command (pytest adds its own)
    log = logging.getLogger("mavform.supervisor.machine")
    with routed_logs(False, plain=True):
        log.info("UAV 2: join done in 7.9 s")
        log.warning("UAV 1: fault detected")
    log.info("after: not printed")
    with routed_logs(False):                     # plain not asked (demo --quiet, benchmarks): as before
        log.info("quiet: not printed")
    assert capsys.readouterr().err == "UAV 2: join done in 7.9 s\nUAV 1: fault detected\n"


def test_the_supervisors_default_sysid_leaves_a_large_fleet_alone():
    """A fleet of 199 followers or more holds sysid 200: refusing it (to keep the supervisor off a vehicle's
    sysid) refused every such fleet by default (the 250-follower benchmark). The default is then N + 2."""
    from mavform.supervisor.state import SupervisorError, supervisor_sysid

    assert supervisor_sysid(None, 4) == 200 and supervisor_sysid(None, 198) == 200
    assert supervisor_sysid(None, 199) == 201 and supervisor_sysid(None, 250) == 252
    assert supervisor_sysid(None, 253) == 255 and supervisor_sysid(220, 4) == 220
    for requested, followers in ((None, 254), (200, 250), (5, 4)):
        with pytest.raises(SupervisorError):
            supervisor_sysid(requested, followers)
    scn = load_scenario().with_followers(250)
    sup = Supervisor(scn, hand_gains(), SupervisorOptions(base_port=0, shared_port=True))
    assert sup.options.sysid == sup.machine.options.sysid == 252


def test_offline_commands_say_they_fly_the_point_mass_whatever_the_scenario_s_airframe(capsys):
    """`reproduce --scenario scenarios/jsbsim-cub.toml` printed point-mass results without a word."""
    from pathlib import Path

    from mavform.cli.options import note_offline_airframe

    root = Path(__file__).resolve().parents[2]
    assert note_offline_airframe(load_scenario(), "reproduce") is None
    line = note_offline_airframe(load_scenario(str(root / "scenarios" / "jsbsim-cub.toml")), "reproduce")
    assert line == ("mavform reproduce: note: offline, every run flies the paper's point mass with acceleration "
                    "commands; this scenario's control.airframe = jsbsim:J3Cub and control.output = px4-attitude "
                    "are flown over MAVLink by `mavform demo --scenario FILE`")
    assert capsys.readouterr().err == line + "\n"
    realistic = note_offline_airframe(load_scenario(str(root / "scenarios" / "paper-realistic.toml")), "campaign")
    assert realistic.startswith("mavform campaign: note:") and "control.airframe = realistic" in realistic
