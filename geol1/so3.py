"""The one SO(3) module of geol1.

Every function broadcasts over leading dimensions: a vector is `(..., 3)`, a rotation `(..., 3, 3)`,
so the same code serves one vehicle and a batch of 4,107 sweep runs. Rotations map body to
inertial (paper Table 1: R from body-fixed frame to inertial frame). Quaternions are scalar-first
`(w, x, y, z)`, Hamilton convention, as MAVLink uses them.

Notation follows the paper (Appendix A): `hat(x) @ y == cross(x, y)`, `vee(hat(x)) == x`.
"""

from __future__ import annotations

import math

import numpy as np

Array = np.ndarray

_EPS_SMALL = 1e-8  # below this squared rotation angle (rad^2; angle 1e-4 rad) the series forms are used


def hat(x: Array) -> Array:
    """Cross map x^ (paper Sec. II): (..., 3) -> (..., 3, 3) skew-symmetric."""
    x = np.asarray(x, dtype=float)
    z = np.zeros(x.shape[:-1])
    x1, x2, x3 = x[..., 0], x[..., 1], x[..., 2]
    return np.stack(
        [
            np.stack([z, -x3, x2], axis=-1),
            np.stack([x3, z, -x1], axis=-1),
            np.stack([-x2, x1, z], axis=-1),
        ],
        axis=-2,
    )


def vee(S: Array) -> Array:
    """Vee map, inverse of `hat`; reads the skew part (..., 3, 3) -> (..., 3)."""
    S = np.asarray(S, dtype=float)
    return np.stack([S[..., 2, 1], S[..., 0, 2], S[..., 1, 0]], axis=-1)


def exp(w: Array) -> Array:
    """Rodrigues' formula: rotation vector (..., 3) -> rotation matrix (..., 3, 3)."""
    w = np.asarray(w, dtype=float)
    th = np.linalg.norm(w, axis=-1)
    th2 = th * th
    small = th < 1e-4
    safe = np.where(small, 1.0, th)
    # sin(t)/t and (1-cos t)/t^2 with Taylor series near 0 (error < 1e-17 there)
    a = np.where(small, 1.0 - th2 / 6.0 + th2 * th2 / 120.0, np.sin(safe) / safe)
    b = np.where(small, 0.5 - th2 / 24.0 + th2 * th2 / 720.0, (1.0 - np.cos(safe)) / (safe * safe))
    W = hat(w)
    return np.eye(3) + a[..., None, None] * W + b[..., None, None] * (W @ W)


def log(R: Array) -> Array:
    """Rotation vector of R, angle in [0, pi]; robust near 0 and near pi.

    Goes through the quaternion (Shepperd's method picks the best-conditioned component, so
    the axis stays accurate where the skew part of R vanishes at pi), then
    theta = 2 atan2(|q_v|, q_w), with theta / |q_v| -> 2 / q_w near 0 (w >= 0 there).
    """
    q = R_to_quat(R)
    w = q[..., 0]
    qv = q[..., 1:]
    s = np.linalg.norm(qv, axis=-1)
    small = s < 1e-6
    t = 2.0 * np.arctan2(s, w)
    scale = np.where(small, 2.0 / np.maximum(w, 0.5), t / np.where(small, 1.0, s))
    return qv * scale[..., None]


def reorthonormalize(R: Array) -> Array:
    """Nearest rotation (polar factor) of a near-rotation, via SVD; keeps det = +1."""
    R = np.asarray(R, dtype=float)
    U, _, Vt = np.linalg.svd(R)
    d = np.sign(np.linalg.det(U @ Vt))
    U = U.copy()
    U[..., :, 2] *= d[..., None]
    return U @ Vt


def reorthonormalize_fast(R: Array) -> Array:
    """One Newton step of the polar iteration, R <- R (3 I - R^T R) / 2.

    Exact to second order in the departure from SO(3); used after every integrator step where
    the departure is ~1e-12 and an SVD per step would dominate the cost.
    """
    RtR = np.swapaxes(R, -1, -2) @ R
    return 0.5 * R @ (3.0 * np.eye(3) - RtR)


def C(A: Array) -> Array:
    """The paper's C(.) map (eq:eR1): C(R_d^T R) = 1/2 (tr[R^T R_d] I - R^T R_d).

    For an argument A = R_d^T R this is 1/2 (tr[A] I - A^T).
    """
    A = np.asarray(A, dtype=float)
    tr = np.trace(A, axis1=-2, axis2=-1)
    return 0.5 * (tr[..., None, None] * np.eye(3) - np.swapaxes(A, -1, -2))


def e_R(R: Array, R_d: Array) -> Array:
    """Attitude error e_R = 1/2 (R_d^T R - R^T R_d)^vee (eq:eRdef)."""
    A = np.swapaxes(R_d, -1, -2) @ R
    return 0.5 * vee(A - np.swapaxes(A, -1, -2))


def e_Omega(R: Array, Omega: Array, R_d: Array, Omega_d: Array) -> Array:
    """Angular-velocity error e_Omega = Omega - R^T R_d Omega_d on T_R SO(3) (eq:eOmdef)."""
    return Omega - (np.swapaxes(R, -1, -2) @ R_d @ Omega_d[..., None])[..., 0]


def Psi(R: Array, R_d: Array) -> Array:
    """Configuration error Psi = 1/2 tr[I - R_d^T R] in [0, 2] (eq:att_config_error)."""
    return 0.5 * (3.0 - np.sum(np.asarray(R_d) * np.asarray(R), axis=(-2, -1)))


def angle(R: Array) -> Array:
    """Rotation angle of R in [0, pi] (rad)."""
    return np.arccos(np.clip((np.trace(R, axis1=-2, axis2=-1) - 1.0) * 0.5, -1.0, 1.0))


# --- quaternions (w, x, y, z) ---------------------------------------------------------------


def quat_to_R(q: Array) -> Array:
    """Unit quaternion (w, x, y, z) -> rotation matrix; normalises its input."""
    q = np.asarray(q, dtype=float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=-2,
    )


def R_to_quat(R: Array) -> Array:
    """Rotation matrix -> unit quaternion (w, x, y, z) with w >= 0 (Shepperd's method)."""
    R = np.asarray(R, dtype=float)
    tr = np.trace(R, axis1=-2, axis2=-1)
    d = np.diagonal(R, axis1=-2, axis2=-1)
    cand = np.stack([tr, d[..., 0], d[..., 1], d[..., 2]], axis=-1)
    k = np.argmax(cand, axis=-1)
    r21, r12 = R[..., 2, 1], R[..., 1, 2]
    r02, r20 = R[..., 0, 2], R[..., 2, 0]
    r10, r01 = R[..., 1, 0], R[..., 0, 1]
    qs = []
    # each candidate computes q * 4 s, with s = the dominant component
    s0 = np.sqrt(np.maximum(1.0 + tr, 1e-300)) * 2.0
    qs.append(np.stack([0.25 * s0, (r21 - r12) / s0, (r02 - r20) / s0, (r10 - r01) / s0], -1))
    s1 = np.sqrt(np.maximum(1.0 + d[..., 0] - d[..., 1] - d[..., 2], 1e-300)) * 2.0
    qs.append(np.stack([(r21 - r12) / s1, 0.25 * s1, (r01 + r10) / s1, (r02 + r20) / s1], -1))
    s2 = np.sqrt(np.maximum(1.0 + d[..., 1] - d[..., 0] - d[..., 2], 1e-300)) * 2.0
    qs.append(np.stack([(r02 - r20) / s2, (r01 + r10) / s2, 0.25 * s2, (r12 + r21) / s2], -1))
    s3 = np.sqrt(np.maximum(1.0 + d[..., 2] - d[..., 0] - d[..., 1], 1e-300)) * 2.0
    qs.append(np.stack([(r10 - r01) / s3, (r02 + r20) / s3, (r12 + r21) / s3, 0.25 * s3], -1))
    Q = np.stack(qs, axis=-2)
    q = np.take_along_axis(Q, k[..., None, None].repeat(4, axis=-1), axis=-2)[..., 0, :]
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., :1] < 0.0, -q, q)


# --- Euler angles, ZYX (yaw psi, pitch theta, roll phi): R = Rz(psi) Ry(theta) Rx(phi) -------


def euler_zyx_to_R(roll: Array, pitch: Array, yaw: Array) -> Array:
    """R = Rz(yaw) Ry(pitch) Rx(roll), angles in rad (aerospace 3-2-1)."""
    cr, sr = np.cos(roll), np.sin(roll)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cy, sy = np.cos(yaw), np.sin(yaw)
    return np.stack(
        [
            np.stack([cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr], -1),
            np.stack([sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr], -1),
            np.stack([-sp, cp * sr, cp * cr], -1),
        ],
        axis=-2,
    )


def R_to_euler_zyx(R: Array) -> Array:
    """(..., 3, 3) -> (..., 3) as (roll, pitch, yaw) in rad; pitch in [-pi/2, pi/2]."""
    R = np.asarray(R, dtype=float)
    roll = np.arctan2(R[..., 2, 1], R[..., 2, 2])
    pitch = -np.arcsin(np.clip(R[..., 2, 0], -1.0, 1.0))
    yaw = np.arctan2(R[..., 1, 0], R[..., 0, 0])
    return np.stack([roll, pitch, yaw], axis=-1)


# --- float-unrolled twins for 1 kHz loops (numpy's per-call overhead dominates on one 3x3) ------
# Same results as `exp` and `R_to_quat` (tests hold them equal); plain Python floats inside.


def exp_fast(wx: float, wy: float, wz: float) -> np.ndarray:
    """`exp` of one rotation vector given as three floats -> (3, 3) array (Rodrigues; the array
    form of `exp_entries`)."""
    return np.array(exp_entries(wx, wy, wz)).reshape(3, 3)


def R_to_quat_fast(R: Array) -> tuple[float, float, float, float]:
    """`R_to_quat` of one (3, 3) rotation as a float tuple (w, x, y, z), w >= 0 (Shepperd)."""
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = np.asarray(R, dtype=float).tolist()
    return quat_from_entries(r00, r01, r02, r10, r11, r12, r20, r21, r22)


def quat_from_entries(
    r00: float, r01: float, r02: float, r10: float, r11: float, r12: float,
    r20: float, r21: float, r22: float,
) -> tuple[float, float, float, float]:
    """`R_to_quat` in plain floats from the nine entries of R (row-major), for float hot paths."""
    tr = r00 + r11 + r22
    k, big = 0, tr  # the first largest of (tr, r00, r11, r22): Shepperd's best-conditioned branch
    if r00 > big:
        k, big = 1, r00
    if r11 > big:
        k, big = 2, r11
    if r22 > big:
        k = 3
    if k == 0:
        s = math.sqrt(max(1.0 + tr, 1e-300)) * 2.0
        q = (0.25 * s, (r21 - r12) / s, (r02 - r20) / s, (r10 - r01) / s)
    elif k == 1:
        s = math.sqrt(max(1.0 + r00 - r11 - r22, 1e-300)) * 2.0
        q = ((r21 - r12) / s, 0.25 * s, (r01 + r10) / s, (r02 + r20) / s)
    elif k == 2:
        s = math.sqrt(max(1.0 + r11 - r00 - r22, 1e-300)) * 2.0
        q = ((r02 - r20) / s, (r01 + r10) / s, 0.25 * s, (r12 + r21) / s)
    else:
        s = math.sqrt(max(1.0 + r22 - r00 - r11, 1e-300)) * 2.0
        q = ((r10 - r01) / s, (r02 + r20) / s, (r12 + r21) / s, 0.25 * s)
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    sg = -1.0 if q[0] < 0.0 else 1.0
    return (sg * q[0] / n, sg * q[1] / n, sg * q[2] / n, sg * q[3] / n)


# --- 9-tuple twins (row-major entries, plain floats) for the onboard 1 kHz tick ---------------
# A rotation is the 9 floats (r00, r01, r02, r10, ..., r22), a vector 3 floats. Same results as
# the numpy functions to rounding (tests/onboard/test_onboard_fast.py holds them equal).


def exp_entries(wx: float, wy: float, wz: float) -> tuple:
    """`exp` of one rotation vector -> 9 entries row-major (Rodrigues, series below _EPS_SMALL)."""
    th2 = wx * wx + wy * wy + wz * wz
    if th2 < _EPS_SMALL:
        a = 1.0 - th2 / 6.0 + th2 * th2 / 120.0
        b = 0.5 - th2 / 24.0 + th2 * th2 / 720.0
    else:
        th = math.sqrt(th2)
        a = math.sin(th) / th
        b = (1.0 - math.cos(th)) / th2
    bxy, bxz, byz = b * wx * wy, b * wx * wz, b * wy * wz
    return (1.0 - b * (wy * wy + wz * wz), bxy - a * wz, bxz + a * wy,
            bxy + a * wz, 1.0 - b * (wx * wx + wz * wz), byz - a * wx,
            bxz - a * wy, byz + a * wx, 1.0 - b * (wx * wx + wy * wy))


def matmul_entries(a: tuple, b: tuple) -> tuple:
    """A B of two 3x3 matrices given as 9 entries row-major."""
    a00, a01, a02, a10, a11, a12, a20, a21, a22 = a
    b00, b01, b02, b10, b11, b12, b20, b21, b22 = b
    return (a00 * b00 + a01 * b10 + a02 * b20, a00 * b01 + a01 * b11 + a02 * b21, a00 * b02 + a01 * b12 + a02 * b22,
            a10 * b00 + a11 * b10 + a12 * b20, a10 * b01 + a11 * b11 + a12 * b21, a10 * b02 + a11 * b12 + a12 * b22,
            a20 * b00 + a21 * b10 + a22 * b20, a20 * b01 + a21 * b11 + a22 * b21, a20 * b02 + a21 * b12 + a22 * b22)


def quat_to_R_entries(q) -> tuple:
    """`quat_to_R` of one quaternion (w, x, y, z) -> 9 entries row-major; normalises its input."""
    w, x, y, z = float(q[0]), float(q[1]), float(q[2]), float(q[3])
    n = math.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / n, x / n, y / n, z / n
    return (1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y))


def e_R_entries(R: tuple, R_d: tuple) -> tuple:
    """`e_R(R, R_d)` = vee(R_d^T R - R^T R_d) / 2 (eq:eRdef) from 9-entry rotations -> 3 floats."""
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = R
    d00, d01, d02, d10, d11, d12, d20, d21, d22 = R_d
    # A = R_d^T R: only the off-diagonal entries enter vee(A - A^T)
    A01 = d00 * r01 + d10 * r11 + d20 * r21
    A02 = d00 * r02 + d10 * r12 + d20 * r22
    A10 = d01 * r00 + d11 * r10 + d21 * r20
    A12 = d01 * r02 + d11 * r12 + d21 * r22
    A20 = d02 * r00 + d12 * r10 + d22 * r20
    A21 = d02 * r01 + d12 * r11 + d22 * r21
    return (0.5 * (A21 - A12), 0.5 * (A02 - A20), 0.5 * (A10 - A01))


def e_Omega_entries(R: tuple, Omega, R_d: tuple, Omega_d) -> tuple:
    """`e_Omega` = Omega - R^T R_d Omega_d (eq:eOmdef) from 9-entry rotations -> 3 floats."""
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = R
    d00, d01, d02, d10, d11, d12, d20, d21, d22 = R_d
    o0, o1, o2 = Omega_d
    v0 = d00 * o0 + d01 * o1 + d02 * o2
    v1 = d10 * o0 + d11 * o1 + d12 * o2
    v2 = d20 * o0 + d21 * o1 + d22 * o2
    return (Omega[0] - (r00 * v0 + r10 * v1 + r20 * v2), Omega[1] - (r01 * v0 + r11 * v1 + r21 * v2),
            Omega[2] - (r02 * v0 + r12 * v1 + r22 * v2))


def Psi_entries(R: tuple, R_d: tuple) -> float:
    """`Psi(R, R_d)` = (3 - tr(R_d^T R)) / 2 (eq:att_config_error) from 9-entry rotations."""
    p0, p1, p2, p3, p4, p5, p6, p7, p8 = (a * b for a, b in zip(R_d, R))
    # numpy's pairwise order for 9 terms (8 partial sums, then the ninth): bit-equal to `Psi`
    return 0.5 * (3.0 - ((((p0 + p1) + (p2 + p3)) + ((p4 + p5) + (p6 + p7))) + p8))
