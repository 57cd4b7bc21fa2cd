"""SO(3) identities, near-pi robustness and agreement with scipy's Rotation."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from geol1 import so3

vec = st.lists(st.floats(-10, 10, allow_nan=False), min_size=3, max_size=3).map(np.array)


@given(vec, vec)
def test_hat_vee_cross(a, b):
    np.testing.assert_allclose(so3.vee(so3.hat(a)), a)
    np.testing.assert_allclose(so3.hat(a) @ b, np.cross(a, b), atol=1e-12)
    np.testing.assert_allclose(so3.hat(a) + so3.hat(a).T, 0.0)


def test_exp_matches_scipy_and_is_rotation():
    rng = np.random.default_rng(1)
    w = rng.normal(size=(200, 3)) * 2.0
    R = so3.exp(w)
    np.testing.assert_allclose(R, Rotation.from_rotvec(w).as_matrix(), atol=1e-12)
    np.testing.assert_allclose(np.swapaxes(R, -1, -2) @ R, np.broadcast_to(np.eye(3), R.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)


@pytest.mark.parametrize("theta", [0.0, 1e-12, 1e-7, 1e-3, 1.0, 3.0, np.pi - 1e-6, np.pi - 1e-9, np.pi])
def test_log_exp_round_trip_including_near_pi(theta):
    rng = np.random.default_rng(2)
    n = rng.normal(size=(50, 3))
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    R = so3.exp(n * theta)
    w = so3.log(R)
    np.testing.assert_allclose(so3.exp(w), R, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(w, axis=-1), theta, atol=1e-7)
    if theta < np.pi - 1e-3:
        np.testing.assert_allclose(w, Rotation.from_matrix(R).as_rotvec(), atol=1e-9)


def test_quaternion_round_trip_and_scipy_convention():
    R = Rotation.random(100, random_state=3).as_matrix()
    q = so3.R_to_quat(R)
    np.testing.assert_allclose(so3.quat_to_R(q), R, atol=1e-12)
    q_scipy = Rotation.from_matrix(R).as_quat()  # x, y, z, w
    q_scipy = np.concatenate([q_scipy[:, 3:], q_scipy[:, :3]], axis=1)
    q_scipy *= np.sign(q_scipy[:, :1])
    np.testing.assert_allclose(q, q_scipy, atol=1e-12)
    # negated quaternion is the same rotation (no unwinding in the matrix)
    np.testing.assert_allclose(so3.quat_to_R(-q), R, atol=1e-12)


def test_euler_zyx_matches_scipy():
    rng = np.random.default_rng(4)
    eul = rng.uniform([-3, -1.5, -3], [3, 1.5, 3], size=(100, 3))
    R = so3.euler_zyx_to_R(eul[:, 0], eul[:, 1], eul[:, 2])
    ref = Rotation.from_euler("ZYX", eul[:, ::-1]).as_matrix()
    np.testing.assert_allclose(R, ref, atol=1e-12)
    np.testing.assert_allclose(so3.R_to_euler_zyx(R), eul, atol=1e-9)


def test_reorthonormalize_projects_to_nearest_rotation():
    R = Rotation.random(20, random_state=5).as_matrix()
    noisy = R + 1e-3 * np.random.default_rng(6).normal(size=R.shape)
    P = so3.reorthonormalize(noisy)
    np.testing.assert_allclose(np.swapaxes(P, -1, -2) @ P, np.broadcast_to(np.eye(3), P.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(P), 1.0)
    assert np.max(np.abs(P - R)) < 5e-3
    slight = R + 1e-7 * np.random.default_rng(7).normal(size=R.shape)
    np.testing.assert_allclose(so3.reorthonormalize_fast(slight), so3.reorthonormalize(slight), atol=1e-12)


def test_attitude_errors():
    R = Rotation.random(10, random_state=8).as_matrix()
    np.testing.assert_allclose(so3.e_R(R, R), 0.0, atol=1e-15)
    np.testing.assert_allclose(so3.Psi(R, R), 0.0, atol=1e-14)
    # small roll tilt: e_R points along +x with magnitude sin(angle)
    for phi in (0.01, 0.3, 1.2):
        Rx = so3.euler_zyx_to_R(phi, 0.0, 0.0)
        np.testing.assert_allclose(so3.e_R(Rx, np.eye(3)), [np.sin(phi), 0, 0], atol=1e-14)
        np.testing.assert_allclose(so3.Psi(Rx, np.eye(3)), 1 - np.cos(phi), atol=1e-14)
    # Psi in [0, 2], = 2 at a half turn
    np.testing.assert_allclose(so3.Psi(so3.exp(np.array([np.pi, 0, 0])), np.eye(3)), 2.0)


@settings(max_examples=50)
@given(vec, vec)
def test_C_map_is_derivative_of_e_R(w1, w2):
    """d/dt e_R = C(R_d^T R) e_Omega with R_d fixed (eq:eR1)."""
    R = so3.exp(w1 * 0.3)
    Om = w2
    h = 1e-6
    R_d = so3.exp(np.array([0.1, -0.2, 0.3]))
    num = (so3.e_R(R @ so3.exp(Om * h), R_d) - so3.e_R(R @ so3.exp(-Om * h), R_d)) / (2 * h)
    ana = so3.C(R_d.T @ R) @ Om
    np.testing.assert_allclose(num, ana, atol=1e-6 * (1 + np.linalg.norm(Om)))


def test_reorthonormalize_of_a_reflected_matrix_is_a_rotation():
    """The polar factor of a near-reflection (det < 0) is a reflection: the sign fix keeps
    det = +1 (QA: removing it passed every test)."""
    rng = np.random.default_rng(4)
    for _ in range(20):
        R = so3.exp(rng.normal(size=3))
        M = R @ np.diag([1.0, 1.0, -1.0]) + 1e-6 * rng.normal(size=(3, 3))  # det ~ -1
        Q = so3.reorthonormalize(M)
        assert np.linalg.det(Q) == pytest.approx(1.0, abs=1e-12)
        np.testing.assert_allclose(Q.T @ Q, np.eye(3), atol=1e-12)


def test_angle_is_finite_for_a_trace_rounded_past_its_bounds():
    """A trace a rounding error above 3 (or below -1) would give arccos NaN without the clip
    (tools.reproduce uses `angle` on logged rotations)."""
    assert so3.angle(np.eye(3) * (1 + 1e-15)) == 0.0
    assert so3.angle(np.diag([1.0, -1.0, -1.0]) * (1 + 1e-15)) == pytest.approx(np.pi)
