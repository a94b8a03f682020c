"""The law and the funnel for an airframe with attitude loops: what replaces the paper's design when the command
reaches the aircraft through an attitude output (issue 11; docs/autopilots.md, "The envelope-derived design").

The paper's design assumes an instantaneous inner loop: the acceleration commanded is the acceleration flown.
Its gains (kp ≈ 10 s⁻², kv ≈ 5 s⁻¹ on the normalised signal) and its funnel (0.5 m, decay 0.6 s⁻¹) then ask for
the command cap, 30 m/s², from t = 0. An attitude output realises ≈ 8-15 m/s² per axis through first-order roll
and pitch loops of time constant τ ≈ 0.4 s (PX4 ``FW_R_TC``/``FW_P_TC``): the paper's loop, unchanged, diverges
(docs/autopilots.md §5: 1675 funnel violations in 10 s). So, when the output is an attitude one:

* **funnel**: its end widens with the lag, ρ∞ = max(paper, :data:`RHO_INF_POSITION_PER_TC` τ) for position and
  max(paper, :data:`RHO_INF_VELOCITY_PER_TC` τ) for velocity (2 m and 4 m/s at τ = 0.4 s: the error the slowed
  loop leaves under the scenario's faults and wind), and its decay is bounded by the acceleration the output can
  realise: following the funnel's edge needs ρ̈ = l² (ρ0 − ρ∞) e^{−lt}, at most :data:`DECAY_ACCEL_SHARE` of the
  smallest per-axis bound a_min, so l ≤ √(share · a_min / (ρ0 − ρ∞)); ρ0 stays (it must contain the initial
  errors);
* **gains**: synthesised for that funnel as for any scenario (the LMIs see the wider funnel: kp ≈ 4, kv ≈ 4 instead
  of 10, 5), then the outer loop is slowed to a frequency ω (ω = α √kp, so the position gains scale by α², the
  velocity gains by α; α ≤ 1). The scaled gains are outside what the synthesis certified (their source says so).
  ω depends on what the output does about the lag:

  - **led targets** (the default: ``jerk_max_mps3`` given; the output sends ``x + τ ẋ``,
    :mod:`mavform.adapters.lead`): the lag is inverted, and what bounds the loop is how fast the aircraft can
    change its acceleration, the jerk J its attitude rate limits allow (the bank's, g φ̇_max near wings level,
    is the smaller: 12.0 m/s³ at PX4's 70°/s). A mode of the loop at ω whose acceleration swings through the
    box every axis can realise, a_min, needs the jerk ω a_min, so ω ≤ J / a_min (1.16 rad/s at 16 m/s:
    α = 0.58). a_min is the forward axis's above ≈ 14 m/s and shrinks with the drag, so this bound alone made
    the loop *faster* as the authority fell (α 0.71 at 20 m/s, 1.0 at 25): the start-up overshot (20 m/s seeds
    4 and 6: 1 and 2 violations, 6.2 m; 25 m/s: 849). The loop's answer to an error at the funnel's start,
    ω² ρ0, is therefore also held to :data:`AMPLITUDE_SHARE` a_min: **ω = min(J / a_min, √(1.2 a_min / ρ0))**
    (1.2: the least that leaves the 16 m/s design as it was, where the jerk binds; 1.06 rad/s, α 0.53 at
    20 m/s). On the Section 5 scenario at 16 m/s through ``px4-attitude``: 0 violations, 0.53-0.86 m after
    5 s; at the paper's 20 m/s, seeds 1-8: 0 violations, ≤ 1.16 m (docs/autopilots.md §5b);
  - **targets as mapped** (``jerk_max_mps3=None``, the design before the lead): ω τ = :data:`OMEGA_TC`: a PD
    loop around a first-order lag keeps its phase margin only while ω τ is well below 1. 0.4 (α = 0.5 at
    τ = 0.4 s) is what an offline sweep of the Section 5 scenario on the realistic airframe found best: α = 0.3 is
    too slow (2.6 m after 5 s), α ≥ 0.6 overshoots at the start (up to 2.9 m and funnel violations), α = 0.5
    gives 0 violations and 0.85-1.3 m.

The result is a scenario and a gain set like any other (the funnel is a scenario's), so the supervisor, its
published funnels and the metrics all use the same design. ``paper`` keeps the paper's design for comparison.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from mavform.frames import G_MPS2

OMEGA_TC = 0.4
RHO_INF_POSITION_PER_TC = 5.0          # m per s of attitude time constant
RHO_INF_VELOCITY_PER_TC = 10.0         # m/s per s
DECAY_ACCEL_SHARE = 0.15
AMPLITUDE_SHARE = 1.2                  # ω² ρ0 ≤ this × a_min: the led loop's amplitude bound


@dataclass(frozen=True)
class EnvelopeDesign:
    """What :func:`envelope_design` chose, for the run's record."""

    gain_scale: float                  # α: position gains × α², velocity gains × α
    position_rho_inf_m: float
    velocity_rho_inf_mps: float
    decay_per_s: float
    attitude_tc_s: float
    accel_min_mps2: float
    jerk_max_mps3: float = 0.0         # the led loop's jerk bound, ω ≤ J / a_min; 0: not led, ω τ = OMEGA_TC

    def as_dict(self) -> dict:
        return {k: float(v) for k, v in self.__dict__.items()}


def envelope_design(scn, gains_for, *, attitude_tc_s: float, accel_min_mps2: float,
                    jerk_max_mps3: float | None = None):
    """(scenario, gains, :class:`EnvelopeDesign`) for an output with attitude loops of time constant
    ``attitude_tc_s`` that realises at least ``accel_min_mps2`` on every axis (module docstring); ``gains_for``
    gives the synthesised gains of a scenario (``mavform.gains_default.default_gains``: cached).
    ``jerk_max_mps3``: the output leads its targets and its rate limits allow this jerk
    (ω = min(J / a_min, √(:data:`AMPLITUDE_SHARE` a_min / ρ0))); None:
    the targets lag by τ (ω τ = :data:`OMEGA_TC`)."""
    if not (attitude_tc_s > 0 and accel_min_mps2 > 0):
        raise ValueError(f"envelope_design: expected a time constant and an acceleration > 0, got "
                         f"{attitude_tc_s!r}, {accel_min_mps2!r}")
    if jerk_max_mps3 is not None and not jerk_max_mps3 > 0:
        raise ValueError(f"envelope_design: expected a jerk bound > 0 or None, got {jerk_max_mps3!r}")
    f = scn.funnel
    rho_p = min(max(f.position_rho_inf_m, RHO_INF_POSITION_PER_TC * attitude_tc_s), f.position_rho0_m)
    rho_v = min(max(f.velocity_rho_inf_mps, RHO_INF_VELOCITY_PER_TC * attitude_tc_s), f.velocity_rho0_mps)
    span = max(f.position_rho0_m - rho_p, 1e-6)
    decay = min(f.decay_per_s, math.sqrt(DECAY_ACCEL_SHARE * accel_min_mps2 / span))
    scn2 = replace(scn, funnel=replace(f, position_rho_inf_m=rho_p, velocity_rho_inf_mps=rho_v, decay_per_s=decay))
    gains = gains_for(scn2)
    kp = float(np.max(np.abs(gains.K1[:, :3])))
    if jerk_max_mps3 is None:
        omega = OMEGA_TC / attitude_tc_s
    else:                   # the jerk bound, and the amplitude bound on the funnel's initial error
        omega = min(jerk_max_mps3 / accel_min_mps2, math.sqrt(AMPLITUDE_SHARE * accel_min_mps2 / f.position_rho0_m))
    alpha = min(1.0, omega / math.sqrt(kp)) if kp > 0 else 1.0
    scale = np.array([alpha * alpha] * 3 + [alpha] * 3)
    gains2 = replace(gains, K1=gains.K1 * scale, K2=gains.K2 * scale,
                     source=f"{gains.source}, envelope-scaled (alpha {alpha:.3g}, not certified)")
    return scn2, gains2, EnvelopeDesign(alpha, rho_p, rho_v, decay, attitude_tc_s, accel_min_mps2,
                                        0.0 if jerk_max_mps3 is None else float(jerk_max_mps3))


# ----------------------------------------------------------------------------------------------------------
# the ideal airframe's own envelope (the command the point mass of (1)-(3) realises exactly)

#: margin kept inside the point mass's load limits and speed band when the law's command is clipped
LOAD_MARGIN_MPS2 = 0.5
SPEED_MARGIN_MPS = 0.5


class PointMassEnvelope:
    """What the ideal airframe (:mod:`mavform.plant.physics`) realises: its inputs ς = Dᵀ(u + g) inside the load
    limits and the flight-path bound (:func:`mavform.core.join._inside_envelope`, the join guidance's clip), and a
    tangential acceleration that keeps the speed inside its band over one step. The airframe clamps a command
    beyond these itself; the detector, which integrates the command, then sees the difference as a fault
    (docs/robustness.md: two false alarms of the seed sweep, a follower braked onto the 12 m/s floor). Clipped
    first, the command integrated is the one flown. Rows inside the envelope are returned bit for bit (the
    Section 5 scenario never reaches it)."""

    def __init__(self, spec, dt_s: float):
        from dataclasses import replace as _replace

        self.spec = _replace(spec, load_margin_mps2=LOAD_MARGIN_MPS2)
        self.dt = float(dt_s)
        s, m = self.spec, LOAD_MARGIN_MPS2
        self._ax = (s.ax_range_mps2[0] + m, s.ax_range_mps2[1] - m)
        self._ay = s.ay_max_mps2 - m
        self._az = (s.az_range_mps2[0] + m, s.az_range_mps2[1] - m)
        self._mu_near = s.mu_max_rad - s.mu_margin_rad
        self._v_lo = s.speed_min_mps + SPEED_MARGIN_MPS
        self._v_hi = s.speed_max_mps - SPEED_MARGIN_MPS
        # the quick test of :meth:`clip`: no row can reach a limit when ‖u + g‖ is inside every load limit, the
        # speed is far enough inside its band that one step's a_x bound is the load limit, and |μ| is below the
        # flight-path bound (each with a margin far above the rounding of the full test)
        dt = self.dt
        load = min(-self._ax[0], self._ax[1], self._ay, -self._az[0], self._az[1])
        self._w_max2 = (0.999 * load) ** 2 if load > 0 else -1.0
        self._s_lo2 = (self._v_lo + dt * (G_MPS2 - self._ax[0]) + 1e-6) ** 2
        self._s_hi = self._v_hi - dt * (self._ax[1] + G_MPS2) - 1e-6
        self._s_hi2 = self._s_hi ** 2 if self._s_hi > 0 else -1.0
        self._sin_mu2 = math.sin(max(self._mu_near - 1e-6, 0.0)) ** 2
        self._g = np.array([0.0, 0.0, G_MPS2])

    def clip(self, u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """u (N, 3) ENU clipped into the envelope at the velocities v (N, 3); (u, clipped (N,)).

        One pass over every row in the airframe axes of (3) (e_v along the velocity, e_y horizontal left,
        e_n normal), as :func:`mavform.core.join._inside_envelope` (a test checks they agree); only rows beyond
        a limit are rebuilt. Before it, a quick test (a few whole-array operations) returns ``u`` itself when no
        row can be near any limit, as in cruise."""
        if u.shape[0]:
            w = u + self._g
            s2 = np.einsum("ij,ij->i", v, v)
            if (np.einsum("ij,ij->i", w, w).max() <= self._w_max2 and s2.min() >= self._s_lo2
                    and s2.max() <= self._s_hi2 and (v[:, 2] * v[:, 2] <= self._sin_mu2 * s2).all()):
                return u, np.zeros(u.shape[0], dtype=bool)
        return self._clip(u, v)

    def _clip(self, u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`clip` without its quick test."""
        vx, vy, vz = v[:, 0], v[:, 1], v[:, 2]
        hor2 = vx * vx + vy * vy
        speed = np.sqrt(hor2 + vz * vz)
        hor = np.maximum(np.sqrt(hor2), 1e-9)
        cp, sp = vx / hor, vy / hor
        s_safe = np.maximum(speed, 1e-6)
        cm, sm = hor / s_safe, vz / s_safe
        wx, wy, wz = u[:, 0], u[:, 1], u[:, 2] + G_MPS2
        ax = (wx * cp + wy * sp) * cm + wz * sm
        ay = wy * cp - wx * sp
        az = wz * cm - (wx * cp + wy * sp) * sm
        dt = self.dt
        # the speed band over a step: v̇ = ς_x − g sin μ (eq. (3): ς = Dᵀ(u + g)), kept so that the speed ends the
        # step inside [v_min, v_max] (plus margins); already beyond: no further (never a push the law did not ask)
        g_sm = G_MPS2 * sm
        ax_lo = np.maximum(self._ax[0], np.minimum((self._v_lo - speed) / dt, 0.0) + g_sm)
        ax_hi = np.minimum(self._ax[1], np.maximum((self._v_hi - speed) / dt, 0.0) + g_sm)
        az_lo, az_hi = np.full_like(az, self._az[0]), np.full_like(az, self._az[1])
        mu = np.arctan2(vz, hor)
        g_cm = G_MPS2 * cm
        az_hi = np.where(mu >= self._mu_near, np.minimum(az_hi, g_cm), az_hi)  # no further pitch towards the bound
        az_lo = np.where(mu <= -self._mu_near, np.maximum(az_lo, g_cm), az_lo)
        out_ = (ax < ax_lo) | (ax > ax_hi) | (np.abs(ay) > self._ay) | (az < az_lo) | (az > az_hi)
        if not out_.any():
            return u, out_
        r = np.flatnonzero(out_)
        axc = np.clip(ax[r], ax_lo[r], np.maximum(ax_hi[r], ax_lo[r]))
        ayc = np.clip(ay[r], -self._ay, self._ay)
        azc = np.clip(az[r], az_lo[r], np.maximum(az_hi[r], az_lo[r]))
        cpr, spr, cmr, smr = cp[r], sp[r], cm[r], sm[r]
        out = u.copy()
        out[r, 0] = axc * cmr * cpr - ayc * spr - azc * smr * cpr
        out[r, 1] = axc * cmr * spr + ayc * cpr - azc * smr * spr
        out[r, 2] = axc * smr + azc * cmr - G_MPS2
        return out, out_


def check_leader_path(scn) -> None:
    """The leader's path inside the ideal airframe's envelope (:class:`mavform.plant.physics.Envelope`), with
    room for the followers: its speed V = √(v_h² + climb²) at least ρ_v∞ + :data:`SPEED_MARGIN_MPS` inside the
    speed band (a follower at its slot's speed must still correct a velocity error at the funnel's end, either
    way), and its flight-path angle inside the bound. Checked when the scenario flies the ideal airframe (the
    others have their own envelope: the JSBSim trim, the realistic stall speed). A :class:`ScenarioError`, one
    line, otherwise: a leader at 5 m/s (the floor is 12) flew 1305 violating samples and 4 false alarms in
    15 s; one at 60 m/s (the ceiling is 40), 1112 and 4.3 m of separation."""
    from mavform.errors import ScenarioError
    from mavform.plant.physics import Envelope

    if scn.control.airframe != "ideal":
        return
    env, lead = Envelope(), scn.leader
    climb = 0.0 if lead.kind == "circle" else float(lead.climb_mps)
    speed = math.hypot(float(lead.speed_mps), climb)
    room = float(scn.funnel.velocity_rho_inf_mps) + SPEED_MARGIN_MPS
    lo, hi = env.speed_min_mps + room, env.speed_max_mps - room
    if not lo <= speed <= hi:
        raise ScenarioError(f"leader.speed_mps: {float(lead.speed_mps):g} m/s ({speed:.1f} m/s with the climb) is "
                            f"outside {lo:g} … {hi:g} m/s: the ideal airframe flies {env.speed_min_mps:g} … "
                            f"{env.speed_max_mps:g} m/s, and the followers need {room:g} m/s on either side "
                            f"(funnel.velocity_rho_inf_mps + {SPEED_MARGIN_MPS:g}) to correct their errors")
    gamma = math.degrees(math.atan2(abs(climb), float(lead.speed_mps)))
    if gamma > math.degrees(env.mu_max_rad) - 10.0:
        raise ScenarioError(f"leader.climb_mps: a flight-path angle of {gamma:.0f}°, beyond the ideal airframe's "
                            f"{math.degrees(env.mu_max_rad):.0f}° less 10°")
