"""The event-triggered fault observer (21)+(23): convergence, ℓ0, the rules, the paper's hold."""

import numpy as np
import pytest

from mavform.core.model import zoh_double_integrator
from mavform.core.gains import G_PRINTED, hand_observer, observer_error_matrix
from mavform.core.observer import EventTriggeredObserver

DT = 0.02


def run(rule, hold, f_fn, steps=600, G=None, L=None, amp=1.0):
    Ld, Gd = hand_observer()
    ob = EventTriggeredObserver(1, L=Ld if L is None else L, G=Gd if G is None else G, dt=DT, eta=0.5,
                                pi_gain=1.0, min_interval_s=0.025, rule=rule, hold=hold,
                                perturbation_amplitude=amp)
    phi, gam = zoh_double_integrator(DT)
    x = np.array([[0, 0, 100, 20, 0, 1.5]], float)
    fired_at, est = [], []
    for k in range(steps):
        t = k * DT
        fired_at += [e.t_s for e in ob.sample(t, x)]
        est.append(ob.f_hat[0].copy())
        u = np.array([[np.sin(t), 2.0, -1.0]])
        ob.propagate(t, u)
        x = x @ phi.T + (u + f_fn(t)) @ gam.T
    return ob, np.array(fired_at), np.array(est)


@pytest.mark.parametrize("rule", ["static", "dynamic", "periodic"])
def test_constant_fault_is_estimated(rule):
    f = np.array([[1.0, -2.0, 3.0]])
    ob, fired, est = run(rule, "model", lambda t: f)
    np.testing.assert_allclose(est[-1], f[0], atol=1e-3)


@pytest.mark.parametrize("rule", ["static", "dynamic"])
def test_events_never_closer_than_l0_and_fewer_than_samples(rule):
    ob, fired, _ = run(rule, "model", lambda t: np.array([[np.sin(0.8 * t), 0.5, 0.0]]))
    assert np.diff(fired).min() >= 0.025 - 1e-9
    assert ob.trigger_fraction[0] < 0.5


def test_periodic_fires_every_sample():
    ob, fired, _ = run("periodic", "model", lambda t: np.zeros((1, 3)), steps=100)
    assert len(fired) == 100


def test_dynamic_rule_fires_less_than_static():
    f = lambda t: np.array([[1.5 * np.sin(0.8 * t), np.sin(0.5 * t), 0.8 * (1 - np.cos(0.6 * t))]])
    static, _, _ = run("static", "model", f, steps=1500)
    dynamic, _, _ = run("dynamic", "model", f, steps=1500)
    assert dynamic.trigger_fraction[0] < static.trigger_fraction[0]


def test_paper_zoh_hold_is_biased_at_speed():
    """ERRATA 10: with Ξ* held constant the innovation sees vT per sample; the estimate is biased."""
    f = np.array([[1.0, -2.0, 3.0]])
    _, _, est_model = run("periodic", "model", lambda t: f)
    _, _, est_zoh = run("periodic", "zoh", lambda t: f)
    assert np.linalg.norm(est_model[-1] - f[0]) < 1e-3
    assert np.linalg.norm(est_zoh[-1] - f[0]) > 0.5


def test_printed_G_is_minutes_slow_and_designed_G_is_fast():
    L, G = hand_observer()
    slow = -np.max(np.linalg.eigvals(-G_PRINTED @ np.vstack([np.zeros((3, 3)), np.eye(3)])).real)
    assert 1.0 / abs(slow) > 60.0                                      # ERRATA 8: τ ≈ 87 s
    eig = np.linalg.eigvals(observer_error_matrix(L, G))
    assert 1.0 / -eig.real.max() < 1.0
    for s in (-1.0, 1.0):                                              # ΔL = ±I
        assert np.linalg.eigvals(observer_error_matrix(L + s * np.eye(6), G)).real.max() < 0


def test_reset_rows_readmits_one_follower():
    L, G = hand_observer()
    ob = EventTriggeredObserver(2, L=L, G=G, dt=DT, eta=0.5, pi_gain=1, min_interval_s=0.025)
    xi = np.zeros((2, 6))
    xi[:, 3] = 20
    ob.reset(xi)
    ob.propagate(0.0, np.ones((2, 3)))
    before = ob.x[0].copy()
    xi2 = xi + 5
    ob.reset(xi2, np.array([False, True]))
    np.testing.assert_array_equal(ob.x[0], before)
    np.testing.assert_allclose(ob.x[1, :6], xi2[1])
    np.testing.assert_allclose(ob.f_hat[1], 0, atol=1e-12)


def test_a_long_sample_period_is_integrated_in_stable_substeps():
    """One RK4 step of the observer leaves RK4's stability region above T ≈ 0.07 s (its fastest modes, ≈ 39 s⁻¹
    with the designed gains): f̂ then grew without bound and the formation diverged (3-follower chain at 0.08 s:
    430 m of error, 335 funnel violations), though validation accepts T ≤ 0.1 s. The step is split where needed,
    and left alone where not (the paper's 0.02 s)."""
    import dataclasses

    from mavform.gains_default import default_gains
    from mavform.metrics import controller_metrics
    from mavform.reproduce import simulate
    from mavform.scenario import load_scenario

    base = load_scenario()
    gains = default_gains(base)
    for dt, substeps in ((0.02, 1), (0.05, 1), (0.08, 2), (0.1, 2)):
        scn = dataclasses.replace(base, dt_s=dt)
        obs = EventTriggeredObserver(4, L=gains.L, G=gains.G, dt=dt, eta=scn.eta, pi_gain=scn.pi_gain,
                                     min_interval_s=scn.min_interval_s, perturbation_amplitude=1.0,
                                     perturbation_omega=1.0)
        assert obs.substeps == substeps
        for t in np.linspace(0.0, 2 * np.pi, 17):
            assert np.abs(np.linalg.eigvals(obs.transition(t)[0])).max() <= 1.0 + 1e-4
    scn = dataclasses.replace(base, dt_s=0.08, duration_s=30.0, name="chain-0.08",
                              adjacency=np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]]),
                              pinning=np.array([1.0, 0, 0]), offsets_m=np.array([[-50.0, 0, 0], [-100, 0, 0],
                                                                                  [-150, 0, 0]]),
                              faults=base.faults)
    m = controller_metrics(simulate(scn, default_gains(scn)), scn)
    assert m["funnel_violations"] == 0 and m["fault"]["false_alarms"] == 0
    assert max(u["max_abs_err_after_5s_m"] for u in m["per_uav"]) < 0.5
