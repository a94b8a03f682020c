"""`mavform demo` / `mavform supervise` options: bad input is one line and exit 2; the tlog writer/reader basics."""

from __future__ import annotations

import pytest
from pymavlink.dialects.v20 import common as M

from mavform.cli import main
from mavform.supervisor.tlog import TlogWriter, iter_tlog


@pytest.mark.parametrize("command", ["demo", "supervise"])
def test_missing_scenario_file_is_one_line_exit_2(command, tmp_path, capsys):
    assert main([command, "--scenario", str(tmp_path / "nope.toml"), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "error" in err[0] and "Traceback" not in err[0]


@pytest.mark.parametrize("argv", [["demo", "--speedup", "-3"], ["supervise", "--gcs", "localhost"]])
def test_bad_option_values_are_rejected_by_the_parser(argv, capsys):
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    assert len(capsys.readouterr().err.splitlines()) == 1


def test_tlog_records_round_trip(tmp_path):
    mav = M.MAVLink(None, 245, 191)
    msgs = [M.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3),
            M.MAVLink_named_value_int_message(1200, b"mf_t0", 1200),
            M.MAVLink_statustext_message(4, b"UAV 1: fault detected")]
    with TlogWriter(tmp_path / "x.tlog") as w:
        for i, m in enumerate(msgs):
            w.write(m.pack(mav), t_us=1_000_000 + i)
    got = list(iter_tlog(tmp_path / "x.tlog"))
    assert [t for t, _ in got] == [1_000_000, 1_000_001, 1_000_002]
    assert [m.get_type() for _, m in got] == ["HEARTBEAT", "NAMED_VALUE_INT", "STATUSTEXT"]
