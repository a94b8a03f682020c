"""Lag compensation of the attitude loops: the sender leads its roll and pitch targets. Pure; time is ``t_ms``.

Both autopilots close roll and pitch as first-order loops of time constant τ (PX4 ``FW_R_TC``/``FW_P_TC``,
0.4 s; :class:`mavform.plant.airframe.PointMassAirframe` flies the same): the angle flown is the target low-pass
filtered, ``τ ẋ + x = x_sent``. The law's acceleration is then realised τ late, and a PD loop around that lag
keeps its phase only while ω τ stays well below 1 (the envelope design slowed the loop to ω τ = 0.4 for it).
Sending ``x_sent = x + τ ẋ`` instead inverts the lag: the angle flown is the angle the mapping asked for.

* roll: ``φ_sent = φ + τ_φ φ̇``;
* pitch: :func:`~mavform.adapters.attitude.accel_to_attitude` already leads the flight-path part of
  ``θ = γ + α cos φ + τ_θ γ̇`` analytically (``τ_θ γ̇``), so only the angle-of-attack part is led here:
  ``θ_sent = θ + τ_θ d(α cos φ)/dt``;
* ẋ is the backward difference of successive targets of the same follower (the law's command is a continuous
  function of the sampled state, so the difference is smooth); a first call, or a gap longer than
  :data:`GAP_S`, leads nothing;
* ẋ is bounded by the loop's rate limit (``FW_R_RMAX``/``FW_P_RMAX``): the loop cannot follow a faster target,
  and a bigger lead would only be flown late. The sent angle is then clipped into the bank and pitch limits
  again (the loops clip there too); this clip is not a saturation of the law's command, which was realisable
  as mapped, so it raises no flag.

``AttitudeProfile(attitude_lead=False)`` sends the targets as mapped (the design before the lead).
"""

from __future__ import annotations

import numpy as np

from mavform.adapters.attitude import AttitudeCommand, AttitudeProfile

#: a longer gap between two targets of a follower restarts its difference (no lead on the first target after)
GAP_S = 0.1


class AttitudeLead:
    """Per-follower state of the lead (module docstring): the last roll and α cos φ targets and their time."""

    def __init__(self, n: int):
        self.prev = np.zeros((n, 2))
        self.last_ms = np.full(n, -1, dtype=np.int64)

    def apply(self, cmd: AttitudeCommand, sel: np.ndarray, t_ms: int, profile: AttitudeProfile
              ) -> tuple[np.ndarray, np.ndarray]:
        """(roll, pitch) to send, (n,): ``cmd``'s, led for the rows ``sel`` (whose state is updated)."""
        if not profile.attitude_lead or not sel.size:
            return cmd.roll, cmd.pitch
        p = profile
        roll_sel = cmd.roll[sel]
        x = np.column_stack([roll_sel, cmd.alpha[sel] * np.cos(roll_sel)])
        last = self.last_ms[sel]
        dt = (t_ms - last) / 1000.0
        fresh = (last < 0) | (dt <= 0.0) | (dt > GAP_S)
        rate = (x - self.prev[sel]) / np.where(fresh, 1.0, dt)[:, None]
        rate = np.where(fresh[:, None], 0.0, rate)
        rate[:, 0] = np.clip(rate[:, 0], -p.roll_rate_max_radps, p.roll_rate_max_radps)
        rate[:, 1] = np.clip(rate[:, 1], -p.pitch_rate_max_radps, p.pitch_rate_max_radps)
        self.prev[sel] = x
        self.last_ms[sel] = t_ms
        roll, pitch = cmd.roll.copy(), cmd.pitch.copy()
        roll[sel] = np.clip(roll_sel + p.roll_lead_s * rate[:, 0], -p.bank_limit_rad, p.bank_limit_rad)
        pitch[sel] = np.clip(cmd.pitch[sel] + p.pitch_lead_s * rate[:, 1], p.pitch_min_rad, p.pitch_max_rad)
        return roll, pitch
