"""Laws (26)/(50), the command limit, the leader's acceleration, one FormationCore tick by hand."""

import numpy as np
import pytest

from mavform.core.control import LeaderAccel, limit_norm, network_feedback
from mavform.core.formation import FormationCore
from mavform.core.gains import hand_gains
from mavform.scenario import load_scenario


def test_network_feedback_by_hand():
    K = np.hstack([2 * np.eye(3), np.eye(3)])
    adjacency = np.array([[0, 1.0], [0, 0]])
    pinning = np.array([0.0, 1.0])
    y = np.array([[1.0, 0, 0, 0, 0, 0], [0, 0, 0, 1.0, 0, 0]])
    out = network_feedback(K, K, pinning, adjacency, y)
    # follower 1: K (y1 − y2) = [2, 0, 0] − [1, 0, 0]; follower 2: c_20 K y2 = [1, 0, 0]
    np.testing.assert_allclose(out, [[1.0, 0, 0], [1.0, 0, 0]])


def test_limit_norm_keeps_direction():
    u, sat = limit_norm(np.array([[30.0, 40.0, 0.0], [1.0, 0, 0]]), 30.0)
    np.testing.assert_allclose(u[0], [18.0, 24.0, 0.0])
    np.testing.assert_allclose(u[1], [1.0, 0, 0])
    assert sat.tolist() == [True, False]


def test_leader_accel_published_and_derivative():
    la = LeaderAccel("published")
    assert la.update(0.0, np.zeros(3), np.array([1.0, 2, 3])).tolist() == [1.0, 2, 3]
    ld = LeaderAccel("derivative", tau_s=0.1)
    a = np.array([0.0, 4.0, 0.0])
    for k in range(200):
        est = ld.update(k * 0.02, a * k * 0.02)
    np.testing.assert_allclose(est, a, atol=1e-6)
    assert LeaderAccel("none").update(0.0, np.ones(3), np.ones(3)).tolist() == [0, 0, 0]


def test_derivative_estimate_lags_a_turning_leader_by_about_tau():
    """The filtered derivative on the spiral (|a0| = 4 m/s², ω = 0.2 rad/s): error ≈ |a0| ω (τ + T/2)."""
    ld = LeaderAccel("derivative", tau_s=0.1)
    w, R = 0.2, 100.0
    errs = []
    for k in range(2000):
        t = k * 0.02
        v = R * w * np.array([-np.sin(w * t), np.cos(w * t), 0.0])
        a = -R * w * w * np.array([np.cos(w * t), np.sin(w * t), 0.0])
        errs.append(np.linalg.norm(ld.update(t, v) - a))
    assert np.max(errs[200:]) == pytest.approx(4.0 * w * (0.1 + 0.01), rel=0.1)


def test_tick_at_zero_error_commands_the_leader_acceleration():
    scn = load_scenario()
    core = FormationCore(scn, hand_gains())
    xi0 = np.array([100.0, 0, 100, 0, 20, 1.5])
    xi = xi0 + np.hstack([scn.offsets_m, np.zeros((4, 3))])
    a0 = np.array([-4.0, 0, 0])
    res = core.tick(0.0, xi, xi0, leader_accel=a0)              # sin(0) = 0: no gain perturbation
    np.testing.assert_allclose(res.u, np.tile(a0, (4, 1)), atol=1e-12)
    np.testing.assert_allclose(res.h, 0.0)


def test_baseline_paper_gains_are_the_same_matrices_in_paper_coordinates():
    scn = load_scenario()
    g = hand_gains()
    core = FormationCore(scn, g, "baseline_hinf")
    np.testing.assert_allclose(core.K1, g.K1 * np.repeat([0.25, 4.0], 3))
    with pytest.raises(ValueError, match="variant"):
        FormationCore(scn, g, "nope")


def test_lost_follower_is_dropped_and_unreachable_reported():
    scn = load_scenario()
    core = FormationCore(scn, hand_gains())
    assert core.set_active(np.array([True, False, True, True])) == []
    assert core.set_active(np.array([False, False, True, False])) == [2]


def test_applied_command_correction_removes_a_late_setpoint_false_alarm():
    """A setpoint applied one step late looks like a fault unless the echo of the applied command is used."""
    import numpy as np
    from mavform.core.model import zoh_double_integrator

    scn = load_scenario()
    phi, gam = zoh_double_integrator(scn.dt_s)
    results = {}
    for use_echo in (False, True):
        core = FormationCore(scn, hand_gains())
        xi0 = np.array([100.0, 0, 100, 0, 20, 0])
        xi = xi0 + np.hstack([scn.offsets_m, np.zeros((4, 3))]) + np.array([3.0, -2, 1, 1, 0, -1])
        applied = np.zeros((4, 3))
        for k in range(100):
            t = k * scn.dt_s
            late = k % 3 == 0                            # every third setpoint misses its step
            res = core.tick(t, xi, xi0, leader_accel=np.zeros(3), applied=applied if use_echo else None)
            applied = applied if late else res.u         # what the vehicle will apply over this step
            xi = xi @ phi.T + applied @ gam.T
            xi0 = xi0 @ phi.T
        results[use_echo] = core.detector.latched.copy()       # ever raised (a cleared alarm counts)
    assert results[False].any()                          # without the echo: false alarms
    assert not results[True].any()                       # with it: none


def test_non_finite_sample_is_refused_and_no_state_changes():
    scn = load_scenario()
    core = FormationCore(scn, hand_gains())
    xi0 = np.array([100.0, 0, 100, 0, 20, 1.5])
    xi = xi0 + np.hstack([scn.offsets_m, np.zeros((4, 3))])
    core.tick(0.0, xi, xi0, leader_accel=np.zeros(3))
    before = core.observer.x.copy(), core.detector.x_hat.copy()
    bad = xi.copy()
    bad[2, 4] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        core.tick(0.02, bad, xi0)
    np.testing.assert_array_equal(core.observer.x, before[0])
    np.testing.assert_array_equal(core.detector.x_hat, before[1])


def test_section5_starts_in_the_paper_funnel_under_the_predicted_start():
    """The predicted start-up transient of Section 5 (depth 2) stays inside the paper's funnel: ρ0 is the
    paper's, bit for bit (so is every command)."""
    from mavform.gains_default import default_gains
    from mavform.plant.trajectory import Reference, tracking_accel
    from mavform.plant.world import initial_states

    scn = load_scenario()
    assert scn.control.funnel_start == "predicted"
    core = FormationCore(scn, default_gains(scn))
    leader, followers = initial_states(scn)
    a0 = tracking_accel(Reference.from_leader(scn.leader), 0.0, leader[:3], leader[3:])     # as reproduce does
    h = followers - leader - core.offsets
    need = core.start_rho0(0.0, h, a0)
    assert need is not None and np.all(need <= core.funnels.spec.rho0)
    assert need[:, 3:].max() > 11.0                                  # close: UAV 4's vx needs 11.34 of the 12 m/s
    core.tick(0.0, followers, leader, leader_accel=a0)
    np.testing.assert_array_equal(core.funnels.rho0, np.tile(core.funnels.spec.rho0, (scn.n_followers, 1)))
