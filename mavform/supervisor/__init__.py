"""The formation supervisor over MAVLink (the only asyncio in ``mavform`` besides ``mavform.demo``).

* :class:`~mavform.supervisor.supervisor.Supervisor` — the ``async with`` supervisor (tick loop, link handling);
* :mod:`~mavform.supervisor.transport` — UDP endpoints, port plan, learned routes;
* :mod:`~mavform.supervisor.tlog` — tlog writer and the tlog → :class:`~mavform.runlog.RunLog` reader;
* :mod:`~mavform.supervisor.commands` — the ``mavform supervise`` / ``mavform demo`` command lines.
"""

from mavform.supervisor.supervisor import (FollowerStatus, Phase, Supervisor, SupervisorCounters, SupervisorError,
                                           SupervisorOptions)
from mavform.supervisor.tlog import TlogWriter, iter_tlog, read_runlog

__all__ = ["Supervisor", "SupervisorOptions", "SupervisorCounters", "SupervisorError", "FollowerStatus", "Phase",
           "TlogWriter", "iter_tlog", "read_runlog"]
