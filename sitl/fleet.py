"""The asyncio edge of the SITL fleet: UDP endpoints, the simulation clock, ``--speedup`` and ``--lockstep``.

All vehicle logic is in the pure :class:`sitl.fleet_model.FleetModel`; this module only moves datagrams between
sockets and the model and decides *when* the model advances.

Port plan (DESIGN §4, PX4's multi-vehicle layout; the numbers and the rule are :mod:`mavform.link.ports`),
vehicle k = 0..N, sysid k+1:

* GCS link: binds ``bind:(gcs_base_port + k)`` (18570+k), sends telemetry to ``gcs_addr`` (127.0.0.1:14550).
* Supervisor link: binds ``bind:(sup_base_port + k)`` (14580+k), sends telemetry to
  ``sup_target_host:(sup_target_base_port + k)`` (14540+k). With more than
  :data:`~mavform.link.ports.MAX_PER_VEHICLE_PORTS` (10) vehicles that plan would reach 14550 (the GCS port), so
  then — or when ``sup_single_port`` is set — every vehicle sends to the single port ``sup_target_base_port`` and
  the supervisor demultiplexes by sysid.
* A base port of 0 binds every socket of that link to an ephemeral port (tests); :attr:`Fleet.gcs_ports` and
  :attr:`Fleet.sup_ports` tell which.
* Replies (COMMAND_ACK, PARAM_VALUE, requested messages, refusals) go to the address the request came from;
  telemetry and event STATUSTEXTs to the link's target (a name looked up once per ``mavform.hostnames.TTL_S``).

Clock. Simulation time t = k·dt starts at 0 when the fleet starts. Per step: the model emits sample k
(timers, commands, telemetry); the fleet waits (pacing or lockstep); it processes every datagram already
received; then the model advances one physics step for all vehicles.

* Pacing: step k+1 is due at wall time ``t_start + (k+1)·dt / speedup`` (absolute schedule, no drift; if more
  than 10 steps late, the schedule restarts from now and the overrun is counted). When the period is at least
  :data:`PRECISE_PERIOD_S` (real time up to ``--speedup 4``), the sample is computed ahead — datagrams drained,
  physics stepped, telemetry packed — a *lead* before its tick (the recent compute time + :data:`LEAD_SLACK_S`,
  at most half a period), and the whole fleet's telemetry goes out in one burst at the tick: a coarse asyncio
  sleep, then a short spin on the clock (at most :data:`FINE_WAIT_S`) onto the tick. Datagrams that arrive within
  the lead of a tick apply one step later. With shorter periods the sample is computed at its tick.
  On a loaded machine the wake-up onto a tick is what goes late; ``rt_priority`` (``--rt-priority``) runs the
  event loop's thread SCHED_FIFO (Linux; for real-time pacing — a busy lockstep run would hold a core).
* Lockstep: when some follower is in OFFBOARD or streaming setpoints (or every follower, with
  ``lockstep_wait_all``), the step waits until each of them has sent a valid setpoint whose ``time_boot_ms``
  equals sample k's, or until ``lockstep_timeout_s`` of wall time (then the last setpoint is used and the
  timeout counted, and those followers are not waited for again until they send: a supervisor that has gone
  costs one timeout, not one per step). With nobody to wait for, lockstep paces at ``speedup``.
"""

from __future__ import annotations

import asyncio
import collections
import logging
import math
import os
import select
import time

from mavform import keyfile
from mavform.hostnames import HostNames
from mavform.link import ports
from mavform.link.signing import GcsPolicy, timestamp_of_unix_s
from sitl.fleet_model import FleetConfig, FleetModel, Link
from sitl.fleet_options import FleetError, FleetOptions, FleetStats  # noqa: F401 - re-exported (sitl.fleet API)
from sitl.fleet_sockets import Endpoint, open_socket

log = logging.getLogger(__name__)

PRECISE_PERIOD_S = 0.005       # pacing periods at least this long: compute ahead, send in a burst at the tick
LEAD_SLACK_S = 0.0025          # lead = recent compute time + this (asyncio's sleep wakes up to ~1 ms late)
FINE_WAIT_S = 0.001            # the last part of the wait onto a tick is a spin on the clock (at most this)


class Fleet:
    """The SITL fleet on UDP; an ``async with`` object (every socket closed on exit).

    Parameters
    ----------
    scenario:
        A :class:`~mavform.scenario.Scenario` (``load_scenario()``).
    options:
        :class:`FleetOptions`.

    The clock starts when the ``async with`` block is entered. Useful members: :attr:`model`
    (:class:`~sitl.fleet_model.FleetModel`), :attr:`gcs_ports`, :attr:`sup_ports` (bound ports, vehicle order),
    :attr:`sup_targets`, :attr:`stats`, :meth:`run_until`, :meth:`wait_time`, :meth:`stop`.

    Example::

        async with Fleet(load_scenario(), FleetOptions(lockstep=True)) as fleet:
            await fleet.run_until(40.0)
    """

    def __init__(self, scenario, options: FleetOptions = FleetOptions()):
        options.check()
        self.options = options
        key = ts0 = None
        if options.signing_key is not None:
            key = keyfile.load_key(options.signing_key)
            ts0 = keyfile.start_timestamp(options.signing_key)
        self.signing = key is not None
        self.model = FleetModel(scenario, FleetConfig(options.followers, options.rate_hz, options.gcs_rate_hz, key,
                                                      GcsPolicy(options.gcs_signing), ts0 or 0,
                                                      options.autopilot, options.airframe))
        self._ts_saved_at = -math.inf        # wall time of the last save of the signing timestamp
        n = len(self.model)
        self.single_sup_port = ports.is_shared(n, True if options.sup_single_port else None)
        host, base = options.sup_target_host, options.sup_target_base_port
        self.sup_targets = [(host, ports.supervisor_port(base, k, self.single_sup_port)) for k in range(n)]
        self.gcs_targets = [tuple(options.gcs_addr)] * n
        self._targets = {Link.GCS: self.gcs_targets, Link.SUPERVISOR: self.sup_targets}
        self._names = HostNames([options.gcs_addr[0], host]) or None    # the names among them (None: numeric)
        self._transports: dict[Link, list[Endpoint]] = {Link.GCS: [], Link.SUPERVISOR: []}
        self._by_fd: dict[int, Endpoint] = {}
        self._loop = None
        self.gcs_ports: list[int] = []
        self.sup_ports: list[int] = []
        self.stats = FleetStats()
        self._pending: set[int] = set()
        self._pending_ms = -1
        self._answered: asyncio.Future | None = None
        self._wait_until = 0.0                 # loop time at which the lockstep wait in progress times out
        self._watchdog: asyncio.TimerHandle | None = None
        self._poller = None              # epoll of every socket: is anything waiting to be read?
        self._sent_t_s = 0.0             # sample time of the last telemetry sent (the fleet's clock)
        self._compute_s = 0.0            # decaying maximum of the recent per-step compute time (pacing lead)
        self._saved_sched = None         # (policy, priority) to restore when rt_priority was applied
        #: paced mode with a lead: how late each burst started after its tick, s (the last 3000 steps)
        self.tick_lateness_s: collections.deque = collections.deque(maxlen=3000)
        self._waiters: list[tuple[float, asyncio.Future]] = []
        self._stop = None
        self._tg = None
        self._clock_task = None
        self._stop_at = math.inf

    # -- lifetime ----------------------------------------------------------------------------------------
    async def __aenter__(self) -> "Fleet":
        loop = self._loop = asyncio.get_running_loop()
        self._stop = asyncio.Event()
        try:
            for link, base, bound in ((Link.GCS, self.options.gcs_base_port, self.gcs_ports),
                                      (Link.SUPERVISOR, self.options.sup_base_port, self.sup_ports)):
                for k in range(len(self.model)):
                    port = 0 if base == 0 else base + k
                    try:
                        ep = Endpoint(self, k, link, open_socket(self.options.bind_host, port))
                    except OSError as exc:
                        raise FleetError(f"--bind / base port: cannot bind {self.options.bind_host}:{port} "
                                         f"({exc.strerror})") from None
                    self._transports[link].append(ep)
                    self._by_fd[ep.fd] = ep
                    loop.add_reader(ep.fd, ep.read)
                    bound.append(ep.port)
            self._open_poller()
            self._set_rt_priority()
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
            self._restore_sched()
            self._save_timestamp()
            for _, fut in self._waiters:
                if not fut.done():
                    fut.cancel()
        return False

    def _close_sockets(self) -> None:
        if self._watchdog is not None:
            self._watchdog.cancel()
            self._watchdog = None
        loop = self._loop
        for transports in self._transports.values():
            for t in transports:
                if loop is not None and not loop.is_closed() and t.sock.fileno() >= 0:
                    loop.remove_reader(t.fd)
                t.close()
        if self._poller is not None:
            self._poller.close()
            self._poller = None

    def _set_rt_priority(self) -> None:
        """``rt_priority`` > 0: SCHED_FIFO for this thread (the event loop's), restored on exit. A shared or
        loaded machine otherwise delays the wake-up onto a tick by milliseconds; the fleet's own CPU use is
        unchanged. Refused by the OS (no privilege): a warning, and the fleet runs at normal priority."""
        prio = self.options.rt_priority
        if not prio:
            return
        if not hasattr(os, "sched_setscheduler"):
            log.warning("--rt-priority: not supported on this platform; running at normal priority")
            self.stats.extra["rt_priority"] = "unsupported"
            return
        try:
            saved = (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority)
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))
        except OSError as exc:
            log.warning("--rt-priority %d refused (%s); running at normal priority", prio, exc.strerror)
            self.stats.extra["rt_priority"] = f"refused: {exc.strerror}"
            return
        self._saved_sched = saved
        self.stats.extra["rt_priority"] = prio

    def _restore_sched(self) -> None:
        if self._saved_sched is not None:
            policy, prio = self._saved_sched
            self._saved_sched = None
            try:
                os.sched_setscheduler(0, policy, os.sched_param(prio))
            except OSError:
                log.warning("could not restore the scheduling policy after --rt-priority")

    def _open_poller(self) -> None:
        if not hasattr(select, "epoll"):     # elsewhere: drain by yielding to the loop, as before
            return
        self._poller = select.epoll()
        for transports in self._transports.values():
            for t in transports:
                self._poller.register(t.fd, select.EPOLLIN)

    def stop(self) -> None:
        """Stop the clock (the fleet keeps its sockets until the ``async with`` block exits)."""
        if self._clock_task is not None:
            self._clock_task.cancel()
        if self._stop is not None:
            self._stop.set()

    # -- time --------------------------------------------------------------------------------------------
    @property
    def t_s(self) -> float:
        """Sample time of the last telemetry sent (the model may already have computed the next sample)."""
        return self._sent_t_s

    async def wait_time(self, t_s: float) -> None:
        """Return once the simulation has reached sample time ``t_s`` (its telemetry has been sent)."""
        if self._sent_t_s >= t_s - 1e-9:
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
            if self._sent_t_s >= self._stop_at - 1e-9:
                self.stop()
        await self._stop.wait()

    def _wake_waiters(self) -> None:
        if not self._waiters:
            return
        now = self._sent_t_s + 1e-9
        keep = []
        for t, fut in self._waiters:
            if t <= now:
                if not fut.done():
                    fut.set_result(None)
            else:
                keep.append((t, fut))
        self._waiters = keep

    # -- signing ----------------------------------------------------------------------------------------
    def _now_ts(self) -> int | None:
        """The wall clock in signing units (None without signing: the model then needs no clock)."""
        return timestamp_of_unix_s(time.time()) if self.signing else None

    def _save_timestamp(self, every_s: float = 0.0) -> None:
        """Persist the vehicles' latest signing timestamp (``KEY.ts``), at most every ``every_s`` wall seconds."""
        if not self.signing:
            return
        now = time.monotonic()
        if now - self._ts_saved_at >= every_s:
            self._ts_saved_at = now
            keyfile.save_timestamp(self.options.signing_key, self.model.signing_timestamp())

    # -- datagrams ---------------------------------------------------------------------------------------
    def _send(self, out) -> None:
        transports, targets, names = self._transports, self._targets, self._names
        for index, o in out:
            addr = o.addr or targets[o.link][index]     # a configured name: looked up once per TTL
            if names is not None and (addr := names.address(addr)) is None:
                self.stats.socket_errors += 1              # it does not resolve (now): nothing sent
                continue
            try:
                transports[o.link][index].sock.sendto(o.data, addr)
            except OSError:
                self.stats.socket_errors += 1
        self.stats.datagrams_out += len(out)

    def _on_datagram(self, index: int, link: Link, data: bytes, addr) -> None:
        self.stats.datagrams_in += 1
        try:
            self._send(self.model.receive(index, link, data, addr, self._now_ts()))
        except Exception as exc:  # noqa: BLE001 - one bad datagram must not stop the fleet; counted and logged
            self.stats.handler_errors += 1
            self.stats.last_error = f"{type(exc).__name__}: {exc}"
            log.exception("vehicle %d: error handling a datagram", index + 1)
            return
        if index in self._pending and self.model.vehicles[index].answered(self._pending_ms):
            self._pending.discard(index)
            if not self._pending and self._answered is not None and not self._answered.done():
                self._answered.set_result(True)

    async def _drain(self) -> None:
        """Let every datagram already in the socket buffers be processed.

        With epoll (Linux), the readable sockets are read here directly, until none is: the step does not yield to
        the loop at all (the usual case, nothing waiting, is one non-blocking poll). Elsewhere, by yielding to the
        loop's readers until a turn brings nothing new."""
        poller = self._poller
        if poller is not None:
            by_fd = self._by_fd
            for _ in range(1000):           # bounded: a flood cannot hold the step forever
                ready = poller.poll(0)
                if not ready:
                    return
                for fd, _ev in ready:
                    ep = by_fd.get(fd)
                    if ep is not None:
                        ep.read()
            return
        stats = self.stats
        while True:
            seen = stats.datagrams_in + stats.socket_errors
            await asyncio.sleep(0)
            await asyncio.sleep(0)
            if stats.datagrams_in + stats.socket_errors == seen:
                return

    # -- the clock ---------------------------------------------------------------------------------------
    def _publish(self, out) -> None:
        """Send sample k's telemetry (supervisor link first: its period is the one that matters, and the GCS
        link's 10 Hz datagrams would otherwise shift it every 5th step); from now on it is the fleet's time."""
        out.sort(key=_gcs_last)
        self._send(out)
        self._sent_t_s = self.model.t_s
        self._wake_waiters()

    async def _step(self):
        """Drain, one physics step, the next sample's telemetry (returned, not sent)."""
        await self._drain()
        self.model.advance()
        self.stats.steps += 1
        self.stats.stalls, self.stats.overbanks = self.model.stalls, self.model.overbanks
        self._save_timestamp(keyfile.SAVE_PERIOD_S)
        return self.model.begin_sample(self._now_ts())

    def _lead(self, period: float) -> float:
        if period < PRECISE_PERIOD_S:
            return 0.0
        return min(self._compute_s + LEAD_SLACK_S, 0.5 * period)

    async def _until(self, loop, wall: float) -> None:
        """Wait onto wall time ``wall``: an asyncio sleep to within FINE_WAIT_S, then a spin on the clock."""
        remaining = wall - loop.time()
        if remaining > FINE_WAIT_S:
            await asyncio.sleep(remaining - FINE_WAIT_S)
            remaining = wall - loop.time()
        if remaining > 0:
            # spin: a blocking sleep would need a second wake-up (late on a busy machine); at most FINE_WAIT_S
            clock = loop.time
            while clock() < wall:
                pass

    async def _clock(self) -> None:
        loop = asyncio.get_running_loop()
        opts, model, stats = self.options, self.model, self.stats
        period = model.dt / opts.speedup
        next_wall = loop.time()
        out = model.begin_sample(self._now_ts())
        while True:
            self._publish(out)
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
                out = await self._step()
                continue
            next_wall += period
            lead = self._lead(period)
            now = loop.time()
            if next_wall - lead > now:
                await asyncio.sleep(next_wall - lead - now)
            else:       # behind the schedule: yield once a step (never starve the loop's other tasks)
                await asyncio.sleep(0)
                if now - next_wall > 10 * period:
                    stats.pacing_overruns += 1
                    next_wall = now
            if lead:
                c0 = time.perf_counter()
                out = await self._step()
                self._compute_s = max(time.perf_counter() - c0, 0.98 * self._compute_s)
                await self._until(loop, next_wall)
                self.tick_lateness_s.append(loop.time() - next_wall)
            else:
                out = await self._step()

    async def _wait_answers(self, waiting: list[int]) -> None:
        sample_ms = self.model.time_boot_ms
        vehicles = self.model.vehicles
        self._pending = {i for i in waiting if not vehicles[i].answered(sample_ms)}
        self._pending_ms = sample_ms
        self.stats.lockstep_waits += 1
        if self._pending:
            loop = asyncio.get_running_loop()
            fut = self._answered = loop.create_future()
            self._wait_until = loop.time() + self.options.lockstep_timeout_s
            if self._watchdog is None:      # one timer for many waits (it re-arms itself): not one per step
                self._watchdog = loop.call_at(self._wait_until, self._lockstep_watchdog)
            try:
                answered = await fut
            finally:
                self._answered = None
            if not answered:
                self.stats.lockstep_timeouts += 1
                for i in self._pending:
                    vehicles[i].counters.lockstep_timeouts += 1
                self.model.lockstep_timed_out(self._pending)
        self._pending = set()
        self._pending_ms = -1

    def _lockstep_watchdog(self) -> None:
        """The lockstep timeout: the wait in progress times out once ``lockstep_timeout_s`` old; a wait that
        started later is watched again at its own deadline."""
        self._watchdog = None
        fut = self._answered
        if fut is None or fut.done():
            return
        loop = asyncio.get_running_loop()
        if loop.time() >= self._wait_until:
            fut.set_result(False)
        else:
            self._watchdog = loop.call_at(self._wait_until, self._lockstep_watchdog)


def _gcs_last(item) -> bool:
    return item[1].link is Link.GCS
