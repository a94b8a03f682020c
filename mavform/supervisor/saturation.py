"""A follower the law cannot hold: its command at the limit and it out of its funnel, tick after tick. Pure; used
by :class:`~mavform.supervisor.run.RunPhase`.

The scheme compensates a fault with its estimate f̂ inside the command limit ‖u‖ ≤ u_max (``limits.command_mps2``).
A fault larger than that limit less what the leader's path and the wind need (:mod:`mavform.authority` says so
before the flight for the scheduled faults) leaves the follower's command saturated and the follower drifting out
of its funnel, and the graph then drags its neighbours after it: a 60 m/s² fault on UAV 2 of Section 5 took UAVs
1, 3 and 4 to 112-280 m of error in 10 s. Such a follower leaves the graph into the join
(:func:`mavform.supervisor.followers.start_join`): its neighbours no longer follow it, and it is still flown, to
its slot, at full authority against its fault (f̂ compensated) and clear of the others (the join's separation),
and it comes back into the graph by itself when the join ends, should the fault subside. Holding it instead
(LOITER, as a follower that clamps its commands is held) hands it to the vehicle's own guidance, which does not
fight the fault: in trials it drifted through the formation, 0.7-2.1 m from the leader or a neighbour.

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
from mavform.supervisor.state import FState

_ACTIVE = int(FState.ACTIVE)           # fstate holds plain ints (see mavform.supervisor.run)

#: how long a follower must be saturated and out of its funnel, without a break, to be taken out, s. Short: its
#: neighbours follow it out of their own funnels within 0.2 s (the 60 m/s² fault above: UAV 3 left its funnel
#: once with 0.2 s, never with 0.1 s; 20 and 25 m/s², within the limit, are compensated with either)
BEYOND_OUT_S = 0.1
#: a follower taken out stays in its join until its join command has been below the limit this long, s: a join
#: that ended at once (its error still inside the join box) put it back in the graph, saturated again, and its
#: neighbours followed it for 1.4 s before it was taken out a second time
RELEASE_S = 1.0


class SaturationWatch:
    """Per follower, how long (in ticks) its command has been at the limit, and whether it left its funnel since.
    The followers it took out are held in their join by the core (:attr:`FormationCore.join_held`)."""

    def __init__(self, n: int, dt_s: float):
        self.ticks = np.zeros(n, dtype=np.int64)
        self.violated = np.zeros(n, dtype=bool)
        self.needed = max(1, int(round(BEYOND_OUT_S / dt_s)))
        self.window_s = round(self.needed * dt_s, 3)
        self._violations_seen = 0
        self._counting = False                  # some follower saturated at the last tick (ticks not all 0)
        self._free = np.zeros(n, dtype=np.int64)    # a held follower's ticks with its command below the limit
        self._release = max(1, int(round(RELEASE_S / dt_s)))
        self._holding = False                   # some follower held in its join (core.join_held not all False)

    def update(self, m, res) -> list[int]:
        """One tick's result ``res`` (:class:`~mavform.core.formation.TickResult`) of ``m``'s formation: the rows
        of followers flying in it (ACTIVE) to take out now, each announced on ``m``'s GCS link and held in its
        join. Two Python tests and one reduction on a tick where nobody is saturated or held."""
        core = m.core
        violations = core.funnels.violations
        new = ()
        if len(violations) != self._violations_seen:
            new = violations[self._violations_seen:]
            self._violations_seen = len(violations)
        if self._holding:                       # released after RELEASE_S with its join command below the limit
            held = core.join_held
            u = res.u[held]
            free = np.einsum("ij,ij->i", u, u) < (m.scn.command_limit_mps2 * (1 - 1e-9)) ** 2
            self._free[held] = np.where(free, self._free[held] + 1, 0)
            held &= self._free < self._release
            self._holding = bool(held.any())
        if not self._counting and not res.saturated.any():
            return []
        saturated = res.saturated & (m.fstate == _ACTIVE) & core.detector.detected
        self.ticks = np.where(saturated, self.ticks + 1, 0)
        self._counting = bool(saturated.any())
        self.violated &= saturated
        for _, i, _, _ in new:
            self.violated[i] |= saturated[i]
        rows = np.flatnonzero((self.ticks >= self.needed) & self.violated).tolist()
        for i in rows:
            self.ticks[i], self.violated[i] = 0, False
            core.join_held[i], self._free[i], self._holding = True, 0, True
            m.event(mavlink.MAV_SEVERITY_CRITICAL, self._why(m, res, i))
        return rows

    def _why(self, m, res, i: int) -> str:
        need = float(np.linalg.norm(m.table.accel_enu[0])) + float(m.scn.disturbance.d_bar_mps2)
        f_hat = float(np.linalg.norm(res.f_hat[i]))
        cap = m.scn.command_limit_mps2
        asked = float(np.linalg.norm(res.u[i]))
        limit = (f"the {cap:g} m/s² limit" if asked >= cap * (1 - 1e-9)
                 else f"what its airframe can fly ({asked:.1f} m/s² there)")     # an attitude output's clip
        return (f"UAV {i + 1}: its command at {limit} for {self.window_s:g} s and out of its funnel (fault "
                f"estimate {f_hat:.1f} m/s²; the leader's path and the wind need {need:.1f} m/s² besides): beyond "
                f"its control authority, out of the graph (its neighbours no longer follow it), flown to its slot "
                f"by the join")
