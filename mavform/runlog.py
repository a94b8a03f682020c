"""A flown run as arrays: what the metrics (DESIGN §7) and the figures are computed from.

Both the offline loop and the MAVLink supervisor (from its tlog) produce a :class:`RunLog`, so ``reproduce`` and
``demo`` report the same figures the same way. Shapes: K samples, N followers; the leader is separate.
Frame ENU, SI units. Pure data; the run folder these go into is :mod:`mavform.cli.runfolder`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class RunLog:
    t: np.ndarray              # (K,) s since the formation started
    leader: np.ndarray         # (K, 6) Ξ0
    xi: np.ndarray             # (K, N, 6) Ξ_i
    u: np.ndarray              # (K, N, 3) commands sent
    h: np.ndarray              # (K, N, 6) tracking errors
    f_hat: np.ndarray          # (K, N, 3) fault estimates
    residual: np.ndarray       # (K, N) ‖z‖
    triggers: np.ndarray       # (K, N) bool, observer events
    f_true: np.ndarray | None = None   # (K, N, 3) true fault f = −δu + u_a (when known)
    d_true: np.ndarray | None = None   # (K, N, 3) true disturbance (when known)
    detect_time: np.ndarray | None = None  # (N,) first detection, NaN if none
    gamma: float = float("nan")
    guard_events: int = 0
    funnel_reinits: int = 0
    envelope_saturations: int = 0
    meta: dict = field(default_factory=dict)
    bound: np.ndarray | None = None        # (K, N, 6) each follower's funnel M ρ_i(t) flown (None: the nominal)
    in_funnel: np.ndarray | None = None    # (K, N) bool: the follower was in its funnel (not joining / out / lost)

    @property
    def n(self) -> int:
        return self.xi.shape[1]

    @property
    def position_error(self) -> np.ndarray:
        """‖ϖ_i − ϖ_0 − ν_pi‖, shape (K, N) (DESIGN §7)."""
        return np.linalg.norm(self.h[:, :, :3], axis=2)

    def save(self, path) -> None:
        arrays = {k: v for k, v in self.__dict__.items() if isinstance(v, np.ndarray)}
        np.savez_compressed(path, **arrays)

