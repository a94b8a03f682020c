"""Fixed-wing point mass (1)-(2), vectorised over vehicles; pure (no clock, no I/O).

State per vehicle: position ϖ (ENU, m), speed v (m/s), azimuth φ (rad, from x toward y), flight-path angle μ (rad).
Inputs: the commanded inertial acceleration u (ENU, gravity excluded, m/s²). The autopilot's inner loop maps u to
the airframe inputs ς = Dᵀ(u + [0,0,g]) (eq. (3)) at every RK4 stage, i.e. it tracks the commanded acceleration
continuously while the attitude turns; the airframe then clamps ς to its envelope.

Actuator faults and wind enter as the paper's (4)-(5): the acceleration actually produced is
``(1 - δ) u + u_a + d``, held over one step (zero-order hold, like the command).

Airframe envelope of a small, agile fixed-wing (documented limits; generous on purpose, because the paper's model
has none: with the supervisor's ‖u‖ ≤ 30 m/s² the Section 5 scenario never reaches them, and a test checks it):

========================  =======================================================================
speed band                12 ≤ v ≤ 40 m/s (a_x is clamped so that v cannot leave the band)
flight-path angle         |μ| ≤ 60°, so cos μ ≥ 0.5 ≠ 0 (a_z clamped at the bound)
a_x (thrust − drag)       −3.5 g … +3.5 g
a_y (lateral, bank)       ±4.0 g
a_z (normal load)         −2.0 g … +4.5 g   (load factor n = a_z / g)
========================  =======================================================================

Integration: fixed-step RK4, default step 0.02 s (the paper's T).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from mavform.frames import G_MPS2, rotation_D

FAULT_SHAPE_CODES = {"const": 0, "sin": 1, "ramp": 2, "one_minus_cos": 3}


@dataclass(frozen=True)
class Envelope:
    """Airframe limits (see module docstring)."""

    speed_min_mps: float = 12.0
    speed_max_mps: float = 40.0
    mu_max_rad: float = np.deg2rad(60.0)
    ax_min_mps2: float = -3.5 * G_MPS2
    ax_max_mps2: float = 3.5 * G_MPS2
    ay_max_mps2: float = 4.0 * G_MPS2
    az_min_mps2: float = -2.0 * G_MPS2
    az_max_mps2: float = 4.5 * G_MPS2


@dataclass
class State:
    """Vectorised vehicle state; arrays of shape (n, 3) and (n,)."""

    position: np.ndarray
    speed: np.ndarray
    phi: np.ndarray
    mu: np.ndarray

    @classmethod
    def from_position_velocity(cls, position: np.ndarray, velocity: np.ndarray) -> "State":
        """Build from ENU position (n, 3) and velocity (n, 3); Remark 1 (arctan read as atan2)."""
        position = np.array(position, dtype=float, ndmin=2)
        velocity = np.array(velocity, dtype=float, ndmin=2)
        speed = np.linalg.norm(velocity, axis=1)
        if np.any(speed <= 0):
            raise ValueError("a fixed-wing needs a non-zero velocity (v > 0 in (1)-(2))")
        phi = np.arctan2(velocity[:, 1], velocity[:, 0])
        mu = np.arcsin(np.clip(velocity[:, 2] / speed, -1.0, 1.0))
        return cls(position, speed, phi, mu)

    @property
    def velocity(self) -> np.ndarray:
        """q = ϖ̇, eq. (1), shape (n, 3)."""
        cm = np.cos(self.mu)
        return self.speed[:, None] * np.stack([cm * np.cos(self.phi), cm * np.sin(self.phi), np.sin(self.mu)], 1)

    @property
    def xi(self) -> np.ndarray:
        """Ξ = [ϖ; q], shape (n, 6)."""
        return np.hstack([self.position, self.velocity])

    def copy(self) -> "State":
        return State(self.position.copy(), self.speed.copy(), self.phi.copy(), self.mu.copy())

    def __len__(self) -> int:
        return self.speed.shape[0]


def _derivatives(pos, v, phi, mu, u, env: Envelope):
    """RHS of (1)-(2) with the inner loop ς = Dᵀ(u + g e_z) and the envelope clamp; returns (..., saturated)."""
    D = rotation_D(phi, mu)
    s = np.einsum("nji,nj->ni", D, u + np.array([0.0, 0.0, G_MPS2]))
    ax = np.clip(s[:, 0], env.ax_min_mps2, env.ax_max_mps2)
    ay = np.clip(s[:, 1], -env.ay_max_mps2, env.ay_max_mps2)
    az = np.clip(s[:, 2], env.az_min_mps2, env.az_max_mps2)
    sm, cm = np.sin(mu), np.cos(mu)
    # speed band: no further deceleration at v_min, no further acceleration at v_max
    ax = np.where((v <= env.speed_min_mps) & (ax < G_MPS2 * sm), G_MPS2 * sm, ax)
    ax = np.where((v >= env.speed_max_mps) & (ax > G_MPS2 * sm), G_MPS2 * sm, ax)
    # flight-path bound: mu cannot pass +-mu_max
    az = np.where((mu >= env.mu_max_rad) & (az > G_MPS2 * cm), G_MPS2 * cm, az)
    az = np.where((mu <= -env.mu_max_rad) & (az < G_MPS2 * cm), G_MPS2 * cm, az)
    saturated = np.any(np.abs(np.stack([ax, ay, az], 1) - s) > 1e-9, axis=1)
    dpos = v[:, None] * np.stack([cm * np.cos(phi), cm * np.sin(phi), sm], 1)
    dv = ax - G_MPS2 * sm
    dphi = ay / (v * cm)
    dmu = (az - G_MPS2 * cm) / v
    return dpos, dv, dphi, dmu, saturated


def step(state: State, accel: np.ndarray, dt: float, env: Envelope = Envelope()) -> tuple[State, np.ndarray]:
    """Advance every vehicle by ``dt`` with the produced inertial acceleration ``accel`` (n, 3) held (RK4).

    ``accel`` is what the actuators produce, i.e. ``(1 − δ)u + u_a + d`` of (4). Returns the new state and a
    boolean array telling which vehicles touched the envelope during the step.
    """
    accel = np.asarray(accel, dtype=float)
    if accel.shape != (len(state), 3):
        raise ValueError(f"accel: expected shape {(len(state), 3)}, got {accel.shape}")
    if not np.all(np.isfinite(accel)):
        raise ValueError("accel: non-finite value (refused before it reaches the state)")
    p, v, phi, mu = state.position, state.speed, state.phi, state.mu
    k1 = _derivatives(p, v, phi, mu, accel, env)
    h = dt / 2
    k2 = _derivatives(p + h * k1[0], v + h * k1[1], phi + h * k1[2], mu + h * k1[3], accel, env)
    k3 = _derivatives(p + h * k2[0], v + h * k2[1], phi + h * k2[2], mu + h * k2[3], accel, env)
    k4 = _derivatives(p + dt * k3[0], v + dt * k3[1], phi + dt * k3[2], mu + dt * k3[3], accel, env)
    w = dt / 6
    new = State(
        p + w * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0]),
        np.clip(v + w * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1]), env.speed_min_mps, env.speed_max_mps),
        np.mod(phi + w * (k1[2] + 2 * k2[2] + 2 * k3[2] + k4[2]) + np.pi, 2 * np.pi) - np.pi,
        np.clip(mu + w * (k1[3] + 2 * k2[3] + 2 * k3[3] + k4[3]), -env.mu_max_rad, env.mu_max_rad),
    )
    return new, k1[4] | k2[4] | k3[4] | k4[4]


# ----------------------------------------------------------------------------------------------------------
# actuator faults f = −δu + u_a (eq. (4))

@dataclass
class Faults:
    """One fault slot per vehicle, vectorised; arrays (n, 3) and (n,).

    u_a(τ) = amplitude ⊙ shape(ω τ), τ = t − onset for t ≥ onset; shapes per axis: 0 const, 1 sin, 2 ramp
    (amplitude · τ, per second), 3 one-minus-cos. δ ∈ [0, 1] is the loss factor (1 − δ of the command remains).
    """

    amplitude: np.ndarray
    shape: np.ndarray
    omega: np.ndarray
    delta: np.ndarray
    onset: np.ndarray

    @classmethod
    def none(cls, n: int) -> "Faults":
        return cls(np.zeros((n, 3)), np.zeros((n, 3), dtype=int), np.zeros((n, 3)), np.zeros(n),
                   np.full(n, np.inf))

    def set(self, i: int, *, amplitude=(0.0, 0.0, 0.0), shape=("const",) * 3, omega=(0.0, 0.0, 0.0),
            delta: float = 0.0, onset: float = 0.0) -> None:
        """Replace vehicle ``i``'s fault (shape names or codes)."""
        self.amplitude[i] = amplitude
        self.shape[i] = [FAULT_SHAPE_CODES[s] if isinstance(s, str) else int(s) for s in shape]
        self.omega[i] = omega
        self.delta[i] = delta
        self.onset[i] = onset

    def additive(self, t: float) -> np.ndarray:
        """u_a(t), shape (n, 3)."""
        tau = np.maximum(t - self.onset, 0.0)[:, None]
        wt = self.omega * tau
        shape_value = np.select(
            [self.shape == 0, self.shape == 1, self.shape == 2, self.shape == 3],
            [np.ones_like(wt), np.sin(wt), np.broadcast_to(tau, wt.shape), 1.0 - np.cos(wt)])
        active = (t >= self.onset)[:, None]
        return np.where(active, self.amplitude * shape_value, 0.0)

    def loss(self, t: float) -> np.ndarray:
        """δ(t), shape (n,)."""
        return np.where(t >= self.onset, self.delta, 0.0)

    def total(self, u: np.ndarray, t: float) -> np.ndarray:
        """f = −δu + u_a, shape (n, 3)."""
        return -self.loss(t)[:, None] * u + self.additive(t)


def faults_from_specs(specs, n: int) -> Faults:
    """Faults from scenario :class:`~mavform.scenario.FaultSpec` entries (uav ids are 1-based followers)."""
    faults = Faults.none(n)
    for spec in specs:
        faults.set(spec.uav - 1, amplitude=spec.amplitude_mps2, shape=spec.shape, omega=spec.omega_radps,
                   delta=spec.delta, onset=spec.onset_s)
    return faults


# ----------------------------------------------------------------------------------------------------------
# bounded wind / turbulence d (Assumption 3, amplitude bound)

@dataclass
class Wind:
    """d_i(t): per-axis slow sines + a common faster sine + first-order filtered white noise, clipped to d̄.

    Pure: every random draw comes from the per-vehicle ``numpy.random.Generator`` objects it holds, seeded
    explicitly (:meth:`seeded`), so the same seeds give the same wind.
    """

    d_bar: np.ndarray              # (n,) bound on ‖d_i‖
    sine_amplitude: float
    sine_omega: np.ndarray         # (3,)
    fast_amplitude: float
    fast_omega: float
    noise_std: float
    noise_tau: float
    phases: np.ndarray             # (n, 6)
    noise: np.ndarray              # (n, 3)
    rngs: list = field(default_factory=list)

    @classmethod
    def seeded(cls, spec, seeds: list[int]) -> "Wind":
        """From a scenario :class:`~mavform.scenario.Disturbance` and one seed per vehicle."""
        n = len(seeds)
        wind = cls(np.full(n, spec.d_bar_mps2), spec.sine_amplitude_mps2, np.asarray(spec.sine_omega_radps),
                   spec.fast_amplitude_mps2, spec.fast_omega_radps, spec.noise_std_mps2, spec.noise_tau_s,
                   np.zeros((n, 6)), np.zeros((n, 3)), [None] * n)
        for i, seed in enumerate(seeds):
            wind.reseed(i, seed)
        return wind

    def reseed(self, i: int, seed: int) -> None:
        rng = np.random.default_rng(seed)
        self.rngs[i] = rng
        self.phases[i] = rng.uniform(0.0, 2 * np.pi, 6)
        self.noise[i] = rng.standard_normal(3) * self.noise_std

    def value(self, t: float) -> np.ndarray:
        """d(t), shape (n, 3), ‖d_i‖ ≤ d̄_i."""
        slow = self.sine_amplitude * np.sin(self.sine_omega * t + self.phases[:, :3])
        fast = self.fast_amplitude * np.sin(self.fast_omega * t + self.phases[:, 3:])
        d = slow + fast + self.noise
        norm = np.linalg.norm(d, axis=1)
        scale = np.where(norm > self.d_bar, self.d_bar / np.maximum(norm, 1e-12), 1.0)
        return d * scale[:, None]

    def advance(self, dt: float) -> None:
        """Advance the filtered noise by one step (exact discretisation of the first-order filter)."""
        a = np.exp(-dt / self.noise_tau)
        b = self.noise_std * np.sqrt(1.0 - a * a)
        draws = np.stack([rng.standard_normal(3) for rng in self.rngs]) if self.rngs else np.zeros((0, 3))
        self.noise = a * self.noise + b * draws
