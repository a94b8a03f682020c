"""The SITL fleet model: every vehicle, their vectorised physics and the simulation clock; pure (no sockets, no clock).

:class:`FleetModel` — the vectorised physics state of every vehicle (:mod:`mavform.plant.physics`), their
faults and wind, and the simulation clock as an integer step counter (``t = k·dt``,
``time_boot_ms = round(k·dt·1000)``). One physics call per step for all vehicles (the hot path). The vehicles
(:class:`sitl.vehicle.Vehicle`) are its MAVLink endpoints; it decides nothing on their behalf.

The asyncio edge (``sitl/fleet.py``) moves bytes between sockets and :meth:`FleetModel.receive`, and drives the
clock with :meth:`FleetModel.begin_sample` (telemetry of the current sample) and :meth:`FleetModel.advance`
(one physics step)::

    model = FleetModel(load_scenario())
    while True:
        send(model.begin_sample())          # timers, commands, telemetry of sample k
        ... deliver datagrams: send(model.receive(i, link, data, addr)) ...
        model.advance()                     # physics k -> k+1 with the commands in force

Start-up: every vehicle is DISARMED at its scenario initial state (``mavform.plant.world.fleet_state``), its physics
frozen but its telemetry streaming. ARM releases it from the next step on; from then its flight time
τ = (number of released steps)·dt drives the leader's reference, the fault schedule and the wind.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mavform.link.codec import mavlink
from mavform.link.signing import GcsPolicy
from mavform.plant import physics
from mavform.plant.trajectory import Reference
from mavform.plant.world import fleet_faults, fleet_state, fleet_wind
from sitl.airframes import RealisticFleet, check_airframe
from sitl.autopilot import Mode
from sitl.fleet_options import FleetError
from sitl.telemetry import Link, Outgoing, Row, basic_rows, telemetry_rows
from sitl.vehicle import Vehicle, VehicleConfig

__all__ = ["FleetConfig", "FleetModel", "Link", "Outgoing"]


def _airframes(name: str, state, scn):
    """The airframe object of ``name`` (not ``ideal``) for the fleet's initial ``state``."""
    if name == "realistic":       # trimmed in the leader's path at t = 0, as a formation already flying it
        return RealisticFleet(state, accel_enu=Reference.from_leader(scn.leader).at(0.0)[2])
    from sitl.jsbsim_fleet import JsbsimFleet        # lazy: jsbsim is an optional extra
    return JsbsimFleet(name.split(":", 1)[1], state, scn)


@dataclass(frozen=True)
class FleetConfig:
    """What the fleet model needs beyond the scenario (signing: :class:`sitl.vehicle.VehicleConfig`)."""

    followers: int | None = None               # None: the scenario's N
    position_rate_supervisor_hz: float = 50.0
    position_rate_gcs_hz: float = 10.0
    signing_key: bytes | None = None           # 32 bytes: every vehicle signs and refuses unsigned commands
    gcs_policy: GcsPolicy = GcsPolicy.WATCH
    signing_timestamp: int = 0                 # the first signing timestamp (10 µs units since 2015)
    autopilot: str = "px4"                     # the autopilot profile (sitl.profiles): px4 | ardupilot
    airframe: str | None = None                # ideal | realistic | jsbsim:<model>; None: the scenario's


#: the most followers a fleet has: every vehicle is a MAVLink system id, 1..255
MAX_FOLLOWERS = 254


class FleetModel:
    """The fleet's vehicles, their vectorised physics and the simulation clock (pure).

    Attributes: ``vehicles`` (leader first), ``state`` (:class:`mavform.plant.physics.State` of every vehicle),
    ``faults``, ``wind``, ``step_index`` k, ``t_s`` = k·dt, ``time_boot_ms`` = round(k·dt·1000).
    """

    def __init__(self, scn, config: FleetConfig = FleetConfig()):
        if config.followers is not None:
            scn = scn.with_followers(int(config.followers))
        if scn.n_followers > MAX_FOLLOWERS:        # the leader is sysid 1, follower i is sysid i + 1
            raise FleetError(f"followers: at most {MAX_FOLLOWERS} (MAVLink sysids 2..255), got {scn.n_followers}")
        self.scenario = scn
        self.config = config
        self.dt = float(scn.dt_s)
        self.state = fleet_state(scn)
        self.faults = fleet_faults(scn)
        self.wind = fleet_wind(scn)
        n = len(self.state)
        self.airframe = check_airframe(config.airframe or scn.control.airframe)
        #: the realistic / JSBSim airframes (sitl/airframes.py); None: the ideal point mass, stepped here
        self.airframes = None if self.airframe == "ideal" else _airframes(self.airframe, self.state, scn)
        self.stalls = self.overbanks = 0
        self._reported = (np.zeros(n, dtype=np.int64), np.zeros(n, dtype=np.int64))
        vcfg = VehicleConfig(self.dt, config.position_rate_supervisor_hz, config.position_rate_gcs_hz,
                             config.signing_key, config.gcs_policy, config.signing_timestamp, config.autopilot,
                             self.airframe)
        self.vehicles = [Vehicle(k, scn, self.faults, self.wind, vcfg) for k in range(n)]
        if self.airframes is not None:               # the wrappers give / read per-vehicle state (their bind)
            self.airframes.bind(self)
        self.step_index = 0
        self.released_steps = np.zeros(n, dtype=np.int64)
        self.u = np.zeros((n, 3))                 # command in force for the step that starts at this sample
        self.saturated_steps = np.zeros(n, dtype=np.int64)
        self._clamped_echo: dict | None = None    # vehicle -> the acceleration flown where the envelope clamped
        self._sampled = False
        self._lockstep_silent: dict[int, tuple] = {}     # follower -> its answer_marks when a wait timed out

    def __len__(self) -> int:
        return len(self.vehicles)

    @property
    def t_s(self) -> float:
        return self.step_index * self.dt

    @property
    def time_boot_ms(self) -> int:
        return round(self.step_index * self.dt * 1000)

    def flight_times(self) -> np.ndarray:
        """τ of every vehicle, s: released steps · dt."""
        return self.released_steps * self.dt

    # -- the loop ----------------------------------------------------------------------------------------
    def receive(self, index: int, link: Link, data: bytes, addr=None, now_ts: int | None = None
                ) -> list[tuple[int, Outgoing]]:
        """A datagram for vehicle ``index`` on ``link``; returns (index, :class:`Outgoing`) pairs. ``now_ts``: the
        edge's wall clock in signing units (with signing)."""
        return [(index, o) for o in self.vehicles[index].receive(data, link, addr, self.t_s, now_ts)]

    def signing_timestamp(self) -> int:
        """The latest signing timestamp any vehicle used (what the edge persists); 0 without signing."""
        return max((v.signer.timestamp for v in self.vehicles if v.signer is not None), default=0)

    def _commands(self, only_dirty: bool) -> None:
        pos, vel = self.state.position, self.state.velocity
        now = self.t_s
        for i, v in enumerate(self.vehicles):
            if v.flies_setpoint(now):
                self.u[i] = v.setpoint_enu
            elif not only_dirty or v.command_dirty:
                u = v.own_command(pos[i], vel[i])
                if not np.isfinite(u).all():    # a target no input check caught: fly straight, never stop the fleet
                    v.counters.commands_nonfinite += 1
                    u = np.zeros(3)
                self.u[i] = u

    def begin_sample(self, now_ts: int | None = None) -> list[tuple[int, Outgoing]]:
        """Timers, commands and the telemetry of the current sample k (call once per sample); ``now_ts``: the
        edge's wall clock in signing units (the signed telemetry's timestamps are at least that)."""
        if now_ts is not None:
            for v in self.vehicles:
                if v.signer is not None:
                    v.signer.advance(now_ts)
        now = self.t_s
        t_ms = self.time_boot_ms
        out: list[tuple[int, Outgoing]] = []
        tau = self.flight_times().tolist()
        for i, v in enumerate(self.vehicles):
            v.flight_time_s = tau[i]
            for o in v.check_timers(now):
                out.append((i, o))
        self._commands(only_dirty=False)
        af = self.airframes
        if af is None:
            echo, attitude = self.u, None
            if self._clamped_echo:                    # the envelope clamped some command over the last step
                echo = self.u.copy()
                for i, flown in self._clamped_echo.items():
                    echo[i] = flown
        else:
            echo, attitude = af.echo_enu.copy(), af.attitude()
            echo[0] = self.u[0]                       # the leader echoes its command (the feed-forward)
            out += self._airframe_events()
        basic, accel_ned = basic_rows(self.state, echo)
        cache = {}

        def row_of(i):
            def row():
                if "full" not in cache:
                    cache["full"] = telemetry_rows(self.state, self.u, attitude)
                return cache["full"][i]
            return row
        for i, v in enumerate(self.vehicles):
            for o in v.tele.due(t_ms, Row(basic[i], row_of(i)), accel_ned[i]):
                out.append((i, o))
        self._sampled = True
        return out

    def lockstep_waiting(self, wait_all: bool = False) -> list[int]:
        """Followers that must answer the current sample in lockstep (streaming, answering with SYSTEM_TIME, or in
        PX4's OFFBOARD, which needs a stream; all if asked). An ArduPlane in GUIDED without any of these loiters
        on its own: nobody to wait for. Nor is a follower that let a wait time out (:meth:`lockstep_timed_out`)
        and has sent nothing since: a supervisor that has gone would otherwise hold every step for the timeout
        until its stream is 0.5 s of *simulation* time old (25 s of wall at 1 s per step; the fleet paces at
        ``--speedup`` instead, its HEARTBEATs on time)."""
        now = self.t_s
        silent = self._lockstep_silent
        return [i for i, v in enumerate(self.vehicles[1:], start=1)
                if (wait_all or v.streaming(now) or v.ticking(now)
                    or (v.autopilot.mode is Mode.OFFBOARD and v.profile.offboard_needs_stream))
                and silent.get(i) != v.answer_marks]

    def lockstep_timed_out(self, indices) -> None:
        """Followers that did not answer a lockstep wait: not waited for again until they send a setpoint or a
        SYSTEM_TIME (:attr:`sitl.vehicle.Vehicle.answer_marks` moves)."""
        for i in indices:
            self._lockstep_silent[i] = self.vehicles[i].answer_marks

    def advance(self) -> None:
        """One physics step k -> k+1 for the whole fleet, with the commands in force (one vectorised call)."""
        if not self._sampled:
            self.begin_sample_silent()
        self._commands(only_dirty=True)
        released = np.fromiter((v.autopilot.armed for v in self.vehicles), bool, len(self.vehicles))
        if released.any():
            tau = self.flight_times()
            u = self.u
            accel = u + self.faults.total(u, tau) + self.wind.value(tau)
            old = self.state
            if self.airframes is not None:
                self._step_airframes(released, tau)
                return
            new, saturated = physics.step(old, accel, self.dt)
            clamped = saturated & released
            self._clamped_echo = self._healthy_clamped(old, u, clamped)
            if not released.all():
                frozen = ~released
                new.position[frozen] = old.position[frozen]
                new.speed[frozen] = old.speed[frozen]
                new.phi[frozen] = old.phi[frozen]
                new.mu[frozen] = old.mu[frozen]
            self.state = new
            self.saturated_steps += clamped
            self.wind.advance(self.dt, mask=released)
            self.released_steps += released
            for v, tau_i in zip(self.vehicles, self.flight_times().tolist()):
                v.flight_time_s = tau_i
        self.step_index += 1
        self._sampled = False

    def _healthy_clamped(self, old: physics.State, u: np.ndarray, clamped: np.ndarray) -> dict | None:
        """Follower rows whose step touched the envelope (``clamped``; the leader's target is its feed-forward,
        not an echo): the acceleration a healthy airframe (no fault, no wind) flew
        with their command from the same state — what their echo reports instead of the command, so that the
        supervisor's detector is told what was flown (the envelope clamped it), not what was asked. A row whose
        healthy twin did not touch the envelope (the fault or the wind took the vehicle there) flew its command
        and echoes it: Δv/dt over a curved step is the command only to ≈ 1e-3 m/s², which the supervisor read as a
        setpoint nobody sent. None: none touched it (the usual case; the echo is the command, byte for byte)."""
        rows = np.flatnonzero(clamped[1:]) + 1
        if not rows.size:
            return None
        twin, touched = physics.step(physics.State.from_packed(old.x[rows]), u[rows], self.dt)
        if not touched.any():       # the fault or the wind took it to the envelope: a healthy one flew u itself
            return None
        rows, flown = rows[touched], ((twin.velocity - old.velocity[rows]) / self.dt)[touched]
        return dict(zip(rows.tolist(), flown))

    def _step_airframes(self, released: np.ndarray, tau: np.ndarray) -> None:
        """One step of the realistic / JSBSim airframes (sitl/airframes.py): what each vehicle's autopilot
        forces (attitude targets) or flies itself (its command u through its inner loop)."""
        now = self.t_s
        vel = self.state.velocity
        course = np.arctan2(vel[:, 0], vel[:, 1])              # from north toward east
        targets = np.array([v.attitude_targets(now, float(course[i])) for i, v in enumerate(self.vehicles)])
        self.state = self.airframes.step(self.u, targets, self.faults, self.wind, tau, released, self.dt)
        self.wind.advance(self.dt, mask=released)
        self.released_steps += released
        tau = self.flight_times()
        up = self.state.position[:, 2].tolist()
        for i, v in enumerate(self.vehicles):
            v.flight_time_s = float(tau[i])
            v.current_alt_m = up[i]
        self.step_index += 1
        self._sampled = False

    def _airframe_events(self) -> list[tuple[int, Outgoing]]:
        """A STATUSTEXT per new stall or over-bank (counted in ``stalls`` / ``overbanks``)."""
        af, out = self.airframes, []
        for kind, counts, seen in (("stall", af.stall_events, self._reported[0]),
                                   ("over-bank", af.overbank_events, self._reported[1])):
            for i in np.flatnonzero(counts > seen).tolist():
                new = int(counts[i] - seen[i])
                seen[i] = counts[i]
                if kind == "stall":
                    self.stalls += new
                else:
                    self.overbanks += new
                texts: list = []
                self.vehicles[i]._text(texts, mavlink.MAV_SEVERITY_CRITICAL,
                                       f"{kind} at {self.t_s:.2f} s (airframe {self.airframe})")
                out += [(i, o) for o in texts]
        return out

    def begin_sample_silent(self) -> None:
        """Run a sample's timers and commands without telemetry (a model stepped without the edge)."""
        self.begin_sample()
