"""`mavform demo` / `mavform supervise` options: bad input is one line and exit 2; the tlog writer/reader basics."""

from __future__ import annotations

import os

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


def test_tlog_writer_writes_whole_records_in_one_write_per_flush(tmp_path, monkeypatch):
    """A kill -9 can only land between two os.write calls: each one must end on a record boundary."""
    writes = []
    real_write = os.write
    monkeypatch.setattr(os, "write", lambda fd, data: writes.append(len(data)) or real_write(fd, data))
    mav = M.MAVLink(None, 200, 191)
    packet = M.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3).pack(mav)
    path = tmp_path / "w.tlog"
    clock = iter(range(0, 10**9, 1000))
    w = TlogWriter(path, clock_us=lambda: next(clock))
    for tick in range(3):
        w.write_many([packet] * 5)
        assert path.stat().st_size == tick * 5 * (8 + len(packet))      # nothing written before the flush
        w.flush()
    assert writes == [5 * (8 + len(packet))] * 3
    # with nobody flushing (before the formation starts), the buffer is written by itself when 0.5 s old
    for _ in range(600):
        w.write(packet)
    assert len(writes) > 3 and all(n % (8 + len(packet)) == 0 for n in writes)
    w.close()
    assert path.stat().st_size == (15 + 600) * (8 + len(packet)) == w.records * (8 + len(packet))
    assert len(list(iter_tlog(path))) == w.records


def test_a_tlog_cut_anywhere_reads_to_its_last_whole_record(tmp_path):
    """kill -9 during a write can tear the last record (Linux stops a write at a page boundary): iter_tlog and
    pymavlink's tlog reader (mavlogdump.py) must then yield every whole record before the cut, and no BAD_DATA."""
    from pymavlink import mavutil

    mav = M.MAVLink(None, 200, 191)
    packets = [M.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3).pack(mav),
               M.MAVLink_named_value_float_message(5, b"mf_x", 1.5).pack(mav),
               M.MAVLink_statustext_message(6, b"UAV 2: out of the formation (LOITER)").pack(mav)]
    with TlogWriter(tmp_path / "whole.tlog") as w:
        for i in range(30):
            w.write(packets[i % 3], t_us=1000 * i)
    data = (tmp_path / "whole.tlog").read_bytes()
    ends, at = [], 0                                  # the byte where each record ends
    for i in range(30):
        at += 8 + len(packets[i % 3])
        ends.append(at)
    cut_path = tmp_path / "cut.tlog"
    for cut in range(ends[-4], len(data) + 1):       # every byte of the last three records
        cut_path.write_bytes(data[:cut])
        whole = sum(e <= cut for e in ends)
        assert [t for t, _ in iter_tlog(cut_path)] == [1000 * i for i in range(whole)], cut
        conn = mavutil.mavlink_connection(str(cut_path), dialect="common")
        try:
            types = []
            while (msg := conn.recv_match()) is not None:
                types.append(msg.get_type())
        finally:
            conn.close()
        assert "BAD_DATA" not in types and len(types) == whole, (cut, types[-3:])



def test_a_loss_fault_under_an_attitude_output_has_no_made_up_truth(tmp_path):
    """The truth replay's f = −δu needs the acceleration command, which an attitude output does not send: the
    metrics must say 'unknown' (magnitude None), not compare the estimate with a fault of size 0; the detection
    itself is still counted."""
    import asyncio
    import dataclasses

    from mavform.cli.demo import fly
    from mavform.cli.live import supervisor_run_folder
    from mavform.core.gains import hand_gains
    from mavform.scenario import load_scenario

    paper = load_scenario()
    loss = dataclasses.replace(paper.faults[1], uav=2, onset_s=2.0, delta=0.5)
    scn = dataclasses.replace(paper, duration_s=5.0, faults=(loss,))
    sup = asyncio.run(fly(scn, hand_gains(), tmp_path, lockstep=True, quiet=True, output="px4-attitude"))
    doc = supervisor_run_folder(tmp_path, sup.machine.scn, sup=sup, sysid=sup.machine.options.sysid,
                                gains_source="hand", extra={}, figures=False)
    event = doc["controllers"]["proposed"]["fault"]["events"][0]
    assert event["uav"] == 2 and event["magnitude"] is None
    assert event["detection"] in ("detected", "not_detected")
