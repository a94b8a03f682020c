"""The tracking loop (26): the decomposed robust H∞ LMI (docs/synthesis.md §2) and the search for K = [kp I, kv I].

Per eigenvalue λ of (H + C) (K1 = K2 = K, diagonalisable H + C, common s for all followers):
ż = (Λ − λ𝔓(K + WFM')S²) z + 𝔓w. With r = √|λ|, c = λ/|λ|, p' = r p and τ = r t the mode becomes
A'(c, r, s) = [[0, I], [−c K_p s_p², −c r K_v s_v²]], affine in (Re c, Im c, r, s_p², s_v²) separately
(multi-affine): an LMI with a Lyapunov matrix P(r) = P0 + r P1 (multi-convexity in r) common to all vertices of
that box proves robust H∞ for every λ in the box, every time-varying s in the s-box and every F(t), FᵀF ≤ I
(S-procedure, Lemma 1). K is searched over a small grid (the S² factor between K and the state prevents the
usual Y = KQ linearisation); the LMI in (P0, P1, τ, γ²) is linear for fixed K.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import cvxpy as cp
import numpy as np

from mavform.core.synthesis.sampled import _diag_perturbations, _sampled_radius_pairs, sampled_ok
from mavform.core.synthesis.solver import _EPS, _solve, _solve_time
from mavform.core.synthesis.spectrum import GraphSpectrum
from mavform.errors import SynthesisInfeasible

S_HI_CANDIDATES = (3.0, 2.5, 2.25, 2.0, 1.875, 1.75, 1.625, 1.5, 1.375, 1.25, 1.125, 1.0)
GAIN_MARGIN = 1.25      # the sampled loop must stay stable for s² up to GAIN_MARGIN · s_hi²


@dataclass(frozen=True)
class TrackingProblem:
    """Data of the decomposed tracking LMI: spectrum box, perturbation in our coordinates, s-box."""

    r_lo: float
    r_hi: float
    cos_th: float
    sin_th: float
    W: np.ndarray        # 3 × q
    Mp: np.ndarray       # p × 6  (M' = M D∞⁻¹)
    s_lo: float = 1.0


def _c_vertices(tp: TrackingProblem) -> list[complex]:
    """Vertices of a triangle containing the arc {e^{jφ}: |φ| ≤ θ_max} of c = λ/|λ|: (cos θ, ±sin θ) and the
    meeting point of the tangents at ±θ, 1/cos θ (one vertex for a real spectrum)."""
    if tp.sin_th == 0.0:
        return [1.0 + 0j]
    return [complex(tp.cos_th, -tp.sin_th), complex(tp.cos_th, tp.sin_th), complex(1.0 / tp.cos_th, 0.0)]


def _realify(X):
    """Complex n×n (numpy) → real 2n×2n [[Re, −Im], [Im, Re]]."""
    return np.block([[X.real, -X.imag], [X.imag, X.real]])


def _axis_blocks(W: np.ndarray, Mp: np.ndarray) -> list[tuple[float, float, float]] | None:
    """The tracking LMI split per axis when the perturbation acts per axis, else None.

    If W is 3 × 3 diagonal and row i of M' touches only p_i and v_i (Section 5: W = I₃, M' = [diag(m), 0]), every
    matrix of the LMI is per-axis diagonal; sign flips of one axis (of x, w, q and p together) leave the data and
    the uncertainty set {‖F‖ ≤ 1} invariant, so averaging any feasible P over them gives a feasible P that is
    block diagonal per axis: the 6-state LMI is then exactly the set of 2-state LMIs, one per axis, with common
    τ and γ (lossless). An axis whose (|w|, |m_p|, |m_v|) is dominated by another's (|w| smaller and (m_p, m_v) a
    shorter multiple) is implied by it and dropped. Returns the list of (w, m_p, m_v) per kept axis.
    """
    W, Mp = np.asarray(W, float), np.asarray(Mp, float)
    if W.shape != (3, 3) or Mp.shape != (3, 6) or not np.allclose(W, np.diag(np.diag(W))):
        return None
    mask = np.zeros((3, 6), bool)
    for i in range(3):
        mask[i, i] = mask[i, 3 + i] = True
    if not np.allclose(Mp[~mask], 0.0):
        return None
    axes = [(abs(float(W[i, i])), float(Mp[i, i]), float(Mp[i, 3 + i])) for i in range(3)]
    axes = [(w, mp * (1 if (mp, mv) >= (0, 0) else -1), mv * (1 if (mp, mv) >= (0, 0) else -1))
            for w, mp, mv in axes]

    def dominated(a, b):   # a implied by b
        wa, pa, va = a
        wb, pb, vb = b
        nb = math.hypot(pb, vb)
        if wa > wb + 1e-12:
            return False
        if nb == 0.0:
            return math.hypot(pa, va) == 0.0
        t = (pa * pb + va * vb) / nb**2
        return abs(t) <= 1 + 1e-12 and math.hypot(pa - t * pb, va - t * vb) <= 1e-12 * nb

    kept: list[tuple[float, float, float]] = []
    for i, a in enumerate(axes):
        if any(dominated(a, b) and (not dominated(b, a) or j < i) for j, b in enumerate(axes) if j != i):
            continue
        kept.append(a)
    return kept


class TrackingLMI:
    """The decomposed tracking LMI (docs/synthesis.md §2) compiled once, re-solved for each (kp, kv, s_hi, box).

    The vertex data enter as ``cp.Parameter``s (the realified A' and r·A' of each vertex, B_Δ, r·B_Δ, C_Δ, r and
    the output weight 1/r_lo²), so P(r)A' = P0 A' + P1 (rA') is parameter-affine and the problem is DPP: cvxpy
    canonicalises it once and each re-solve only refills the parameters. The structure (real or complex
    spectrum, the per-axis split of :func:`_axis_blocks`) is fixed at construction.
    """

    def __init__(self, cplx: bool, W: np.ndarray, Mp: np.ndarray, split: bool = True):
        self.cplx = cplx
        self.W, self.Mp = np.asarray(W, float), np.asarray(Mp, float)
        axes = _axis_blocks(self.W, self.Mp) if split else None
        if axes is None:     # one block: the full 6-state LMI
            self.blocks = [("full", 3, self.W, self.Mp)]
        else:                # one 2-state block per (non-dominated) axis
            self.blocks = [("axis", 1, np.array([[w]]), np.array([[mp, mv]])) for w, mp, mv in axes]
        self.n_c = 3 if cplx else 1
        f = 2 if cplx else 1
        self.tau = cp.Variable(nonneg=True)
        self.g2 = cp.Variable(nonneg=True)
        self.r_par = {k: cp.Parameter(nonneg=True, name=f"r{k}") for k in range(2)}
        self.cz = cp.Parameter(nonneg=True, name="inv_rlo2")
        self.params: list[tuple[tuple, dict]] = []      # (vertex key, {name: Parameter}) per block and vertex
        self.mc_params: list[tuple[tuple, cp.Parameter]] = []
        self.P = []
        cons = []
        for bi, (_, k, Wb, Mb) in enumerate(self.blocks):
            m = 2 * k * f
            P0 = cp.Variable((m, m), symmetric=True)
            P1 = cp.Variable((m, m), symmetric=True)
            self.P.append((P0, P1))
            nw, nq, npd = k * f, Wb.shape[1] * f, Mb.shape[0] * f
            Bw = self._R(np.vstack([np.zeros((k, k)), np.eye(k)]).astype(complex))
            for ci in range(self.n_c):
                for si in range(2):
                    A1 = cp.Parameter((m, m), name=f"A1_{bi}_{ci}_{si}")
                    self.mc_params.append(((bi, ci, si), A1))
                    X = P1 @ A1
                    cons.append((X + X.T) / 2 >> 0)                          # multi-convexity in r
            for ri in range(2):
                r = self.r_par[ri]
                cons.append(P0 + r * P1 >> _EPS * np.eye(m))
                for ci in range(self.n_c):
                    for spi in range(2):
                        for svi in range(2):
                            ps = {"A": cp.Parameter((m, m)), "rA": cp.Parameter((m, m)),
                                  "Bd": cp.Parameter((m, nq)), "rBd": cp.Parameter((m, nq)),
                                  "Cd": cp.Parameter((npd, m))}
                            self.params.append(((bi, ri, ci, spi, svi), ps))
                            PA = P0 @ ps["A"] + P1 @ ps["rA"]
                            PBw = P0 @ Bw + r * (P1 @ Bw)
                            PBd = P0 @ ps["Bd"] + P1 @ ps["rBd"]
                            Cz = self.cz * np.diag(([1.0] * k + [0.0] * k) * f) + np.diag(([0.0] * k + [1.0] * k) * f)
                            top = PA + PA.T + Cz
                            Mx = cp.bmat([
                                [top, PBw, PBd, self.tau * ps["Cd"].T],
                                [PBw.T, -self.g2 * np.eye(nw), np.zeros((nw, nq)), np.zeros((nw, npd))],
                                [PBd.T, np.zeros((nq, nw)), -self.tau * np.eye(nq), np.zeros((nq, npd))],
                                [self.tau * ps["Cd"], np.zeros((npd, nw)), np.zeros((npd, nq)),
                                 -self.tau * np.eye(npd)]])
                            cons.append((Mx + Mx.T) / 2 << -_EPS * np.eye(Mx.shape[0]))
        self.problem = cp.Problem(cp.Minimize(self.g2), cons)
        if not self.problem.is_dpp():      # a structural property of the construction, checked once
            raise AssertionError("tracking LMI is not DPP")

    def _R(self, X):
        X = np.asarray(X, dtype=complex)
        return _realify(X) if self.cplx else X.real

    def _block_mats(self, bi, c, r, kp, kv, sp, sv):
        _, k, Wb, Mb = self.blocks[bi]
        Ik, Zk = np.eye(k), np.zeros((k, k))
        A = np.block([[Zk, Ik], [-c * kp * sp**2 * Ik, -c * r * kv * sv**2 * Ik]])
        Bd = -c * np.vstack([np.zeros((k, Wb.shape[1])), Wb])
        Cd = np.hstack([Mb[:, :k] * sp**2, r * Mb[:, k:] * sv**2]).astype(complex)
        return self._R(A), self._R(Bd), self._R(Cd)

    def solve(self, kp: float, kv: float, s_hi: float, tp: "TrackingProblem") -> tuple[str, float | None, dict]:
        cvs = _c_vertices(tp)
        if (len(cvs) > 1) != self.cplx:
            raise ValueError("spectrum box does not match the compiled structure (real/complex)")
        rs = (tp.r_lo, tp.r_hi)
        svals = (tp.s_lo, s_hi)
        self.cz.value = 1.0 / tp.r_lo**2
        for ri in range(2):
            self.r_par[ri].value = rs[ri]
        for (bi, ci, si), A1 in self.mc_params:
            _, k, _, _ = self.blocks[bi]
            Ik, Zk = np.eye(k), np.zeros((k, k))
            A1.value = self._R(np.block([[Zk, Zk], [Zk, -cvs[ci] * kv * svals[si]**2 * Ik]]))
        for (bi, ri, ci, spi, svi), ps in self.params:
            r = rs[ri]
            A, Bd, Cd = self._block_mats(bi, cvs[ci], r, kp, kv, svals[spi], svals[svi])
            ps["A"].value, ps["rA"].value = A, r * A
            ps["Bd"].value, ps["rBd"].value = Bd, r * Bd
            ps["Cd"].value = Cd
        status = _solve(self.problem)
        dt = _solve_time(self.problem)
        if status not in ("optimal", "optimal_inaccurate") or self.g2.value is None:
            return status, None, {"solve_time_s": dt}
        gamma = float(np.sqrt(max(self.g2.value, 0.0))) / tp.r_lo
        return status, gamma, {"P0": [P0.value for P0, _ in self.P], "P1": [P1.value for _, P1 in self.P],
                               "tau": float(self.tau.value), "solve_time_s": dt,
                               "blocks": [b[0] for b in self.blocks]}


@functools.lru_cache(maxsize=8)
def _compiled(cplx: bool, W_bytes: bytes, Mp_bytes: bytes, shapes: tuple) -> TrackingLMI:
    """One compiled :class:`TrackingLMI` per structure and perturbation, reused across syntheses in a process:
    every solve refills all its parameters (DPP), so a re-solve is independent of what was solved before."""
    W = np.frombuffer(W_bytes).reshape(shapes[0])
    Mp = np.frombuffer(Mp_bytes).reshape(shapes[1])
    return TrackingLMI(cplx, W, Mp)


def compiled_tracking_lmi(cplx: bool, W, Mp) -> TrackingLMI:
    """The cached :class:`TrackingLMI` for a real (``cplx`` False) or complex spectrum and the perturbation W, M'."""
    W, Mp = np.ascontiguousarray(W, float), np.ascontiguousarray(Mp, float)
    return _compiled(bool(cplx), W.tobytes(), Mp.tobytes(), (W.shape, Mp.shape))


def tracking_lmi(kp: float, kv: float, s_hi: float, tp: TrackingProblem,
                 compiled: TrackingLMI | None = None) -> tuple[str, float | None, dict]:
    """Robust H∞ LMI of the decomposed tracking loop (docs/synthesis.md §2) for K = [kp I, kv I].

    Returns (status, gamma, certificate); gamma bounds ‖w → h‖∞ of every mode with λ in the spectrum box, for
    every time-varying s ∈ [s_lo, s_hi]² (s_p, s_v) and every F(t) with FᵀF ≤ I. Pass ``compiled`` (a
    :class:`TrackingLMI` of the same structure) to re-solve without recompiling.
    """
    if compiled is None:
        compiled = TrackingLMI(len(_c_vertices(tp)) > 1, tp.W, tp.Mp)
    return compiled.solve(kp, kv, s_hi, tp)


def tracking_lmi_full(kp: float, kv: float, s_hi: float, tp: TrackingProblem) -> tuple[str, float | None, dict]:
    """The same LMI with one full 6-state block (no per-axis split): the reference the split is tested against."""
    return TrackingLMI(len(_c_vertices(tp)) > 1, tp.W, tp.Mp, split=False).solve(kp, kv, s_hi, tp)

# ----------------------------------------------------------------------------------------------------------
# the search

@dataclass(frozen=True)
class SpectrumBox:
    """The box of (r, c) the tracking LMI covers: r = √|λ| ∈ [r_lo, r_hi], |arg λ| ≤ θ_max."""

    r_lo: float
    r_hi: float
    cos_theta: float
    sin_theta: float

    def to_json(self) -> dict:
        """The ``tracking.spectrum_box`` entry of gains.json."""
        return {"r_lo": self.r_lo, "r_hi": self.r_hi, "cos_theta": self.cos_theta, "sin_theta": self.sin_theta}


@dataclass(frozen=True)
class TrackingDesign:
    """K = [kp I₃, kv I₃] certified for s ∈ [s_lo, s_hi] with the modal H∞ level ``gamma_mode``.

    ``sampled_radius_margin`` is the ZOH spectral radius at s up to √GAIN_MARGIN·s_hi; ``lmi_solve_time_s`` the
    solver time (s) of the ``lmi_solves`` LMIs; ``tried`` the (s_hi, kp, kv, status, gamma) of each solve.
    """

    kp: float
    kv: float
    s_hi: float
    gamma_mode: float
    sampled_radius_margin: float
    lmi_solve_time_s: float
    lmi_solves: int
    tried: tuple[tuple, ...]
    box: SpectrumBox
    partition: tuple[SpectrumBox, ...] = ()

    def to_json(self) -> dict:
        """The ``tracking`` entry of gains.json (DESIGN §9)."""
        return {"kp": self.kp, "kv": self.kv, "lmi_solves": self.lmi_solves, "gain_margin_checked": GAIN_MARGIN,
                "sampled_radius_with_margin": self.sampled_radius_margin, "spectrum_box": self.box.to_json(),
                **({"spectrum_partition": [b.to_json() for b in self.partition]} if self.partition else {})}


def _spectrum_partition(lams: np.ndarray, max_ratio: float = 4.0) -> list[tuple[float, float, float, float]]:
    """Boxes (r_lo, r_hi, cos θ, sin θ) that together contain spec(H + C), much tighter than its hull box: the real
    eigenvalues in runs of |λ| ratio ≤ ``max_ratio``, each complex pair on its own (r_lo = r_hi, θ = its angle).
    Complex boxes come first, the widest angle first (the hardest, so an infeasible candidate is rejected early)."""
    lams = np.asarray(lams)
    real = np.sort(np.abs(lams[np.abs(lams.imag) < 1e-9].real))
    pairs = sorted({(round(float(abs(z)), 12), round(float(abs(np.angle(z))), 12))
                    for z in lams if abs(z.imag) >= 1e-9}, key=lambda p: -p[1])
    boxes = [(math.sqrt(m), math.sqrt(m), math.cos(th), math.sin(th)) for m, th in pairs]
    start = 0
    for i in range(1, len(real) + 1):
        if i == len(real) or real[i] > max_ratio * real[start]:
            boxes.append((math.sqrt(real[start]), math.sqrt(real[i - 1]), 1.0, 0.0))
            start = i
    return boxes


def design_tracking(gs: GraphSpectrum, W, Mp, T: float, rho_target: float = 0.4,
                    s_lo: float = 1.0) -> TrackingDesign:
    """Search K = [kp I, kv I] and the widest s_hi: sampled-data check first (cheap), then the robust LMI.

    The LMI is first imposed on the hull box of spec(H + C) (one solve per candidate). If no candidate passes, the
    search is repeated with the spectrum covered by the tighter boxes of :func:`_spectrum_partition`, one LMI
    (own P(r), τ, γ) per box and γ the largest: every mode still has its certificate, but a complex pair at
    53° no longer forces that angle on every real mode (docs/synthesis.md §2, "Spectrum partition").
    """
    r_lo, r_hi, cth, sth = gs.box()
    tp = TrackingProblem(r_lo, r_hi, cth, sth, W, Mp, s_lo)
    hull = SpectrumBox(r_lo, r_hi, cth, sth)
    lmi = compiled_tracking_lmi(len(_c_vertices(tp)) > 1, W, Mp)   # compiled once, re-solved per candidate (DPP)

    def on_hull(kp, kv, s_hi):
        status, gamma, cert = lmi.solve(kp, kv, s_hi, tp)
        return status, gamma, cert["solve_time_s"], 1

    boxes = _spectrum_partition(gs.eigenvalues)
    compiled: dict[bool, TrackingLMI] = {lmi.cplx: lmi}

    def on_partition(kp, kv, s_hi):
        worst, t, k = 0.0, 0.0, 0
        for box in boxes:
            cplx = box[3] > 0.0
            if cplx not in compiled:
                compiled[cplx] = compiled_tracking_lmi(cplx, W, Mp)
            status, gamma, cert = compiled[cplx].solve(kp, kv, s_hi, TrackingProblem(*box, W, Mp, s_lo))
            t, k = t + cert["solve_time_s"], k + 1
            if gamma is None:
                return status, None, t, k
            worst = max(worst, gamma)
        return "optimal", worst, t, k

    tried: list[tuple] = []
    found = _search(gs, W, Mp, T, rho_target, s_lo, on_hull, tried)
    partition: tuple[SpectrumBox, ...] = ()
    if found is None and len(boxes) > 1:
        found = _search(gs, W, Mp, T, rho_target, s_lo, on_partition, tried)
        partition = tuple(SpectrumBox(*b) for b in boxes)
    if found is None:
        raise SynthesisInfeasible("infeasible", _infeasible_message(T, s_lo, tried))
    kp, kv, s_hi, gamma, rad = found
    t_solve = sum(t[5] for t in tried)
    n_solves = sum(t[6] for t in tried)
    return TrackingDesign(kp, kv, s_hi, gamma, rad, t_solve, n_solves, tuple(t[:5] for t in tried), hull, partition)


def _infeasible_message(T: float, s_lo: float, tried: list) -> str:
    """Why the search found no gains, in words: no candidate passed the sampled-data check, or the LMI refused
    the last ones that did (s_hi, kp, kv and the solver's status)."""
    way_out = (f"a shorter scenario.dt_s (T = {T:g} s now), a smaller perturbation.M or a wider final funnel "
               f"(funnel.position_rho_inf_m / velocity_rho_inf_mps: the LMI sees perturbation.M / (funnel.M "
               f"rho_inf)^2) may make it feasible; --gains hand flies uncertified gains")
    if not tried:
        return (f"no K = [kp I, kv I] on the grid keeps the sampled loop stable at T = {T:g} s under the gain "
                f"perturbations for any s_hi >= {s_lo:g}; {way_out}")
    last = "; ".join(f"s_hi {t[0]:g} (kp {t[1]:g}, kv {t[2]:g}) {t[3]}" for t in tried[-4:])
    return (f"the robust LMI refused every K = [kp I, kv I] that passes the sampled-data check at T = {T:g} s "
            f"({len(tried)} tried, the last: {last}); {way_out}")


def _search(gs: GraphSpectrum, W, Mp, T: float, rho_target: float, s_lo: float, solve, tried: list):
    """The K / s_hi search of :func:`design_tracking` with ``solve(kp, kv, s_hi) -> (status, gamma, time, n)``;
    appends (s_hi, kp, kv, status, gamma, time, n) to ``tried``; returns (kp, kv, s_hi, gamma, radius) or None."""
    lam_abs_max, lam_abs_min = float(np.abs(gs.eigenvalues).max()), float(np.abs(gs.eigenvalues).min())
    diag = _diag_perturbations(W, Mp)
    kv_list = [beta / (lam_abs_max * T) for beta in (0.36, 0.45, 0.54, 0.72)]
    pairs = [(round(kv * f, 3), round(kv, 3)) for kv in kv_list for f in (1.0, 1.5, 2.0, 3.0)]
    perf = [pr for pr in pairs if lam_abs_min * pr[0] >= 3.0]
    pairs = perf or pairs
    for s_hi in S_HI_CANDIDATES:
        if s_hi < s_lo:
            continue
        ok = []
        if diag is not None:                               # every candidate pair in one batch
            radii = _sampled_radius_pairs(gs.eigenvalues, pairs, s_lo, s_hi, diag, T, GAIN_MARGIN)
            ok = [(kp, kv, float(rad)) for (kp, kv), rad in zip(pairs, radii) if rad < 1.0]
        else:
            for kp, kv in pairs:
                passed, rad = sampled_ok(gs.eigenvalues, kp, kv, s_lo, s_hi, W, Mp, T, GAIN_MARGIN)
                if passed:
                    ok.append((kp, kv, rad))
        if not ok:
            continue
        ok.sort(key=lambda x: (-x[1], -x[0]))              # strongest damping first
        kp, kv, rad = ok[0]
        status, gamma, dt, k = solve(kp, kv, s_hi)
        tried.append((s_hi, kp, kv, status, gamma, dt, k))
        if gamma is None:
            continue
        results = [(kp, kv, rad, gamma)]
        gentle = [x for x in ok[1:] if x[1] == kv]          # same damping, every softer position gain
        for kp2, kv2, rad2 in gentle:
            st2, g2, dt2, k2 = solve(kp2, kv2, s_hi)
            tried.append((s_hi, kp2, kv2, st2, g2, dt2, k2))
            if g2 is not None:
                results.append((kp2, kv2, rad2, g2))
        g_min = min(r[3] for r in results)
        good = [r for r in results if r[3] <= max(rho_target, 1.2 * g_min)]
        kp, kv, rad, gamma = min(good, key=lambda r: (r[1], r[0]))
        return kp, kv, s_hi, gamma, rad
    return None
