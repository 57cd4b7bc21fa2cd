"""The onboard 1 kHz path in plain floats equals the readable numpy forms (differential tests):
geol1.so3's 9-entry twins, R_d_from_thrust_fast, the estimator's step_fast (latency compensation,
history, rejections), the state machine's steady-flight shortcut and the node's telemetry."""

import math

import numpy as np
import pytest
from geol1.onboard import estimator as est
from geol1.onboard import state_machine as sm
from geol1.onboard.backend import ImuSample
from geol1.onboard.node import OnboardConfig, OnboardCore, Setpoint, _telemetry
from hypothesis import given, settings
from hypothesis import strategies as st

from geol1 import so3
from geol1.desired import R_d_from_thrust, R_d_from_thrust_fast, b1d_from_psi
from geol1.frames import G
from geol1.scenario import load_vehicle

V = load_vehicle("paper-exp")
vec = st.lists(st.floats(-4.0, 4.0), min_size=3, max_size=3)


def flat(R):
    return tuple(float(v) for v in np.asarray(R).reshape(-1))


@settings(max_examples=150, deadline=None)
@given(vec, vec, vec, vec, st.floats(0.1, 2.0))
def test_so3_entry_twins_equal_numpy(a, b, w, wd, scale):
    R, R_d = so3.exp(np.array(a)), so3.exp(np.array(b))
    Om, Omd = np.array(w), np.array(wd)
    np.testing.assert_allclose(so3.exp_entries(*a), flat(R), atol=1e-13)
    small = np.array(a) * 1e-6
    np.testing.assert_allclose(so3.exp_entries(*small), flat(so3.exp(small)), atol=1e-15)
    np.testing.assert_allclose(so3.matmul_entries(flat(R), flat(R_d)), flat(R @ R_d), atol=1e-14)
    q = np.array([scale, *np.array(b) * 0.3])
    np.testing.assert_allclose(so3.quat_to_R_entries(tuple(q)), flat(so3.quat_to_R(q)), atol=1e-14)
    np.testing.assert_allclose(so3.e_R_entries(flat(R), flat(R_d)), so3.e_R(R, R_d), atol=1e-14)
    np.testing.assert_allclose(so3.e_Omega_entries(flat(R), tuple(w), flat(R_d), tuple(wd)),
                               so3.e_Omega(R, Om, R_d, Omd), atol=1e-13)
    assert so3.Psi_entries(flat(R), flat(R_d)) == float(so3.Psi(R, R_d))  # same summation order


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(-30.0, 30.0), min_size=3, max_size=3), st.floats(-7.0, 7.0))
def test_R_d_from_thrust_fast_equals_readable(F, psi):
    np.testing.assert_allclose(R_d_from_thrust_fast(F, psi), flat(R_d_from_thrust(np.array(F), b1d_from_psi(psi))),
                               atol=1e-13)


@pytest.mark.parametrize("F, psi", [
    ((0.0, 0.0, 0.0), 0.3),  # no thrust direction: level
    ((math.nan, 0.0, -9.0), 0.3),  # non-finite F: level
    ((1e-9, 0.0, 0.0), 1.0),  # below F_EPS
    ((-5.0, 0.0, 0.0), 0.0),  # b3 along the heading reference: parallel branch (alt e2)
    ((0.0, -5.0, 0.0), math.pi / 2),  # parallel, alt e1
    ((0.0, 0.0, -9.0), math.nan),  # non-finite heading
    ((0.0, 0.0, -9.0), math.inf),
])
@pytest.mark.filterwarnings("ignore:invalid value")
def test_R_d_from_thrust_fast_degenerate_cases(F, psi):
    fast = R_d_from_thrust_fast(F, psi)
    ref = R_d_from_thrust(np.array(F), b1d_from_psi(psi))
    np.testing.assert_allclose(fast, flat(ref), atol=1e-13)
    Rf = np.array(fast).reshape(3, 3)
    np.testing.assert_allclose(Rf.T @ Rf, np.eye(3), atol=1e-12)


def _estimator_inputs(n, seed):
    """A seeded IMU/mocap stream with everything the filter handles: rotation, bias, mocap
    latency (t_m older than the sample), stale/duplicate and non-finite samples, gaps."""
    rng = np.random.default_rng(seed)
    t, out, past = 0.0, [], []
    R = so3.exp(rng.normal(0, 0.3, 3))
    for k in range(n):
        dt = 1e-3 if k % 97 else 0.02  # an occasional gap (> dt_max)
        if k % 151 == 5:
            dt = 0.0  # time not advancing: rejected
        t += dt
        Om = np.array([1.2 * math.sin(2 * t), 0.8 * math.cos(1.5 * t), 0.4])
        R = R @ so3.exp(Om * 1e-3)
        past.append((t, R))
        gyro = Om + np.array([0.02, -0.01, 0.03]) + rng.normal(0, 0.01, 3)
        acc = -G * R[2, :] + rng.normal(0, 0.3, 3)
        if k % 211 == 7:
            gyro[1] = math.nan  # non-finite: rejected
        Rm = tm = None
        if k % 4 == 0 and k > 20:
            tm, Rm = past[-1 - int(rng.integers(0, 18))]
            if k % 8 == 0:
                tm = None  # no capture time known: used as it is
        out.append((ImuSample(t, gyro, acc, k), Rm, float(rng.uniform(0, 1)), tm))
    return out


@pytest.mark.parametrize("mocap_tilt", [True, False])
def test_estimator_step_fast_equals_reference(mocap_tilt):
    g = est.EstimatorGains(mocap_tilt=mocap_tilt)
    s = est.init(so3.exp(np.array([0.2, -0.1, 0.4])))
    x = est.to_fast(s)
    for smp, Rm, trust, tm in _estimator_inputs(1500, 7):
        s, tel = est.step_reference(s, smp, g, Rm, trust, tm)
        x, ok, gap, w_acc, w = est.step_fast(x, smp.t, tuple(smp.gyro), tuple(smp.accel), g,
                                             None if Rm is None else flat(Rm), trust, tm)
        assert ok == tel.accepted and gap == tel.gap
        assert x.n_rejected == s.n_rejected and x.t == s.t
        np.testing.assert_allclose(x.R, flat(s.R_est), atol=1e-12)
        np.testing.assert_allclose(x.b, s.b_est, atol=1e-13)
        np.testing.assert_allclose(x.Omega, s.Omega_est, atol=1e-12)
        np.testing.assert_allclose(w, tel.omega_mes, atol=1e-12)
        assert w_acc == pytest.approx(tel.w_acc, abs=1e-12)
        assert x.hist_t == tuple(th for th, _ in s.hist)
        np.testing.assert_allclose(x.G, s.G, atol=1e-12)
        np.testing.assert_allclose(x.hist_G[0], s.hist[0][1], atol=1e-12)
    assert s.n_rejected > 10 and len(x.hist_t) == est.HIST
    # round trip of the two state forms
    x2 = est.to_fast(est.from_fast(x))
    assert x2 == x


@settings(max_examples=300, deadline=None)
@given(st.lists(st.tuples(st.floats(0.0, 0.8), st.sampled_from([None, None, None, "land", "kill", "arm", "disarm"]),
                          st.booleans(), st.booleans(), st.booleans()), min_size=1, max_size=12))
def test_state_machine_steady_shortcut_equals_general_path(seq):
    """A FLYING state given as the plain int 2 never takes the shortcut (`is State.FLYING`):
    both forms must give the same states and events."""
    c = sm.FailsafeConfig()
    s = sm.SmState(sm.State.FLYING, 0.0, 0.0, 0.0)
    t = 0.0
    for dt, cmd, setpoint, imu_ok, nonfinite in seq:
        t += dt * 0.01 if dt < 0.7 else dt
        plain = sm.SmState(int(s.state), s.since, s.last_setpoint, s.last_imu, s.n_failsafes)
        a, ev_a = sm.step_args(s, t, cmd, setpoint, imu_ok, nonfinite, False, c)
        b, ev_b = sm.step_args(plain, t, cmd, setpoint, imu_ok, nonfinite, False, c)
        assert (int(a.state), a.since, a.last_setpoint, a.last_imu, a.n_failsafes) == (
            int(b.state), b.since, b.last_setpoint, b.last_imu, b.n_failsafes)
        assert [(e.kind, e.reason, e.severity, int(e.dst)) for e in ev_a] == [
            (e.kind, e.reason, e.severity, int(e.dst)) for e in ev_b]
        s = a


def _fly_core(controller, readable, n=400):
    core = OnboardCore(OnboardConfig(controller=controller), V)
    if readable:  # the readable law behind the same call (the fast path's reference)
        core.ctl.fast = False
        if controller == "pid":
            core.ctl.state = None
        if controller == "l1":
            core.ctl.gains = type(core.ctl.gains)(**{**core.ctl.gains.__dict__, "scheme": "implicit"})
        core.ctl.step = core.ctl._readable_step
    rng = np.random.default_rng(5)
    outs = []
    for k in range(n):
        t = k * 1e-3
        if k % 8 == 0:
            F = [0.4 * math.sin(t), 0.3 * math.cos(t), -V.m * V.g * (1 + 0.05 * math.sin(3 * t))]
            core.on_setpoint(Setpoint.make(t - 0.003, F, 0.2 * t, (0.1, -0.2, 0.05), (0.3, 0.1, -0.2)))
        if k % 4 == 0:
            core.on_mocap(t - 0.005, so3.R_to_quat(so3.exp(np.array([0.01, -0.02, 0.2 * t]))))
        imu = ImuSample(t, rng.normal(0, 0.05, 3), np.array([0.0, 0.0, -G]) + rng.normal(0, 0.2, 3), k)
        outs.append(core.tick(imu, t, [("arm", 400)] if k == 0 else [], k % 8 == 0, want_tel=k % 10 == 0))
    return core, outs


@pytest.mark.parametrize("controller", ["l1", "pd", "pid"])
def test_core_fast_law_equals_readable_law(controller):
    _, fast = _fly_core(controller, False)
    _, ref = _fly_core(controller, True)
    assert sum(o.T is not None for o in fast) > 390
    for a, b in zip(fast, ref):
        assert a.mode == b.mode
        if a.T is not None:
            np.testing.assert_allclose(a.T, b.T, atol=1e-9)
        if a.tel is not None:
            for key, v in a.tel.items():
                np.testing.assert_allclose(v, b.tel[key], atol=1e-9, err_msg=key)


def test_telemetry_equals_numpy_signals():
    core, _ = _fly_core("l1", False, n=50)
    x = core.x_est
    R, Om = x.R, x.Omega
    R_d, Omd = so3.exp_entries(0.1, 0.2, -0.3), (0.1, 0.0, -0.2)
    d = _telemetry(core.ctl, R, Om, R_d, Omd, (0.01, 0.02, 0.03), 11.0)
    Rn, Rdn = np.array(R).reshape(3, 3), np.array(R_d).reshape(3, 3)
    R_hat, Om_hat, th, _ = core.ctl.reference_model()
    Rh = np.array(R_hat).reshape(3, 3)
    np.testing.assert_allclose(d["e_R"], so3.e_R(Rn, Rdn), atol=1e-14)
    np.testing.assert_allclose(d["e_Omega"], so3.e_Omega(Rn, np.array(Om), Rdn, np.array(Omd)), atol=1e-14)
    assert d["Psi"] == pytest.approx(float(so3.Psi(Rn, Rdn)), abs=1e-14)
    assert d["Psi_tilde"] == pytest.approx(float(so3.Psi(Rn, Rh)), abs=1e-14)
    np.testing.assert_allclose(d["e_R_tilde"], so3.e_R(Rn, Rh), atol=1e-14)
    np.testing.assert_allclose(d["q_hat"], so3.R_to_quat(Rh), atol=1e-12)
    np.testing.assert_allclose(d["q_d"], so3.R_to_quat(Rdn), atol=1e-12)
    np.testing.assert_allclose(d["e_Omega_hat_norm"],
                               np.linalg.norm(so3.e_Omega(Rh, np.array(Om_hat), Rdn, np.array(Omd))), atol=1e-14)
    assert d["theta_hat"] == list(th) and d["M"] == [0.01, 0.02, 0.03] and d["f"] == 11.0


def test_imu_sample_is_finite_elementwise():
    ok = ImuSample(0.0, (0.0, 1e308, 0.0), (1e308, 1e308, 0.0))
    assert ok.is_finite()  # huge but finite: no overflow in the check
    for bad in (math.nan, math.inf, -math.inf):
        assert not ImuSample(bad, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)).is_finite()
        assert not ImuSample(0.0, (0.0, bad, 0.0), (0.0, 0.0, 0.0)).is_finite()
        assert not ImuSample(0.0, np.zeros(3), np.array([0.0, 0.0, bad])).is_finite()
    assert not ImuSample(0.0, (0.0, 0.0), (0.0, 0.0, 0.0)).is_finite()


@pytest.mark.filterwarnings("ignore:overflow")
def test_estimator_rejects_absurd_finite_rate():
    """|gyro dt|^2 overflowing is rejected like a non-finite sample (it used to raise in sin)."""
    g = est.EstimatorGains()
    s, _ = est.step(est.init(), ImuSample(0.0, np.zeros(3), np.array([0.0, 0.0, -G])), g)
    for step in (est.step, est.step_reference):
        s2, tel = step(s, ImuSample(1e-3, np.array([1e200, 0.0, 0.0]), np.array([0.0, 0.0, -G])), g)
        assert not tel.accepted and s2.n_rejected == s.n_rejected + 1
        assert np.array_equal(s2.R_est, s.R_est)


def test_jit_kernels_equal_python_kernels_bit_for_bit():
    """With numba, the compiled kernels give exactly the Python kernels' floats (no fastmath)."""
    from geol1.onboard.attitude import l1, l1_fast

    if not (est.enable_jit() and l1_fast.enable_jit()):
        pytest.skip("numba not available (or GEOL1_JIT=0): the Python kernels run")
    g = est.EstimatorGains()
    x_py = x_jit = est.to_fast(est.init(so3.exp(np.array([0.2, -0.1, 0.4]))))
    for smp, Rm, trust, tm in _estimator_inputs(600, 11):
        args = (smp.t, tuple(float(v) for v in smp.gyro), tuple(float(v) for v in smp.accel), g,
                None if Rm is None else flat(Rm), trust, tm)
        x_jit, *out_jit = est.step_fast(x_jit, *args)
        jit_k, est._step_k = est._step_k, est._step_k_py
        try:
            x_py, *out_py = est.step_fast(x_py, *args)
        finally:
            est._step_k = jit_k
        assert x_jit == x_py and out_jit == out_py
    c = l1_fast.compile_gains(l1.L1Gains(theta_max=2.0), V.J, 1e-3)
    rng = np.random.default_rng(2)
    x = l1_fast.state_from(l1.init(so3.exp(np.array([0.1, 0.2, 0.3])), np.zeros(3)))
    for _ in range(300):
        R = so3.exp_entries(*rng.normal(0, 0.5, 3))
        R_d = so3.exp_entries(*rng.normal(0, 0.5, 3))
        args = (R, tuple(rng.normal(0, 1, 3)), R_d, tuple(rng.normal(0, 1, 3)), tuple(rng.normal(0, 1, 3)))
        out_jit = l1_fast.step(x, *args, c)
        core = l1_fast._core_k
        l1_fast._core_k = l1_fast._core_k_py
        try:
            out_py = l1_fast._step_k_py(x, *args, c.K)
        finally:
            l1_fast._core_k = core
        assert out_jit == out_py
        x = out_jit[0]
    # an argument numba cannot take falls back to the Python kernel (same result)
    assert l1_fast.step(x, list(R), *args[1:], c)[0] == l1_fast.step(x, *args, c)[0]


def _mix_lists(f, M1, M2, M3, vehicle):
    """The list form of geol1.vehicle.mix_fast before its common case was unrolled (reference)."""
    Ai = vehicle.A_inv
    lo, hi = vehicle.T_min, vehicle.T_max
    c = 0.25 * f
    r = [float(Ai[i, 1]) * M1 + float(Ai[i, 2]) * M2 for i in range(4)]
    y = [float(Ai[i, 3]) * M3 for i in range(4)]
    exact = [c + r[i] + y[i] for i in range(4)]
    if min(exact) >= lo and max(exact) <= hi:
        return tuple(exact)
    rmin, rmax = min(r), max(r)
    if rmax - rmin > hi - lo:
        k = (hi - lo) / (rmax - rmin)
        r = [ri * k for ri in r]
        rmin, rmax = rmin * k, rmax * k
    c = min(max(c, lo - rmin), hi - rmax)
    lam = 1.0
    for i in range(4):
        base = c + r[i]
        if y[i] > 0.0 and base + y[i] > hi:
            lam = min(lam, (hi - base) / y[i])
        elif y[i] < 0.0 and base + y[i] < lo:
            lam = min(lam, (lo - base) / y[i])
    lam = max(lam, 0.0)
    return tuple(min(max(c + r[i] + lam * y[i], lo), hi) for i in range(4))


@settings(max_examples=400, deadline=None)
@given(st.floats(-5.0, 60.0), st.floats(-2.0, 2.0), st.floats(-2.0, 2.0), st.floats(-0.5, 0.5))
def test_mix_fast_equals_list_form_bit_for_bit(f, M1, M2, M3):
    from geol1.vehicle import mix_fast

    assert mix_fast(f, M1, M2, M3, V) == _mix_lists(f, M1, M2, M3, V)


def test_land_detector_config_names_the_field():
    """A stillness threshold at or above the descent rate would read a steady descent as
    resting (a touchdown in the air): refused, naming the field."""
    from geol1.config import ConfigError
    from geol1.onboard.node import config_from_dict

    assert config_from_dict({"touchdown_still_vz": 0.2, "descent_rate": 0.5}).touchdown_still_vz == 0.2
    for bad, field in (({"touchdown_still_vz": 0.5}, "touchdown_still_vz"),
                       ({"touchdown_still": 0.0}, "touchdown_still"),
                       ({"touchdown_still": float("nan")}, "touchdown_still")):
        with pytest.raises(ConfigError, match=field):
            config_from_dict(bad)
