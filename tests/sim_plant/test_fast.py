"""The float-unrolled plant step equals the readable one (same draws, agreement to rounding)."""

import math

import numpy as np
import pytest
from geol1.sim_plant import rotor as rot
from geol1.sim_plant.plant import PlantConfig, SimPlant

from geol1.vehicle import Vehicle, thrust_to_command

V = Vehicle(motor_tau=0.02)

CASES = {
    "case-II-rotors": {
        "added_mass": {"m_a": 0.5, "r_a": [0.2, 0.2, 0.2]},
        "disturbance": {"kind": "time_varying", "force": {"kind": "constant", "value": [0.3, -0.2, 0.1]}},
        "initial": {"attitude_deg": [20.0, -10.0, 30.0], "Omega": [0.5, -0.3, 0.2], "position": [0, 0, 1]},
        "imu": {"gyro": {"misalignment": [0.01, 0.0, -0.02], "scale": [0.01, 0, 0]}},
        "mocap": {"latency": 0.006, "dropout_prob": 0.1, "dropout_mean_frames": 3.0},
    },
    "case-I-direct-saturated": {
        "input_mode": "direct",
        "M_max": 0.05,
        "added_mass": {"m_a": 0.5, "r_a": [0.2, 0.2, 0.2]},
        "disturbance": {"kind": "constant"},
        "initial": {"attitude_deg": [178.0, 0.0, 0.0]},
        "dt": 0.0005,
    },
    "ground-sinusoids": {
        "ground": True,
        "motor_tau": 0.0,
        "initial": {"position": [0, 0, 0.05], "rotors": "off"},
        "disturbance": {"kind": "sinusoids", "terms": [{"axis": 2, "amplitude": 0.01, "omega": 4.0}]},
        "imu_rate": 500.0,
    },
    "table": {
        "disturbance": {"kind": "table", "t": [0.0, 0.1, 0.3], "theta": [[0, 0, 0], [0.01, 0, 0], [0, 0.02, 0]]},
    },
}


@pytest.mark.parametrize("name", sorted(CASES))
def test_fast_step_equals_readable_step(name):
    cfg = PlantConfig.from_dict(CASES[name])
    a = SimPlant(V, cfg, seed=4, fast=True)
    b = SimPlant(V, cfg, seed=4, fast=False)
    m_g = a.model.params.m_true * V.g
    for k in range(300):
        if cfg.input_mode == "rotors":
            base = thrust_to_command(rot.hover_thrusts(m_g), V)
            u = base + 0.05 * np.array([math.sin(0.1 * k), math.cos(0.07 * k), -math.sin(0.05 * k), 0.02])
            if name.startswith("ground") and k < 100:
                u = np.zeros(4)
            cmd = rot.RotorCommand(u)
        else:
            cmd = rot.WrenchCommand(12.0 + math.sin(0.1 * k), np.array([0.1 * math.cos(0.01 * k), -0.02, 0.03]))
        a.apply(cmd)
        b.apply(cmd)
        a.advance(1e-3)
        b.advance(1e-3)
        ia, ib = a.imu(), b.imu()
        assert len(ia) == len(ib)
        for p, q in zip(ia, ib):
            assert p.t == q.t
            np.testing.assert_allclose(p.gyro, q.gyro, rtol=0, atol=1e-11)
            np.testing.assert_allclose(p.accel, q.accel, rtol=0, atol=1e-10)
        ma, mb = a.mocap(), b.mocap()
        assert len(ma) == len(mb)
        for p, q in zip(ma, mb):
            assert p.t == q.t
            np.testing.assert_allclose(p.x, q.x, rtol=0, atol=1e-12)
            np.testing.assert_allclose(p.q, q.q, rtol=0, atol=1e-12)
    ta, tb = a.truth(), b.truth()
    for f in ("x", "v", "a", "R", "Omega", "M", "T", "theta_t", "theta_e", "F_ext"):
        np.testing.assert_allclose(getattr(ta, f), getattr(tb, f), rtol=0, atol=1e-10, err_msg=f)
    assert ta.t == tb.t and ta.contact == tb.contact and abs(ta.f - tb.f) < 1e-10
    sa, sb = a.state, b.state
    np.testing.assert_allclose(sa.imu.b_g, sb.imu.b_g, atol=1e-15)
    assert sa.mocap.dropped == sb.mocap.dropped


def test_compiled_kernel_equals_its_interpreted_source():
    from geol1.sim_plant import kernel

    rng = np.random.default_rng(9)
    P = SimPlant(V, PlantConfig.from_dict(CASES["case-II-rotors"]))._P
    for k in range(50):
        y = tuple(rng.normal(size=18).tolist())
        T, Tc = tuple(rng.uniform(0, 6, 4).tolist()), tuple(rng.uniform(0, 6, 4).tolist())
        fM = tuple(rng.normal(size=4).tolist())
        th = [tuple(rng.normal(size=3).tolist()) for _ in range(6)]
        for rotors in (True, False):
            a = kernel.rk4_step(y, T, Tc, fM, rotors, *th, P.kp)
            b = kernel.rk4_step_py(y, T, Tc, fM, rotors, *th, tuple(np.asarray(P.kp).tolist()))
            np.testing.assert_allclose(a[0], b[0], rtol=1e-13, atol=1e-13)
            np.testing.assert_allclose(a[1], b[1], rtol=1e-13, atol=1e-13)
            assert a[2] == pytest.approx(b[2], rel=1e-13)
    if kernel.HAVE_NUMBA:
        assert kernel.rk4_step is not kernel.rk4_step_py


def test_noise_stream_is_seeded_blocked_and_rolls_back_across_refills():
    from geol1.sim_plant.sensors import NoiseStream

    a, b = NoiseStream(np.random.default_rng(3), block=10, ublock=4), NoiseStream(np.random.default_rng(3))
    draws_a = [a.normals(3) for _ in range(20)] + [a.standard_normal((2, 3)).ravel().tolist()]
    draws_b = [b.normals(3) for _ in range(20)] + [b.standard_normal((2, 3)).ravel().tolist()]
    assert len({len(d) for d in draws_a[:20]}) == 1 and len(draws_a[-1]) == 6
    flat = sum(draws_a, [])
    assert abs(np.mean(flat)) < 0.5 and 0.5 < np.std(flat) < 1.5  # standard normals
    # normals only: the blocks are the Generator's own sequence, whatever the block size
    assert draws_a == draws_b
    direct = np.random.default_rng(3)
    assert flat == direct.standard_normal(66).tolist()
    # with uniforms in between, the block draws order them differently from direct draws
    e, f = NoiseStream(np.random.default_rng(3), block=10, ublock=4), np.random.default_rng(3)
    assert [e.normals(3), e.random(), e.normals(3)] != [f.standard_normal(3).tolist(), f.random(),
                                                       f.standard_normal(3).tolist()]
    # same seed and block -> same sequence; rollback restores it even across a refill
    c = NoiseStream(np.random.default_rng(3), block=10, ublock=4)
    assert [c.normals(3) for _ in range(20)] + [c.standard_normal((2, 3)).ravel().tolist()] == draws_a
    d = NoiseStream(np.random.default_rng(5), block=10, ublock=4)
    d.normals(8)
    mk = d.mark(18, 3)  # 2 left in the block: a refill can happen
    first = [d.normals(6), [d.random() for _ in range(3)]]
    d.restore(mk)
    assert [d.normals(6), [d.random() for _ in range(3)]] == first
    mk = d.mark(1, 0)  # no refill possible: the Generator's state is not even read
    assert mk[-1] is None
    with pytest.raises(ValueError):
        NoiseStream(np.random.default_rng(0), block=0)
