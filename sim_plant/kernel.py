"""The plant's RK4 step (eq:x..eq:Omega_real with eq:theta_e_sim, the exact motor lag) as one
flat-float kernel, compiled with numba when it is installed (pure Python otherwise).

`rk4_step` is the integration part of `fast.fast_step` (the float twin of `plant.sim_step`):
the wrenches at the RK4 stage times from the exact lag, the four stages of
`integrator.rk4_step` on (x, v, R, Omega), and the re-orthonormalisation R (3 I - R^T R) / 2
(so3.reorthonormalize_fast). The translational stages are folded in exactly (x and v enter no
derivative):  v+ = v + h/6 (a_1 + 2 a_2 + 2 a_3 + a_4),  x+ = x + h v + h^2/6 (a_1 + a_2 + a_3),
with a_i = g e3 - (f_i/m) R_i e3 + F_i/m (eq:dx). The same source runs compiled (`rk4_step`)
and interpreted (`rk4_step_py`); tests hold both equal to each other and, through
`fast.fast_step`, to the readable `plant.sim_step`. Compiled: ~1 us per step here instead of
~10 us interpreted (`# not in paper`: an implementation choice; numba's cache keeps the compile
(~2 s) to the first run; `SimPlant` loads it at construction, outside any timed loop). Set
GEOL1_JIT=0 to run the interpreted twin (same results to rounding; `geol1.jit`).

Parameters `p` (`params`): h, m, g, J (9), J^-1 (9), m_a g r_a (3), mixer A (16), the lag
factors at 0, h/2, h (3): 43 floats. y: 18 floats (x, v, R row-major, Omega); T, T_cmd: 4 rotor
thrusts (N); fM: (f, M) of direct mode; th*, F*: disturbance moment (N m, body) and force (N,
inertial) at t, t + h/2, t + h.
"""

from __future__ import annotations

from geol1 import jit

N_PARAMS = 43


def params(h: float, m: float, g: float, J: tuple, Ji: tuple, mgr: tuple, A: tuple, a_zero: float,
           a_half: float, a_full: float) -> tuple:
    """The kernel's parameter vector (43 floats, layout in the module docstring)."""
    p = (h, m, g, *J, *Ji, *mgr, *A, a_zero, a_half, a_full)
    if len(p) != N_PARAMS:
        raise ValueError(f"kernel params: expected {N_PARAMS} floats, got {len(p)}")
    return tuple(float(v) for v in p)


def rk4_step_py(y, T, Tc, fM, rotors, th0, thh, th1, F0, Fh, F1, p):
    """One RK4 step: (y+ 18 floats, re-orthonormalised; T+ 4 rotor thrusts; f acting at t + h)."""
    h, m, g = p[0], p[1], p[2]
    J0, J1, J2, J3, J4, J5, J6, J7, J8 = p[3], p[4], p[5], p[6], p[7], p[8], p[9], p[10], p[11]
    I0, I1, I2, I3, I4, I5, I6, I7, I8 = p[12], p[13], p[14], p[15], p[16], p[17], p[18], p[19], p[20]
    c0, c1, c2 = p[21], p[22], p[23]
    # wrench at the stage times: linear in T, so w(alpha) = w_T + alpha (w_cmd - w_T)
    if rotors:
        wT0 = p[24] * T[0] + p[25] * T[1] + p[26] * T[2] + p[27] * T[3]
        wT1 = p[28] * T[0] + p[29] * T[1] + p[30] * T[2] + p[31] * T[3]
        wT2 = p[32] * T[0] + p[33] * T[1] + p[34] * T[2] + p[35] * T[3]
        wT3 = p[36] * T[0] + p[37] * T[1] + p[38] * T[2] + p[39] * T[3]
        wC0 = p[24] * Tc[0] + p[25] * Tc[1] + p[26] * Tc[2] + p[27] * Tc[3]
        wC1 = p[28] * Tc[0] + p[29] * Tc[1] + p[30] * Tc[2] + p[31] * Tc[3]
        wC2 = p[32] * Tc[0] + p[33] * Tc[1] + p[34] * Tc[2] + p[35] * Tc[3]
        wC3 = p[36] * Tc[0] + p[37] * Tc[1] + p[38] * Tc[2] + p[39] * Tc[3]
        af = p[42]
        T1 = (T[0] + af * (Tc[0] - T[0]), T[1] + af * (Tc[1] - T[1]),
              T[2] + af * (Tc[2] - T[2]), T[3] + af * (Tc[3] - T[3]))
    else:
        wT0, wT1, wT2, wT3 = fM[0], fM[1], fM[2], fM[3]
        wC0, wC1, wC2, wC3 = wT0, wT1, wT2, wT3
        T1 = (T[0], T[1], T[2], T[3])
    d0, d1, d2, d3 = wC0 - wT0, wC1 - wT1, wC2 - wT2, wC3 - wT3
    r0, r1, r2, r3, r4, r5, r6, r7, r8 = y[6], y[7], y[8], y[9], y[10], y[11], y[12], y[13], y[14]
    W0, W1, W2 = y[15], y[16], y[17]
    hh = 0.5 * h
    # running RK4 sums: k1 + 2 k2 + 2 k3 + k4 (R, Omega, a) and a_1 + a_2 + a_3 (for x)
    sR0 = sR1 = sR2 = sR3 = sR4 = sR5 = sR6 = sR7 = sR8 = 0.0
    sW0 = sW1 = sW2 = 0.0
    sA0 = sA1 = sA2 = 0.0
    xA0 = xA1 = xA2 = 0.0
    k0 = k1 = k2 = k3 = k4 = k5 = k6 = k7 = k8 = kw0 = kw1 = kw2 = 0.0
    f_last = 0.0
    for st in range(4):
        if st == 0:
            cst, wgt, al, th0_, th1_, th2_, F0_, F1_, F2_ = 0.0, 1.0, p[40], th0[0], th0[1], th0[2], F0[0], F0[1], F0[2]
        elif st == 3:
            cst, wgt, al, th0_, th1_, th2_, F0_, F1_, F2_ = h, 1.0, p[42], th1[0], th1[1], th1[2], F1[0], F1[1], F1[2]
        else:
            cst, wgt, al, th0_, th1_, th2_, F0_, F1_, F2_ = hh, 2.0, p[41], thh[0], thh[1], thh[2], Fh[0], Fh[1], Fh[2]
        if rotors:
            f, M0, M1, M2 = wT0 + al * d0, wT1 + al * d1, wT2 + al * d2, wT3 + al * d3
        else:
            f, M0, M1, M2 = wT0, wT1, wT2, wT3
        # stage state (the first stage is y itself: c = 0)
        q0, q1, q2 = r0 + cst * k0, r1 + cst * k1, r2 + cst * k2
        q3, q4, q5 = r3 + cst * k3, r4 + cst * k4, r5 + cst * k5
        q6, q7, q8 = r6 + cst * k6, r7 + cst * k7, r8 + cst * k8
        w0, w1, w2 = W0 + cst * kw0, W1 + cst * kw1, W2 + cst * kw2
        # eq:dx: a = g e3 - (f/m) R e3 + F/m
        kf = f / m
        a0 = -kf * q2 + F0_ / m
        a1 = -kf * q5 + F1_ / m
        a2 = g - kf * q8 + F2_ / m
        # eq:Omega_real: J Omega_dot = M - Omega x J Omega + theta_t + m_a g (r x R^T e3)
        j0 = J0 * w0 + J1 * w1 + J2 * w2
        j1 = J3 * w0 + J4 * w1 + J5 * w2
        j2 = J6 * w0 + J7 * w1 + J8 * w2
        t0 = M0 - (w1 * j2 - w2 * j1) + th0_ + (c1 * q8 - c2 * q7)
        t1 = M1 - (w2 * j0 - w0 * j2) + th1_ + (c2 * q6 - c0 * q8)
        t2 = M2 - (w0 * j1 - w1 * j0) + th2_ + (c0 * q7 - c1 * q6)
        kw0 = I0 * t0 + I1 * t1 + I2 * t2
        kw1 = I3 * t0 + I4 * t1 + I5 * t2
        kw2 = I6 * t0 + I7 * t1 + I8 * t2
        # eq:R: R_dot = R hat(Omega)
        k0, k1, k2 = q1 * w2 - q2 * w1, q2 * w0 - q0 * w2, q0 * w1 - q1 * w0
        k3, k4, k5 = q4 * w2 - q5 * w1, q5 * w0 - q3 * w2, q3 * w1 - q4 * w0
        k6, k7, k8 = q7 * w2 - q8 * w1, q8 * w0 - q6 * w2, q6 * w1 - q7 * w0
        sR0 += wgt * k0
        sR1 += wgt * k1
        sR2 += wgt * k2
        sR3 += wgt * k3
        sR4 += wgt * k4
        sR5 += wgt * k5
        sR6 += wgt * k6
        sR7 += wgt * k7
        sR8 += wgt * k8
        sW0 += wgt * kw0
        sW1 += wgt * kw1
        sW2 += wgt * kw2
        sA0 += wgt * a0
        sA1 += wgt * a1
        sA2 += wgt * a2
        if st < 3:
            xA0 += a0
            xA1 += a1
            xA2 += a2
        f_last = f
    h6 = h / 6.0
    hq = h * h6
    v0, v1, v2 = y[3], y[4], y[5]
    # R+ then one polar Newton step R (3 I - R^T R) / 2
    n0, n1, n2 = r0 + h6 * sR0, r1 + h6 * sR1, r2 + h6 * sR2
    n3, n4, n5 = r3 + h6 * sR3, r4 + h6 * sR4, r5 + h6 * sR5
    n6, n7, n8 = r6 + h6 * sR6, r7 + h6 * sR7, r8 + h6 * sR8
    s00 = n0 * n0 + n3 * n3 + n6 * n6
    s01 = n0 * n1 + n3 * n4 + n6 * n7
    s02 = n0 * n2 + n3 * n5 + n6 * n8
    s11 = n1 * n1 + n4 * n4 + n7 * n7
    s12 = n1 * n2 + n4 * n5 + n7 * n8
    s22 = n2 * n2 + n5 * n5 + n8 * n8
    u00, u11, u22 = 3.0 - s00, 3.0 - s11, 3.0 - s22
    u01, u02, u12 = -s01, -s02, -s12
    yn = (
        y[0] + h * v0 + hq * xA0, y[1] + h * v1 + hq * xA1, y[2] + h * v2 + hq * xA2,
        v0 + h6 * sA0, v1 + h6 * sA1, v2 + h6 * sA2,
        0.5 * (n0 * u00 + n1 * u01 + n2 * u02), 0.5 * (n0 * u01 + n1 * u11 + n2 * u12),
        0.5 * (n0 * u02 + n1 * u12 + n2 * u22),
        0.5 * (n3 * u00 + n4 * u01 + n5 * u02), 0.5 * (n3 * u01 + n4 * u11 + n5 * u12),
        0.5 * (n3 * u02 + n4 * u12 + n5 * u22),
        0.5 * (n6 * u00 + n7 * u01 + n8 * u02), 0.5 * (n6 * u01 + n7 * u11 + n8 * u12),
        0.5 * (n6 * u02 + n7 * u12 + n8 * u22),
        W0 + h6 * sW0, W1 + h6 * sW1, W2 + h6 * sW2,
    )  # fmt: skip
    return yn, T1, f_last


# error_model="numpy": a division by zero gives inf/nan as in Python floats' IEEE cases (the
# caller checks finiteness), instead of numba's ZeroDivisionError checks on the hot path
_compiled = jit.compile_kernel(rk4_step_py, error_model="numpy")
HAVE_NUMBA = _compiled is not None  # the compiled kernel is in use
rk4_step = _compiled if _compiled is not None else rk4_step_py

