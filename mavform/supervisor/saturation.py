"""A follower the law cannot hold: its command at the limit and it out of its funnel, tick after tick. Pure; used
by :class:`~mavform.supervisor.run.RunPhase`.

The scheme compensates a fault with its estimate f̂ inside the command limit ‖u‖ ≤ u_max (``limits.command_mps2``).
A fault larger than that limit less what the leader's path and the wind need (:mod:`mavform.authority` says so
before the flight for the scheduled faults) leaves the follower's command saturated and the follower drifting out
of its funnel, and the graph then drags its neighbours after it: a 60 m/s² fault on UAV 2 of Section 5 took UAVs
1, 3 and 4 to 112-280 m of error in 10 s. Such a follower leaves the formation, as one the echoes find clamped
below that need does (:mod:`mavform.supervisor.echoes`): out of the graph, held (LOITER), one CRITICAL
STATUSTEXT; it rejoins through the join when the operator switches it back to OFFBOARD.

The rule needs, for a follower whose fault is detected, both within one stretch of saturation: the command at
the limit for :data:`BEYOND_OUT_S` without a break, and the follower out of its funnel in that stretch (a
violation: :class:`~mavform.core.ppc.Funnels` then reopens the funnel around the error, so "out" is the violation,
not the bound after it). A saturated command alone is a transient (a start far inside a wide funnel, a step fault
being compensated); a follower out of its funnel with authority to spare is the law converging again; without a
detected fault it is no fault beyond authority (the law flown through an airframe it does not suit, `--output
accel` on attitude loops, is said by the vehicles and the echoes). A run with no funnel violation never meets it.
"""

from __future__ import annotations

import numpy as np

from mavform.link.codec import mavlink

#: how long a follower must be saturated and out of its funnel, without a break, to be taken out, s. Short: its
#: neighbours follow it out of their own funnels within ≈ 0.5 s (the 60 m/s² fault above).
BEYOND_OUT_S = 0.2


class SaturationWatch:
    """Per follower, how long (in ticks) its command has been at the limit, and whether it left its funnel since."""

    def __init__(self, n: int, dt_s: float):
        self.ticks = np.zeros(n, dtype=np.int64)
        self.violated = np.zeros(n, dtype=bool)
        self.needed = max(1, int(round(BEYOND_OUT_S / dt_s)))
        self._violations_seen = 0

    def update(self, m, res, active: np.ndarray) -> list[int]:
        """One tick's result ``res`` (:class:`~mavform.core.formation.TickResult`) for the followers flying in the
        formation (``active``, (n,) bool): the rows to take out now (each announced on ``m``'s GCS link)."""
        violations = m.core.funnels.violations
        new = violations[self._violations_seen:]
        self._violations_seen = len(violations)
        if not res.saturated.any() and not self.ticks.any():
            return []
        saturated = res.saturated & active & m.core.detector.detected
        self.ticks = np.where(saturated, self.ticks + 1, 0)
        self.violated &= saturated
        for _, i, _, _ in new:
            self.violated[i] |= saturated[i]
        rows = np.flatnonzero((self.ticks >= self.needed) & self.violated).tolist()
        for i in rows:
            self.ticks[i], self.violated[i] = 0, False
            need = float(np.linalg.norm(m.table.accel_enu[0])) + float(m.scn.disturbance.d_bar_mps2)
            f_hat = float(np.linalg.norm(res.f_hat[i]))
            m.event(mavlink.MAV_SEVERITY_CRITICAL,
                    f"UAV {i + 1}: its command at the {m.scn.command_limit_mps2:g} m/s² limit for "
                    f"{self.ticks_s(m):g} s and out of its funnel (fault estimate {f_hat:.1f} m/s²; the leader's "
                    f"path and the wind need {need:.1f} m/s² besides): beyond its control authority, out of the "
                    f"formation, holding (LOITER); switch it back to OFFBOARD to rejoin")
        return rows

    def ticks_s(self, m) -> float:
        return round(self.needed * m.scn.dt_s, 3)
