"""The supervisor's vocabulary: phases, follower states, options, counters and the events it emits. Pure.

The state machine itself is :class:`mavform.supervisor.machine.SupervisorMachine`; these are the plain data it
is made of and what it hands out (STYLE 2: events out, small frozen dataclasses).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

from mavform.adapters import OUTPUTS
from mavform.errors import MavformError
from mavform.link.codec import mavlink
from mavform.link.ports import DEFAULT_GCS, DEFAULT_HOST, SUP_BASE, Address

#: the supervisor's own MAVLink system id: not QGroundControl's/MAVProxy's 255 nor MAVSDK's ground-station
#: default 245 (MavsdkImpl::DEFAULT_SYSTEM_ID_GCS), so a GCS of any kind can share the network with it
SUPERVISOR_SYSID = 200
OUTPUT_NAMES = tuple(OUTPUTS)

#: ``via`` of the GCS link in :meth:`SupervisorMachine.receive_datagram` and in :class:`Datagram`
GCS_LINK = -1


class SupervisorError(MavformError, RuntimeError):
    """The supervisor cannot do its job (a vehicle never showed up, a port cannot be bound ...)."""


class Phase(enum.Enum):
    DISCOVER = "discover"
    WARMUP = "warmup"
    RUN = "run"
    HOLD = "hold"


class FState(enum.IntEnum):
    """A follower's place in the formation (RUN phase; the table is in :mod:`mavform.supervisor.followers`)."""

    ACTIVE = 0          # in the graph, in its funnel
    LOST = 1            # silent
    JOIN = 2            # flown to its slot by the join guidance, outside the graph and the funnel
    OUT = 3             # not in OFFBOARD (or disarmed): the operator's or a failsafe's; zero setpoints streamed


def supervisor_sysid(requested: int | None, n_followers: int) -> int:
    """The supervisor's sysid for a fleet of ``n_followers`` (its vehicles are sysids 1 … N + 1, DESIGN §4):
    ``requested``, refused if it is a vehicle's; None: :data:`SUPERVISOR_SYSID`, or N + 2 when the fleet
    reaches 200 (a fleet of 254 followers leaves none)."""
    vehicles = n_followers + 1
    if requested is None:
        if SUPERVISOR_SYSID > vehicles:
            return SUPERVISOR_SYSID
        if vehicles + 1 > 255:
            raise SupervisorError(f"a fleet of {n_followers} followers has sysids 1..{vehicles}: no sysid is left "
                                  "for the supervisor (at most 253 followers)")
        return vehicles + 1
    if 1 <= requested <= vehicles:
        raise SupervisorError(f"--sysid {requested}: that is a vehicle's (the fleet is sysids 1..{vehicles}); "
                              "give the supervisor one of its own")
    return requested


@dataclass(frozen=True)
class SupervisorOptions:
    """Network, identity and timing options (the ``mavform supervise`` options).

    Times named ``*_s`` that the machine compares with telemetry time (``warmup_s``, ``lost_timeout_s``) are
    telemetry seconds; ``set_timeout_s`` and ``discover_timeout_s`` are wall seconds.
    """

    bind_host: str = DEFAULT_HOST
    base_port: int = SUP_BASE
    shared_port: bool | None = None            # None: automatic (more than 10 vehicles)
    gcs_addr: Address = DEFAULT_GCS
    sysid: int | None = None                   # None: SUPERVISOR_SYSID, or the first above a larger fleet
    compid: int = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER   # 191
    warmup_s: float = 1.2                       # setpoints streamed before OFFBOARD (PX4 needs >= 1 s)
    lost_timeout_s: float = 1.0                 # telemetry time without a sample -> lost
    set_timeout_s: float = 0.010                # wall time to wait for the rest of a sample set
    discover_timeout_s: float = 15.0            # wall time to wait for every vehicle
    gcs_rate_hz: float = 4.0                    # NAMED_VALUE_FLOAT per follower
    hold_on_exit: bool = True                   # command AUTO.LOITER to the followers when stopped cleanly
    max_catch_up_ticks: int = 50                # whole sample sets missed that are integrated blind
    #: telemetry ms the fault detector and the DET observer run behind the control (mavform.supervisor.lagged):
    #: 0 in lockstep (nothing is ever late); over a real-time link, enough to cover the link's jitter
    estimator_lag_ms: float = 0.0
    #: with a lag: the law compensates with f̂ run forward to the present (LaggedEstimator.present_f_hat);
    #: False: with the lagged f̂ itself (compensation a lag later)
    present_f_hat: bool = True
    #: what goes to the followers (mavform.adapters.OUTPUTS: accel | px4-attitude | ardupilot-attitude |
    #: ardupilot-slew); None: the scenario's control.output
    output: str | None = None
    #: the fleet runs in lockstep (``mavform-sitl --lockstep``): an output that does not answer every sample
    #: (``ardupilot-slew``) answers it with SYSTEM_TIME (mavform.adapters.base.sample_answer); the streaming
    #: outputs answer with their setpoints anyway
    lockstep: bool = False

    def check(self) -> None:
        for name in ("warmup_s", "lost_timeout_s", "set_timeout_s", "discover_timeout_s", "gcs_rate_hz"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise SupervisorError(f"{name}: expected a finite number > 0, got {v!r}")
        lag = self.estimator_lag_ms
        if not (isinstance(lag, (int, float)) and math.isfinite(lag) and 0 <= lag <= 1000):
            raise SupervisorError(f"estimator lag: expected 0..1000 ms, got {lag!r}")
        if self.sysid is not None and not 1 <= self.sysid <= 255:
            raise SupervisorError(f"sysid: expected 1..255, got {self.sysid}")
        if self.output is not None and self.output not in OUTPUT_NAMES:
            raise SupervisorError(f"output: expected one of {', '.join(OUTPUT_NAMES)}, got {self.output!r}")
        if not 0 <= self.base_port <= 65535:
            raise SupervisorError(f"base port: expected 0..65535, got {self.base_port}")


@dataclass
class SupervisorCounters:
    ticks: int = 0
    samples: int = 0
    samples_missing: int = 0          # follower-samples replaced by the latest (fresh=False)
    leader_missing: int = 0
    samples_dropped: int = 0          # duplicates / out of order
    samples_invalid: int = 0          # non-finite or implausible position/velocity: refused, treated as missing
    samples_future: int = 0           # ahead of the fleet's clock and not confirmed: refused
    oversize_datagrams: int = 0       # longer than MAX_DATAGRAM_BYTES: dropped unparsed
    incomplete_sets: int = 0          # ticked on deadline or on a later sample
    dropped_ticks: int = 0            # whole sample sets never seen (integrated blind)
    setpoints_sent: int = 0
    commands_sent: int = 0
    commands_refused: int = 0
    unknown_sysid: int = 0
    errors: int = 0                   # exceptions in the tick (counted, reported, never raised)
    lost_events: int = 0
    back_events: int = 0
    out_events: int = 0               # followers that left OFFBOARD or were disarmed under the formation
    clearings: int = 0                # faults announced as cleared
    detections: int = 0
    statustexts: int = 0
    bad_packets: int = 0              # CRC errors, unknown messages, garbage (fast path + pymavlink)
    echoes_used: int = 0              # follower-ticks corrected by the applied-command echo
    echoes_missing: int = 0           # active follower-ticks with a fresh sample but no echo (last sent used)
    late_releases: int = 0            # followers whose ARM took effect after the first formation step
    echo_mismatch: int = 0            # echoes that differ from the command computed for that step (it was late)
    setpoints_stale: int = 0          # of those, the ones LATE_STEPS or more steps old (echoes.LATE_STEPS)
    setpoints_unmatched: int = 0      # of those, the ones none of the last COMMAND_HISTORY commands (echoes.py)
    setpoints_clamped: int = 0        # of those, the ones a command clamped by the vehicle (echoes.py)
    setpoints_envelope: int = 0       # of those, the ones the vehicle flew at its speed bound (echoes.py)
    clamped_out: int = 0              # followers taken out of the formation for flying clamped commands
    saturated_out: int = 0            # out of the graph into the join: beyond authority (saturation.py)
    saturated_ticks: int = 0          # follower-ticks whose command the output could not fly as given (clipped)
    # the lagged estimator (estimator_lag_ms > 0; mavform.supervisor.lagged)
    samples_late: int = 0             # samples that came after their tick, used by the lagged estimator
    inputs_chosen: int = 0            # applied commands without an echo, chosen from a later sample
    estimator_resyncs: int = 0        # follower residuals restarted after an input that could not be known
    link_degraded: int = 0            # "link degraded" announcements (mavform.supervisor.linkhealth)
    gcs_datagrams: int = 0            # received on the GCS link (nothing is expected there)
    foreign_source: int = 0           # a HEARTBEAT / ACK / echo naming a vehicle from another address: ignored
    routes_moved: int = 0             # a vehicle's source address changed (restart on a new port, NAT)
    # signing (with a key; mavform.link.signing.Reason): packets from the vehicles' side refused, never used
    refused_unsigned: int = 0
    refused_bad_signature: int = 0
    refused_replay: int = 0
    refused_stale: int = 0


@dataclass
class FollowerStatus:
    uav: int
    sysid: int
    mode: str
    armed: bool
    state: str
    error_m: float
    fault: str
    trigger_rate: float


# -- what the machine hands out --------------------------------------------------------------------------

@dataclass(frozen=True)
class Datagram:
    """One UDP datagram to send: ``data`` to ``addr`` from the local endpoint ``via`` (the index of the
    supervisor port it learned the peer on, or :data:`GCS_LINK`)."""

    data: bytes
    addr: Address
    via: int
    sysid: int = 0                    # the vehicle it is for (0: the GCS)


@dataclass(frozen=True)
class StatusText:
    """An event the supervisor announced (STATUSTEXT to the GCS); ``t_s`` formation time, NaN before t = 0."""

    t_s: float
    severity: int
    text: str


@dataclass(frozen=True)
class Discovered:
    """Every vehicle has been heard (HEARTBEAT); ``takeover``: the leader was already armed."""

    takeover: bool


@dataclass(frozen=True)
class FormationStarted:
    """Sample ``T_ms`` (telemetry time) is the formation's t = 0."""

    T_ms: int
    takeover: bool


@dataclass(frozen=True)
class Aborted:
    """The formation cannot be flown as asked (one line: what, and what to do); the followers were told to hold.
    Before the formation start nothing was armed by the supervisor."""

    reason: str


@dataclass(frozen=True)
class Finished:
    """``duration_s`` of formation time has been flown."""

    t_s: float
