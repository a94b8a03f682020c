"""Followers in the RUN phase: link loss, re-admission and the graph of the active followers (Assumption 1),
in telemetry time. Pure; functions of a :class:`~mavform.supervisor.machine.SupervisorMachine`.

The table (theory of operation)::

    ACTIVE --silent lost_timeout_s--> LOST         (set_active, Assumption 1 re-checked, GCS told)
    ACTIVE --unreachable from the leader after a loss--> HELD (commanded AUTO.LOITER)
    LOST / HELD --heard again and reachable--> REWARM (setpoints streamed for warmup_s)
    REWARM --warmup_s of setpoints--> ACTIVE       (readmit, funnel reopened, DO_SET_MODE OFFBOARD)

A silent leader sends the whole formation to HOLD (every follower commanded AUTO.LOITER).
"""

from __future__ import annotations

import numpy as np

from mavform.link.codec import mavlink
from mavform.supervisor.state import FState, Phase


def check_links(m, T: int) -> None:
    """After the tick of T: lost, back and re-warmed followers; a lost leader."""
    lost_ms = m.options.lost_timeout_s * 1000
    last_tb = m.table.last_tb
    if T - last_tb[0] >= lost_ms:
        m.phase = Phase.HOLD
        m.hold_followers("leader lost: followers hold (LOITER)")
        return
    st = m.fstate
    silent = T - last_tb[1:]
    live = (st == FState.ACTIVE) | (st == FState.REWARM)
    lost_now = live & (silent >= lost_ms)
    back_now = (st == FState.LOST) & (silent < 2 * m.dt_ms)
    warm_done = (st == FState.REWARM) & (T - m.rewarm_since >= m.options.warmup_s * 1000)
    flagged = lost_now | back_now | warm_done
    if not flagged.any():
        return
    changed = False
    for i in np.flatnonzero(flagged).tolist():
        if lost_now[i]:
            m.fstate[i] = FState.LOST
            m.counters.lost_events += 1
            m.event(mavlink.MAV_SEVERITY_CRITICAL, f"UAV {i + 1}: lost (no telemetry for {silent[i] / 1000:.1f} s)")
            changed = True
        elif back_now[i]:
            m.counters.back_events += 1
            m.event(mavlink.MAV_SEVERITY_NOTICE, f"UAV {i + 1}: back, re-admitting")
            m.fstate[i] = FState.REWARM
            m.rewarm_since[i] = T
        elif warm_done[i]:
            if readmit(m, i, T):
                changed = True
    if changed:
        apply_graph(m, T)


def readmit(m, i: int, T: int) -> bool:
    """Follower i back into the formation at T, if the leader can reach it through the active followers."""
    trial = m.fstate.copy()
    trial[i] = FState.ACTIVE
    active = trial == FState.ACTIVE
    core = m.core
    if i in core.topology.restricted(active).unreachable(active):
        return False                     # still cut off: keep streaming, try again next tick
    xi_all = m.table.dr                  # Ξ at T, as the tick used it
    # The tick at T has already propagated the observers to T + dt: start the row there too, with the command the
    # core assumed for it (0, it was inactive); the echo at T + dt corrects that by what it really flew.
    core.readmit(i + 1, m.table.predicted(m.scn.dt_s)[1:])
    # reopen its funnel around the present error (as at a start: Definition 2 needs h(0) inside)
    h = xi_all[i + 1] - xi_all[0] - core.offsets[i]
    f = core.funnels
    f.rho0[i] = np.maximum(f.spec.rho0, np.abs(h) / (f.spec.M * 0.8))
    f.t0[i] = (T - m.T_r) / 1000.0
    m.fstate[i] = FState.ACTIVE
    m.publisher.detected_reported[i] = False
    if not m.armed[i + 1]:
        m.arm(i + 2)
    m.set_mode(i + 2, "OFFBOARD")
    m.event(mavlink.MAV_SEVERITY_NOTICE, f"UAV {i + 1}: re-admitted (OFFBOARD)")
    return True


def apply_graph(m, T: int) -> None:
    """Use only the active followers; hold those the leader can no longer reach (Assumption 1)."""
    for _ in range(m.n):
        active = m.fstate == FState.ACTIVE
        unreachable = m.core.set_active(active)
        if not unreachable:
            break
        names = ", ".join(str(j + 1) for j in unreachable)
        for j in unreachable:
            m.fstate[j] = FState.HELD
        m.hold_followers(f"UAV {names}: cut off from the leader, hold (LOITER)", unreachable)
    # held followers whose path to the leader is back get the OFFBOARD sequence again
    for j in np.flatnonzero(m.fstate == FState.HELD):
        trial = m.fstate == FState.ACTIVE
        trial[j] = True
        if j not in m.core.topology.restricted(trial).unreachable(trial):
            m.fstate[j] = FState.REWARM
            m.rewarm_since[j] = T
