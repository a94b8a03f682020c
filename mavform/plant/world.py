"""The scenario's initial conditions, wind and fault schedule as physics objects (pure, seeded).

Both the offline loop (``mavform reproduce``) and the SITL fleet build their vehicles from here, so the same
scenario and seed give the same initial errors, the same wind and the same faults on both paths.
Vehicle index k = 0 is the leader, k = 1..N the followers.
"""

from __future__ import annotations

import numpy as np

from mavform.plant.physics import Faults, State, Wind, faults_from_specs
from mavform.plant.trajectory import Reference


def initial_states(scn) -> tuple[np.ndarray, np.ndarray]:
    """(leader Ξ0 (6,), followers Ξ (N, 6)) at t = 0, ENU.

    The leader starts on its reference; follower i at leader + [ν_pi; 0] plus an error drawn uniformly in
    ±position_error_m per axis and ±velocity_error_mps per axis from ``default_rng(seed)``.
    """
    rng = np.random.default_rng(scn.seed)
    p0, v0, _ = Reference.from_leader(scn.leader).at(0.0)
    n = scn.n_followers
    dp = rng.uniform(-scn.position_error_m, scn.position_error_m, (n, 3))
    dv = rng.uniform(-scn.velocity_error_mps, scn.velocity_error_mps, (n, 3))
    followers = np.hstack([p0 + scn.offsets_m + dp, v0 + dv])
    return np.concatenate([p0, v0]), followers


def wind_seed(scn, k: int) -> int:
    """Seed of vehicle k's wind generator (the default of its SIM_DIST_SEED parameter)."""
    return int(scn.seed) * 1000 + k


def fleet_state(scn) -> State:
    """Physics state of the whole fleet (leader first), shape n = N + 1."""
    leader, followers = initial_states(scn)
    xi = np.vstack([leader, followers])
    return State.from_position_velocity(xi[:, :3], xi[:, 3:])


def fleet_wind(scn) -> Wind:
    """Wind for every vehicle (leader first); the leader's bound is 0 (the scenario disturbs followers)."""
    wind = Wind.seeded(scn.disturbance, [wind_seed(scn, k) for k in range(scn.n_followers + 1)])
    wind.d_bar[0] = 0.0
    return wind


def fleet_faults(scn) -> Faults:
    """The scenario's fault schedule for every vehicle (leader first, never faulty)."""
    followers = faults_from_specs(scn.faults, scn.n_followers)
    none = Faults.none(1)
    return Faults(*(np.concatenate([getattr(none, f), getattr(followers, f)])
                    for f in ("amplitude", "shape", "omega", "delta", "onset")))
