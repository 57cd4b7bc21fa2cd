"""The discrete 1 kHz L1 tick tracking a *moving* attitude target (Omega_d, dOmega_d != 0), for
every production scheme, readable and float implementations.

Without uncertainty the L1 law is the PD law on a perfect model plus the feed-forward of
eq:controlMomentMhat / eq:controlMomentM_first (Omega_hat x J Omega_d terms, k_Omega_tilde w_d,
J dOmega_d): the attitude follows R_d to rounding. QA planted a dropped k_Omega_tilde w_d term,
a flipped dOmega_d sign and a dropped gyroscopic term in both implementations: every other test
held Omega_d = 0 and passed them (the first left 31 deg of yaw lag at 3 rad/s). With the added
mass the error is bounded by C(s)'s bandwidth (FACTS.md) and below PD's; a sign flip of pwc's
estimate tumbled the vehicle with the suite green.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from geol1.onboard.attitude import l1
from geol1.onboard.attitude.types import AttitudeRef
from geol1.sim_plant.dynamics import PlantParams
from geol1.so3 import exp
from geol1.tools import simulate as S
from geol1.vehicle import AddedMass, Vehicle

NOMINAL = PlantParams(Vehicle(), AddedMass())
ADDED = PlantParams(Vehicle(), AddedMass(0.5, np.array([0.2, 0.2, 0.2])))  # paper Case I's mass
A, W = 0.5, 4.0  # roll reference A sin(W t): Omega_d = A W cos, dOmega_d = -A W^2 sin


def yaw_spin(t: float) -> AttitudeRef:
    """Constant 3 rad/s yaw: Omega_d != 0, dOmega_d = 0."""
    return AttitudeRef(exp(np.array([0.0, 0.0, 3.0 * t])), np.array([0.0, 0.0, 3.0]), np.zeros(3))


def roll_wave(t: float) -> AttitudeRef:
    """Roll A sin(W t) about b1: Omega_d and dOmega_d both non-zero."""
    return AttitudeRef(exp(np.array([A * math.sin(W * t), 0.0, 0.0])),
                       np.array([A * W * math.cos(W * t), 0.0, 0.0]),
                       np.array([-A * W * W * math.sin(W * t), 0.0, 0.0]))


def _fly(law, ref, plant, gains=None, fast=None):
    R0 = ref(0.0).R_d
    s0 = l1.init(R0) if law == "l1" else None
    r = S.run_attitude(law, R0, ref, s0, gains=gains, plant=plant, T_end=2.0, log_dt=0.25,
                       semantics="discrete", fast=fast)
    return float(np.max(r.Psi[4:]))  # the last second


CASES = [("implicit", True), ("implicit", False), ("semi_implicit", False), ("pwc", False)]


@pytest.mark.parametrize("scheme,fast", CASES)
@pytest.mark.parametrize("ref", [yaw_spin, roll_wave])
def test_l1_tick_follows_a_moving_target_to_rounding_without_uncertainty(scheme, fast, ref):
    """Measured: 4e-9 .. 7e-8 over the last second (Psi = 0.5 tr(I - R_d^T R)); the planted bugs
    gave 2.3e-4 (dOmega_d sign) to 0.07 (k_Omega_tilde w_d dropped)."""
    assert _fly("l1", ref, NOMINAL, l1.L1Gains(scheme=scheme), fast) < 1e-6


@pytest.mark.parametrize("scheme,fast", CASES)
def test_l1_tick_bounds_the_error_under_the_added_mass_below_pd(scheme, fast):
    """With the unknown 0.5 kg at [0.2, 0.2, 0.2] m on the moving roll target: measured Psi max
    0.029-0.032 for L1 (C(s) at a = 2 rad/s lags the mass's moment, which turns with the
    attitude), 0.125 for PD with the same gains."""
    psi_l1 = _fly("l1", roll_wave, ADDED, l1.L1Gains(scheme=scheme), fast)
    psi_pd = _fly("pd", roll_wave, ADDED)
    assert psi_l1 < 0.05 and psi_l1 < 0.5 * psi_pd, (psi_l1, psi_pd)
