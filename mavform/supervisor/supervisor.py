"""Temporary alias while the CLI moves (to be removed in this change): import from :mod:`mavform.supervisor`."""
from mavform.supervisor.aio import Supervisor  # noqa: F401
from mavform.supervisor.state import SUPERVISOR_SYSID, FState, Phase, SupervisorError, SupervisorOptions  # noqa: F401
