"""Vehicle geometry and the f, M <-> rotor-thrust mixer (shared by onboard and sim_plant).

X-quadrotor in body FRD, PX4 "quad x" numbering:

    rotor 1: front-right (+x, +y), CCW seen from above     rotor 3: front-left  (+x, -y), CW
    rotor 2: rear-left   (-x, -y), CCW                     rotor 4: rear-right  (-x, +y), CW

Each rotor i makes thrust T_i >= 0 along -b3 at p_i = (l/sqrt2)(+-1, +-1, 0), and a reaction
moment s_i k_m T_i about +b3 (s_i = +1 for CCW rotors: the motor spins the prop against its drag
and the body takes the opposite torque, pointing down). Hence

    f  = sum T_i,   M1 = -sum y_i T_i,   M2 = sum x_i T_i,   M3 = sum s_i k_m T_i.

Rotor thrust follows T = k_f w^2 (w in rad/s).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from geol1.config import check_inertia, frozen_array, positive, require
from geol1.frames import G
from geol1.so3 import hat

ROTOR_SIGNS = np.array([1.0, 1.0, -1.0, -1.0])  # s_i: +1 CCW (reaction torque along +b3)
_ROTOR_DIRS = np.array([[1.0, 1.0], [-1.0, -1.0], [1.0, -1.0], [-1.0, 1.0]]) / math.sqrt(2.0)


@dataclass(frozen=True)
class Vehicle:
    """Nominal vehicle: what the controllers believe (the plant adds its own uncertainty).

    Units: m kg, J kg m^2 (body FRD), arm_length m (centre to rotor), k_f N/(rad/s)^2,
    k_m m (yaw moment per newton of thrust), rotor thrust limits N, motor_tau s (0: no lag).
    """

    name: str = "paper-sim"
    m: float = 1.129
    J: np.ndarray = field(default_factory=lambda: np.diag([6.968e-3, 6.211e-3, 10.34e-3]))
    g: float = G
    arm_length: float = 0.17
    k_f: float = 8.55e-6
    k_m: float = 0.016
    T_min: float = 0.0
    T_max: float = 8.0
    motor_tau: float = 0.0

    def __post_init__(self) -> None:
        J = frozen_array(self.J, "J", (3, 3))
        object.__setattr__(self, "J", J)
        check_inertia(J, "J")
        positive(self.m, "m")
        positive(self.g, "g")
        positive(self.arm_length, "arm_length")
        positive(self.k_f, "k_f")
        positive(self.k_m, "k_m")
        positive(self.T_min, "T_min", allow_zero=True)
        require(self.T_max > self.T_min, "T_max", f"must exceed T_min={self.T_min}, got {self.T_max}")
        require(
            4 * self.T_max > self.m * self.g,
            "T_max",
            f"4 T_max = {4 * self.T_max:.3g} N cannot lift m g = {self.m * self.g:.3g} N",
        )
        positive(self.motor_tau, "motor_tau", allow_zero=True)
        A = mixer_matrix(self.arm_length, self.k_m)
        A.setflags(write=False)
        A_inv = np.linalg.inv(A)
        A_inv.setflags(write=False)
        J_inv = np.linalg.inv(J)
        J_inv.setflags(write=False)
        object.__setattr__(self, "_A", A)
        object.__setattr__(self, "_A_inv", A_inv)
        # A^-1 as rows of Python floats for mix_fast (numpy scalar indexing costs ~0.1 us a call)
        object.__setattr__(self, "_A_inv_rows", tuple(tuple(float(v) for v in row) for row in A_inv))
        object.__setattr__(self, "_J_inv", J_inv)

    @property
    def J_inv(self) -> np.ndarray:
        return self._J_inv  # type: ignore[attr-defined]

    @property
    def A(self) -> np.ndarray:
        """Mixer matrix: [f, M1, M2, M3] = A @ T."""
        return self._A  # type: ignore[attr-defined]

    @property
    def A_inv(self) -> np.ndarray:
        return self._A_inv  # type: ignore[attr-defined]

    @property
    def rotor_positions(self) -> np.ndarray:
        """(4, 3) rotor positions in body FRD (m)."""
        p = np.zeros((4, 3))
        p[:, :2] = _ROTOR_DIRS * self.arm_length
        return p

    def replace(self, **changes: object) -> "Vehicle":
        return dataclasses.replace(self, **changes)


def mixer_matrix(arm_length: float, k_m: float) -> np.ndarray:
    """4x4 A with [f, M1, M2, M3] = A T for the X layout of this module."""
    xy = _ROTOR_DIRS * arm_length
    return np.array(
        [
            np.ones(4),
            -xy[:, 1],
            xy[:, 0],
            ROTOR_SIGNS * k_m,
        ]
    )


def unmix(T: np.ndarray, vehicle: Vehicle) -> tuple[np.ndarray, np.ndarray]:
    """Rotor thrusts (..., 4) -> (f (...), M (..., 3))."""
    u = np.asarray(T, dtype=float) @ vehicle.A.T
    return u[..., 0], u[..., 1:]


def mix(f: float, M: np.ndarray, vehicle: Vehicle) -> np.ndarray:
    """Collective thrust f (N) and moment M (N m, body) -> rotor thrusts (4,) within limits.

    The exact solution A^-1 [f, M] is returned when it fits; otherwise the mixer gives up, in order:
    (1) yaw moment, scaled down until it fits; (2) collective thrust, shifted so that the roll and
    pitch moments fit; (3) roll/pitch moment, scaled (direction kept) as a last resort. Attitude
    authority thus wins over collective thrust, and roll/pitch over yaw (as PX4's mixer does).
    Non-finite input raises `ValueError`; it must never reach a motor.
    """
    M = np.asarray(M, dtype=float)
    if not (math.isfinite(f) and np.all(np.isfinite(M))):
        raise ValueError(f"mixer input not finite: f={f!r}, M={M!r}")
    return np.array(mix_fast(float(f), float(M[0]), float(M[1]), float(M[2]), vehicle))


def mix_fast(
    f: float, M1: float, M2: float, M3: float, vehicle: Vehicle
) -> tuple[float, float, float, float]:
    """Float-unrolled `mix` for the 1 kHz path (same saturation logic, no numpy calls)."""
    a0, a1, a2, a3 = vehicle._A_inv_rows  # type: ignore[attr-defined]
    lo, hi = vehicle.T_min, vehicle.T_max
    c = 0.25 * f
    # roll/pitch and yaw differential parts: columns 1..3 of A^-1 (unrolled: the common case)
    r0, r1, r2, r3 = a0[1] * M1 + a0[2] * M2, a1[1] * M1 + a1[2] * M2, a2[1] * M1 + a2[2] * M2, a3[1] * M1 + a3[2] * M2
    y0, y1, y2, y3 = a0[3] * M3, a1[3] * M3, a2[3] * M3, a3[3] * M3
    e0, e1, e2, e3 = c + r0 + y0, c + r1 + y1, c + r2 + y2, c + r3 + y3
    if lo <= e0 <= hi and lo <= e1 <= hi and lo <= e2 <= hi and lo <= e3 <= hi:
        return e0, e1, e2, e3
    r, y = [r0, r1, r2, r3], [y0, y1, y2, y3]
    rmin, rmax = min(r), max(r)
    span = rmax - rmin
    if span > hi - lo:  # (3) roll/pitch alone does not fit: scale it
        k = (hi - lo) / span
        r = [ri * k for ri in r]
        rmin, rmax = rmin * k, rmax * k
    # (2) collective: keep it if roll/pitch fit around it, else shift
    c = min(max(c, lo - rmin), hi - rmax)
    # (1) yaw: the largest fraction in [0, 1] that keeps every rotor in bounds
    lam = 1.0
    for i in range(4):
        base = c + r[i]
        yi = y[i]
        if yi > 0.0 and base + yi > hi:
            lam = min(lam, (hi - base) / yi)
        elif yi < 0.0 and base + yi < lo:
            lam = min(lam, (lo - base) / yi)
    lam = max(lam, 0.0)
    out = [c + r[i] + lam * y[i] for i in range(4)]
    return tuple(min(max(t, lo), hi) for t in out)  # type: ignore[return-value]


def thrust_to_speed(T: np.ndarray, vehicle: Vehicle) -> np.ndarray:
    """Rotor thrust (N) -> rotor speed (rad/s) by T = k_f w^2."""
    return np.sqrt(np.maximum(np.asarray(T, dtype=float), 0.0) / vehicle.k_f)


@dataclass(frozen=True)
class AddedMass:
    """Unknown point mass m_a (kg) at r_a (m, body FRD): the paper's model uncertainty."""

    m_a: float = 0.0
    r_a: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self) -> None:
        object.__setattr__(self, "r_a", frozen_array(self.r_a, "r_a", (3,)))
        positive(self.m_a, "m_a", allow_zero=True)

    def J_added(self) -> np.ndarray:
        """J_{m_a} = -m_a hat(r)^2 (eq:true_inertial_calc)."""
        H = hat(self.r_a)
        return -self.m_a * (H @ H)


def thrust_to_command(T: np.ndarray, vehicle: Vehicle) -> np.ndarray:
    """Rotor thrusts (..., 4) N -> normalised actuator commands u = T / T_max in [0, 1].

    The HIL_ACTUATOR_CONTROLS convention of geol1: u is the *thrust* fraction of T_max (linear in
    thrust, not in PWM or rotor speed), clipped to [0, 1]; the MAVLink field itself is a float in
    -1..1, and values below 0 mean "motor off" (T = T_min). Non-finite input raises `ValueError`.
    """
    T = np.asarray(T, dtype=float)
    if not np.all(np.isfinite(T)):
        raise ValueError(f"rotor thrusts not finite: {T!r}")
    return np.clip(T / vehicle.T_max, 0.0, 1.0)


def command_to_thrust(u: np.ndarray, vehicle: Vehicle) -> np.ndarray:
    """Inverse of `thrust_to_command`: u (..., 4) -> T = u T_max clipped to [T_min, T_max] (N)."""
    u = np.asarray(u, dtype=float)
    if not np.all(np.isfinite(u)):
        raise ValueError(f"actuator commands not finite: {u!r}")
    return np.clip(u * vehicle.T_max, vehicle.T_min, vehicle.T_max)
