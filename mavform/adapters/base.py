"""The common interface of the output adapters, the state they read, and their fast framers. Pure.

An adapter turns the supervisor's commanded inertial accelerations (one row per follower, NED, gravity
excluded: ``enu_to_ned(u)``) into the MAVLink packets one autopilot accepts::

    adapter = make_adapter("px4-attitude", framer)          # framer: the supervisor's wire.Framer
    for i, data in adapter.encode(accel_ned, state, t_ms):   # i: row of accel_ned / state
        outbox.send_with(int(state.system_ids[i]), held, data)
    adapter.report.saturated                                 # (n,) which followers the output clipped

``encode`` is called once per control tick with the tick's telemetry time ``t_ms`` (the setpoint's
``time_boot_ms``, DESIGN §5); it never reads a clock, so every rate and timeout here is in telemetry time.
Packets are framed with the supervisor's :class:`~mavform.link.wire.Framer` (its ids, its one sequence
counter, its signer), so the wire sequence stays continuous whatever mix of messages goes out.

The packers below are hand-written ``struct`` layouts (as :mod:`mavform.link.wire`), checked at import against
pymavlink's, and byte for byte against a pymavlink peer in ``tests/unit/test_adapters_wire.py``.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from mavform.adapters.attitude import AttitudeCommand, AttitudeProfile
from mavform.link import wire

__all__ = ["FollowerStates", "AdapterReport", "OutputAdapter", "GeodeticOrigin", "emit", "attitude_target",
           "command_int", "sample_answer", "ID_SET_ATTITUDE_TARGET", "ID_COMMAND_INT"]

ID_SET_ATTITUDE_TARGET = mavlink.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET      # 82
ID_COMMAND_INT = mavlink.MAVLINK_MSG_ID_COMMAND_INT                      # 75
# #: SET_ATTITUDE_TARGET payload, wire order: time_boot_ms, q[4], body roll/pitch/yaw rate, thrust,
# target_system,
#: target_component, type_mask (pymavlink 2.4.50's common.xml has no thrust_body extension)
ATTITUDE_TARGET = struct.Struct("<I4fffffBBB")
#: COMMAND_INT payload: param1..4, x, y (int32), z, command, target_system, target_component, frame, current,
#: autocontinue
COMMAND_INT = struct.Struct("<ffffiifHBBBBB")
#: SYSTEM_TIME payload: time_unix_usec, time_boot_ms
SYSTEM_TIME = struct.Struct("<QI")
assert mavlink.MAVLink_set_attitude_target_message.unpacker.format.lstrip("<") == "I4fffffBBB"
assert mavlink.MAVLink_system_time_message.unpacker.format.lstrip("<") == "QI"
assert mavlink.MAVLink_command_int_message.unpacker.format.lstrip("<") == "ffffiifHBBBBB"


@dataclass(frozen=True)
class GeodeticOrigin:
    """The geodetic origin of the local NED frame (flat earth, as ``sitl/telemetry.py``): PX4 SITL's home."""

    lat_deg: float = 47.397742
    lon_deg: float = 8.545594
    alt_m: float = 488.0
    earth_radius_m: float = 6378137.0

    def to_global(self, position_ned: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(lat·1e7, lon·1e7) int and the altitude above the origin (m, up) of NED positions (n, 3)."""
        p = np.asarray(position_ned, dtype=float)
        lat = np.round((self.lat_deg + np.degrees(p[:, 0] / self.earth_radius_m)) * 1e7).astype(np.int64)
        lon = np.round((self.lon_deg + np.degrees(p[:, 1] / (self.earth_radius_m * np.cos(np.radians(
            self.lat_deg))))) * 1e7).astype(np.int64)
        return lat, lon, -p[:, 2]


@dataclass(frozen=True)
class FollowerStates:
    """What the adapters read about the followers at the tick, arrays with one row per follower.

    ``system_ids`` (n,) MAVLink target systems; ``position_ned``, ``velocity_ned`` (n, 3) from telemetry (m,
    m/s); ``wind_ned`` (n, 3) a wind estimate (air-mass velocity, m/s; None = zero); ``slot_ned`` (n, 3) each
    follower's formation slot ϖ0 + ν_p now (None = its own position), where ArduPlane's fallback loiters."""

    system_ids: np.ndarray
    position_ned: np.ndarray
    velocity_ned: np.ndarray
    wind_ned: np.ndarray | None = None
    slot_ned: np.ndarray | None = None

    def __post_init__(self):
        n = len(self.system_ids)
        for name in ("position_ned", "velocity_ned", "wind_ned", "slot_ned"):
            value = getattr(self, name)
            if value is not None and np.shape(value) != (n, 3):
                raise ValueError(f"FollowerStates.{name}: expected shape ({n}, 3), got {np.shape(value)}")


@dataclass
class AdapterReport:
    """What the last :meth:`OutputAdapter.encode` did: ``saturated`` (n,) which followers' commands the output
    could not realise as given (any axis), ``command`` the attitude command when the output has one (the
    per-axis flags are in it), ``packets`` per message name."""

    saturated: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    command: AttitudeCommand | None = None
    packets: dict = field(default_factory=dict)


class OutputAdapter(Protocol):
    """One output: commanded accelerations → the packets of one autopilot (module docstring)."""

    name: str
    profile: AttitudeProfile
    report: AdapterReport

    def encode(self, accel_ned: np.ndarray, state: FollowerStates, t_ms: int,
               mask: np.ndarray | None = None) -> list[tuple[int, bytes]]:
        """Packets for the followers in ``mask`` (n,) bool (None: all), as ``(row, bytes)`` in send order."""
        ...


# ----------------------------------------------------------------------------------------------------------
# framing with the supervisor's Framer (its ids, sequence counter and signer)

def emit(framer: wire.Framer, msg_id: int, payload: bytes) -> bytes:
    """One MAVLink 2 packet with ``framer``'s ids and next sequence number (signed when it signs)."""
    data = wire.frame_v2(framer.seq, framer.system_id, framer.component_id, msg_id, payload, framer.signer)
    framer.seq = (framer.seq + 1) & 0xFF
    framer.sent += 1
    return data


def attitude_target(framer: wire.Framer, target_system: int, time_boot_ms: int, q, thrust: float,
                    type_mask: int, target_component: int = 1) -> bytes:
    """SET_ATTITUDE_TARGET: q = (w, x, y, z) NED → body FRD, body rates 0 (ignored by the masks used here),
    thrust 0..1."""
    payload = ATTITUDE_TARGET.pack(time_boot_ms & 0xFFFFFFFF, float(q[0]), float(q[1]), float(q[2]),
                                   float(q[3]), 0.0, 0.0, 0.0, float(thrust), target_system, target_component,
                                   type_mask)
    return emit(framer, ID_SET_ATTITUDE_TARGET, payload)


def command_int(framer: wire.Framer, target_system: int, command: int, frame: int = 0,
                params=(0.0, 0.0, 0.0, 0.0), x: int = 0, y: int = 0, z: float = 0.0,
                target_component: int = 1) -> bytes:
    """COMMAND_INT (current 0, autocontinue 0)."""
    p1, p2, p3, p4 = (float(v) for v in params)
    payload = COMMAND_INT.pack(p1, p2, p3, p4, int(x), int(y), float(z), command, target_system,
                               target_component, frame, 0, 0)
    return emit(framer, ID_COMMAND_INT, payload)


def sample_answer(framer: wire.Framer, time_boot_ms: int) -> bytes:
    """SYSTEM_TIME with ``time_unix_usec`` 0 (no UTC, so no autopilot takes it as a clock source) and the
    sample's ``time_boot_ms``: the lockstep answer of an output that does not stream (sitl/vehicle_attitude.py)."""
    return emit(framer, mavlink.MAVLINK_MSG_ID_SYSTEM_TIME, SYSTEM_TIME.pack(0, time_boot_ms & 0xFFFFFFFF))


def rows(mask: np.ndarray | None, n: int) -> list[int]:
    """The rows to encode: all, or those of ``mask``."""
    return list(range(n)) if mask is None else np.flatnonzero(np.asarray(mask, dtype=bool)).tolist()


def count(report: AdapterReport, name: str, k: int = 1) -> None:
    report.packets[name] = report.packets.get(name, 0) + k
