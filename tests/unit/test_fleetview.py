"""``gcs_scripts/monitor``'s state column follows the supervisor's own STATUSTEXTs (gcs_scripts/_fleetview.py):
the texts come from the sans-I/O supervisor against the pure fleet (peer pair), not written by hand."""

from __future__ import annotations

import sys
from pathlib import Path

from mavform.core.gains import hand_gains
from peer_pair import PeerPair, short

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "gcs_scripts"))
from _fleetview import FleetView  # noqa: E402


def _states_after(pair, view, uav: int) -> list[str]:
    """Feed every new supervisor text to the view; the follower's state after each text about it."""
    out = []
    for e in pair.texts()[view.fed:]:
        view._supervisor_text(e.text)
        if e.text.startswith(f"UAV {uav}:"):
            out.append(view.fault.get(uav + 1))
    view.fed = len(pair.texts())
    return out


def test_an_operator_s_loiter_and_the_rejoin_show_as_out_joining_active():
    pair = PeerPair(short(30.0, faults=()), hand_gains())
    view = FleetView()
    view.fed = 0
    pair.run_until(5.0)
    _states_after(pair, view, 3)
    assert pair.gcs_set_mode(3, "LOITER") == [0]
    pair.run_until(7.0)
    assert _states_after(pair, view, 3)[-1] == "OUT"          # "out of the formation: left OFFBOARD ..."
    assert pair.gcs_set_mode(3, "OFFBOARD") == [0]
    pair.run_until(7.2)
    states = _states_after(pair, view, 3)                     # "back in OFFBOARD, rejoining", then its funnel
    assert states == ["JOINING", "ACTIVE"], states
    pair.run_until(30.0)
    assert _states_after(pair, view, 3) == [] and view.fault[4] == "ACTIVE"   # "in the formation (...)"


def test_a_silent_follower_shows_lost_then_out_when_heard_in_loiter():
    cut = (4.0, 6.0)
    pair = PeerPair(short(10.0, faults=()), hand_gains(), drop=lambda k, t: k == 2 and cut[0] <= t < cut[1])
    view = FleetView()
    view.fed = 0
    pair.run_until(5.9)
    assert _states_after(pair, view, 2)[-1] == "LOST"
    pair.run_until(8.0)
    assert _states_after(pair, view, 2)[-1] == "OUT"          # "back in LOITER: out of the formation until ..."
