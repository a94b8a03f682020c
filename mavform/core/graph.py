"""Communication graph: adjacency C_a, pinning C, Laplacian H = D − C_a (§2.1; ERRATA 1), Assumption 1.

Convention: ``adjacency[i, j] > 0`` means follower i receives follower j's state (edge j → i);
``pinning[i] > 0`` means follower i receives the leader's state (c_i0). Followers are 0-based here and
named 1-based (UAV i+1) in messages.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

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
