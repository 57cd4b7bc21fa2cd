"""Position law + position L1: hover values, the equation term by term, feed-forward vs finite
differences, L1 removes the steady-state error of an unknown weight where PD cannot, projection
bound, exact discretisation, non-finite input, config errors."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.linalg import expm

from geol1 import so3
from geol1.config import ConfigError
from geol1.desired import R_d_from_thrust, b1d_from_psi
from geol1.frames import e3
from geol1.ground import position as P
from geol1.ground.position import (
    PositionGains,
    PositionMeas,
    PositionState,
    gains_from_dict,
    position_deriv,
    position_init,
    position_step,
    thrust_magnitude,
)
from geol1.ground.trajectories import Circle, Hover, PositionRef, RampedCircle
from geol1.vehicle import Vehicle

VEH = Vehicle()
M, G = VEH.m, VEH.g


def test_hover_gives_mg_and_level_R_d_with_yaw():
    for psi in (0.0, 0.7, -2.0):
        ref = PositionRef(x_d=np.array([0.0, 1.0, -1.0]), psi=psi)
        meas = PositionMeas(ref.x_d.copy(), np.zeros(3))
        for l1 in (True, False):
            g = PositionGains(l1=l1)
            s = position_init(meas, g)
            for step in (position_step, None):
                if step is None:
                    _, sp, tel = position_deriv(s, meas, ref, g, VEH)
                else:
                    _, sp, tel = position_step(s, meas, ref, g, VEH, 0.008)
                np.testing.assert_allclose(sp.F, [0, 0, -M * G], atol=1e-12)
                assert thrust_magnitude(sp.F, np.eye(3)) == pytest.approx(M * G)
                np.testing.assert_allclose(sp.R_d, so3.euler_zyx_to_R(0, 0, psi), atol=1e-12)
                np.testing.assert_allclose(sp.Omega_d, 0.0, atol=1e-12)
                np.testing.assert_allclose(sp.dOmega_d, 0.0, atol=1e-12)
                np.testing.assert_allclose(sp.F_dot, 0.0, atol=1e-12)
                assert tel.valid


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(-3, 3), min_size=12, max_size=12))
def test_thrust_vector_equals_eq_thrust_vector_term_by_term(p):
    p = np.array(p)
    x, v, x_d, v_d = p[0:3], p[3:6], p[6:9], p[9:12]
    a_d = np.array([0.3, -0.2, 0.1])
    ref = PositionRef(x_d=x_d, v_d=v_d, a_d=a_d)
    g = PositionGains(l1=False)
    meas = PositionMeas(x, v)
    _, sp, tel = position_step(position_init(meas, g), meas, ref, g, VEH, 0.008)
    F = -4.0 * (x - x_d) - 3.2 * (v - v_d) - M * G * e3 + M * a_d  # eq:thrust_vector, paper gains
    np.testing.assert_allclose(sp.F, F, atol=1e-12)
    np.testing.assert_allclose(tel.e_x, x - x_d)
    np.testing.assert_allclose(tel.e_v, v - v_d)
    # thrust magnitude eq:f for a tilted attitude
    R = so3.exp(np.array([0.1, -0.2, 0.3]))
    assert thrust_magnitude(sp.F, R) == pytest.approx(-sp.F @ R @ e3)
    # and with L1 the compensation is -m sigma_f
    gl = PositionGains()
    s = PositionState(sigma_f=np.array([0.1, -0.2, 0.5]), sigma_hat=np.array([0.1, -0.2, 0.5]))
    _, sp2, _ = position_deriv(s, meas, ref, gl, VEH)
    np.testing.assert_allclose(sp2.F, F - M * s.sigma_f, atol=1e-12)


def _rk4(fun, y, h):
    k1 = fun(y)
    k2 = fun(y + 0.5 * h * k1)
    k3 = fun(y + 0.5 * h * k2)
    k4 = fun(y + h * k3)
    return y + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


def _continuous_run(g, traj, m_true, T, h=1e-3, x0_offset=(0.0, 0.0, 0.0), record=None):
    """Point mass m_true v_dot = m_true g e3 + F (attitude perfect), jointly RK4 with the L1 states."""
    r0 = traj.ref(0.0)
    y = np.concatenate([r0.x_d + np.array(x0_offset), r0.v_d, r0.v_d, np.zeros(6)])

    def unpack(y):
        return y[0:3], y[3:6], PositionState(y[6:9], y[9:12], y[12:15])

    def fun_t(t):
        def fun(y):
            x, v, s = unpack(y)
            sd, sp, _ = position_deriv(s, PositionMeas(x, v), traj.ref(t), g, VEH)
            a = G * e3 + sp.F / m_true
            return np.concatenate([v, a, sd.v_hat, sd.sigma_hat, sd.sigma_f])

        return fun

    n = int(round(T / h))
    for k in range(n):
        t = k * h
        if record is not None:
            x, v, s = unpack(y)
            _, sp, _ = position_deriv(s, PositionMeas(x, v), traj.ref(t), g, VEH)
            record.append((t, sp, s))
        # midpoint time for the stages: the reference is smooth, take it at the stage times
        k1 = fun_t(t)(y)
        k2 = fun_t(t + h / 2)(y + h / 2 * k1)
        k3 = fun_t(t + h / 2)(y + h / 2 * k2)
        k4 = fun_t(t + h)(y + h * k3)
        y = y + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    x, v, s = unpack(y)
    return x, v, s


def test_feedforward_F_dot_F_ddot_match_finite_differences_nominal_closed_loop():
    # nominal model (no uncertainty): the model-based e_v derivatives are exact
    rec = []
    _continuous_run(PositionGains(l1=False), Circle(), M, T=1.0, h=1e-3, x0_offset=(0.2, -0.1, 0.1), record=rec)
    h = 1e-3
    Fs = np.array([r[1].F for r in rec])
    for k in range(5, len(rec) - 5, 97):
        sp = rec[k][1]
        np.testing.assert_allclose(sp.F_dot, (Fs[k + 1] - Fs[k - 1]) / (2 * h), atol=1e-4 * (1 + np.abs(sp.F_dot).max()))
        np.testing.assert_allclose(
            sp.F_ddot, (Fs[k + 1] - 2 * Fs[k] + Fs[k - 1]) / h**2, atol=2e-3 * (1 + np.abs(sp.F_ddot).max())
        )
        # and Omega_d follows R_d along the flight
        R_dot = (rec[k + 1][1].R_d - rec[k - 1][1].R_d) / (2 * h)
        np.testing.assert_allclose(sp.Omega_d, so3.vee(sp.R_d.T @ R_dot), atol=1e-5)


def _discrete_run(g, traj, m_true, T, dt=0.008, sub=8, F_ext=np.zeros(3), x0_offset=(0.0, 0.0, 0.0)):
    """125 Hz ground tick with ZOH F; point mass integrated exactly between ticks (sub-steps)."""
    r0 = traj.ref(0.0)
    x, v = r0.x_d + np.array(x0_offset), r0.v_d.copy()
    s = position_init(PositionMeas(x, v), g)
    n = int(round(T / dt))
    errs, sig = [], []
    for k in range(n):
        t = k * dt
        s, sp, tel = position_step(s, PositionMeas(x, v), traj.ref(t), g, VEH, dt)
        assert tel.valid
        a = G * e3 + (sp.F + F_ext) / m_true
        x = x + v * dt + 0.5 * a * dt * dt
        v = v + a * dt
        errs.append(np.linalg.norm(x - traj.ref(t + dt).x_d))
        sig.append(np.linalg.norm(s.sigma_hat))
    return np.array(errs), np.array(sig), s


def test_L1_removes_steady_state_error_of_unknown_weight_PD_does_not():
    m_a = 0.5  # kg extra weight, unknown to the controller
    e_pd, _, _ = _discrete_run(PositionGains(l1=False), Hover(), M + m_a, T=15.0)
    e_l1, _, s = _discrete_run(PositionGains(), Hover(), M + m_a, T=15.0)
    assert e_pd[-1] == pytest.approx(m_a * G / 4.0, rel=1e-3)  # PD: e_z = m_a g / k_x = 1.23 m
    assert e_l1[-1] < 1e-6
    assert e_l1.max() < 0.3
    np.testing.assert_allclose(s.sigma_f, [0, 0, m_a * G / M], atol=1e-6)  # sigma = g m_a / m


def test_L1_rejects_constant_external_force_on_circle():
    F_ext = np.array([0.8, -0.5, 0.3])  # N, wind-like, inertial
    e_pd, _, _ = _discrete_run(PositionGains(l1=False), Circle(), M, T=12.0, F_ext=F_ext)
    e_l1, _, s = _discrete_run(PositionGains(), Circle(), M, T=12.0, F_ext=F_ext)
    e_0, _, _ = _discrete_run(PositionGains(l1=False), Circle(), M, T=12.0)  # no force
    assert e_pd[-200:].mean() > 0.2
    np.testing.assert_allclose(s.sigma_f, F_ext / M, atol=1e-6)
    # what remains is the 125 Hz ZOH tracking error of the undisturbed loop (~6 mm at 2 m/s)
    assert e_l1[-200:].max() < 1e-2
    assert abs(e_l1[-200:].mean() - e_0[-200:].mean()) < 1e-3


def test_continuous_semantics_converge_with_unknown_weight():
    m_a = 0.5
    x, v, s = _continuous_run(PositionGains(), Hover(), M + m_a, T=8.0, h=4e-3)
    assert np.linalg.norm(x) < 1e-4
    np.testing.assert_allclose(s.sigma_f, [0, 0, m_a * G / M], atol=1e-3)


def test_discrete_stable_at_125Hz_for_large_Gamma_and_tracks_ramped_circle():
    for Gamma, k_sp in ((1e6, 1000.0), (1e6, 40.0), (1600.0, 40.0)):
        e, sig, _ = _discrete_run(PositionGains(Gamma=Gamma, k_sp=k_sp), Hover(), M + 0.5, T=8.0)
        assert np.all(np.isfinite(e)) and e[-1] < 1e-4, (Gamma, k_sp, e[-1])
    tr = RampedCircle(t0=10.0, c=0.5)
    e, _, _ = _discrete_run(PositionGains(), tr, M + 0.2, T=20.0)
    assert e.max() < 0.3 and e[-100:].mean() < 0.01


def test_projection_keeps_the_bound_discrete_and_continuous():
    g = PositionGains(sigma_max=3.0)
    m_a = 2.0  # sigma = g m_a / m = 17 m/s^2, far beyond the bound
    _, sig, _ = _discrete_run(g, Hover(), M + m_a, T=5.0)
    assert sig.max() <= 3.0 * (1 + 1e-12)
    assert sig[-1] > 2.9  # pinned at the bound
    rec = []
    _continuous_run(g, Hover(), M + m_a, T=2.0, h=2e-3, record=rec)
    norms = np.array([np.linalg.norm(r[2].sigma_hat) for r in rec])
    assert norms.max() <= 3.0 * (1 + 1e-3)


def test_estimator_step_is_the_exact_solution_for_linear_v_and_constant_F():
    """Differential test: position_step's update == a fine RK4 of the continuous estimator ODE."""
    g = PositionGains(Gamma=900.0, k_sp=25.0, sigma_max=100.0)  # bound far away: linear regime
    dt = 0.008
    rng = np.random.default_rng(3)
    v0, v1 = rng.normal(size=3), rng.normal(size=3)
    F_prev = np.array([0.5, -0.3, -12.0])
    s = PositionState(
        v_hat=rng.normal(size=3), sigma_hat=rng.normal(size=3), sigma_f=rng.normal(size=3),
        v_prev=v0, F_prev=F_prev, primed=True,
    )
    s1 = P._advance(s, v1, g, VEH, dt)
    y = np.concatenate([s.v_hat, s.sigma_hat, s.sigma_f])
    n = 4000
    h = dt / n
    for k in range(n):
        def fun(y, tau):
            v = v0 + (v1 - v0) * tau / dt
            vh, sh, sf = y[0:3], y[3:6], y[6:9]
            return np.concatenate(
                [G * e3 + F_prev / M + sh - g.k_sp * (vh - v), -g.Gamma * (vh - v), g.a * (sh - sf)]
            )
        tau = k * h
        k1 = fun(y, tau)
        k2 = fun(y + h / 2 * k1, tau + h / 2)
        k3 = fun(y + h / 2 * k2, tau + h / 2)
        k4 = fun(y + h * k3, tau + h)
        y = y + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    np.testing.assert_allclose(s1.v_hat, y[0:3], atol=1e-9)
    np.testing.assert_allclose(s1.sigma_hat, y[3:6], atol=1e-8)
    np.testing.assert_allclose(s1.sigma_f, y[6:9], atol=1e-9)


def test_expm_helper_matches_scipy():
    rng = np.random.default_rng(4)
    for scale in (1e-3, 1.0, 30.0, 8000.0):
        A = rng.normal(size=(6, 6))
        A[:2, :2] = [[-scale, 1.0], [-scale**2, 0.0]]
        np.testing.assert_allclose(P._expm(A * 0.008), expm(A * 0.008), rtol=1e-9, atol=1e-9)


def test_non_finite_input_never_propagates_and_state_is_kept():
    g = PositionGains()
    ref = Circle().ref(0.3)
    meas = PositionMeas(ref.x_d.copy(), ref.v_d.copy())
    s = position_init(meas, g)
    for _ in range(5):
        s, _, _ = position_step(s, meas, ref, g, VEH, 0.008)
    s = PositionState(s.v_hat, np.array([0.1, 0.2, 1.0]), np.array([0.1, 0.2, 1.0]), s.v_prev, s.F_prev, True)
    nan = float("nan")
    bad_cases = [
        (PositionMeas(np.array([nan, 0, 0]), meas.v), ref),
        (PositionMeas(meas.x, np.array([0, math.inf, 0])), ref),
        (meas, PositionRef(x_d=np.array([0, 0, nan]))),
        (meas, PositionRef(x_d=ref.x_d, a_d=np.array([nan, 0, 0]), psi=0.4)),
        (meas, PositionRef(x_d=ref.x_d, psi=nan)),
        (meas, PositionRef(x_d=ref.x_d, R_step=np.full((3, 3), nan))),
    ]
    for bm, br in bad_cases:
        s2, sp, tel = position_step(s, bm, br, g, VEH, 0.008)
        assert not tel.valid and tel.reason
        for name in ("v_hat", "sigma_hat", "sigma_f", "v_prev", "F_prev"):
            np.testing.assert_array_equal(getattr(s2, name), getattr(s, name))
        assert not s2.primed
        for k in ("F", "F_dot", "F_ddot", "R_d", "Omega_d", "dOmega_d"):
            assert np.all(np.isfinite(getattr(sp, k))), k
        np.testing.assert_allclose(sp.F, -M * G * e3 - M * s.sigma_f)  # safe hover thrust
        # the commanded heading is kept when it is finite (else 0), in psi and in R_d's heading
        psi = br.psi if math.isfinite(br.psi) else 0.0
        assert sp.psi == psi
        np.testing.assert_allclose(sp.R_d, R_d_from_thrust(sp.F, b1d_from_psi(psi)), atol=1e-12)
        np.testing.assert_allclose(sp.R_d[:, 2], -sp.F / np.linalg.norm(sp.F))
        sd, sp_c, tel_c = position_deriv(s, bm, br, g, VEH)
        assert not tel_c.valid
        assert all(np.all(getattr(sd, n) == 0) for n in ("v_hat", "sigma_hat", "sigma_f"))
        assert np.all(np.isfinite(sp_c.F))
        # the next good tick re-primes and continues from the kept estimate
        s3, sp3, tel3 = position_step(s2, meas, ref, g, VEH, 0.008)
        assert tel3.valid and s3.primed
        np.testing.assert_array_equal(s3.sigma_hat, s.sigma_hat)
    # bad dt does not advance
    s4, _, tel4 = position_step(s, meas, ref, g, VEH, float("nan"))
    assert tel4.valid
    np.testing.assert_array_equal(s4.sigma_hat, s.sigma_hat)


def test_attitude_step_setpoint():
    from geol1.ground.trajectories import AttitudeStep

    tr = AttitudeStep(t_step=1.0)
    g = PositionGains()
    meas = PositionMeas(np.zeros(3), np.zeros(3))
    s = position_init(meas, g)
    _, sp, _ = position_step(s, meas, tr.ref(1.5), g, VEH, 0.008)
    np.testing.assert_allclose(sp.R_d, tr.R_t, atol=1e-12)
    assert np.linalg.norm(sp.F) == pytest.approx(M * G)
    np.testing.assert_allclose(sp.Omega_d, 0.0, atol=1e-12)
    _, sp0, _ = position_step(s, meas, tr.ref(0.5), g, VEH, 0.008)
    np.testing.assert_allclose(sp0.R_d, np.eye(3), atol=1e-12)


@pytest.mark.parametrize(
    "d, field",
    [
        ({"k_x": -1.0}, "ground.position.k_x"),
        ({"k_v": "x"}, "ground.position.k_v"),
        ({"Gamma": 0.0}, "ground.position.Gamma"),
        ({"a": -2.0}, "ground.position.a"),
        ({"sigma_max": 0.0}, "ground.position.sigma_max"),
        ({"eps": 2.0}, "ground.position.eps"),
        ({"l1": 1}, "ground.position.l1"),
        ({"kx": 4.0}, "ground.position.kx"),
    ],
)
def test_gain_config_errors_name_the_field(d, field):
    with pytest.raises(ConfigError) as exc:
        gains_from_dict(d)
    assert str(exc.value).startswith(field + ":"), str(exc.value)
    assert gains_from_dict({"k_x": 5.0}).k_x == 5.0
