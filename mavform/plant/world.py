"""The scenario's initial conditions, wind and fault schedule as physics objects (pure, seeded).

Both the offline loop (``mavform reproduce``) and the SITL fleet build their vehicles from here, so the same
scenario and seed give the same initial errors, the same wind and the same faults on both paths.
Vehicle index k = 0 is the leader, k = 1..N the followers.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from mavform.plant.physics import Faults, State, Wind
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


@dataclass
class FaultSchedule(Faults):
    """Several faults per vehicle: f_i = Σ_k (−δ_ik u_i + u_a,ik(t)), each with its own onset, shapes and δ.

    The :class:`Faults` row of vehicle i (the arrays of this object) holds its first scheduled fault — the row the
    ``SIM_FLT_*`` parameters show and replace; ``layers[k]`` holds every vehicle's (k + 2)-th fault. A vehicle
    with one fault has nothing in the layers, a scenario with at most one fault per vehicle no layer at all, so
    :meth:`total` is then exactly that of :class:`Faults`.
    """

    layers: list[Faults] = field(default_factory=list)

    def set(self, i: int, **fault) -> None:
        """Replace vehicle ``i``'s whole schedule by one fault (a fault set by parameter replaces them all)."""
        super().set(i, **fault)
        for layer in self.layers:
            layer.set(i, onset=np.inf)

    def additive(self, t) -> np.ndarray:
        out = super().additive(t)
        for layer in self.layers:
            out = out + layer.additive(t)
        return out

    def loss(self, t) -> np.ndarray:
        out = super().loss(t)
        for layer in self.layers:
            out = out + layer.loss(t)
        return out


def fleet_faults(scn) -> FaultSchedule:
    """The scenario's fault schedule for every vehicle (leader first, never faulty).

    A UAV's faults go in the order of the scenario (its first in the row, the next ones in the layers).
    """
    n = scn.n_followers + 1
    rows = [FaultSchedule.none(n)]
    per_uav: dict[int, int] = {}
    for spec in scn.faults:
        k = per_uav.get(spec.uav, 0)
        per_uav[spec.uav] = k + 1
        if k == len(rows):
            rows.append(Faults.none(n))
        rows[k].set(spec.uav, amplitude=spec.amplitude_mps2, shape=spec.shape, omega=spec.omega_radps,
                    delta=spec.delta, onset=spec.onset_s)
    rows[0].layers = rows[1:]
    return rows[0]
