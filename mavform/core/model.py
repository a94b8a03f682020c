"""The follower model of (1)-(4) in the error coordinates: Ξ̇ = ΛΞ + 𝔓u, and its one exact ZOH discretisation.

Ξ = [p; v] (6,), u the commanded acceleration (3,). Every sampled-data computation of the project (the detector
(15), the synthesis' sampled-loop checks, the verification) discretises through :func:`zoh`, so there is one
formula and one rounding.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg

#: The paper's printed G_i (Section 5); eig(G𝔓) = 0.0115 ± 0.140j, 0.417 (ERRATA 8: τ ≈ 87 s).
G_PRINTED = np.array([[0, 0, 0, 0.15, -0.15, -0.08],
                      [0, 0, 0, 0.08, 0.28, -0.30],
                      [0, 0, 0, 0.20, -0.15, 0.01]])

LAMBDA = np.block([[np.zeros((3, 3)), np.eye(3)], [np.zeros((3, 3)), np.zeros((3, 3))]])   # Λ of (4)
PFRAK = np.vstack([np.zeros((3, 3)), np.eye(3)])                                           # 𝔓 of (4)


def zoh(A: np.ndarray, B: np.ndarray, T: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact ZOH discretisation of ẋ = Ax + Bu with u held over a sample of T seconds: x⁺ = Φx + Γu.

    (Φ, Γ) = (e^{AT}, ∫₀ᵀ e^{As} ds B), read off ``scipy.linalg.expm`` of the augmented matrix
    [[A, B], [0, 0]]·T. A is n × n, B is n × m (complex if either is). For the double integrator
    ``zoh(LAMBDA, PFRAK, T)`` = ([[I, T I], [0, I]], [T²/2 I; T I]).
    """
    A, B = np.asarray(A), np.asarray(B)
    if B.ndim != 2 or A.shape != (B.shape[0], B.shape[0]):
        raise ValueError(f"zoh: expected A (n, n) and B (n, m), got A {A.shape} and B {B.shape}")
    n, m = B.shape
    Mx = np.zeros((n + m, n + m), dtype=complex if np.iscomplexobj(A) or np.iscomplexobj(B) else float)
    Mx[:n, :n], Mx[:n, n:] = A, B
    E = scipy.linalg.expm(Mx * T)
    return E[:n, :n], E[:n, n:]
