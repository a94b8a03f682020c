"""Communication graph: adjacency C_a, pinning C, Laplacian H = D − C_a (§2.1; ERRATA 1), Assumption 1.

Convention: ``adjacency[i, j] > 0`` means follower i receives follower j's state (edge j → i);
``pinning[i] > 0`` means follower i receives the leader's state (c_i0). Followers are 0-based here and
named 1-based (UAV i+1) in messages.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from mavform.errors import TopologyError


def laplacian(adjacency: np.ndarray) -> np.ndarray:
    """H = D − C_a, D = diag of the row sums of C_a (N × N; derived: the printed H is inconsistent, ERRATA 1)."""
    a = np.asarray(adjacency, dtype=float)
    return np.diag(a.sum(axis=1)) - a


@dataclass(frozen=True)
class Topology:
    adjacency: np.ndarray   # (N, N), C_a
    pinning: np.ndarray     # (N,), diag of C

    def __post_init__(self):
        a = np.asarray(self.adjacency, dtype=float)
        c = np.asarray(self.pinning, dtype=float)
        n = c.shape[0]
        if c.ndim != 1 or a.shape != (n, n):
            raise TopologyError(f"graph: adjacency must be ({n}, {n}) for {n} pinning gains, got {a.shape}")
        object.__setattr__(self, "adjacency", a)
        object.__setattr__(self, "pinning", c)

    @classmethod
    def from_scenario(cls, scn) -> "Topology":
        return cls(scn.adjacency, scn.pinning)

    @property
    def n(self) -> int:
        return self.pinning.shape[0]

    @cached_property
    def degree(self) -> np.ndarray:
        """The in-degrees Σ_j c_ij (N,), the diagonal of H (computed once: the law needs them every tick)."""
        return self.adjacency.sum(axis=1)

    @property
    def laplacian(self) -> np.ndarray:
        """H = D − C_a with D = diag of the row sums of C_a (:func:`laplacian`)."""
        return laplacian(self.adjacency)

    @property
    def pinning_matrix(self) -> np.ndarray:
        """C = diag{c_i0}."""
        return np.diag(self.pinning)

    def unreachable(self, active: np.ndarray | None = None) -> list[int]:
        """Followers (0-based) among ``active`` with no directed path from the leader (Assumption 1)."""
        active = np.ones(self.n, dtype=bool) if active is None else np.asarray(active, dtype=bool)
        reached = np.zeros(self.n, dtype=bool)
        queue = deque(int(i) for i in np.flatnonzero((self.pinning > 0) & active))
        reached[list(queue)] = True
        while queue:
            j = queue.popleft()
            for i in np.flatnonzero((self.adjacency[:, j] > 0) & active & ~reached):
                reached[i] = True
                queue.append(int(i))
        return [int(i) for i in np.flatnonzero(active & ~reached)]

    def check(self, active: np.ndarray | None = None) -> None:
        """Raise :class:`TopologyError` naming the first follower the leader cannot reach."""
        missing = self.unreachable(active)
        if missing:
            names = ", ".join(f"UAV {i + 1}" for i in missing)
            raise TopologyError(f"graph: {names} cannot be reached from the leader (Assumption 1); "
                                "pin it (graph.pinning) or add an edge from a reachable follower (graph.adjacency)")

    def restricted(self, active: np.ndarray) -> "Topology":
        """The graph the active followers use when the others are lost: edges from lost followers are dropped."""
        active = np.asarray(active, dtype=bool)
        keep = np.outer(active, active)
        return Topology(np.where(keep, self.adjacency, 0.0), np.where(active, self.pinning, 0.0))


# ----------------------------------------------------------------------------------------------------------
# random pinned digraphs (the sample the synthesis tests and benchmarks/bench_graphs.py share)

#: the shapes :func:`random_pinned_digraph` draws: a random tree, a chain (a path), a tree with cross edges
#: (which may close cycles), and a tree with one follower cut off from the leader (Assumption 1 fails)
GRAPH_KINDS = ("tree", "chain", "cross", "unreached")


def random_pinned_digraph(rng: np.random.Generator, n: int, kind: str = "tree", *,
                          unit_weights: bool = False) -> Topology:
    """A random digraph on ``n`` followers whose leader reaches everyone through a pinned spanning tree.

    Followers are visited in a random order; follower ``order[k]`` (k ≥ 1) hears one earlier follower: a uniformly
    drawn one (``"tree"``) or ``order[k − 1]`` (``"chain"``), and ``order[0]`` is pinned. ``"cross"`` adds
    1 … max(1, n // 3) edges between random pairs (cycles allowed) and pins up to two more followers.
    ``"unreached"`` is a tree in which one follower other than the root has lost its only incoming edge (it and
    its subtree are not reached: Assumption 1 fails). Every weight (edges and pinning) is drawn from
    U[0.5, 1.5] rounded to 2 decimals (so repeated in-weights are common), or is 1 with ``unit_weights``.
    Pure: all randomness comes from ``rng``.
    """
    if kind not in GRAPH_KINDS:
        raise ValueError(f"kind: expected one of {GRAPH_KINDS}, got {kind!r}")
    if n < (3 if kind == "unreached" else 1):
        raise ValueError(f"n: expected at least {3 if kind == 'unreached' else 1} followers for {kind!r}, got {n}")

    def weight() -> float:
        return 1.0 if unit_weights else float(np.round(rng.uniform(0.5, 1.5), 2))

    order = rng.permutation(n)
    adjacency = np.zeros((n, n))
    pinning = np.zeros(n)
    pinning[order[0]] = weight()
    for k in range(1, n):
        parent = order[k - 1] if kind == "chain" else order[rng.integers(0, k)]
        adjacency[order[k], parent] = weight()
    if kind == "cross":
        for _ in range(int(rng.integers(1, max(1, n // 3) + 1))):
            i, j = rng.choice(n, size=2, replace=False)
            if adjacency[i, j] == 0:
                adjacency[i, j] = weight()
        for i in rng.choice(n, size=int(rng.integers(0, min(2, n - 1) + 1)), replace=False):
            pinning[i] = pinning[i] or weight()
    elif kind == "unreached":
        cut = order[rng.integers(1, n)]
        adjacency[cut, :] = 0.0
    return Topology(adjacency, pinning)


def pinned_digraph_sample(count: int, seed: int = 0, n_range: tuple[int, int] = (2, 30)
                          ) -> list[tuple[str, Topology]]:
    """``count`` graphs from :func:`random_pinned_digraph`, kinds ``tree``, ``chain``, ``cross`` in turn, with
    n_range[0] … n_range[1] followers (uniform), all drawn from one ``numpy.random.default_rng(seed)``; each comes
    with a label ``"<kind>-<n>#<index>"``. The same (count, seed) always gives the same list."""
    rng = np.random.default_rng(seed)
    out = []
    for index in range(count):
        kind = GRAPH_KINDS[index % 3]
        n = int(rng.integers(n_range[0], n_range[1] + 1))
        out.append((f"{kind}-{n}#{index}", random_pinned_digraph(rng, n, kind)))
    return out
