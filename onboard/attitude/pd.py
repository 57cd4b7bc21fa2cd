"""Geometric PD attitude law (Lee, Leok, McClamroch 2010): eq:Mactual with eq:g_pd.

    mu = -k_R e_R - k_Omega e_Omega                                          (eq:g_pd)
    M  = mu + Omega x J Omega - J (Omega^ R^T R_d Omega_d - R^T R_d dOmega_d)  (eq:Mactual)

Stateless; `PDState` exists only so every law shares the init/deriv/step signature.
Units: M, mu in N m (body FRD); J kg m^2 (the *nominal* inertia). Broadcasts over a batch.

Bad input: a non-finite measurement or setpoint gives M = 0 for that batch element and
`tel.valid = False`; nothing non-finite leaves the law.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from geol1.config import positive
from geol1.onboard.attitude.types import AttitudeMeas, AttitudeRef, AttitudeTelemetry, sanitize
from geol1.so3 import Psi, e_Omega, e_R


@dataclass(frozen=True)
class PDGains:
    """k_R (N m per unit e_R) = 2, k_Omega (N m s/rad) = 0.25: the paper's Sec. V values."""

    k_R: float = 2.0
    k_Omega: float = 0.25

    def __post_init__(self) -> None:
        positive(self.k_R, "k_R")
        positive(self.k_Omega, "k_Omega")


@dataclass(frozen=True)
class PDState:
    """The PD law has no state."""


def mv(A: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Batched matrix-vector product (..., 3, 3) x (..., 3) -> (..., 3)."""
    return np.einsum("...ij,...j->...i", A, v)


def T(A: np.ndarray) -> np.ndarray:
    """Batched transpose of the last two axes."""
    return np.swapaxes(A, -1, -2)


def moment_from_mu(mu, R, Omega, R_d, Omega_d, dOmega_d, J) -> np.ndarray:
    """eq:Mactual: M = mu + Omega x J Omega - J (Omega^ R^T R_d Omega_d - R^T R_d dOmega_d)."""
    RtRd = T(R) @ R_d
    w_d = mv(RtRd, Omega_d)  # R^T R_d Omega_d
    dw_d = mv(RtRd, dOmega_d)  # R^T R_d dOmega_d
    JOm = mv(J, Omega)
    return mu + np.cross(Omega, JOm) - mv(J, np.cross(Omega, w_d) - dw_d)


def init() -> PDState:
    return PDState()


def _law(meas: AttitudeMeas, ref: AttitudeRef, g: PDGains, J: np.ndarray):
    meas, ref, ok = sanitize(meas, ref)
    R, Omega = meas.R, meas.Omega
    eR = e_R(R, ref.R_d)  # eq:eRdef
    eOm = e_Omega(R, Omega, ref.R_d, ref.Omega_d)  # eq:eOmdef
    mu = -g.k_R * eR - g.k_Omega * eOm  # eq:g_pd
    M = moment_from_mu(mu, R, Omega, ref.R_d, ref.Omega_d, ref.dOmega_d, J)
    M = np.where(ok[..., None], M, 0.0)
    return M, AttitudeTelemetry(eR, eOm, Psi(R, ref.R_d), mu, ok)


def deriv(s: PDState, meas: AttitudeMeas, ref: AttitudeRef, g: PDGains, J: np.ndarray):
    """Continuous semantics: (s_dot, M, tel); the PD law has no state to integrate."""
    M, tel = _law(meas, ref, g, J)
    return PDState(), M, tel


def step(s: PDState, meas: AttitudeMeas, ref: AttitudeRef, g: PDGains, J: np.ndarray, dt: float):
    """Discrete semantics: one tick -> (s, M, tel); M is held for dt by the caller."""
    M, tel = _law(meas, ref, g, J)
    return s, M, tel


def finite_fast(*vectors) -> bool:
    """Every entry of the float sequences finite? (v * 0 is nan for nan/inf, 0 otherwise.)"""
    tot = 0.0
    for q in vectors:
        for v in q:
            tot += v * 0.0
    return tot == 0.0


def errors_fast(R, Omega, R_d, Omega_d, dOmega_d) -> tuple:
    """The float form of the attitude errors the geometric laws share, one vehicle: R, R_d 9
    floats row-major, 3-float vectors. Returns (e_R, e_Omega, R^T R_d Omega_d, R^T R_d dOmega_d)
    as 3-float tuples (eq:eRdef, eq:eOmdef)."""
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = R
    d00, d01, d02, d10, d11, d12, d20, d21, d22 = R_d
    od0, od1, od2 = Omega_d
    ad0, ad1, ad2 = dOmega_d
    # E = R_d^T R; e_R = (E - E^T)^vee / 2; R^T R_d = E^T
    E00 = d00 * r00 + d10 * r10 + d20 * r20
    E01 = d00 * r01 + d10 * r11 + d20 * r21
    E02 = d00 * r02 + d10 * r12 + d20 * r22
    E10 = d01 * r00 + d11 * r10 + d21 * r20
    E11 = d01 * r01 + d11 * r11 + d21 * r21
    E12 = d01 * r02 + d11 * r12 + d21 * r22
    E20 = d02 * r00 + d12 * r10 + d22 * r20
    E21 = d02 * r01 + d12 * r11 + d22 * r21
    E22 = d02 * r02 + d12 * r12 + d22 * r22
    wd = (E00 * od0 + E10 * od1 + E20 * od2, E01 * od0 + E11 * od1 + E21 * od2,
          E02 * od0 + E12 * od1 + E22 * od2)
    dd = (E00 * ad0 + E10 * ad1 + E20 * ad2, E01 * ad0 + E11 * ad1 + E21 * ad2,
          E02 * ad0 + E12 * ad1 + E22 * ad2)
    e_R = (0.5 * (E21 - E12), 0.5 * (E02 - E20), 0.5 * (E10 - E01))
    return e_R, (Omega[0] - wd[0], Omega[1] - wd[1], Omega[2] - wd[2]), wd, dd


def moment_fast(mu, Omega, wd, dd, J: tuple) -> tuple:
    """eq:Mactual in floats: M = mu + Omega x J Omega - J (hat(Omega) wd - dd), with
    wd = R^T R_d Omega_d, dd = R^T R_d dOmega_d (`errors_fast`); J 9 floats row-major."""
    J00, J01, J02, J10, J11, J12, J20, J21, J22 = J
    w0, w1, w2 = Omega
    wd0, wd1, wd2 = wd
    jw0 = J00 * w0 + J01 * w1 + J02 * w2
    jw1 = J10 * w0 + J11 * w1 + J12 * w2
    jw2 = J20 * w0 + J21 * w1 + J22 * w2
    g0 = w1 * wd2 - w2 * wd1 - dd[0]
    g1 = w2 * wd0 - w0 * wd2 - dd[1]
    g2 = w0 * wd1 - w1 * wd0 - dd[2]
    return (
        mu[0] + (w1 * jw2 - w2 * jw1) - (J00 * g0 + J01 * g1 + J02 * g2),
        mu[1] + (w2 * jw0 - w0 * jw2) - (J10 * g0 + J11 * g1 + J12 * g2),
        mu[2] + (w0 * jw1 - w1 * jw0) - (J20 * g0 + J21 * g1 + J22 * g2),
    )


def step_fast(R, Omega, R_d, Omega_d, dOmega_d, k_R: float, k_Omega: float, J: tuple):
    """Float-unrolled `step` for one vehicle: flat R, R_d (9 floats row-major), 3-float vectors,
    J as 9 floats. Returns ((M1, M2, M3), ok); non-finite input -> ((0, 0, 0), False)."""
    if not finite_fast(R, Omega, R_d, Omega_d, dOmega_d):
        return (0.0, 0.0, 0.0), False
    e_R, e_Om, wd, dd = errors_fast(R, Omega, R_d, Omega_d, dOmega_d)
    mu = (-k_R * e_R[0] - k_Omega * e_Om[0], -k_R * e_R[1] - k_Omega * e_Om[1],  # eq:g_pd
          -k_R * e_R[2] - k_Omega * e_Om[2])
    return moment_fast(mu, Omega, wd, dd, J), True
