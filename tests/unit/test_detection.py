"""Fault detection (15): exact discretisation, threshold (ERRATA 4), detection and missing samples."""

import numpy as np
import pytest
import scipy.linalg as sl

from mavform.core.detection import FaultDetector, discretise_double_integrator, threshold
from mavform.core.gains import LAMBDA

DT = 0.02


def fly(detector, steps, accel_fn, u_fn, x0=None, t0=0.0, fresh_fn=None):
    phi, gam = discretise_double_integrator(DT)
    x = np.array([[0, 0, 100, 20, 0, 1.5]], float) if x0 is None else x0
    events, residuals = [], []
    for k in range(steps):
        t = t0 + k * DT
        fresh = None if fresh_fn is None else fresh_fn(k)
        events += detector.measure(t, x, fresh)
        residuals.append(detector.residual[0])
        u = u_fn(t)
        detector.predict(x, u)
        x = x @ phi.T + (u + accel_fn(t)) @ gam.T
    return events, np.array(residuals)


def test_threshold_is_dbar_over_4_5_for_gamma_5():
    assert threshold(5.0, 0.6) == pytest.approx(0.6 / 4.5)


def test_discretisation_by_hand():
    phi, gam = discretise_double_integrator(0.1)
    np.testing.assert_allclose(phi[:3, 3:], 0.1 * np.eye(3))
    np.testing.assert_allclose(gam[:3], 0.005 * np.eye(3))
    np.testing.assert_allclose(gam[3:], 0.1 * np.eye(3))


def test_no_fault_no_disturbance_residual_is_zero_at_speed():
    det = FaultDetector(1, gamma_gain=5.0, d_bar=0.6, dt=DT)
    events, res = fly(det, 300, lambda t: np.zeros((1, 3)), lambda t: np.array([[np.sin(t), 3.0, -1.0]]))
    assert not events
    assert res.max() < 1e-9


def test_naive_zoh_discretisation_would_alarm_at_t0():
    """ERRATA 7: discretising (15) with Ξ held over the sample (ZOH input) lags the moving vehicle by ≈ vT/2 > γ."""
    gamma = threshold(5.0, 0.6)
    A = LAMBDA - 5.0 * np.eye(6)
    aug = np.zeros((12, 12))
    aug[:6, :6] = A
    aug[:6, 6:] = 5.0 * np.eye(6)
    e = sl.expm(aug * DT)
    ad, bd = e[:6, :6], e[:6, 6:]
    phi, _ = discretise_double_integrator(DT)
    x = np.array([0, 0, 100, 20, 0, 0.0])
    xh = x.copy()
    worst = 0.0
    for _ in range(50):
        xh = ad @ xh + bd @ x
        x = phi @ x
        worst = max(worst, np.linalg.norm(x - xh))
    assert worst > gamma
    assert worst == pytest.approx(20 * DT / 2, rel=0.5)


def test_disturbance_at_the_bound_stays_below_gamma():
    det = FaultDetector(1, gamma_gain=5.0, d_bar=0.6, dt=DT)
    d = lambda t: 0.6 * np.array([[np.cos(0.3 * t), np.sin(0.3 * t), 0.0]])   # ‖d‖ = d̄, slowly turning
    events, res = fly(det, 3000, d, lambda t: np.zeros((1, 3)))
    assert not events
    assert res.max() < det.gamma


def test_step_fault_detected_quickly_and_reported_once():
    det = FaultDetector(1, gamma_gain=5.0, d_bar=0.6, dt=DT)
    f = lambda t: np.array([[2.0, -1.5, 1.0]]) * (t >= 1.0)
    events, _ = fly(det, 200, f, lambda t: np.zeros((1, 3)))
    assert len(events) == 1 and events[0].uav == 1
    assert 1.0 <= events[0].t_s <= 1.1
    assert events[0].residual > events[0].threshold


def test_missing_samples_are_propagated_not_mistaken_for_faults():
    det = FaultDetector(1, gamma_gain=5.0, d_bar=0.6, dt=DT)
    rng = np.random.default_rng(3)
    drops = rng.random(500) < 0.3
    events, res = fly(det, 500, lambda t: np.zeros((1, 3)), lambda t: np.array([[1.0, 0, 0]]),
                      fresh_fn=lambda k: np.array([not drops[k]]))
    assert not events and res.max() < 1e-9
