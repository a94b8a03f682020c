"""The campaign on Dask (``dask.distributed``): draws submitted as tasks, results written as they arrive. I/O at
the edge: the scheduler, the folder, the clock, the progress stream.

Theory of operation. One task per draw, :func:`mavform.campaign.task.run_draw`, keyed by the campaign's token
and the draw's run id; at most :func:`window` tasks are in flight, so a stop cancels little and a resumed
campaign starts where this one stood. A worker that dies mid-task (a lost process, a killed container) makes the
scheduler run its tasks again elsewhere; a task that raised through Dask itself (``KilledWorker`` after
``distributed.scheduler.allowed-failures`` deaths) becomes the run's error rows. Either way the driver takes
each run's result once: a run id already taken is ignored, so a retried task never duplicates a row. Completed
runs' scenario files are written at once; their rows are buffered and flushed into one Parquet part file every
``flush_s`` seconds or ``batch_runs`` runs, and at the end or the stop (:mod:`mavform.campaign.store`). The stop
(``stop`` set by SIGTERM / SIGINT in the command line) is seen within :data:`POLL_S`: the in-flight tasks are
cancelled, the buffer flushed; the table then holds exactly the runs whose results arrived.
"""

from __future__ import annotations

import asyncio
import hashlib
import logging
import os
import threading
import time
from collections import deque
from dataclasses import dataclass

from mavform.campaign.family import Family, run_id, run_seed
from mavform.campaign.progress import Progress
from mavform.campaign.rows import error_rows, to_table
from mavform.campaign.store import CampaignDir, CampaignError
from mavform.campaign.task import run_draw

#: seconds the driver waits for a result before it looks at the stop flag again
POLL_S = 0.5
#: Dask retries of a task that raised (run_draw itself never raises: this is for Dask's own failures)
RETRIES = 2
#: seconds a ``--scheduler`` has to answer, TCP connect and Dask's handshake included (``--connect-timeout``)
CONNECT_TIMEOUT_S = 30.0
#: seconds between two looks at the stop flag while the scheduler is checked
CHECK_POLL_S = 0.1
#: seconds (at most a tenth of the timeout) between the end of Dask's connect retries and the deadline
CHECK_GRACE_S = 1.0
#: seconds a LocalCluster's worker process has to leave after a stop before it is killed
STOP_KILL_S = 0.5
NOT_DASK = ("is it a Dask scheduler? (a scheduler listens on 8786 by default; 8787 is its dashboard, which "
            "speaks HTTP)")


@dataclass
class Outcome:
    """How a session of a campaign ended: runs taken now, of which errors; whether it was stopped."""

    ran: int
    errors: int
    stopped: bool
    wall_s: float


def _handshake_error(address: str, exc: BaseException) -> str:
    """What went wrong in :func:`_identity`, one line naming ``--scheduler``."""
    from distributed.comm.core import CommClosedError

    what = f"--scheduler {address}"
    if isinstance(exc, CommClosedError):        # a listener that hung up on Dask's opening message
        return f"{what}: the server closed the connection in Dask's handshake; {NOT_DASK}"
    if isinstance(exc, OSError):                 # refused, unreachable, no such host: retried until the timeout
        return f"{what}: cannot connect ({' '.join(str(exc).split())}); is the scheduler running?"
    return f"{what}: does not speak Dask's protocol (its reply is no Dask message); {NOT_DASK}"


async def _identity(address: str, timeout_s: float) -> dict:
    """The scheduler's ``identity`` reply, through Dask's own connect (its handshake) and one request."""
    from distributed.comm import connect
    from distributed.core import send_recv
    from distributed.security import Security

    comm = await connect(address, timeout=timeout_s, **Security().get_connection_args("client"))
    try:
        return await send_recv(comm, op="identity")
    finally:
        comm.abort()


async def _check(address: str, timeout_s: float, stop: threading.Event, clock) -> bool:
    deadline = clock() + timeout_s
    # Dask's connect gives up its retries a little earlier, so a silence at the deadline is a connection it made
    task = asyncio.ensure_future(_identity(address, timeout_s - min(CHECK_GRACE_S, timeout_s / 10)))
    try:
        while not task.done():
            if stop.is_set():
                return False
            if clock() >= deadline:
                raise CampaignError(f"--scheduler {address}: no answer in Dask's protocol within {timeout_s:g} s "
                                    f"(the connection was accepted); {NOT_DASK}")
            await asyncio.wait({task}, timeout=min(CHECK_POLL_S, max(deadline - clock(), 0.0)))
        try:
            reply = task.result()
        except Exception as exc:             # MemoryError too: an HTTP reply read as a frame length (3 EiB)
            raise CampaignError(_handshake_error(address, exc)) from None
        kind = reply.get("type") if isinstance(reply, dict) else None
        if not isinstance(kind, str) or "Scheduler" not in kind:
            raise CampaignError(f"--scheduler {address}: speaks Dask's protocol but is a {kind or 'peer'}, not a "
                                f"scheduler (point --scheduler at the scheduler, tcp://HOST:8786)")
        return True
    finally:
        if not task.done():
            task.cancel()
            await asyncio.wait({task})


def check_scheduler(address: str, timeout_s: float, stop: threading.Event, clock=time.monotonic) -> bool:
    """Whether the Dask scheduler at ``address`` answers within ``timeout_s``, handshake included; False if
    ``stop`` was set first. Raises :class:`CampaignError` (one line naming ``--scheduler``) for an address that
    does not parse, refuses, never answers or answers in another protocol.

    Why a check before :class:`distributed.Client`: its ``timeout`` bounds the TCP connect only. A listener that
    accepts and says nothing held ``Client()`` forever (its handshake read has no timeout; the main thread
    waits in ``Event.wait`` loops that a signal handler cannot end), and an HTTP server's ``HTTP/1.1`` read as
    a frame length was a MemoryError. Here the whole exchange runs under one deadline, polled with ``stop``."""
    from distributed.comm.addressing import parse_address, parse_host_port

    scheme, location = parse_address(address)
    try:
        if scheme in ("tcp", "tls"):
            parse_host_port(location)
    except ValueError as exc:               # not an address: 'missing port number in address ...'
        raise CampaignError(f"--scheduler {address!r}: {exc} (expected tcp://HOST:8786)") from None
    return asyncio.run(_check(address, timeout_s, stop, clock))


def open_client(scheduler: str | None, workers: int | None, *, stop: threading.Event | None = None,
                connect_timeout_s: float = CONNECT_TIMEOUT_S):
    """A Dask client: of the scheduler at ``scheduler`` (``tcp://HOST:8786``, checked first by
    :func:`check_scheduler`), else of an embedded LocalCluster with ``workers`` single-threaded worker
    processes (default: one per core). Its scheduler's HTTP server (the dashboard, when bokeh is installed)
    takes a free port (``:0``), never the default 8787 that a real scheduler on this machine may hold; its
    workers log errors only (their warnings are the GIL-bound tasks' "event loop unresponsive" and, at a stop,
    the cancelled tasks). Returns (client, cluster or None), or (None, None) when ``stop`` was set during the
    check; the caller closes both (:func:`close_cluster`)."""
    from distributed import Client, LocalCluster

    if scheduler:
        t0 = time.monotonic()
        if not check_scheduler(scheduler, connect_timeout_s, stop or threading.Event()):
            return None, None
        left_s = max(connect_timeout_s - (time.monotonic() - t0), 1.0)
        return Client(scheduler, timeout=f"{left_s}s"), None
    cluster = LocalCluster(n_workers=workers or os.cpu_count() or 1, threads_per_worker=1, processes=True,
                           dashboard_address=":0", silence_logs=logging.ERROR)
    return Client(cluster), cluster


def close_cluster(cluster, *, stopped: bool) -> None:
    """Close an embedded LocalCluster. After a stop its worker processes get :data:`STOP_KILL_S` to leave
    before they are killed (a Nanny's own default is 5 s, which made a SIGTERM take 5-6 s): the draws they
    fly are cancelled anyway, and nothing they hold is kept. The driver's Dask loggers say nothing meanwhile."""
    if not stopped:
        cluster.close()
        return

    async def kill_workers():
        await asyncio.gather(*(n.close(timeout=STOP_KILL_S) for n in list(cluster.workers.values())),
                             return_exceptions=True)

    log = logging.getLogger("distributed")
    level = log.level
    log.setLevel(logging.CRITICAL)
    try:
        cluster.sync(kill_workers)
        cluster.close()
    finally:
        log.setLevel(level)


def window(client) -> int:
    """Tasks kept in flight: four per worker thread (enough to keep them busy), at least 4."""
    return max(4, 4 * sum(client.nthreads().values()))


def _lost(family: Family, index: int, future) -> dict:
    """The result of a task Dask could not run (its exception, e.g. KilledWorker) as the run's error rows."""
    try:
        exc = future.exception()
    except Exception as cancelled:      # a cancelled future raises instead of returning its exception
        exc = cancelled
    error = f"{type(exc).__name__}: {' '.join(str(exc).split())}"
    key = {"run": index, "run_id": run_id(index), "seed": run_seed(family, index)}
    return {**key, "scenario_toml": None, "error": error, "rows": error_rows(key, None, family.controllers, error)}


class _Writer:
    """Rows of completed runs, buffered and flushed as part files (each run id once)."""

    def __init__(self, cdir: CampaignDir, flush_s: float, batch_runs: int, now: float):
        self.cdir, self.flush_s, self.batch_runs = cdir, flush_s, batch_runs
        self.rows, self.runs, self.last = [], 0, now
        self.taken: set[int] = cdir.done_runs()

    def take(self, result: dict) -> bool:
        """Keep ``result`` unless its run is already taken; returns whether it was kept."""
        if result["run"] in self.taken:
            return False
        self.taken.add(result["run"])
        if result["scenario_toml"] is not None:
            self.cdir.write_scenario(result["run_id"], result["scenario_toml"])
        self.rows += result["rows"]
        self.runs += 1
        return True

    def maybe_flush(self, now: float) -> None:
        if self.runs and (self.runs >= self.batch_runs or now - self.last >= self.flush_s):
            self.flush(now)

    def flush(self, now: float) -> None:
        if self.rows:
            self.cdir.write_part(to_table(self.rows))
        self.rows, self.runs, self.last = [], 0, now


def run_campaign(client, family: Family, base, cdir: CampaignDir, indices, *, stop: threading.Event,
                 progress: Progress, flush_s: float = 2.0, batch_runs: int = 100, clock=time.monotonic) -> Outcome:
    """Run draws ``indices`` of ``family`` on ``client`` into ``cdir`` until done or ``stop`` is set."""
    from distributed import wait

    t0 = clock()
    token = hashlib.sha256(f"{cdir.root.resolve()}:{time.time_ns()}".encode()).hexdigest()[:12]
    pending, inflight = deque(indices), {}
    writer = _Writer(cdir, flush_s, batch_runs, t0)
    ran = errors = 0
    limit = window(client)
    try:
        while not stop.is_set():
            while pending and len(inflight) < limit:
                i = pending.popleft()
                future = client.submit(run_draw, family, base, i, clock=time.perf_counter, pure=False,
                                       key=f"mavform-campaign-{token}-{run_id(i)}", retries=RETRIES)
                inflight[future] = i
            if not inflight:
                break
            try:
                finished = wait(list(inflight), timeout=POLL_S, return_when="FIRST_COMPLETED").done
            except TimeoutError:
                finished = ()
            for future in finished:
                i = inflight.pop(future)
                if future.status != "finished" and stop.is_set():
                    continue            # lost to the stop itself (Ctrl-C reaches a LocalCluster's workers too)
                result = future.result() if future.status == "finished" else _lost(family, i, future)
                future.release()
                if writer.take(result):
                    ran += 1
                    errors += result["error"] is not None
            now = clock()
            writer.maybe_flush(now)
            progress.update(progress.done0 + ran, errors, now)
    finally:
        if inflight:
            client.cancel(list(inflight))
        writer.flush(clock())
    progress.close(clock())
    return Outcome(ran, errors, stop.is_set() and bool(pending or inflight), clock() - t0)
