"""The follower model of (1)-(4) in the error coordinates: Ξ̇ = ΛΞ + 𝔓u, and its one exact ZOH discretisation.

Ξ = [p; v] (6,), u the commanded acceleration (3,). Every sampled-data computation of the project (the detector
(15), the synthesis' sampled-loop checks, the verification) discretises through :func:`zoh_double_integrator`,
so there is one formula and one rounding. Λ is nilpotent (Λ² = 0), so its exponentials are exact closed forms
(:func:`exp_lambda`, and the ZOH from it), correctly rounded where ``scipy.linalg.expm``'s Padé approximant is
off by an ulp at some T (a test bounds the difference): the detector needs no scipy, which keeps scipy's import
(≈ 0.3 s) out of ``mavform supervise``'s start. :func:`zoh` is the general ZOH (any A, B) by ``expm``.
"""

from __future__ import annotations

import math

import numpy as np

#: The paper's printed G_i (Section 5); eig(G𝔓) = 0.0115 ± 0.140j, 0.417 (ERRATA 8: τ ≈ 87 s).
G_PRINTED = np.array([[0, 0, 0, 0.15, -0.15, -0.08],
                      [0, 0, 0, 0.08, 0.28, -0.30],
                      [0, 0, 0, 0.20, -0.15, 0.01]])

LAMBDA = np.block([[np.zeros((3, 3)), np.eye(3)], [np.zeros((3, 3)), np.zeros((3, 3))]])   # Λ of (4)
PFRAK = np.vstack([np.zeros((3, 3)), np.eye(3)])                                           # 𝔓 of (4)


def zoh(A: np.ndarray, B: np.ndarray, T: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact ZOH discretisation of ẋ = Ax + Bu with u held over a sample of T seconds: x⁺ = Φx + Γu.

    (Φ, Γ) = (e^{AT}, ∫₀ᵀ e^{As} ds B), read off ``scipy.linalg.expm`` of the augmented matrix
    [[A, B], [0, 0]]·T. A is n × n, B is n × m (complex if either is). For the double integrator use
    :func:`zoh_double_integrator`, its closed form.
    """
    A, B = np.asarray(A), np.asarray(B)
    if B.ndim != 2 or A.shape != (B.shape[0], B.shape[0]):
        raise ValueError(f"zoh: expected A (n, n) and B (n, m), got A {A.shape} and B {B.shape}")
    n, m = B.shape
    Mx = np.zeros((n + m, n + m), dtype=complex if np.iscomplexobj(A) or np.iscomplexobj(B) else float)
    Mx[:n, :n], Mx[:n, n:] = A, B
    import scipy.linalg                  # here, not at the top: the supervisor's path uses the closed forms below

    E = scipy.linalg.expm(Mx * T)
    return E[:n, :n], E[:n, n:]


def exp_lambda(t: float, decay: float = 0.0) -> np.ndarray:
    """e^{(Λ − decay·I) t} = e^{−decay·t} (I + Λt), exact since Λ² = 0 and I commutes with Λ (6, 6).

    ``decay`` = Γ gives the detector's A_z = e^{(Λ−Γ)T} of (15) (within 4 ulp of ``scipy.linalg.expm``'s Padé
    value for ΓT ≤ 0.1, 16 for ΓT ≤ 1, where scipy's own rounding grows: a test); ``decay`` = 0 the plant's
    e^{Λt}."""
    return math.exp(-decay * t) * (np.eye(6) + LAMBDA * t)


def zoh_double_integrator(T: float) -> tuple[np.ndarray, np.ndarray]:
    """:func:`zoh` of (Λ, 𝔓) in closed form: ([[I, T I], [0, I]], [T²/2 I; T I])."""
    eye = np.eye(3)
    return np.eye(6) + LAMBDA * T, np.vstack([(T * T / 2) * eye, T * eye])
