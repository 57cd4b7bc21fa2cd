"""The geometric PID tick (`pid.step`) for one vehicle in plain floats, for the 1 kHz onboard loop.

Same law and discretisation as `pid.step` (PD of eq:g_pd plus the integral of e_Omega + c2 e_R,
eq:Mactual for M, conditional integration and the e_I clamp; see `pid` for the equations and the
not-in-paper parts). numpy's per-call overhead dominates on 3-vectors, so rotations are 9 floats
row-major and vectors 3 floats. `tests/onboard/test_attitude_pid_fast.py` holds it equal to
`pid.step`.

Bad input (any non-finite entry): M = (0, 0, 0), e_I unchanged and ok = False (`pid.step` outputs
M = 0 and keeps its state; the caller decides the safe output).
"""

from __future__ import annotations

from geol1.onboard.attitude.pid import PIDGains


def step(e_I: tuple, R, Omega, R_d, Omega_d, dOmega_d, g: PIDGains, J: tuple, dt: float):
    """One tick: (e_I_next (3 floats, rad), (M1, M2, M3) N m, ok). J: 9 floats row-major (kg m^2)."""
    tot = 0.0  # every input finite? (v * 0 is nan for nan/inf, 0 otherwise: no overflow)
    for q in (R, Omega, R_d, Omega_d, dOmega_d):
        for v in q:
            tot += v * 0.0
    if tot != 0.0:
        return e_I, (0.0, 0.0, 0.0), False
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = R
    d00, d01, d02, d10, d11, d12, d20, d21, d22 = R_d
    w0, w1, w2 = Omega
    od0, od1, od2 = Omega_d
    ad0, ad1, ad2 = dOmega_d
    i0, i1, i2 = e_I
    J00, J01, J02, J10, J11, J12, J20, J21, J22 = J
    # E = R_d^T R; e_R = (E - E^T)^vee / 2 (eq:eRdef); R^T R_d = E^T
    E00 = d00 * r00 + d10 * r10 + d20 * r20
    E01 = d00 * r01 + d10 * r11 + d20 * r21
    E02 = d00 * r02 + d10 * r12 + d20 * r22
    E10 = d01 * r00 + d11 * r10 + d21 * r20
    E11 = d01 * r01 + d11 * r11 + d21 * r21
    E12 = d01 * r02 + d11 * r12 + d21 * r22
    E20 = d02 * r00 + d12 * r10 + d22 * r20
    E21 = d02 * r01 + d12 * r11 + d22 * r21
    E22 = d02 * r02 + d12 * r12 + d22 * r22
    eR0, eR1, eR2 = 0.5 * (E21 - E12), 0.5 * (E02 - E20), 0.5 * (E10 - E01)
    wd0 = E00 * od0 + E10 * od1 + E20 * od2  # R^T R_d Omega_d
    wd1 = E01 * od0 + E11 * od1 + E21 * od2
    wd2 = E02 * od0 + E12 * od1 + E22 * od2
    dd0 = E00 * ad0 + E10 * ad1 + E20 * ad2  # R^T R_d dOmega_d
    dd1 = E01 * ad0 + E11 * ad1 + E21 * ad2
    dd2 = E02 * ad0 + E12 * ad1 + E22 * ad2
    eO0, eO1, eO2 = w0 - wd0, w1 - wd1, w2 - wd2  # eq:eOmdef
    kR, kO, kI = -g.k_R, g.k_Omega, g.k_I
    mu0 = kR * eR0 - kO * eO0 - kI * i0  # eq:g_pd + the integral term
    mu1 = kR * eR1 - kO * eO1 - kI * i1
    mu2 = kR * eR2 - kO * eO2 - kI * i2
    jw0 = J00 * w0 + J01 * w1 + J02 * w2
    jw1 = J10 * w0 + J11 * w1 + J12 * w2
    jw2 = J20 * w0 + J21 * w1 + J22 * w2
    x0 = w1 * wd2 - w2 * wd1 - dd0
    x1 = w2 * wd0 - w0 * wd2 - dd1
    x2 = w0 * wd1 - w1 * wd0 - dd2
    M0 = mu0 + (w1 * jw2 - w2 * jw1) - (J00 * x0 + J01 * x1 + J02 * x2)  # eq:Mactual
    M1 = mu1 + (w2 * jw0 - w0 * jw2) - (J10 * x0 + J11 * x1 + J12 * x2)
    M2 = mu2 + (w0 * jw1 - w1 * jw0) - (J20 * x0 + J21 * x1 + J22 * x2)
    c2 = g.c2
    n0, n1, n2 = eO0 + c2 * eR0, eO1 + c2 * eR1, eO2 + c2 * eR2  # d(e_I)/dt
    if g.M_max > 0.0 and max(abs(M0), abs(M1), abs(M2)) > g.M_max:  # conditional integration
        n0 = 0.0 if n0 * i0 > 0.0 else n0
        n1 = 0.0 if n1 * i1 > 0.0 else n1
        n2 = 0.0 if n2 * i2 > 0.0 else n2
    m = g.e_I_max  # at the clamp, only integration back inwards
    n0 = 0.0 if (i0 >= m and n0 > 0.0) or (i0 <= -m and n0 < 0.0) else n0
    n1 = 0.0 if (i1 >= m and n1 > 0.0) or (i1 <= -m and n1 < 0.0) else n1
    n2 = 0.0 if (i2 >= m and n2 > 0.0) or (i2 <= -m and n2 < 0.0) else n2
    e_I_next = (min(max(i0 + dt * n0, -m), m), min(max(i1 + dt * n1, -m), m), min(max(i2 + dt * n2, -m), m))
    return e_I_next, (M0, M1, M2), True
