"""The graph as the synthesis sees it: spec(H + C) from a Schur form of H + C that needs no eigenvectors.

H + C = Q T Qᴴ with Q unitary and T upper triangular exists for every square matrix, defective or not
(docs/synthesis.md §2, "Schur cascade"). It is built from the graph's structure first: ordering the strongly
connected components of the graph so that a follower comes before everyone it hears (a topological order of the
condensation, reversed) makes the permuted H + C block upper triangular, exactly (a permutation, no rounding);
each diagonal block (one component) then gets its own complex Schur form. For a tree or a chain every component
is one follower, so T is H + C permuted and the eigenvalues are its diagonal entries (in-weight sums plus
pinning) *exactly* — an eigen-solver would scatter a Jordan block of size k by ε^(1/k) (0.16 for a 20-chain).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg
from scipy.sparse.csgraph import connected_components

from mavform.core.graph import Topology, laplacian
from mavform.errors import MavformError

#: κ(V) beyond which H + C counts as defective: the modal bound κ(V)γ is then dropped for the Schur cascade bound
KAPPA_DEFECTIVE = 1e8


class GraphAssumptionError(MavformError, ValueError):
    """The graph is outside what the synthesis covers: some follower is not reached from the leader (Re λ ≤ 0)."""


@dataclass(frozen=True)
class GraphSpectrum:
    """spec(H + C) with H = D − C_a, C = diag(c_i0), and the Schur form H + C = Q T Qᴴ it is read from.

    ``eigenvalues`` is the diagonal of ``T`` (N, complex); ``components`` the strongly connected components in
    the order of T's diagonal (index arrays into the followers). ``V`` is the unit-column eigenvector matrix and
    ``kappa`` = κ(V) when H + C is diagonalisable (κ(V) ≤ :data:`KAPPA_DEFECTIVE`), else ``V`` is None and
    ``kappa`` is inf (defective: Jordan blocks). ``schur_residual`` is ‖Q T Qᴴ − (H + C)‖_F (0 for trees).
    """

    H: np.ndarray
    C: np.ndarray
    eigenvalues: np.ndarray
    V: np.ndarray | None
    kappa: float
    T: np.ndarray
    Q: np.ndarray
    components: tuple[np.ndarray, ...]
    schur_residual: float

    @property
    def defective(self) -> bool:
        return not math.isfinite(self.kappa)

    @property
    def real(self) -> bool:
        return bool(np.all(np.abs(self.eigenvalues.imag) < 1e-9))

    def box(self) -> tuple[float, float, float, float]:
        """(r_lo, r_hi, cos θ_max, sin θ_max) with r = √|λ|, θ = arg λ."""
        if not np.all(np.abs(np.angle(self.eigenvalues)) < np.pi / 2 - 1e-6):
            raise GraphAssumptionError("spec(H + C) has an eigenvalue with |arg λ| ≥ 90°")
        mod = np.abs(self.eigenvalues)
        theta = np.abs(np.angle(self.eigenvalues))
        th = float(theta.max()) if not self.real else 0.0
        return float(np.sqrt(mod.min())), float(np.sqrt(mod.max())), math.cos(th), math.sin(th)

    def cascade_bound(self, gamma: float, coupling: float) -> float:
        """Network L2 gain w → h implied by a modal level γ through the Schur cascade (docs/synthesis.md §2).

        In the basis z = (Qᴴ ⊗ I)h mode k is driven by its own input and by the modes l > k through
        −T_kl 𝔓(K + ΔK)S² z_l, which enters where w does; ``coupling`` bounds ‖(K + ΔK)S²‖₂. With x_k = ‖z_k‖_L2:
        x ≤ γ(ŵ + coupling·|N|x), N the strictly upper part of T (nilpotent), so
        ‖h‖ ≤ γ‖(I − γ·coupling·|N|)⁻¹‖₂‖w‖ — finite for every H + C, defective or not; loose for long chains.
        """
        n = self.T.shape[0]
        N = np.abs(np.triu(self.T, 1))
        with np.errstate(over="ignore", invalid="ignore"):
            X = scipy.linalg.solve_triangular(np.eye(n) - gamma * coupling * N, np.eye(n))
            value = gamma * float(np.linalg.norm(X, 2)) if np.all(np.isfinite(X)) else math.inf
        return value


def _components_in_cascade_order(Ca: np.ndarray) -> list[np.ndarray]:
    """Strongly connected components of the "hears" graph (i → j when C_a[i, j] > 0), each before every component
    it hears from: then T = Pᵀ(H + C)P is block upper triangular. Kahn's algorithm, ties by lowest follower."""
    n = Ca.shape[0]
    n_comp, label = connected_components(Ca > 0, directed=True, connection="strong")
    members = [np.flatnonzero(label == k) for k in range(n_comp)]
    hears = [set() for _ in range(n_comp)]           # component → components it hears from
    heard_by = [0] * n_comp                           # number of components that hear it (in-degree of Kahn)
    for i, j in zip(*np.nonzero(Ca > 0)):
        a, b = int(label[i]), int(label[j])
        if a != b and b not in hears[a]:
            hears[a].add(b)
            heard_by[b] += 1
    ready = sorted((int(m[0]), k) for k, m in enumerate(members) if heard_by[k] == 0)
    order = []
    while ready:
        _, k = ready.pop(0)
        order.append(members[k])
        for b in hears[k]:
            heard_by[b] -= 1
            if heard_by[b] == 0:
                ready.append((int(members[b][0]), b))
        ready.sort()
    if sum(len(m) for m in order) != n:                # a cycle in the condensation cannot happen
        raise AssertionError("condensation of the graph is not acyclic")
    return order


def graph_spectrum(adjacency: np.ndarray, pinning: np.ndarray) -> GraphSpectrum:
    """H = D − C_a (ERRATA 1), the Schur form of H + C and its spectrum; Assumption 1 checked.

    Raises :class:`GraphAssumptionError` (one line) if the leader does not reach every follower through a pinned
    spanning tree (then some Re λ ≤ 0). A defective H + C (a chain with equal weights, repeated in-weights in a
    tree) is accepted: nothing downstream needs eigenvectors.
    """
    Ca = np.asarray(adjacency, dtype=float)
    c = np.asarray(pinning, dtype=float)
    n = c.shape[0]
    if c.ndim != 1 or Ca.shape != (n, n):
        raise GraphAssumptionError(f"adjacency: expected shape {(n, n)} for {n} pinning gains, got {Ca.shape}")
    missing = Topology(Ca, c).unreachable() if np.all(Ca >= 0) and np.all(c >= 0) else []
    if missing:
        names = ", ".join(f"UAV {i + 1}" for i in missing)
        raise GraphAssumptionError(f"no pinned spanning tree: {names} cannot be reached from the leader "
                                   "(Assumption 1; spec(H + C) has an eigenvalue 0)")
    H = laplacian(Ca)
    C = np.diag(c)
    Lg = H + C
    comps = _components_in_cascade_order(Ca)
    perm = np.concatenate(comps)
    Q = np.zeros((n, n), dtype=complex)
    pos = 0
    for m in comps:
        k = len(m)
        if k == 1:
            Qk = np.ones((1, 1), dtype=complex)
        else:
            Qk = scipy.linalg.schur(Lg[np.ix_(m, m)].astype(complex), output="complex")[1]
        Q[perm[pos:pos + k], pos:pos + k] = Qk
        pos += k
    T = np.triu(Q.conj().T @ Lg @ Q)
    for pos_k, m in zip(np.cumsum([0] + [len(m) for m in comps[:-1]]), comps):
        if len(m) == 1:                              # a permutation: the entry itself, exactly
            T[pos_k, pos_k] = Lg[m[0], m[0]]
    lam = np.diagonal(T).copy()
    residual = float(np.linalg.norm(Q @ T @ Q.conj().T - Lg))
    if np.min(lam.real) <= 1e-9:
        raise GraphAssumptionError(
            f"spec(H + C) has an eigenvalue with Re ≤ 0 (min Re λ = {np.min(lam.real):.3g}): Assumption 1 fails "
            "(some follower is not reached from the leader through a pinned spanning tree)")
    _, V = np.linalg.eig(Lg)
    V = V / np.linalg.norm(V, axis=0)
    kappa = float(np.linalg.cond(V))
    if not math.isfinite(kappa) or kappa > KAPPA_DEFECTIVE:
        V, kappa = None, math.inf
    return GraphSpectrum(H, C, lam, V, kappa, T, Q, tuple(comps), residual)
