"""Graph: H derived from C_a, Assumption 1 with errors naming the follower, restriction on loss."""

import numpy as np
import pytest

from mavform.core.graph import Topology
from mavform.errors import TopologyError

CA = np.array([[0, 0, 0, 1], [1, 0, 1, 0], [1, 1, 0, 1], [1, 1, 1, 0]], float)
C = np.array([1, 1, 0, 1], float)


def test_laplacian_is_degree_minus_adjacency_by_hand():
    H = Topology(CA, C).laplacian
    expected = np.array([[1, 0, 0, -1], [-1, 2, -1, 0], [-1, -1, 3, -1], [-1, -1, -1, 3]], float)
    np.testing.assert_array_equal(H, expected)
    np.testing.assert_array_equal(H.sum(axis=1), 0)          # the printed H has row sums 2, 0, -1, -1


def test_section5_spectrum_of_H_plus_C():
    top = Topology(CA, C)
    eig = np.sort(np.linalg.eigvals(top.laplacian + top.pinning_matrix).real)
    np.testing.assert_allclose(eig, [0.82991351, 2.68889218, 4.0, 4.4811943], atol=1e-7)


def test_assumption1_holds_for_section5():
    Topology(CA, C).check()
    assert Topology(CA, C).unreachable() == []


def test_unreachable_follower_is_named():
    ca = np.array([[0, 0, 0], [1, 0, 0], [0, 0, 0]], float)   # UAV 3 listens to nobody
    with pytest.raises(TopologyError, match="UAV 3"):
        Topology(ca, np.array([1.0, 0, 0])).check()


def test_losing_a_relay_breaks_reachability():
    # UAV 3 (unpinned) hears UAV 1, 2 and 4; losing 1, 2 and 4 leaves it alone
    top = Topology(CA, C)
    active = np.array([False, False, True, False])
    assert top.restricted(active).unreachable(active) == [2]
    active = np.array([True, False, True, True])               # losing UAV 2 only is fine
    assert top.restricted(active).unreachable(active) == []


def test_shape_mismatch_is_an_error():
    with pytest.raises(TopologyError, match="adjacency"):
        Topology(np.zeros((3, 3)), np.ones(4))
