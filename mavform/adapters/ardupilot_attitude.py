"""The ``ardupilot-attitude`` output: SET_ATTITUDE_TARGET to ArduPlane in GUIDED, plus the guided point. Pure.

Wire contract (ArduPlane ``ArduPlane/GCS_MAVLink_Plane.cpp`` ``handle_set_attitude_target`` and
``ArduPlane/mode_guided.cpp`` ``ModeGuided::update``):

* only in GUIDED (mode 15); ArduPlane **inverts** the mask (``type_mask ^ 0xFF``) and reads
  ``attitude_mask = inverted & 0b10000111``: roll is forced if inverted bit 0 (or "all angles", inverted
  ``== 0b10000000``), pitch if bit 1, yaw if bit 2; throttle if inverted bit 6. So **132** (= 128 | 4) forces
  roll + pitch + throttle; 198 roll only; 134 roll + throttle; **7 or 0 force all three angles and the yaw
  angle goes to the rudder** — never sent here (asserted). Body rates are never used.
* roll = ``degrees(q.get_euler_roll())·100`` cd, pitch likewise, clamped by ``ModeGuided::update`` to
  ``ROLL_LIMIT_DEG`` and ``PTCH_LIM_MIN_DEG … PTCH_LIM_MAX_DEG``; throttle = ``thrust·100`` %, used only when
  ``TRIM_THROTTLE`` (``aparm.throttle_cruise``) > 1. The yaw in q is ignored by mask 132; the current heading
  is sent anyway.
* each forced axis holds for ``GUIDED_TIMEOUT`` (``g2.guided_timeout``, 3 s; a literal 3000 ms on older
  builds) after its last update, then reverts to guided navigation — L1/TECS loitering about the guided point.
  This output re-sends every follower at every call (50 Hz); ``interval_ms`` may lower it to 1 Hz at most
  (≤ 1000 ms, well inside 3 s).
* the guided point: ArduPlane uses only the altitude of SET_POSITION_TARGET_GLOBAL_INT, so the point is moved
  with **MAV_CMD_DO_REPOSITION** (192) as COMMAND_INT (``handle_command_int_do_reposition``): x = lat·1e7,
  y = lon·1e7, z = altitude (m) in ``frame`` MAV_FRAME_GLOBAL_RELATIVE_ALT_INT (6), param1 −1 (speed
  unchanged), param2 0 (no MAV_DO_REPOSITION_FLAGS_CHANGE_MODE: it never pulls a vehicle the operator moved
  out of GUIDED back in), param3 0 (default loiter radius), param4 0 (clockwise). ArduPlane hands it to
  ``Plane::set_guided_WP`` (``commands.cpp``): the loiter point and direction, the altitude target; the forced
  roll/pitch/throttle are not touched. Sent per follower every ``guided_point_interval_ms`` (2 s, staggered by
  row so a tick carries ~n/100 of them) at its formation slot, so a timeout fallback loiters where the
  formation is.
* TECS is bypassed while pitch and throttle are forced: the sender's energy loop runs as in ``px4-attitude``.

Profile limits (ArduPlane defaults): ``ROLL_LIMIT_DEG`` 45, ``PTCH_LIM_MAX_DEG`` 20, ``PTCH_LIM_MIN_DEG`` −25,
``THR_MAX`` 100 % — :data:`ARDUPLANE_LIMITS`.
"""

from __future__ import annotations

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from mavform.adapters.attitude import AttitudeProfile
from mavform.adapters.attitude_output import AttitudeOutput
from mavform.adapters.base import FollowerStates, GeodeticOrigin, command_int, count
from mavform.link import wire

# #: roll + pitch + throttle forced, yaw (rudder) and body rates not: ATTITUDE_IGNORE (128) | YAW_RATE_IGNORE
# (4)
ARDUPLANE_TYPE_MASK = (mavlink.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE
                       | mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE)
assert ARDUPLANE_TYPE_MASK == 132
#: masks that put the yaw angle on the rudder in ArduPlane: never sent
RUDDER_MASKS = (0, 7)
assert ARDUPLANE_TYPE_MASK not in RUDDER_MASKS
GUIDED_TIMEOUT_S = 3.0
#: ArduPlane's defaults: ROLL_LIMIT_DEG 45, PTCH_LIM_MAX_DEG 20, PTCH_LIM_MIN_DEG −25
ARDUPLANE_LIMITS = dict(bank_limit_rad=float(np.deg2rad(45.0)), pitch_max_rad=float(np.deg2rad(20.0)),
                        pitch_min_rad=float(np.deg2rad(-25.0)))


class ArdupilotAttitudeAdapter(AttitudeOutput):
    name = "ardupilot-attitude"
    type_mask = ARDUPLANE_TYPE_MASK
    max_interval_ms = 1000

    def __init__(self, framer: wire.Framer, profile: AttitudeProfile = AttitudeProfile(**ARDUPLANE_LIMITS),
                 interval_ms: int = 0, energy_gain_per_s: float = 0.5, guided_point_interval_ms: int = 2000,
                 origin: GeodeticOrigin = GeodeticOrigin()):
        super().__init__(framer, profile, interval_ms, energy_gain_per_s)
        if self.type_mask in RUDDER_MASKS:
            raise ValueError("ArduPlane: type_mask 0 or 7 puts the yaw angle on the rudder")
        self.guided_point_interval_ms = int(guided_point_interval_ms)
        self.origin = origin
        self._gp_prev_ms: int | None = None

    def _extra(self, state: FollowerStates, t_ms: int, sel: np.ndarray) -> list[tuple[int, bytes]]:
        if not sel.size or self.guided_point_interval_ms <= 0:
            return []
        period = self.guided_point_interval_ms
        # row i is due when the tick crosses its phase (i · 37 ms mod period): staggered, one per period
        phase = (sel * 37) % period
        prev = t_ms - 1 if self._gp_prev_ms is None else self._gp_prev_ms
        due = sel[((t_ms - phase) // period) != ((prev - phase) // period)]
        self._gp_prev_ms = t_ms
        if not due.size:
            return []
        slot = state.slot_ned if state.slot_ned is not None else state.position_ned
        lat, lon, up = self.origin.to_global(np.asarray(slot, dtype=float)[due])
        ids = np.asarray(state.system_ids)[due].tolist()
        out = [(i, command_int(self.framer, ids[k], mavlink.MAV_CMD_DO_REPOSITION,
                               mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, (-1.0, 0.0, 0.0, 0.0),
                               int(lat[k]), int(lon[k]), float(up[k])))
               for k, i in enumerate(due.tolist())]
        count(self.report, "COMMAND_INT:DO_REPOSITION", len(out))
        return out
