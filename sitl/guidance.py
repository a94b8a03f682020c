"""A SITL vehicle's own guidance in POSCTL, LOITER and MISSION: the command u (ENU, m/s²) it flies when it is not
flying offboard setpoints; pure.

* MISSION (leader): :func:`~mavform.plant.trajectory.tracking_accel` of the scenario's reference at the flight
  time τ. Resumed after another mode (a GCS's LOITER, then MISSION again), the mission goes on from the point of
  the path where the mission asks the least of the vehicle (near it, flown its way), as an autopilot resumes a
  mission from where it is, not from where the reference has got to meanwhile (:meth:`Guidance.resume_mission`):
  that point was hundreds of metres away and the PD asked up to 58 m/s², which no follower can follow; and the
  correction toward the path is limited (:data:`MISSION_CORRECTION_MAX_MPS2`), as an autopilot's bank limit
  limits its return to a path.
* POSCTL: straight and level. At mode entry the horizontal velocity direction, the speed and the altitude are
  latched; a velocity loop holds the first two, an altitude loop the third.
* LOITER: a counter-clockwise circle of radius NAV_LOITER_RAD through the point of mode entry (its centre is to
  the left of the velocity at entry): centripetal acceleration plus a radial correction and the velocity loop.
* RTL: the same circle about home (:data:`HOME_ENU`, the local origin) at the altitude of entry; from afar the
  radial correction (at most half the speed) brings the vehicle in on a spiral.

Gains (documented in docs/sitl.md): a horizontal velocity loop K_VEL_PER_S, an altitude loop (K_ALT_PER_S2,
K_VZ_PER_S: ω_n ≈ 0.45 rad/s, ζ ≈ 0.9) and a loiter radial loop K_RADIAL_PER_S.
"""

from __future__ import annotations

import math

import numpy as np

from mavform.plant.trajectory import TRACK_KD_PER_S, TRACK_KP_PER_S2, Reference, tracking_accel
from sitl.autopilot import Mode

K_VEL_PER_S = 0.5               # horizontal velocity loop
K_ALT_PER_S2 = 0.2              # altitude loop (ω_n ≈ 0.45 rad/s, ζ ≈ 0.9 with K_VZ)
K_VZ_PER_S = 0.8
K_RADIAL_PER_S = 0.3            # loiter: radial error -> radial velocity
HOME_ENU = (0.0, 0.0)           # RTL: home, the local frame's origin (HOME_POSITION)
MISSION_RESUME_GRID_S = 0.05    # resume: the reference searched every 0.05 s (1 m at 20 m/s)
#: MISSION's correction toward the reference (kp Δp + kd Δv) is limited to this: on the path it is ~0 (the
#: paper's leader never reaches it: reproduce and demo agree bit for bit), from 40 m off (a resumed mission)
#: the PD alone asked 40 m/s², no aircraft's bank and no follower can follow that
MISSION_CORRECTION_MAX_MPS2 = 4.0


class Guidance:
    """The latched state of POSCTL / LOITER and the mission reference of one vehicle."""

    def __init__(self, reference: Reference):
        self.reference = reference
        self.latch_pending = True          # latch at the next command (mode entry, arming, new loiter radius)
        self.hold_velocity = (0.0, 0.0)
        self.hold_speed = 0.0
        self.hold_alt = 0.0
        self.loiter_centre = (0.0, 0.0)
        self.mission_offset_s = 0.0        # the reference is flown at τ − offset (0 until a mission is resumed)
        self._resume_pending = False

    def resume_mission(self) -> None:
        """The next MISSION command continues from the reference point nearest the vehicle (not at arming: a
        fresh mission starts at its beginning, as the paper's leader does)."""
        self._resume_pending = True

    def _resume(self, flight_time_s: float, position: np.ndarray, velocity: np.ndarray) -> None:
        """Choose the offset: the reference time in [0, τ + one period] (grid MISSION_RESUME_GRID_S) at which the
        mission's command (:func:`tracking_accel`: a_ref + kp Δp + kd Δv) is smallest from the vehicle's state —
        a point near it and flown the way it flies (the nearest point alone can be flown the other way: 45 m/s²);
        the reference's time goes on from there."""
        self._resume_pending = False
        ref = self.reference
        period = 2.0 * math.pi * ref.radius_m / ref.speed_mps if ref.kind != "line" else 0.0
        times = np.arange(0.0, flight_time_s - self.mission_offset_s + period + MISSION_RESUME_GRID_S,
                          MISSION_RESUME_GRID_S)
        p, v, a = ref.states(times)
        demand = a + TRACK_KP_PER_S2 * (p - position[None, :]) + TRACK_KD_PER_S * (v - velocity[None, :])
        best = float(times[int(np.argmin(np.einsum("ij,ij->i", demand, demand)))])
        self.mission_offset_s = flight_time_s - best

    def relatch(self) -> None:
        """Latch the hold / loiter targets again from the state of the next command."""
        self.latch_pending = True

    def command(self, mode: Mode, flight_time_s: float, position: np.ndarray, velocity: np.ndarray,
                loiter_radius_m: float, centre=None, alt_m=None) -> np.ndarray:
        """The command u (ENU, m/s², shape (3,)) in ``mode`` (not OFFBOARD: there it is the fallback before any
        setpoint, as POSCTL) from the state of the current sample (ENU position, m, and velocity, m/s).
        ``centre`` (x, y) and ``alt_m``, when given, replace the latched loiter centre and altitude (ArduPlane's
        guided point)."""
        if mode is Mode.MISSION:
            if self._resume_pending:
                self._resume(flight_time_s, position, velocity)
            t_ref = flight_time_s - self.mission_offset_s
            u = tracking_accel(self.reference, t_ref, position, velocity)
            a_ref = self.reference.at(t_ref)[2]
            correction = u - a_ref
            size = float(np.linalg.norm(correction))
            if size > MISSION_CORRECTION_MAX_MPS2:      # far off the path: back on it as an autopilot would
                u = a_ref + correction * (MISSION_CORRECTION_MAX_MPS2 / size)
            return u
        px, py, pz = position.tolist()
        vx, vy, vz = velocity.tolist()
        if self.latch_pending:
            self.latch_pending = False
            speed_h = math.hypot(vx, vy) or 1.0
            self.hold_speed = math.sqrt(vx * vx + vy * vy + vz * vz)
            self.hold_velocity = (self.hold_speed * vx / speed_h, self.hold_speed * vy / speed_h)
            self.hold_alt = pz
            radius = loiter_radius_m
            self.loiter_centre = (px - radius * vy / speed_h, py + radius * vx / speed_h)   # left: CCW
        if centre is not None:
            self.loiter_centre = tuple(centre)
        if alt_m is not None:
            self.hold_alt = alt_m
        uz = K_ALT_PER_S2 * (self.hold_alt - pz) - K_VZ_PER_S * vz
        if mode is Mode.LOITER or mode is Mode.RTL:
            radius = loiter_radius_m
            cx, cy = HOME_ENU if mode is Mode.RTL else self.loiter_centre
            rx, ry = px - cx, py - cy
            dist = math.hypot(rx, ry) or 1e-6
            ex, ey = rx / dist, ry / dist
            speed = self.hold_speed
            radial = max(-0.5 * speed, min(0.5 * speed, -K_RADIAL_PER_S * (dist - radius)))
            vdx, vdy = -ey * speed + radial * ex, ex * speed + radial * ey
            centripetal = speed * speed / max(dist, radius)
            ux = -centripetal * ex + K_VEL_PER_S * (vdx - vx)
            uy = -centripetal * ey + K_VEL_PER_S * (vdy - vy)
        else:   # POSCTL, and OFFBOARD's fallback before any setpoint
            ux = K_VEL_PER_S * (self.hold_velocity[0] - vx)
            uy = K_VEL_PER_S * (self.hold_velocity[1] - vy)
        return np.array([ux, uy, uz])
