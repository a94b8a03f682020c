"""Link jitter is not a fault: the estimator run behind the control (mavform.supervisor.lagged), without sockets.

The supervisor machine against the pure fleet model (``tests/peer_pair.py``) with telemetry and setpoints each
0-2 steps late (0-40 ms at 50 Hz) and 10 % of the telemetry lost, seeded: late samples miss their tick, setpoints
miss their step (the vehicle flies an older one), and the warm-up's zero setpoints overtake the first formation
commands. The socket version (a relay with 0-50 ms of jitter, real time) is in
``tests/integration/test_jitter_relay.py``.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from mavform.gains_default import default_gains
from mavform.link.codec import mavlink
from mavform.scenario import load_scenario
from mavform.supervisor.samples import SampleTable
from mavform.supervisor.state import SupervisorOptions
from mavform.sweep import draw_scenario
from peer_pair import PeerPair

LAG_MS = 80.0                       # the command line's real-time default
PAPER = load_scenario()


def jittery(scn, seed: int, *, lag_ms: float = LAG_MS, up: int = 2, down: int = 2, loss: float = 0.1,
            duration_s: float = 16.0, jitter_from_s: float = 0.5, present_f_hat: bool = True,
            **pair_kw) -> tuple[PeerPair, dict]:
    """Fly ``scn`` for ``duration_s`` of formation time through the jittery link; (pair, measurements)."""
    scn = dataclasses.replace(scn, duration_s=duration_s)
    rng = np.random.default_rng(seed)
    pair = PeerPair(
        scn, default_gains(scn), options=SupervisorOptions(set_timeout_s=0.004, estimator_lag_ms=lag_ms,
                                                       present_f_hat=present_f_hat),
        telemetry_delay=lambda k, t: int(rng.integers(0, up + 1)) if t > jitter_from_s else 0,
        delay=lambda k, t: int(rng.integers(0, down + 1)) if t > jitter_from_s else 0,
        drop=lambda k, t: t > jitter_from_s and rng.random() < loss, **pair_kw)
    m = pair.machine
    worst = np.zeros(scn.n_followers)
    last = None
    while m.t_s is None or m.t_s < duration_s:
        pair.step()
        res = m.last_result
        if res is not None and res is not last and m.t_s > 5.0:
            last = res
            worst = np.maximum(worst, np.linalg.norm(res.h[:, :3], axis=1))
        assert pair.t_s < duration_s + 10, "the formation did not start"
    onset = {}
    for f in scn.faults:
        onset.setdefault(f.uav, f.onset_s)
    detect = m.core.detector.detect_time
    false_alarms = [i + 1 for i in range(scn.n_followers)
                    if np.isfinite(detect[i]) and detect[i] < onset.get(i + 1, np.inf)]
    return pair, {"false_alarms": false_alarms, "violations": len(m.core.funnels.violations),
                  "worst_after_5s_m": worst, "detect": detect, "onset": onset}


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_jitter_and_loss_raise_no_alarm_keep_the_funnel_and_faults_are_still_found(seed):
    pair, r = jittery(PAPER, seed)
    c = pair.machine.counters
    # the link was as bad as claimed: many samples late for their tick, many setpoints late for their step
    assert c.samples_late > 500 and c.echo_mismatch > 300 and c.inputs_chosen > 100
    assert c.errors == 0
    assert r["false_alarms"] == []
    assert r["violations"] == 0
    assert r["worst_after_5s_m"].max() <= 0.1, r["worst_after_5s_m"]
    for uav, t0 in r["onset"].items():
        if t0 < 15.0:                          # the Section 5 faults (UAV 1 at 10 s, UAV 3 at 15 s) are found
            assert t0 <= r["detect"][uav - 1] <= t0 + 1.0, (uav, r["detect"])


def test_without_the_lag_the_same_link_raises_false_alarms():
    """The reason for the lag: the estimator at the present integrates commands that were not flown."""
    _, r = jittery(PAPER, 0, lag_ms=0.0)
    assert len(r["false_alarms"]) >= 2


def test_in_lockstep_the_lag_changes_no_detection():
    """Nothing is late in lockstep: the same detections at the same sample times; compensation starts 4 samples
    later, which costs a few centimetres."""
    _, lagged = jittery(PAPER, 0, up=0, down=0, loss=0.0)
    _, present = jittery(PAPER, 0, lag_ms=0.0, up=0, down=0, loss=0.0)
    assert np.array_equal(np.isfinite(lagged["detect"]), np.isfinite(present["detect"]))
    ok = np.isfinite(present["detect"])
    assert np.allclose(lagged["detect"][ok], present["detect"][ok], atol=1e-9)
    assert lagged["false_alarms"] == [] and lagged["violations"] == 0
    assert np.all(lagged["worst_after_5s_m"] <= present["worst_after_5s_m"] + 0.03)


@pytest.mark.parametrize("seed", [3, 11])
def test_jitter_on_other_graphs_and_follower_counts(seed):
    """Random scenarios of the seed sweep (3-12 followers, trees, chains, cross edges) without faults."""
    scn = dataclasses.replace(draw_scenario(np.random.default_rng(seed), PAPER, seed=seed),
                              faults=())
    pair, r = jittery(scn, seed, duration_s=12.0)
    assert pair.machine.counters.samples_late > 100
    assert r["false_alarms"] == []
    assert r["violations"] == 0


def test_a_sample_taken_after_the_tick_is_carried_back_to_it():
    """A set ticked late, after a vehicle's next sample came: that sample is moved back to T, not used as of T
    (which put a follower v·2T ahead of itself)."""
    table = SampleTable(2)
    vx = 20.0
    table.add_sample(1, (1000, 0.0, 0.0, -100.0, vx, 0.0, 0.0))      # NED: north at 20 m/s
    table.carry(1000)
    table.add_sample(1, (1040, 0.8, 0.0, -100.0, vx, 0.0, 0.0))      # the sample of T + 40 ms
    xi = table.carry(1020)
    assert xi[1, 1] == pytest.approx(0.4)                             # ENU y = north: 0.8 − 20 · 0.02


def test_a_degraded_link_is_announced_and_its_recovery_too():
    from mavform.supervisor.linkhealth import LinkHealth
    lh = LinkHealth(2, 0.02)
    watched = np.array([True, True])
    said = []
    for k in range(500):                            # follower 0 loses 1 sample in 5 for 4 s, then none
        t = k * 0.02
        on_time = np.array([not (t < 4.0 and k % 5 == 0), True])
        said += [(round(t, 2),) + c[:2] for c in lh.update(t, on_time, watched)]
    assert [c[1:] for c in said] == [(0, True), (0, False)]
    assert 2.0 <= said[0][0] < 2.1 and said[1][0] > 4.0     # judged once the average spans its 2 s window


def test_the_jittery_run_announces_its_degraded_links():
    pair, _ = jittery(PAPER, 1, duration_s=8.0)
    texts = [s.text for s in pair.machine.statustexts]
    assert sum("link degraded" in t for t in texts) >= 4, texts


def _carries_arm(data: bytes) -> bool:
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    return any(msg.get_type() == "COMMAND_LONG" and msg.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM
               and msg.param1 == 1.0 for msg in parser.parse_buffer(data) or [])


@pytest.mark.parametrize("k", [0, 3], ids=["leader", "follower 3"])
def test_a_start_arm_lost_on_the_link_is_sent_again_within_a_few_samples(k):
    """The formation's ARM to vehicle k is lost three times, on a jittery link from the start: the vehicle stays
    frozen on its launch rail while the others fly until an ARM arrives. A 1 s retry froze the leader for 50
    samples (a 20 m error for every follower: funnel violations, false alarms); the start commands are sent again
    every sample until ACKed, and the formation keeps its funnels."""
    lost: list[float] = []

    def drop_down(j, t, data):
        if j == k and len(lost) < 3 and _carries_arm(data):
            lost.append(t)
            return True
        return False

    pair, r = jittery(PAPER, 4, duration_s=8.0, jitter_from_s=0.0, drop_down=drop_down)
    assert len(lost) == 3
    armed = [c.t_s for c in pair.modes if c.k == k and c.armed]
    # the fourth attempt 3 samples after the first, delivered up to 2 steps late (the link's down delay), the
    # retry clock (telemetry time) up to 2 samples behind on this link: 0.14 s at most (a 1 s retry: > 1 s)
    assert armed and 0.0 < armed[0] - lost[0] <= 0.14 + 1e-9, (lost, armed)
    assert r["violations"] == 0 and r["false_alarms"] == [], r


def test_the_law_compensates_with_the_observer_run_forward_to_the_present():
    """In lockstep nothing is missing, so the f̂ the law uses at T (the lagged observer's copy run forward) is
    exactly what the lagged observer itself reaches for T lag − 1 ticks later."""
    scn = dataclasses.replace(PAPER, duration_s=4.0)
    pair = PeerPair(scn, default_gains(scn), options=SupervisorOptions(set_timeout_s=0.004, estimator_lag_ms=LAG_MS))
    m = pair.machine
    control, lagged = {}, {}
    while m.t_s is None or m.t_s < 3.0:
        pair.step()
        if m.last_result is not None and m.f_hat_control is not None:
            T = m._last_tick_T
            control[T] = m.f_hat_control.copy()
            lagged[T - (m.estimator.lag - 1) * m.dt_ms] = m.core.observer.f_hat.copy()
    common = [T for T in control if T in lagged and T - m.T_r >= 10 * m.dt_ms]
    assert len(common) > 100
    assert max(float(np.abs(control[T] - lagged[T]).max()) for T in common) < 1e-9
    assert max(float(np.abs(control[T]).max()) for T in common) > 0.05          # f̂ is not trivially zero


def test_compensating_with_the_present_estimate_shrinks_the_error_a_fault_leaves():
    """The same jittery link with the law compensating with the lagged f̂ (``present_f_hat=False``): the error
    UAV 1's step fault leaves (its max after 5 s) is larger in each seed."""
    present = [jittery(PAPER, seed)[1]["worst_after_5s_m"][0] for seed in (0, 2)]
    late = [jittery(PAPER, seed, present_f_hat=False)[1]["worst_after_5s_m"][0] for seed in (0, 2)]
    print(f"UAV 1 max error after 5 s: present f̂ {present}, lagged f̂ {late}")
    assert all(p < 0.85 * q for p, q in zip(present, late)), (present, late)


@pytest.mark.parametrize("lag_ms", [0.0, LAG_MS], ids=["no lag", "lag"])
def test_a_start_whose_first_sample_is_lost_raises_no_alarm(lag_ms):
    """10 % telemetry loss from the first sample on, in lockstep: a follower whose sample of T_r is lost was
    dead-reckoned v·dt ahead of where it sat frozen on its launch rail, and the detector started from there: a
    false alarm (|z| ≈ 0.4 m) at the next sample in these four seeds (4 starts in 10 over seeds 0-29). Its rows
    now restart at its first sample."""
    for seed in (1, 4, 9, 12):
        _, r = jittery(PAPER, seed, lag_ms=lag_ms, up=0, down=0, loss=0.1, jitter_from_s=0.0, duration_s=3.0)
        assert r["false_alarms"] == [] and r["violations"] == 0, (seed, r)


@pytest.mark.parametrize("lag_ms", [0.0, LAG_MS], ids=["no lag", "lag"])
def test_the_first_sample_after_lost_ones_is_judged_against_its_own_bound(lag_ms):
    """A drawn scenario with a tight threshold (Γ = 12, γ = 0.033 m, 8 followers, no fault) and 10 % telemetry
    loss in lockstep: every follower's residual came back from a missing sample above γ (7 of 8 false alarms, each
    on the first sample after a gap, at 1.001-1.08 γ) since the open-loop residual over a gap is not what γ bounds.
    Over a gap of g samples it can exceed it by at most m_g (detection.gap_margins), which decays as z does."""
    scn = dataclasses.replace(draw_scenario(np.random.default_rng(16), PAPER, seed=16), faults=())
    assert scn.n_followers == 8 and scn.gamma_gain > 10
    pair, r = jittery(scn, 16, lag_ms=lag_ms, up=0, down=0, loss=0.1, duration_s=5.0)
    assert pair.machine.counters.samples_missing > 100
    assert r["false_alarms"] == [] and r["violations"] == 0, r


def test_gap_margins_grow_with_the_gap_and_are_zero_without_one():
    from mavform.core.detection import gap_margins, threshold

    m = gap_margins(5.0, 0.6, 0.02, gaps=10)
    assert m[0] == 0.0 and np.all(np.diff(m) > 0)
    # the paper's scenario: a missing sample costs under 1 % of γ, four in a row under 10 %
    gamma = threshold(5.0, 0.6, 0.02)
    assert m[1] < 0.01 * gamma and m[4] < 0.1 * gamma


def test_a_release_seen_a_step_late_restarts_the_rows_at_a_non_integer_ms_sample_period():
    """46 Hz (dt = 21.74 ms, whole-ms sample times 0, 22, 43, …): a follower whose armed HEARTBEAT came with the
    sample of 43 ms flew from the one of 22; the check 'released after the first step' compared 43 − 22 with
    22 − 1 and missed it, so its residual started from the model's moving prediction of a vehicle that had sat
    on its rail for a step (5 γ at 22 ms: a false alarm)."""
    scn = dataclasses.replace(draw_scenario(np.random.default_rng(18), PAPER, seed=18), faults=())
    assert round(scn.dt_s * 1000, 2) == 21.74
    _, r = jittery(scn, 18, duration_s=1.0)
    assert r["false_alarms"] == [] and r["violations"] == 0, r
