"""The sender's own total-energy loop for the attitude outputs. Pure; time comes in as ``t_ms``.

With SET_ATTITUDE_TARGET setting pitch and throttle, both autopilots bypass their energy controllers (PX4: the
attitude setpoint goes straight to ``FixedwingAttitudeControl``, TECS/NPFG do not run in offboard attitude
control; ArduPlane: ``ModeGuided::update`` uses ``forced_throttle`` instead of ``calc_throttle()``, i.e.
TECS). So speed and height — the total specific energy ``E = V_a²/2 + g h`` — are the sender's job.

The mapping (:func:`mavform.adapters.attitude.accel_to_attitude`) feeds the energy rate forward: the throttle
that makes ``Ė = V_a f_t``. What it cannot know (a drag polar that is only an estimate, a thrust loss, the
wind) shows as an energy error. This loop integrates the reference ``E_ref`` with the realised command's rate,
``E_ref ← E_ref + V_a f_t dt``, compares it with the measured E and adds a proportional throttle correction
``Δthrottle = k_E (E_ref − E) / (V_a g T/W)`` (``k_E`` in 1/s: the rate at which an energy error is
removed). The error is bounded (``error_max_jpkg``; ``E_ref`` is pulled back with it, so nothing winds up
while the throttle saturates), and a gap in the ticks longer than ``gap_s`` restarts the reference at the
measurement.
"""

from __future__ import annotations

import numpy as np

from mavform.frames import G_MPS2


class EnergyLoop:
    """Per-follower energy reference and throttle correction (module docstring); arrays (n,)."""

    def __init__(self, n: int, gain_per_s: float = 0.5, error_max_jpkg: float = 40.0, gap_s: float = 0.5):
        self.gain_per_s, self.gap_s = float(gain_per_s), float(gap_s)
        self.error_max_jpkg = float(error_max_jpkg)
        self.e_ref = np.full(n, np.nan)
        self.last_ms = np.full(n, -1, dtype=np.int64)
        self.last_rate = np.zeros(n)

    def correction(self, rows: np.ndarray, t_ms: int, airspeed: np.ndarray, height_m: np.ndarray,
                   energy_rate: np.ndarray, thrust_to_weight: float) -> np.ndarray:
        """Δthrottle for ``rows`` (k,) at ``t_ms``; ``airspeed``, ``height_m`` (up) measured, ``energy_rate``
        the realised command's V_a f_t (all (k,)). Updates the references of those rows."""
        e = 0.5 * airspeed * airspeed + G_MPS2 * height_m
        last = self.last_ms[rows]
        dt = (t_ms - last) / 1000.0
        fresh = (last < 0) | (dt > self.gap_s) | (dt < 0) | ~np.isfinite(self.e_ref[rows])
        ref = np.where(fresh, e, self.e_ref[rows] + self.last_rate[rows] * np.clip(dt, 0.0, self.gap_s))
        err = np.clip(ref - e, -self.error_max_jpkg, self.error_max_jpkg)
        self.e_ref[rows] = e + err
        self.last_ms[rows] = t_ms
        self.last_rate[rows] = energy_rate
        return self.gain_per_s * err / (np.maximum(airspeed, 1.0) * G_MPS2 * thrust_to_weight)
