"""Control authority: whether any law can keep a follower in formation under its scenario's faults (pure).

In formation every follower flies the leader's acceleration a_L(t): the offsets are fixed in ENU, so ḧ = 0
needs p̈_i = p̈_0. Follower i realises (1 − δ_i(t)) u_i + f_a,i(t) + d_i(t) — the faults of (2) as the plant
applies them, f = −δu + f_a (``mavform.plant.physics.Faults.total``), and the wind with ‖d_i‖ ≤ d̄
(Assumption 3) — with its command capped, ‖u_i‖ ≤ u_max (``control.command_limit_mps2``). Holding the
formation against every admissible wind therefore needs, at every t,

    margin_i(t) = (1 − δ_i(t)) · u_max − ‖a_L(t) − f_a,i(t)‖ − d̄  ≥  0.

This is a necessary condition only: the error feedback, the leader's own correction and the airframe's
envelope ask for more. A negative margin means that no control law can keep that follower on the formation's
acceleration for every wind the scenario admits; the run need not fail (a wind below its bound can leave
room), but its funnel is no longer a guarantee. Over the seed sweep's 300 draws the 7 runs with a funnel
violation are 7 of the 8 with a negative margin, and no run with a positive one violated (docs/robustness.md).

a_L is the leader's reference acceleration (``mavform.plant.trajectory.Reference``); δ_i and f_a,i are the
scenario's scheduled faults (``mavform.plant.world.fleet_faults``) on the run's sample grid.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mavform.frames import G_MPS2
from mavform.plant.trajectory import Reference
from mavform.plant.world import fleet_faults


@dataclass(frozen=True)
class Authority:
    """Per follower (index i = UAV i + 1): the smallest margin over the run (m/s²), when it is reached (s), the
    authority left and needed there (``available = (1 − δ) u_max``, ``needed = ‖a_L − f_a‖ + d̄``), and when the
    margin first goes negative (``first_negative_s``, NaN: never)."""

    margin_mps2: np.ndarray
    t_s: np.ndarray
    first_negative_s: np.ndarray
    loss: np.ndarray
    available_mps2: np.ndarray
    needed_mps2: np.ndarray
    command_limit_mps2: float      # u_max; for a thrust margin, the full thrust (T/W) g
    thrust: bool = False           # the along-path thrust margin of an airframe with a drag polar (:func:`thrust_authority`)

    @property
    def beyond(self) -> list[int]:
        """UAV numbers (1-based) whose margin goes negative."""
        return [int(i) + 1 for i in np.flatnonzero(self.margin_mps2 < 0.0)]

    def describe(self, uav: int) -> str:
        i = uav - 1
        if self.thrust:
            return (f"UAV {uav} is beyond its thrust from {self.first_negative_s[i]:.1f} s: at {self.t_s[i]:.1f} s "
                    f"(1 - {self.loss[i]:.2f}) of its thrust gives {self.available_mps2[i]:.1f} m/s2 along its "
                    f"path, less than the {self.needed_mps2[i]:.1f} m/s2 that the drag at the leader's speed and turn, "
                    f"the climb, its additive fault and the wind bound need: it cannot keep the leader's speed "
                    f"(docs/autopilots.md, 'Thrust authority')")
        return (f"UAV {uav} is beyond its control authority from {self.first_negative_s[i]:.1f} s: at "
                f"{self.t_s[i]:.1f} s its faults leave (1 - {self.loss[i]:.2f}) x {self.command_limit_mps2:g} = "
                f"{self.available_mps2[i]:.1f} m/s2 of command, less than the {self.needed_mps2[i]:.1f} m/s2 that "
                f"the leader's acceleration, its "
                f"additive fault and the wind bound need: no law can hold its funnel for every admissible wind "
                f"(docs/robustness.md, 'Control authority')")


def authority(scn) -> Authority:
    """The margin of every follower of ``scn`` over its run, on the sample grid t = k·dt, k = 0 … duration/dt."""
    t, delta, additive = _schedule(scn)
    u_max = float(scn.command_limit_mps2)
    leader_accel = Reference.from_leader(scn.leader).states(t)[2]
    needed = np.linalg.norm(leader_accel[:, None, :] - additive, axis=2) + float(scn.disturbance.d_bar_mps2)
    return _smallest(t, delta, (1.0 - delta) * u_max, needed, u_max)


def _schedule(scn) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The sample grid t (K,), and the scheduled loss δ (K, n) and additive fault f_a (K, n, 3) on it."""
    faults = fleet_faults(scn)
    t = np.arange(int(round(scn.duration_s / scn.dt_s)) + 1) * scn.dt_s
    delta = np.array([faults.loss(tk)[1:] for tk in t.tolist()], dtype=float)
    additive = np.array([faults.additive(tk)[1:] for tk in t.tolist()], dtype=float)
    return t, delta, additive


def _smallest(t, delta, available, needed, cap: float, thrust: bool = False) -> Authority:
    """Each follower's smallest margin available − needed (K, n) over the grid, where it is first reached."""
    margin = available - needed
    worst = np.argmin(margin, axis=0)
    rows = np.arange(margin.shape[1])
    negative = margin < 0.0
    first = np.where(negative.any(axis=0), t[np.argmax(negative, axis=0)], np.nan)
    return Authority(margin[worst, rows], t[worst], first, delta[worst, rows], available[worst, rows],
                     needed[worst, rows], cap, thrust=thrust)


def thrust_authority(scn, profile) -> Authority:
    """The along-path margin of an airframe with thrust and a drag polar (``profile``: an
    :class:`~mavform.adapters.attitude.AttitudeProfile`, e.g. the realistic airframe's), on the same grid as
    :func:`authority`. In formation a follower flies the leader's velocity v_L(t), so along its path its thrust,
    less the loss δ (the realistic airframe's δ is a thrust loss), must cover the drag at V = ‖v_L‖ and the turn's
    load factor n, the climb g sin γ, the leader's own speed change and, in the worst direction, the additive
    fault and the wind bound:

        margin_i(t) = (1 − δ_i) (T/W) g − (D/W)(V, n) g − g sin γ − a_L·x̂ − ‖f_a,i‖ − d̄  ≥  0.

    Necessary, like :func:`authority` (the point mass's command cap is not this airframe's limit: the thrust
    is). On the paper's spiral, the loss δ = 0.4 on UAV 2 leaves a margin of 1.4 m/s² at 20 m/s, 0.4 at 22
    (both flew 0 violations) and −1.5 at 25 m/s, where the follower fell back to 23.4 m/s and the formation
    with it (UAV 3's δ 0.2 + sine: −0.9)."""
    t, delta, additive = _schedule(scn)
    _, v, a = Reference.from_leader(scn.leader).states(t)
    speed = np.linalg.norm(v, axis=1)
    x_hat = v / np.maximum(speed, 1e-9)[:, None]
    along = np.sum(a * x_hat, axis=1)                                   # the leader's speed change
    lift = a - along[:, None] * x_hat + np.array([0.0, 0.0, G_MPS2])     # ENU: what the lift must give, per unit mass
    load = np.linalg.norm(lift, axis=1) / G_MPS2
    path = profile.drag_over_weight(speed, load) * G_MPS2 + G_MPS2 * x_hat[:, 2] + along
    thrust = float(profile.thrust_to_weight) * G_MPS2
    needed = path[:, None] + np.linalg.norm(additive, axis=2) + float(scn.disturbance.d_bar_mps2)
    return _smallest(t, delta, (1.0 - delta) * thrust, needed, thrust, thrust=True)
