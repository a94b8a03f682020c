"""The join phase: bring a follower from wherever it is into its slot before the funnel takes it (issue 15).

The prescribed-performance law (26) is certified for errors inside the funnel and for commands the airframe
realises exactly. A follower found far from its slot — a supervisor that takes over a fleet in flight, a follower
the operator put back in OFFBOARD — breaks both: the linear part of (26) on a 100 m error asks for hundreds of
m/s², the command saturates, the airframe clamps what it is given (speed band, load factor), the observers see the
difference as a fault and the funnel is violated. So a joining follower is flown by a guidance law that the
envelope can follow, directly towards its slot ϖ0 + ν_p (the leader is heard by the supervisor; no graph needed),
and handed to the funnel only once it is inside the box in which (26) is known to start well.

Guidance (per follower, vectorised; e = ϖ − ϖ0 − ν_p, v0 the leader's velocity)::

    v_des = v0 − sat(k_p e, v_approach)             desired velocity: the slot's, plus a bounded approach
    speed: |v_des| projected into [v_min + m, v_max − m]; a_t = k_v (|v_des| − |v|)    along the velocity
    turn:  a_n = |v| k_v ∠(v, v_des) n̂               normal, towards v_des (a fixed-wing turns, it cannot
                                                       slow through zero; n̂ is "left" when v_des is behind)
    u = a0 projected + a_t v̂ + a_n n̂ + repulsion,     then ς = Dᵀ(u + g) clipped inside every load limit (with
                                                       a margin) and the flight-path bound, u = D ς − g

so the speed stays in the band by construction and no input limit is reached: the model Ξ̇ = ΛΞ + 𝔓u that the
detector (15) and the observer (21) integrate stays exact, and both run (armed) through the join. A repulsion
from every other vehicle closer than 3 d_s (and closing) keeps the separation.

A follower joins when some component of its error is outside ``enter`` × the nominal funnel ρ0 and ends the join
when every component is inside ``leave`` × ρ0 (hysteresis). The thresholds and gains are in :class:`JoinSpec`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mavform.frames import G_MPS2


@dataclass(frozen=True)
class JoinSpec:
    """Gains and limits of the join guidance; speeds in m/s, accelerations in m/s²."""

    speed_min_mps: float = 12.0          # the airframe's envelope (mavform.plant.physics.Envelope)
    speed_max_mps: float = 40.0
    speed_margin_mps: float = 3.0
    ax_range_mps2: tuple[float, float] = (-3.5 * G_MPS2, 3.5 * G_MPS2)
    ay_max_mps2: float = 4.0 * G_MPS2
    az_range_mps2: tuple[float, float] = (-2.0 * G_MPS2, 4.5 * G_MPS2)
    mu_max_rad: float = np.deg2rad(60.0)
    load_margin_mps2: float = 2.0
    mu_margin_rad: float = np.deg2rad(15.0)
    climb_ratio: float = 0.5             # climb ≤ climb_ratio · |horizontal| in the desired velocity (26.6°)
    descent_ratio: float | None = None   # descent ≤ this · |horizontal| (None: climb_ratio)
    u_max: float = 30.0                  # the command bound of the law
    k_p: float = 0.4                     # 1/s, position -> approach velocity
    k_v: float = 1.2                     # 1/s, velocity loop
    v_approach_mps: float = 12.0         # the largest approach speed relative to the slot
    enter: float = 0.8                   # join if |h| > enter · M ρ0 in some component (the funnel start rule)
    leave_position: float = 0.5          # leave when |h_p| ≤ leave_position · M ρ0_p ...
    leave_velocity: float = 0.25         # ... and |h_v| ≤ leave_velocity · M ρ0_v in every component
    safe_distance_m: float = 10.0
    k_repel: float = 1.0                 # m/s² per m inside 3 d_s
    k_close: float = 3.0                 # m/s² per m/s of closing speed inside 3 d_s

    @classmethod
    def from_scenario(cls, scn) -> "JoinSpec":
        from mavform.plant.physics import Envelope       # the plant's documented limits, one definition

        env = Envelope()
        return cls(speed_min_mps=env.speed_min_mps, speed_max_mps=env.speed_max_mps,
                   ax_range_mps2=(env.ax_min_mps2, env.ax_max_mps2), ay_max_mps2=env.ay_max_mps2,
                   az_range_mps2=(env.az_min_mps2, env.az_max_mps2), mu_max_rad=env.mu_max_rad,
                   u_max=float(scn.command_limit_mps2), safe_distance_m=float(scn.safe_distance_m))


def needs_join(h: np.ndarray, bound0: np.ndarray, spec: JoinSpec) -> np.ndarray:
    """Followers (N,) whose error h (N, 6) is outside ``enter`` × the nominal funnel start M ρ0 (6,)."""
    return (np.abs(h) > spec.enter * bound0).any(axis=1)


def join_done(h: np.ndarray, bound0: np.ndarray, spec: JoinSpec) -> np.ndarray:
    """Followers (N,) whose error is inside the box the funnel takes them from."""
    box = np.concatenate([np.full(3, spec.leave_position), np.full(3, spec.leave_velocity)]) * bound0
    return (np.abs(h) <= box).all(axis=1)


def join_accel(xi: np.ndarray, xi0: np.ndarray, offsets: np.ndarray, a0: np.ndarray, spec: JoinSpec,
               others: np.ndarray | None = None) -> np.ndarray:
    """The join command u (N, 3), ENU m/s², for followers at Ξ (N, 6) towards ϖ0 + ν_p (offsets (N, 3)).

    ``a0`` (3,) the leader's acceleration; ``others`` (K, 6) every vehicle's position and velocity, for the
    repulsion (the followers' own rows included: a vehicle does not repel itself).
    """
    p, v = xi[:, :3], xi[:, 3:]
    e = p - xi0[:3] - offsets
    step = spec.k_p * e
    n_step = np.linalg.norm(step, axis=1, keepdims=True)
    step = np.where(n_step > spec.v_approach_mps, step * (spec.v_approach_mps / np.maximum(n_step, 1e-12)), step)
    v_des = xi0[3:] - step
    horizontal = np.linalg.norm(v_des[:, :2], axis=1)
    down = spec.climb_ratio if spec.descent_ratio is None else spec.descent_ratio
    lo, hi = spec.speed_min_mps + spec.speed_margin_mps, spec.speed_max_mps - spec.speed_margin_mps
    s = np.maximum(np.linalg.norm(v, axis=1), 1e-6)
    v_des[:, 2] = np.clip(v_des[:, 2], -down * horizontal, _climb_limit(s, horizontal, lo, hi, spec))
    s_des = np.clip(np.linalg.norm(v_des, axis=1), lo, hi)
    v_hat = v / s[:, None]
    d = np.linalg.norm(v_des, axis=1, keepdims=True)
    d_hat = np.where(d > 1e-9, v_des / np.maximum(d, 1e-12), v_hat)
    cos_a = np.clip(np.einsum("ij,ij->i", v_hat, d_hat), -1.0, 1.0)
    angle = np.arccos(cos_a)
    normal = d_hat - cos_a[:, None] * v_hat
    n_norm = np.linalg.norm(normal, axis=1)
    left = np.column_stack([-v_hat[:, 1], v_hat[:, 0], np.zeros(len(v))])       # horizontal, to the left
    left /= np.maximum(np.linalg.norm(left, axis=1, keepdims=True), 1e-12)
    n_hat = np.where((n_norm > 1e-6)[:, None], normal / np.maximum(n_norm, 1e-12)[:, None], left)
    a_t = spec.k_v * (s_des - s) + v_hat @ a0
    a_n = s * spec.k_v * angle + np.einsum("ij,ij->i", n_hat, np.broadcast_to(a0, v.shape))
    u = a_t[:, None] * v_hat + a_n[:, None] * n_hat
    if others is not None and len(others):
        u = u + _repulsion(xi, others, spec)
    norm = np.linalg.norm(u, axis=1, keepdims=True)
    u = np.where(norm > spec.u_max, u * (spec.u_max / np.maximum(norm, 1e-12)), u)
    return _inside_envelope(u, v, spec)


def _climb_limit(s: np.ndarray, horizontal: np.ndarray, lo: float, hi: float, spec: JoinSpec) -> np.ndarray:
    """The climb rate (N,) the join may ask: ``climb_ratio`` × the desired horizontal speed (what the excess thrust
    pays for), or, for a follower faster than that speed, the climb its deceleration pays for — the rate ḣ =
    V k_v (V − V_des) / g at which slowing by the speed loop's own k_v trades kinetic for potential energy — at
    most the ideal airframe's ratio :attr:`JoinSpec.climb_ratio` (0.5) × the desired horizontal speed.

    A small airframe's excess thrust (the JSBSim Cub: 0.03, 0.75 m/s at 25 m/s) left a follower that had dived
    to catch up (26 m below its slot at 32 m/s) burning its speed off in drag and climbing back at 0.75 m/s: the
    rejoin after a 10 s loiter still 21 m off 45 s after it started, all of it height. The ideal airframe's
    ratio is already that ceiling, so its joins are unchanged."""
    own = spec.climb_ratio * horizontal
    paid = s * spec.k_v * np.maximum(s - np.clip(horizontal, lo, hi), 0.0) / G_MPS2
    return np.clip(paid, own, max(JoinSpec.climb_ratio, spec.climb_ratio) * horizontal)


def _inside_envelope(u: np.ndarray, v: np.ndarray, spec: JoinSpec) -> np.ndarray:
    """u with its airframe inputs ς = Dᵀ(u + g) (D of (3) at the flight path of v) clipped inside the load limits
    (less the margin) and the flight-path bound, so the airframe produces it exactly."""
    s = np.maximum(np.linalg.norm(v, axis=1), 1e-6)
    horizontal = np.maximum(np.linalg.norm(v[:, :2], axis=1), 1e-9)
    cp, sp = v[:, 0] / horizontal, v[:, 1] / horizontal
    cm, sm = horizontal / s, v[:, 2] / s
    mu = np.arctan2(v[:, 2], horizontal)
    e_v = np.column_stack([cm * cp, cm * sp, sm])
    e_y = np.column_stack([-sp, cp, np.zeros_like(cp)])
    e_n = np.column_stack([-sm * cp, -sm * sp, cm])
    w = u + np.array([0.0, 0.0, G_MPS2])
    m = spec.load_margin_mps2
    ax = np.clip(np.einsum("ij,ij->i", w, e_v), spec.ax_range_mps2[0] + m, spec.ax_range_mps2[1] - m)
    ay = np.clip(np.einsum("ij,ij->i", w, e_y), -spec.ay_max_mps2 + m, spec.ay_max_mps2 - m)
    az = np.clip(np.einsum("ij,ij->i", w, e_n), spec.az_range_mps2[0] + m, spec.az_range_mps2[1] - m)
    near = spec.mu_max_rad - spec.mu_margin_rad                  # no further pitch towards the bound near it
    g_cm = G_MPS2 * cm
    az = np.where(mu >= near, np.minimum(az, g_cm), np.where(mu <= -near, np.maximum(az, g_cm), az))
    w = ax[:, None] * e_v + ay[:, None] * e_y + az[:, None] * e_n
    return w - np.array([0.0, 0.0, G_MPS2])


def _repulsion(xi: np.ndarray, others: np.ndarray, spec: JoinSpec) -> np.ndarray:
    """Away from every other vehicle within 3 d_s: k (3 d_s − r) plus k_close × the closing speed (r > 0: a vehicle
    at its own place is itself). ``others`` (K, 6) positions and velocities."""
    diff = xi[:, None, :3] - others[None, :, :3]
    r = np.linalg.norm(diff, axis=2)
    reach = 3.0 * spec.safe_distance_m
    near = (r > 1e-6) & (r < reach)
    if not near.any():
        return np.zeros((len(xi), 3))
    r_safe = np.maximum(r, 1e-6)
    closing = np.maximum(-np.einsum("ijk,ijk->ij", diff, xi[:, None, 3:] - others[None, :, 3:]) / r_safe, 0.0)
    push = np.where(near, (spec.k_repel * (reach - r) + spec.k_close * closing) / r_safe, 0.0)
    return np.einsum("ij,ijk->ik", push, diff)
