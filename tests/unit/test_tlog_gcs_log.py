"""A ground station's tlog (MAVProxy, QGroundControl) has the vehicles' telemetry and the supervisor's records,
but not the setpoints (they go to the vehicles only). The reader then takes u from the followers' echoes of it
(POSITION_TARGET_LOCAL_NED): the positions between samples are propagated as the supervisor did, not as if
nothing accelerated them (which drew a sawtooth of 1e-3 to 1.5e-2 m in a turn at the GCS link's 10 Hz, read as
the controller oscillating)."""

from __future__ import annotations

import struct

import numpy as np

from mavform.core.gains import hand_gains
from mavform.supervisor.tlog import iter_tlog, read_runlog
from peer_pair import PeerPair, short

SUPERVISOR = 200


def _without(path, out, drop) -> None:
    """``path`` rewritten to ``out`` without the records ``drop(msg)`` says."""
    with open(out, "wb") as f:
        for ts, msg in iter_tlog(path):
            if not drop(msg):
                f.write(struct.pack(">Q", ts) + bytes(msg.get_msgbuf()))


def test_a_log_without_setpoints_takes_u_from_the_echoes(tmp_path):
    scn = short(8.0, faults=())
    path = tmp_path / "sup.tlog"
    pair = PeerPair(scn, hand_gains(), tlog=path)
    pair.run_until(8.0)
    pair.close_tlog()
    full = read_runlog(path, scn)
    setpoint = lambda m: m.get_type() == "SET_POSITION_TARGET_LOCAL_NED" and m.get_srcSystem() == SUPERVISOR
    _without(path, tmp_path / "sup-u.tlog", setpoint)
    echoed = read_runlog(tmp_path / "sup-u.tlog", scn)
    last = np.arange(len(full.t)) < len(full.t) - 1           # the last setpoint: no later sample echoes it
    assert np.array_equal(echoed.u[last], full.u[last])       # the echoes are the setpoints, one sample on

    # a GCS link's log: the vehicles' samples and echoes at 10 Hz, no setpoints
    vehicle = lambda m: m.get_srcSystem() <= scn.n_followers + 1 and m.get_type() in (
        "LOCAL_POSITION_NED", "POSITION_TARGET_LOCAL_NED") and m.time_boot_ms % 100
    _without(tmp_path / "sup-u.tlog", tmp_path / "gcs.tlog", vehicle)
    gcs = read_runlog(tmp_path / "gcs.tlog", scn)
    echo = lambda m: m.get_type() == "POSITION_TARGET_LOCAL_NED" and m.get_srcSystem() >= 2
    _without(tmp_path / "gcs.tlog", tmp_path / "bare.tlog", echo)
    bare = read_runlog(tmp_path / "bare.tlog", scn)             # as before: propagated without u
    late = full.t >= 2.0
    d_gcs = np.linalg.norm((gcs.h - full.h)[late][..., :3], axis=-1).max()
    d_bare = np.linalg.norm((bare.h - full.h)[late][..., :3], axis=-1).max()
    assert d_gcs < d_bare / 4, (d_gcs, d_bare)           # 1.6 mm against 14 mm, the spiral's turn
