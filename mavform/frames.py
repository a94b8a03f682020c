"""The one module that converts frames (DESIGN §3).

* On the wire: MAVLink NED (x north, y east, z down).
* In the control core and the physics: the paper's frame, z up. We fix it as ENU (x east, y north, z up),
  so that it is right-handed; NED -> ENU swaps the horizontal axes and negates z, and is its own inverse.
* The commanded inertial acceleration ``u`` (gravity excluded, eq. (3)-(4)) and the airframe inputs
  ``varsigma = D^T (u + [0, 0, g])`` with ``D`` of eq. (3) a rotation.

All functions are vectorised over a leading axis.
"""

from __future__ import annotations

import numpy as np

G_MPS2 = 9.80665
_SWAP = np.array([1, 0, 2])
_SIGN = np.array([1.0, 1.0, -1.0])


def ned_to_enu(v: np.ndarray) -> np.ndarray:
    """NED vector(s) (..., 3) -> ENU (..., 3)."""
    v = np.asarray(v, dtype=float)
    return v[..., _SWAP] * _SIGN


def enu_to_ned(v: np.ndarray) -> np.ndarray:
    """ENU vector(s) (..., 3) -> NED (..., 3)."""
    v = np.asarray(v, dtype=float)
    return v[..., _SWAP] * _SIGN


def rotation_D(phi: np.ndarray, mu: np.ndarray) -> np.ndarray:
    """D_i of eq. (3), shape (..., 3, 3): columns are the velocity axis, the lateral axis, the normal axis.

    ``phi`` is the azimuth (from x toward y), ``mu`` the flight-path (inclination) angle, radians.
    """
    cp, sp, cm, sm = np.cos(phi), np.sin(phi), np.cos(mu), np.sin(mu)
    zero = np.zeros_like(cp)
    return np.stack([
        np.stack([cm * cp, -sp, -sm * cp], axis=-1),
        np.stack([cm * sp, cp, -sm * sp], axis=-1),
        np.stack([sm, zero, cm], axis=-1),
    ], axis=-2)


def airframe_components(wx, wy, wz, cos_phi, sin_phi, cos_mu, sin_mu):
    """(a_x, a_y, a_z) = Dᵀ w, written out: the three dot products with the columns of D (3).

    ``w = u + [0, 0, g]``; the columns of D are the velocity axis (cμcφ, cμsφ, sμ), the lateral axis
    (−sφ, cφ, 0) and the normal axis (−sμcφ, −sμsφ, cμ). Arrays of any common shape; the physics hot path calls
    this with its own trigonometric values.
    """
    horizontal = wx * cos_phi + wy * sin_phi
    return (cos_mu * horizontal + sin_mu * wz,
            wy * cos_phi - wx * sin_phi,
            cos_mu * wz - sin_mu * horizontal)


def accel_to_airframe(u: np.ndarray, phi: np.ndarray, mu: np.ndarray) -> np.ndarray:
    """ς = Dᵀ(u + [0, 0, g]): inertial acceleration (ENU, gravity excluded) -> airframe inputs (a_x, a_y, a_z)."""
    w = np.asarray(u, dtype=float) + np.array([0.0, 0.0, G_MPS2])
    return np.stack(airframe_components(w[..., 0], w[..., 1], w[..., 2], np.cos(phi), np.sin(phi), np.cos(mu),
                                        np.sin(mu)), axis=-1)


def airframe_to_accel(varsigma: np.ndarray, phi: np.ndarray, mu: np.ndarray) -> np.ndarray:
    """u = D ς − [0, 0, g], the inverse of :func:`accel_to_airframe`, eq. (3)."""
    D = rotation_D(phi, mu)
    return np.einsum("...ij,...j->...i", D, np.asarray(varsigma, dtype=float)) - np.array([0.0, 0.0, G_MPS2])
