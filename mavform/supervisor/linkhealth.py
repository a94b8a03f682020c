"""Per-follower link health: how many of its samples missed their tick (or of its setpoints their step),
announced when it degrades. Pure.

A sample that misses its tick (late or lost) is flown on dead reckoning and, with the lagged estimator
(:mod:`mavform.supervisor.lagged`), still used by the fault detector when it comes; it is never a fault. But an
operator should know the link is poor: the supervisor announces it (STATUSTEXT) with hysteresis — degraded when
more than :data:`DEGRADED_FRACTION` of the follower's samples over about :data:`WINDOW_S` missed their tick,
recovered below :data:`RECOVERED_FRACTION` — at most once per :data:`MIN_REPEAT_S` per follower.
"""

from __future__ import annotations

import numpy as np

WINDOW_S = 2.0
DEGRADED_FRACTION = 0.05
RECOVERED_FRACTION = 0.02
MIN_REPEAT_S = 5.0


class LinkHealth:
    """The fraction of samples that missed their tick, per follower, as an exponential average over ~WINDOW_S
    (any other per-tick miss too: the supervisor also watches its setpoints with one, ``degraded`` 0.5)."""

    def __init__(self, n: int, dt_s: float, degraded: float = DEGRADED_FRACTION,
                 recovered: float = RECOVERED_FRACTION, window_s: float = WINDOW_S):
        self.alpha = min(1.0, dt_s / window_s)
        self.window_s = window_s
        self.degraded_fraction, self.recovered_fraction = degraded, recovered
        self.missed = np.zeros(n)
        self.degraded = np.zeros(n, dtype=bool)
        self._said_t = np.full(n, -np.inf)
        self._announced = np.zeros(n, dtype=bool)

    def update(self, t: float, on_time: np.ndarray, watched: np.ndarray) -> list[tuple[int, bool, float]]:
        """One tick at formation time t: ``on_time`` (n,) followers whose sample made it, ``watched`` (n,) those
        it should have come from. Returns the changes to announce: (follower, degraded?, fraction)."""
        miss = (watched & ~on_time).astype(float)
        self.missed = np.where(watched, self.missed + self.alpha * (miss - self.missed), self.missed)
        # judged only once the average spans its window (at the start a few late samples are 5 % of nothing)
        high = self.degraded_fraction
        if not self.degraded.any() and (t < self.window_s or not (watched & (self.missed > high)).any()):
            return []                   # nothing degraded, nothing getting worse (the usual tick)
        worse = watched & ~self.degraded & (self.missed > high) & (t >= self.window_s)
        better = self.degraded & (self.missed < self.recovered_fraction)
        changes = []
        for i in np.flatnonzero(worse | better).tolist():
            if worse[i]:
                self.degraded[i] = True
                if t - self._said_t[i] >= MIN_REPEAT_S:
                    self._said_t[i], self._announced[i] = t, True
                    changes.append((i, True, float(self.missed[i])))
            else:
                self.degraded[i] = False
                if self._announced[i]:
                    self._announced[i] = False
                    changes.append((i, False, float(self.missed[i])))
        return changes

    def forget(self, i: int) -> None:
        """Follower i starts afresh (taken out of what is watched: its next degradation is said again)."""
        self.missed[i] = 0.0
        self.degraded[i] = self._announced[i] = False
        self._said_t[i] = -np.inf
