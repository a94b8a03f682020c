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
from mavform.frames import G_MPS2, enu_to_ned, ned_to_enu


class Realisable:
    """The per-axis box of accelerations an attitude output (``profile``) can realise at each follower's flight
    path, less ``margin_mps2`` (room for the energy loop and the wind)."""

    def __init__(self, profile: AttitudeProfile = AttitudeProfile(), margin_mps2: float = 0.5):
        self.profile, self.margin_mps2 = profile, float(margin_mps2)

    def clip(self, u_enu: np.ndarray, velocity_enu: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """u (n, 3) ENU clipped into the box at the velocities (n, 3) ENU; (clipped u, saturated (n,))."""
        v_ned = enu_to_ned(velocity_enu)
        bounds = accel_bounds(v_ned, self.profile)
        clipped, sat = clip_accel(enu_to_ned(u_enu), v_ned, bounds, margin_mps2=self.margin_mps2)
        return ned_to_enu(clipped), sat

    def bounds(self, velocity_enu: np.ndarray):
        """The box (:class:`~mavform.adapters.attitude.AccelBounds`) at the velocities (n, 3) ENU."""
        return accel_bounds(enu_to_ned(velocity_enu), self.profile)

    def design(self, scn, gains_for=None, speed_mps: float | None = None):
        """The envelope-derived law and funnel (:func:`mavform.core.envelope.envelope_design`) for this output:
        τ = the profile's attitude time constant, a_min = the smallest of the lateral, upward and forward bounds
        in level flight at ``speed_mps`` (default: the scenario's leader speed). (Braking is left out: a small
        airframe without airbrakes decelerates at ≈ 1 m/s², and the funnel never asks for it alone.) With the
        profile's ``attitude_lead``, the jerk bound of :meth:`jerk_max` at that speed sizes the loop."""
        from mavform.core.envelope import envelope_design

        if gains_for is None:
            from mavform.gains_default import default_gains as gains_for
        speed = scn.leader.speed_mps if speed_mps is None else speed_mps
        b = self.bounds(np.array([[speed, 0.0, 0.0]]))
        a_min = float(min(b.lateral_max[0], b.normal_max[0], b.tangential_max[0]))
        jerk = self.jerk_max(speed) if self.profile.attitude_lead else None
        return envelope_design(scn, gains_for, attitude_tc_s=self.profile.pitch_lead_s, accel_min_mps2=a_min,
                               jerk_max_mps3=jerk)

    def jerk_max(self, speed_mps: float) -> float:
        """The smallest rate of change of acceleration the attitude loops' rate limits allow in level flight at
        ``speed_mps``, m/s³: lateral g φ̇_max (a = g tan φ, near wings level) and normal (C_Lα q̄ / (W/S)) g θ̇_max
        (the lift's slope in angle of attack); the lateral one binds by far (12.0 against ≈ 250 m/s³ at
        16 m/s on the realistic airframe)."""
        p = self.profile
        qbar = 0.5 * p.air_density_kgpm3 * speed_mps * speed_mps
        normal = p.cl_alpha_per_rad * qbar / p.wing_loading_npm2 * G_MPS2 * p.pitch_rate_max_radps
        return float(min(G_MPS2 * p.roll_rate_max_radps, normal))
