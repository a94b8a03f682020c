"""What ``monitor`` shows, as pure state: feed it messages with a time, ask it for rows (see docs/gcs.md).

No socket and no clock here: ``monitor`` (and a test) passes every message it receives with its arrival time
to :meth:`FleetView.feed` and renders :meth:`FleetView.table` at a time of its choice. Mode names are those of
the one mode table, :func:`mavform.link.modes.mode_name` (POSCTL, MISSION, LOITER, OFFBOARD, RTL, else PX4's)
for a PX4 HEARTBEAT, :func:`mavform.link.modes.plane_mode_name` (GUIDED, LOITER ...) for an ArduPilot one.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import _checkout  # noqa: F401  (the checkout on sys.path, before the mavform imports)
from pymavlink.dialects.v20 import common as mavlink

from mavform.link import modes
from mavform.supervisor.state import SUPERVISOR_SYSID
from mavform.supervisor.publish import FOLLOWERS_PER_CHUNK as STATE_PER_CHUNK
from mavform.supervisor.publish import STATE_FIELDS  # (f̂ x, y, z, ‖z‖, trigger, detected)


def mode_name(base_mode: int, custom_mode: int, autopilot: int = mavlink.MAV_AUTOPILOT_PX4) -> str:
    """The mode of a HEARTBEAT: ArduPlane's name of the mode number for an ArduPilot autopilot
    (:func:`mavform.link.modes.plane_mode_name`), else :func:`mavform.link.modes.mode_name` of the PX4
    ``custom_mode``; ``base:N`` when the custom mode is not enabled."""
    if not base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        return f"base:{base_mode}"
    if autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA:
        return modes.plane_mode_name(custom_mode)
    return modes.mode_name(custom_mode)


def _text(value) -> str:
    if isinstance(value, (bytes, bytearray)):
        value = value.decode("ascii", "replace")
    return str(value).rstrip("\x00")


# ----------------------------------------------------------------------------------------------------------
# the monitor's state (pure: time is a parameter)

RATE_WINDOW_S = 2.0


@dataclass
class VehicleRow:
    sysid: int
    mode: str = "?"
    armed: bool = False
    status: str = "?"
    err_m: float = math.nan
    fhat: float = math.nan
    fault: str = "-"
    age_s: float = math.nan
    rate_hz: float = 0.0
    lpos_hz: float = 0.0


@dataclass
class _Seen:
    first_t: float = math.inf
    last_t: float = -math.inf
    heartbeat: object = None
    times: deque = field(default_factory=deque)       # arrival times (all messages), last RATE_WINDOW_S
    lpos: deque = field(default_factory=deque)        # arrival times of LOCAL_POSITION_NED


#: the supervisor's STATUSTEXT "UAV i: <text>" (mavform/supervisor/followers.py, run.py) → the state shown, by
#: the text's start; "back in OFFBOARD, rejoining" joins, "back in LOITER: out of the formation ..." is out
STATES = (("fault detected", "DETECTED"), ("fault cleared", "ACTIVE"), ("lost", "LOST"),
          ("out of the formation", "OUT"), ("back in", "JOINING"), ("join starts", "JOINING"),
          ("in its slot", "WAITING"), ("join done", "ACTIVE"), ("in the formation", "ACTIVE"),
          ("restarted", "LOST"))
#: said anywhere in the text of a follower the supervisor takes out and holds (clamped below the path's need:
#: mavform/supervisor/echoes.py); one beyond its authority joins ("join starts (beyond …)", saturation.py)
TAKEN_OUT = "out of the formation, holding"
#: states about the follower's place in the formation, shown instead of the detector's healthy / DETECTED
SHOWN_OVER_DETECTION = ("LOST", "OUT", "JOINING", "WAITING")


class FleetView:
    """Everything ``monitor`` shows, built from the messages seen on a GCS port.

    Vehicles are the sysids that sent an autopilot HEARTBEAT (not a GCS nor an onboard controller). The
    supervisor (sysid ``supervisor_sysid``) adds, per follower UAV i = sysid − 1: NAMED_VALUE_FLOAT ``err<i>``
    (position error, m), ``fhat<i>`` (‖f̂‖, m/s²), the detector's flag from DEBUG_FLOAT_ARRAY ``mf_state``
    (per follower [f̂ x, y, z, ‖z‖, trigger, detected], 9 followers per ``array_id``; a state, so a monitor started
    late still sees it) and the follower's place in the formation from its STATUSTEXTs (:data:`STATES`).
    """

    def __init__(self, supervisor_sysid: int = SUPERVISOR_SYSID):
        self.supervisor_sysid = supervisor_sysid
        self.seen: dict[int, _Seen] = {}
        self.err: dict[int, float] = {}
        self.fhat: dict[int, float] = {}
        self.fault: dict[int, str] = {}             # from STATUSTEXT: DETECTED, or a state of STATES
        self.detected: dict[int, bool] = {}         # from mf_state
        self.texts: deque = deque(maxlen=5)          # (sysid, text), newest last
        self.messages = 0

    def feed(self, msg, now: float) -> None:
        self.messages += 1
        src = msg.get_srcSystem()
        s = self.seen.setdefault(src, _Seen())
        s.first_t = min(s.first_t, now)
        s.last_t = now
        s.times.append(now)
        mtype = msg.get_type()
        if mtype == "HEARTBEAT":
            s.heartbeat = msg
        elif mtype == "LOCAL_POSITION_NED":
            s.lpos.append(now)
        elif mtype == "STATUSTEXT":
            text = _text(msg.text)
            self.texts.append((src, text))
            if src == self.supervisor_sysid:
                self._supervisor_text(text)
        elif mtype == "NAMED_VALUE_FLOAT" and src == self.supervisor_sysid:
            name = _text(msg.name)
            for prefix, table in (("err", self.err), ("fhat", self.fhat)):
                if name.startswith(prefix) and name[len(prefix):].isdigit():
                    table[int(name[len(prefix):]) + 1] = float(msg.value)
        elif mtype == "DEBUG_FLOAT_ARRAY" and src == self.supervisor_sysid and _text(msg.name) == "mf_state":
            data = msg.data
            for j in range(STATE_PER_CHUNK):
                if (j + 1) * STATE_FIELDS <= len(data):
                    uav = msg.array_id * STATE_PER_CHUNK + j + 1
                    if uav in self.err or any(data[j * STATE_FIELDS:(j + 1) * STATE_FIELDS]):
                        self.detected[uav + 1] = data[j * STATE_FIELDS + 5] > 0.5

    def _supervisor_text(self, text: str) -> None:
        if not text.startswith("UAV "):
            if text.startswith("formation start"):
                self.fault.clear()
                self.detected.clear()
            return
        head, _, rest = text[4:].partition(":")
        rest = rest.strip()
        if TAKEN_OUT in rest:                   # "flies its commands clamped …: out of the formation, holding …"
            rest = "out of the formation"
        for word, state in STATES:
            if rest.startswith(word):
                if word == "back in" and "rejoining" not in rest:
                    state = "OUT"                   # "back in LOITER: out of the formation until ..."
                for uav in head.replace(",", " ").split():
                    if uav.isdigit():
                        self.fault[int(uav) + 1] = state
                return

    @staticmethod
    def _rate(s: _Seen, times: deque, now: float) -> float:
        """Messages per second over the last RATE_WINDOW_S (or since first seen, if shorter)."""
        while times and times[0] < now - RATE_WINDOW_S:
            times.popleft()
        span = min(RATE_WINDOW_S, now - s.first_t)
        return len(times) / span if span > 0.2 else 0.0

    def is_vehicle(self, sysid: int) -> bool:
        hb = self.seen.get(sysid, _Seen()).heartbeat
        return (hb is not None and hb.autopilot != mavlink.MAV_AUTOPILOT_INVALID
                and hb.type not in (mavlink.MAV_TYPE_GCS, mavlink.MAV_TYPE_ONBOARD_CONTROLLER))

    def vehicles(self) -> list[int]:
        return sorted(k for k in self.seen if self.is_vehicle(k))

    def supervisor_seen(self) -> bool:
        return self.supervisor_sysid in self.seen

    def rows(self, now: float) -> list[VehicleRow]:
        out = []
        for sysid in self.vehicles():
            s = self.seen[sysid]
            hb = s.heartbeat
            status = mavlink.enums["MAV_STATE"].get(hb.system_status)
            fault = self.fault.get(sysid, "-")
            if fault not in SHOWN_OVER_DETECTION:
                if self.detected.get(sysid) or (fault == "DETECTED" and sysid not in self.detected):
                    fault = "DETECTED"
                elif sysid in self.err or sysid in self.detected:
                    fault = "healthy"
            out.append(VehicleRow(
                sysid, mode_name(hb.base_mode, hb.custom_mode, hb.autopilot),
                bool(hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED),
                status.name.replace("MAV_STATE_", "") if status else str(hb.system_status),
                self.err.get(sysid, math.nan), self.fhat.get(sysid, math.nan), fault, now - s.last_t,
                self._rate(s, s.times, now), self._rate(s, s.lpos, now)))
        return out

    def table(self, now: float) -> list[str]:
        """The lines of the table (a header, one line per vehicle, the supervisor and its last messages)."""
        lines = [f"{'sysid':>5s} {'mode':<9s} {'armed':<5s} {'state':<9s} {'err[m]':>7s} {'|fhat|':>6s} "
                 f"{'fault':<9s} {'age[s]':>6s} {'msg/s':>6s} {'LPOS Hz':>7s}"]
        for r in self.rows(now):
            err = "-" if math.isnan(r.err_m) else f"{r.err_m:.3f}"
            fh = "-" if math.isnan(r.fhat) else f"{r.fhat:.2f}"
            lines.append(f"{r.sysid:5d} {r.mode:<9s} {'yes' if r.armed else 'no':<5s} {r.status:<9s} {err:>7s} "
                         f"{fh:>6s} {r.fault:<9s} {r.age_s:6.2f} {r.rate_hz:6.1f} {r.lpos_hz:7.1f}")
        sup = self.seen.get(self.supervisor_sysid)
        if sup is None:
            lines.append(f"supervisor (sysid {self.supervisor_sysid}): not seen")
        else:
            lines.append(f"supervisor (sysid {self.supervisor_sysid}): age {now - sup.last_t:.2f} s, "
                         f"{self._rate(sup, sup.times, now):.1f} msg/s")
        for src, text in self.texts:
            lines.append(f"  [{src}] {text}")
        return lines
