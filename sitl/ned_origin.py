"""Geodetic ↔ local NED, flat earth about an origin (:mod:`sitl.jsbsim_airframe`'s frames, its module docstring):
the WGS-84 radii of curvature at the origin latitude φ₀, R_N = a / √(1 − e² sin²φ₀) (prime vertical) and
R_M = R_N (1 − e²) / (1 − e² sin²φ₀) (meridian); north = (φ − φ₀)(R_M + h₀), east = (λ − λ₀)(R_N + h₀) cos φ₀,
down = h₀ − h, and its exact inverse. Pure."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

_WGS84_A_M = 6378137.0
_WGS84_E2 = 6.69437999014e-3


@dataclass(frozen=True)
class NedOrigin:
    """The local NED origin and its flat-earth scale factors (module docstring)."""

    lat_deg: float = 47.397742      # PX4 SITL's default home (Zurich), any point will do
    lon_deg: float = 8.545594
    alt_m: float = 300.0

    def _radii(self) -> tuple[float, float]:
        s = np.sin(np.deg2rad(self.lat_deg))
        w = 1.0 - _WGS84_E2 * s * s
        r_n = _WGS84_A_M / np.sqrt(w)
        return r_n * (1.0 - _WGS84_E2) / w, r_n

    def to_ned(self, lat_rad: np.ndarray, lon_rad: np.ndarray, alt_m: np.ndarray) -> np.ndarray:
        """(n,) geodetic latitude, longitude (rad), height above sea level (m) → (n, 3) NED, m."""
        r_m, r_n = self._radii()
        out = np.empty((np.shape(lat_rad)[0], 3))
        out[:, 0] = (lat_rad - np.deg2rad(self.lat_deg)) * (r_m + self.alt_m)
        lat0 = np.deg2rad(self.lat_deg)
        out[:, 1] = (lon_rad - np.deg2rad(self.lon_deg)) * (r_n + self.alt_m) * np.cos(lat0)
        out[:, 2] = self.alt_m - alt_m
        return out

    def to_geodetic(self, ned: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The inverse of :meth:`to_ned`: (n, 3) NED → latitude, longitude (rad), height above sea level (m).
        """
        ned = np.asarray(ned, dtype=float)
        r_m, r_n = self._radii()
        lat = np.deg2rad(self.lat_deg) + ned[:, 0] / (r_m + self.alt_m)
        lon = np.deg2rad(self.lon_deg) + ned[:, 1] / ((r_n + self.alt_m) * np.cos(np.deg2rad(self.lat_deg)))
        return lat, lon, self.alt_m - ned[:, 2]
