"""The leader's reference trajectory (pure): position, velocity and acceleration at time t, ENU.

The leader's autopilot (AUTO mode) tracks it with the acceleration fed forward plus a PD correction
(:func:`tracking_accel`); starting on the reference, it stays on it up to integration error.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Reference:
    kind: str = "spiral"
    radius_m: float = 100.0
    speed_mps: float = 20.0
    climb_mps: float = 1.5
    altitude_m: float = 100.0

    @classmethod
    def from_leader(cls, leader) -> "Reference":
        return cls(leader.kind, leader.radius_m, leader.speed_mps, leader.climb_mps, leader.altitude_m)

    def at(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(position, velocity, acceleration) at time t, each shape (3,)."""
        if self.kind == "line":
            p = np.array([self.speed_mps * t, 0.0, self.altitude_m + self.climb_mps * t])
            return p, np.array([self.speed_mps, 0.0, self.climb_mps]), np.zeros(3)
        climb = 0.0 if self.kind == "circle" else self.climb_mps
        R, w = self.radius_m, self.speed_mps / self.radius_m
        c, s = math.cos(w * t), math.sin(w * t)
        p = np.array([R * c, R * s, self.altitude_m + climb * t])
        v = np.array([-R * w * s, R * w * c, climb])
        a = np.array([-R * w * w * c, -R * w * w * s, 0.0])
        return p, v, a


    def states(self, times: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(positions, velocities, accelerations), each (K, 3), at ``times`` (K,): :meth:`at`'s, vectorised."""
        t = np.asarray(times, dtype=float)
        zero, one = np.zeros_like(t), np.ones_like(t)
        if self.kind == "line":
            return (np.column_stack([self.speed_mps * t, zero, self.altitude_m + self.climb_mps * t]),
                    np.column_stack([self.speed_mps * one, zero, self.climb_mps * one]), np.zeros((t.size, 3)))
        climb = 0.0 if self.kind == "circle" else self.climb_mps
        R, w = self.radius_m, self.speed_mps / self.radius_m
        c, s = np.cos(w * t), np.sin(w * t)
        return (np.column_stack([R * c, R * s, self.altitude_m + climb * t]),
                np.column_stack([-R * w * s, R * w * c, climb * one]),
                np.column_stack([-R * w * w * c, -R * w * w * s, zero]))


#: the leader's AUTO guidance gains (:func:`tracking_accel`)
TRACK_KP_PER_S2 = 1.0
TRACK_KD_PER_S = 2.0


def tracking_accel(ref: Reference, t: float, position: np.ndarray, velocity: np.ndarray,
                   kp: float = TRACK_KP_PER_S2, kd: float = TRACK_KD_PER_S) -> np.ndarray:
    """Leader guidance in AUTO: a_ref + kp (p_ref − p) + kd (v_ref − v), ENU, shape (3,)."""
    p, v, a = ref.at(t)
    return a + kp * (p - position) + kd * (v - velocity)
