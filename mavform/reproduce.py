"""The offline closed loop: the paper's Section 5 with no network (``mavform reproduce``).

The same physics (``mavform.plant.physics``), initial states, wind and fault schedule (``mavform.plant.world``) as the SITL fleet,
and the same control tick (:class:`~mavform.core.formation.FormationCore`) as the MAVLink supervisor; only the
transport is missing. Order of one step k (t = kT), identical to a lockstep SITL run:

1. sample every vehicle (Ξ0, Ξ_i); the leader computes its guidance acceleration (published as its target);
2. the core computes u_i from the samples;
3. the produced acceleration (1 − δ)u + u_a + d is held over [t, t + T] and the physics advances (RK4).
"""

from __future__ import annotations

import numpy as np

from mavform.core.formation import FormationCore
from mavform.core.gains import GainSet
from mavform.plant import physics
from mavform.plant.trajectory import Reference, tracking_accel
from mavform.plant.world import fleet_faults, fleet_state, fleet_wind
from mavform.runlog import RunLog


def simulate(scn, gains: GainSet, variant: str = "proposed", *, duration_s: float | None = None) -> RunLog:
    """Fly the scenario offline with one controller variant; returns the run as arrays."""
    duration = scn.duration_s if duration_s is None else duration_s
    steps = int(round(duration / scn.dt_s)) + 1
    dt = scn.dt_s
    n = scn.n_followers
    state = fleet_state(scn)
    wind = fleet_wind(scn)
    faults = fleet_faults(scn)
    ref = Reference.from_leader(scn.leader)
    core = FormationCore(scn, gains, variant)

    t_log = np.arange(steps) * dt
    leader = np.empty((steps, 6))
    xi_log = np.empty((steps, n, 6))
    u_log = np.empty((steps, n, 3))
    h_log = np.empty((steps, n, 6))
    fhat_log = np.empty((steps, n, 3))
    res_log = np.empty((steps, n))
    trig_log = np.zeros((steps, n), dtype=bool)
    f_log = np.empty((steps, n, 3))
    d_log = np.empty((steps, n, 3))
    envelope = 0
    for k in range(steps):
        t = k * dt
        xi_all = state.xi
        leader_u = tracking_accel(ref, t, xi_all[0, :3], xi_all[0, 3:])
        res = core.tick(t, xi_all[1:], xi_all[0], leader_accel=leader_u)
        u_all = np.vstack([leader_u, res.u])
        f = faults.total(u_all, t)
        d = wind.value(t)
        leader[k], xi_log[k], u_log[k], h_log[k] = xi_all[0], xi_all[1:], res.u, res.h
        fhat_log[k], res_log[k], f_log[k], d_log[k] = res.f_hat, res.residual, f[1:], d[1:]
        for ev in res.triggers:
            trig_log[k, ev.uav - 1] = True
        state, sat = physics.step(state, u_all + f + d, dt)
        envelope += int(sat.sum())
        wind.advance(dt)
    return RunLog(t_log, leader, xi_log, u_log, h_log, fhat_log, res_log, trig_log, f_log, d_log,
                  core.detector.detect_time.copy(), core.detector.gamma, len(core.funnels.guard_events),
                  len(core.funnels.violations), envelope,
                  meta={"variant": variant, "gains": gains.source,
                        "within_certified_range": core.within_certified_range})
