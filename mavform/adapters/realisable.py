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
from mavform.frames import enu_to_ned, ned_to_enu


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
