"""The ``accel`` output: today's mavform message, kept byte for byte (DESIGN §4). Pure.

SET_POSITION_TARGET_LOCAL_NED, MAV_FRAME_LOCAL_NED (1), type_mask 3135 (acceleration only), afx/afy/afz the
commanded inertial acceleration in m/s², NED — packed by :meth:`mavform.link.wire.Framer.setpoint` itself, so
the bytes are exactly what the supervisor sends today. No real fixed-wing autopilot accepts it (ArduPlane uses
only an altitude offset from this message, in MAV_FRAME_LOCAL_OFFSET_NED; PX4 fixed-wing offboard needs a
position setpoint): it reaches mavform's own SITL, whose airframe realises it (ideal point mass, or
``PointMassAirframe.step_accel``). Nothing is clipped here (the airframe clamps and counts), so ``saturated``
is all False.
"""

from __future__ import annotations

import numpy as np

from mavform.adapters.attitude import AttitudeProfile
from mavform.adapters.base import AdapterReport, FollowerStates, count, rows
from mavform.link import wire


class AccelAdapter:
    name = "accel"

    def __init__(self, framer: wire.Framer, profile: AttitudeProfile = AttitudeProfile()):
        self.framer, self.profile = framer, profile
        self.report = AdapterReport()

    def encode(self, accel_ned: np.ndarray, state: FollowerStates, t_ms: int,
               mask: np.ndarray | None = None) -> list[tuple[int, bytes]]:
        a = np.asarray(accel_ned, dtype=float).tolist()
        ids = np.asarray(state.system_ids).tolist()
        setpoint = self.framer.setpoint
        out = [(i, setpoint(ids[i], t_ms, *a[i])) for i in rows(mask, len(ids))]
        self.report = AdapterReport(np.zeros(len(ids), dtype=bool), None, {})
        count(self.report, "SET_POSITION_TARGET_LOCAL_NED", len(out))
        return out
