"""The float-unrolled 1 kHz tick equals the readable `l1.step` (implicit scheme) to 1e-9."""

from __future__ import annotations

import math

import numpy as np
import pytest

from geol1.onboard.attitude import l1, l1_fast
from geol1.onboard.attitude.types import AttitudeMeas, AttitudeRef
from geol1.sim_plant.dynamics import PlantParams, gravity_moment
from geol1.sim_plant.integrator import rk4_step
from geol1.so3 import euler_zyx_to_R, exp, hat
from geol1.vehicle import AddedMass, Vehicle, mix_fast

RNG = np.random.default_rng(11)
VEH = Vehicle()
J_EXP = np.array([[8.0e-3, 1e-4, -2e-4], [1e-4, 9.0e-3, 3e-4], [-2e-4, 3e-4, 1.5e-2]])


def rand_R(rng):
    w = rng.normal(size=3)
    return exp(w / np.linalg.norm(w) * rng.uniform(0, math.pi))


def flat(a):
    return tuple(np.asarray(a, dtype=float).reshape(-1).tolist())


def compare(s, meas, ref, g, J, dt):
    s_r, M_r, tel = l1.step(s, meas, ref, g, J, dt)
    c = l1_fast.compile_gains(g, J, dt)
    x, M, ok = l1_fast.step(l1_fast.state_from(s), flat(meas.R), flat(meas.Omega), flat(ref.R_d),
                            flat(ref.Omega_d), flat(ref.dOmega_d), c)
    assert ok and bool(tel.valid)
    assert np.allclose(M, M_r, rtol=0, atol=1e-9 * (1 + np.max(np.abs(M_r))))
    assert np.allclose(x, l1_fast.state_from(s_r), rtol=0, atol=1e-9 * (1 + np.max(np.abs(x))))
    return s_r


@pytest.mark.parametrize("J", [VEH.J, J_EXP], ids=["paper_J", "full_J"])
@pytest.mark.parametrize("theta_max", [20.0, 0.5], ids=["free", "clipping"])
def test_fast_step_equals_readable_random(J, theta_max):
    g = l1.L1Gains(theta_max=theta_max)
    for _ in range(300):
        s = l1.L1State(rand_R(RNG), RNG.normal(size=3) * 3, l1.proj_ball(RNG.normal(size=3), g),
                       RNG.normal(size=3))
        meas = AttitudeMeas(rand_R(RNG), RNG.normal(size=3) * 3)
        ref = AttitudeRef(rand_R(RNG), RNG.normal(size=3), RNG.normal(size=3))
        dt = float(RNG.choice([1e-4, 1e-3, 2e-3]))
        compare(s, meas, ref, g, J, dt)


def test_fast_step_equals_readable_closed_loop():
    """1.5 s of a Case-I-like attitude run at 1 kHz: readable and fast states stay equal."""
    p = PlantParams(VEH, AddedMass(0.5, np.array([0.2, 0.2, 0.2])))
    g = l1.L1Gains()
    dt = 1e-3
    c = l1_fast.compile_gains(g, VEH.J, dt)
    R, Om = euler_zyx_to_R(np.deg2rad(178.0), 0.0, 0.0), np.zeros(3)
    s = l1.init(np.eye(3))
    x = l1_fast.state_from(s)
    theta_t = np.array([0.95, 0.25, -0.5])
    for k in range(1500):
        t = k * dt
        R_d = exp(np.array([0.0, 0.0, 0.3 * math.sin(t)]))
        ref = AttitudeRef(R_d, np.array([0, 0, 0.3 * math.cos(t)]), np.array([0, 0, -0.3 * math.sin(t)]))
        s, M_r, _ = l1.step(s, AttitudeMeas(R, Om), ref, g, VEH.J, dt)
        x, M, ok = l1_fast.step(x, flat(R), flat(Om), flat(ref.R_d), flat(ref.Omega_d),
                                flat(ref.dOmega_d), c)
        assert ok
        assert np.max(np.abs(np.array(M) - M_r)) <= 1e-9 * (1 + np.max(np.abs(M_r)))
        def F(tt, y, M=M_r):
            Rr, W = y
            tau = M - np.cross(W, p.J_true @ W) + theta_t + gravity_moment(Rr, p)
            return (Rr @ hat(W), p.J_true_inv @ tau)
        R, Om = rk4_step(F, t, (R, Om), dt, (0,))
    assert np.max(np.abs(np.array(x) - np.array(l1_fast.state_from(s)))) <= 1e-9
    assert np.linalg.norm(s.theta_hat) > 0.1  # the loop really adapted


def test_fast_bad_input_keeps_state():
    g = l1.L1Gains()
    c = l1_fast.compile_gains(g, VEH.J, 1e-3)
    x = l1_fast.state_from(l1.init(rand_R(RNG), RNG.normal(size=3)))
    good = dict(R=flat(np.eye(3)), Omega=(0.1, 0.2, 0.3), R_d=flat(np.eye(3)), Omega_d=(0.0,) * 3,
                dOmega_d=(0.0,) * 3)
    for key in good:
        for bad in (math.nan, math.inf, -math.inf):
            args = dict(good)
            v = list(args[key])
            v[0] = bad
            args[key] = tuple(v)
            xn, M, ok = l1_fast.step(x, *args.values(), c)
            assert xn == x and M == (0.0, 0.0, 0.0) and not ok
            xt, T, Mt, okt = l1_fast.tick(x, *args.values(), 11.0, c, VEH)
            assert xt == x and T is None and not okt
    xt, T, Mt, okt = l1_fast.tick(x, *good.values(), math.nan, c, VEH)
    assert T is None and not okt
    # large but finite inputs are not mistaken for bad ones
    xn, M, ok = l1_fast.step(x, good["R"], (1e200, 0.0, 0.0), good["R_d"], good["Omega_d"],
                             good["dOmega_d"], c)
    assert ok


def test_tick_mixes_the_moment():
    g = l1.L1Gains()
    c = l1_fast.compile_gains(g, VEH.J, 1e-3)
    x = l1_fast.state_from(l1.init(np.eye(3)))
    R = flat(exp(np.array([0.05, -0.02, 0.01])))
    xn, T, M, ok = l1_fast.tick(x, R, (0.1, 0.0, 0.0), flat(np.eye(3)), (0,) * 3, (0,) * 3, 11.0, c, VEH)
    assert ok and T == mix_fast(11.0, *M, VEH)


def test_compile_refuses_other_schemes():
    with pytest.raises(ValueError, match="implicit"):
        l1_fast.compile_gains(l1.L1Gains(scheme="pwc"), VEH.J, 1e-3)


@pytest.mark.parametrize("theta_max", [20.0, 0.8], ids=["free", "projecting"])
def test_fast_deriv_equals_readable(theta_max):
    g = l1.L1Gains(theta_max=theta_max)
    c = l1_fast.compile_gains(g, J_EXP, for_deriv=True)
    active = 0
    for _ in range(300):
        s = l1.L1State(rand_R(RNG), RNG.normal(size=3) * 3, l1.proj_ball(RNG.normal(size=3), g),
                       RNG.normal(size=3))
        meas = AttitudeMeas(rand_R(RNG), RNG.normal(size=3) * 3)
        ref = AttitudeRef(rand_R(RNG), RNG.normal(size=3), RNG.normal(size=3))
        sd, M_r, _ = l1.deriv(s, meas, ref, g, J_EXP)
        xd, M, ok = l1_fast.deriv(l1_fast.state_from(s), flat(meas.R), flat(meas.Omega),
                                  flat(ref.R_d), flat(ref.Omega_d), flat(ref.dOmega_d), c)
        want = l1_fast.state_from(sd)
        assert ok
        assert np.allclose(M, M_r, rtol=0, atol=1e-9 * (1 + np.max(np.abs(M_r))))
        assert np.allclose(xd, want, rtol=0, atol=1e-9 * (1 + np.max(np.abs(want))))
        active += l1.f_proj(s.theta_hat, g) > 0
    if theta_max < 1:
        assert active > 50  # the projection branch was exercised
    xd, M, ok = l1_fast.deriv(l1_fast.state_from(s), (math.nan,) * 9, (0,) * 3, flat(np.eye(3)),
                              (0,) * 3, (0,) * 3, c)
    assert not ok and M == (0.0, 0.0, 0.0) and xd == (0.0,) * 18


def test_compiled_kernels_keep_serving_python_callers():
    """enable_jit swaps in compiled kernels for the node; callers elsewhere in the same process
    (tools.simulate's continuous semantics, with list/array arguments) still get results."""
    from geol1.onboard.attitude import l1_fast
    from geol1.tools import simulate

    l1_fast.enable_jit()
    ser = simulate.run_attitude("l1", np.eye(3), np.eye(3), T_end=0.01, semantics="continuous")
    assert np.all(np.isfinite(ser.Psi)) and ser.Psi[-1] < 1e-12
