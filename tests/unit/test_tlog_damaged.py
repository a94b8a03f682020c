"""Damaged tlogs (mavform/supervisor/tlog_reader.py): the reader resynchronises after damaged bytes, keeps every
good record, counts what it skipped, and ``read_runlog`` / ``plot_tlog`` say so in one line on stderr.

The log is a real supervisor tlog: the sans-I/O machine flying the fleet model for 7 s (:mod:`peer_pair`, no
socket), written by :class:`~mavform.supervisor.tlog.TlogWriter`. The damage is made at known places, so each
test knows exactly which records must come back. Before the fix the reader stopped at the first byte that was
not a record boundary, silently (a probe with 1000 random bytes a third of the way in read 3570 of 10555
records, and ``plot_tlog`` said the formation ran 2.6 s of its 10).
"""

from __future__ import annotations

import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from mavform.core.gains import hand_gains
from mavform.link.codec import mavlink
from mavform.supervisor.tlog import TlogDamage, iter_tlog, read_runlog
from peer_pair import PeerPair, short

ROOT = Path(__file__).resolve().parents[2]
GARBAGE = np.random.default_rng(1000).integers(0, 256, 1000, dtype=np.uint8).tobytes()
TS_BYTES = 8                    # a record: the 8-byte big-endian timestamp, then the packet
MSGID_AT = (7, 8, 9)            # a MAVLink 2 packet's msgid bytes (low, middle, high)


@dataclass
class Clean:
    path: Path
    data: bytes
    records: list               # [(timestamp_us, packet bytes)]
    starts: list                # each record's offset in the file
    scn: object
    log: object                 # its RunLog


def read(path) -> tuple[list, TlogDamage]:
    damage = TlogDamage()
    return [(ts, bytes(msg.get_msgbuf())) for ts, msg in iter_tlog(path, damage)], damage


def write(tmp_path, data: bytes, name: str = "damaged.tlog") -> Path:
    path = tmp_path / name
    path.write_bytes(data)
    return path


def assert_same_run(log, ref) -> None:
    for name, value in vars(ref).items():
        if isinstance(value, np.ndarray):
            assert np.array_equal(getattr(log, name), value, equal_nan=True), name
        elif name != "meta":
            assert getattr(log, name) == value, name
    assert {k: v for k, v in log.meta.items() if k not in ("source", "tlog_damage")} == \
        {k: v for k, v in ref.meta.items() if k != "source"}


def one_warning(err: str, path, text: str) -> None:
    lines = err.splitlines()
    assert len(lines) == 1 and lines[0].endswith(f"warning: {path}: {text}"), err


@pytest.fixture(scope="module")
def clean(tmp_path_factory) -> Clean:
    path = tmp_path_factory.mktemp("tlog") / "clean.tlog"
    scn = short(7.0, faults=())
    pair = PeerPair(scn, hand_gains(), tlog=path)
    pair.run_until(7.0)
    pair.close_tlog()
    records, damage = read(path)
    data = path.read_bytes()
    starts = list(np.cumsum([0] + [TS_BYTES + len(p) for _, p in records])[:-1])
    assert damage == TlogDamage() and len(records) > 5000
    assert starts[-1] + TS_BYTES + len(records[-1][1]) == len(data)
    log = read_runlog(path, scn)
    assert "tlog_damage" not in log.meta and log.t[-1] > 5.0
    return Clean(path, data, records, starts, scn, log)


@pytest.mark.parametrize("where", ["between records a third of the way in", "in front"])
def test_garbage_inserted_loses_no_record(clean, tmp_path, capsys, where):
    """1000 random bytes between two records or in front of the log: every record is read (the same count,
    the same bytes, the same RunLog), and the one warning line says the 1000 bytes skipped."""
    k = clean.starts[len(clean.starts) // 3] if where.startswith("between") else 0
    path = write(tmp_path, clean.data[:k] + GARBAGE + clean.data[k:])
    records, damage = read(path)
    assert len(records) == len(clean.records) and records == clean.records
    assert (damage.skipped_bytes, damage.regions, damage.torn_tail_bytes) == (1000, 1, 0)
    capsys.readouterr()
    log = read_runlog(path, clean.scn)
    assert_same_run(log, clean.log)
    assert log.meta["tlog_damage"] == {"skipped_bytes": 1000, "regions": 1, "torn_tail_bytes": 0}
    one_warning(capsys.readouterr().err, path,
                "1000 bytes skipped in 1 damaged region(s) (records after them kept)")


def overwritten(clean: Clean) -> tuple[bytes, list, int]:
    """The user's probe: 1000 random bytes written over the log a third of the way in. Returns the bytes, the
    records that must come back (every one the garbage did not touch) and the bytes skipped to find them."""
    at = len(clean.data) // 3 + 17
    data = clean.data[:at] + GARBAGE + clean.data[at + len(GARBAGE):]
    ends = [s + TS_BYTES + len(p) for s, (_, p) in zip(clean.starts, clean.records)]
    kept = [r for r, s, e in zip(clean.records, clean.starts, ends) if e <= at or s >= at + len(GARBAGE)]
    first_lost = next(s for s, e in zip(clean.starts, ends) if e > at)
    next_kept = next(s for s in clean.starts if s >= at + len(GARBAGE))
    return data, kept, next_kept - first_lost


def test_garbage_written_over_the_log_loses_only_the_records_it_hit(clean, tmp_path, capsys):
    data, kept, skipped = overwritten(clean)
    path = write(tmp_path, data)
    records, damage = read(path)
    assert records == kept and len(kept) > len(clean.records) - 20
    assert (damage.skipped_bytes, damage.regions) == (skipped, 1)
    capsys.readouterr()
    log = read_runlog(path, clean.scn)
    assert log.t[-1] == clean.log.t[-1] and np.isin(log.t, clean.log.t).all()        # the whole formation,
    assert len(log.t) >= len(clean.log.t) - 2                      # less the ticks whose mf_state was hit (2)
    one_warning(capsys.readouterr().err, path,
                f"{skipped} bytes skipped in 1 damaged region(s) (records after them kept)")


def test_a_torn_last_record_is_dropped_and_counted(clean, tmp_path, capsys):
    """The file cut inside its last record (a kill -9 during a write, a copy cut short): every whole record is
    read, the torn one is counted, never an error."""
    last = TS_BYTES + len(clean.records[-1][1])
    for cut in (1, 7, 8, 9, 12, last - 1):
        path = write(tmp_path, clean.data[:clean.starts[-1] + cut], f"cut{cut}.tlog")
        records, damage = read(path)
        assert records == clean.records[:-1], cut
        assert (damage.skipped_bytes, damage.regions, damage.torn_tail_bytes) == (cut, 1, cut)
        capsys.readouterr()
        log = read_runlog(path, clean.scn)
        assert_same_run(log, clean.log)
        one_warning(capsys.readouterr().err, path, f"the last record is torn: {cut} bytes dropped")


def test_a_byte_corrupted_inside_a_record_drops_that_record_only(clean, tmp_path):
    """Every byte of three records (a LOCAL_POSITION_NED, a DEBUG_FLOAT_ARRAY, a HEARTBEAT) changed in turn:
    the record is dropped and counted, the rest read. Two cases cannot be seen and are kept, as pymavlink keeps
    them: the timestamp's three low bytes (a step under 16.7 s is a plausible stamp; not tried), and a msgid
    turned into one the dialect does not know (no crc_extra, no CRC check: it comes back as UNKNOWN_<id>)."""
    lo, n = len(clean.records) // 2, 600               # 600 records from the formation: many short trials
    prefix = clean.data[clean.starts[lo]:clean.starts[lo + n]]
    ref = clean.records[lo:lo + n]
    starts = [s - clean.starts[lo] for s in clean.starts[lo:lo + n]]
    rng = np.random.default_rng(5)
    picked = []
    for mtype in ("LOCAL_POSITION_NED", "DEBUG_FLOAT_ARRAY", "HEARTBEAT"):
        ids = [r for r in range(100, n - 100) if mavlink.MAVLink(None).decode(bytearray(ref[r][1])).get_type() == mtype]
        picked.append(ids[len(ids) // 2])
    trials = 0
    for r in picked:
        size = TS_BYTES + len(ref[r][1])
        for b in [*range(5), *range(TS_BYTES, size)]:
            data = bytearray(prefix)
            data[starts[r] + b] ^= int(rng.integers(1, 256))
            records, damage = read(write(tmp_path, bytes(data)))
            packet = bytes(data[starts[r] + TS_BYTES:starts[r] + size])
            msgid = packet[7] | packet[8] << 8 | packet[9] << 16
            if b - TS_BYTES in MSGID_AT and msgid < 1 << 16 and msgid not in mavlink.mavlink_map:
                assert records == ref[:r] + [(ref[r][0], packet)] + ref[r + 1:], (r, b)
                assert damage == TlogDamage()
            else:
                assert records == ref[:r] + ref[r + 1:], (r, b)
                assert (damage.skipped_bytes, damage.regions) == (size, 1), (r, b)
            trials += 1
    assert trials > 100


def test_plot_tlog_warns_once_and_draws_the_whole_run(clean, tmp_path):
    """The user's probe through the script: exit 0, one warning line on stderr with the bytes skipped, every
    record kept counted on stdout, and the formation's whole time drawn (it said "ran 2.6 s only")."""
    data, kept, skipped = overwritten(clean)
    path = write(tmp_path, data)
    res = subprocess.run([sys.executable, str(ROOT / "gcs_scripts" / "plot_tlog"), str(path), "--out",
                          str(tmp_path / "figs")], capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert res.returncode == 0, res.stderr
    one_warning(res.stderr, path, f"{skipped} bytes skipped in 1 damaged region(s) (records after them kept)")
    assert res.stderr.startswith("plot_tlog: warning:")
    assert f"{len(kept)} records" in res.stdout and "only" not in res.stdout, res.stdout
    assert (tmp_path / "figs" / "fig6_error_bars.png").is_file()
