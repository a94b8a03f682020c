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

from mavform.frames import G_MPS2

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


class State:
    """Vectorised vehicle state, packed as ``x = [ϖ (3), v, φ, μ]`` of shape (n, 6).

    ``position`` (n, 3), ``speed``, ``phi``, ``mu`` (n,) are views into ``x`` (writes go through).
    """

    __slots__ = ("x",)

    def __init__(self, position: np.ndarray, speed: np.ndarray, phi: np.ndarray, mu: np.ndarray):
        position = np.asarray(position, dtype=float)
        self.x = np.empty((position.shape[0], 6))
        self.x[:, :3] = position
        self.x[:, 3] = speed
        self.x[:, 4] = phi
        self.x[:, 5] = mu

    @classmethod
    def from_packed(cls, x: np.ndarray) -> "State":
        state = cls.__new__(cls)
        state.x = x
        return state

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
    def position(self) -> np.ndarray:
        return self.x[:, :3]

    @property
    def speed(self) -> np.ndarray:
        return self.x[:, 3]

    @property
    def phi(self) -> np.ndarray:
        return self.x[:, 4]

    @property
    def mu(self) -> np.ndarray:
        return self.x[:, 5]

    @property
    def velocity(self) -> np.ndarray:
        """q = ϖ̇, eq. (1), shape (n, 3)."""
        x = self.x
        vc = x[:, 3] * np.cos(x[:, 5])
        out = np.empty((x.shape[0], 3))
        out[:, 0] = vc * np.cos(x[:, 4])
        out[:, 1] = vc * np.sin(x[:, 4])
        out[:, 2] = x[:, 3] * np.sin(x[:, 5])
        return out

    @property
    def xi(self) -> np.ndarray:
        """Ξ = [ϖ; q], shape (n, 6)."""
        out = np.empty((self.x.shape[0], 6))
        out[:, :3] = self.x[:, :3]
        out[:, 3:] = self.velocity
        return out

    def copy(self) -> "State":
        return State.from_packed(self.x.copy())

    def __len__(self) -> int:
        return self.x.shape[0]


def _derivatives(x: np.ndarray, w: tuple, env: Envelope, clamp_inputs: bool, clamp_band: bool
                 ) -> tuple[np.ndarray, np.ndarray | None]:
    """RHS of (1)-(2) for the packed state x = [ϖ (3), v, φ, μ] (n, 6) with the inner loop ς = Dᵀ w.

    ``w = u + g e_z`` is the produced inertial acceleration plus gravity, as its three columns (n,) each. The
    columns of D (3) are the velocity axis e_v = (cμcφ, cμsφ, sμ), the lateral axis (−sφ, cφ, 0) and the normal
    axis (−sμcφ, −sμsφ, cμ), so ς is three dot products (:func:`~mavform.frames.airframe_components`, written out
    here: this runs four times a step); the envelope then clamps ς (only evaluated when a vehicle can reach it:
    ``clamp_inputs`` / ``clamp_band``, decided once per step by :func:`step`). Returns (ẋ, touched mask or None).
    """
    v, mu = x[:, 3], x[:, 5]
    cos, sin = np.cos(x[:, 4:6]), np.sin(x[:, 4:6])
    cp, cm, sp, sm = cos[:, 0], cos[:, 1], sin[:, 0], sin[:, 1]
    wx, wy, wz = w
    horizontal = wx * cp + wy * sp
    ax = cm * horizontal + sm * wz
    ay = wy * cp - wx * sp
    az = cm * wz - sm * horizontal
    g_sm, g_cm = G_MPS2 * sm, G_MPS2 * cm
    touched = None
    if clamp_inputs or clamp_band:
        ax0, ay0, az0 = ax, ay, az
        if clamp_inputs:
            ax = np.minimum(np.maximum(ax, env.ax_min_mps2), env.ax_max_mps2)
            ay = np.minimum(np.maximum(ay, -env.ay_max_mps2), env.ay_max_mps2)
            az = np.minimum(np.maximum(az, env.az_min_mps2), env.az_max_mps2)
        if clamp_band:
            # speed band: no further deceleration at v_min, no further acceleration at v_max
            ax = np.where(((v <= env.speed_min_mps) & (ax < g_sm)) | ((v >= env.speed_max_mps) & (ax > g_sm)),
                          g_sm, ax)
            # flight-path bound: μ cannot pass ±μ_max
            az = np.where(((mu >= env.mu_max_rad) & (az > g_cm)) | ((mu <= -env.mu_max_rad) & (az < g_cm)),
                          g_cm, az)
        touched = (ax != ax0) | (ay != ay0) | (az != az0)
    dx = np.empty_like(x)
    vc = v * cm
    dx[:, 0] = vc * cp
    dx[:, 1] = vc * sp
    dx[:, 2] = v * sm
    dx[:, 3] = ax - g_sm
    dx[:, 4] = ay / vc
    dx[:, 5] = (az - g_cm) / v
    return dx, touched


_GRAVITY = np.array([0.0, 0.0, G_MPS2])
#: over one step (≤ 0.1 s) v changes by less than this much, and μ by less than ``_MU_MARGIN_RAD``
_SPEED_MARGIN_MPS = 5.0
_MU_MARGIN_RAD = 0.5


def step(state: State, accel: np.ndarray, dt: float, env: Envelope = Envelope()) -> tuple[State, np.ndarray]:
    """Advance every vehicle by ``dt`` with the produced inertial acceleration ``accel`` (n, 3) held (RK4).

    ``accel`` is what the actuators produce, i.e. ``(1 − δ)u + u_a + d`` of (4). Returns the new state and a
    boolean array telling which vehicles touched the envelope during the step.
    """
    accel = np.asarray(accel, dtype=float)
    n = len(state)
    if accel.shape != (n, 3):
        raise ValueError(f"accel: expected shape {(n, 3)}, got {accel.shape}")
    if not np.isfinite(accel).all():
        raise ValueError("accel: non-finite value (refused before it reaches the state)")
    x = state.x
    w = accel + _GRAVITY
    # ‖ς‖ = ‖w‖ (D is a rotation): below the smallest input limit no clamp can act during this step
    smallest = min(-env.ax_min_mps2, env.ax_max_mps2, env.ay_max_mps2, -env.az_min_mps2, env.az_max_mps2)
    clamp_inputs = bool(np.einsum("ij,ij->i", w, w).max() >= smallest * smallest) if n else False
    clamp_band = bool(n) and bool(
        state.speed.min() <= env.speed_min_mps + _SPEED_MARGIN_MPS
        or state.speed.max() >= env.speed_max_mps - _SPEED_MARGIN_MPS
        or np.abs(state.mu).max() >= env.mu_max_rad - _MU_MARGIN_RAD)
    wc = (w[:, 0], w[:, 1], w[:, 2])
    k1, t1 = _derivatives(x, wc, env, clamp_inputs, clamp_band)
    k2, t2 = _derivatives(x + (dt / 2) * k1, wc, env, clamp_inputs, clamp_band)
    k3, t3 = _derivatives(x + (dt / 2) * k2, wc, env, clamp_inputs, clamp_band)
    k4, t4 = _derivatives(x + dt * k3, wc, env, clamp_inputs, clamp_band)
    x = x + (dt / 6) * (k1 + 2 * (k2 + k3) + k4)
    v, phi, mu = x[:, 3], x[:, 4], x[:, 5]
    np.minimum(np.maximum(v, env.speed_min_mps, out=v), env.speed_max_mps, out=v)
    phi[:] = np.mod(phi + np.pi, 2 * np.pi) - np.pi
    np.minimum(np.maximum(mu, -env.mu_max_rad, out=mu), env.mu_max_rad, out=mu)
    new = State.from_packed(x)
    touched = t1 | t2 | t3 | t4 if t1 is not None else np.zeros(n, dtype=bool)
    return new, touched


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

    def additive(self, t) -> np.ndarray:
        """u_a(t), shape (n, 3); ``t`` a scalar or one time per vehicle (n,)."""
        started = t >= self.onset
        if not started.any():
            return np.zeros(self.amplitude.shape)
        shape = self.shape
        if not shape.any():                  # every axis constant: value 1 (amplitude · 1 = amplitude exactly)
            return np.where(started[:, None], self.amplitude, 0.0)
        tau = np.maximum(t - self.onset, 0.0)[:, None]
        wt = self.omega * tau
        value = np.where(shape == 0, 1.0, np.where(shape == 1, np.sin(wt),
                                                   np.where(shape == 2, tau, 1.0 - np.cos(wt))))
        return np.where(started[:, None], self.amplitude * value, 0.0)

    def loss(self, t: float) -> np.ndarray:
        """δ(t), shape (n,)."""
        return np.where(t >= self.onset, self.delta, 0.0)

    def total(self, u: np.ndarray, t: float) -> np.ndarray:
        """f = −δu + u_a, shape (n, 3)."""
        return -self.loss(t)[:, None] * u + self.additive(t)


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
    #: white-noise draws are taken from each vehicle's generator in blocks (one call per block, not per step)
    block: int = 256
    _draws: np.ndarray | None = None   # (n, block, 3)
    _next: np.ndarray | None = None    # (n,) index of the next unused draw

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
        if self._draws is None or self._draws.shape[0] != len(self.rngs):
            self._draws = np.zeros((len(self.rngs), self.block, 3))
            self._next = np.full(len(self.rngs), self.block)
        self._next[i] = self.block          # refilled from the new generator at the next advance

    def _take(self, idx: np.ndarray) -> np.ndarray:
        """The next standard-normal 3-vector of each vehicle in ``idx`` (its own stream, in order)."""
        empty = idx[self._next[idx] >= self.block]
        for i in empty:
            self._draws[i] = self.rngs[i].standard_normal((self.block, 3))
            self._next[i] = 0
        draws = self._draws[idx, self._next[idx]]
        self._next[idx] += 1
        return draws

    def value(self, t) -> np.ndarray:
        """d(t), shape (n, 3), ‖d_i‖ ≤ d̄_i; ``t`` a scalar or one time per vehicle (n,) (flight times)."""
        t = np.asarray(t, dtype=float)
        if t.ndim == 1:
            t = t[:, None]
        slow = self.sine_amplitude * np.sin(self.sine_omega * t + self.phases[:, :3])
        fast = self.fast_amplitude * np.sin(self.fast_omega * t + self.phases[:, 3:])
        d = slow + fast + self.noise
        norm = np.sqrt(np.add.reduce(d * d, axis=1))          # np.linalg.norm(d, axis=1), without its checks
        scale = np.where(norm > self.d_bar, self.d_bar / np.maximum(norm, 1e-12), 1.0)
        return d * scale[:, None]

    def advance(self, dt: float, mask: np.ndarray | None = None) -> None:
        """Advance the filtered noise by one step (exact discretisation of the first-order filter).

        ``mask`` (n,) bool: advance only those vehicles (the others draw nothing and keep their noise).
        """
        a = np.exp(-dt / self.noise_tau)
        b = self.noise_std * np.sqrt(1.0 - a * a)
        if mask is None:                     # every vehicle (the usual case): whole-array operations
            if len(self.rngs):
                self.noise = a * self.noise + b * self._take(np.arange(len(self.rngs)))
            return
        idx = np.flatnonzero(mask)
        if idx.size:
            self.noise[idx] = a * self.noise[idx] + b * self._take(idx)
