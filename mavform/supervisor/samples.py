"""What the supervisor knows of every vehicle's motion, in telemetry time: the latest samples, the applied-command
echoes, the open sample set and the dead-reckoned state Ξ of a tick. Pure; every time here is telemetry time
(``time_boot_ms`` as on the wire, int ms), never the wall clock.

Vehicle index k = sysid − 1 (k = 0 is the leader); follower i = k − 1.
"""

from __future__ import annotations


import numpy as np

from mavform.frames import ned_to_enu


#: what any aircraft of this project can report (DESIGN §4 "physical plausibility"): beyond, a sample is refused
#: like NaN. Positions relative to the local origin, NED; speeds over ground.
MAX_HORIZONTAL_M = 100_000.0
MAX_ALTITUDE_M = 20_000.0
MAX_SPEED_MPS = 150.0
MAX_ACCEL_MPS2 = 100.0
TELEPORT_SLACK_M = 50.0             # a sample may be this much farther from the last than MAX_SPEED_MPS allows
JUMP_CONFIRM_MS = 250               # a sample ahead of the fleet's clock counts once the next one follows it

# a sample row (x, y, z, vx, vy, vz) NED -> ENU in one gather and one product (ned_to_enu of both halves, the same
# floats: a swap and a sign; one call instead of two calls and an hstack, per tick)
_NED6 = np.array([1, 0, 2, 4, 3, 5])
_SIGN6 = np.array([1.0, 1.0, -1.0, 1.0, 1.0, -1.0])


def _rows_enu(xn: np.ndarray) -> np.ndarray:
    return xn[:, _NED6] * _SIGN6


def propagate_samples(xi_enu: np.ndarray, age_s: np.ndarray, accel_enu: np.ndarray) -> np.ndarray:
    """Samples Ξ (n, 6) aged ``age_s`` (n,) carried forward with the acceleration in force (n, 3).

    A missing telemetry sample "uses the latest": its position is moved on by v τ + ½ a τ² so that the
    formation error does not jump by v T (≈ 0.4 m at 20 m/s) each time a datagram is lost.
    """
    tau = age_s[:, None]
    out = xi_enu.copy()
    out[:, :3] += xi_enu[:, 3:] * tau + 0.5 * accel_enu * tau * tau
    out[:, 3:] += accel_enu * tau
    return out


def plausible(vals: tuple, last_ned: np.ndarray | None, last_tb: int) -> bool:
    """Whether a LOCAL_POSITION_NED ``vals`` = (time_boot_ms, x, y, z, vx, vy, vz) is physically possible: finite,
    within the documented bounds, and no farther from the vehicle's sample ``last_ned`` of time ``last_tb`` (None:
    none yet) than any aircraft could fly between the two (either way in time: a late sample is checked too)."""
    tb = vals[0]
    x, y, z, vx, vy, vz = vals[1:]
    if not (abs(x) <= MAX_HORIZONTAL_M and abs(y) <= MAX_HORIZONTAL_M and abs(z) <= MAX_ALTITUDE_M
            and vx * vx + vy * vy + vz * vz <= MAX_SPEED_MPS * MAX_SPEED_MPS):
        return False                                    # NaN fails every comparison too
    if last_ned is not None:
        p = last_ned
        reach = MAX_SPEED_MPS * abs(tb - last_tb) / 1000.0 + TELEPORT_SLACK_M
        if (x - p[0]) ** 2 + (y - p[1]) ** 2 + (z - p[2]) ** 2 > reach * reach:
            return False
    return True


class SampleTable:
    """The latest LOCAL_POSITION_NED and POSITION_TARGET_LOCAL_NED of ``v`` vehicles, and the open sample set.

    A *sample set* is the telemetry of one ``time_boot_ms`` T: the leader (unless told not to wait for it), every
    follower it waits for, and the leader's target. :meth:`open_set` says which it waits for; :meth:`add_sample` and
    :meth:`add_target` tick them off; :attr:`missing` counts what is still out.
    """

    def __init__(self, v: int):
        self.v = v
        self.last_tb = np.full(v, -1, dtype=np.int64)
        self.xi_ned = np.zeros((v, 6))                  # latest sample as on the wire (NED), written per datagram
        # the same as Python numbers for the per-datagram checks (numpy scalars cost ~0.1 µs per operation there):
        # the latest time and position (x, y, z) of each vehicle (None: none yet), written with the arrays
        self._last_tb: list[int] = [-1] * v
        self._last_pos: list[tuple | None] = [None] * v
        self.echo_ned = np.zeros((v, 3))                # latest POSITION_TARGET_LOCAL_NED acceleration (NED)
        self.echo_tb = np.full(v, -1, dtype=np.int64)
        self.accel_enu = np.zeros((v, 3))               # in force: leader's target, followers' last command
        self.dr = np.zeros((v, 6))                      # Ξ used at the last tick (ENU; dead-reckoned if missing)
        self.dr_tb = np.full(v, -1, dtype=np.int64)
        # the open sample set: which vehicles it waits for and how many are still missing
        self.clock_ms = -1                              # the latest sample time accepted from any vehicle
        self._candidate = np.full(v, -1, dtype=np.int64)   # a sample ahead of the clock, awaiting its successor
        self.pending_T: int | None = None
        self._need = [False] * (v + 1)                  # index k = vehicle; index v = the leader's target
        self.missing = 0

    # -- the sample set ----------------------------------------------------------------------------------
    def open_set(self, T: int, *, wait_leader: bool, wait_followers: np.ndarray, wait_target: bool) -> None:
        """Sample set T opens, waiting for the leader (if ``wait_leader``), the followers of ``wait_followers``
        (bool per follower) that have not sent T yet, and the leader's target (if ``wait_target``)."""
        self.pending_T = T
        lt = self.last_tb
        need = [wait_leader and bool(lt[0] < T)] + (wait_followers & (lt[1:] < T)).tolist()
        need.append(wait_target and 0 <= self.echo_tb[0] < T)
        self._need = need
        self.missing = sum(need)

    def close_set(self) -> int | None:
        """The pending set's T (None if none is open); the set is closed."""
        T, self.pending_T = self.pending_T, None
        return T

    # -- receiving ---------------------------------------------------------------------------------------
    def refusal(self, k: int, vals: tuple, future_tol_ms: int) -> str | None:
        """Why a LOCAL_POSITION_NED ``vals`` = (time_boot_ms, x, y, z, vx, vy, vz) of vehicle k is refused, None if
        it is accepted:

        * ``"dropped"``: not newer than its latest (a duplicate or out of order);
        * ``"invalid"``: not finite, or physically implausible (beyond the documented bounds, or farther from its
          last sample than any aircraft could fly meanwhile): it never reaches a state, it counts as missing;
        * ``"time"``: more than ``future_tol_ms`` ahead of the fleet's clock (the latest sample of any vehicle)
          and not confirmed by a next sample of the same vehicle within :data:`JUMP_CONFIRM_MS` — one forged
          future time must not move the formation's clock.
        """
        tb = vals[0]
        last = self._last_tb[k]
        if tb <= last:
            return "dropped"
        if not plausible(vals, self._last_pos[k], last):
            return "invalid"
        if self.clock_ms >= 0 and tb > self.clock_ms + future_tol_ms:
            cand = self._candidate[k]
            if cand >= 0 and 0 < tb - cand <= JUMP_CONFIRM_MS:
                self._candidate[k] = -1
                return None
            self._candidate[k] = tb
            return "time"
        return None

    def add_sample(self, k: int, vals: tuple) -> None:
        """Store an accepted sample of vehicle k and tick it off the open set."""
        tb = vals[0]
        self.last_tb[k] = tb
        self.xi_ned[k] = vals[1:]
        self._last_tb[k] = tb
        self._last_pos[k] = vals[1:4]
        if tb > self.clock_ms:
            self.clock_ms = tb
        if tb == self.pending_T and self._need[k]:
            self._need[k] = False
            self.missing -= 1

    def add_target(self, k: int, tb: int, accel_ned) -> None:
        """POSITION_TARGET_LOCAL_NED acceleration of vehicle k at ``tb``: the leader's guidance acceleration for
        the step starting at ``tb`` (feed-forward), a follower's applied command over the step that ended there
        (echo). Older or non-finite ones are ignored."""
        if tb <= self.echo_tb[k] or tb > self.clock_ms + JUMP_CONFIRM_MS:
            return
        ax, ay, az = accel_ned
        if not ax * ax + ay * ay + az * az <= MAX_ACCEL_MPS2 * MAX_ACCEL_MPS2:     # NaN fails too
            return
        self.echo_tb[k] = tb
        self.echo_ned[k] = accel_ned
        if k == 0 and tb == self.pending_T and self._need[self.v]:
            self._need[self.v] = False
            self.missing -= 1

    # -- the state of a tick -----------------------------------------------------------------------------
    def carry(self, T: int) -> np.ndarray:
        """Ξ (v, 6) ENU of every vehicle at T: its sample of T, or its latest one carried forward.

        Dead reckoning, one step at a time with the acceleration in force over that step (a follower's last
        command, the leader's last target): a state carried over several ticks is moved on by each step's own
        command. (Re-propagating the old sample over the whole age with only the newest command would feed the
        command back into the state it is computed from, with a gain growing as age²; a follower silent for half
        a second then drives itself and its neighbours out of their funnels.) A sample newer than the carried
        state, fresh or late, replaces it; one taken *after* T (a set ticked late, after a vehicle's next sample
        had come) is carried back to T the same way (a negative age), not used as if it were of T: that put a
        follower v·2T ≈ 0.8 m ahead of itself in the blind ticks of a jittery link.
        """
        xi_enu = _rows_enu(self.xi_ned)
        lt = self.last_tb
        newer = lt > self.dr_tb
        from_sample = propagate_samples(xi_enu, (T - lt) / 1000.0, self.accel_enu)
        if newer.all():
            dr = from_sample
        else:
            step = propagate_samples(self.dr, np.maximum(T - self.dr_tb, 0) / 1000.0, self.accel_enu)
            dr = np.where(newer[:, None], from_sample, step)
        self.dr = dr
        self.dr_tb[:] = T
        return dr

    def latest_enu(self) -> np.ndarray:
        """Every vehicle's latest sample as it came (v, 6), ENU; no dead reckoning."""
        return _rows_enu(self.xi_ned)

    def predicted(self, dt_s: float) -> np.ndarray:
        """Ξ of the last tick moved on one step ``dt_s`` with the accelerations in force (v, 6)."""
        return propagate_samples(self.dr, np.full(self.v, dt_s), self.accel_enu)

    def leader_accel_enu(self, T: int) -> np.ndarray | None:
        """The leader's target acceleration published for T (ENU), None if not received."""
        return ned_to_enu(self.echo_ned[0]) if self.echo_tb[0] == T else None
