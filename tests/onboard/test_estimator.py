"""Complementary filter on SO(3): convergence from a wrong attitude, bias tracking, rejection."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from geol1.frames import G
from geol1.onboard import estimator as est
from geol1.onboard.backend import ImuSample
from geol1.so3 import angle, exp

B_TRUE = np.array([0.02, -0.03, 0.015])  # rad/s, constant gyro bias


def _Omega(t):
    return np.array([0.5 * np.sin(0.7 * t), 0.4 * np.cos(0.5 * t), 0.3])


def _fly(s, g, T, seed=1, b=B_TRUE, mocap_every=4):
    """Rotate in place along a smooth trajectory; noisy seeded IMU; mocap attitude every 4 ms."""
    from geol1.so3 import exp_fast

    rng = np.random.default_rng(seed)
    dt = 1e-3
    n = int(round(T / dt))
    n_acc, n_gyr = rng.normal(0.0, 0.05, (n, 3)), rng.normal(0.0, 0.005, (n, 3))
    R = np.eye(3)
    errs = []
    for k in range(n):
        t = k * dt
        Om = _Omega(t)
        acc = -G * R[2, :] + n_acc[k]  # specific force, no translation
        gyr = Om + b + n_gyr[k]
        s, tel = est.step(s, ImuSample(t, gyr, acc, k), g, R if k % mocap_every == 0 else None)
        assert tel.accepted
        R = R @ exp_fast(*(Om * dt))
        if k % 10 == 0:
            errs.append(float(angle(s.R_est.T @ R)))
    return s, R, np.array(errs)


def test_converges_from_30_deg_and_tracks_gyro_bias():
    axis = np.array([0.4, -0.3, 0.2]) / np.linalg.norm([0.4, -0.3, 0.2])
    s0 = est.init(exp(axis * np.deg2rad(30.0)))
    assert math.degrees(angle(s0.R_est)) == pytest.approx(30.0)
    s, R, errs = _fly(s0, est.EstimatorGains(), 15.0)
    assert math.degrees(errs[0]) > 29.0
    assert math.degrees(errs[-200:].max()) < 1.0  # last 2 s within 1 deg
    assert np.linalg.norm(s.b_est - B_TRUE) < 0.005  # rad/s, bias found
    np.testing.assert_allclose(s.R_est.T @ s.R_est, np.eye(3), atol=1e-12)
    # the rate estimate is the de-biased gyro
    assert np.linalg.norm(s.Omega_est - (_Omega(14.999))) < 0.03


def test_yaw_is_unobservable_without_mocap_but_tilt_converges():
    s0 = est.init(exp(np.array([0.3, 0.0, 0.0])))  # 17 deg roll error
    s, R, _ = _fly(s0, est.EstimatorGains(k_yaw=0.0), 6.0, b=np.zeros(3), mocap_every=10**9)
    tilt = math.degrees(math.acos(np.clip(s.R_est[2, :] @ R[2, :], -1, 1)))
    assert tilt < 1.0


def test_fast_step_equals_reference():
    rng = np.random.default_rng(3)
    g = est.EstimatorGains()
    s_fast = s_ref = est.init(exp(np.array([0.2, -0.1, 0.4])))
    for k in range(300):
        smp = ImuSample(k * 1e-3, rng.normal(0, 0.5, 3), np.array([0, 0, -G]) + rng.normal(0, 2, 3), k)
        Rm = exp(rng.normal(0, 0.3, 3)) if k % 3 == 0 else None
        s_fast, t1 = est.step(s_fast, smp, g, Rm)
        s_ref, t2 = est.step_reference(s_ref, smp, g, Rm)
        np.testing.assert_allclose(s_fast.R_est, s_ref.R_est, atol=1e-12)
        np.testing.assert_allclose(s_fast.b_est, s_ref.b_est, atol=1e-14)
        np.testing.assert_allclose(t1.omega_mes, t2.omega_mes, atol=1e-12)
        assert t1.w_acc == pytest.approx(t2.w_acc)


@settings(max_examples=60, deadline=None)
@given(
    st.sampled_from(["gyro", "accel", "t", "mocap"]),
    st.integers(0, 2),
    st.sampled_from([math.nan, math.inf, -math.inf]),
)
def test_rejects_non_finite_samples(where, i, bad):
    g = est.EstimatorGains()
    s = est.init()
    s, _ = est.step(s, ImuSample(0.0, np.zeros(3), np.array([0, 0, -G])), g)
    gyro, accel, t, Rm = np.array([0.1, 0.2, 0.3]), np.array([0.0, 0.0, -G]), 1e-3, np.eye(3)
    if where == "gyro":
        gyro[i] = bad
    elif where == "accel":
        accel[i] = bad
    elif where == "t":
        t = bad
    else:
        Rm = Rm.copy()
        Rm[i, i] = bad
    s2, tel = est.step(s, ImuSample(t, gyro, accel), g, Rm)
    assert not tel.accepted
    assert s2.n_rejected == s.n_rejected + 1
    assert np.array_equal(s2.R_est, s.R_est) and np.array_equal(s2.b_est, s.b_est)
    assert np.all(np.isfinite(s2.R_est))


def test_rejects_time_not_advancing_and_flags_gaps():
    g = est.EstimatorGains()
    s, _ = est.step(est.init(), ImuSample(1.0, np.zeros(3), np.array([0, 0, -G])), g)
    s2, tel = est.step(s, ImuSample(1.0, np.ones(3), np.array([0, 0, -G])), g)
    assert not tel.accepted and s2.n_rejected == 1
    s3, tel = est.step(s, ImuSample(1.5, np.zeros(3), np.array([0, 0, -G])), g)
    assert tel.accepted and tel.gap


def test_accelerometer_gated_in_accelerated_flight():
    g = est.EstimatorGains()
    w, w_acc = est.correction(np.eye(3), np.array([0.0, 0.0, -1.3 * G]), g, None)
    assert w_acc == 0.0 and np.all(w == 0.0)
    _, w_acc = est.correction(np.eye(3), np.array([0.0, 0.0, -G]), g, None)
    assert w_acc == pytest.approx(g.k_acc)


def test_init_from_accel_levels():
    R_true = exp(np.array([0.2, -0.3, 0.0]))
    s = est.init_from_accel(-G * R_true[2, :], psi=0.0)
    np.testing.assert_allclose(s.R_est[2, :], R_true[2, :], atol=1e-12)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(-3.2, 3.2), min_size=3, max_size=3))
def test_so3_fast_twins_equal_readable(w):
    from geol1.so3 import R_to_quat, R_to_quat_fast, exp_fast

    w = np.array(w)
    R = exp(w)
    np.testing.assert_allclose(exp_fast(*w), R, atol=1e-13)
    np.testing.assert_allclose(exp_fast(*(w * 1e-6)), exp(w * 1e-6), atol=1e-15)
    np.testing.assert_allclose(R_to_quat_fast(R), R_to_quat(R), atol=1e-12)


def _fly_delayed(compensate: bool, delay_ticks=15, T=3.0):
    """Fast rotation, mocap attitude 15 ms old: the latency compensation removes the lag error."""
    from geol1.so3 import exp_fast

    rng = np.random.default_rng(4)
    dt = 1e-3
    R = np.eye(3)
    past = []
    s = est.init()
    g = est.EstimatorGains(k_acc=0.0, k_yaw=3.0)
    errs = []
    for k in range(int(T / dt)):
        t = k * dt
        Om = np.array([1.5 * np.sin(2.0 * t), 1.5 * np.cos(2.0 * t), 0.5])
        past.append((t, R))
        Rm, tm = (None, None)
        if k >= delay_ticks and k % 8 == 0:
            tm, Rm = past[k - delay_ticks]
        gyr = Om + rng.normal(0.0, 0.002, 3)
        s, _ = est.step(s, ImuSample(t, gyr, -G * R[2, :], k), g, Rm, 1.0, tm if compensate else None)
        R = R @ exp_fast(*(Om * dt))
        if k % 10 == 0:
            errs.append(float(angle(s.R_est.T @ R)))
    return np.mean(errs[-200:])


def test_mocap_latency_compensation():
    e_comp, e_raw = _fly_delayed(True), _fly_delayed(False)
    assert e_comp < 0.3 * e_raw
    assert math.degrees(e_comp) < 0.3


def test_acc_trust_zero_disables_gravity_correction():
    g = est.EstimatorGains()
    w, w_acc = est.correction(exp(np.array([0.2, 0.0, 0.0])), np.array([0.0, 0.0, -G]), g, None, acc_trust=0.0)
    assert w_acc == 0.0 and np.all(w == 0.0)
    w, w_acc = est.correction(exp(np.array([0.2, 0.0, 0.0])), np.array([0.0, 0.0, -G]), g, None, acc_trust=1.0)
    assert w_acc == pytest.approx(g.k_acc) and np.linalg.norm(w) > 0.1


def test_mocap_alone_corrects_every_axis():
    """No accelerometer, mocap attitude: a roll error (about e1) and a gyro bias on x are found."""
    s0 = est.init(exp(np.array([0.3, 0.0, 0.0])))
    g = est.EstimatorGains(k_acc=0.0)
    s, R, errs = _fly(s0, g, 16.0, b=np.array([0.03, 0.0, 0.0]))
    assert math.degrees(errs[-100:].max()) < 1.0
    assert abs(s.b_est[0] - 0.03) < 0.005


def test_accelerometer_gate_is_relative_to_g():
    """The gravity weight falls linearly with | |a_m|/g - 1 |, zero at acc_gate (0.15): at 1.05 g
    it is 2/3 of k_acc, at 0.9 g 1/3 (an absolute |a_m - g| gate in m/s^2 passed the old test)."""
    g = est.EstimatorGains()
    for n, frac in ((1.05, 1 - 0.05 / 0.15), (0.9, 1 - 0.1 / 0.15), (1.149, 1 - 0.149 / 0.15)):
        _, w_acc = est.correction(np.eye(3), np.array([0.0, 0.0, -n * G]), g, None)
        assert w_acc == pytest.approx(g.k_acc * frac, rel=1e-9), n


def test_a_gap_is_propagated_by_dt_max_only():
    """A 0.5 s hole in the samples: the rate of the sample after it is integrated over dt_max
    (0.01 s), not over the hole (documented in EstimatorGains; only the flag was tested)."""
    g = est.EstimatorGains()
    level = np.array([0.0, 0.0, -G])
    s, _ = est.step(est.init(), ImuSample(1.0, np.zeros(3), level), g)
    s2, tel = est.step(s, ImuSample(1.5, np.array([0.0, 0.0, 1.0]), level), g)  # 1 rad/s of yaw
    yaw = math.atan2(s2.R_est[1, 0], s2.R_est[0, 0])
    assert tel.gap and yaw == pytest.approx(g.dt_max * 1.0, rel=1e-6)


def test_gyro_bias_estimate_is_clamped():
    """|b_est| <= bias_max per axis after every step, whatever it starts from or is driven to."""
    g = est.EstimatorGains()
    level = np.array([0.0, 0.0, -G])
    s, _ = est.step(est.init(b0=np.array([1.0, -2.0, 0.5])), ImuSample(0.0, np.zeros(3), level), g)
    for k in range(1, 50):
        tilt = exp(np.array([0.4, 0.0, 0.0]))  # a persistent tilt error drives the bias integral
        s, _ = est.step(s, ImuSample(k * 1e-3, np.zeros(3), -G * tilt[2, :]), g)
        assert np.all(np.abs(s.b_est) <= g.bias_max + 1e-12)


def test_mocap_latency_compensation_uses_the_capture_samples_history():
    """R_m G(t_m)^T G(t) with G(t_m) the gyro-only attitude *at* the capture's sample: for a
    mocap frame that is the gyro-only attitude at t_m, the result is the gyro-only attitude now,
    to rounding, in both implementations (an off-by-one sample in the history is a 1 mrad error
    at 1 rad/s; the closed-loop test above tolerated it)."""
    g = est.EstimatorGains(k_acc=0.0, k_yaw=0.0, k_I=0.0)
    w = np.array([0.3, -0.5, 1.0])  # rad/s
    s = est.init()
    for k in range(40):
        s, _ = est.step(s, ImuSample(k * 1e-3, w, np.array([0.0, 0.0, -G])), g)
    for t_m in (0.020, 0.031, 0.038):
        G_m = next(np.array(h).reshape(3, 3) for th, h in s.hist if abs(th - t_m) < 1e-12)
        now = est.mocap_now(G_m, t_m, s)
        np.testing.assert_allclose(now, np.array(s.G).reshape(3, 3), atol=1e-12)
        x = est.to_fast(s)  # the float kernel's own history lookup, through one step with that mocap
        ref, _ = est.step(s, ImuSample(0.040, w, np.array([0.0, 0.0, -G])), est.EstimatorGains(k_acc=0.0, k_I=0.0),
                          G_m, 1.0, t_m)
        xf = est.step_fast(x, 0.040, tuple(w), (0.0, 0.0, -G), est.EstimatorGains(k_acc=0.0, k_I=0.0),
                           tuple(G_m.reshape(-1)), 1.0, t_m)[0]
        np.testing.assert_allclose(np.array(xf.R).reshape(3, 3), ref.R_est, atol=1e-12)
        np.testing.assert_allclose(ref.R_est, np.array(est.step(s, ImuSample(0.040, w, np.array([0.0, 0.0, -G])),
                                                                 g)[0].R_est), atol=1e-12)  # no innovation
