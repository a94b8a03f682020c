"""The formation supervisor over MAVLink.

* :mod:`~mavform.supervisor.machine` — the supervisor as a sans-I/O state machine (datagrams in, datagrams and
  events out; telemetry time and wall time as arguments), with :mod:`.run` (the RUN-phase tick),
  :mod:`.receive` (what comes in), :mod:`.fleet_events` (what ends or changes the formation),
  :mod:`.followers` (link loss, re-admission, the graph), :mod:`.samples` (sample sets, dead reckoning),
  :mod:`.outbox` (routes, batching, command retries), :mod:`.publish` (what the GCS sees), :mod:`.state` (its
  vocabulary);
* :mod:`~mavform.supervisor.aio` — :class:`Supervisor`, the asyncio edge: sockets, timer, tlog file;
* :mod:`~mavform.supervisor.tlog` — tlog writer and the tlog → :class:`~mavform.runlog.RunLog` reader.
"""

from mavform.supervisor.aio import Supervisor
from mavform.supervisor.machine import SupervisorMachine
from mavform.supervisor.state import (
    SUPERVISOR_SYSID, FollowerStatus, FState, Phase, SupervisorCounters, SupervisorError, SupervisorOptions,
)
from mavform.supervisor.tlog import TlogWriter, iter_tlog, read_runlog

__all__ = ["Supervisor", "SupervisorMachine", "SupervisorOptions", "SupervisorCounters", "SupervisorError",
           "FollowerStatus", "FState", "Phase", "SUPERVISOR_SYSID", "TlogWriter", "iter_tlog", "read_runlog"]
