"""The 1 kHz onboard L1 tick, unrolled in plain Python floats (no numpy in the hot path).

Same law and discretisation as `l1.step` with `scheme = "implicit"` (the default; see `l1`'s
docstring for the equations and the reasons), plus the shared mixer `geol1.vehicle.mix_fast`.
numpy's per-call overhead dominates on 3-vectors (np.cross ~20 us here, an unrolled 3x3 product
<1 us), so the tick works on flat tuples: a rotation is 9 floats row-major, a vector 3 floats.
`compile_gains` precomputes J, J^-1, (J + dt k_Omega_tilde I)^-1, dt Gamma, alpha once into a
frozen `L1Compiled`; `tests/onboard/test_attitude_l1_fast.py` proves `step` equals `l1.step` to 1e-9.

State `FastState` = (R_hat 9, Omega_hat 3, theta_hat 3, theta_f 3) as one flat tuple of 18 floats.

Bad input: any non-finite entry in R, Omega, R_d, Omega_d, dOmega_d -> the state is returned
unchanged, M = (0, 0, 0) and ok = False (the caller must not mix or must command a safe output;
`tick` returns rotor thrusts None in that case). Same policy as `l1.step`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from geol1 import jit
from geol1.onboard.attitude.l1 import L1Gains, L1State, lowpass_alpha
from geol1.vehicle import Vehicle, mix_fast

_isfinite = math.isfinite
_sqrt = math.sqrt
_sin = math.sin
_cos = math.cos


@dataclass(frozen=True)
class L1Compiled:
    """Everything the tick needs, precomputed once (floats and flat tuples)."""

    J: tuple
    Ji: tuple
    A0i: tuple  # (J + dt k_Omega_tilde I)^-1, for the clipped-theta branch
    k_R_hat: float
    k_R_tilde: float
    k_Om: float
    c: float
    dt: float
    hk: float  # dt k_Omega_tilde
    hG: float  # dt Gamma
    h2G: float  # dt^2 Gamma
    theta_max: float
    alpha: float  # 1 - exp(-a dt)
    a: float  # C(s) pole (rad/s), for deriv
    Gamma: float
    eps: float
    K: tuple = ()  # (J, Ji, A0i, k_R_hat, k_R_tilde, k_Om, c, dt, hk, hG, h2G, theta_max, alpha): the kernels' view


def _flat(A) -> tuple:
    return tuple(float(v) for v in np.asarray(A, dtype=float).reshape(-1))


def compile_gains(g: L1Gains, J: np.ndarray, dt: float = 1e-3, *, for_deriv: bool = False) -> L1Compiled:
    """Precompute the tick's constants; only the default `implicit` scheme has a fast `step`
    (`deriv`, the continuous semantics, does not depend on the scheme: pass for_deriv=True)."""
    if g.scheme != "implicit" and not for_deriv:
        raise ValueError(f"l1_fast implements scheme='implicit' only, got {g.scheme!r}")
    if not (math.isfinite(dt) and dt > 0.0):
        raise ValueError(f"dt must be a positive finite number, got {dt!r}")
    J = np.asarray(J, dtype=float)
    c = L1Compiled(
        J=_flat(J), Ji=_flat(np.linalg.inv(J)),
        A0i=_flat(np.linalg.inv(J + dt * g.k_Omega_tilde * np.eye(3))),
        k_R_hat=float(g.k_R_hat), k_R_tilde=float(g.k_R_tilde), k_Om=float(g.k_Omega_tilde),
        c=float(g.c), dt=float(dt), hk=float(dt * g.k_Omega_tilde), hG=float(dt * g.Gamma),
        h2G=float(dt * dt * g.Gamma), theta_max=float(g.theta_max), alpha=float(lowpass_alpha(g.a, dt)),
        a=float(g.a), Gamma=float(g.Gamma), eps=float(g.eps),
    )
    K = (c.J, c.Ji, c.A0i, c.k_R_hat, c.k_R_tilde, c.k_Om, c.c, c.dt, c.hk, c.hG, c.h2G, c.theta_max, c.alpha)
    return replace(c, K=K)


def state_from(s: L1State) -> tuple:
    """L1State (unbatched) -> flat 18-float FastState."""
    return _flat(s.R_hat) + _flat(s.Omega_hat) + _flat(s.theta_hat) + _flat(s.theta_f)


def state_to(x: tuple) -> L1State:
    a = np.array(x, dtype=float)
    return L1State(a[:9].reshape(3, 3), a[9:12], a[12:15], a[15:18])


def _all_finite(*seqs) -> bool:
    tot = 0.0
    for q in seqs:
        for v in q:
            tot += v * 0.0  # nan for nan/inf, 0 otherwise (no overflow)
    return tot == 0.0


def _core(x: tuple, R, Omega, R_d, Omega_d, dOmega_d, c: L1Compiled):
    """The law at one instant: M and the quantities the state update needs (inputs finite)."""
    return _core_k(x, R, Omega, R_d, Omega_d, dOmega_d, c.K)


def _core_k(x: tuple, R, Omega, R_d, Omega_d, dOmega_d, K: tuple):
    """`_core` over the constants tuple `L1Compiled.K` (a plain-tuple kernel: numba can compile it)."""
    (h00, h01, h02, h10, h11, h12, h20, h21, h22, wh0, wh1, wh2,
     th0, th1, th2, tf0, tf1, tf2) = x
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = R
    d00, d01, d02, d10, d11, d12, d20, d21, d22 = R_d
    w0, w1, w2 = Omega
    od0, od1, od2 = Omega_d
    ad0, ad1, ad2 = dOmega_d
    J, Ji, _, kRh, kRt, kOm, cc = K[0], K[1], K[2], K[3], K[4], K[5], K[6]
    J00, J01, J02, J10, J11, J12, J20, J21, J22 = J
    I00, I01, I02, I10, I11, I12, I20, I21, I22 = Ji

    # E = R_d^T R -> e_R (eq:eRdef);  R^T R_d = E^T
    E01 = d00 * r01 + d10 * r11 + d20 * r21
    E02 = d00 * r02 + d10 * r12 + d20 * r22
    E10 = d01 * r00 + d11 * r10 + d21 * r20
    E12 = d01 * r02 + d11 * r12 + d21 * r22
    E20 = d02 * r00 + d12 * r10 + d22 * r20
    E21 = d02 * r01 + d12 * r11 + d22 * r21
    E00 = d00 * r00 + d10 * r10 + d20 * r20
    E11 = d01 * r01 + d11 * r11 + d21 * r21
    E22 = d02 * r02 + d12 * r12 + d22 * r22
    # w_d = R^T R_d Omega_d = E^T Omega_d, dw_d = E^T dOmega_d
    wd0 = E00 * od0 + E10 * od1 + E20 * od2
    wd1 = E01 * od0 + E11 * od1 + E21 * od2
    wd2 = E02 * od0 + E12 * od1 + E22 * od2
    ed0 = w0 - wd0  # eq:eOmdef
    ed1 = w1 - wd1
    ed2 = w2 - wd2
    dwd0 = E00 * ad0 + E10 * ad1 + E20 * ad2
    dwd1 = E01 * ad0 + E11 * ad1 + E21 * ad2
    dwd2 = E02 * ad0 + E12 * ad1 + E22 * ad2

    # Eh = R_d^T R_hat -> e_R_hat (eq:eRhat); w_d_hat = Eh^T Omega_d
    F00 = d00 * h00 + d10 * h10 + d20 * h20
    F01 = d00 * h01 + d10 * h11 + d20 * h21
    F02 = d00 * h02 + d10 * h12 + d20 * h22
    F10 = d01 * h00 + d11 * h10 + d21 * h20
    F11 = d01 * h01 + d11 * h11 + d21 * h21
    F12 = d01 * h02 + d11 * h12 + d21 * h22
    F20 = d02 * h00 + d12 * h10 + d22 * h20
    F21 = d02 * h01 + d12 * h11 + d22 * h21
    F22 = d02 * h02 + d12 * h12 + d22 * h22
    erh0 = 0.5 * (F21 - F12)
    erh1 = 0.5 * (F02 - F20)
    erh2 = 0.5 * (F10 - F01)
    whd0 = F00 * od0 + F10 * od1 + F20 * od2
    whd1 = F01 * od0 + F11 * od1 + F21 * od2
    whd2 = F02 * od0 + F12 * od1 + F22 * od2
    dwhd0 = F00 * ad0 + F10 * ad1 + F20 * ad2
    dwhd1 = F01 * ad0 + F11 * ad1 + F21 * ad2
    dwhd2 = F02 * ad0 + F12 * ad1 + F22 * ad2
    eoh0 = wh0 - whd0  # eq:eOmhat
    eoh1 = wh1 - whd1
    eoh2 = wh2 - whd2

    # Q = R_hat^T R; e_R_tilde (eq:eRtilde) = (Q^T - Q)^vee / 2; e_Omega_tilde = Omega_hat - Q Omega
    Q00 = h00 * r00 + h10 * r10 + h20 * r20
    Q01 = h00 * r01 + h10 * r11 + h20 * r21
    Q02 = h00 * r02 + h10 * r12 + h20 * r22
    Q10 = h01 * r00 + h11 * r10 + h21 * r20
    Q11 = h01 * r01 + h11 * r11 + h21 * r21
    Q12 = h01 * r02 + h11 * r12 + h21 * r22
    Q20 = h02 * r00 + h12 * r10 + h22 * r20
    Q21 = h02 * r01 + h12 * r11 + h22 * r21
    Q22 = h02 * r02 + h12 * r12 + h22 * r22
    ert0 = 0.5 * (Q12 - Q21)
    ert1 = 0.5 * (Q20 - Q02)
    ert2 = 0.5 * (Q01 - Q10)
    qw0 = Q00 * w0 + Q01 * w1 + Q02 * w2
    qw1 = Q10 * w0 + Q11 * w1 + Q12 * w2
    qw2 = Q20 * w0 + Q21 * w1 + Q22 * w2
    eot0 = wh0 - qw0  # eq:eOmtilde
    eot1 = wh1 - qw1
    eot2 = wh2 - qw2

    # P = J Q J^-1 Q^T (eq:Rho_def): A = J Q, B = A J^-1, P = B Q^T
    A00 = J00 * Q00 + J01 * Q10 + J02 * Q20
    A01 = J00 * Q01 + J01 * Q11 + J02 * Q21
    A02 = J00 * Q02 + J01 * Q12 + J02 * Q22
    A10 = J10 * Q00 + J11 * Q10 + J12 * Q20
    A11 = J10 * Q01 + J11 * Q11 + J12 * Q21
    A12 = J10 * Q02 + J11 * Q12 + J12 * Q22
    A20 = J20 * Q00 + J21 * Q10 + J22 * Q20
    A21 = J20 * Q01 + J21 * Q11 + J22 * Q21
    A22 = J20 * Q02 + J21 * Q12 + J22 * Q22
    B00 = A00 * I00 + A01 * I10 + A02 * I20
    B01 = A00 * I01 + A01 * I11 + A02 * I21
    B02 = A00 * I02 + A01 * I12 + A02 * I22
    B10 = A10 * I00 + A11 * I10 + A12 * I20
    B11 = A10 * I01 + A11 * I11 + A12 * I21
    B12 = A10 * I02 + A11 * I12 + A12 * I22
    B20 = A20 * I00 + A21 * I10 + A22 * I20
    B21 = A20 * I01 + A21 * I11 + A22 * I21
    B22 = A20 * I02 + A21 * I12 + A22 * I22
    P00 = B00 * Q00 + B01 * Q01 + B02 * Q02
    P01 = B00 * Q10 + B01 * Q11 + B02 * Q12
    P02 = B00 * Q20 + B01 * Q21 + B02 * Q22
    P10 = B10 * Q00 + B11 * Q01 + B12 * Q02
    P11 = B10 * Q10 + B11 * Q11 + B12 * Q12
    P12 = B10 * Q20 + B11 * Q21 + B12 * Q22
    P20 = B20 * Q00 + B21 * Q01 + B22 * Q02
    P21 = B20 * Q10 + B21 * Q11 + B22 * Q12
    P22 = B20 * Q20 + B21 * Q21 + B22 * Q22

    # mu_hat_1 (hatmu1)
    mh0 = -kRh * erh0 - kOm * eoh0
    mh1 = -kRh * erh1 - kOm * eoh1
    mh2 = -kRh * erh2 - kOm * eoh2
    # mu_1 = J Q^T J^-1 v (mu1), v = mu_hat_1 - theta_f + k_R_tilde e_R~ + k_Omega_tilde e_Om~
    v0 = mh0 - tf0 + kRt * ert0 + kOm * eot0
    v1 = mh1 - tf1 + kRt * ert1 + kOm * eot1
    v2 = mh2 - tf2 + kRt * ert2 + kOm * eot2
    u0 = I00 * v0 + I01 * v1 + I02 * v2
    u1 = I10 * v0 + I11 * v1 + I12 * v2
    u2 = I20 * v0 + I21 * v1 + I22 * v2
    # mu_2 = J Q^T (e_Om~ x (Q e_Omega)); add to u (both are then mapped by J Q^T)
    qe0 = Q00 * ed0 + Q01 * ed1 + Q02 * ed2
    qe1 = Q10 * ed0 + Q11 * ed1 + Q12 * ed2
    qe2 = Q20 * ed0 + Q21 * ed1 + Q22 * ed2
    u0 += eot1 * qe2 - eot2 * qe1
    u1 += eot2 * qe0 - eot0 * qe2
    u2 += eot0 * qe1 - eot1 * qe0
    s0 = Q00 * u0 + Q10 * u1 + Q20 * u2
    s1 = Q01 * u0 + Q11 * u1 + Q21 * u2
    s2 = Q02 * u0 + Q12 * u1 + Q22 * u2
    # M = mu + Omega x J Omega - J (Omega x w_d - dw_d)  (eq:Mactual); mu = J s
    jw0 = J00 * w0 + J01 * w1 + J02 * w2
    jw1 = J10 * w0 + J11 * w1 + J12 * w2
    jw2 = J20 * w0 + J21 * w1 + J22 * w2
    g0 = s0 - (w1 * wd2 - w2 * wd1 - dwd0)
    g1 = s1 - (w2 * wd0 - w0 * wd2 - dwd1)
    g2 = s2 - (w0 * wd1 - w1 * wd0 - dwd2)
    M0 = J00 * g0 + J01 * g1 + J02 * g2 + (w1 * jw2 - w2 * jw1)
    M1 = J10 * g0 + J11 * g1 + J12 * g2 + (w2 * jw0 - w0 * jw2)
    M2 = J20 * g0 + J21 * g1 + J22 * g2 + (w0 * jw1 - w1 * jw0)

    # w = Q Omega - c J^-T e_R~  (y = P^T (w - Omega_hat), eq:y)
    ww0 = qw0 - cc * (I00 * ert0 + I10 * ert1 + I20 * ert2)
    ww1 = qw1 - cc * (I01 * ert0 + I11 * ert1 + I21 * ert2)
    ww2 = qw2 - cc * (I02 * ert0 + I12 * ert1 + I22 * ert2)
    return (M0, M1, M2, erh0, erh1, erh2, whd0, whd1, whd2, dwhd0, dwhd1, dwhd2, mh0, mh1, mh2,
            ww0, ww1, ww2, P00, P01, P02, P10, P11, P12, P20, P21, P22)


def step(x: tuple, R, Omega, R_d, Omega_d, dOmega_d, c: L1Compiled):
    """One tick: (x_next, (M1, M2, M3), ok). R, R_d: 9 floats row-major; vectors: 3 floats."""
    return _step_k(x, R, Omega, R_d, Omega_d, dOmega_d, c.K)


def _step_k(x: tuple, R, Omega, R_d, Omega_d, dOmega_d, K: tuple):
    """`step` over the constants tuple `L1Compiled.K` (a plain-tuple kernel: numba can compile it)."""
    tot = 0.0  # every input finite? (v * 0 is nan for nan/inf, 0 otherwise: no overflow)
    for v in R:
        tot += v * 0.0
    for v in Omega:
        tot += v * 0.0
    for v in R_d:
        tot += v * 0.0
    for v in Omega_d:
        tot += v * 0.0
    for v in dOmega_d:
        tot += v * 0.0
    if tot != 0.0:
        return x, (0.0, 0.0, 0.0), False
    (M0, M1, M2, erh0, erh1, erh2, whd0, whd1, whd2, dwhd0, dwhd1, dwhd2, mh0, mh1, mh2,
     ww0, ww1, ww2, P00, P01, P02, P10, P11, P12, P20, P21, P22) = _core_k(
        x, R, Omega, R_d, Omega_d, dOmega_d, K)
    (h00, h01, h02, h10, h11, h12, h20, h21, h22, wh0, wh1, wh2,
     th0, th1, th2, tf0, tf1, tf2) = x
    J00, J01, J02, J10, J11, J12, J20, J21, J22 = K[0]
    kRh, kOm = K[3], K[5]
    # --- implicit update of (Omega_hat, theta_hat) over dt (see l1 docstring) -------------------
    h, hG = K[7], K[9]
    # rhs_base = J Omega_hat + h (-k_R_hat e_R^ + k_Om w_d^ - theta_f - J (Omega_hat x w_d^ - dw_d^))
    gy0 = wh1 * whd2 - wh2 * whd1 - dwhd0
    gy1 = wh2 * whd0 - wh0 * whd2 - dwhd1
    gy2 = wh0 * whd1 - wh1 * whd0 - dwhd2
    z0 = wh0 - h * gy0
    z1 = wh1 - h * gy1
    z2 = wh2 - h * gy2
    rb0 = J00 * z0 + J01 * z1 + J02 * z2 + h * (-kRh * erh0 + kOm * whd0 - tf0)
    rb1 = J10 * z0 + J11 * z1 + J12 * z2 + h * (-kRh * erh1 + kOm * whd1 - tf1)
    rb2 = J20 * z0 + J21 * z1 + J22 * z2 + h * (-kRh * erh2 + kOm * whd2 - tf2)
    # rhs = rb + h P (theta_hat + hG P^T w)
    pw0 = P00 * ww0 + P10 * ww1 + P20 * ww2
    pw1 = P01 * ww0 + P11 * ww1 + P21 * ww2
    pw2 = P02 * ww0 + P12 * ww1 + P22 * ww2
    t0 = th0 + hG * pw0
    t1 = th1 + hG * pw1
    t2 = th2 + hG * pw2
    b0 = rb0 + h * (P00 * t0 + P01 * t1 + P02 * t2)
    b1 = rb1 + h * (P10 * t0 + P11 * t1 + P12 * t2)
    b2 = rb2 + h * (P20 * t0 + P21 * t1 + P22 * t2)
    # A = J + h k I + h^2 Gamma P P^T (symmetric), solve A Omega_hat+ = b by the adjugate
    h2G, hk = K[10], K[8]
    S00 = J00 + hk + h2G * (P00 * P00 + P01 * P01 + P02 * P02)
    S01 = J01 + h2G * (P00 * P10 + P01 * P11 + P02 * P12)
    S02 = J02 + h2G * (P00 * P20 + P01 * P21 + P02 * P22)
    S10 = J10 + h2G * (P10 * P00 + P11 * P01 + P12 * P02)
    S11 = J11 + hk + h2G * (P10 * P10 + P11 * P11 + P12 * P12)
    S12 = J12 + h2G * (P10 * P20 + P11 * P21 + P12 * P22)
    S20 = J20 + h2G * (P20 * P00 + P21 * P01 + P22 * P02)
    S21 = J21 + h2G * (P20 * P10 + P21 * P11 + P22 * P12)
    S22 = J22 + hk + h2G * (P20 * P20 + P21 * P21 + P22 * P22)
    C00 = S11 * S22 - S12 * S21
    C01 = S02 * S21 - S01 * S22
    C02 = S01 * S12 - S02 * S11
    C10 = S12 * S20 - S10 * S22
    C11 = S00 * S22 - S02 * S20
    C12 = S02 * S10 - S00 * S12
    C20 = S10 * S21 - S11 * S20
    C21 = S01 * S20 - S00 * S21
    C22 = S00 * S11 - S01 * S10
    idet = 1.0 / (S00 * C00 + S01 * C10 + S02 * C20)
    n0 = (C00 * b0 + C01 * b1 + C02 * b2) * idet
    n1 = (C10 * b0 + C11 * b1 + C12 * b2) * idet
    n2 = (C20 * b0 + C21 * b1 + C22 * b2) * idet
    # theta_hat+ = theta_hat + hG P^T (w - Omega_hat+), then the discrete projection
    q0, q1, q2 = ww0 - n0, ww1 - n1, ww2 - n2
    a0 = th0 + hG * (P00 * q0 + P10 * q1 + P20 * q2)
    a1 = th1 + hG * (P01 * q0 + P11 * q1 + P21 * q2)
    a2 = th2 + hG * (P02 * q0 + P12 * q1 + P22 * q2)
    nrm = _sqrt(a0 * a0 + a1 * a1 + a2 * a2)
    tm = K[11]
    if nrm > tm:
        k = tm / nrm
        a0, a1, a2 = a0 * k, a1 * k, a2 * k
        e0 = rb0 + h * (P00 * a0 + P01 * a1 + P02 * a2)
        e1 = rb1 + h * (P10 * a0 + P11 * a1 + P12 * a2)
        e2 = rb2 + h * (P20 * a0 + P21 * a1 + P22 * a2)
        K00, K01, K02, K10, K11, K12, K20, K21, K22 = K[2]
        n0 = K00 * e0 + K01 * e1 + K02 * e2
        n1 = K10 * e0 + K11 * e1 + K12 * e2
        n2 = K20 * e0 + K21 * e1 + K22 * e2
    # R_hat+ = R_hat exp(h Omega_hat+) (Rodrigues, same series switch as geol1.so3.exp)
    x0, x1, x2 = h * n0, h * n1, h * n2
    th2_ = x0 * x0 + x1 * x1 + x2 * x2
    tht = _sqrt(th2_)
    if tht < 1e-4:
        ca = 1.0 - th2_ / 6.0 + th2_ * th2_ / 120.0
        cb = 0.5 - th2_ / 24.0 + th2_ * th2_ / 720.0
    else:
        ca = _sin(tht) / tht
        cb = (1.0 - _cos(tht)) / th2_
    G00 = 1.0 - cb * (x1 * x1 + x2 * x2)
    G11 = 1.0 - cb * (x0 * x0 + x2 * x2)
    G22 = 1.0 - cb * (x0 * x0 + x1 * x1)
    G01 = -ca * x2 + cb * x0 * x1
    G10 = ca * x2 + cb * x0 * x1
    G02 = ca * x1 + cb * x0 * x2
    G20 = -ca * x1 + cb * x0 * x2
    G12 = -ca * x0 + cb * x1 * x2
    G21 = ca * x0 + cb * x1 * x2
    al = K[12]
    xn = (
        h00 * G00 + h01 * G10 + h02 * G20, h00 * G01 + h01 * G11 + h02 * G21,
        h00 * G02 + h01 * G12 + h02 * G22,
        h10 * G00 + h11 * G10 + h12 * G20, h10 * G01 + h11 * G11 + h12 * G21,
        h10 * G02 + h11 * G12 + h12 * G22,
        h20 * G00 + h21 * G10 + h22 * G20, h20 * G01 + h21 * G11 + h22 * G21,
        h20 * G02 + h21 * G12 + h22 * G22,
        n0, n1, n2, a0, a1, a2,
        tf0 + al * (a0 - tf0), tf1 + al * (a1 - tf1), tf2 + al * (a2 - tf2),
    )
    return xn, (M0, M1, M2), True


def deriv(x: tuple, R, Omega, R_d, Omega_d, dOmega_d, c: L1Compiled):
    """Continuous semantics: (x_dot (18 floats), (M1, M2, M3), ok), as `l1.deriv`.

    x_dot = (R_hat Omega_hat^ (9), Omega_hat_dot, Proj_Gamma(theta_hat, y), a (theta_hat - theta_f)).
    Bad input: zero derivative, M = 0, ok = False.
    """
    if not _all_finite(R, Omega, R_d, Omega_d, dOmega_d):
        return (0.0,) * 18, (0.0, 0.0, 0.0), False
    (M0, M1, M2, erh0, erh1, erh2, whd0, whd1, whd2, dwhd0, dwhd1, dwhd2, mh0, mh1, mh2,
     ww0, ww1, ww2, P00, P01, P02, P10, P11, P12, P20, P21, P22) = _core(
        x, R, Omega, R_d, Omega_d, dOmega_d, c)
    (h00, h01, h02, h10, h11, h12, h20, h21, h22, wh0, wh1, wh2,
     th0, th1, th2, tf0, tf1, tf2) = x
    I00, I01, I02, I10, I11, I12, I20, I21, I22 = c.Ji
    # mu_hat = mu_hat_1 + P theta_hat - theta_f; Omega_hat_dot = J^-1 mu_hat - (Omega_hat x w_d^ - dw_d^)
    m0 = mh0 + P00 * th0 + P01 * th1 + P02 * th2 - tf0
    m1 = mh1 + P10 * th0 + P11 * th1 + P12 * th2 - tf1
    m2 = mh2 + P20 * th0 + P21 * th1 + P22 * th2 - tf2
    od0 = I00 * m0 + I01 * m1 + I02 * m2 - (wh1 * whd2 - wh2 * whd1 - dwhd0)
    od1 = I10 * m0 + I11 * m1 + I12 * m2 - (wh2 * whd0 - wh0 * whd2 - dwhd1)
    od2 = I20 * m0 + I21 * m1 + I22 * m2 - (wh0 * whd1 - wh1 * whd0 - dwhd2)
    # y = P^T (w - Omega_hat)  (eq:y); theta_hat_dot = Proj_Gamma(theta_hat, y) (L&G denominator)
    q0, q1, q2 = ww0 - wh0, ww1 - wh1, ww2 - wh2
    G = c.Gamma
    gy0 = G * (P00 * q0 + P10 * q1 + P20 * q2)
    gy1 = G * (P01 * q0 + P11 * q1 + P21 * q2)
    gy2 = G * (P02 * q0 + P12 * q1 + P22 * q2)
    tm2 = c.theta_max * c.theta_max
    eps = c.eps
    nn = th0 * th0 + th1 * th1 + th2 * th2
    fv = ((1.0 + eps) * nn - tm2) / (eps * tm2)
    if fv > 0.0:
        kf = 2.0 * (1.0 + eps) / (eps * tm2)
        d0, d1, d2 = kf * th0, kf * th1, kf * th2
        yGd = gy0 * d0 + gy1 * d1 + gy2 * d2
        if yGd > 0.0:
            sc = G * yGd * fv / (G * (d0 * d0 + d1 * d1 + d2 * d2))
            gy0, gy1, gy2 = gy0 - d0 * sc, gy1 - d1 * sc, gy2 - d2 * sc
    a = c.a
    return (
        h01 * wh2 - h02 * wh1, h02 * wh0 - h00 * wh2, h00 * wh1 - h01 * wh0,
        h11 * wh2 - h12 * wh1, h12 * wh0 - h10 * wh2, h10 * wh1 - h11 * wh0,
        h21 * wh2 - h22 * wh1, h22 * wh0 - h20 * wh2, h20 * wh1 - h21 * wh0,
        od0, od1, od2, gy0, gy1, gy2,
        a * (th0 - tf0), a * (th1 - tf1), a * (th2 - tf2),
    ), (M0, M1, M2), True


def tick(x: tuple, R, Omega, R_d, Omega_d, dOmega_d, f: float, c: L1Compiled, vehicle: Vehicle):
    """The onboard 1 kHz path: L1 step + mixer. Returns (x_next, rotor thrusts (4) or None, M, ok).

    On bad input (ok False) no thrusts are produced: the node decides the safe output.
    """
    xn, M, ok = step(x, R, Omega, R_d, Omega_d, dOmega_d, c)
    if not ok or not _isfinite(f):
        return x, None, (0.0, 0.0, 0.0), False
    return xn, mix_fast(f, M[0], M[1], M[2], vehicle), M, True


# --- optional numba compilation of the kernels (the onboard's 1 kHz path) ---------------------

_core_k_py, _step_k_py = _core_k, _step_k
_jit_state: dict = {}


def enable_jit() -> bool:
    """Compile `_core_k`/`_step_k` with numba (`geol1.jit`: bit-identical results, a test holds
    them equal; GEOL1_JIT=0 keeps the Python kernels). Idempotent; returns whether the compiled
    kernels are in use."""
    global _core_k, _step_k
    if "on" in _jit_state:
        return _jit_state["on"]
    _jit_state["on"] = False
    if not jit.wanted():
        return False
    from numba import types as nt

    f8, U = nt.float64, nt.UniTuple
    K = nt.Tuple((U(f8, 9), U(f8, 9), U(f8, 9)) + (f8,) * 10)
    sig = (U(f8, 18), U(f8, 9), U(f8, 3), U(f8, 9), U(f8, 3), U(f8, 3), K)
    core = jit.compile_kernel(_core_k_py, sig)
    if core is None:
        return False
    _core_k = core  # the compiled _step_k calls the compiled _core_k (resolved at its compile)
    stepj = jit.compile_kernel(_step_k_py, sig)
    if stepj is None:
        _core_k = _core_k_py
        return False
    # Python callers of either kernel (e.g. `deriv` from tools.simulate with list arguments)
    # go through the tolerant wrappers
    _core_k = jit.tolerant(core)
    _step_k = jit.tolerant(stepj)
    _jit_state["on"] = True
    return True
