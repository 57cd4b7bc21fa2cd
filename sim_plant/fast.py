"""Float-unrolled plant step for one vehicle: the same model as `plant.sim_step`, ~100x faster.

numpy's per-call overhead dominates on 3-vectors (STYLE.md), and the plant step runs every 1 ms
tick of a lockstep SIL run, so this module does RK4 of eq:x..eq:Omega_real (with the added mass,
eq:theta_e_sim, the exact motor lag; in `kernel`, compiled with numba when available), the
ground, the IMU and the mocap models in plain Python floats. It is pure (state in, state out;
randomness from the noise source passed in: a `sensors.NoiseStream` or a Generator) and draws the
same random numbers in the same order as the readable path, so a test holds
`fast_step == sim_step` to rounding (tests/sim_plant/test_fast.py). Samples leave as flat float
tuples (`imu_sample` / `mocap_sample` turn them into the sensors' dataclasses).

State layout: y = (x0, x1, x2, v0, v1, v2, R00, R01, R02, R10, R11, R12, R20, R21, R22, W0, W1, W2).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable, NamedTuple

import numpy as np

from geol1.so3 import quat_from_entries

from . import kernel as _kernel
from .disturbances import PAPER_TERMS, Constant, Disturbance, Sinusoids, TimeVarying, Zero
from .rotor import lag_alpha
from .sensors import AxisModel, ImuSample, MocapSample, NoiseStream

Vec3 = tuple[float, float, float]
F3 = Callable[[float], Vec3]
_ZERO3: Vec3 = (0.0, 0.0, 0.0)


_tnew = tuple.__new__  # _tnew(NamedTupleClass, fields): its generated __new__'s half cost, per tick


def fast_time_function(model: Any) -> tuple[F3, bool]:
    """(t -> (3 floats), is_constant) for a disturbance model; numpy fallback for tables etc."""
    if model is None or isinstance(model, Zero):
        return (lambda t: _ZERO3), True
    if isinstance(model, Constant):
        c = tuple(float(v) for v in model.value)
        return (lambda t: c), True  # type: ignore[return-value]
    if isinstance(model, TimeVarying):
        d0, d1, d2 = (float(v) for v in model.direction)

        def tv(t: float) -> Vec3:
            s = _tv_scalar(t)
            return (s * d0, s * d1, s * d2)

        return tv, False
    if isinstance(model, Sinusoids):
        b = [float(v) for v in model.bias]
        terms = [(k.axis, k.amplitude, k.omega, k.phase) for k in model.terms]

        def sn(t: float) -> Vec3:
            out = list(b)
            for ax, a, w, phi in terms:
                out[ax] += a * math.cos(w * t + phi)
            return (out[0], out[1], out[2])

        return sn, not terms

    def generic(t: float) -> Vec3:
        v = model.theta_t(t)
        return (float(v[0]), float(v[1]), float(v[2]))

    return generic, False


def _tv_scalar(t: float) -> float:
    # eq:time_varying_theta, same terms and summation order as disturbances.time_varying_scalar
    s = 0.0
    for a, w, phi in PAPER_TERMS:
        s = s + a * math.cos(w * t + phi)
    return 0.5 * s


class FastState(NamedTuple):
    """t s, k steps, y (18 floats, layout above), T/T_cmd rotor thrusts N (4), fM direct wrench
    (f, M1, M2, M3), b_g/b_a IMU bias states, mocap clock t_next, in-flight frames, dropout."""

    t: float
    k: int
    y: tuple
    T: tuple
    T_cmd: tuple
    fM: tuple
    b_g: tuple
    b_a: tuple
    a: Vec3
    contact: bool
    m_next: float
    m_queue: tuple
    m_dropout: bool
    m_dropped: int


@dataclass(frozen=True)
class _Axis:
    K: tuple  # 9 floats, S C
    bias: Vec3
    sigma: float  # white noise std per sample
    walk: float  # random walk std per sample
    rng_: float
    res: float

    @staticmethod
    def of(m: AxisModel, dt: float) -> "_Axis":
        return _Axis(
            K=tuple(float(v) for v in np.asarray(m.K).reshape(9)),
            bias=tuple(float(v) for v in m.bias),  # type: ignore[arg-type]
            sigma=m.noise_density / math.sqrt(dt),
            walk=m.bias_random_walk * math.sqrt(dt),
            rng_=float(m.range),
            res=float(m.resolution),
        )


@dataclass(frozen=True)
class FastParams:
    """Floats precomputed from a `plant.SimModel`."""

    rotors: bool
    h: float
    m: float
    g: float
    J: tuple
    Ji: tuple
    mgr: Vec3  # m_a g r_a
    A: tuple  # rows 0..3 of the mixer, 16 floats
    Ai: tuple
    T_lo: float
    T_hi: float
    a_zero: float  # 1 when tau = 0 (the command acts at once), else 0
    a_half: float
    a_full: float
    theta: F3
    force: F3
    has_force: bool
    ground: bool
    z_ground: float
    imu_every: int
    gyro: _Axis
    accel: _Axis
    temperature: float
    g_imu: float
    m_period: float
    m_pos: float
    m_att: float
    m_lat: float
    m_pdrop: float
    m_leave: float
    extra: dict = field(default_factory=dict)
    theta_const: Any = None  # theta(t) when the disturbance moment is constant (3 floats)
    kp: Any = None  # kernel.params (a float64 array when the kernel is compiled)

    @staticmethod
    def of(model: Any) -> "FastParams":
        cfg, veh, p = model.cfg, model.vehicle, model.params
        dist: Disturbance = cfg.disturbance
        th, th_const = fast_time_function(dist.moment)
        fo, _ = fast_time_function(dist.force)
        dt_imu = 1.0 / cfg.imu_rate
        mo = cfg.mocap
        return FastParams(
            rotors=cfg.input_mode == "rotors",
            h=cfg.dt,
            m=p.m_true,
            g=veh.g,
            J=tuple(float(v) for v in p.J_true.reshape(9)),
            Ji=tuple(float(v) for v in p.J_true_inv.reshape(9)),
            mgr=tuple(float(p.added.m_a * veh.g * r) for r in p.added.r_a),  # type: ignore[arg-type]
            A=tuple(float(v) for v in veh.A.reshape(16)),
            Ai=tuple(float(v) for v in veh.A_inv.reshape(16)),
            T_lo=float(veh.T_min),
            T_hi=float(veh.T_max),
            a_zero=lag_alpha(model.tau, 0.0),
            a_half=lag_alpha(model.tau, 0.5 * cfg.dt),
            a_full=lag_alpha(model.tau, cfg.dt),
            theta=th,
            force=fo,
            has_force=dist.force is not None,
            ground=cfg.ground,
            z_ground=float(model.z_ground),
            imu_every=cfg.imu_every,
            gyro=_Axis.of(cfg.imu.gyro, dt_imu),
            accel=_Axis.of(cfg.imu.accel, dt_imu),
            temperature=cfg.imu.temperature,
            g_imu=cfg.imu.g,
            m_period=mo.period,
            m_pos=mo.position_std,
            m_att=mo.attitude_std,
            m_lat=mo.latency,
            m_pdrop=mo.dropout_prob,
            m_leave=1.0 / mo.dropout_mean_frames,
            theta_const=th(0.0) if th_const else None,
            kp=_kernel_params(cfg, veh, p, model.tau),
        )


def _kernel_params(cfg: Any, veh: Any, p: Any, tau: float) -> Any:
    kp = _kernel.params(
        cfg.dt, p.m_true, veh.g, tuple(np.asarray(p.J_true, dtype=float).reshape(9)),
        tuple(np.asarray(p.J_true_inv, dtype=float).reshape(9)),
        tuple(float(p.added.m_a * veh.g * r) for r in p.added.r_a), tuple(np.asarray(veh.A, dtype=float).reshape(16)),
        lag_alpha(tau, 0.0), lag_alpha(tau, 0.5 * cfg.dt), lag_alpha(tau, cfg.dt),
    )
    return np.array(kp) if _kernel.HAVE_NUMBA else kp


def _wrench4(P: FastParams, T: tuple) -> tuple[float, float, float, float]:
    A = P.A
    T0, T1, T2, T3 = T
    return (
        A[0] * T0 + A[1] * T1 + A[2] * T2 + A[3] * T3,
        A[4] * T0 + A[5] * T1 + A[6] * T2 + A[7] * T3,
        A[8] * T0 + A[9] * T1 + A[10] * T2 + A[11] * T3,
        A[12] * T0 + A[13] * T1 + A[14] * T2 + A[15] * T3,
    )


def _lag(T: tuple, Tc: tuple, a: float) -> tuple:
    return (T[0] + a * (Tc[0] - T[0]), T[1] + a * (Tc[1] - T[1]),
            T[2] + a * (Tc[2] - T[2]), T[3] + a * (Tc[3] - T[3]))  # fmt: skip


def thrust_now(P: FastParams, s: FastState) -> tuple:
    """Rotor thrusts acting now (N): the held command at once when tau = 0."""
    return _lag(s.T, s.T_cmd, P.a_zero)


def wrench_now(P: FastParams, s: FastState) -> tuple[float, float, float, float]:
    return _wrench4(P, thrust_now(P, s)) if P.rotors else s.fM


def _measure(ax: _Axis, v0: float, v1: float, v2: float, b: tuple, n: list[float], i: int) -> tuple:
    """AxisModel.measure in floats: (S C) v + (b + bias) + sigma n, quantised, saturated."""
    K, c, sg, lim = ax.K, ax.bias, ax.sigma, ax.rng_
    y0 = (v0 * K[0] + v1 * K[1] + v2 * K[2]) + (b[0] + c[0]) + n[i] * sg
    y1 = (v0 * K[3] + v1 * K[4] + v2 * K[5]) + (b[1] + c[1]) + n[i + 1] * sg
    y2 = (v0 * K[6] + v1 * K[7] + v2 * K[8]) + (b[2] + c[2]) + n[i + 2] * sg
    if ax.res > 0.0:
        q = ax.res
        y0, y1, y2 = round(y0 / q) * q, round(y1 / q) * q, round(y2 / q) * q
    return (
        lim if y0 > lim else (-lim if y0 < -lim else y0),
        lim if y1 > lim else (-lim if y1 < -lim else y1),
        lim if y2 > lim else (-lim if y2 < -lim else y2),
    )


def _normals(rng: Any, n: int) -> list:
    """n standard normals as floats from a NoiseStream (block-drawn) or a numpy Generator."""
    return rng.normals(n) if isinstance(rng, NoiseStream) else rng.standard_normal(n).tolist()


def _imu(
    P: FastParams, t: float, y: Any, acc: Vec3, b_g: tuple, b_a: tuple, rng: Any
) -> tuple[tuple, tuple, tuple]:
    """sensors.ImuModel.step in floats (same draws: 12 normals, same order); the sample as
    (t, gyro 3, accel 3, temperature)."""
    n = _normals(rng, 12)
    d0, d1, d2 = acc[0], acc[1], acc[2] - P.g_imu
    # specific force R^T (a - g e3)
    f0 = d0 * y[6] + d1 * y[9] + d2 * y[12]
    f1 = d0 * y[7] + d1 * y[10] + d2 * y[13]
    f2 = d0 * y[8] + d1 * y[11] + d2 * y[14]
    gy = _measure(P.gyro, y[15], y[16], y[17], b_g, n, 0)
    ac = _measure(P.accel, f0, f1, f2, b_a, n, 3)
    wg, wa = P.gyro.walk, P.accel.walk
    b_g = (b_g[0] + n[6] * wg, b_g[1] + n[7] * wg, b_g[2] + n[8] * wg)
    b_a = (b_a[0] + n[9] * wa, b_a[1] + n[10] * wa, b_a[2] + n[11] * wa)
    return b_g, b_a, (t, *gy, *ac, P.temperature)


def imu_sample(e: tuple) -> ImuSample:
    """An `_imu` entry tuple as the sensors' ImuSample."""
    return ImuSample(e[0], np.array(e[1:4]), np.array(e[4:7]), e[7])


def mocap_sample(e: tuple) -> MocapSample:
    """A `_mocap` entry tuple (t, x 3, q 4) as the sensors' MocapSample."""
    return MocapSample(t=e[0], x=np.array(e[1:4]), q=np.array(e[4:8]))


def _exp(w0: float, w1: float, w2: float) -> tuple:
    """so3.exp in floats (Rodrigues, series below 1e-4 rad)."""
    th2 = w0 * w0 + w1 * w1 + w2 * w2
    th = math.sqrt(th2)
    if th < 1e-4:
        a = 1.0 - th2 / 6.0 + th2 * th2 / 120.0
        b = 0.5 - th2 / 24.0 + th2 * th2 / 720.0
    else:
        a = math.sin(th) / th
        b = (1.0 - math.cos(th)) / (th * th)
    # I + a W + b W^2, W = hat(w); W^2 = w w^T - th2 I
    return (
        1.0 + b * (w0 * w0 - th2), -a * w2 + b * w0 * w1, a * w1 + b * w0 * w2,
        a * w2 + b * w0 * w1, 1.0 + b * (w1 * w1 - th2), -a * w0 + b * w1 * w2,
        -a * w1 + b * w0 * w2, a * w0 + b * w1 * w2, 1.0 + b * (w2 * w2 - th2),
    )  # fmt: skip


def _mocap(
    P: FastParams, t: float, y: Any, t_next: float, queue: tuple, dropout: bool, dropped: int,
    rng: Any,
) -> tuple[float, tuple, bool, int, tuple | None]:
    """sensors.MocapModel.step in floats (same draws); frames as (t, x 3, q 4)."""
    eps = 1e-9
    if t + eps >= t_next:
        n = _normals(rng, 6)
        drop = False
        if P.m_pdrop > 0.0:
            u = rng.random()
            dropout = (u >= P.m_leave) if dropout else (u < P.m_pdrop)
            drop = dropout
        if drop:
            dropped += 1
        else:
            ps, at = P.m_pos, P.m_att
            E = _exp(at * n[3], at * n[4], at * n[5])
            R = y[6:15]
            Rn = [
                R[3 * i] * E[j] + R[3 * i + 1] * E[3 + j] + R[3 * i + 2] * E[6 + j]
                for i in range(3)
                for j in range(3)
            ]
            frame = (t, y[0] + ps * n[0], y[1] + ps * n[1], y[2] + ps * n[2], *quat_from_entries(*Rn))
            queue = queue + ((t + P.m_lat, frame),)
        t_next = t_next + P.m_period
        if t_next <= t:
            t_next = t + P.m_period
    out = None
    if queue and queue[0][0] <= t + eps:
        keep = []
        for tr, smp in queue:
            if tr <= t + eps:
                out = smp
            else:
                keep.append((tr, smp))
        queue = tuple(keep)
    return t_next, queue, dropout, dropped, out


def fast_step(
    P: FastParams, s: FastState, rng: Any
) -> tuple[FastState, tuple | None, tuple | None]:
    """One integration step: the float twin of `plant.sim_step`.

    rng: the seeded noise source (a `sensors.NoiseStream`, or a numpy Generator). Returns the new
    state and, when produced this step, the IMU sample `(t, gyro 3, accel 3, temperature)` and
    the released mocap frame `(t, x 3, q 4)` as flat float tuples (`imu_sample`/`mocap_sample`
    make the sensors' dataclasses of them)."""
    h = P.h
    t0 = s.t
    if P.theta_const is not None:
        th0 = thh = th1 = P.theta_const
    else:
        th0, thh, th1 = P.theta(t0), P.theta(t0 + 0.5 * h), P.theta(t0 + h)
    if P.has_force:
        F0, Fh, F1 = P.force(t0), P.force(t0 + 0.5 * h), P.force(t0 + h)
    else:
        F0 = Fh = F1 = _ZERO3
    # RK4 with the exact lag inside, re-orthonormalised (kernel.rk4_step, compiled if numba is there)
    yn, T1, f1 = _kernel.rk4_step(s.y, s.T, s.T_cmd, s.fM, P.rotors, th0, thh, th1, F0, Fh, F1, P.kp)
    k = s.k + 1
    t = k * h
    # inertial acceleration now (for the accelerometer), eq:dx at the new state
    Fn = P.force(t) if P.has_force else _ZERO3
    kf = f1 / P.m
    a = (-kf * yn[8] + Fn[0] / P.m, -kf * yn[11] + Fn[1] / P.m, P.g - kf * yn[14] + Fn[2] / P.m)
    contact = False
    if P.ground and not (yn[2] < P.z_ground or (yn[2] == P.z_ground and a[2] < 0.0)):
        yaw = math.atan2(yn[9], yn[6])
        cy, sy = math.cos(yaw), math.sin(yaw)
        yn = (yn[0], yn[1], P.z_ground, 0.0, 0.0, 0.0, cy, -sy, 0.0, sy, cy, 0.0, -0.0, 0.0, 1.0, 0.0, 0.0, 0.0)
        y0 = s.y  # the step's mean acceleration: 0 at rest, the impact's jolt at touchdown (plant._ground)
        a = ((0.0 - y0[3]) / h, (0.0 - y0[4]) / h, (0.0 - y0[5]) / h)
        contact = True
    b_g, b_a, imu = s.b_g, s.b_a, None
    if k % P.imu_every == 0:
        b_g, b_a, imu = _imu(P, t, yn, a, b_g, b_a, rng)
    if t + 1e-9 >= s.m_next or s.m_queue:
        m_next, queue, dropout, dropped, moc = _mocap(P, t, yn, s.m_next, s.m_queue, s.m_dropout, s.m_dropped, rng)
    else:  # nothing to capture or release this step
        m_next, queue, dropout, dropped, moc = s.m_next, s.m_queue, s.m_dropout, s.m_dropped, None
    out = _tnew(FastState, (t, k, yn, T1, s.T_cmd, s.fM, b_g, b_a, a, contact, m_next, queue, dropout, dropped))
    return out, imu, moc


def from_sim_state(s: Any) -> FastState:
    """plant.SimState -> FastState."""
    b = s.body
    y = tuple(float(v) for v in (*b.x, *b.v, *np.asarray(b.R).reshape(9), *b.Omega))
    ms = s.mocap
    f, M = s.f_M
    return FastState(
        t=float(s.t), k=int(s.k), y=y,
        T=tuple(float(v) for v in s.rotor.T), T_cmd=tuple(float(v) for v in s.rotor.T_cmd),
        fM=(float(f), float(M[0]), float(M[1]), float(M[2])),
        b_g=tuple(float(v) for v in s.imu.b_g), b_a=tuple(float(v) for v in s.imu.b_a),
        a=tuple(float(v) for v in s.a), contact=bool(s.contact),
        m_next=float(ms.t_next), m_queue=tuple((float(tr), (float(smp.t), *map(float, smp.x), *map(float, smp.q)))
                                               for tr, smp in ms.queue), m_dropout=bool(ms.in_dropout),
        m_dropped=int(ms.dropped),
    )  # fmt: skip


def to_sim_state(f: FastState) -> Any:
    """FastState -> plant.SimState (for truth() and the readable functions)."""
    from .dynamics import PlantState
    from .plant import SimState
    from .rotor import RotorState
    from .sensors import ImuState, MocapState

    y = np.array(f.y)
    return SimState(
        t=f.t, k=f.k,
        body=PlantState(x=y[0:3], v=y[3:6], R=y[6:15].reshape(3, 3), Omega=y[15:18]),
        rotor=RotorState(T=np.array(f.T), T_cmd=np.array(f.T_cmd)),
        f_M=(f.fM[0], np.array(f.fM[1:])),
        imu=ImuState(b_g=np.array(f.b_g), b_a=np.array(f.b_a)),
        mocap=MocapState(t_next=f.m_next, queue=tuple((tr, mocap_sample(e)) for tr, e in f.m_queue),
                         in_dropout=f.m_dropout, dropped=f.m_dropped),
        a=np.array(f.a), contact=f.contact,
    )  # fmt: skip
