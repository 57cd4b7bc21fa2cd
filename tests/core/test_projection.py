"""Gamma-projection (Lavretsky-Gibson with the grad_f^T Gamma grad_f denominator) invariants."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from geol1.projection import clip_to_ball, f_ball, grad_f_ball, proj_gamma

vec = st.lists(st.floats(-20, 20, allow_nan=False), min_size=3, max_size=3).map(np.array)
TH_MAX = 5.0


def _spd(seed):
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(3, 3))
    return A @ A.T + 0.1 * np.eye(3)


def test_f_ball_levels():
    assert np.isclose(f_ball(np.array([TH_MAX, 0, 0]), TH_MAX), 1.0)
    assert np.isclose(f_ball(np.array([0, TH_MAX / np.sqrt(1.1), 0]), TH_MAX, 0.1), 0.0)
    assert f_ball(np.zeros(3), TH_MAX) < 0


@settings(max_examples=300, deadline=None)
@given(vec, vec, st.integers(0, 50), st.sampled_from([1.0, 1e6, "matrix"]))
def test_inside_it_is_Gamma_y_and_on_the_boundary_it_never_points_out(theta, y, seed, gam):
    Gamma = _spd(seed) * 1e3 if gam == "matrix" else gam
    Gy = np.asarray(Gamma) @ y if gam == "matrix" else gam * y
    inner = theta / max(np.linalg.norm(theta), 1e-9) * 0.5 * TH_MAX
    np.testing.assert_allclose(proj_gamma(inner, y, Gamma, TH_MAX), Gy)
    # on the boundary |theta| = theta_max (f = 1) and beyond: grad_f^T Proj <= 0
    if np.linalg.norm(theta) > 1e-6:
        for r in (1.0, 1.2):
            th = theta / np.linalg.norm(theta) * TH_MAX * r
            p = proj_gamma(th, y, Gamma, TH_MAX)
            gf = grad_f_ball(th, TH_MAX)
            assert gf @ p <= 1e-12 * (1 + np.linalg.norm(gf) * np.linalg.norm(Gy))  # rounding of Gamma y


@settings(max_examples=300, deadline=None)
@given(vec, vec, vec, st.integers(0, 50), st.sampled_from([1.0, 1e6, "matrix"]))
def test_eq_Proj_inequality(theta, y, theta_star, seed, gam):
    """theta_tilde^T (Gamma^-1 Proj - y) <= 0 for every true theta in the inner ball (eq:Proj)."""
    Gamma = _spd(seed) * 1e3 if gam == "matrix" else gam
    Ginv = np.linalg.inv(Gamma) if gam == "matrix" else 1.0 / gam
    theta = clip_to_ball(theta, TH_MAX)  # estimates live in the outer ball
    ts = clip_to_ball(theta_star, TH_MAX / np.sqrt(1.1) * 0.999)  # truth in the inner ball
    p = proj_gamma(theta, y, Gamma, TH_MAX)
    lhs = (theta - ts) @ ((Ginv @ p if gam == "matrix" else Ginv * p) - y)
    assert lhs <= 1e-12 * (1 + np.linalg.norm(y) * 20 * np.linalg.norm(np.atleast_1d(Gamma)) * np.linalg.norm(np.atleast_1d(Ginv)))


def test_continuous_law_keeps_the_bound_with_large_Gamma():
    # theta_dot = Proj(theta, y) with y pushing outwards; RK4 at a step resolving Gamma
    Gamma, h = 1e6, 4e-8
    theta = np.array([4.0, 0.0, 0.0])
    y = np.array([1.0, 0.5, -0.2])
    for _ in range(5000):
        k1 = proj_gamma(theta, y, Gamma, TH_MAX)
        k2 = proj_gamma(theta + h / 2 * k1, y, Gamma, TH_MAX)
        k3 = proj_gamma(theta + h / 2 * k2, y, Gamma, TH_MAX)
        k4 = proj_gamma(theta + h * k3, y, Gamma, TH_MAX)
        theta = theta + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        assert np.linalg.norm(theta) <= TH_MAX * (1 + 1e-6)
    assert np.linalg.norm(theta) > 0.99 * TH_MAX  # it went to the boundary and stayed


def test_printed_denominator_would_over_correct():
    """The paper's grad_f^T grad_f denominator differs from Lavretsky-Gibson's by the factor Gamma."""
    th = np.array([TH_MAX, 0.0, 0.0])
    y = np.array([1.0, 0.0, 0.0])
    gam = 1e6
    p = proj_gamma(th, y, gam, TH_MAX)
    np.testing.assert_allclose(p, 0.0, atol=1e-6)  # f = 1: the outward component is cancelled
    gf = grad_f_ball(th, TH_MAX)
    printed = gam * y - gam * np.outer(gf, gf) @ (gam * y) * f_ball(th, TH_MAX) / (gf @ gf)
    assert np.linalg.norm(printed) > 1e5 * np.linalg.norm(gam * y)


def test_clip_to_ball():
    rng = np.random.default_rng(1)
    th = rng.normal(size=(100, 3)) * 10
    c = clip_to_ball(th, TH_MAX)
    assert np.all(np.linalg.norm(c, axis=-1) <= TH_MAX * (1 + 1e-15))
    inside = np.linalg.norm(th, axis=-1) <= TH_MAX
    np.testing.assert_array_equal(c[inside], th[inside])
    np.testing.assert_allclose(np.cross(c, th), 0.0, atol=1e-12)  # radial
    np.testing.assert_allclose(np.linalg.norm(c[~inside], axis=-1), TH_MAX, rtol=1e-12)  # onto the sphere
    assert np.all(np.sum(c[~inside] * th[~inside], axis=-1) > 0)  # same direction, not flipped
    np.testing.assert_array_equal(clip_to_ball(np.array([np.nan, 1.0, 0.0]), TH_MAX), 0.0)
