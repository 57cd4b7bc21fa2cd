"""The float ground tick equals the readable one: position law + L1 (position_fast.step vs
position.position_step), desired attitude (desired_entries vs geol1.desired), trajectories
(ref_entries vs ref), velocity filter (filter_step_fast vs filter_step), to ~1e-12."""

import math

import numpy as np
import pytest
from geol1.ground import position as P
from geol1.ground import position_fast as PF
from geol1.ground import velocity_filter as vf
from geol1.ground.trajectories import (
    AttitudeStep,
    Circle,
    Hover,
    PositionRef,
    RampedCircle,
    trajectory_from_dict,
)
from hypothesis import given, settings
from hypothesis import strategies as st

from geol1.desired import desired_attitude
from geol1.vehicle import Vehicle

VEH = Vehicle()
TOL = dict(rtol=1e-12, atol=1e-12)


def _close(a, b, what):
    np.testing.assert_allclose(np.ravel(np.asarray(a, dtype=float)), np.ravel(np.asarray(b, dtype=float)),
                               err_msg=what, **TOL)


def _entries(ref):
    return PF.RefEntries(*(tuple(map(float, getattr(ref, n))) for n in ("x_d", "v_d", "a_d", "j_d", "s_d")),
                         float(ref.psi), float(ref.psi_dot), float(ref.psi_ddot),
                         None if ref.R_step is None else tuple(map(float, np.ravel(ref.R_step))))


def _same(fx, fo, s, sp, tel):
    """The float tick's (state, output) equals the readable (state, setpoint, telemetry)."""
    s2 = PF.state_to(fx)
    for n in ("v_hat", "sigma_hat", "sigma_f", "v_prev", "F_prev"):
        _close(getattr(s2, n), getattr(s, n), n)
    assert s2.primed == s.primed
    for n in ("F", "F_dot", "F_ddot", "R_d", "Omega_d", "dOmega_d", "psi", "psi_dot", "psi_ddot"):
        _close(getattr(fo, n), getattr(sp, n), n)
    assert fo.valid == tel.valid and fo.reason == tel.reason
    for n in ("e_x", "e_v", "v_tilde", "sigma_hat", "sigma_f", "f_d"):
        _close(getattr(fo, n), getattr(tel, n), n)


@pytest.mark.parametrize("l1", [True, False])
@pytest.mark.parametrize("kind", ["ramped", "circle", "step"])
def test_step_equals_position_step_along_a_noisy_flight(l1, kind):
    rng = np.random.default_rng(3)
    g = P.PositionGains(l1=l1, Gamma=2500.0, a=8.0, sigma_max=2.0)  # a small bound: the clip acts
    traj = {"ramped": RampedCircle(t0=2.0, c=1.0), "circle": Circle(rho=1.5, omega=3.0, psi=0.4),
            "step": AttitudeStep(t_step=0.1, t_hold=0.2)}[kind]
    dt = 0.008
    c = PF.compile_gains(g, VEH, dt)
    x_true = np.array(traj.ref(0.0).x_d) + 0.3
    meas = P.PositionMeas(x_true, np.zeros(3))
    s = P.position_init(meas, g)
    fx = PF.state_from(s)
    for k in range(120):
        t = k * dt
        ref = traj.ref(t)
        meas = P.PositionMeas(x_true + 0.01 * rng.standard_normal(3), rng.standard_normal(3))
        h = dt if k % 17 else dt * 1.5  # another interval now and then (compiled for dt only)
        s, sp, tel = P.position_step(s, meas, ref, g, VEH, h)
        fx, fo = PF.step(fx, tuple(meas.x), tuple(meas.v), traj.ref_entries(t), c, h)
        _same(fx, fo, s, sp, tel)
        fx = PF.state_from(s)  # no drift between the two: compare each tick from the same state
        x_true = x_true + 0.05 * rng.standard_normal(3)


def test_rejected_input_and_bad_dt_take_the_readable_rules():
    g = P.PositionGains()
    c = PF.compile_gains(g, VEH, 0.008)
    ref = RampedCircle().ref(1.0)
    meas = P.PositionMeas(np.array([1.0, 0.1, -1.4]), np.array([0.1, 0.2, 0.0]))
    s, _, _ = P.position_step(P.position_init(meas, g), meas, ref, g, VEH, 0.008)
    for bad_meas, bad_ref, dt in (
        (P.PositionMeas(np.array([np.nan, 0, 0]), meas.v), ref, 0.008),
        (meas, PositionRef(x_d=ref.x_d, psi=math.inf), 0.008),
        (meas, ref, float("nan")),
        (meas, ref, 0.0),
    ):
        s2, sp, tel = P.position_step(s, bad_meas, bad_ref, g, VEH, dt)
        fx, fo = PF.step(PF.state_from(s), tuple(bad_meas.x), tuple(bad_meas.v), _entries(bad_ref), c, dt)
        np.testing.assert_array_equal(PF.state_to(fx).sigma_f, s2.sigma_f)
        assert PF.state_to(fx).primed == s2.primed
        np.testing.assert_array_equal(fo.F, sp.F)
        np.testing.assert_array_equal(fo.e_x, tel.e_x)
        assert fo.valid == tel.valid and fo.reason == tel.reason


def test_position_step_fast_has_the_readable_signature():
    g = P.PositionGains()
    meas = P.PositionMeas(np.array([1.0, 0.1, -1.4]), np.array([0.1, 0.2, 0.0]))
    s = P.position_init(meas, g)
    ref = Circle().ref(0.3)
    a = P.position_step(s, meas, ref, g, VEH, 0.008)
    b = PF.position_step_fast(s, meas, ref, g, VEH, 0.008)
    for n in ("v_hat", "sigma_hat", "sigma_f", "v_prev", "F_prev"):
        _close(getattr(b[0], n), getattr(a[0], n), n)
    for n in ("F", "R_d", "Omega_d", "dOmega_d"):
        _close(getattr(b[1], n), getattr(a[1], n), n)
    with pytest.raises(ValueError, match="dt"):
        PF.compile_gains(g, VEH, 0.0)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(-20, 20), min_size=9, max_size=9), st.floats(-4, 4), st.floats(-3, 3),
       st.floats(-3, 3), st.sampled_from(["any", "tiny", "horizontal"]))
def test_desired_entries_equals_desired_attitude(p, psi, psi_dot, psi_ddot, case):
    F, Fd, Fdd = np.array(p[0:3]), np.array(p[3:6]), np.array(p[6:9])
    if case == "tiny":
        F = F * 1e-8  # below F_EPS: level b3
    elif case == "horizontal":
        F = -np.array([math.cos(psi), math.sin(psi), 0.0]) * 5.0  # b3 along the heading: b2ref branch
    R_d, Om, dOm = desired_attitude(F, Fd, Fdd, psi, psi_dot, psi_ddot)
    R2, Om2, dOm2 = PF.desired_entries(tuple(F), tuple(Fd), tuple(Fdd), psi, psi_dot, psi_ddot)
    tol = dict(rtol=1e-9, atol=1e-9)  # Omega_d grows like 1/|F| near the singularities
    np.testing.assert_allclose(np.array(R2).reshape(3, 3), R_d, **tol)
    np.testing.assert_allclose(Om2, Om, **tol)
    np.testing.assert_allclose(dOm2, dOm, **tol)


@pytest.mark.parametrize("traj", [
    Hover(x_d=np.array([0.0, 1.0, -1.0]), psi=0.3),
    Circle(rho=1.2, omega=-2.0, center=np.array([0.1, 0.2, -1.0]), psi=0.1),
    RampedCircle(),
    trajectory_from_dict({"kind": "ramped_circle", "center_up": [0, 0, 1.5], "c": 0.3, "t0": 5.0}),
    AttitudeStep(t_step=1.0, t_hold=2.0),
])
def test_ref_entries_equal_ref(traj):
    for t in np.linspace(0.0, 170.0, 401).tolist() + [1.0, 2.999, 3.0]:
        a, b = traj.ref(t), traj.ref_entries(t)
        for n in ("x_d", "v_d", "a_d", "j_d", "s_d", "psi", "psi_dot", "psi_ddot"):
            _close(getattr(b, n), getattr(a, n), f"{n} at t = {t}")
        assert (b.R_step is None) == (a.R_step is None)
        if a.R_step is not None:
            _close(b.R_step, a.R_step, "R_step")


def test_filter_step_fast_equals_filter_step_through_every_rule():
    cfg = vf.FilterConfig(gate_sigma=6.0, max_rejects=3)
    rng = np.random.default_rng(5)
    s, f = vf.filter_init(), vf.entries_from(vf.filter_init())
    t, x = 0.0, np.array([1.0, -2.0, -1.0])
    for k in range(600):
        t += 0.004
        x = x + 0.004 * np.array([1.0, 0.5, -0.2])
        z = x + 1e-3 * rng.standard_normal(3)
        tk = t
        if k % 50 == 7:
            z = z + 1.0  # a glitch (gate), three in a row now and then (reset)
        if k % 150 in (8, 9):
            z = z + 1.0
        if k % 97 == 3:
            z = np.array([np.nan, 0.0, 0.0])
        if k % 61 == 5:
            tk = t - 0.004  # stale
        if k == 300:
            t += 1.0  # a long gap: reset
            tk = t
        a_in = None if k % 3 else (0.1, -0.2, 9.0)
        s, tel = vf.filter_step(s, tk, z, cfg, None if a_in is None else np.array(a_in))
        f, ok, why = vf.filter_step_fast(f, tk, tuple(z), cfg, a_in)
        assert (ok, why) == (tel.accepted, tel.reason), k
        g = vf.entries_to(f)
        for n in ("t", "x", "v", "p00", "p01", "p11"):
            _close(getattr(g, n), getattr(s, n), n)
        assert (g.initialised, g.rejects) == (s.initialised, s.rejects)
        xp, vp = vf.filter_predict(s, t + 0.003)
        xq, vq = vf.filter_predict_fast(f, t + 0.003)
        _close(xq, xp, "predict x")
        _close(vq, vp, "predict v")
