"""The join's climb on a weak airframe: what the excess thrust pays for, or what slowing down pays for
(mavform.core.join._climb_limit)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from mavform.core.join import JoinSpec, join_accel
from mavform.frames import G_MPS2

CUB = dataclasses.replace(JoinSpec(), speed_min_mps=19.6, climb_ratio=0.03)   # Realisable.join_limits, J3Cub


def _below_its_slot(speed_mps: float, spec: JoinSpec, drop_m: float = 25.0):
    """One follower 25 m below its slot, on the slot's track, at ``speed_mps``; the leader level at 25 m/s."""
    xi0 = np.array([0.0, 0.0, 100.0, 25.0, 0.0, 0.0])
    xi = np.array([[-40.0, 0.0, 100.0 - drop_m, speed_mps, 0.0, 0.0]])
    return join_accel(xi, xi0, np.array([[-40.0, 0.0, 0.0]]), np.zeros(3), spec)


def test_a_fast_follower_below_its_slot_climbs_on_its_speed():
    """At the slot's speed the Cub may climb only on its excess thrust (0.03, 0.75 m/s); 8 m/s faster than the
    slot it may climb at the rate its deceleration pays for, V k_v ΔV / g, and asks an upward command."""
    at_speed, fast = _below_its_slot(25.0, CUB), _below_its_slot(33.0, CUB)
    assert fast[0, 2] > at_speed[0, 2] + 1.0, (fast, at_speed)


def test_the_paid_climb_is_what_slowing_down_pays_for_and_at_most_the_ceiling():
    from mavform.core.join import _climb_limit

    s = np.array([25.0, 27.0, 33.0, 60.0])
    hor = np.full(4, 25.0)
    lo, hi = CUB.speed_min_mps + CUB.speed_margin_mps, CUB.speed_max_mps - CUB.speed_margin_mps
    limit = _climb_limit(s, hor, lo, hi, CUB)
    assert limit[0] == pytest.approx(0.03 * 25.0)                       # no excess speed: the thrust's
    assert limit[1] == pytest.approx(27.0 * CUB.k_v * 2.0 / G_MPS2)     # 6.6 m/s for 2 m/s of excess
    assert limit[2] == pytest.approx(limit[3]) == pytest.approx(0.5 * 25.0)      # the ideal's ratio at most
    ideal = _climb_limit(s, hor, lo, hi, JoinSpec())
    assert ideal == pytest.approx(np.full(4, 0.5 * 25.0))               # the ideal airframe: unchanged
