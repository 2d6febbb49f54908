"""SO(3) helpers against scipy and the group's axioms."""

import numpy as np
from hypothesis import given
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from slave import so3

angle = st.floats(-4.0, 4.0, allow_nan=False)


@given(angle, angle, angle)
def test_expm_is_a_rotation_and_matches_scipy(a, b, c):
    R = so3.to_array(so3.expm_so3(a, b, c))
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert abs(np.linalg.det(R) - 1.0) < 1e-12
    np.testing.assert_allclose(R, Rotation.from_rotvec([a, b, c]).as_matrix(), atol=1e-12)


@given(angle, angle, angle)
def test_quaternion_wxyz_matches_scipy_xyzw(a, b, c):
    R = so3.expm_so3(a, b, c)
    x, y, z, w = Rotation.from_matrix(so3.to_array(R)).as_quat()
    ref = np.array([w, x, y, z]) * (1.0 if w >= 0 else -1.0)
    np.testing.assert_allclose(so3.quat_wxyz(R), ref, atol=1e-9)


@given(st.floats(-3.0, 3.0), st.floats(-1.5, 1.5), st.floats(-3.0, 3.0))
def test_euler_round_trip(roll, pitch, yaw):
    R = so3.from_euler_zyx(roll, pitch, yaw)
    ref = Rotation.from_euler("ZYX", [yaw, pitch, roll]).as_matrix()
    np.testing.assert_allclose(so3.to_array(R), ref, atol=1e-12)
    np.testing.assert_allclose(so3.euler_zyx(R), (roll, pitch, yaw), atol=1e-9)


def test_products_match_numpy():
    rng = np.random.default_rng(1)
    A = so3.expm_so3(*rng.normal(size=3))
    B = so3.expm_so3(*rng.normal(size=3))
    v = tuple(rng.normal(size=3))
    np.testing.assert_allclose(so3.to_array(so3.matmul(A, B)), so3.to_array(A) @ so3.to_array(B))
    np.testing.assert_allclose(so3.rotate(A, v), so3.to_array(A) @ v)
    np.testing.assert_allclose(so3.rotate_transpose(A, v), so3.to_array(A).T @ v)
