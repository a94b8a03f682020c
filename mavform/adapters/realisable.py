"""What an output can realise, in the control law's frame: the envelope :class:`~mavform.core.formation.
FormationCore` clips its command into (issue 11: "the control law knows what the output can realise"). Pure.

The law works in ENU (the paper's frame); :func:`~mavform.adapters.attitude.accel_bounds` and
:func:`~mavform.adapters.attitude.clip_accel` in NED. :class:`Realisable` converts, so that the core calls one
method, ``clip(u_enu, velocity_enu) -> (u_enu, saturated)``, and never imports the adapters' mapping itself.
The command the core then integrates in its detector and observer is the clipped one — the one the output can
fly — so a command beyond the envelope is a reported saturation, not a fault.
"""

from __future__ import annotations

import numpy as np

from mavform.adapters.attitude import AttitudeProfile, accel_bounds, clip_accel
from mavform.core.join import JoinSpec
from mavform.frames import G_MPS2, enu_to_ned, ned_to_enu


#: the share of the excess thrust a join may spend climbing (the rest is for its speed)
JOIN_CLIMB_SHARE = 0.5


class Realisable:
    """The per-axis box of accelerations an attitude output (``profile``) can realise at each follower's flight
    path, less ``margin_mps2`` (room for the energy loop and the wind)."""

    def __init__(self, profile: AttitudeProfile = AttitudeProfile(), margin_mps2: float = 0.5, *,
                 label: str = "the airframe's profile"):
        self.profile, self.margin_mps2 = profile, float(margin_mps2)
        self.label = label               # what the profile is of, for the errors (the machine names it)

    def clip(self, u_enu: np.ndarray, velocity_enu: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """u (n, 3) ENU clipped into the box at the velocities (n, 3) ENU; (clipped u, saturated (n,))."""
        clipped, sat = clip_accel(enu_to_ned(u_enu), enu_to_ned(velocity_enu), self.bounds(velocity_enu),
                                  margin_mps2=self.margin_mps2)
        return ned_to_enu(clipped), sat

    def bounds(self, velocity_enu: np.ndarray):
        """The box (:class:`~mavform.adapters.attitude.AccelBounds`) at the velocities (n, 3) ENU."""
        return accel_bounds(enu_to_ned(velocity_enu), self.profile)

    def design(self, scn, gains_for=None, speed_mps: float | None = None):
        """The envelope-derived law and funnel (:func:`mavform.core.envelope.envelope_design`) for this output:
        τ and the jerk bound of :meth:`lag`, a_min = the smallest of the lateral, upward and forward bounds
        in level flight at ``speed_mps`` (default: the scenario's leader speed). (Braking is left out: a small
        airframe without airbrakes decelerates at ≈ 1 m/s², and the funnel never asks for it alone.)"""
        from mavform.core.envelope import envelope_design

        if gains_for is None:
            from mavform.gains_default import default_gains as gains_for
        speed = scn.leader.speed_mps if speed_mps is None else speed_mps
        b = self.bounds(np.array([[speed, 0.0, 0.0]]))
        a_min = float(min(b.lateral_max[0], b.normal_max[0], b.tangential_max[0]))
        if not a_min > 0:            # beyond its top speed (no forward acceleration left), or below its stall
            from mavform.errors import ScenarioError

            raise ScenarioError(
                f"leader.speed_mps: at {speed:g} m/s in level flight, {self.label} has no acceleration left "
                f"(lateral {b.lateral_max[0]:.1f}, upward {b.normal_max[0]:.1f}, forward "
                f"{b.tangential_max[0]:.1f} m/s²): no formation can be flown there; a leader speed inside that "
                f"envelope (docs/autopilots.md, docs/jsbsim.md)")
        tc, jerk = self.lag(speed)
        return envelope_design(scn, gains_for, attitude_tc_s=tc, accel_min_mps2=a_min, jerk_max_mps3=jerk)

    def join_limits(self, speed_mps: float) -> dict:
        """What the join guidance (:class:`mavform.core.join.JoinSpec`) may ask of the output's airframe, for a
        formation flown at ``speed_mps``: ``speed_min_mps`` the stall speed at the bank limit's load factor
        1/cos φ_max (a join turns at up to the bank limit); ``speed_max_mps`` the level top speed, where full
        throttle meets the drag, at most the ideal airframe's 40 m/s (the profiles' thrust is measured at cruise);
        ``climb_ratio`` tan γ with sin γ = :data:`JOIN_CLIMB_SHARE` of the excess thrust (T − D)/W at
        ``speed_mps`` (the rest is left for the speed), at most the ideal airframe's 0.5; descents keep the
        ideal's 0.5. The realistic Skywalker at 20 m/s: 9.6 … 31.8 m/s, 0.47; the JSBSim Cub at 25 m/s: 19.6 …
        40 m/s, 0.03. The ideal airframe's band (12 … 40 m/s, a join slowed to 15 m/s) was under the Cub's
        16.4 m/s stall, and its 26.6° climb, 12 m/s for a follower 25 m low, held the Cub's nose up at full
        throttle near its stall for half a minute."""
        p, ideal = self.profile, JoinSpec()              # the ideal airframe's: 40 m/s at most, a 26.6° climb
        low = float(p.stall_speed_mps(1.0 / np.cos(p.bank_limit_rad)))
        grid = np.linspace(low, ideal.speed_max_mps, 361)
        level = p.throttle_max * p.thrust_to_weight >= p.drag_over_weight(grid, 1.0)
        excess = p.throttle_max * p.thrust_to_weight - float(p.drag_over_weight(float(speed_mps), 1.0))
        sin_climb = min(max(JOIN_CLIMB_SHARE * excess, 0.0), 0.99)
        return {"speed_min_mps": low, "speed_max_mps": float(grid[level].max()) if level.any() else low,
                "climb_ratio": min(float(sin_climb / np.sqrt(1.0 - sin_climb * sin_climb)), ideal.climb_ratio),
                "descent_ratio": ideal.climb_ratio}

    def lag(self, speed_mps: float) -> tuple[float, float | None]:
        """(τ, jerk bound or None) of the output for :meth:`design`: the profile's attitude time constant, and,
        with the profile's ``attitude_lead``, the jerk bound of :meth:`jerk_max` at that speed (the led loop)."""
        p = self.profile
        return p.pitch_lead_s, (self.jerk_max(speed_mps) if p.attitude_lead else None)

    def jerk_max(self, speed_mps: float) -> float:
        """The smallest rate of change of acceleration the attitude loops' rate limits allow in level flight at
        ``speed_mps``, m/s³: lateral g φ̇_max (a = g tan φ, near wings level) and normal (C_Lα q̄ / (W/S)) g θ̇_max
        (the lift's slope in angle of attack); the lateral one binds by far (12.0 against ≈ 250 m/s³ at
        16 m/s on the realistic airframe)."""
        p = self.profile
        qbar = 0.5 * p.air_density_kgpm3 * speed_mps * speed_mps
        normal = p.cl_alpha_per_rad * qbar / p.wing_loading_npm2 * G_MPS2 * p.pitch_rate_max_radps
        return float(min(G_MPS2 * p.roll_rate_max_radps, normal))


#: ArduPlane's TECS defaults that bound what the ``ardupilot-slew`` targets can realise (``AP_TECS.cpp``; SINK_MIN
#: as the SITL plane is tuned, docs/autopilots.md §3): climb m/s, sink at idle m/s, vertical acceleration m/s²
TECS_CLIMB_MAX_MPS = 5.0
TECS_SINK_MIN_MPS = 6.0
TECS_VERT_ACC_MPS2 = 7.0
#: the slew path's time constant for the envelope design, s: targets a few times a second, a P heading loop,
#: TECS. Chosen on the Section 5 scenario through ``ardupilot-slew`` (40 s, lockstep, seeds 0 / 1, funnel
#: violations; docs/autopilots.md §5b): 0.6 s 2 / 3, 0.8 s – / 2, 1.0 s 1 / 2, 1.2 s 0 / 0 (a 6 m funnel end);
#: seeds 2 / 3 are not held at any of them (UAV 3's sine fault, 74-546 violations)
SLEW_TC_S = 1.2


class SlewRealisable(Realisable):
    """What ``ardupilot-slew`` (heading, airspeed and altitude targets to ArduPlane GUIDED) can realise: the
    attitude box of :class:`Realisable`, narrowed on the two axes ArduPlane's TECS flies.

    * along the path: the airspeed demand moves at most at the energy-rate share TECS gives it,
      ``0.5·CLMB_MAX·g/V`` up and ``0.5·SINK_MIN·g/V`` down (``AP_TECS::_update_speed_demand``; +1.5 / −1.8 m/s²
      at 16 m/s), which is what the speed target's slew can ask;
    * normal to it: the flight path turns at most at ``VERT_ACC`` (the pitch demand's rate limit, V γ̇).

    The heading keeps the bank limit (``atan(param3/g)`` ≤ ``ROLL_LIMIT_DEG``). The loop then has to be slow:
    the tangential bound is the smallest by far (the design's a_min), and the targets reach the airframe at most
    5 times a second per axis, through a P heading loop and a 5 s TECS, with no lead (:data:`SLEW_TC_S`)."""

    def bounds(self, velocity_enu: np.ndarray):
        """The attitude box at the velocities (n, 3) ENU, its tangential and normal bounds narrowed to TECS's."""
        b = super().bounds(velocity_enu)
        speed = np.maximum(np.linalg.norm(np.asarray(velocity_enu, dtype=float), axis=1), 1.0)
        up = 0.5 * TECS_CLIMB_MAX_MPS * G_MPS2 / speed
        down = 0.5 * TECS_SINK_MIN_MPS * G_MPS2 / speed
        return type(b)(b.lateral_max, np.maximum(b.normal_min, -TECS_VERT_ACC_MPS2),
                       np.minimum(b.normal_max, TECS_VERT_ACC_MPS2), np.maximum(b.tangential_min, -down),
                       np.minimum(b.tangential_max, up))

    def compensable(self, f_hat_enu: np.ndarray, velocity_enu: np.ndarray) -> np.ndarray:
        """The part of the fault estimate the law compensates through this output: its horizontal component
        across the path (the heading's bank). Along the path and vertically ArduPlane's TECS flies the speed and
        height references of :class:`~mavform.adapters.ardupilot_slew.ArdupilotSlewAdapter` and rejects f + d
        there itself (its energy feedback and integrator); the law's −f̂ on those axes would move the references
        TECS holds the aircraft to, a second compensation. Measured on the Section 5 scenario (seed 1, 40 s,
        docs/autopilots.md §5b): compensating every axis 222 funnel violations (seed 2: 500, two aircraft 2.0 m
        apart), none 96, across the path only 0."""
        v = np.asarray(velocity_enu, dtype=float)
        hor = np.maximum(np.hypot(v[:, 0], v[:, 1]), 1e-9)
        y = np.column_stack([-v[:, 1] / hor, v[:, 0] / hor, np.zeros(len(v))])
        return np.einsum("ij,ij->i", f_hat_enu, y)[:, None] * y

    def lag(self, speed_mps: float) -> tuple[float, None]:
        """Targets as mapped (no lead, ω τ = :data:`~mavform.core.envelope.OMEGA_TC`) with τ =
        :data:`SLEW_TC_S`; :meth:`Realisable.design` then sizes the loop with this output's box."""
        return SLEW_TC_S, None
