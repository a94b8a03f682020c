"""The supervisor machine and the fleet model joined by a function that moves bytes: no socket, no clock.

:class:`PeerPair` runs the pure :class:`~mavform.supervisor.machine.SupervisorMachine` against ``sitl``'s pure
fleet model in lockstep simulated time (the fleet's sample k is answered before step k → k+1), byte for byte as
over UDP. The wall clock the machine needs for its set deadline and its HEARTBEAT is simulated too: it equals the
simulation time, plus the set deadline when a set is waited out. Every mode change of every vehicle is recorded
with its simulation time (:attr:`PeerPair.modes`), so tests assert on when something happened, not on when a poll
noticed it.

``drop(k, t_s)`` decides whether vehicle k's supervisor-link datagram of sample time ``t_s`` is lost.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from mavform.supervisor.machine import SupervisorMachine
from mavform.supervisor.state import GCS_LINK, StatusText, SupervisorOptions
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
    drop: object = None              # (k, t_s) -> bool
    followers: int | None = None

    def __post_init__(self):
        self.fleet = FleetModel(self.scn, FleetConfig(self.followers))
        self.machine: SupervisorMachine | None = None
        self.start_supervisor()
        self.modes: list[ModeChange] = []
        self.events: list = []           # every machine event, in order
        self.gcs_datagrams = 0
        self.setpoints_to: dict[int, int] = {}      # vehicle k -> setpoint-bearing datagrams received
        self._last = [(v.mode, v.autopilot.armed) for v in self.fleet.vehicles]

    # -- the peers ---------------------------------------------------------------------------------------
    def start_supervisor(self, machine: SupervisorMachine | None = None) -> SupervisorMachine:
        self.machine = machine or SupervisorMachine(self.scn, self.gains, self.options, duration_s=self.duration_s)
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
            self._to_machine(k, o.data, now_s)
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
        fleet.advance()

    def run_until(self, t_s: float) -> None:
        while self.fleet.t_s < t_s - 1e-9:
            self.step()

    # -- reading what happened ---------------------------------------------------------------------------
    def texts(self) -> list[StatusText]:
        return [e for e in self.events if isinstance(e, StatusText)]

    def first_text(self, fragment: str) -> StatusText | None:
        return next((e for e in self.texts() if fragment in e.text), None)

    def mode_changes(self, k: int, mode: Mode | None = None) -> list[ModeChange]:
        return [c for c in self.modes if c.k == k and (mode is None or c.mode is mode)]
