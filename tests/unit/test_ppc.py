"""Prescribed performance: ρ (Definition 2), ε (11), S (12), the guard and the pre-flight check (10)."""

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from mavform.core.ppc import (
    FunnelSpec, Funnels, barrier_factor, cap_for_factor, check_separation, predict_transient, transient_rho0,
)
from mavform.errors import FunnelError
from mavform.scenario import load_scenario

SPEC = FunnelSpec(np.repeat([9.0, 12.0], 3), np.repeat([0.5, 2.0], 3), np.full(6, 0.6), np.ones(6))


def test_rho_by_hand():
    np.testing.assert_allclose(SPEC.rho(0.0), SPEC.rho0)
    t = 2.0
    expected = (9 - 0.5) * np.exp(-1.2) + 0.5
    assert SPEC.rho(t)[0] == pytest.approx(expected)
    assert SPEC.rho(1e3)[3] == pytest.approx(2.0)


def test_epsilon_and_S_by_hand():
    f = Funnels(SPEC, 1, r_cap=0.99, floor=0.0)
    h = np.array([[4.5, 0, 0, 6.0, 0, 0]])            # r = 0.5 on x-position and x-velocity at t = 0
    out = f.transform(0.0, h)
    assert out.r[0, 0] == pytest.approx(0.5)
    assert out.epsilon[0, 0] == pytest.approx(0.5 * np.log(1.5 / 0.5))     # (11)
    assert out.S[0, 0] == pytest.approx(1.0 / ((1 - 0.25) * 9.0))          # (12), M = 1
    assert out.y[0, 0] == pytest.approx(0.25 * out.S[0, 0] * out.epsilon[0, 0])   # D∞ = (Mρ∞)² = 0.25
    assert out.sigma[0, 0] == pytest.approx(0.6 * 8.5 / 9.0)                # −ρ̇/ρ at t = 0


@settings(max_examples=200, deadline=None)
@given(st.floats(-0.999, 0.999), st.floats(-0.999, 0.999), st.floats(0, 20))
def test_epsilon_finite_and_strictly_increasing_inside_the_funnel(a, b, t):
    if abs(a - b) < 1e-6:
        return
    f = Funnels(SPEC, 2, r_cap=0.9999, floor=0.0)
    bound = SPEC.rho(t)
    h = np.array([a * bound, b * bound])
    f.started = True
    out = f.transform(t, h)
    assert np.all(np.isfinite(out.epsilon)) and np.all(np.isfinite(out.S)) and np.all(out.S > 0)
    assert np.all(np.sign(out.epsilon[0] - out.epsilon[1]) == np.sign(a - b))


def test_guard_caps_the_barrier_and_records_it():
    f = Funnels(SPEC, 1, r_cap=np.repeat([0.9, 0.8], 3), floor=0.0)
    f.started = True
    h = np.array([[0.95 * 9.0, 0, 0, 0.99 * 12.0, 0, 0]])
    out = f.transform(0.0, h)
    assert out.capped[0, 0] and out.capped[0, 3]
    assert out.epsilon[0, 0] == pytest.approx(np.arctanh(0.9))
    assert out.epsilon[0, 3] == pytest.approx(np.arctanh(0.8))
    assert len(f.guard_events) == 2 and not f.violations


def test_error_at_or_beyond_M_never_gives_nan_and_reinitialises():
    f = Funnels(SPEC, 1, r_cap=0.9, floor=0.0)
    f.started = True
    h = np.array([[9.0, 0, 0, 30.0, 0, 0]])            # exactly on the edge, and far outside
    out = f.transform(0.0, h)
    assert np.all(np.isfinite(out.y))
    assert len(f.violations) == 2
    assert np.all(np.abs(out.r) < 1.0)                 # the re-opened funnel contains the error


def test_floor_keeps_at_least_the_linear_gain():
    f = Funnels(SPEC, 1, r_cap=0.9, floor=1.0)
    h = np.array([[1.0, -1.0, 0.5, 1.0, -1.0, 0.5]])
    out = f.transform(0.0, h)                          # wide funnel: Sε alone would be ~h/81
    np.testing.assert_allclose(out.y, h)


def test_start_opens_the_funnel_around_large_initial_errors():
    f = Funnels(SPEC, 1, r_cap=0.9, floor=1.0)
    h = np.array([[20.0, 0, 0, 0, 0, 0]])
    f.transform(0.0, h)
    assert f.rho0[0, 0] == pytest.approx(20.0 / 0.8) and not f.violations


def test_transient_start_holds_the_prediction_tightly_and_is_the_start_rule_at_zero():
    rng = np.random.default_rng(3)
    tau = np.arange(0.0, 5.0, 0.02)
    env = np.abs(rng.normal(0.0, 6.0, (tau.size, 2, 6))) * np.exp(-0.3 * tau)[:, None, None]
    rho0 = transient_rho0(SPEC, tau, env)
    rho = (rho0 - SPEC.rho_inf)[None] * np.exp(-SPEC.decay * tau[:, None])[:, None, :] + SPEC.rho_inf
    assert np.all(env <= 0.8 * SPEC.M * rho * (1 + 1e-12))                 # inside 0.8 of the funnel, always
    touch = np.isclose(env, 0.8 * SPEC.M * rho).any(axis=0)                 # and no wider than it must be
    assert touch[rho0 > SPEC.rho_inf].all()
    h = env[:1]                                                             # τ = 0 alone: |h| / (M 0.8)
    np.testing.assert_allclose(transient_rho0(SPEC, tau[:1], h), np.maximum(SPEC.rho_inf, h[0] / 0.8))
    f = Funnels(SPEC, 2, r_cap=0.9, floor=1.0)
    f.start(h[0], rho0_min=rho0)
    np.testing.assert_array_equal(f.rho0, np.maximum(SPEC.rho0, rho0))


def test_predicted_transient_is_the_capped_double_integrator():
    h0 = np.array([[5.0, 0, 0, 3.0, 0, 0]])
    K = np.array([[10.0, 0, 0, 5.0, 0, 0]])
    tau, env = predict_transient(h0, lambda t, h: np.array([K[0] @ h[0], 0.0, 0.0])[None], dt=0.02,
                                 u_max=30.0, a0=np.zeros(3), horizon_s=4.0)
    assert tau[-1] == pytest.approx(4.0) and env.shape == (201, 1, 6)
    np.testing.assert_array_equal(env[0], np.abs(h0))
    assert env[1, 0, 3] == pytest.approx(3.0 - 30.0 * 0.02)                # 65 m/s² asked, 30 applied
    assert env[-1].max() < 0.01                                             # it converges


def test_barrier_factor_and_cap_are_inverse():
    assert barrier_factor(0.0) == pytest.approx(1.0)
    r = cap_for_factor(2.0)
    assert barrier_factor(r) == pytest.approx(4.0, rel=1e-6)


def test_separation_check_section5_passes_with_margin():
    scn = load_scenario()
    margin = check_separation(scn.offsets_m, FunnelSpec.from_scenario(scn.funnel), scn.safe_distance_m)
    assert margin == pytest.approx(np.hypot(30, 30) - 2 * 9 * np.sqrt(3) - 10)


def test_separation_check_names_the_pair():
    offsets = np.array([[-100, 0, 0], [-100, 20, 0.0]])
    with pytest.raises(FunnelError, match="UAV 1 and UAV 2"):
        check_separation(offsets, SPEC, 10.0)
    with pytest.raises(FunnelError, match="UAV 2 is 5.0 m from the leader"):      # the leader has no funnel
        check_separation(np.array([[-100, 0, 0], [-5, 0, 0.0]]), SPEC, 10.0)
