"""The 125 Hz ground position tick, unrolled in plain Python floats (no numpy in the hot path).

Same law and discretisation as `position.position_step` (eq:ex, eq:ev, eq:thrust_vector, the
position L1 with its exact first-order-hold estimator update, the radial projection, and the
feed-forward R_d, Omega_d, dOmega_d of geol1.desired, eq:b3d); see `position`'s docstring for the
equations and the reasons. numpy's per-call overhead dominates on 3-vectors (STYLE.md): the
readable tick costs ~150 us here, this one ~15 us. `tests/ground/test_position_fast.py` holds
the two equal to 1e-12 over random inputs, the attitude step, L1 off, and rejected inputs.

Flat layouts (vectors are 3 floats, rotations 9 floats row-major):
  state   x = (v_hat 3, sigma_hat 3, sigma_f 3, v_prev 3, F_prev 3, primed)   (16 entries)
  ref     trajectories.RefEntries (x_d, v_d, a_d, j_d, s_d, psi, psi_dot, psi_ddot, R_step)
  output  `FastOutput` (setpoint + telemetry, the fields of ThrustSetpoint and PositionTelemetry)

Bad input (any non-finite measurement or reference entry) and a non-finite or non-positive dt
take the readable path itself (`position.position_step`), so every rejection rule and reason
string is the readable law's by construction.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from geol1.ground import position as _pos
from geol1.ground.position import (
    PositionGains,
    PositionMeas,
    PositionState,
    PositionTelemetry,
    ThrustSetpoint,
)
from geol1.ground.trajectories import PositionRef, RefEntries

from geol1.desired import CROSS_EPS, F_EPS
from geol1.vehicle import Vehicle

_isfinite = math.isfinite
_sqrt = math.sqrt

__all__ = [
    "PositionCompiled",
    "FastOutput",
    "compile_gains",
    "state_from",
    "state_to",
    "ref_to",
    "step",
    "position_step_fast",
    "desired_entries",
]


@dataclass(frozen=True)
class PositionCompiled:
    """Everything the tick needs, precomputed once: gains, vehicle mass and g, and the exact
    per-axis FOH discretisation (Ad 3x3, B0 3x2, first column of B1) for one dt (s)."""

    gains: PositionGains
    vehicle: Vehicle
    m: float
    g: float
    k_x: float
    k_v: float
    l1: bool
    a: float
    sigma_max: float
    dt: float
    Ad: tuple
    B0: tuple
    B1: tuple


def _foh(g: PositionGains, dt: float) -> tuple[tuple, tuple, tuple]:
    Ad, B0, B1 = _pos._foh_matrices(float(g.k_sp), float(g.Gamma), float(g.a), float(dt))
    return (tuple(float(v) for v in Ad.reshape(9)), tuple(float(v) for v in B0.reshape(6)),
            tuple(float(v) for v in B1[:, 0]))


def compile_gains(g: PositionGains, vehicle: Vehicle, dt: float) -> PositionCompiled:
    """Precompute the tick's constants for the tick interval dt (s, > 0)."""
    if not (math.isfinite(dt) and dt > 0.0):
        raise ValueError(f"dt must be a positive finite number of seconds, got {dt!r}")
    Ad, B0, B1 = _foh(g, dt)
    return PositionCompiled(
        gains=g, vehicle=vehicle, m=float(vehicle.m), g=float(vehicle.g), k_x=float(g.k_x),
        k_v=float(g.k_v), l1=bool(g.l1), a=float(g.a), sigma_max=float(g.sigma_max), dt=float(dt),
        Ad=Ad, B0=B0, B1=B1,
    )


class FastOutput(NamedTuple):
    """Setpoint (F N, F_dot N/s, F_ddot N/s^2, psi rad and rates, R_d 9 entries row-major,
    Omega_d rad/s, dOmega_d rad/s^2) and telemetry (e_x m, e_v m/s, v_tilde m/s, sigma_hat and
    sigma_f m/s^2, f_d N, valid, reason) as float tuples: the fields of position's
    ThrustSetpoint and PositionTelemetry."""

    F: tuple
    F_dot: tuple
    F_ddot: tuple
    psi: float
    psi_dot: float
    psi_ddot: float
    R_d: tuple
    Omega_d: tuple
    dOmega_d: tuple
    e_x: tuple
    e_v: tuple
    v_tilde: tuple
    sigma_hat: tuple
    sigma_f: tuple
    f_d: float
    valid: bool = True
    reason: str = ""


def _t3(a) -> tuple:
    return (float(a[0]), float(a[1]), float(a[2]))


def state_from(s: PositionState) -> tuple:
    """PositionState -> the flat 16-entry state."""
    return (*_t3(s.v_hat), *_t3(s.sigma_hat), *_t3(s.sigma_f), *_t3(s.v_prev), *_t3(s.F_prev),
            bool(s.primed))


def state_to(x: tuple) -> PositionState:
    """The flat state -> PositionState."""
    return PositionState(v_hat=np.array(x[0:3]), sigma_hat=np.array(x[3:6]), sigma_f=np.array(x[6:9]),
                         v_prev=np.array(x[9:12]), F_prev=np.array(x[12:15]), primed=bool(x[15]))


def ref_to(r: RefEntries) -> PositionRef:
    """RefEntries -> PositionRef (for the readable fallback and tests)."""
    return PositionRef(
        x_d=np.array(r.x_d), v_d=np.array(r.v_d), a_d=np.array(r.a_d), j_d=np.array(r.j_d),
        s_d=np.array(r.s_d), psi=r.psi, psi_dot=r.psi_dot, psi_ddot=r.psi_ddot,
        R_step=None if r.R_step is None else np.array(r.R_step).reshape(3, 3),
    )


def _from_readable(s: PositionState, sp: ThrustSetpoint, tel: PositionTelemetry) -> tuple[tuple, FastOutput]:
    return state_from(s), FastOutput(
        _t3(sp.F), _t3(sp.F_dot), _t3(sp.F_ddot), float(sp.psi), float(sp.psi_dot), float(sp.psi_ddot),
        tuple(float(v) for v in np.asarray(sp.R_d).reshape(9)), _t3(sp.Omega_d), _t3(sp.dOmega_d),
        _t3(tel.e_x), _t3(tel.e_v), _t3(tel.v_tilde), _t3(tel.sigma_hat), _t3(tel.sigma_f),
        float(tel.f_d), bool(tel.valid), str(tel.reason),
    )


# --- desired attitude and its derivatives (geol1.desired.desired_attitude_fast, unrolled) ------


def desired_entries(F: tuple, Fd: tuple, Fdd: tuple, psi: float, psi_dot: float, psi_ddot: float
                    ) -> tuple[tuple, tuple, tuple]:
    """`geol1.desired.desired_attitude` for one vehicle with *finite* inputs, in floats:
    (R_d 9 entries row-major, Omega_d 3, dOmega_d 3). Same construction and degenerate cases
    (|F| < F_EPS: level b3; b3 parallel to the heading: b2ref); tests compare the two."""
    # b3 = -F/|F| (eq:b3d) and its two derivatives (desired._unit_d2)
    u0, u1, u2 = -F[0], -F[1], -F[2]
    r = _sqrt(u0 * u0 + u1 * u1 + u2 * u2)
    if not r >= F_EPS:
        b30, b31, b32 = 0.0, 0.0, 1.0
        d30 = d31 = d32 = e30 = e31 = e32 = 0.0
    else:
        v0, v1, v2 = -Fd[0], -Fd[1], -Fd[2]
        w0, w1, w2 = -Fdd[0], -Fdd[1], -Fdd[2]
        uud = u0 * v0 + u1 * v1 + u2 * v2
        ir = 1.0 / r
        ir3 = ir * ir * ir
        c1 = uud * ir3
        c2 = (v0 * v0 + v1 * v1 + v2 * v2 + u0 * w0 + u1 * w1 + u2 * w2) * ir3 - 3.0 * uud * uud * ir3 * ir * ir
        b30, b31, b32 = u0 * ir, u1 * ir, u2 * ir
        d30, d31, d32 = v0 * ir - u0 * c1, v1 * ir - u1 * c1, v2 * ir - u2 * c1
        e30 = w0 * ir - 2.0 * v0 * c1 - u0 * c2
        e31 = w1 * ir - 2.0 * v1 * c1 - u1 * c2
        e32 = w2 * ir - 2.0 * v2 * c1 - u2 * c2
    # heading reference b1r = [c, s, 0], b1p = d b1r / d psi = [-s, c, 0]
    c, s = math.cos(psi), math.sin(psi)
    pd2 = psi_dot * psi_dot
    q0, q1 = -psi_dot * s, psi_dot * c  # b1r_dot (z = 0)
    h0, h1 = -psi_ddot * s - pd2 * c, psi_ddot * c - pd2 * s  # b1r_ddot (z = 0)
    # C = b3 x b1r and derivatives (second factor has z = 0)
    C0, C1, C2 = -b32 * s, b32 * c, b30 * s - b31 * c
    D0 = -d32 * s - b32 * q1
    D1 = d32 * c + b32 * q0
    D2 = (d30 * s - d31 * c) + (b30 * q1 - b31 * q0)
    E0 = -e32 * s + 2.0 * (-d32 * q1) + (-b32 * h1)
    E1 = e32 * c + 2.0 * (d32 * q0) + b32 * h0
    E2 = (e30 * s - e31 * c) + 2.0 * (d30 * q1 - d31 * q0) + (b30 * h1 - b31 * h0)
    rc = _sqrt(C0 * C0 + C1 * C1 + C2 * C2)
    if not rc >= CROSS_EPS:
        # b3 parallel to b1r: b1 = (b1p x b3)/|.|, b2 = b3 x b1, zero rates (documented in desired)
        a0, a1, a2 = c * b32, s * b32, -s * b31 - c * b30
        n = _sqrt(a0 * a0 + a1 * a1 + a2 * a2)
        b10, b11, b12 = a0 / n, a1 / n, a2 / n
        b20, b21, b22 = b31 * b12 - b32 * b11, b32 * b10 - b30 * b12, b30 * b11 - b31 * b10
        R_d = (b10, b20, b30, b11, b21, b31, b12, b22, b32)
        return R_d, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
    ir = 1.0 / rc
    ir3 = ir * ir * ir
    uud = C0 * D0 + C1 * D1 + C2 * D2
    c1 = uud * ir3
    c2 = (D0 * D0 + D1 * D1 + D2 * D2 + C0 * E0 + C1 * E1 + C2 * E2) * ir3 - 3.0 * uud * uud * ir3 * ir * ir
    b20, b21, b22 = C0 * ir, C1 * ir, C2 * ir
    d20, d21, d22 = D0 * ir - C0 * c1, D1 * ir - C1 * c1, D2 * ir - C2 * c1
    e20 = E0 * ir - 2.0 * D0 * c1 - C0 * c2
    e21 = E1 * ir - 2.0 * D1 * c1 - C1 * c2
    e22 = E2 * ir - 2.0 * D2 * c1 - C2 * c2
    # b1 = b2 x b3 and derivatives
    b10, b11, b12 = b21 * b32 - b22 * b31, b22 * b30 - b20 * b32, b20 * b31 - b21 * b30
    d10 = (d21 * b32 - d22 * b31) + (b21 * d32 - b22 * d31)
    d11 = (d22 * b30 - d20 * b32) + (b22 * d30 - b20 * d32)
    d12 = (d20 * b31 - d21 * b30) + (b20 * d31 - b21 * d30)
    e10 = (e21 * b32 - e22 * b31) + 2.0 * (d21 * d32 - d22 * d31) + (b21 * e32 - b22 * e31)
    e11 = (e22 * b30 - e20 * b32) + 2.0 * (d22 * d30 - d20 * d32) + (b22 * e30 - b20 * e32)
    e12 = (e20 * b31 - e21 * b30) + 2.0 * (d20 * d31 - d21 * d30) + (b20 * e31 - b21 * e30)
    # Omega_d^ = skew(R_d^T R_d_dot) with W_ij = b_i . b_j_dot; dOmega_d^ = skew(R_d^T R_d_ddot)
    # (the symmetric W^2 term of desired_attitude has no skew part)
    W21 = b30 * d20 + b31 * d21 + b32 * d22
    W12 = b20 * d30 + b21 * d31 + b22 * d32
    W02 = b10 * d30 + b11 * d31 + b12 * d32
    W20 = b30 * d10 + b31 * d11 + b32 * d12
    W10 = b20 * d10 + b21 * d11 + b22 * d12
    W01 = b10 * d20 + b11 * d21 + b12 * d22
    A21 = b30 * e20 + b31 * e21 + b32 * e22
    A12 = b20 * e30 + b21 * e31 + b22 * e32
    A02 = b10 * e30 + b11 * e31 + b12 * e32
    A20 = b30 * e10 + b31 * e11 + b32 * e12
    A10 = b20 * e10 + b21 * e11 + b22 * e12
    A01 = b10 * e20 + b11 * e21 + b12 * e22
    R_d = (b10, b20, b30, b11, b21, b31, b12, b22, b32)
    Om = (0.5 * (W21 - W12), 0.5 * (W02 - W20), 0.5 * (W10 - W01))
    dOm = (0.5 * (A21 - A12), 0.5 * (A02 - A20), 0.5 * (A10 - A01))
    return R_d, Om, dOm


# --- the tick --------------------------------------------------------------------------------


def _finite(xm, vm, r: RefEntries) -> bool:
    tot = xm[0] + xm[1] + xm[2] + vm[0] + vm[1] + vm[2] + r.psi + r.psi_dot + r.psi_ddot
    for q in (r.x_d, r.v_d, r.a_d, r.j_d, r.s_d):
        tot += q[0] + q[1] + q[2]
    if r.R_step is not None:
        tot += sum(r.R_step)
    return _isfinite(tot)  # a finite sum means every term is finite (as position._check_inputs)


def _clip(a0: float, a1: float, a2: float, lim: float) -> tuple:
    """projection.clip_to_ball for one 3-vector (non-finite, or a norm that overflows: zero)."""
    if not (_isfinite(a0) and _isfinite(a1) and _isfinite(a2)):
        return (0.0, 0.0, 0.0)
    n = _sqrt(a0 * a0 + a1 * a1 + a2 * a2)
    if n > lim:
        k = lim / n
        return (a0 * k, a1 * k, a2 * k)
    return (a0, a1, a2)


def step(x: tuple, xm, vm, ref: RefEntries, c: PositionCompiled, dt: float) -> tuple[tuple, FastOutput]:
    """One discrete tick: (x_next, output), the float twin of `position.position_step`.

    x: the flat state; xm m, vm m/s: measured position and velocity (3 floats each, inertial);
    ref: the trajectory's RefEntries at this tick; dt s since the previous tick."""
    if not (_finite(xm, vm, ref) and _isfinite(dt) and dt > 0.0):
        s, sp, tel = _pos.position_step(state_to(x), PositionMeas(np.array(xm, dtype=float), np.array(vm, dtype=float)),
                                        ref_to(ref), c.gains, c.vehicle, dt)
        return _from_readable(s, sp, tel)
    (vh0, vh1, vh2, sh0, sh1, sh2, sf0, sf1, sf2, vp0, vp1, vp2, Fp0, Fp1, Fp2, primed) = x
    v0, v1, v2 = float(vm[0]), float(vm[1]), float(vm[2])
    m, grav, a = c.m, c.g, c.a
    if c.l1:
        if primed:
            # exact FOH update of z = [v_hat, sigma_hat, sigma_f] per axis (position._advance)
            if dt == c.dt:
                Ad, B0, B1 = c.Ad, c.B0, c.B1
            else:
                Ad, B0, B1 = _foh(c.gains, dt)
            A00, A01, A02, A10, A11, A12, A20, A21, A22 = Ad
            P00, P01, P10, P11, P20, P21 = B0
            Q0, Q1, Q2 = B1
            acc0, acc1, acc2 = Fp0 / m, Fp1 / m, grav + Fp2 / m  # g e3 + F_prev / m (ZOH)
            g0, g1, g2 = (v0 - vp0) / dt, (v1 - vp1) / dt, (v2 - vp2) / dt  # FOH slope
            nv0 = A00 * vh0 + A01 * sh0 + A02 * sf0 + P00 * vp0 + P01 * acc0 + Q0 * g0
            nv1 = A00 * vh1 + A01 * sh1 + A02 * sf1 + P00 * vp1 + P01 * acc1 + Q0 * g1
            nv2 = A00 * vh2 + A01 * sh2 + A02 * sf2 + P00 * vp2 + P01 * acc2 + Q0 * g2
            ns0 = A10 * vh0 + A11 * sh0 + A12 * sf0 + P10 * vp0 + P11 * acc0 + Q1 * g0
            ns1 = A10 * vh1 + A11 * sh1 + A12 * sf1 + P10 * vp1 + P11 * acc1 + Q1 * g1
            ns2 = A10 * vh2 + A11 * sh2 + A12 * sf2 + P10 * vp2 + P11 * acc2 + Q1 * g2
            nf0 = A20 * vh0 + A21 * sh0 + A22 * sf0 + P20 * vp0 + P21 * acc0 + Q2 * g0
            nf1 = A20 * vh1 + A21 * sh1 + A22 * sf1 + P20 * vp1 + P21 * acc1 + Q2 * g1
            nf2 = A20 * vh2 + A21 * sh2 + A22 * sf2 + P20 * vp2 + P21 * acc2 + Q2 * g2
            vh0, vh1, vh2 = nv0, nv1, nv2
            # the discrete projection (projection.clip_to_ball; non-finite -> zero vector)
            sh0, sh1, sh2 = _clip(ns0, ns1, ns2, c.sigma_max)
            sf0, sf1, sf2 = _clip(nf0, nf1, nf2, c.sigma_max)
        else:  # (re-)prime: the predictor restarts at the measurement
            vh0, vh1, vh2 = v0, v1, v2
        ls0, ls1, ls2 = sf0, sf1, sf2
        sd0, sd1, sd2 = a * (sh0 - sf0), a * (sh1 - sf1), a * (sh2 - sf2)  # sigma_f_dot (exact)
    else:
        ls0 = ls1 = ls2 = sd0 = sd1 = sd2 = 0.0
    # the law (position._law): eq:ex, eq:ev, eq:thrust_vector + the position-L1 term
    kx, kv = c.k_x, c.k_v
    xd, vd = ref.x_d, ref.v_d
    ex0, ex1, ex2 = float(xm[0]) - xd[0], float(xm[1]) - xd[1], float(xm[2]) - xd[2]
    ev0, ev1, ev2 = v0 - vd[0], v1 - vd[1], v2 - vd[2]
    if ref.R_step is not None:
        Rt = ref.R_step
        mg = m * grav
        F = (-mg * Rt[2], -mg * Rt[5], -mg * Rt[8])
        Fd = Fdd = (0.0, 0.0, 0.0)
    else:
        ad, jd, snd = ref.a_d, ref.j_d, ref.s_d
        F = (-kx * ex0 - kv * ev0 + m * ad[0] - m * ls0,
             -kx * ex1 - kv * ev1 + m * ad[1] - m * ls1,
             -kx * ex2 - kv * ev2 - m * grav + m * ad[2] - m * ls2)
        # model-based error derivatives (position's docstring)
        q0, q1, q2 = -(kx * ex0 + kv * ev0) / m, -(kx * ex1 + kv * ev1) / m, -(kx * ex2 + kv * ev2) / m
        r0, r1, r2 = -(kx * ev0 + kv * q0) / m, -(kx * ev1 + kv * q1) / m, -(kx * ev2 + kv * q2) / m
        Fd = (-kx * ev0 - kv * q0 + m * jd[0] - m * sd0,
              -kx * ev1 - kv * q1 + m * jd[1] - m * sd1,
              -kx * ev2 - kv * q2 + m * jd[2] - m * sd2)
        Fdd = (-kx * q0 - kv * r0 + m * snd[0] - m * (-a * sd0),
               -kx * q1 - kv * r1 + m * snd[1] - m * (-a * sd1),
               -kx * q2 - kv * r2 + m * snd[2] - m * (-a * sd2))
    psi, psi_dot, psi_ddot = float(ref.psi), float(ref.psi_dot), float(ref.psi_ddot)
    R_d, Om, dOm = desired_entries(F, Fd, Fdd, psi, psi_dot, psi_ddot)
    out = FastOutput(
        F, Fd, Fdd, psi, psi_dot, psi_ddot, R_d, Om, dOm, (ex0, ex1, ex2), (ev0, ev1, ev2),
        (vh0 - v0, vh1 - v1, vh2 - v2), (sh0, sh1, sh2), (sf0, sf1, sf2),
        _sqrt(F[0] * F[0] + F[1] * F[1] + F[2] * F[2]),
    )
    if not c.l1:
        return x, out
    return (vh0, vh1, vh2, sh0, sh1, sh2, sf0, sf1, sf2, v0, v1, v2, F[0], F[1], F[2], True), out


def position_step_fast(
    s: PositionState, meas: PositionMeas, ref: PositionRef, g: PositionGains, vehicle: Vehicle, dt: float,
) -> tuple[PositionState, ThrustSetpoint, PositionTelemetry]:
    """`position.position_step`'s signature and result types over the float tick (for callers
    holding the dataclasses; a hot loop keeps the flat state and calls `step`)."""
    r = RefEntries(_t3(ref.x_d), _t3(ref.v_d), _t3(ref.a_d), _t3(ref.j_d), _t3(ref.s_d), float(ref.psi),
                   float(ref.psi_dot), float(ref.psi_ddot),
                   None if ref.R_step is None else tuple(float(v) for v in np.asarray(ref.R_step).reshape(9)))
    x, o = step(state_from(s), _t3(meas.x), _t3(meas.v), r, compile_gains(g, vehicle, dt), dt)
    sp = ThrustSetpoint(np.array(o.F), np.array(o.F_dot), np.array(o.F_ddot), o.psi, o.psi_dot, o.psi_ddot,
                        np.array(o.R_d).reshape(3, 3), np.array(o.Omega_d), np.array(o.dOmega_d))
    tel = PositionTelemetry(np.array(o.e_x), np.array(o.e_v), np.array(o.v_tilde), np.array(o.sigma_hat),
                            np.array(o.sigma_f), o.f_d, o.valid, o.reason)
    return state_to(x), sp, tel
