"""The supervisor machine and the fleet model joined by a function that moves bytes: no socket, no clock.

:class:`PeerPair` runs the pure :class:`~mavform.supervisor.machine.SupervisorMachine` against ``sitl``'s pure
fleet model in lockstep simulated time (the fleet's sample k is answered before step k → k+1), byte for byte as
over UDP. The wall clock the machine needs for its set deadline and its HEARTBEAT is simulated too: it equals the
simulation time, plus the set deadline when a set is waited out. Every mode change of every vehicle is recorded
with its simulation time (:attr:`PeerPair.modes`), so tests assert on when something happened, not on when a poll
noticed it.

``drop(k, t_s)`` decides whether vehicle k's supervisor-link datagram of sample time ``t_s`` is lost;
``drop_down(k, t_s, data)`` whether the machine's datagram ``data`` to vehicle k is.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from mavform.link.codec import MavCodec, mavlink
from mavform.link.modes import PX4_MODES
from mavform.scenario import load_scenario
from mavform.supervisor.machine import SupervisorMachine
from mavform.supervisor.state import GCS_LINK, StatusText, SupervisorOptions
from mavform.supervisor.tlog import TlogWriter
from sitl.autopilot import Mode
from sitl.fleet_model import FleetConfig, FleetModel, Link

VEHICLE_BASE_PORT = 20000           # fake source addresses: vehicle k is 127.0.0.1:(VEHICLE_BASE_PORT + k)


@dataclass
class ModeChange:
    t_s: float
    k: int
    mode: Mode
    armed: bool


@dataclass
class PeerPair:
    scn: object
    gains: object
    options: SupervisorOptions = field(default_factory=lambda: SupervisorOptions(set_timeout_s=0.01))
    duration_s: float | None = None
    drop: object = None              # (k, t_s) -> bool: the vehicle's telemetry datagram is lost
    delay: object = None             # (k, t_s) -> int: steps the machine's datagrams to vehicle k are late
    telemetry_delay: object = None   # (k, t_s) -> int: steps vehicle k's telemetry to the machine is late
    drop_down: object = None         # (k, t_s, data) -> bool: the machine's datagram to vehicle k is lost
    followers: int | None = None
    tlog: object = None              # a path: every supervisor's log packets written there (read_runlog reads it)
    fleet_signing_key: bytes | None = None     # the fleet signs and refuses unsigned commands (FleetConfig)
    fleet_rate_hz: float = 50.0      # the fleet's LOCAL_POSITION_NED rate on the supervisor link (--rate-hz)
    fleet_scn: object = None         # the fleet's own scenario (None: ``scn``), e.g. another sample period

    def __post_init__(self):
        self._tlog = TlogWriter(self.tlog) if self.tlog is not None else None
        self.fleet = FleetModel(self.fleet_scn or self.scn,
                                FleetConfig(self.followers, self.fleet_rate_hz, signing_key=self.fleet_signing_key,
                                            signing_timestamp=1 << 40 if self.fleet_signing_key else 0))
        self.machine: SupervisorMachine | None = None
        self.start_supervisor()
        self.modes: list[ModeChange] = []
        self.events: list = []           # every machine event, in order
        self.gcs_datagrams = 0
        self.setpoints_to: dict[int, int] = {}      # vehicle k -> setpoint-bearing datagrams received
        self.reset_separation()
        self._last = [(v.mode, v.autopilot.armed) for v in self.fleet.vehicles]
        self._late: list[tuple[int, int, object]] = []     # (due step, vehicle, datagram)
        self._late_up: list[tuple[int, int, bytes]] = []   # (due step, vehicle, telemetry)

    # -- the peers ---------------------------------------------------------------------------------------
    def start_supervisor(self, machine: SupervisorMachine | None = None) -> SupervisorMachine:
        self.machine = machine or SupervisorMachine(self.scn, self.gains, self.options, duration_s=self.duration_s)
        self.machine.outbox.logging = self._tlog is not None
        return self.machine

    def stop_supervisor(self, *, clean: bool) -> None:
        """The supervisor stops: cleanly (its hold commands go out) or dead (nothing more)."""
        if clean and self.machine is not None:
            self.machine.close()
            self._pump()
        self.machine = None

    @property
    def t_s(self) -> float:
        return self.fleet.t_s

    @staticmethod
    def addr(k: int) -> tuple[str, int]:
        return ("127.0.0.1", VEHICLE_BASE_PORT + k)

    # -- moving bytes ------------------------------------------------------------------------------------
    def _to_machine(self, k: int, data: bytes, now_s: float) -> None:
        if self.machine is not None:
            self.machine.receive_datagram(data, self.addr(k), now_s, 0)

    def _pump(self) -> None:
        """Deliver what the machine sends to the vehicles (and their answers back), until quiet."""
        m = self.machine
        while m is not None:
            out = m.datagrams_to_send()
            self.events.extend(m.events())
            if not out:
                return
            for d in out:
                if d.via == GCS_LINK:
                    self.gcs_datagrams += 1
                    continue
                k = d.addr[1] - VEHICLE_BASE_PORT
                if self.drop_down is not None and self.drop_down(k, self.t_s, d.data):
                    continue
                late = self.delay(k, self.t_s) if self.delay is not None else 0
                if late > 0:
                    self._late.append((self.fleet.step_index + late, k, d))
                    continue
                self._deliver(k, d)

    def _deliver(self, k: int, d) -> None:
        if d.sysid >= 2:
            self.setpoints_to[k] = self.setpoints_to.get(k, 0) + 1
        for _, o in self.fleet.receive(k, Link.SUPERVISOR, d.data, d.addr):
            if o.link is Link.SUPERVISOR:
                self._to_machine(k, o.data, self.t_s)

    def step(self) -> None:
        """One sample: the fleet's telemetry to the machine, its answers back, then one physics step."""
        fleet = self.fleet
        now_s = fleet.t_s
        for k, o in fleet.begin_sample():
            if o.link is not Link.SUPERVISOR or (self.drop is not None and self.drop(k, now_s)):
                continue
            late = self.telemetry_delay(k, now_s) if self.telemetry_delay is not None else 0
            if late > 0:
                self._late_up.append((fleet.step_index + late, k, o.data))
                continue
            self._to_machine(k, o.data, now_s)
        if self._late_up:
            due = [x for x in self._late_up if x[0] <= fleet.step_index]
            self._late_up = [x for x in self._late_up if x[0] > fleet.step_index]
            for _, k, data in due:
                self._to_machine(k, data, now_s)
        self._pump()
        if self._late:
            due = [x for x in self._late if x[0] <= fleet.step_index]
            self._late = [x for x in self._late if x[0] > fleet.step_index]
            for _, k, d in due:
                self._deliver(k, d)
            self._pump()
        m = self.machine
        if m is not None:
            if m.table.pending_T is not None:        # a set waits for a lost datagram: its wall deadline passes
                now_s = max(now_s, m.next_timer())
            if m.next_timer() <= now_s:
                m.handle_timer(now_s)
            self._pump()
        for k, v in enumerate(fleet.vehicles):        # what changed while sample k was handled, at its time
            state = (v.mode, v.autopilot.armed)
            if state != self._last[k]:
                self.modes.append(ModeChange(fleet.t_s, k, v.mode, v.autopilot.armed))
                self._last[k] = state
        if self._tlog is not None and m is not None:
            self._tlog.write_many(m.packets_to_log(), int(round(now_s * 1e6)))
        fleet.advance()
        p = fleet.state.position
        d = np.linalg.norm(p[:, None, :] - p[None, :, :], axis=2)
        d[np.diag_indices(len(p))] = np.inf
        np.minimum(self.min_pair_m, d, out=self.min_pair_m)

    def close_tlog(self) -> None:
        if self._tlog is not None:
            if self.machine is not None:
                self._tlog.write_many(self.machine.packets_to_log(), int(round(self.t_s * 1e6)))
            self._tlog.close()

    def run_until(self, t_s: float) -> None:
        while self.fleet.t_s < t_s - 1e-9:
            self.step()

    def _from_gcs(self, k: int, data: bytes, codec: MavCodec) -> list:
        """A ground station's datagram to vehicle k on its GCS link: what the vehicle sends on its supervisor
        link meanwhile (a changed parameter's broadcast, a text) reaches the machine, as over UDP; returns the
        messages it answers on the GCS link."""
        answers = []
        for _, o in self.fleet.receive(k, Link.GCS, data, ("127.0.0.1", 14550)):
            if o.link is Link.SUPERVISOR:
                self._to_machine(k, o.data, self.t_s)
            elif o.link is Link.GCS:
                answers.extend(codec.decode(o.data))
        self._pump()
        return answers

    def gcs_command(self, k: int, command: int, *params) -> list[int]:
        """A COMMAND_LONG from a ground station (sysid 255) to vehicle k on its GCS link; the ACK results."""
        codec = MavCodec(255, mavlink.MAV_COMP_ID_MISSIONPLANNER)
        p = list(params) + [0.0] * (7 - len(params))
        data = codec.encode(mavlink.MAVLink_command_long_message(k + 1, 1, command, 0, *p))
        return [msg.result for msg in self._from_gcs(k, data, codec)
                if msg.get_type() == "COMMAND_ACK" and msg.command == command]

    def gcs_param_set(self, k: int, name: str, value: float) -> None:
        """A ground station's PARAM_SET, encoded as a GCS encodes for this vehicle (an INT32 parameter bytewise
        on PX4, a C cast on ArduPilot: a REAL32 2.0 for SIM_FLT_SHAPE was refused as 1073741824)."""
        from mavform.link.params import encode_param

        codec = MavCodec(255, mavlink.MAV_COMP_ID_MISSIONPLANNER)
        table = self.fleet.vehicles[k].parameters
        spec = table.spec(name) if name in table else None
        raw, kind = float(value), mavlink.MAV_PARAM_TYPE_REAL32
        if spec is not None and spec.is_int:
            raw, kind = encode_param(value, True, table.encoding), spec.mav_type
        self._from_gcs(k, codec.encode(mavlink.MAVLink_param_set_message(k + 1, 1, name.encode(), raw, kind)), codec)

    def gcs_set_mode(self, k: int, name: str) -> list[int]:
        main, sub = PX4_MODES[name]
        return self.gcs_command(k, mavlink.MAV_CMD_DO_SET_MODE, float(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED),
                                float(main), float(sub))

    def gcs_arm(self, k: int, arm: bool = True, force: bool = False) -> list[int]:
        return self.gcs_command(k, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0 if arm else 0.0,
                                21196.0 if force else 0.0)

    # -- reading what happened ---------------------------------------------------------------------------
    def reset_separation(self) -> None:
        n = len(self.fleet.vehicles)
        self.min_pair_m = np.full((n, n), np.inf)     # the closest each pair of vehicles came since the reset

    def min_separation(self, vehicles=None) -> float:
        """The closest any two of ``vehicles`` (indices k; all if None) came since the last reset, m."""
        ks = list(range(len(self.fleet.vehicles))) if vehicles is None else list(vehicles)
        return float(self.min_pair_m[np.ix_(ks, ks)].min())

    def texts(self) -> list[StatusText]:
        return [e for e in self.events if isinstance(e, StatusText)]

    def first_text(self, fragment: str) -> StatusText | None:
        return next((e for e in self.texts() if fragment in e.text), None)

    def texts_about(self, uav: int, fragment: str = "") -> list[StatusText]:
        return [e for e in self.texts() if e.text.startswith(f"UAV {uav}:") and fragment in e.text]

    def mode_changes(self, k: int, mode: Mode | None = None) -> list[ModeChange]:
        return [c for c in self.modes if c.k == k and (mode is None or c.mode is mode)]


def short(duration_s: float, *, faults=None, scn=None):
    """``scn`` (default: the built-in scenario) flown for ``duration_s``; ``faults`` replaces its faults."""
    scn = dataclasses.replace(scn or load_scenario(), duration_s=duration_s)
    return scn if faults is None else dataclasses.replace(scn, faults=tuple(faults))
