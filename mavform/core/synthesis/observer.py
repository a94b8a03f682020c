"""The fault observer (21)-(22): its LMI design, the certificates of a given gain, and the design that is used.

Block-diagonal Lyapunov matrix diag(P1, P2), Y = P1 L, decay rate α, ΔL = WFM (full block, S-procedure) and the
trigger error Ξ̃* under rule (23) (S-procedure multiplier σ); docs/synthesis.md §3.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, replace

import cvxpy as cp
import numpy as np

from mavform.core.gains import hand_observer, observer_error_matrix
from mavform.core.model import LAMBDA, PFRAK
from mavform.core.synthesis.solver import _solve, _solve_time
from mavform.errors import SynthesisInfeasible

I3 = np.eye(3)

#: per-axis error poles of the structured observer (rad/s): fast enough to follow Section 5's faults to 10 %
OBSERVER_POLE = 15.0
#: decay rate the observer certificates prove (s⁻¹): τ ≤ 1 s, the acceptance bound
CERT_ALPHA = 1.0


def observer_lmi(g: float, alpha: float, eta: float, pi_gain: float, amp: float, L_fixed: np.ndarray | None = None):
    """Observer (21)-(22) with G = [0 | g I3]: L robust to ΔL = amp·F (FᵀF ≤ I), trigger error Ξ̃* with (23).

    V = Ξ̃ᵀP1Ξ̃ + ξ̃ᵀP2ξ̃, Y = P1 L; V̇ + 2αV + σ(ηΞ̃ᵀΠΞ̃ − Ξ̃*ᵀΠΞ̃*) + τ(|p|² − |q|²) < 0 with
    p = Ξ̃ + Ξ̃*, q = F p (docs/synthesis.md §3). Returns (status, L, G, solve_time_s).

    With ``L_fixed`` the same inequality is a *certificate* for a given L (Y = P1 L is then linear in P1).
    """
    G = np.hstack([np.zeros((3, 3)), g * I3])
    AG = LAMBDA + PFRAK @ G
    P1 = cp.Variable((6, 6), symmetric=True)
    P2 = cp.Variable((3, 3), symmetric=True)
    Y = cp.Variable((6, 6)) if L_fixed is None else P1 @ L_fixed
    sig = cp.Variable(nonneg=True)
    tau = cp.Variable(nonneg=True)
    t = cp.Variable()
    Pi = pi_gain * np.eye(6)
    A11 = P1 @ AG - Y
    A12 = P1 @ PFRAK - AG.T @ G.T @ P2
    A22 = -P2 @ G @ PFRAK
    He11 = A11 + A11.T + 2 * alpha * P1 + sig * eta * Pi + tau * np.eye(6)
    He22 = A22 + A22.T + 2 * alpha * P2
    Z = np.zeros
    Mx = cp.bmat([[He11, A12, -Y + tau * np.eye(6), -amp * P1],
                  [A12.T, He22, Z((3, 6)), Z((3, 6))],
                  [-Y.T + tau * np.eye(6), Z((6, 3)), tau * np.eye(6) - sig * Pi, Z((6, 6))],
                  [-amp * P1, Z((6, 3)), Z((6, 6)), -tau * np.eye(6)]])
    cons = [P1 >> np.eye(6), P2 >> 1e-6 * np.eye(3), (Mx + Mx.T) / 2 << -1e-6 * np.eye(21)]
    if L_fixed is None:
        cons.append(cp.norm(Y, 2) <= t)
        prob = cp.Problem(cp.Minimize(t), cons)
    else:
        prob = cp.Problem(cp.Minimize(0), cons)
    status = _solve(prob)
    if status not in ("optimal", "optimal_inaccurate") or P1.value is None:
        return status, None, G, _solve_time(prob)
    L = L_fixed if L_fixed is not None else np.linalg.solve(P1.value, Y.value)
    return status, L, G, _solve_time(prob)


def certify_observer(L: np.ndarray, G: np.ndarray, alpha: float, eta: float, pi_gain: float, amp: float
                     ) -> tuple[str, float]:
    """Certificate for a *given* observer gain: a full 9 × 9 Lyapunov matrix for the error system (22).

    x = [Ξ̃; ξ̃], e = Ξ̃* the trigger error, p = Cx + e (C = [I₆ 0]) and q = F p with ‖F‖ ≤ 1 the gain perturbation
    ΔL = amp·F: ẋ = A_L x − E L e − amp E q (E = [I₆; 0], A_L of :func:`~mavform.core.gains.observer_error_matrix`).
    Find P ≻ I, σ, τ ≥ 0 with V̇ + 2αV + σ(η xᵀCᵀΠCx − eᵀΠe) + τ(‖p‖² − ‖q‖²) < 0 for all (x, e, q):
    the decay rate α holds for every admissible perturbation and every trigger error allowed by (23).
    Linear in (P, σ, τ) for fixed L and α. Returns (status, solve_time_s).
    """
    A = observer_error_matrix(L, G)
    E = np.vstack([np.eye(6), np.zeros((3, 6))])
    C = np.hstack([np.eye(6), np.zeros((6, 3))])
    Pi = pi_gain * np.eye(6)
    P = cp.Variable((9, 9), symmetric=True)
    sig = cp.Variable(nonneg=True)
    tau = cp.Variable(nonneg=True)
    m11 = P @ A + A.T @ P + 2 * alpha * P + sig * eta * (C.T @ Pi @ C) + tau * (C.T @ C)
    m12 = -P @ E @ L + tau * C.T
    m13 = -amp * (P @ E)
    Mx = cp.bmat([[m11, m12, m13],
                  [m12.T, tau * np.eye(6) - sig * Pi, np.zeros((6, 6))],
                  [m13.T, np.zeros((6, 6)), -tau * np.eye(6)]])
    prob = cp.Problem(cp.Minimize(0), [P >> np.eye(9), (Mx + Mx.T) / 2 << -1e-7 * np.eye(21)])
    return _solve(prob), _solve_time(prob)


class ObserverPolytopeCertificate:
    """Less conservative certificate for a *given* observer gain: ΔL = δ(t)·amp·I₆, |δ| ≤ 1 (repeated scalar).

    The Section 5 perturbation is ΔL = sin(t)·I₆: a repeated real scalar, not a full block F. The error system
    ẋ = A(δ)x − E(L + δ amp I)e is affine in δ, so a common P ≻ I at the two vertices δ = ±1 proves the decay
    rate α for every δ(t) ∈ [−1, 1] varying arbitrarily fast (polytopic quadratic stability; it needs no
    multiplier at all, and is never more conservative than a D-scaling with D ≻ 0 commuting with δI). The trigger
    error e = Ξ̃* of (23) enters through σ(η‖Π^½Ξ̃‖² − ‖Π^½e‖²) ≥ 0 with one scalar σ: (23) bounds the norm of
    the whole 6-vector, so e may put all its energy in one axis and a per-axis multiplier would not be valid.
    η is a ``cp.Parameter`` (DPP), so :meth:`max_eta` bisects without recompiling.
    """

    def __init__(self, L: np.ndarray, G: np.ndarray, alpha: float, pi_gain: float, amp: float):
        E = np.vstack([np.eye(6), np.zeros((3, 6))])
        C = np.hstack([np.eye(6), np.zeros((6, 3))])
        Pi = pi_gain * np.eye(6)
        self.eta = cp.Parameter(nonneg=True)
        P = cp.Variable((9, 9), symmetric=True)
        sig = cp.Variable(nonneg=True)
        cons = [P >> np.eye(9)]
        for d in (-1.0, 1.0):
            Ld = L + d * amp * np.eye(6)
            A = observer_error_matrix(Ld, G)
            m11 = P @ A + A.T @ P + 2 * alpha * P + (sig * self.eta) * (C.T @ Pi @ C)
            m12 = -P @ E @ Ld
            Mx = cp.bmat([[m11, m12], [m12.T, -sig * Pi]])
            cons.append((Mx + Mx.T) / 2 << -1e-7 * np.eye(15))
        self.problem = cp.Problem(cp.Minimize(0), cons)
        self.solve_time_s = 0.0

    def status(self, eta: float) -> str:
        self.eta.value = eta
        st = _solve(self.problem)
        self.solve_time_s += _solve_time(self.problem)
        return st

    def max_eta(self, eta_hi: float, steps: int = 5) -> float:
        """Largest η in [0, eta_hi) (bisection, ``steps`` solves) with a certificate, given one at η = 0 and none
        at eta_hi (the caller has checked both)."""
        lo, hi = 0.0, eta_hi
        for _ in range(steps):
            mid = (lo + hi) / 2
            lo, hi = (mid, hi) if self.status(mid) == "optimal" else (lo, mid)
        return lo


def trigger_loop_gain(L: np.ndarray, G: np.ndarray) -> tuple[float, float]:
    """‖e → Ξ̃‖∞ of the error system (22), e the trigger error (frequency sweep), and the peak frequency.

    Necessary condition for *any* certificate that uses only the sector bound of (23), ‖e‖² ≤ η‖Ξ̃‖² (Π = πI):
    η‖e → Ξ̃‖∞² < 1 (small-gain theorem; the bound admits an LTI e = ΔΞ̃ with ‖Δ‖ ≤ √η, and one of norm
    1/‖e → Ξ̃‖∞ destabilises).
    """
    A = observer_error_matrix(L, G)
    E = np.vstack([np.eye(6), np.zeros((3, 6))])
    C = np.hstack([np.eye(6), np.zeros((6, 3))])
    B = -E @ L
    w = np.concatenate([[0.0], np.logspace(-3, 3, 600)])
    X = np.linalg.solve(1j * w[:, None, None] * np.eye(9)[None] - A[None], np.broadcast_to(B, (len(w),) + B.shape))
    s = np.linalg.svd(C[None] @ X, compute_uv=False)[:, 0]
    i = int(np.argmax(s))
    return float(s[i]), float(w[i])


def observer_slowest_tau(L, G, amp, n_random=20, seed=0) -> float:
    """Slowest time constant −1/max Re eig of (22) over ΔL ∈ {±amp I, random ‖F‖ ≤ 1} (Ξ̃* = 0)."""
    rng = np.random.default_rng(seed)
    Fs = [np.eye(6), -np.eye(6), np.zeros((6, 6))]
    for _ in range(n_random):
        F = rng.standard_normal((6, 6))
        Fs.append(F / np.linalg.norm(F, 2) * rng.uniform(0, 1))
    worst = -np.inf
    for F in Fs:
        worst = max(worst, float(np.max(np.linalg.eigvals(observer_error_matrix(L + amp * F, G)).real)))
    return math.inf if worst >= 0 else -1.0 / worst

# ----------------------------------------------------------------------------------------------------------
# the designs

@dataclass(frozen=True)
class ObserverLMIDesign:
    """L and G = [0 | g I₃] from :func:`observer_lmi` at decay rate ``alpha`` (s⁻¹), with the verified slowest
    time constant (s), the solver time (s) and the (alpha, g, status) of every attempt."""

    L: np.ndarray
    G: np.ndarray
    alpha: float
    g: float
    slowest_tau_s: float
    lmi_solve_time_s: float
    tried: tuple[tuple[float, float, str], ...]

    def to_json(self) -> dict:
        """The ``observer.lmi_design`` entry of gains.json (DESIGN §9)."""
        return {"L": self.L.tolist(), "G": self.G.tolist(), "alpha": self.alpha, "g": self.g,
                "slowest_tau_s": self.slowest_tau_s, "lmi_solve_time_s": self.lmi_solve_time_s,
                "tried": list(self.tried)}


@dataclass(frozen=True)
class ObserverCertificate:
    """What is proved about the used observer gain.

    ``full_block_with_trigger``: status of :func:`certify_observer` (full-block ΔL, trigger error at η).
    Repeated scalar ΔL = δ(t)·amp·I₆ (:class:`ObserverPolytopeCertificate`, decay ``alpha``): status
    ``without_trigger`` and ``at_eta`` (η = ``eta``), certified for η ≤ ``eta_certified``. ``trigger_loop_gain``
    ‖e → Ξ̃‖∞ (peak at ``trigger_loop_gain_at_radps`` rad/s) and the small-gain limit 1/gain² of any
    sector-based certificate.
    """

    full_block_with_trigger: str
    alpha: float
    without_trigger: str
    at_eta: str
    eta: float
    eta_certified: float
    trigger_loop_gain: float
    trigger_loop_gain_at_radps: float
    eta_small_gain_limit: float

    def to_json(self) -> dict:
        """The ``observer.certificate`` entry of gains.json (DESIGN §9)."""
        return {"full_block_with_trigger": self.full_block_with_trigger,
                "repeated_scalar": {"alpha": self.alpha, "without_trigger": self.without_trigger,
                                    "at_eta": self.at_eta, "eta": self.eta, "eta_certified": self.eta_certified},
                "trigger_loop_gain": self.trigger_loop_gain,
                "trigger_loop_gain_at_radps": self.trigger_loop_gain_at_radps,
                "eta_small_gain_limit": self.eta_small_gain_limit}


@dataclass(frozen=True)
class ObserverDesign:
    """The observer gains the synthesis returns (L 6 × 6, G 3 × 6), how they were designed and what certifies
    them; ``eta`` and ``amplitude`` are the trigger threshold and the ΔL amplitude they were checked for."""

    L: np.ndarray
    G: np.ndarray
    alpha: float | None
    g: float
    slowest_tau_s: float
    design: str
    pole: float
    lmi_certificate_with_trigger: str
    certificate: ObserverCertificate
    lmi_design: ObserverLMIDesign | None     # None: the comparison LMI is infeasible at this η
    lmi_solve_time_s: float
    eta: float
    amplitude: float

    def to_json(self) -> dict:
        """The ``observer`` entry of gains.json (DESIGN §9)."""
        return {"alpha": self.alpha, "g": self.g, "slowest_tau_s": self.slowest_tau_s, "design": self.design,
                "pole": self.pole, "lmi_certificate_with_trigger": self.lmi_certificate_with_trigger,
                "certificate": self.certificate.to_json(),
                "lmi_design": None if self.lmi_design is None else self.lmi_design.to_json(),
                "eta": self.eta, "amplitude": self.amplitude}


def design_observer(scn, alpha: float = 1.5) -> ObserverDesign:
    """The observer gains: a structured pole placement (used), an LMI design (certified, kept for comparison).

    Two requirements pull apart (docs/synthesis.md §3):

    * the estimate has to follow faults varying at 0.5-0.8 rad/s to 10 %: the error of a triple pole at −p to a
      signal at ω is ≈ 3ω/p, so p ≈ 15 rad/s;
    * the relative trigger (23) fires whenever ‖Ξ* − Ξ‖² > η‖Ξ − Ξ̂‖²: the tighter the observer holds Ξ̂ to Ξ,
      the more often it fires (with the model-propagated hold, about once per T·l_vv/√η samples).

    The LMI (block-diagonal Lyapunov matrix, Y = P1 L, decay α, robust to ΔL, the trigger error as S-procedure
    input) certifies only designs that either converge slowly (α = 1.5: τ = 0.18 s, the estimate error on the
    time-varying fault of Section 5 is 16 %) or, when fast, have a large direct velocity gain and fire at every
    allowed instant (50 % of the samples). The structured gain of :func:`~mavform.core.gains.hand_observer`
    (poles at −15, G = [0 | 15 I₃]) meets both acceptance figures (estimate ≤ 7 %, ≈ 20 % of samples) and is
    verified independently (Hurwitz at ΔL = ±I and for random ‖F‖ ≤ 1, slowest τ); it is used. The full 9 × 9
    Lyapunov certificate with the trigger error (:func:`certify_observer`) is attempted and its status reported:
    at η = 0.5 it fails for this gain — the honest limit of the S-procedure bound on (23).

    Depends only on (η, π, ΔL amplitude) — not on the graph — and is solved once per process for each of them.
    """
    d = _design_observer(float(scn.eta), float(scn.pi_gain), float(scn.observer_perturbation), float(alpha))
    return replace(d, L=d.L.copy(), G=d.G.copy())       # the cached design's arrays are never handed out


@functools.lru_cache(maxsize=16)
def _design_observer(eta: float, pi_gain: float, amp: float, alpha: float) -> ObserverDesign:
    """:func:`design_observer` on the scenario's scalars (a pure function of them, so it is cached)."""
    t_solve = 0.0
    L, G = hand_observer(OBSERVER_POLE, OBSERVER_POLE)
    tau_s = observer_slowest_tau(L, G, amp)
    if not tau_s < 1.0:
        raise SynthesisInfeasible("verification_failed", f"structured observer: slowest τ = {tau_s:.3g} s")
    cert_status, dt = certify_observer(L, G, 1.0, eta, pi_gain, amp)
    t_solve += dt
    # the less conservative certificate: ΔL = δ(t)·I₆ as a polytope, the trigger error with its sector bound
    gain, w_peak = trigger_loop_gain(L, G)
    eta_sg = 1.0 / gain**2                     # no sector-based certificate can exist beyond this η
    poly = ObserverPolytopeCertificate(L, G, CERT_ALPHA, pi_gain, amp)
    poly_no_trigger = poly.status(0.0)
    poly_eta = poly.status(eta)
    if poly_eta == "optimal":
        eta_cert = eta
    elif poly_no_trigger == "optimal":
        eta_cert = poly.max_eta(min(eta_sg, eta))     # certified on [0, eta_cert]
    else:
        eta_cert = 0.0
    t_solve += poly.solve_time_s
    try:                            # a comparison only (control.observer_G = "lmi" flies it): never blocks the gains
        lmi = _design_observer_lmi(eta, pi_gain, amp, alpha)
        t_solve += lmi.lmi_solve_time_s
    except SynthesisInfeasible:     # e.g. trigger.eta = 1: the S-procedure bound on (23) leaves no margin
        lmi = None
    certificate = ObserverCertificate(cert_status, CERT_ALPHA, poly_no_trigger, poly_eta, eta, eta_cert,
                                      gain, w_peak, eta_sg)
    return ObserverDesign(L, G, None, OBSERVER_POLE, tau_s, "pole placement", OBSERVER_POLE, cert_status,
                          certificate, lmi, t_solve, eta, amp)


def design_observer_lmi(scn, alpha: float = 1.5) -> ObserverLMIDesign:
    """L and G = [0 | g I3] from the observer LMI with decay rate alpha (τ < 1/alpha), robust to ΔL and the
    trigger error (selectable as ``control.observer_G = "lmi"``)."""
    return _design_observer_lmi(float(scn.eta), float(scn.pi_gain), float(scn.observer_perturbation), float(alpha))


def _design_observer_lmi(eta: float, pi_gain: float, amp: float, alpha: float) -> ObserverLMIDesign:
    tried = []
    t_solve = 0.0
    for a in (alpha, 1.25, 1.0):
        for g in (4.0, 2.0, 6.0, 3.0):
            status, L, G, dt = observer_lmi(g, a, eta, pi_gain, amp)
            t_solve += dt
            tried.append((a, g, status))
            if L is None:
                continue
            tau_s = observer_slowest_tau(L, G, amp)
            if tau_s < 1.0:
                return ObserverLMIDesign(L, G, a, g, tau_s, t_solve, tuple(tried))
    raise SynthesisInfeasible("infeasible", f"control.observer_G = 'lmi': the observer LMI gives no verified slowest "
                                            f"τ < 1 s at trigger.eta = {eta:g} (tried alpha 1.5 / 1.25 / 1, g 2-6: "
                                            f"{sum(t[2] == 'infeasible' for t in tried)} of {len(tried)} infeasible); "
                                            f"a smaller trigger.eta, or observer_G = 'designed'")

