"""Frames (DESIGN §3): NED ↔ ENU, and u ↔ ς through the rotation D of (3)."""

import numpy as np
from hypothesis import given, settings, strategies as st

from mavform.frames import G_MPS2, accel_to_airframe, airframe_to_accel, enu_to_ned, ned_to_enu, rotation_D


def test_ned_enu_by_hand_and_involution():
    np.testing.assert_array_equal(ned_to_enu([1.0, 2.0, 3.0]), [2.0, 1.0, -3.0])    # north 1, east 2, down 3
    v = np.random.default_rng(0).normal(size=(5, 3))
    np.testing.assert_array_equal(enu_to_ned(ned_to_enu(v)), v)


def test_level_flight_needs_one_g_of_normal_acceleration():
    np.testing.assert_allclose(accel_to_airframe(np.zeros(3), 0.3, 0.0), [0.0, 0.0, G_MPS2], atol=1e-12)
    # a push east while flying east is pure thrust (a_x); north is lateral (a_y)
    np.testing.assert_allclose(accel_to_airframe([2.0, 0, 0], 0.0, 0.0), [2.0, 0.0, G_MPS2], atol=1e-12)
    np.testing.assert_allclose(accel_to_airframe([0, 3.0, 0], 0.0, 0.0), [0.0, 3.0, G_MPS2], atol=1e-12)


@settings(max_examples=100, deadline=None)
@given(st.floats(-3.1, 3.1), st.floats(-1.2, 1.2), st.lists(st.floats(-30, 30), min_size=3, max_size=3))
def test_D_is_a_rotation_and_the_maps_are_inverse(phi, mu, u):
    D = rotation_D(np.array(phi), np.array(mu))
    np.testing.assert_allclose(D @ D.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(D) > 0
    np.testing.assert_allclose(airframe_to_accel(accel_to_airframe(u, phi, mu), phi, mu), u, atol=1e-9)
