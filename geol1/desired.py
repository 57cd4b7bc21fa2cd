"""Desired attitude from the thrust vector and yaw, with analytic Omega_d and dOmega_d.

Shared core: the onboard computes R_d from the ground's thrust-vector setpoint and yaw; the ground
computes the same R_d, Omega_d, dOmega_d as feed-forward. Frames: inertial NED-like (e3 down),
body FRD; thrust acts along -b3, so the desired body axis is b3d = -F / |F| (eq:b3d).

Construction (Lee et al. 2010; paper Sec. IV-D, R_d = [b1d, b3d x b1d, b3d] with b1d made
orthogonal to b3d):

    b3 = -F / |F|                         (eq:b3d)
    b1d = [cos psi, sin psi, 0]           (heading reference; horizontal)
    b2 = (b3 x b1d) / |b3 x b1d|
    b1 = b2 x b3                          (b1d projected onto the plane normal to b3)
    R_d = [b1, b2, b3],   Omega_d^ = R_d^T R_d_dot,   dOmega_d^ = R_d^T R_d_ddot - (Omega_d^)^2

The derivatives are analytic: each normalisation u/|u| is differentiated twice in closed form
(`_unit_d2`), the cross products by the product rule. fdcl's position_control.m writes
hat(b2c) b2c_ddot where hat(b2c) b3c_ddot belongs (FACTS.md); here nothing is written per axis by
hand, and tests compare Omega_d and dOmega_d with central differences of R_d along random
smooth F(t), psi(t).

Degenerate inputs (documented safe results, never NaN):
  * |F| < F_EPS (no thrust direction, e.g. F = 0 or free-fall command): b3 = e3 (level),
    and the b3 derivatives are taken as zero.
  * |b3 x b1d| < CROSS_EPS (thrust axis parallel to the heading reference: b3 horizontal along
    b1d): the heading reference is replaced by b2 ref = [-sin psi, cos psi, 0], i.e.
    b1 = (b2ref x b3)/|.|, b2 = b3 x b1, and the heading derivatives are taken as zero.
    (b2ref is orthogonal to b1d, hence not parallel to b3 there.)
  * Non-finite F (any component) is treated like |F| = 0; a non-finite psi like psi = 0; a
    non-finite derivative like zero. Callers that must reject such setpoints (onboard: keep the
    last good one / failsafe) check `np.isfinite` themselves; these functions only guarantee a
    finite rotation.
Near (not at) a singularity the outputs stay finite but Omega_d grows like 1/|F| or
1/|b3 x b1d|, as the geometry demands.

All functions broadcast over a leading batch: F (..., 3), psi (...).
"""

from __future__ import annotations

import math

import numpy as np

from geol1.so3 import vee

Array = np.ndarray

F_EPS = 1e-6  # N: below this |F| the thrust direction is undefined -> level b3
CROSS_EPS = 1e-6  # below this |b3 x b1d| the heading reference is parallel to b3

_E3 = np.array([0.0, 0.0, 1.0])


def _dot(a: Array, b: Array) -> Array:
    return np.sum(a * b, axis=-1, keepdims=True)


def _unit_d2(u: Array, ud: Array, udd: Array, eps: float) -> tuple[Array, Array, Array, Array]:
    """n = u/|u| and its first two time derivatives; `bad` marks |u| < eps (or non-finite).

    n_dot  = ud/r - u (u.ud)/r^3
    n_ddot = udd/r - (2 ud (u.ud) + u (ud.ud + u.udd))/r^3 + 3 u (u.ud)^2 / r^5
    """
    r = np.linalg.norm(u, axis=-1, keepdims=True)
    bad = ~(r >= eps)  # also catches NaN
    rs = np.where(bad, 1.0, r)
    us = np.where(bad, 0.0, u)
    uud = _dot(us, ud)
    n = us / rs
    nd = ud / rs - us * uud / rs**3
    ndd = (
        udd / rs
        - (2.0 * ud * uud + us * (_dot(ud, ud) + _dot(us, udd))) / rs**3
        + 3.0 * us * uud**2 / rs**5
    )
    return n, nd, ndd, bad[..., 0]


def _cross(a: Array, b: Array) -> Array:
    """a x b over (..., 3); 3x cheaper than np.cross on single vectors (the 1 kHz path)."""
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1]
    out[..., 1] = a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2]
    out[..., 2] = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    return out


def _finite_or_zero(a: Array) -> Array:
    a = np.asarray(a, dtype=float)
    return np.where(np.isfinite(a), a, 0.0)


def desired_attitude(
    F: Array,
    F_dot: Array,
    F_ddot: Array,
    psi: Array,
    psi_dot: Array = 0.0,
    psi_ddot: Array = 0.0,
) -> tuple[Array, Array, Array]:
    """(R_d, Omega_d, dOmega_d) from the thrust vector F (N, inertial) and yaw psi (rad).

    F, F_dot (N/s), F_ddot (N/s^2): (..., 3); psi, psi_dot (rad/s), psi_ddot (rad/s^2): (...).
    Returns R_d (..., 3, 3) body FRD -> inertial, Omega_d (..., 3) rad/s and dOmega_d (..., 3)
    rad/s^2 in the desired body frame (Omega_d^ = R_d^T R_d_dot). Degenerate and non-finite
    inputs: see the module docstring.
    """
    F = np.asarray(F, dtype=float)
    F_ok = np.all(np.isfinite(F), axis=-1, keepdims=True)
    F = np.where(F_ok, F, 0.0)
    F_dot = _finite_or_zero(F_dot)
    F_ddot = _finite_or_zero(F_ddot)
    psi = _finite_or_zero(psi)
    psi_dot = _finite_or_zero(psi_dot)
    psi_ddot = _finite_or_zero(psi_ddot)
    shape = np.broadcast_shapes(F.shape, F_dot.shape, F_ddot.shape, np.shape(psi) + (3,))
    F, F_dot, F_ddot = (np.broadcast_to(a, shape) for a in (F, F_dot, F_ddot))
    psi, psi_dot, psi_ddot = (np.broadcast_to(a, shape[:-1]) for a in (psi, psi_dot, psi_ddot))

    # b3 = -F/|F| (eq:b3d) and derivatives
    b3, b3d, b3dd, no_thrust = _unit_d2(-F, -F_dot, -F_ddot, F_EPS)
    nt = no_thrust[..., None]
    b3 = np.where(nt, _E3, b3)
    b3d = np.where(nt, 0.0, b3d)
    b3dd = np.where(nt, 0.0, b3dd)

    # heading reference b1d = [cos psi, sin psi, 0] and derivatives
    c, s = np.cos(psi), np.sin(psi)
    z = np.zeros_like(psi)
    b1r = np.stack([c, s, z], axis=-1)
    b1r_perp = np.stack([-s, c, z], axis=-1)  # d b1d / d psi
    b1rd = psi_dot[..., None] * b1r_perp
    b1rdd = psi_ddot[..., None] * b1r_perp - (psi_dot**2)[..., None] * b1r

    # b2 = (b3 x b1d)/|.| and derivatives
    Cv = _cross(b3, b1r)
    Cd = _cross(b3d, b1r) + _cross(b3, b1rd)
    Cdd = _cross(b3dd, b1r) + 2.0 * _cross(b3d, b1rd) + _cross(b3, b1rdd)
    b2, b2d, b2dd, parallel = _unit_d2(Cv, Cd, Cdd, CROSS_EPS)

    # b1 = b2 x b3
    b1 = _cross(b2, b3)
    b1d = _cross(b2d, b3) + _cross(b2, b3d)
    b1dd = _cross(b2dd, b3) + 2.0 * _cross(b2d, b3d) + _cross(b2, b3dd)

    if np.any(parallel):
        # b3 parallel to b1d: heading from b2ref = [-sin psi, cos psi, 0] instead (documented)
        b1_alt = _cross(b1r_perp, b3)
        b1_alt = b1_alt / np.linalg.norm(b1_alt, axis=-1, keepdims=True)
        b2_alt = _cross(b3, b1_alt)
        p = parallel[..., None]
        b1 = np.where(p, b1_alt, b1)
        b2 = np.where(p, b2_alt, b2)
        zero = np.zeros_like(b1)
        b1d, b2d, b3d = (np.where(p, zero, a) for a in (b1d, b2d, b3d))
        b1dd, b2dd, b3dd = (np.where(p, zero, a) for a in (b1dd, b2dd, b3dd))

    R_d = np.stack([b1, b2, b3], axis=-1)
    R_d_dot = np.stack([b1d, b2d, b3d], axis=-1)
    R_d_ddot = np.stack([b1dd, b2dd, b3dd], axis=-1)
    RdT = np.swapaxes(R_d, -1, -2)
    W = RdT @ R_d_dot  # = Omega_d^ (skew up to rounding)
    Omega_d = vee(0.5 * (W - np.swapaxes(W, -1, -2)))
    W = 0.5 * (W - np.swapaxes(W, -1, -2))
    A = RdT @ R_d_ddot - W @ W  # = dOmega_d^  since R_ddot = R (W^2 + dW^)
    dOmega_d = vee(0.5 * (A - np.swapaxes(A, -1, -2)))
    return R_d, Omega_d, dOmega_d


def R_d_from_thrust(F: Array, b1d: Array) -> Array:
    """R_d (..., 3, 3) from thrust vector F (..., 3) N inertial and heading reference b1d (..., 3).

    b3d = -F/|F| (eq:b3d), b2d = b3d x b1d / |.|, b1 = b2d x b3d. b1d need not be horizontal
    or unit length. Degenerate cases: |F| < F_EPS or non-finite F -> b3 = e3 (level); b1d
    parallel to b3, zero or non-finite -> e1 (or e2 when b3 is near e1) is used as b1d. The
    result is always a finite rotation.
    """
    F = np.asarray(F, dtype=float)
    b1d = np.asarray(b1d, dtype=float)
    shape = np.broadcast_shapes(F.shape, b1d.shape)
    F = np.broadcast_to(F, shape)
    b1d = np.broadcast_to(b1d, shape)
    r = np.linalg.norm(F, axis=-1, keepdims=True)
    bad = ~(r >= F_EPS)
    b3 = np.where(bad, _E3, -F / np.where(bad, 1.0, r))
    b1d = np.where(np.all(np.isfinite(b1d), axis=-1, keepdims=True), b1d, 0.0)
    Cv = _cross(b3, b1d)
    n = np.linalg.norm(Cv, axis=-1, keepdims=True)
    par = n < CROSS_EPS * np.maximum(np.linalg.norm(b1d, axis=-1, keepdims=True), 1.0)
    if np.any(par):
        e1, e2 = np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])
        alt = np.where(np.abs(b3[..., :1]) < 0.9, e1, e2)
        Ca = _cross(b3, alt)
        Cv = np.where(par, Ca, Cv)
        n = np.linalg.norm(Cv, axis=-1, keepdims=True)
    b2 = Cv / n
    b1 = _cross(b2, b3)
    return np.stack([b1, b2, b3], axis=-1)


def b1d_from_psi(psi: Array) -> Array:
    """Heading reference b1d = [cos psi, sin psi, 0] (..., 3) for yaw psi (rad)."""
    psi = np.asarray(psi, dtype=float)
    return np.stack([np.cos(psi), np.sin(psi), np.zeros_like(psi)], axis=-1)


def psi_for_attitude(R: Array) -> Array:
    """The yaw psi whose b1d = [cos psi, sin psi, 0] makes R_d_from_thrust(-c R e3, b1d) == R.

    Any rotation with b2 not vertical is reachable: b1d must lie in span(b1, b3) (so that its
    projection normal to b3 is along b1) and be horizontal, hence b1d is along b2 x e3. Used to
    express a fixed attitude target (an attitude step) as a thrust vector plus yaw. (..., 3, 3)
    -> (...) rad. For R = Rz(psi) Ry(theta) Rx(0) this is psi; with roll it differs slightly.
    Valid for upright targets (b3 . e3 > 0); an inverted target would get b1 reversed.
    """
    R = np.asarray(R, dtype=float)
    d = _cross(R[..., :, 1], _E3)  # b2 x e3
    return np.arctan2(d[..., 1], d[..., 0])


# --- float-unrolled single-vehicle path (1 kHz onboard / 125 Hz ground) ----------------------


def _fin(x: float) -> float:
    return x if math.isfinite(x) else 0.0


def _unit_d2_f(u, ud, udd, eps):
    """Float version of `_unit_d2` for 3-tuples; returns (n, nd, ndd, bad)."""
    r2 = u[0] * u[0] + u[1] * u[1] + u[2] * u[2]
    r = math.sqrt(r2) if math.isfinite(r2) else math.nan
    if not r >= eps:
        z = (0.0, 0.0, 0.0)
        return z, z, z, True
    uud = u[0] * ud[0] + u[1] * ud[1] + u[2] * ud[2]
    udud = ud[0] * ud[0] + ud[1] * ud[1] + ud[2] * ud[2]
    uudd = u[0] * udd[0] + u[1] * udd[1] + u[2] * udd[2]
    ir = 1.0 / r
    ir3 = ir * ir * ir
    ir5 = ir3 * ir * ir
    c1 = uud * ir3
    c2 = (udud + uudd) * ir3 - 3.0 * uud * uud * ir5
    n = (u[0] * ir, u[1] * ir, u[2] * ir)
    nd = tuple(ud[i] * ir - u[i] * c1 for i in range(3))
    ndd = tuple(udd[i] * ir - 2.0 * ud[i] * c1 - u[i] * c2 for i in range(3))
    return n, nd, ndd, False


def _cr(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def desired_attitude_fast(F, F_dot, F_ddot, psi, psi_dot=0.0, psi_ddot=0.0):
    """`desired_attitude` for one vehicle in plain floats (same results to rounding, ~10x faster).

    F, F_dot, F_ddot: 3-sequences; psi and rates: floats. Returns numpy (R_d, Omega_d, dOmega_d)
    exactly like `desired_attitude` (tests compare the two), including the degenerate cases.
    """
    Fv = (float(F[0]), float(F[1]), float(F[2]))
    if not all(math.isfinite(c) for c in Fv):
        Fv = (0.0, 0.0, 0.0)
    Fd = tuple(_fin(float(c)) for c in F_dot)
    Fdd = tuple(_fin(float(c)) for c in F_ddot)
    psi, psi_dot, psi_ddot = _fin(float(psi)), _fin(float(psi_dot)), _fin(float(psi_ddot))
    b3, b3d, b3dd, bad = _unit_d2_f(
        (-Fv[0], -Fv[1], -Fv[2]), (-Fd[0], -Fd[1], -Fd[2]), (-Fdd[0], -Fdd[1], -Fdd[2]), F_EPS
    )
    if bad:
        b3 = (0.0, 0.0, 1.0)
    c, s = math.cos(psi), math.sin(psi)
    b1r, b1p = (c, s, 0.0), (-s, c, 0.0)
    b1rd = (psi_dot * b1p[0], psi_dot * b1p[1], 0.0)
    w2 = psi_dot * psi_dot
    b1rdd = (psi_ddot * b1p[0] - w2 * c, psi_ddot * b1p[1] - w2 * s, 0.0)
    Cv = _cr(b3, b1r)
    x1, x2 = _cr(b3d, b1r), _cr(b3, b1rd)
    Cd = tuple(x1[i] + x2[i] for i in range(3))
    y1, y2, y3 = _cr(b3dd, b1r), _cr(b3d, b1rd), _cr(b3, b1rdd)
    Cdd = tuple(y1[i] + 2.0 * y2[i] + y3[i] for i in range(3))
    b2, b2d, b2dd, par = _unit_d2_f(Cv, Cd, Cdd, CROSS_EPS)
    if par:
        b1 = _cr(b1p, b3)
        n = math.sqrt(b1[0] ** 2 + b1[1] ** 2 + b1[2] ** 2)
        b1 = (b1[0] / n, b1[1] / n, b1[2] / n)
        b2 = _cr(b3, b1)
        z = (0.0, 0.0, 0.0)
        b1d = b2d = b3d = b1dd = b2dd = b3dd = z
    else:
        b1 = _cr(b2, b3)
        u1, u2 = _cr(b2d, b3), _cr(b2, b3d)
        b1d = tuple(u1[i] + u2[i] for i in range(3))
        v1, v2, v3 = _cr(b2dd, b3), _cr(b2d, b3d), _cr(b2, b3dd)
        b1dd = tuple(v1[i] + 2.0 * v2[i] + v3[i] for i in range(3))
    cols, dcols, ddcols = (b1, b2, b3), (b1d, b2d, b3d), (b1dd, b2dd, b3dd)

    def dot(a, b):
        return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]

    # W[i][j] = b_i . db_j  (R_d^T R_d_dot); A = R_d^T R_d_ddot; skew parts as in desired_attitude
    W = [[dot(cols[i], dcols[j]) for j in range(3)] for i in range(3)]
    A = [[dot(cols[i], ddcols[j]) for j in range(3)] for i in range(3)]
    Om = (0.5 * (W[2][1] - W[1][2]), 0.5 * (W[0][2] - W[2][0]), 0.5 * (W[1][0] - W[0][1]))
    dOm = (0.5 * (A[2][1] - A[1][2]), 0.5 * (A[0][2] - A[2][0]), 0.5 * (A[1][0] - A[0][1]))
    R_d = np.array([[b1[0], b2[0], b3[0]], [b1[1], b2[1], b3[1]], [b1[2], b2[2], b3[2]]])
    return R_d, np.array(Om), np.array(dOm)


def R_d_from_thrust_fast(F, psi: float) -> tuple:
    """`R_d_from_thrust(F, b1d_from_psi(psi))` for one vehicle in plain floats -> R_d as 9 entries
    row-major (the onboard's 1 kHz path), with the same degenerate cases; tests compare the two."""
    F0, F1, F2 = float(F[0]), float(F[1]), float(F[2])
    r = math.sqrt(F0 * F0 + F1 * F1 + F2 * F2)
    if not r >= F_EPS:
        b3 = (0.0, 0.0, 1.0)
    else:
        b3 = (-F0 / r, -F1 / r, -F2 / r)
    psi = float(psi)
    c, s = (math.cos(psi), math.sin(psi)) if math.isfinite(psi) else (0.0, 0.0)  # b1d zeroed as numpy's nan
    Cv = (b3[1] * 0.0 - b3[2] * s, b3[2] * c - b3[0] * 0.0, b3[0] * s - b3[1] * c)  # b3 x b1d
    n = math.sqrt(Cv[0] * Cv[0] + Cv[1] * Cv[1] + Cv[2] * Cv[2])
    if n < CROSS_EPS * max(math.sqrt(c * c + s * s), 1.0):
        Cv = _cr(b3, (1.0, 0.0, 0.0) if abs(b3[0]) < 0.9 else (0.0, 1.0, 0.0))
        n = math.sqrt(Cv[0] * Cv[0] + Cv[1] * Cv[1] + Cv[2] * Cv[2])
    b2 = (Cv[0] / n, Cv[1] / n, Cv[2] / n)
    b1 = _cr(b2, b3)
    return (b1[0], b2[0], b3[0], b1[1], b2[1], b3[1], b1[2], b2[2], b3[2])
