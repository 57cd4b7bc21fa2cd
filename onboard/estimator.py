"""Attitude and rate estimate from the IMU: an explicit complementary filter on SO(3).

Mahony, Hamel, Pflimlin, "Nonlinear complementary filters on the special orthogonal group",
IEEE TAC 2008, the *explicit* complementary filter (their eq. (32)) with gyro-bias estimation:

    R_est_dot = R_est (Omega_y - b_est + omega_mes)^,     b_est_dot = -k_I omega_mes,
    omega_mes = sum_i w_i (v_i x v_hat_i),                  v_hat_i = R_est^T v0_i,

where v_i are directions measured in the body frame and v0_i the same directions known in the
inertial frame. Two directions are used here:

* gravity: v0 = e3 (down), v = -a_m / |a_m| from the accelerometer's specific force a_m
  (at rest a_m = -g R^T e3). Weight k_acc, gated: the weight falls linearly to zero as | |a_m|/g - 1 |
  grows to `acc_gate`, because in accelerated flight a quadrotor's accelerometer reads the thrust
  direction, not gravity (# not in paper: standard practice, e.g. PX4's attitude estimator).
* attitude from motion capture (the experiment's "yaw from Optitrack", paper Sec. VI): v0 = e1,
  v = R_m^T e1 with weight k_yaw. With `mocap_tilt = False` only the component about the
  estimated vertical R_est^T e3 is kept (mocap corrects yaw, the accelerometer alone roll/pitch);
  the default `mocap_tilt = True` adds the second direction v0 = e3, v = R_m^T e3 (e1 alone
  cannot see a rotation about e1: a roll drift of 0.07 deg/s went uncorrected), because a quadrotor's
  accelerometer measures the thrust axis, not gravity, whenever it accelerates (no rotor drag
  in the plant): on the experiment's circle (~4 m/s^2 centripetal) a gravity-only correction
  pulled the estimate ~8 deg towards "level". The node therefore also scales the gravity weight
  by `acc_trust` (1 when the commanded acceleration is ~0, 0 beyond ~1 m/s^2). `# not in paper`.
* latency: a mocap frame is `t_now - t_mocap` old (capture, solve, the ground's hold, WiFi). It is
  brought to now with the gyro-only motion since its capture time, R_m' = R_m G(t_mocap)^T G(t),
  G the pure gyro integral kept over the last 64 samples; the innovation is taken against R_m'.

The propagation is the exact exponential map over one sample (geol1.so3.exp), the rate estimate is
Omega_est = Omega_y - b_est. Frames: R_est maps body FRD to inertial NED-like; rad/s; s.
Non-finite samples and samples whose time does not advance are rejected (state unchanged, counted).
"""

from __future__ import annotations

import math
from bisect import bisect_right as _bisect
from dataclasses import dataclass, field, replace
from typing import NamedTuple

import numpy as np

from geol1 import jit
from geol1.config import positive, require
from geol1.frames import G
from geol1.so3 import euler_zyx_to_R, exp, exp_fast, reorthonormalize_fast

from .backend import ImuSample

_isfinite, _sqrt, _sin, _cos = math.isfinite, math.sqrt, math.sin, math.cos
_tnew = tuple.__new__  # _tnew(NamedTupleClass, fields): its generated __new__'s half cost, per tick

HIST = 64  # samples of gyro-only attitude kept for the mocap latency compensation


def _m33(a: tuple, b: tuple) -> tuple:
    """Row-major 3x3 product a b of 9-tuples."""
    return tuple(
        a[3 * i] * b[j] + a[3 * i + 1] * b[3 + j] + a[3 * i + 2] * b[6 + j] for i in range(3) for j in range(3)
    )


def _m33t(a: tuple, b: tuple) -> tuple:
    """a^T b of row-major 9-tuples."""
    return tuple(a[i] * b[j] + a[3 + i] * b[3 + j] + a[6 + i] * b[6 + j] for i in range(3) for j in range(3))


def mocap_now(R_m: np.ndarray, t_m: float | None, s: "EstimatorState") -> np.ndarray:
    """The mocap attitude captured at t_m brought to the state's time with the gyro-only motion
    since then: R_m G(t_m)^T G(t). Unknown t_m or no history: R_m as it is."""
    if t_m is None or not s.hist or t_m >= s.t:
        return R_m
    G_then = None
    for th, Gh in reversed(s.hist):
        if th <= t_m + 1e-9:
            G_then = Gh
            break
    if G_then is None:
        G_then = s.hist[0][1]
    D = _m33t(G_then, s.G)
    return np.asarray(R_m, dtype=float) @ np.array(D).reshape(3, 3)


@dataclass(frozen=True)
class EstimatorGains:
    """Gains of the complementary filter.

    k_acc, k_yaw: rad/s, weights of the gravity and heading corrections (crossover frequencies);
    k_I: 1/s, bias integral gain (b_est_dot = -k_I omega_mes); acc_gate: relative deviation of
    |a_m| from g at which the gravity correction is switched off; bias_max: rad/s, clamp on
    |b_est| per axis; dt_max: s, longest propagation step (a longer gap is propagated by dt_max and
    flagged); mocap_tilt: let mocap correct roll/pitch too.
    """

    k_acc: float = 2.0
    k_yaw: float = 2.0
    k_I: float = 0.3
    acc_gate: float = 0.15
    bias_max: float = 0.3
    dt_max: float = 0.01
    mocap_tilt: bool = True

    def __post_init__(self) -> None:
        positive(self.k_acc, "k_acc", allow_zero=True)
        positive(self.k_yaw, "k_yaw", allow_zero=True)
        positive(self.k_I, "k_I", allow_zero=True)
        positive(self.acc_gate, "acc_gate")
        positive(self.bias_max, "bias_max")
        positive(self.dt_max, "dt_max")


@dataclass(frozen=True)
class EstimatorState:
    """R_est (body->inertial), b_est (rad/s, gyro bias), Omega_est (rad/s, body), t (s, last sample)."""

    R_est: np.ndarray
    b_est: np.ndarray
    Omega_est: np.ndarray
    t: float = -math.inf
    n_rejected: int = 0
    G: tuple = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)  # gyro-only attitude, row-major
    hist: tuple = ()  # ((t, G), ...) of the last HIST samples, oldest first


@dataclass(frozen=True)
class EstimatorTelemetry:
    """accepted: sample used; gap: the step was longer than dt_max; omega_mes: correction (rad/s)."""

    accepted: bool
    gap: bool = False
    w_acc: float = 0.0
    omega_mes: np.ndarray = field(default_factory=lambda: np.zeros(3))


def init(R0: np.ndarray | None = None, b0: np.ndarray | None = None) -> EstimatorState:
    """Initial state: attitude R0 (identity by default), bias b0 (zero by default)."""
    R = np.eye(3) if R0 is None else np.array(R0, dtype=float)
    require(R.shape == (3, 3) and bool(np.all(np.isfinite(R))), "R0", "must be a finite 3x3 rotation")
    b = np.zeros(3) if b0 is None else np.array(b0, dtype=float)
    return EstimatorState(R_est=R, b_est=b, Omega_est=np.zeros(3))


def init_from_accel(accel: np.ndarray, psi: float = 0.0) -> EstimatorState:
    """Level the estimate from one accelerometer reading (at rest) with heading psi (rad)."""
    a = np.asarray(accel, dtype=float)
    n = float(np.linalg.norm(a))
    require(n > 0.5 * G and bool(np.all(np.isfinite(a))), "accel", f"cannot level from {a!r}")
    d = -a / n  # R^T e3 in body
    roll = math.atan2(d[1], d[2])
    pitch = -math.asin(max(-1.0, min(1.0, d[0])))
    return init(euler_zyx_to_R(roll, pitch, psi))


def correction(
    R_est: np.ndarray, accel: np.ndarray, g: EstimatorGains, R_mocap: np.ndarray | None, acc_trust: float = 1.0
) -> tuple[np.ndarray, float]:
    """omega_mes (rad/s, body) and the gravity weight actually used (Mahony eq. (32) innovation)."""
    w = np.zeros(3)
    n = float(np.linalg.norm(accel))
    w_acc = 0.0
    if g.k_acc > 0.0 and n > 1e-6:
        dev = abs(n / G - 1.0)
        w_acc = g.k_acc * max(0.0, 1.0 - dev / g.acc_gate) * min(max(acc_trust, 0.0), 1.0)
        if w_acc > 0.0:
            v = -np.asarray(accel, dtype=float) / n  # measured R^T e3
            v_hat = R_est[2, :]  # R_est^T e3
            w = w + w_acc * np.cross(v, v_hat)
    if R_mocap is not None and g.k_yaw > 0.0:
        v = R_mocap[0, :]  # R_mocap^T e1
        v_hat = R_est[0, :]
        c = g.k_yaw * np.cross(v, v_hat)
        if not g.mocap_tilt:
            u = R_est[2, :]  # vertical in body
            c = float(c @ u) * u
        else:  # e1 alone leaves the rotation about e1 unobserved: add e3 (R_mocap^T e3)
            c = c + g.k_yaw * np.cross(R_mocap[2, :], R_est[2, :])
        w = w + c
    return w, w_acc


class FastState(NamedTuple):
    """`EstimatorState` in plain floats for the 1 kHz loop: R (9 entries row-major, body ->
    inertial), b (3, rad/s), Omega (3, rad/s), t (s), n_rejected, G (9 entries, gyro-only
    attitude), hist_t / hist_G (times s and G's of the last HIST samples, oldest first)."""

    R: tuple
    b: tuple
    Omega: tuple
    t: float
    n_rejected: int
    G: tuple
    hist_t: tuple
    hist_G: tuple


def to_fast(s: EstimatorState) -> FastState:
    f = lambda a: tuple(float(v) for v in np.asarray(a, dtype=float).reshape(-1))
    return FastState(f(s.R_est), f(s.b_est), f(s.Omega_est), float(s.t), int(s.n_rejected),
                     tuple(float(v) for v in s.G), tuple(float(th) for th, _ in s.hist),
                     tuple(tuple(float(v) for v in Gh) for _, Gh in s.hist))


def from_fast(x: FastState) -> EstimatorState:
    return EstimatorState(R_est=np.array(x.R).reshape(3, 3), b_est=np.array(x.b), Omega_est=np.array(x.Omega),
                          t=x.t, n_rejected=x.n_rejected, G=x.G, hist=tuple(zip(x.hist_t, x.hist_G)))


def step(
    s: EstimatorState,
    sample: ImuSample,
    g: EstimatorGains,
    R_mocap: np.ndarray | None = None,
    acc_trust: float = 1.0,
    t_mocap: float | None = None,
) -> tuple[EstimatorState, EstimatorTelemetry]:
    """Advance the filter to `sample.t` with one IMU sample and, optionally, a mocap attitude
    R_mocap captured at t_mocap (s; None: treat it as current). acc_trust in [0, 1] scales the
    gravity correction (the caller's knowledge that the vehicle is not accelerating).

    The first accepted sample only sets the time (no propagation). Returns the new state and
    telemetry; a rejected sample returns the old state with `n_rejected + 1`. The arithmetic is
    `step_fast`'s (plain floats: numpy's per-call overhead dominates on 3-vectors);
    `step_reference` is the readable form and a test holds the two equal.
    """
    Rm = None if R_mocap is None else tuple(float(v) for v in np.asarray(R_mocap, dtype=float).reshape(-1))
    x, ok, gap, w_acc, w = step_fast(to_fast(s), sample.t, sample.gyro, sample.accel, g, Rm, acc_trust, t_mocap)
    if not ok:
        return replace(s, n_rejected=x.n_rejected), EstimatorTelemetry(accepted=False)
    return from_fast(x), EstimatorTelemetry(accepted=True, gap=gap, w_acc=w_acc, omega_mes=np.array(w))


_Z3 = (0.0, 0.0, 0.0)


def _params(g: EstimatorGains) -> tuple:
    """The gains as the kernel's float tuple (k_acc, acc_gate, k_yaw, mocap_tilt, bias_max, k_I),
    built once per gains object."""
    P = g.__dict__.get("_kernel_params")
    if P is None:
        P = (float(g.k_acc), float(g.acc_gate), float(g.k_yaw), 1.0 if g.mocap_tilt else 0.0,
             float(g.bias_max), float(g.k_I))
        object.__setattr__(g, "_kernel_params", P)  # a cache on the frozen gains, not state
    return P


_I9 = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)


def step_fast(x: FastState, t: float, gyro, accel, g: EstimatorGains, R_mocap: tuple | None = None,
              acc_trust: float = 1.0, t_mocap: float | None = None):
    """`step` on a `FastState`: t s, gyro rad/s and accel m/s^2 (3 floats each, body), R_mocap
    9 entries row-major or None. Returns (state, accepted, gap, w_acc, omega_mes (3 floats)).

    Same arithmetic as `step_reference` (Mahony eq. (32), the exact exponential, the mocap
    latency compensation R_m G(t_m)^T G(t), the gyro-only history) to rounding; the arithmetic
    of one accepted sample is the plain-tuple kernel `_step_k` (numba-compiled when enabled)."""
    gx, gy, gz = gyro
    ax, ay, az = accel
    if not _isfinite(gx + gy + gz + ax + ay + az + t) or (
        R_mocap is not None and not _isfinite(sum(R_mocap))
    ):
        return x._replace(n_rejected=x.n_rejected + 1), False, False, 0.0, _Z3
    R, b, _, t_old, n_rej, G_now, hist_t, hist_G = x
    if not _isfinite(t_old):  # first sample: set the time only
        return (FastState(R, b, (gx - b[0], gy - b[1], gz - b[2]), t, n_rej, G_now, (t,), (G_now,)),
                True, False, 0.0, _Z3)
    dt = t - t_old
    if dt <= 0.0:
        return x._replace(n_rejected=n_rej + 1), False, False, 0.0, _Z3
    gap = dt > g.dt_max
    if gap:
        dt = g.dt_max
    P = _params(g)
    if R_mocap is None or not P[2] > 0.0:
        mode, Rm, G_then = 0, _I9, _I9
    elif t_mocap is not None and t_mocap < t_old and hist_t:  # latency compensation (mocap_now)
        i = _bisect(hist_t, t_mocap + 1e-9) - 1
        mode, Rm, G_then = 2, R_mocap, hist_G[max(i, 0)]
    else:
        mode, Rm, G_then = 1, R_mocap, _I9
    ok, Rn, bn, Gn, w_acc, w = _step_k(R, b, (gx, gy, gz), (ax, ay, az), dt, acc_trust, mode, Rm, G_then, G_now, P)
    if not ok:  # a finite but absurd rate (|w dt|^2 overflows): rejected as non-finite
        return x._replace(n_rejected=n_rej + 1), False, False, 0.0, _Z3
    if len(hist_t) >= HIST:
        hist_t, hist_G = hist_t[1 - HIST:], hist_G[1 - HIST:]
    new = _tnew(FastState, (Rn, bn, (gx - bn[0], gy - bn[1], gz - bn[2]), t, n_rej, Gn, hist_t + (t,), hist_G + (Gn,)))
    return new, True, gap, w_acc, w


def _step_k(R, b, gyro, accel, dt, acc_trust, mode, R_mocap, G_then, G_now, P):
    """One accepted sample over plain tuples (numba can compile it): R 9 entries, b, gyro, accel
    3 floats, dt s, mode 0 (no mocap) | 1 (mocap as it is) | 2 (mocap captured when the
    gyro-only attitude was G_then), P = `_params(g)`. Returns (ok, R, b, G, w_acc, omega_mes)."""
    k_acc, acc_gate, k, mocap_tilt, m, k_I = P
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = R
    bx, by, bz = b
    gx, gy, gz = gyro
    ax, ay, az = accel
    wx = wy = wz = 0.0
    n = _sqrt(ax * ax + ay * ay + az * az)
    w_acc = 0.0
    if k_acc > 0.0 and n > 1e-6:
        w_acc = k_acc * max(0.0, 1.0 - abs(n / G - 1.0) / acc_gate) * min(max(acc_trust, 0.0), 1.0)
        if w_acc > 0.0:
            vx, vy, vz = -ax / n, -ay / n, -az / n  # measured R^T e3
            # v x v_hat, v_hat = R_est^T e3 = row 2
            wx += w_acc * (vy * r22 - vz * r21)
            wy += w_acc * (vz * r20 - vx * r22)
            wz += w_acc * (vx * r21 - vy * r20)
    q00, q01, q02, q10, q11, q12, q20, q21, q22 = G_now
    if mode > 0:
        m00, m01, m02, _, _, _, m20, m21, m22 = R_mocap
        if mode == 2:
            # latency: rows 0 and 2 of R_m' = R_m G(t_m)^T G(t) (mocap_now)
            p00, p01, p02, p10, p11, p12, p20, p21, p22 = G_then
            u0 = p00 * m00 + p01 * m01 + p02 * m02  # G_then row_0(R_m)^T
            u1 = p10 * m00 + p11 * m01 + p12 * m02
            u2 = p20 * m00 + p21 * m01 + p22 * m02
            m00, m01, m02 = (u0 * q00 + u1 * q10 + u2 * q20, u0 * q01 + u1 * q11 + u2 * q21,
                             u0 * q02 + u1 * q12 + u2 * q22)
            u0 = p00 * m20 + p01 * m21 + p02 * m22
            u1 = p10 * m20 + p11 * m21 + p12 * m22
            u2 = p20 * m20 + p21 * m21 + p22 * m22
            m20, m21, m22 = (u0 * q00 + u1 * q10 + u2 * q20, u0 * q01 + u1 * q11 + u2 * q21,
                             u0 * q02 + u1 * q12 + u2 * q22)
        # v = R_mocap^T e1 = row 0, v_hat = R_est^T e1
        cx = k * (m01 * r02 - m02 * r01)
        cy = k * (m02 * r00 - m00 * r02)
        cz = k * (m00 * r01 - m01 * r00)
        if mocap_tilt == 0.0:
            d = cx * r20 + cy * r21 + cz * r22
            cx, cy, cz = d * r20, d * r21, d * r22
        else:  # e1 alone leaves the rotation about e1 unobserved: add e3 (R_mocap^T e3)
            cx += k * (m21 * r22 - m22 * r21)
            cy += k * (m22 * r20 - m20 * r22)
            cz += k * (m20 * r21 - m21 * r20)
        wx += cx
        wy += cy
        wz += cz
    # exact exponential of the corrected rate over dt (Rodrigues, as geol1.so3.exp)
    px, py, pz = (gx - bx + wx) * dt, (gy - by + wy) * dt, (gz - bz + wz) * dt
    th2 = px * px + py * py + pz * pz
    if th2 < 1e-8:
        A = 1.0 - th2 / 6.0 + th2 * th2 / 120.0
        B = 0.5 - th2 / 24.0 + th2 * th2 / 720.0
    elif not th2 < 1e300:
        return False, R, b, G_now, 0.0, (0.0, 0.0, 0.0)
    else:
        th = _sqrt(th2)
        A = _sin(th) / th
        B = (1.0 - _cos(th)) / th2
    e00 = 1.0 - B * (py * py + pz * pz)
    e11 = 1.0 - B * (px * px + pz * pz)
    e22 = 1.0 - B * (px * px + py * py)
    e01 = B * px * py - A * pz
    e10 = B * px * py + A * pz
    e02 = B * px * pz + A * py
    e20 = B * px * pz - A * py
    e12 = B * py * pz - A * px
    e21 = B * py * pz + A * px
    a00 = r00 * e00 + r01 * e10 + r02 * e20
    a01 = r00 * e01 + r01 * e11 + r02 * e21
    a02 = r00 * e02 + r01 * e12 + r02 * e22
    a10 = r10 * e00 + r11 * e10 + r12 * e20
    a11 = r10 * e01 + r11 * e11 + r12 * e21
    a12 = r10 * e02 + r11 * e12 + r12 * e22
    a20 = r20 * e00 + r21 * e10 + r22 * e20
    a21 = r20 * e01 + r21 * e11 + r22 * e21
    a22 = r20 * e02 + r21 * e12 + r22 * e22
    # one Newton step of the polar iteration, R <- R (3 I - R^T R) / 2 (so3.reorthonormalize_fast)
    s00 = 3.0 - (a00 * a00 + a10 * a10 + a20 * a20)
    s11 = 3.0 - (a01 * a01 + a11 * a11 + a21 * a21)
    s22 = 3.0 - (a02 * a02 + a12 * a12 + a22 * a22)
    s01 = -(a00 * a01 + a10 * a11 + a20 * a21)
    s02 = -(a00 * a02 + a10 * a12 + a20 * a22)
    s12 = -(a01 * a02 + a11 * a12 + a21 * a22)
    Rn = (0.5 * (a00 * s00 + a01 * s01 + a02 * s02), 0.5 * (a00 * s01 + a01 * s11 + a02 * s12),
          0.5 * (a00 * s02 + a01 * s12 + a02 * s22),
          0.5 * (a10 * s00 + a11 * s01 + a12 * s02), 0.5 * (a10 * s01 + a11 * s11 + a12 * s12),
          0.5 * (a10 * s02 + a11 * s12 + a12 * s22),
          0.5 * (a20 * s00 + a21 * s01 + a22 * s02), 0.5 * (a20 * s01 + a21 * s11 + a22 * s12),
          0.5 * (a20 * s02 + a21 * s12 + a22 * s22))
    kd = k_I * dt
    bn = (min(max(bx - kd * wx, -m), m), min(max(by - kd * wy, -m), m), min(max(bz - kd * wz, -m), m))
    # gyro-only attitude G <- G exp((gyro - b_old) dt) (so3.exp_entries), for the latency compensation
    ux, uy, uz = (gx - bx) * dt, (gy - by) * dt, (gz - bz) * dt
    t2 = ux * ux + uy * uy + uz * uz
    if t2 < 1e-8:
        A = 1.0 - t2 / 6.0 + t2 * t2 / 120.0
        B = 0.5 - t2 / 24.0 + t2 * t2 / 720.0
    else:
        th = _sqrt(t2)
        A = _sin(th) / th
        B = (1.0 - _cos(th)) / t2
    bxy, bxz, byz = B * ux * uy, B * ux * uz, B * uy * uz
    f00, f01, f02 = 1.0 - B * (uy * uy + uz * uz), bxy - A * uz, bxz + A * uy
    f10, f11, f12 = bxy + A * uz, 1.0 - B * (ux * ux + uz * uz), byz - A * ux
    f20, f21, f22 = bxz - A * uy, byz + A * ux, 1.0 - B * (ux * ux + uy * uy)
    Gn = (q00 * f00 + q01 * f10 + q02 * f20, q00 * f01 + q01 * f11 + q02 * f21, q00 * f02 + q01 * f12 + q02 * f22,
          q10 * f00 + q11 * f10 + q12 * f20, q10 * f01 + q11 * f11 + q12 * f21, q10 * f02 + q11 * f12 + q12 * f22,
          q20 * f00 + q21 * f10 + q22 * f20, q20 * f01 + q21 * f11 + q22 * f21, q20 * f02 + q21 * f12 + q22 * f22)
    return True, Rn, bn, Gn, w_acc, (wx, wy, wz)


def _with_history(core, s, sample, g, R_mocap, acc_trust, t_mocap):
    """Latency compensation of the mocap frame, the core step, then the gyro-only history."""
    R_m = None
    if R_mocap is not None:
        if not math.isfinite(float(np.sum(R_mocap))):
            return replace(s, n_rejected=s.n_rejected + 1), EstimatorTelemetry(accepted=False)
        R_m = mocap_now(R_mocap, t_mocap, s)
    new, tel = core(s, sample, g, R_m, acc_trust)
    if tel.accepted and new.t > s.t and math.isfinite(s.t):
        dt = min(new.t - s.t, g.dt_max)
        b = s.b_est
        gyro = sample.gyro
        E = exp_fast(float(gyro[0] - b[0]) * dt, float(gyro[1] - b[1]) * dt, float(gyro[2] - b[2]) * dt)
        Gn = _m33(s.G, tuple(E.reshape(-1).tolist()))
        hist = s.hist[-(HIST - 1):] + ((new.t, Gn),)
        new = replace(new, G=Gn, hist=hist)
    elif tel.accepted and not math.isfinite(s.t):
        new = replace(new, hist=((new.t, new.G),))
    return new, tel


def step_reference(
    s: EstimatorState,
    sample: ImuSample,
    g: EstimatorGains,
    R_mocap: np.ndarray | None = None,
    acc_trust: float = 1.0,
    t_mocap: float | None = None,
) -> tuple[EstimatorState, EstimatorTelemetry]:
    """Readable numpy form of `step` (the same arithmetic; tests hold `step` to it)."""
    return _with_history(_step_ref, s, sample, g, R_mocap, acc_trust, t_mocap)


def _step_ref(s, sample, g, R_mocap, acc_trust):
    if not sample.is_finite() or (R_mocap is not None and not np.all(np.isfinite(R_mocap))):
        return replace(s, n_rejected=s.n_rejected + 1), EstimatorTelemetry(accepted=False)
    gyro = np.asarray(sample.gyro, dtype=float)
    if not math.isfinite(s.t):
        return replace(s, t=sample.t, Omega_est=gyro - s.b_est), EstimatorTelemetry(accepted=True)
    dt = sample.t - s.t
    if dt <= 0.0:
        return replace(s, n_rejected=s.n_rejected + 1), EstimatorTelemetry(accepted=False)
    gap = dt > g.dt_max
    dt = min(dt, g.dt_max)
    omega_mes, w_acc = correction(s.R_est, sample.accel, g, R_mocap, acc_trust)
    w = (gyro - s.b_est + omega_mes) * dt
    if not float(w @ w) < 1e300:  # a finite but absurd rate: rejected as non-finite (as step_fast)
        return replace(s, n_rejected=s.n_rejected + 1), EstimatorTelemetry(accepted=False)
    R = reorthonormalize_fast(s.R_est @ exp(w))
    b = np.clip(s.b_est - g.k_I * omega_mes * dt, -g.bias_max, g.bias_max)
    new = EstimatorState(R_est=R, b_est=b, Omega_est=gyro - b, t=sample.t, n_rejected=s.n_rejected,
                         G=s.G, hist=s.hist)
    return new, EstimatorTelemetry(accepted=True, gap=gap, w_acc=w_acc, omega_mes=omega_mes)


# --- optional numba compilation of the kernel (the onboard's 1 kHz path) ----------------------

_step_k_py = _step_k
_jit_state: dict = {}


def enable_jit() -> bool:
    """Compile `_step_k` with numba (`geol1.jit`: bit-identical results, a test holds them equal;
    GEOL1_JIT=0 keeps the Python kernel). Idempotent; returns whether the compiled kernel is in
    use."""
    global _step_k
    if "on" in _jit_state:
        return _jit_state["on"]
    _jit_state["on"] = False
    if not jit.wanted():
        return False
    from numba import types as nt

    f8, U = nt.float64, nt.UniTuple
    sig = (U(f8, 9), U(f8, 3), U(f8, 3), U(f8, 3), f8, f8, nt.int64, U(f8, 9), U(f8, 9), U(f8, 9), U(f8, 6))
    kj = jit.compile_kernel(_step_k_py, sig)
    if kj is None:
        return False
    _step_k = jit.tolerant(kj)
    _jit_state["on"] = True
    return True


__all__ = [
    "EstimatorGains",
    "EstimatorState",
    "EstimatorTelemetry",
    "FastState",
    "correction",
    "enable_jit",
    "from_fast",
    "init",
    "init_from_accel",
    "step",
    "step_fast",
    "step_reference",
    "to_fast",
]
