"""What the two SET_ATTITUDE_TARGET outputs share: mapping, energy loop, quaternion, re-send rule. Pure.

Per tick and follower: :func:`~mavform.adapters.attitude.accel_to_attitude` (roll, pitch, throttle, the
current heading as yaw, per-axis saturation flags), the sender's :class:`~mavform.adapters.energy.EnergyLoop`
added to the throttle (clipped again, flagged), roll and pitch led by the attitude loops' time constants
(:class:`~mavform.adapters.lead.AttitudeLead`, unless the profile's ``attitude_lead`` is False), q from (roll,
pitch, yaw) (ZYX, NED → body FRD, w x y z), and
one SET_ATTITUDE_TARGET with the output's ``type_mask``. A follower is re-sent at every call unless
``interval_ms`` > 0 asks for fewer; the outputs bound ``interval_ms`` by their autopilot's timeout.
"""

from __future__ import annotations

import numpy as np

from mavform.adapters.attitude import AttitudeProfile, accel_to_attitude, euler_to_quaternion
from mavform.adapters.base import AdapterReport, FollowerStates, attitude_target, count, rows
from mavform.adapters.energy import EnergyLoop
from mavform.adapters.lead import AttitudeLead
from mavform.link import wire


class AttitudeOutput:
    """Base of ``px4-attitude`` and ``ardupilot-attitude`` (subclasses set ``name``, ``type_mask``,
    ``max_interval_ms``)."""

    name = ""
    type_mask = -1
    max_interval_ms = 0

    def __init__(self, framer: wire.Framer, profile: AttitudeProfile = AttitudeProfile(),
                 interval_ms: int = 0, energy_gain_per_s: float = 0.5):
        if not 0 <= interval_ms <= self.max_interval_ms:
            raise ValueError(f"{self.name}: interval_ms must be in [0, {self.max_interval_ms}], "
                             f"got {interval_ms}")
        self.framer, self.profile, self.interval_ms = framer, profile, int(interval_ms)
        self.energy_gain_per_s = float(energy_gain_per_s)
        self.report = AdapterReport()
        self._energy: EnergyLoop | None = None
        self._lead = AttitudeLead(0)
        self._last_ms = np.zeros(0, dtype=np.int64)
        #: the throttle sent at the last call (after the energy loop and the clip), (n,)
        self.throttle = np.zeros(0)

    def _ensure(self, n: int) -> None:
        if self._energy is None or len(self._last_ms) != n:
            self._energy = EnergyLoop(n, self.energy_gain_per_s)
            self._lead = AttitudeLead(n)
            self._last_ms = np.full(n, -(10 ** 9), dtype=np.int64)

    def encode(self, accel_ned: np.ndarray, state: FollowerStates, t_ms: int,
               mask: np.ndarray | None = None) -> list[tuple[int, bytes]]:
        ids = np.asarray(state.system_ids)
        n = len(ids)
        self._ensure(n)
        p = self.profile
        cmd = accel_to_attitude(accel_ned, state.velocity_ned, p, state.wind_ned)
        sel = np.asarray(rows(mask, n), dtype=np.int64)
        throttle = cmd.throttle.copy()
        if self.energy_gain_per_s > 0 and sel.size:
            height = -np.asarray(state.position_ned, dtype=float)[sel, 2]
            rate = cmd.airspeed[sel] * cmd.tangential_mps2[sel]
            throttle[sel] += self._energy.correction(sel, t_ms, cmd.airspeed[sel], height, rate,
                                                     p.thrust_to_weight)
        throttle_sat = cmd.throttle_saturated | (throttle < p.throttle_min) | (throttle > p.throttle_max)
        throttle = np.clip(throttle, p.throttle_min, p.throttle_max)
        roll, pitch = self._lead.apply(cmd, sel, t_ms, p)
        q = euler_to_quaternion(roll, pitch, cmd.yaw).tolist()
        due = sel[(t_ms - self._last_ms[sel]) >= self.interval_ms] if sel.size else sel
        self._last_ms[due] = t_ms
        thr, id_list = throttle.tolist(), ids.tolist()
        out = [(i, attitude_target(self.framer, id_list[i], t_ms, q[i], thr[i], self.type_mask))
               for i in due.tolist()]
        self.report = AdapterReport(cmd.saturated | throttle_sat, cmd, {})
        self.throttle = throttle
        count(self.report, "SET_ATTITUDE_TARGET", len(out))
        out += self._extra(state, t_ms, sel)
        return out

    def _extra(self, state: FollowerStates, t_ms: int, sel: np.ndarray) -> list[tuple[int, bytes]]:
        return []
