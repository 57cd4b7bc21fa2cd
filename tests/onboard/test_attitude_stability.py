"""The discrete schemes on the stiff Omega_hat-theta_hat loop: the linearised one-tick map.

At the equilibrium R = R_hat = R_d (P = I), Omega = 0, the tick maps (Omega_hat, theta_hat) linearly;
this block is the stiff fast mode (R_hat moves at first order too, ~7e-6 per unit of Omega_hat
per tick, but slowly: the QA's full 12-state map has one neutral mode, theta_hat = theta_f
constant, and with the plant closed its radius is < 1 in every cell). The block's spectral
radius decides stability of the fast mode:
explicit Euler > 1 for any useful Gamma, the implicit scheme < 1 for every Gamma and tick
(unconditional stability, the claim of l1's docstring), semi-implicit < 1 only while
(T/n) omega < 2 with omega ~ sqrt(Gamma / lam(J)) at P = I (larger for R_hat != R: l1's docstring)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from geol1.onboard.attitude import l1
from geol1.onboard.attitude.types import AttitudeMeas, AttitudeRef
from geol1.so3 import exp
from geol1.vehicle import Vehicle

J = Vehicle().J


def spectral_radius(scheme: str, Gamma: float, dt: float, substeps: int = 10, R=np.eye(3)) -> float:
    g = l1.L1Gains(Gamma=Gamma, scheme=scheme, substeps=substeps, theta_max=1e9)
    meas = AttitudeMeas(R, np.zeros(3))
    ref = AttitudeRef.hold(R)
    eps = 1e-7
    cols = []
    for i in range(6):
        z = np.zeros(6)
        z[i] = eps
        s = l1.L1State(R.copy(), z[:3], z[3:], np.zeros(3))
        s2, _, _ = l1.step(s, meas, ref, g, J, dt)
        cols.append(np.concatenate([s2.Omega_hat, s2.theta_hat]) / eps)
    return float(np.max(np.abs(np.linalg.eigvals(np.array(cols).T))))


@pytest.mark.parametrize("Gamma", [1e2, 1e4, 1e6, 1e8, 1e10])
@pytest.mark.parametrize("dt", [1e-5, 1e-4, 1e-3, 2e-3, 1e-2])
def test_implicit_is_unconditionally_stable(Gamma, dt):
    assert spectral_radius("implicit", Gamma, dt) < 1.0
    R = exp(np.array([2.0, -1.0, 0.5]))  # P = I holds at any common attitude
    assert spectral_radius("implicit", Gamma, dt, R=R) < 1.0


@pytest.mark.parametrize("dt", [1e-5, 1e-4, 1e-3])
def test_explicit_euler_is_unstable_at_paper_gamma(dt):
    assert spectral_radius("euler", 1e6, dt) > 1.0


def test_semi_implicit_stability_limit():
    omega = math.sqrt(1e6 / np.linalg.eigvalsh(J)[0])  # fastest fast-mode frequency, rad/s
    n = 10
    ok_dt = 0.8 * 2.0 * n / omega
    bad_dt = 1.2 * 2.0 * n / omega
    assert spectral_radius("semi_implicit", 1e6, ok_dt, n) <= 1.0 + 1e-9
    assert spectral_radius("semi_implicit", 1e6, bad_dt, n) > 1.0
    assert spectral_radius("semi_implicit", 1e6, 1e-3, n) <= 1.0 + 1e-9  # the 1 kHz tick
