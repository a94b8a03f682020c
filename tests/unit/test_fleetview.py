"""``gcs_scripts/monitor``'s state column follows the supervisor's own STATUSTEXTs (gcs_scripts/_fleetview.py):
the texts come from the sans-I/O supervisor against the pure fleet (peer pair), not written by hand."""

from __future__ import annotations

import sys
from pathlib import Path

from mavform.core.gains import hand_gains
from peer_pair import PeerPair, short

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "gcs_scripts"))
from _fleetview import FleetView  # noqa: E402


class Feed:
    """The supervisor's texts into a FleetView, as they are sent."""

    def __init__(self, pair):
        self.pair, self.view, self.fed = pair, FleetView(), 0

    def states_after(self, uav: int) -> list[str]:
        """Feed the texts not yet fed; the follower's state after each one about it."""
        texts = self.pair.texts()
        out = []
        for e in texts[self.fed:]:
            self.view._supervisor_text(e.text)
            if e.text.startswith(f"UAV {uav}:"):
                out.append(self.view.fault.get(uav + 1))
        self.fed = len(texts)
        return out


def test_an_operator_s_loiter_and_the_rejoin_show_as_out_joining_active():
    pair = PeerPair(short(30.0, faults=()), hand_gains())
    feed = Feed(pair)
    pair.run_until(5.0)
    feed.states_after(3)
    assert pair.gcs_set_mode(3, "LOITER") == [0]
    pair.run_until(7.0)
    assert feed.states_after(3)[-1] == "OUT"          # "out of the formation: left OFFBOARD ..."
    assert pair.gcs_set_mode(3, "OFFBOARD") == [0]
    pair.run_until(7.2)
    states = feed.states_after(3)                     # "back in OFFBOARD, rejoining", then its funnel
    assert states == ["JOINING", "ACTIVE"], states
    pair.run_until(30.0)
    assert feed.states_after(3) == [] and feed.view.fault[4] == "ACTIVE"   # "in the formation (...)"


def test_a_silent_follower_shows_lost_then_out_when_heard_in_loiter():
    cut = (4.0, 6.0)
    pair = PeerPair(short(10.0, faults=()), hand_gains(), drop=lambda k, t: k == 2 and cut[0] <= t < cut[1])
    feed = Feed(pair)
    pair.run_until(5.9)
    assert feed.states_after(2)[-1] == "LOST"
    pair.run_until(8.0)
    assert feed.states_after(2)[-1] == "OUT"          # "back in LOITER: out of the formation until ..."


def test_followers_the_supervisor_takes_out_show_as_out_or_joining():
    """Clamped below what the path needs (SIM_ACC_MAX 1 m/s² from a GCS): the CRITICAL text says "…: out of the
    formation, holding (LOITER) …" after what happened, shown OUT; a fault beyond the command limit takes its
    follower into the join ("join starts (beyond its control authority)"), shown JOINING."""
    from mavform.scenario_model import FaultSpec

    pair = PeerPair(short(8.0, faults=[FaultSpec(uav=2, onset_s=3.0, amplitude_mps2=(60.0, 0.0, 0.0))]),
                    hand_gains())
    feed = Feed(pair)
    pair.gcs_param_set(4, "SIM_ACC_MAX", 1.0)
    pair.run_until(6.0)
    assert feed.states_after(4)[-1] == "OUT"          # "UAV 4: flies its commands clamped to 1.0 m/s² …"
    assert feed.view.fault[3] == "JOINING"            # "UAV 2: join starts (beyond its control …)" (sysid 3)
