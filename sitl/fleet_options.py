"""The fleet's options and counters (:class:`FleetOptions`, :class:`FleetStats`), and its option error; imported
and re-exported by :mod:`sitl.fleet`."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from mavform.errors import MavformError
from mavform.link import ports
from mavform.link.signing import GcsPolicy
from sitl.airframes import check_airframe
from sitl.profiles import PROFILES


class FleetError(MavformError, ValueError):
    """Bad fleet options (the message names the option)."""


@dataclass(frozen=True)
class FleetOptions:
    """Network and clock options of a :class:`Fleet` (the CLI's options; defaults are the port plan)."""

    bind_host: str = ports.DEFAULT_HOST
    gcs_addr: tuple[str, int] = ports.DEFAULT_GCS
    gcs_base_port: int = ports.VEHICLE_GCS_BASE
    sup_base_port: int = ports.VEHICLE_SUP_BASE
    sup_target_host: str = ports.DEFAULT_HOST
    sup_target_base_port: int = ports.SUP_BASE
    sup_single_port: bool = False          # force the single supervisor port (automatic: ports.is_shared)
    speedup: float = 1.0
    lockstep: bool = False
    lockstep_timeout_s: float = 1.0
    lockstep_wait_all: bool = False        # lockstep waits for every follower from t = 0 (deterministic start)
    followers: int | None = None
    rate_hz: float = 50.0                  # LOCAL_POSITION_NED on the supervisor link
    gcs_rate_hz: float = 10.0              # LOCAL_POSITION_NED on the GCS link
    rt_priority: int = 0                   # > 0: run the fleet's thread SCHED_FIFO at this priority (Linux)
    signing_key: str | None = None         # a key file (mavform keygen): sign everything, refuse the unsigned
    gcs_signing: str = GcsPolicy.WATCH.value    # what the GCS link takes unsigned: strict | watch | open
    autopilot: str = "px4"                 # the autopilot profile the vehicles present (sitl.profiles): px4 | ardupilot
    airframe: str | None = None            # ideal | realistic | jsbsim:<model> (sitl.airframes); None: the scenario's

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
        if not 0 <= self.rt_priority <= 99:
            raise FleetError(f"--rt-priority: expected 0 (off) .. 99, got {self.rt_priority}")
        if self.gcs_signing not in {p.value for p in GcsPolicy}:
            raise FleetError(f"--gcs-signing: expected one of {', '.join(p.value for p in GcsPolicy)}, "
                             f"got {self.gcs_signing!r}")
        if self.autopilot not in PROFILES:
            raise FleetError(f"--autopilot: expected one of {', '.join(PROFILES)}, got {self.autopilot!r}")
        if self.airframe is not None:
            check_airframe(self.airframe)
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
    stalls: int = 0                        # realistic / JSBSim airframes: stalls and over-banks (STATUSTEXT each)
    overbanks: int = 0
    extra: dict = field(default_factory=dict)
