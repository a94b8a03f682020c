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
    return simulate_many(scn, gains, (variant,), duration_s=duration_s)[variant]


def simulate_many(scn, gains: GainSet, variants=("proposed",), *, duration_s: float | None = None
                  ) -> dict[str, RunLog]:
    """Fly the scenario offline with each controller variant (variant → RunLog), the closed loops side by side.

    Each variant has its own fleet and its own :class:`FormationCore`; what does not depend on the control is
    computed once per step for all of them: the wind, the faults' schedule (u_a(t), δ(t)), and one RK4 step of
    the stacked fleets (the physics is elementwise per vehicle, so every vehicle's state is the same, bit for
    bit, as when each variant flies alone: a test). Two variants cost about one and a half of one.
    """
    duration = scn.duration_s if duration_s is None else duration_s
    steps = int(round(duration / scn.dt_s)) + 1
    dt = scn.dt_s
    n = scn.n_followers
    m = len(variants)
    one = fleet_state(scn).x
    state = physics.State.from_packed(np.vstack([one] * m))
    wind = fleet_wind(scn)
    faults = fleet_faults(scn)
    ref = Reference.from_leader(scn.leader)
    cores = [FormationCore(scn, gains, variant) for variant in variants]

    t_log = np.arange(steps) * dt
    leader = np.empty((m, steps, 6))
    xi_log = np.empty((m, steps, n, 6))
    u_log = np.empty((m, steps, n, 3))
    h_log = np.empty((m, steps, n, 6))
    fhat_log = np.empty((m, steps, n, 3))
    res_log = np.empty((m, steps, n))
    trig_log = np.zeros((m, steps, n), dtype=bool)
    f_log = np.empty((m, steps, n, 3))
    d_log = np.empty((steps, n, 3))
    envelope = np.zeros(m, dtype=int)
    u_all = np.empty((m, n + 1, 3))
    for k in range(steps):
        t = k * dt
        xi_all = state.xi.reshape(m, n + 1, 6)
        for j, core in enumerate(cores):
            leader_u = tracking_accel(ref, t, xi_all[j, 0, :3], xi_all[j, 0, 3:])
            res = core.tick(t, xi_all[j, 1:], xi_all[j, 0], leader_accel=leader_u)
            u_all[j, 0], u_all[j, 1:] = leader_u, res.u
            u_log[j, k], h_log[j, k], fhat_log[j, k], res_log[j, k] = res.u, res.h, res.f_hat, res.residual
            for ev in res.triggers:
                trig_log[j, k, ev.uav - 1] = True
        f = faults.total(u_all, t)                # (m, N + 1, 3): the schedule broadcast over the fleets
        d = wind.value(t)
        leader[:, k], xi_log[:, k], f_log[:, k], d_log[k] = xi_all[:, 0], xi_all[:, 1:], f[:, 1:], d[1:]
        state, sat = physics.step(state, (u_all + f + d).reshape(m * (n + 1), 3), dt)
        envelope += sat.reshape(m, n + 1).sum(axis=1)
        wind.advance(dt)
    return {variant: RunLog(t_log, leader[j], xi_log[j], u_log[j], h_log[j], fhat_log[j], res_log[j], trig_log[j],
                            f_log[j], d_log.copy() if j else d_log, core.detector.detect_time.copy(),
                            core.detector.gamma, len(core.funnels.guard_events), len(core.funnels.violations),
                            int(envelope[j]),
                            meta={"variant": variant, "gains": gains.source,
                                  "within_certified_range": core.within_certified_range})
            for j, (variant, core) in enumerate(zip(variants, cores))}
