"""mavform.plant.physics: hand-computed checks of the fixed-wing point mass, faults and wind."""

from __future__ import annotations

import numpy as np
import pytest

from mavform.frames import G_MPS2
from mavform.plant import physics
from mavform.plant.physics import Envelope, Faults, State, Wind
from mavform.scenario import Disturbance


def _state(v=(20.0, 0.0, 0.0), p=(0.0, 0.0, 100.0)):
    return State.from_position_velocity(np.array([p]), np.array([v]))


def test_zero_command_is_straight_line():
    s, sat = physics.step(_state(), np.zeros((1, 3)), 0.02)
    np.testing.assert_allclose(s.position[0], [0.4, 0.0, 100.0], atol=1e-12)
    assert s.speed[0] == pytest.approx(20.0) and not sat[0]


@pytest.mark.parametrize("u", [(1.0, 0.0, 0.0), (0.0, 2.0, 0.0), (0.5, -1.0, 1.5)])
def test_double_integrator_inside_the_envelope(u):
    """Inside the envelope the airframe produces u: v(t) = v0 + u t, p(t) = p0 + v0 t + u t²/2 (to RK4 accuracy)."""
    s = _state()
    u = np.array([u])
    for _ in range(50):
        s, sat = physics.step(s, u, 0.02)
        assert not sat[0]
    t = 1.0
    np.testing.assert_allclose(s.velocity[0], [20.0, 0.0, 0.0] + u[0] * t, atol=1e-6)
    np.testing.assert_allclose(s.position[0], [20.0 * t, 0.0, 100.0] + 0.5 * u[0] * t * t, atol=1e-6)


def test_envelope_clamps():
    env = Envelope()
    s = _state()
    s2, sat = physics.step(s, np.array([[0.0, 100.0 * G_MPS2, 0.0]]), 0.02)   # far beyond 4 g lateral
    assert sat[0]
    dphi = s2.phi[0] - s.phi[0]
    assert abs(dphi) == pytest.approx(env.ay_max_mps2 / 20.0 * 0.02, rel=1e-2)   # turn rate a_y,max / v
    s3 = _state(v=(12.0, 0.0, 0.0))
    s4, sat = physics.step(s3, np.array([[-100.0, 0.0, 0.0]]), 0.02)          # cannot slow below v_min
    assert sat[0] and s4.speed[0] >= env.speed_min_mps
    with pytest.raises(ValueError, match="non-finite"):
        physics.step(s, np.array([[np.nan, 0.0, 0.0]]), 0.02)
    with pytest.raises(ValueError, match="expected shape"):
        physics.step(s, np.zeros((2, 3)), 0.02)


def test_fault_shapes():
    f = Faults.none(4)
    f.set(0, amplitude=(1.0, 2.0, 3.0), shape=("const",) * 3, onset=1.0)
    f.set(1, amplitude=(2.0, 0.0, 0.0), shape=("sin", "const", "const"), omega=(0.5, 0, 0), onset=1.0)
    f.set(2, amplitude=(0.5, 0.0, 0.0), shape=("ramp", "const", "const"), onset=1.0)
    f.set(3, amplitude=(1.0, 0.0, 0.0), shape=("one_minus_cos", "const", "const"), omega=(2.0, 0, 0), onset=1.0,
          delta=0.4)
    assert np.all(f.additive(0.5) == 0.0) and np.all(f.loss(0.5) == 0.0)
    a = f.additive(3.0)                                       # tau = 2
    np.testing.assert_allclose(a[0], [1.0, 2.0, 3.0])
    assert a[1, 0] == pytest.approx(2.0 * np.sin(1.0))
    assert a[2, 0] == pytest.approx(1.0)
    assert a[3, 0] == pytest.approx(1.0 - np.cos(4.0))
    u = np.ones((4, 3))
    np.testing.assert_allclose(f.total(u, 3.0)[3], [-0.4 + 1.0 - np.cos(4.0), -0.4, -0.4])
    # per-vehicle times give the same as scalar ones
    np.testing.assert_array_equal(f.additive(np.full(4, 3.0)), a)


def test_wind_bound_and_seed_repeatability():
    spec = Disturbance(d_bar_mps2=0.3)
    w1, w2 = Wind.seeded(spec, [1, 2, 3]), Wind.seeded(spec, [1, 2, 3])
    for k in range(2000):
        d1 = w1.value(k * 0.02)
        assert np.all(np.linalg.norm(d1, axis=1) <= 0.3 + 1e-12)
        np.testing.assert_array_equal(d1, w2.value(k * 0.02))
        w1.advance(0.02)
        w2.advance(0.02)
    assert not np.array_equal(Wind.seeded(spec, [9, 2, 3]).value(1.0)[0], Wind.seeded(spec, [1, 2, 3]).value(1.0)[0])


def test_wind_per_vehicle_times_and_masked_advance():
    spec = Disturbance()
    w, ref = Wind.seeded(spec, [5, 6]), Wind.seeded(spec, [5, 6])
    np.testing.assert_array_equal(w.value(np.array([1.5, 1.5])), ref.value(1.5))
    w.advance(0.02, mask=np.array([False, True]))
    ref.advance(0.02)
    np.testing.assert_array_equal(w.noise[1], ref.noise[1])
    assert not np.array_equal(w.noise[0], ref.noise[0])      # vehicle 0 drew nothing


def _textbook_step(x: np.ndarray, accel: np.ndarray, dt: float, env: Envelope = Envelope()) -> np.ndarray:
    """RK4 of (1)-(2) as first written: ς = Dᵀ(u + g) by frames.airframe_components from each angle's own cos
    and sin, every envelope clamp evaluated at every stage. The reference the fused step must equal, bit for bit."""
    from mavform.frames import airframe_components

    def rhs(x):
        v, phi, mu = x[:, 3], x[:, 4], x[:, 5]
        cp, sp, cm, sm = np.cos(phi), np.sin(phi), np.cos(mu), np.sin(mu)
        w = accel + [0.0, 0.0, G_MPS2]
        ax, ay, az = airframe_components(w[:, 0], w[:, 1], w[:, 2], cp, sp, cm, sm)
        ax = np.minimum(np.maximum(ax, env.ax_min_mps2), env.ax_max_mps2)
        ay = np.minimum(np.maximum(ay, -env.ay_max_mps2), env.ay_max_mps2)
        az = np.minimum(np.maximum(az, env.az_min_mps2), env.az_max_mps2)
        g_sm, g_cm = G_MPS2 * sm, G_MPS2 * cm
        ax = np.where(((v <= env.speed_min_mps) & (ax < g_sm)) | ((v >= env.speed_max_mps) & (ax > g_sm)), g_sm, ax)
        az = np.where(((mu >= env.mu_max_rad) & (az > g_cm)) | ((mu <= -env.mu_max_rad) & (az < g_cm)), g_cm, az)
        return np.column_stack([v * cm * cp, v * cm * sp, v * sm, ax - g_sm, ay / (v * cm), (az - g_cm) / v])

    k1 = rhs(x)
    k2 = rhs(x + (dt / 2) * k1)
    k3 = rhs(x + (dt / 2) * k2)
    k4 = rhs(x + dt * k3)
    x = x + (dt / 6) * (k1 + 2 * (k2 + k3) + k4)
    x[:, 3] = np.clip(x[:, 3], env.speed_min_mps, env.speed_max_mps)
    x[:, 4] = np.mod(x[:, 4] + np.pi, 2 * np.pi) - np.pi
    x[:, 5] = np.clip(x[:, 5], -env.mu_max_rad, env.mu_max_rad)
    return x


@pytest.mark.parametrize("n", [1, 5, 21])
def test_the_step_is_the_textbook_rk4_bit_for_bit(n):
    """physics.step skips the clamps when no vehicle can reach them and shares the trigonometry between the
    angles; none of it may change a bit: random states and commands, in cruise and at every envelope limit."""
    rng = np.random.default_rng(n)
    for case in range(300):
        near_limits = case % 3 == 0
        x = np.column_stack([rng.normal(0.0, 200.0, (n, 3)),
                             rng.uniform(11.0, 41.0, n) if near_limits else rng.uniform(15.0, 30.0, n),
                             rng.uniform(-np.pi, np.pi, n),
                             rng.uniform(-1.1, 1.1, n) if near_limits else rng.uniform(-0.4, 0.4, n)])
        accel = rng.normal(0.0, 40.0 if near_limits else 4.0, (n, 3))
        new, _ = physics.step(State.from_packed(x.copy()), accel, 0.02)
        assert new.x.tobytes() == _textbook_step(x, accel, 0.02).tobytes()
