"""A realistic fixed-wing airframe beside the ideal point mass of :mod:`mavform.plant.physics` (issue 11, part 3).

Pure (no clock, no I/O), vectorised over ``n`` vehicles. Everything here is NED (x north, y east, z down), SI
units, angles in radians; the wind is the air mass's velocity (m/s, NED), not the paper's acceleration d.

The interface every airframe model implements (this point mass with attitude loops, and a JSBSim airframe) is
the :class:`Airframe` protocol below: attitude and throttle in, NED position/velocity, attitude, airspeed and
event counters out, plus one fault hook. The SITL vehicle and the offline loop call only these members.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class Airframe(Protocol):
    """What the SITL and the offline loop need from an airframe model; vectorised over ``n`` vehicles.

    Inputs (per step, arrays of shape (n,) unless said):

    * ``roll_cmd`` — commanded bank angle φ_c, rad, right wing down positive (the autopilot's attitude target);
    * ``pitch_cmd`` — commanded pitch angle θ_c, rad, nose up positive;
    * ``throttle`` — 0..1, the fraction of the maximum thrust;
    * ``dt`` — the step, s (the caller's fixed step; the model may sub-step internally);
    * ``wind_ned`` — (n, 3), the air mass's velocity, m/s, NED.

    The model applies its own limits (bank, pitch, rate, throttle) to the commands; it never raises on a
    command outside them, it clamps it (and counts what must never happen: stalls and over-banks).

    Outputs: ``position_ned``, ``velocity_ned`` (n, 3) — inertial (ground) position from the origin and
    velocity, m, m/s, NED; ``roll``, ``pitch``, ``yaw`` (n,) — Euler angles of the body (ZYX, rad; yaw from
    north toward east in (−π, π]); ``airspeed`` (n,) — true airspeed, m/s; ``throttle`` (n,) — the throttle in
    force after limits, 0..1.

    Counters (n,) ints, monotone, never reset by the model: ``stall_events`` — entries into a stall (airspeed
    below the stall speed at the current load factor, or angle of attack above the stall angle);
    ``overbank_events`` — entries into a bank beyond the airframe's structural / autopilot bank limit plus a
    margin (the commands are clamped, so this only happens through faults or gusts).

    Faults (:meth:`set_faults`, arrays (n,), taking effect at the next step; the names say the convention):
    ``thrust_loss`` ∈ [0, 1], 0 healthy — the fraction of the thrust lost (thrust = (1 − thrust_loss) ·
    throttle · T_max); ``roll_effectiveness`` / ``pitch_effectiveness`` ∈ [0, 1], **1 healthy** — loss of
    effectiveness of the attitude loops: the achieved attitude rate is the effectiveness times the healthy
    loop's (a slower loop, not a biased one; 0 freezes the axis). The paper's additive acceleration fault u_a (4)
    stays with the caller: it is an acceleration, add it with ``extra_accel_ned``
    where the model offers it (:class:`PointMassAirframe.step`), or as a force in JSBSim.
    """

    @property
    def n(self) -> int: ...

    def step(self, roll_cmd: np.ndarray, pitch_cmd: np.ndarray, throttle: np.ndarray, dt: float,
             wind_ned: np.ndarray) -> None: ...

    @property
    def position_ned(self) -> np.ndarray: ...

    @property
    def velocity_ned(self) -> np.ndarray: ...

    @property
    def roll(self) -> np.ndarray: ...

    @property
    def pitch(self) -> np.ndarray: ...

    @property
    def yaw(self) -> np.ndarray: ...

    @property
    def airspeed(self) -> np.ndarray: ...

    @property
    def throttle(self) -> np.ndarray: ...

    @property
    def stall_events(self) -> np.ndarray: ...

    @property
    def overbank_events(self) -> np.ndarray: ...

    def set_faults(self, thrust_loss: np.ndarray, roll_effectiveness: np.ndarray,
                   pitch_effectiveness: np.ndarray) -> None: ...
