"""The asyncio edge of the SITL fleet: UDP endpoints, the simulation clock, ``--speedup`` and ``--lockstep``.

All vehicle logic is in the pure :class:`sitl.vehicle.FleetModel`; this module only moves datagrams between
sockets and the model and decides *when* the model advances.

Port plan (DESIGN §4, PX4's multi-vehicle layout), vehicle k = 0..N, sysid k+1:

* GCS link: binds ``bind:(gcs_base_port + k)`` (18570+k), sends telemetry to ``gcs_addr`` (127.0.0.1:14550).
* Supervisor link: binds ``bind:(sup_base_port + k)`` (14580+k), sends telemetry to
  ``sup_target_host:(sup_target_base_port + k)`` (14540+k). With more than 10 vehicles that plan would reach
  14550 (the GCS port), so then — or when ``sup_single_port`` is set — every vehicle sends to the single port
  ``sup_target_base_port`` and the supervisor demultiplexes by sysid.
* A base port of 0 binds every socket of that link to an ephemeral port (tests); :attr:`Fleet.gcs_ports` and
  :attr:`Fleet.sup_ports` tell which.
* Replies (COMMAND_ACK, PARAM_VALUE, requested messages, refusals) go to the address the request came from;
  telemetry and event STATUSTEXTs go to the link's configured target only.

Clock. Simulation time t = k·dt starts at 0 when the fleet starts. Per step: the model emits sample k
(timers, commands, telemetry); the fleet waits (pacing or lockstep); it processes every datagram already
received; then the model advances one physics step for all vehicles.

* Pacing: step k+1 is due at wall time ``t_start + (k+1)·dt / speedup`` (absolute schedule, no drift; if more
  than 10 steps late, the schedule restarts from now and the overrun is counted).
* Lockstep: when some follower is in OFFBOARD or streaming setpoints (or every follower, with
  ``lockstep_wait_all``), the step waits until each of them has sent a valid setpoint whose ``time_boot_ms``
  equals sample k's, or until ``lockstep_timeout_s`` of wall time (then the last setpoint is used and the
  timeout counted). With nobody to wait for, lockstep paces at ``speedup``.
"""

from __future__ import annotations

import asyncio
import logging
import math
from dataclasses import dataclass, field

from mavform.errors import MavformError
from sitl.vehicle import FleetConfig, FleetModel, Link

log = logging.getLogger(__name__)

SHARED_SUP_PORT_ABOVE = 10     # vehicles: above this, all vehicles send to one supervisor port


class FleetError(MavformError, ValueError):
    """Bad fleet options (the message names the option)."""


@dataclass(frozen=True)
class FleetOptions:
    """Network and clock options of a :class:`Fleet` (the CLI's options; defaults are the port plan)."""

    bind_host: str = "127.0.0.1"
    gcs_addr: tuple[str, int] = ("127.0.0.1", 14550)
    gcs_base_port: int = 18570
    sup_base_port: int = 14580
    sup_target_host: str = "127.0.0.1"
    sup_target_base_port: int = 14540
    sup_single_port: bool = False          # force the single supervisor port (automatic above 10 vehicles)
    speedup: float = 1.0
    lockstep: bool = False
    lockstep_timeout_s: float = 1.0
    lockstep_wait_all: bool = False        # lockstep waits for every follower from t = 0 (deterministic start)
    followers: int | None = None
    rate_hz: float = 50.0                  # LOCAL_POSITION_NED on the supervisor link
    gcs_rate_hz: float = 10.0              # LOCAL_POSITION_NED on the GCS link

    def check(self) -> None:
        if not (self.speedup > 0 and math.isfinite(self.speedup)):
            raise FleetError(f"--speedup: expected a finite number > 0, got {self.speedup}")
        if not (self.lockstep_timeout_s > 0 and math.isfinite(self.lockstep_timeout_s)):
            raise FleetError(f"--lockstep-timeout: expected a number > 0, got {self.lockstep_timeout_s}")
        if not (0 < self.rate_hz <= 1000):
            raise FleetError(f"--rate-hz: expected 0 < rate <= 1000, got {self.rate_hz}")
        for name in ("gcs_base_port", "sup_base_port", "sup_target_base_port"):
            port = getattr(self, name)
            if not 0 <= port <= 65535:
                raise FleetError(f"--{name.replace('_', '-')}: expected a port 0..65535, got {port}")
        if self.followers is not None and self.followers < 1:
            raise FleetError(f"--followers: expected at least 1, got {self.followers}")


@dataclass
class FleetStats:
    steps: int = 0
    datagrams_in: int = 0
    datagrams_out: int = 0
    lockstep_waits: int = 0
    lockstep_timeouts: int = 0
    pacing_overruns: int = 0
    handler_errors: int = 0
    socket_errors: int = 0
    last_error: str = ""
    extra: dict = field(default_factory=dict)


class _Endpoint(asyncio.DatagramProtocol):
    def __init__(self, fleet: "Fleet", index: int, link: Link):
        self.fleet, self.index, self.link = fleet, index, link

    def datagram_received(self, data: bytes, addr) -> None:
        self.fleet._on_datagram(self.index, self.link, data, addr)

    def error_received(self, exc: Exception) -> None:
        self.fleet.stats.socket_errors += 1


class Fleet:
    """The SITL fleet on UDP; an ``async with`` object (every socket closed on exit).

    Parameters
    ----------
    scenario:
        A :class:`~mavform.scenario.Scenario` (``load_scenario()``).
    options:
        :class:`FleetOptions`.

    The clock starts when the ``async with`` block is entered. Useful members: :attr:`model`
    (:class:`~sitl.vehicle.FleetModel`), :attr:`gcs_ports`, :attr:`sup_ports` (bound ports, vehicle order),
    :attr:`sup_targets`, :attr:`stats`, :meth:`run_until`, :meth:`wait_time`, :meth:`stop`.

    Example::

        async with Fleet(load_scenario(), FleetOptions(lockstep=True)) as fleet:
            await fleet.run_until(40.0)
    """

    def __init__(self, scenario, options: FleetOptions = FleetOptions()):
        options.check()
        self.options = options
        self.model = FleetModel(scenario, FleetConfig(options.followers, options.rate_hz, options.gcs_rate_hz))
        n = len(self.model)
        self.single_sup_port = options.sup_single_port or n > SHARED_SUP_PORT_ABOVE
        host = options.sup_target_host
        self.sup_targets = [(host, options.sup_target_base_port + (0 if self.single_sup_port else k))
                            for k in range(n)]
        self.gcs_targets = [tuple(options.gcs_addr)] * n
        self._targets = {Link.GCS: self.gcs_targets, Link.SUPERVISOR: self.sup_targets}
        self._transports: dict[Link, list] = {Link.GCS: [], Link.SUPERVISOR: []}
        self.gcs_ports: list[int] = []
        self.sup_ports: list[int] = []
        self.stats = FleetStats()
        self._pending: set[int] = set()
        self._pending_ms = -1
        self._answered = None
        self._waiters: list[tuple[float, asyncio.Future]] = []
        self._stop = None
        self._tg = None
        self._clock_task = None
        self._stop_at = math.inf

    # -- lifetime ----------------------------------------------------------------------------------------
    async def __aenter__(self) -> "Fleet":
        loop = asyncio.get_running_loop()
        self._stop = asyncio.Event()
        self._answered = asyncio.Event()
        try:
            for link, base, ports in ((Link.GCS, self.options.gcs_base_port, self.gcs_ports),
                                      (Link.SUPERVISOR, self.options.sup_base_port, self.sup_ports)):
                for k in range(len(self.model)):
                    port = 0 if base == 0 else base + k
                    try:
                        transport, _ = await loop.create_datagram_endpoint(
                            lambda k=k, link=link: _Endpoint(self, k, link),
                            local_addr=(self.options.bind_host, port))
                    except OSError as exc:
                        raise FleetError(f"--bind / base port: cannot bind {self.options.bind_host}:{port} "
                                         f"({exc.strerror})") from None
                    self._transports[link].append(transport)
                    ports.append(transport.get_extra_info("sockname")[1])
            self._tg = asyncio.TaskGroup()
            await self._tg.__aenter__()
            self._clock_task = self._tg.create_task(self._clock(), name="sitl-clock")
        except BaseException:
            self._close_sockets()
            raise
        return self

    async def __aexit__(self, exc_type, exc, tb):
        try:
            if self._clock_task is not None:
                self._clock_task.cancel()
            if self._tg is not None:
                await self._tg.__aexit__(exc_type, exc, tb)
        finally:
            self._close_sockets()
            for _, fut in self._waiters:
                if not fut.done():
                    fut.cancel()
        return False

    def _close_sockets(self) -> None:
        for transports in self._transports.values():
            for t in transports:
                t.close()

    def stop(self) -> None:
        """Stop the clock (the fleet keeps its sockets until the ``async with`` block exits)."""
        if self._clock_task is not None:
            self._clock_task.cancel()
        if self._stop is not None:
            self._stop.set()

    # -- time --------------------------------------------------------------------------------------------
    @property
    def t_s(self) -> float:
        return self.model.t_s

    async def wait_time(self, t_s: float) -> None:
        """Return once the simulation has reached sample time ``t_s`` (its telemetry has been sent)."""
        if self.model.t_s >= t_s - 1e-9:
            return
        fut = asyncio.get_running_loop().create_future()
        self._waiters.append((t_s, fut))
        await fut

    async def run_until(self, t_s: float | None = None) -> None:
        """Run until simulation time ``t_s`` (its sample is the last one sent), then stop the clock.

        ``None`` runs until :meth:`stop` or cancellation. The clock cannot be restarted; to keep the fleet
        running while waiting for a time, use :meth:`wait_time`.
        """
        if t_s is not None and math.isfinite(t_s):
            self._stop_at = float(t_s)
            if self.model.t_s >= self._stop_at - 1e-9:
                self.stop()
        await self._stop.wait()

    def _wake_waiters(self) -> None:
        now = self.model.t_s + 1e-9
        keep = []
        for t, fut in self._waiters:
            if t <= now:
                if not fut.done():
                    fut.set_result(None)
            else:
                keep.append((t, fut))
        self._waiters = keep

    # -- datagrams ---------------------------------------------------------------------------------------
    def _send(self, out) -> None:
        transports, targets = self._transports, self._targets
        for index, o in out:
            try:
                transports[o.link][index].sendto(o.data, o.addr or targets[o.link][index])
            except OSError:
                self.stats.socket_errors += 1
        self.stats.datagrams_out += len(out)

    def _on_datagram(self, index: int, link: Link, data: bytes, addr) -> None:
        self.stats.datagrams_in += 1
        try:
            self._send(self.model.receive(index, link, data, addr))
        except Exception as exc:  # noqa: BLE001 - one bad datagram must not stop the fleet; counted and logged
            self.stats.handler_errors += 1
            self.stats.last_error = f"{type(exc).__name__}: {exc}"
            log.exception("vehicle %d: error handling a datagram", index + 1)
            return
        if index in self._pending and self.model.vehicles[index].answered(self._pending_ms):
            self._pending.discard(index)
            if not self._pending:
                self._answered.set()

    async def _drain(self) -> None:
        """Let every datagram already in the socket buffers be processed (one per loop iteration per socket)."""
        while True:
            seen = self.stats.datagrams_in
            await asyncio.sleep(0)
            await asyncio.sleep(0)
            if self.stats.datagrams_in == seen:
                return

    # -- the clock ---------------------------------------------------------------------------------------
    async def _clock(self) -> None:
        loop = asyncio.get_running_loop()
        opts, model = self.options, self.model
        period = model.dt / opts.speedup
        next_wall = loop.time()
        while True:
            self._send(model.begin_sample())
            self._wake_waiters()
            if model.t_s >= self._stop_at - 1e-9:
                self._stop.set()
                return
            waited = False
            if opts.lockstep:
                waiting = model.lockstep_waiting(opts.lockstep_wait_all)
                if waiting:
                    waited = True
                    await self._wait_answers(waiting)
            if waited:
                next_wall = loop.time()
            else:
                next_wall += period
                delay = next_wall - loop.time()
                if delay > 0:
                    await asyncio.sleep(delay)
                elif delay < -10 * period:
                    self.stats.pacing_overruns += 1
                    next_wall = loop.time()
            await self._drain()
            model.advance()
            self.stats.steps += 1

    async def _wait_answers(self, waiting: list[int]) -> None:
        sample_ms = self.model.time_boot_ms
        vehicles = self.model.vehicles
        self._pending = {i for i in waiting if not vehicles[i].answered(sample_ms)}
        self._pending_ms = sample_ms
        self.stats.lockstep_waits += 1
        if self._pending:
            self._answered.clear()
            try:
                async with asyncio.timeout(self.options.lockstep_timeout_s):
                    await self._answered.wait()
            except TimeoutError:
                self.stats.lockstep_timeouts += 1
                for i in self._pending:
                    vehicles[i].counters.lockstep_timeouts += 1
        self._pending = set()
        self._pending_ms = -1
