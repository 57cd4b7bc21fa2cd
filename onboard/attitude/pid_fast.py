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

from geol1.onboard.attitude.pd import errors_fast, finite_fast, moment_fast
from geol1.onboard.attitude.pid import PIDGains


def step(e_I: tuple, R, Omega, R_d, Omega_d, dOmega_d, g: PIDGains, J: tuple, dt: float):
    """One tick: (e_I_next (3 floats, rad), (M1, M2, M3) N m, ok). J: 9 floats row-major (kg m^2)."""
    if not finite_fast(R, Omega, R_d, Omega_d, dOmega_d):
        return e_I, (0.0, 0.0, 0.0), False
    (eR0, eR1, eR2), (eO0, eO1, eO2), wd, dd = errors_fast(R, Omega, R_d, Omega_d, dOmega_d)
    i0, i1, i2 = e_I
    kR, kO, kI = -g.k_R, g.k_Omega, g.k_I
    mu = (kR * eR0 - kO * eO0 - kI * i0, kR * eR1 - kO * eO1 - kI * i1,  # eq:g_pd + the integral term
          kR * eR2 - kO * eO2 - kI * i2)
    M0, M1, M2 = moment_fast(mu, Omega, wd, dd, J)  # eq:Mactual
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
