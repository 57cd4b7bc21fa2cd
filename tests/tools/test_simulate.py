"""Closed-loop behaviour in both execution semantics (attitude-only; full loop when available)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from geol1.onboard.attitude import l1
from geol1.onboard.attitude.types import AttitudeRef
from geol1.sim_plant import dynamics
from geol1.sim_plant.dynamics import PlantParams
from geol1.so3 import euler_zyx_to_R, exp
from geol1.tools import simulate as S
from geol1.vehicle import AddedMass, Vehicle

VEH = Vehicle()
CASE1_ADDED = AddedMass(0.5, np.array([0.2, 0.2, 0.2]))
CASE1_THETA_T = np.array([0.95, 0.25, -0.5])
RNG = np.random.default_rng(3)


def test_attitude_derivative_matches_plant_dynamics():
    p = PlantParams(VEH, CASE1_ADDED)
    R = exp(RNG.normal(size=(4, 3)))
    Om, M, th = RNG.normal(size=(4, 3)), RNG.normal(size=(4, 3)), RNG.normal(size=(4, 3))
    Rd, Od = S.attitude_derivative(R, Om, M, th, p)
    full = dynamics.derivative((np.zeros((4, 3)), np.zeros((4, 3)), R, Om), np.ones(4), M, th, p)
    assert np.allclose(Rd, full[2]) and np.allclose(Od, full[3])


def test_batched_equals_scalar():
    p = PlantParams(VEH, CASE1_ADDED)
    R0 = exp(RNG.normal(size=(3, 3)))
    Rh0 = exp(RNG.normal(size=(3, 3)))
    R_d = exp(np.array([0.3, -0.2, 0.5]))
    for law in ("l1", "pd", "pid", "euler_l1"):
        mod = S.LAWS[law]
        s0 = mod.init(Rh0) if law in ("l1", "euler_l1") else None
        b = S.run_attitude(law, R0, R_d, s0, plant=p, theta_t=CASE1_THETA_T, T_end=0.15, log_dt=0.05)
        for i in range(3):
            si = mod.init(Rh0[i]) if law in ("l1", "euler_l1") else None
            one = S.run_attitude(law, R0[i], R_d, si, plant=p, theta_t=CASE1_THETA_T, T_end=0.15, log_dt=0.05)
            assert np.allclose(b.R[:, i], one.R, atol=1e-10), law
            assert np.allclose(b.M[:, i], one.M, atol=1e-9), law


@pytest.mark.parametrize("reference", ["so3", "euler"])
def test_euler_l1_batched_equals_scalar_for_both_reference_models(reference):
    """Differential: the Euler L1 batched over (2, 2, 3, 3) == one run per element, both options."""
    from geol1.onboard.attitude import euler_l1

    p = PlantParams(VEH, CASE1_ADDED)
    g = euler_l1.EulerL1Gains(reference=reference)
    R0 = exp(RNG.normal(size=(2, 2, 3)))
    Rh0 = exp(RNG.normal(size=(2, 2, 3)))
    b = S.run_attitude("euler_l1", R0, np.eye(3), euler_l1.init(Rh0, g=g), gains=g, plant=p,
                       theta_t=CASE1_THETA_T, T_end=0.2, log_dt=0.05)
    for i in range(2):
        for j in range(2):
            one = S.run_attitude("euler_l1", R0[i, j], np.eye(3), euler_l1.init(Rh0[i, j], g=g), gains=g,
                                 plant=p, theta_t=CASE1_THETA_T, T_end=0.2, log_dt=0.05)
            for f in ("R", "R_hat", "M", "Psi", "Psi_tilde", "theta_hat", "theta"):
                assert np.allclose(getattr(b, f)[:, i, j], getattr(one, f), rtol=1e-9, atol=1e-9), (reference, f)


@pytest.mark.parametrize("semantics", ["discrete", "continuous"])
def test_plant_batch_equals_one_run_per_plant(semantics):
    """A PlantBatch over the first batch axis (the sweep's m_a values in one state) == one batched
    run per plant, for both laws of the sweep; its gravity moment == sim_plant's."""
    from geol1.onboard.attitude import euler_l1

    plants = tuple(PlantParams(VEH, AddedMass(m, np.array([0.2, 0.2, 0.2]))) for m in (0.0, 0.25, 0.5))
    pb = S.PlantBatch(plants)
    R0 = np.broadcast_to(exp(RNG.normal(size=(2, 3))), (3, 2, 3, 3)).copy()
    Rh0 = np.broadcast_to(exp(RNG.normal(size=(2, 3))), (3, 2, 3, 3)).copy()
    if semantics == "continuous":  # RK4 at 1e-4 s needs the models started together (simulate docstring)
        Rh0 = R0.copy()
    gm = S.gravity_moment_of(R0, pb)
    h = 1e-3 if semantics == "discrete" else 1e-4
    for law, mod in (("l1", l1), ("euler_l1", euler_l1)):
        b = S.run_attitude(law, R0, np.eye(3), mod.init(Rh0), plant=pb, T_end=0.03, semantics=semantics,
                           h=h, log_dt=0.01)
        for k, pk in enumerate(plants):
            assert np.allclose(gm[k], dynamics.gravity_moment(R0[k], pk), atol=1e-15)
            one = S.run_attitude(law, R0[k], np.eye(3), mod.init(Rh0[k]), plant=pk, T_end=0.03,
                                 semantics=semantics, h=h, log_dt=0.01)
            for f in ("R", "Omega", "M", "Psi", "theta", "theta_hat", "f"):
                assert np.allclose(getattr(b, f)[:, k], getattr(one, f), rtol=1e-12, atol=1e-12), (law, f)
    with pytest.raises(ValueError, match="first axis"):
        S.run_attitude("l1", R0[:2], np.eye(3), plant=pb, T_end=0.01)


def test_no_uncertainty_keeps_theta_hat_near_zero():
    """J_true = J, theta_e = 0, reference model started on the true state: theta_hat ~ 0."""
    p = PlantParams(VEH, AddedMass())
    def ref(t):
        w = np.array([0.4 * math.sin(2 * t), 0.3 * math.cos(t), 0.2 * t])
        return AttitudeRef(exp(w), np.zeros(3), np.zeros(3))
    for sem in ("discrete", "continuous"):
        r = S.run_attitude("l1", np.eye(3), ref, l1.init(np.eye(3)), plant=p, T_end=1.0,
                           semantics=sem, h=1e-3 if sem == "discrete" else 2e-4, log_dt=0.01)
        assert np.max(np.linalg.norm(r.theta_hat, axis=-1)) < 0.05
        assert np.max(np.linalg.norm(r.theta, axis=-1)) < 0.05
        # a real tracking task was flown
        assert np.max(r.Psi) > 1e-3 and r.Psi[-1] < 0.05


@pytest.mark.parametrize("m_a", [0.0, 0.5])
def test_constant_disturbance_filtered_estimate_converges_to_true_theta(m_a):
    """C(s) theta_hat -> theta of eq:theta_def (computed from J_true and the applied mu)."""
    p = PlantParams(VEH, AddedMass(m_a, np.array([0.2, 0.2, 0.2])))
    R_d = euler_zyx_to_R(0.3, -0.2, 0.4)
    r = S.run_attitude("l1", np.eye(3), R_d, l1.init(np.eye(3)), plant=p, theta_t=CASE1_THETA_T,
                       T_end=6.0, log_dt=0.5)
    th, thf = r.theta[-1], r.theta_f[-1]
    assert np.linalg.norm(th) > 0.5
    assert np.linalg.norm(thf - th) < 1e-2 * np.linalg.norm(th)
    assert r.Psi[-1] < 1e-4 and r.Psi_tilde[-1] < 1e-8
    if m_a == 0.0:  # then theta = theta_t exactly
        assert np.allclose(th, CASE1_THETA_T, atol=1e-6)


def _attitudes8():
    Rs = [np.eye(3), euler_zyx_to_R(math.radians(178), 0, 0), euler_zyx_to_R(0, math.radians(89), 0),
          euler_zyx_to_R(0, 0, math.radians(179)), euler_zyx_to_R(1.0, -0.5, 2.0)]
    Rs += [exp(w) for w in np.random.default_rng(5).normal(size=(3, 3))]
    return np.stack(Rs)


@pytest.mark.parametrize("m_a", [0.0, pytest.param(0.5, marks=pytest.mark.slow)])
def test_l1_converges_from_8x8_start_goal_pairs_batched(m_a):
    """64 start/goal pairs (incl. 178 deg roll, 179 deg yaw, 89 deg pitch), constant theta_t and
    (m_a = 0.5) Case I's added mass, discrete 1 kHz, one batched run, reference model at the start.

    With m_a = 0 every pair converges cleanly. With Case I's added mass (J_true ~ 7 J, so theta
    contains -0.85 mu) the true model still follows the reference model to Psi_tilde ~ 1e-7, but
    the reference model itself is driven by P theta_hat - theta_f, which C(s) (a = 2) lets decay
    only slowly: Psi falls slowly and not monotonically (measured, one pair set: worst pair 0.03 at
    5 s, 0.006 at 8 s; another set: 0.2 at 5 s), so only a fivefold drop is asserted there."""
    A = _attitudes8()
    R0 = np.repeat(A, 8, axis=0)
    R_d = np.tile(A, (8, 1, 1))
    p = PlantParams(VEH, AddedMass(m_a, np.array([0.2, 0.2, 0.2])))
    T_end = 3.0 if m_a == 0.0 else 5.0
    r = S.run_attitude("l1", R0, R_d, l1.init(R0), plant=p, theta_t=CASE1_THETA_T, T_end=T_end,
                       log_dt=0.5)
    assert np.all(np.isfinite(r.Psi))
    assert np.max(r.Psi[0]) > 1.95  # near-inverted pairs are in the set
    assert np.max(r.Psi_tilde[-1]) < 1e-5
    assert np.max(np.linalg.norm(r.theta_hat, axis=-1)) <= l1.L1Gains().theta_max * (1 + 1e-12)
    if m_a == 0.0:
        assert np.max(r.Psi[-1]) < 1e-4, np.max(r.Psi[-1])
    else:
        big = r.Psi[0] > 0.1
        assert np.all(r.Psi[-1][big] < 0.2 * r.Psi[0][big])
        assert np.median(r.Psi[-1]) < 5e-3


@pytest.mark.parametrize("scheme", ["implicit", "semi_implicit"])
def test_discrete_1khz_matches_continuous_semantics(scheme):
    """Case-I-like attitude run, reference model started apart: discrete (1 kHz, Gamma = 1e6)
    stays within a small distance of the continuous semantics (RK4 at 1e-4 s)."""
    p = PlantParams(VEH, CASE1_ADDED)
    R0 = euler_zyx_to_R(math.radians(178), 0, 0)
    g = l1.L1Gains(scheme=scheme)
    kw = dict(plant=p, theta_t=CASE1_THETA_T, T_end=1.0 if scheme == "implicit" else 0.4,
              log_dt=0.1, gains=g)
    d = S.run_attitude("l1", R0, np.eye(3), l1.init(np.eye(3)), semantics="discrete", **kw)
    c = S.run_attitude("l1", R0, np.eye(3), l1.init(np.eye(3)), semantics="continuous", **kw)
    assert np.max(np.abs(d.Psi - c.Psi)) < 2e-2
    assert np.max(np.abs(d.Psi_hat - c.Psi_hat)) < 2e-2


def test_moment_saturation_is_applied():
    p = PlantParams(VEH, CASE1_ADDED)
    r = S.run_attitude("pd", euler_zyx_to_R(2.0, 0, 0), np.eye(3), plant=p, T_end=0.2, log_dt=0.01,
                       M_max=0.05)
    assert np.max(np.abs(r.M)) <= 0.05 + 1e-15


def test_bad_config_is_refused():
    with pytest.raises(ValueError, match="divide"):
        S.run_attitude("pd", np.eye(3), np.eye(3), T_end=0.1, h=3e-4, dt_ctrl=1e-3)
    with pytest.raises(ValueError, match="semantics"):
        S.run_attitude("pd", np.eye(3), np.eye(3), T_end=0.1, semantics="hybrid")


@pytest.mark.parametrize("semantics", ["discrete", "continuous"])
def test_fast_path_equals_readable_path(semantics):
    """The scalar float path (l1_fast + float plant + float RK4) reproduces the readable one
    (time-varying R_d and theta_t, saturation, reference model started apart)."""
    p = PlantParams(VEH, CASE1_ADDED)
    def ref(t):
        return AttitudeRef(exp(np.array([0.0, 0.2 * math.sin(t), 0.5 * t])),
                           np.array([0.0, 0.2 * math.cos(t), 0.5]), np.array([0.0, -0.2 * math.sin(t), 0.0]))
    kw = dict(plant=p, theta_t=_tv_theta, T_end=0.15 if semantics == "discrete" else 0.06, log_dt=0.03, semantics=semantics, M_max=0.4,
              h=1e-4 if semantics == "continuous" else 5e-4)
    R0 = euler_zyx_to_R(2.5, 0.1, 0.0)
    # continuous: start the reference model near the true model; a large initial e_R_tilde drives
    # theta_hat into the projection's boundary layer, which is far too stiff for RK4 at Gamma = 1e6
    # (radial rate ~ Gamma |y| |grad f| ~ 1e7 1/s) -- see tools/simulate.py's docstring
    Rh0 = R0 @ exp(np.array([0.05, 0.0, 0.0])) if semantics == "continuous" else np.eye(3)
    a = S.run_attitude("l1", R0, ref, l1.init(Rh0), fast=True, **kw)
    b = S.run_attitude("l1", R0, ref, l1.init(Rh0), fast=False, **kw)
    assert np.all(np.isfinite(a.R))
    for name in ("R", "Omega", "R_hat", "theta_hat", "theta_f", "M", "Psi", "theta"):
        assert np.allclose(getattr(a, name), getattr(b, name), rtol=0, atol=1e-8), name
    assert np.max(np.abs(a.M)) == pytest.approx(0.4)  # saturation was active


def _tv_theta(t):
    return np.array([0.5 * math.cos(t), 0.2, -0.3 * math.sin(3 * t)])


def test_float_full_plant_matches_dynamics():
    p = PlantParams(VEH, CASE1_ADDED)
    fp = S._plant_full_fast(p)
    for _ in range(20):
        x, v, Om, M, th, Fx = (RNG.normal(size=3) for _ in range(6))
        R = exp(RNG.normal(size=3))
        f = float(RNG.uniform(0, 20))
        want = dynamics.derivative((x, v, R, Om), f, M, th, p, Fx)
        got = np.array(fp(S._flat(x) + S._flat(v) + S._flat(R) + S._flat(Om), f, S._flat(M),
                          S._flat(th), S._flat(Fx)))
        assert np.allclose(got, np.concatenate([want[0], want[1], want[2].ravel(), want[3]]),
                           rtol=0, atol=1e-12)


def _case1(law, T_end, semantics="discrete", **kw):
    from geol1.ground.trajectories import Circle

    p = PlantParams(VEH, CASE1_ADDED)
    s0 = l1.init(np.eye(3)) if law == "l1" else None  # reference model started apart (at level)
    return S.run_full(law, Circle(1.0, 2.0), plant=p, R0=euler_zyx_to_R(math.radians(178), 0, 0),
                      s0=s0, theta_t=CASE1_THETA_T, T_end=T_end, semantics=semantics, log_dt=0.05, **kw)


def _check_case1_l1(r):
    assert np.all(np.isfinite(r.R)) and np.all(np.isfinite(r.x))
    assert np.max(np.linalg.norm(r.theta_hat, axis=-1)) <= l1.L1Gains().theta_max * (1 + 1e-12)
    k3 = int(np.searchsorted(r.t, 3.0))
    assert r.Psi_tilde[0] > 1.9 and np.max(r.Psi_tilde[k3:]) < 1e-3  # true model caught the reference
    assert np.max(np.linalg.norm(r.x - r.x_d, axis=-1)) < 10.0  # never lost


def test_case1_full_loop_discrete_1khz_l1_bounded_short():
    """Case I (circle rho = 1, omega = 2; m_a = 0.5 kg at [0.2]*3; theta_t; roll 178 deg; reference
    model started apart), discrete 1 kHz attitude and position ticks, Gamma = 1e6: bounded."""
    r = _case1("l1", 4.0)
    _check_case1_l1(r)


@pytest.mark.slow
def test_case1_full_loop_discrete_1khz_l1_bounded_20s():
    r = _case1("l1", 20.0)
    _check_case1_l1(r)
    k10 = int(np.searchsorted(r.t, 10.0))
    assert np.max(r.Psi_tilde[k10:]) < 1e-4
    assert np.max(r.Psi[k10:]) < 1.0
    assert np.mean(np.linalg.norm(r.x - r.x_d, axis=-1)[k10:]) < 2.0


def test_case1_full_loop_pd_does_not_track():
    """Geometric PD alone, same Case I: the position error grows to many metres (paper Fig. 5)."""
    r = _case1("pd", 4.0)
    e = np.linalg.norm(r.x - r.x_d, axis=-1)
    assert e[-1] > 5.0 and np.max(r.Psi[len(r.t) // 2:]) > 0.3
