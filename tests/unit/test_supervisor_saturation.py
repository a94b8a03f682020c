"""A follower beyond its control authority leaves the formation (mavform/supervisor/saturation.py): sans-I/O, the
supervisor machine against the fleet model in lockstep (tests/peer_pair.py)."""

from __future__ import annotations

import numpy as np
import pytest

from mavform.core.gains import hand_gains
from mavform.scenario_model import FaultSpec
from mavform.supervisor.state import FState
from peer_pair import PeerPair, short
from sitl.autopilot import Mode

GAINS = hand_gains()


def step(uav: int, onset_s: float, ax: float) -> FaultSpec:
    return FaultSpec(uav=uav, onset_s=onset_s, amplitude_mps2=(ax, 0.0, 0.0))


def others_error_m(m, out: int) -> float:
    rows = [i for i in range(m.n) if i != out]
    return float(np.linalg.norm(m.last_result.h[rows, :3], axis=1).max())


def test_a_fault_beyond_the_command_limit_takes_its_follower_out_and_the_rest_holds():
    """60 m/s² on UAV 2 (the limit is 30): before, its neighbours chased it, UAVs 1, 3, 4 at 112-280 m of error
    after 10 s. Now, 0.2 s after its command saturated and it left its funnel: one CRITICAL line, out of the graph
    and held (LOITER); the others stay within 0.6 m and apart."""
    pair = PeerPair(short(10.0, faults=[step(2, 4.0, 60.0)]), GAINS)
    pair.run_until(11.2)                                            # fleet time: the formation's t = 0 at 1.2 s
    m = pair.machine
    said = [e for e in pair.texts() if "beyond its control authority" in e.text]
    assert len(said) == 1 and said[0].severity == 2, said           # MAV_SEVERITY_CRITICAL
    assert said[0].text.startswith("UAV 2: its command at the 30 m/s² limit for 0.2 s and out of its funnel")
    assert 4.0 < said[0].t_s < 4.6
    assert m.fstate[1] == FState.OUT and pair.fleet.vehicles[2].mode is Mode.LOITER
    assert m.counters.saturated_out == 1
    assert others_error_m(m, 1) < 0.6
    rest = [0, 1, 3, 4]                                             # the leader and UAVs 1, 3, 4
    assert pair.min_pair_m[np.ix_(rest, rest)][np.triu_indices(4, 1)].min() > 25.0


@pytest.mark.parametrize("ax", [10.0, 20.0])
def test_a_fault_within_the_command_limit_is_compensated_not_taken_out(ax):
    """10 and 20 m/s² steps leave room under the 30 m/s² limit for the 4.6 m/s² the path and the wind need: the
    estimate compensates them, nobody leaves."""
    pair = PeerPair(short(8.0, faults=[step(2, 4.0, ax)]), GAINS)
    pair.run_until(9.2)
    m = pair.machine
    assert m.counters.saturated_out == 0 and (m.fstate == FState.ACTIVE).all()
    assert not [e for e in pair.texts() if "beyond its control authority" in e.text]
    assert float(np.linalg.norm(m.last_result.h[:, :3], axis=1).max()) < 0.6
