"""Followers in the RUN phase: who is in the formation, who joins, who is out, in telemetry time. Pure; functions
of a :class:`~mavform.supervisor.machine.SupervisorMachine`.

The supervisor follows the vehicles' state and never fights the operator: a follower that leaves OFFBOARD (a
ground station's or an RC mode change, a failsafe) or is disarmed is *out* at once — no longer in the graph, its
neighbours re-planned without it — and it rejoins only when it is back in OFFBOARD (put there by the operator).
The supervisor itself commands OFFBOARD only when it starts a formation (start, take-over, leader back).

The table (theory of operation; "admit" = into JOIN if its error is outside the nominal funnel start, else ACTIVE
with its funnel reopened around the error)::

    admitted --error outside the funnel start--> JOIN   (join guidance to its slot, outside graph and funnel)
    JOIN   --inside the join box, reachable from the leader--> ACTIVE     (its funnel reopened, in the graph)
    ACTIVE --unreachable from the leader (a neighbour left)--> JOIN       (flown to its slot directly)
    ACTIVE / JOIN --HEARTBEAT: not OFFBOARD or disarmed--> OUT            (zero setpoints keep OFFBOARD possible)
    ACTIVE / JOIN --not in OFFBOARD within ENGAGE_TIMEOUT_MS of admission--> OUT
    OUT    --HEARTBEAT: OFFBOARD and armed--> admitted
    ACTIVE / JOIN / OUT --silent lost_timeout_s--> LOST
    LOST   --heard again (and a HEARTBEAT since)--> admitted if in OFFBOARD and armed, else OUT

A silent leader sends the whole formation to HOLD (every follower not out commanded AUTO.LOITER).
"""

from __future__ import annotations

import numpy as np

from mavform.link.codec import mavlink
from mavform.supervisor import autopilots
from mavform.supervisor.state import FState, Phase

# the states as plain ints for the per-tick array comparisons (an IntEnum member is looked up through
# EnumType.__getattr__ and converted by numpy every time; the same booleans)
_ACTIVE, _LOST, _JOIN, _OUT = (int(s) for s in (FState.ACTIVE, FState.LOST, FState.JOIN, FState.OUT))

ENGAGE_TIMEOUT_MS = 3000            # an admitted follower not seen in OFFBOARD by then is out
MEMBERS = (FState.ACTIVE, FState.JOIN)


def engaged_now(m) -> np.ndarray:
    """Followers (N,) whose latest HEARTBEAT says OFFBOARD (GUIDED on ArduPlane) and armed."""
    off = autopilots.offboard_mode                  # > 0: a vehicle never heard (None) is never in it
    return np.array([c is not None and c == off(a) for c, a in zip(m.custom_mode[1:], m.autopilot[1:])],
                    dtype=bool) & m.armed[1:]


def update(m, T: int) -> None:
    """After the tick of T: a lost leader; lost, back, out and returning followers."""
    lost_ms = m.options.lost_timeout_s * 1000
    last_tb = m.table.last_tb
    if T - last_tb[0] >= lost_ms:
        m.phase = Phase.HOLD
        m.hold_followers("leader lost: followers hold (LOITER)")
        return
    if m.armed[0]:
        m.leader_armed_seen = True
    elif m.leader_armed_seen:        # disarmed in flight (a GCS, a failsafe): nothing to fly the formation on
        m.phase = Phase.HOLD
        m.hold_followers("leader disarmed (operator or failsafe): followers hold (LOITER)")
        return
    st = m.fstate
    member = (st == _ACTIVE) | (st == _JOIN)
    ob = engaged_now(m)
    if st.size and member.all() and ob.all() and m.engaged.all() and T - int(last_tb[1:].min()) < lost_ms:
        return          # the usual tick: every follower flying, engaged, in OFFBOARD and heard (nothing below)
    silent = T - last_tb[1:]
    m.engaged |= ob & member
    lost_now = (member | (st == _OUT)) & (silent >= lost_ms)
    back_now = (st == _LOST) & (silent < 2 * m.dt_ms) & (m.hb_T[1:] > m.lost_T)
    left_now = member & m.engaged & ~ob
    no_engage = member & ~m.engaged & (T - m.admitted_T > ENGAGE_TIMEOUT_MS)
    m.held_out &= ob                 # held by the supervisor (echoes: clamped) until seen out of OFFBOARD once
    in_now = (st == _OUT) & ob & ~m.held_out
    flagged = lost_now | back_now | left_now | no_engage | in_now
    if not flagged.any():
        return
    for i in np.flatnonzero(flagged).tolist():
        uav = i + 1
        if lost_now[i]:
            leave(m, i, FState.LOST)
            m.lost_T[i] = T
            m.counters.lost_events += 1
            m.event(mavlink.MAV_SEVERITY_CRITICAL, f"UAV {uav}: lost (no telemetry for {silent[i] / 1000:.1f} s)")
        elif back_now[i]:
            m.counters.back_events += 1
            if ob[i]:
                m.event(mavlink.MAV_SEVERITY_NOTICE, f"UAV {uav}: back in {_offboard(m, i)}, rejoining")
                admit(m, i, T)
            else:
                leave(m, i, FState.OUT)
                m.event(mavlink.MAV_SEVERITY_NOTICE, f"UAV {uav}: back in {_mode(m, i)}: out of the formation "
                        f"until it is switched to {_offboard(m, i)}")
        elif left_now[i] or no_engage[i]:
            if no_engage[i]:
                why = f"did not enter {_offboard(m, i)}"
            elif not m.armed[i + 1] and m.custom_mode[i + 1] == autopilots.offboard_mode(m.autopilot[i + 1]):
                why = "disarmed (operator or failsafe)"              # still in OFFBOARD: it did not leave it
            else:
                why = f"left {_offboard(m, i)} (operator or failsafe)"
            leave(m, i, FState.OUT)
            m.counters.out_events += 1
            m.event(mavlink.MAV_SEVERITY_WARNING, f"UAV {uav}: out of the formation: {why}, now {_mode(m, i)}")
        elif in_now[i]:
            m.event(mavlink.MAV_SEVERITY_NOTICE, f"UAV {uav}: back in {_offboard(m, i)}, rejoining")
            admit(m, i, T)
    apply_graph(m, T)


def _offboard(m, i: int) -> str:
    """The name of the mode the formation flies in, as the follower's autopilot calls it (OFFBOARD; GUIDED)."""
    ap = m.autopilot[i + 1]
    return autopilots.describe(ap, autopilots.offboard_mode(ap))


def _mode(m, i: int) -> str:
    name = autopilots.describe(m.autopilot[i + 1], m.custom_mode[i + 1])
    return name if m.armed[i + 1] else f"{name}, disarmed"


def leave(m, i: int, state: FState) -> None:
    """Follower i out of the graph and the join (into ``state``)."""
    m.fstate[i] = state
    m.core.end_join(i)
    m.engaged[i] = False


def admit(m, i: int, T: int) -> None:
    """Follower i back under the formation at T: JOIN if its error is outside the funnel start, else ACTIVE."""
    core = m.core
    xi_all = m.table.dr                  # Ξ at T, as the tick used it
    # The tick at T has already propagated the observers to T + dt: start the row there too, with the command the
    # core assumed for it (0, it was inactive); the echo at T + dt corrects that by what it really flew.
    if m.estimator is not None:
        m.estimator.readmit(i, T)         # at its first fresh sample from T on, when the estimator gets there
    else:
        core.readmit(i + 1, m.table.predicted(m.scn.dt_s)[1:])
    h = xi_all[i + 1] - xi_all[0] - core.offsets[i]
    m.publisher.detected_reported[i] = False
    m.engaged[i] = bool(engaged_now(m)[i])
    m.admitted_T[i] = T
    if core.needs_join(h[None, :])[0]:
        start_join(m, i, T, h)
        return
    m.fstate[i] = FState.ACTIVE
    _enter(m, i, T, h, "in the formation")


def _enter(m, i: int, T: int, h: np.ndarray, what: str) -> None:
    users = m.core.enter(i, (T - m.T_r) / 1000.0, h)
    also = f" (funnels of UAV {', '.join(str(j + 1) for j in users)} reopened)" if users else ""
    m.event(mavlink.MAV_SEVERITY_NOTICE, f"UAV {i + 1}: {what}{also}")


def start_join(m, i: int, T: int, h: np.ndarray | None = None, why: str = "") -> None:
    rows = np.zeros(m.n, dtype=bool)
    rows[i] = True
    m.core.begin_join(rows)
    m.fstate[i] = FState.JOIN
    m.join_T[i] = T
    m.waiting_path[i] = False
    if h is None:
        xi = m.table.latest_enu()
        h = xi[i + 1] - xi[0] - m.core.offsets[i]
    m.event(mavlink.MAV_SEVERITY_INFO, f"UAV {i + 1}: join starts{why} (error {np.linalg.norm(h[:3]):.1f} m, "
            f"{np.linalg.norm(h[3:]):.1f} m/s)")


def joined(m, done: list[int], T: int) -> None:
    """The core says these joining followers are inside the join box: into the graph where the leader reaches
    them; the others keep flying to their slots directly until it does."""
    core = m.core
    for i in done:
        trial = m.fstate == _ACTIVE
        trial[i] = True
        if i in core.topology.restricted(trial).unreachable(trial):
            rows = np.zeros(m.n, dtype=bool)
            rows[i] = True
            core.begin_join(rows)
            if not m.waiting_path[i]:
                m.waiting_path[i] = True
                m.event(mavlink.MAV_SEVERITY_INFO, f"UAV {i + 1}: in its slot, waiting for a path from the leader")
            continue
        m.fstate[i] = FState.ACTIVE
        xi = m.table.dr
        _enter(m, i, T, xi[i + 1] - xi[0] - core.offsets[i],
               f"join done in {(T - m.join_T[i]) / 1000:.1f} s, in its funnel")
    apply_graph(m, T)


def apply_graph(m, T: int) -> None:
    """Use only the active followers; those the leader can no longer reach through them fly to their slots
    directly (JOIN) until it can (Assumption 1)."""
    for _ in range(m.n):
        unreachable = m.core.set_active(m.fstate == _ACTIVE)
        if not unreachable:
            break
        for j in unreachable:
            start_join(m, j, T, why=": no path from the leader without the followers out")
