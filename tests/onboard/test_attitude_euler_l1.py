"""Euler-angle (ZYX) L1: kinematics, equations, both reference-model options ("so3", "euler"), and
its genuine Euler-angle failure mechanisms."""

from __future__ import annotations

import math

import numpy as np
import pytest
from geol1.onboard.attitude import euler_l1, l1
from geol1.onboard.attitude.pd import mv
from geol1.onboard.attitude.types import AttitudeMeas, AttitudeRef

from geol1.config import ConfigError
from geol1.so3 import R_to_euler_zyx, euler_zyx_to_R, exp, hat
from geol1.vehicle import Vehicle

J = Vehicle().J
RNG = np.random.default_rng(21)


def test_kinematics_W_matches_finite_differences():
    for _ in range(50):
        eta = RNG.uniform([-3, -1.4, -3], [3, 1.4, 3])
        eta_dot = RNG.normal(size=3)
        h = 1e-6
        Rp = euler_zyx_to_R(*(eta + h * eta_dot))
        Rm = euler_zyx_to_R(*(eta - h * eta_dot))
        R = euler_zyx_to_R(*eta)
        Om_hat = R.T @ (Rp - Rm) / (2 * h)  # R^T R_dot = Omega^
        Om = np.array([Om_hat[2, 1], Om_hat[0, 2], Om_hat[1, 0]])
        W = euler_l1.W_mat(eta)
        assert np.allclose(W @ eta_dot, Om, atol=1e-7)
        assert np.allclose(euler_l1.W_inv(eta) @ W, np.eye(3), atol=1e-12)
        eta2 = eta + h * eta_dot
        Wd = (euler_l1.W_mat(eta2) - euler_l1.W_mat(eta - h * eta_dot)) / (2 * h)
        assert np.allclose(euler_l1.W_dot(eta, eta_dot), Wd, atol=1e-6)


def test_moment_realises_the_commanded_euler_acceleration():
    """With the nominal model (J_true = J, no disturbance) the moment makes J eta_ddot = mu exactly."""
    g = euler_l1.EulerL1Gains(reference="euler")
    eta = np.array([0.4, -0.3, 1.0])
    R = euler_zyx_to_R(*eta)
    Om = RNG.normal(size=3)
    s = euler_l1.EulerL1State(eta + 0.1, RNG.normal(size=3), RNG.normal(size=3), RNG.normal(size=3))
    ref = AttitudeRef(euler_zyx_to_R(0.1, 0.2, 0.3), RNG.normal(size=3), RNG.normal(size=3))
    d = euler_l1._law(s, AttitudeMeas(R, Om), ref, g, J, np.linalg.inv(J))
    mu = (mv(J, d["eta_d_ddot"]) - g.k_R_hat * d["e_eta_h"] - g.k_Omega_tilde * d["e_w_h"] - s.sigma_f
          + g.k_R_tilde * d["e_eta_t"] + g.k_Omega_tilde * d["e_w_t"])
    Om_dot = np.linalg.solve(J, d["M"] - np.cross(Om, J @ Om))
    eta_dot = euler_l1.W_inv(eta) @ Om
    eta_ddot = euler_l1.W_inv(eta) @ (Om_dot - euler_l1.W_dot(eta, eta_dot) @ eta_dot)
    assert np.allclose(J @ eta_ddot, mu, atol=1e-10)


def test_wrap_at_180_makes_plain_angle_error_jump_while_geometric_error_is_continuous():
    """The Euler law's own failure mechanism (nothing planted): rolling through 180 deg flips the
    measured roll from +pi to -pi, so e_eta_tilde = eta_hat - eta jumps by 2 pi between two
    attitudes 0.02 rad apart; the geometric e_R_tilde of the same pair of models does not."""
    g = euler_l1.EulerL1Gains(reference="euler")
    s_e = euler_l1.EulerL1State(np.array([math.pi - 0.05, 0, 0]), np.zeros(3), np.zeros(3), np.zeros(3))
    R_hat = euler_zyx_to_R(math.pi - 0.05, 0, 0)
    s_g = l1.init(R_hat)
    out = []
    for roll in (math.pi - 0.01, math.pi + 0.01):
        R = exp(np.array([roll, 0.0, 0.0]))
        meas, ref = AttitudeMeas(R, np.zeros(3)), AttitudeRef.hold(np.eye(3))
        _, M_e, tel_e = euler_l1.step(s_e, meas, ref, g, J, 1e-3)
        _, M_g, tel_g = l1.step(s_g, meas, ref, l1.L1Gains(), J, 1e-3)
        out.append((tel_e.e_eta_tilde[0], tel_g.e_R_tilde[0], M_e[0], M_g[0]))
    (ee0, eg0, Me0, Mg0), (ee1, eg1, Me1, Mg1) = out
    assert abs(ee1 - ee0) > 2 * math.pi - 0.1  # plain difference of angles jumps by 2 pi
    assert abs(eg1 - eg0) < 0.05  # geometric error continuous
    assert abs(Me1 - Me0) > 10 * abs(Mg1 - Mg0)  # and so does the Euler law's moment


def test_pitch_singularity_gives_no_nonfinite_moment():
    """At pitch = 90 deg the ZYX kinematics are singular; the law must still never emit non-finite M."""
    g = euler_l1.EulerL1Gains()
    R = euler_zyx_to_R(0.3, math.pi / 2, 0.2)
    s = euler_l1.init(np.eye(3))
    s2, M, tel = euler_l1.step(s, AttitudeMeas(R, np.array([0.5, 0.1, 0.2])), AttitudeRef.hold(np.eye(3)),
                               g, J, 1e-3)
    assert np.all(np.isfinite(M))
    assert all(np.all(np.isfinite(getattr(s2, f))) for f in s2.__dataclass_fields__)


def test_init_matches_reference_model_attitude():
    R = euler_zyx_to_R(0.5, -0.2, 2.0)
    Om = np.array([0.1, 0.2, 0.3])
    s = euler_l1.init(R, Om, g=euler_l1.EulerL1Gains(reference="euler"))
    assert isinstance(s, euler_l1.EulerL1State)
    assert np.allclose(euler_zyx_to_R(*s.eta_hat), R)
    assert np.allclose(euler_l1.W_mat(s.eta_hat) @ s.eta_hat_dot, Om)
    assert np.allclose(R_to_euler_zyx(R), s.eta_hat)
    s3 = euler_l1.init(R, Om)  # default gains: the reference model on SO(3)
    assert isinstance(s3, euler_l1.EulerL1SO3State) and euler_l1.EulerL1Gains().reference == "so3"
    assert np.array_equal(s3.R_hat, R) and np.array_equal(s3.Omega_hat, Om)
    assert np.all(s3.sigma_hat == 0) and np.all(s3.sigma_f == 0)


def test_component_kinematics_equal_the_matrices():
    eta = RNG.uniform([-3, -1.4, -3], [3, 1.4, 3], size=(20, 3))
    eta_dot, v = RNG.normal(size=(20, 3)), RNG.normal(size=(20, 3))
    tr = euler_l1._trig(eta)
    assert np.allclose(euler_l1.W_apply(tr, v), mv(euler_l1.W_mat(eta), v), atol=1e-12)
    assert np.allclose(euler_l1.W_inv_apply(tr, v), mv(euler_l1.W_inv(eta), v), rtol=1e-12, atol=1e-12)
    assert np.allclose(euler_l1.W_dot_apply(tr, eta_dot, v), mv(euler_l1.W_dot(eta, eta_dot), v), atol=1e-12)


def test_bad_reference_and_mismatched_state_are_refused():
    with pytest.raises(ConfigError, match="reference"):
        euler_l1.EulerL1Gains(reference="quaternion")
    s_e = euler_l1.init(np.eye(3), g=euler_l1.EulerL1Gains(reference="euler"))
    meas, ref = AttitudeMeas(np.eye(3), np.zeros(3)), AttitudeRef.hold(np.eye(3))
    with pytest.raises(TypeError, match="EulerL1SO3State"):
        euler_l1.step(s_e, meas, ref, euler_l1.EulerL1Gains(), J, 1e-3)


def _so3_twin(eta_hat, eta_hat_dot, sig, sf):
    """The same reference-model state in both representations."""
    R_hat = euler_zyx_to_R(*eta_hat)
    Om_hat = euler_l1.W_mat(eta_hat) @ eta_hat_dot
    return (euler_l1.EulerL1State(eta_hat, eta_hat_dot, sig, sf),
            euler_l1.EulerL1SO3State(R_hat, Om_hat, sig, sf))


@pytest.mark.parametrize("kinematics", ["exact", "small_angle"])
def test_so3_reference_model_realises_the_euler_reference_dynamics(kinematics):
    """Away from the wrap the two options are one law: the SO(3) reference model driven by the
    Euler-angle M_hat has J eta_hat_ddot = mu_hat (eq:R_ref, eq:Om_ref with M_hat = Omega_hat x J
    Omega_hat + J (W J^-1 mu_hat + W_dot eta_hat_dot)), and M, sigma_hat_dot, sigma_f_dot agree."""
    for _ in range(20):
        eta_hat = RNG.uniform([-2.5, -1.2, -2.5], [2.5, 1.2, 2.5])
        s_e, s_3 = _so3_twin(eta_hat, RNG.normal(size=3), RNG.normal(size=3), RNG.normal(size=3))
        if kinematics == "small_angle":  # there eta_hat_dot = Omega_hat
            s_3 = euler_l1.EulerL1SO3State(s_3.R_hat, s_e.eta_hat_dot, s_3.sigma_hat, s_3.sigma_f)
        R = euler_zyx_to_R(*RNG.uniform([-2.5, -1.2, -2.5], [2.5, 1.2, 2.5]))
        meas = AttitudeMeas(R, RNG.normal(size=3))
        ref = AttitudeRef(euler_zyx_to_R(*RNG.uniform(-1, 1, 3)), RNG.normal(size=3), RNG.normal(size=3))
        g_e = euler_l1.EulerL1Gains(reference="euler", kinematics=kinematics)
        g_3 = euler_l1.EulerL1Gains(reference="so3", kinematics=kinematics)
        d_e, M_e, _ = euler_l1.deriv(s_e, meas, ref, g_e, J)
        d_3, M_3, tel = euler_l1.deriv(s_3, meas, ref, g_3, J)
        assert np.allclose(M_3, M_e, atol=1e-9)
        assert np.allclose(d_3.sigma_hat, d_e.sigma_hat, rtol=1e-9, atol=1e-3)  # Gamma = 1e6 scale
        assert np.allclose(d_3.sigma_f, d_e.sigma_f, atol=1e-12)
        assert np.allclose(d_3.R_hat, s_3.R_hat @ hat(s_3.Omega_hat))
        if kinematics == "exact":
            Om_dot = euler_l1.W_mat(eta_hat) @ d_e.eta_hat_dot + euler_l1.W_dot(eta_hat, s_e.eta_hat_dot) @ s_e.eta_hat_dot
        else:
            Om_dot = d_e.eta_hat_dot
        assert np.allclose(d_3.Omega_hat, Om_dot, atol=1e-8)
        assert np.allclose(tel.R_hat, s_3.R_hat)


@pytest.mark.parametrize("scheme", ["implicit", "semi_implicit", "euler"])
def test_so3_reference_tick_stays_on_so3_and_follows_the_euler_tick(scheme):
    """One 1 ms tick of each scheme: R_hat stays a rotation and matches the Euler-coordinate
    reference model to O(dt^2) (the schemes differ only in where R_hat / eta_hat is advanced)."""
    eta_hat = np.array([0.6, -0.3, 1.2])
    s_e, s_3 = _so3_twin(eta_hat, np.array([0.5, -0.2, 0.1]), np.array([0.1, 0.2, -0.1]), np.zeros(3))
    meas = AttitudeMeas(euler_zyx_to_R(0.2, 0.1, 1.0), np.array([0.3, 0.0, -0.2]))
    ref = AttitudeRef.hold(np.eye(3))
    n_e, M_e, _ = euler_l1.step(s_e, meas, ref, euler_l1.EulerL1Gains(reference="euler", scheme=scheme), J, 1e-3)
    n_3, M_3, _ = euler_l1.step(s_3, meas, ref, euler_l1.EulerL1Gains(reference="so3", scheme=scheme), J, 1e-3)
    assert np.allclose(M_3, M_e, atol=1e-9)
    assert np.allclose(n_3.R_hat.T @ n_3.R_hat, np.eye(3), atol=1e-12) and np.linalg.det(n_3.R_hat) > 0
    assert np.allclose(R_to_euler_zyx(n_3.R_hat), n_e.eta_hat, atol=5e-5)
    assert np.allclose(n_3.Omega_hat, euler_l1.W_mat(n_e.eta_hat) @ n_e.eta_hat_dot, atol=5e-3)
    assert np.allclose(n_3.sigma_hat, n_e.sigma_hat, rtol=1e-3, atol=1e-2)


def test_so3_reference_measures_wrapped_angles_so_the_plain_error_jumps_by_2pi():
    """The faithful reading's own mechanism (nothing planted): with the reference model on SO(3) its
    Euler angles are measured from R_hat, wrapped like the true model's; two models 2 deg apart
    across roll = 180 deg get a plain-difference error of ~358 deg, while the Euler-coordinate
    reference model (unwrapped, at 179 deg rolled on to 181 deg) sees 2 deg."""
    R_hat = euler_zyx_to_R(math.radians(179.0), 0.0, 0.0)
    R = euler_zyx_to_R(math.radians(181.0), 0.0, 0.0)  # measured roll -179 deg
    meas, ref = AttitudeMeas(R, np.zeros(3)), AttitudeRef.hold(np.eye(3))
    _, _, tel = euler_l1.step(euler_l1.init(R_hat), meas, ref, euler_l1.EulerL1Gains(), J, 1e-3)
    assert math.degrees(tel.e_eta_tilde[0]) == pytest.approx(358.0, abs=1e-6)
    s_e = euler_l1.EulerL1State(np.array([math.radians(181.0), 0, 0]), np.zeros(3), np.zeros(3), np.zeros(3))
    meas2 = AttitudeMeas(euler_zyx_to_R(math.radians(179.0), 0, 0), np.zeros(3))
    _, _, tel2 = euler_l1.step(s_e, meas2, ref, euler_l1.EulerL1Gains(reference="euler"), J, 1e-3)
    assert math.degrees(tel2.e_eta_tilde[0]) == pytest.approx(2.0, abs=1e-6)
    assert tel.Psi_tilde == pytest.approx(tel2.Psi_tilde, abs=1e-12)  # the same pair of attitudes


def test_so3_reference_nonfinite_input_keeps_state_and_zero_moment():
    s = euler_l1.init(euler_zyx_to_R(0.3, 0.0, 0.0))
    R = np.eye(3).copy()
    R[0, 0] = np.nan
    s2, M, tel = euler_l1.step(s, AttitudeMeas(R, np.zeros(3)), AttitudeRef.hold(np.eye(3)),
                               euler_l1.EulerL1Gains(), J, 1e-3)
    assert not tel.valid and np.all(M == 0)
    assert np.array_equal(s2.R_hat, s.R_hat) and np.array_equal(s2.Omega_hat, s.Omega_hat)
