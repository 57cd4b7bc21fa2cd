"""Closed-loop simulation in the two execution semantics of issue 2 (item 5).

* continuous: the plant (sim_plant.dynamics) and the controller's own states (reference model,
  estimates, filter) are integrated jointly by one RK4 (`sim_plant.integrator.rk4_step`, SO(3)
  slots re-projected) at a small step h (1e-4 s default), as the paper's numerical section does.
  The law's `deriv` gives the controller's state derivative and M at every RK4 stage.
* discrete: the controller ticks every dt_ctrl (1 kHz default) with its `step` (the onboard
  semantics); M (and f) are held (zero-order hold) while the plant integrates by RK4 at h in
  between (h must divide dt_ctrl).

Two modes:
* `run_attitude`: attitude only; R_d(t) given (constant or a callable); batched over leading
  dimensions (the 4,107-run sweep); the plant's rotational dynamics are eq:R_real,
  eq:Omega_real (J_true, theta_e of sim_plant.dynamics) — `attitude_derivative`, tested equal to
  the full `sim_plant.dynamics.derivative`. `plant` is one PlantParams for every element, or a
  `PlantBatch` of k plants along the first batch axis (the sweep's three added masses in one
  state; tested equal to one run per plant).
* `run_full`: trajectory -> ground.position law -> thrust vector F -> geol1.desired (R_d, Omega_d,
  dOmega_d) -> attitude law -> plant (full SE(3) dynamics). Scalar.

Disturbance theta_t: an array (N m, body), a callable t -> (3,), or an object with `.theta_t(t)`
(sim_plant.disturbances). Optional moment saturation `M_max` (N m, per component: the paper's 5 N m).
The result is a `Series` of time series at `log_dt` (see its docstring for the fields).

Speed: scalar L1 runs go through a float fast path (`l1_fast.deriv`/`step`, a float plant and
RK4, tested equal to the readable path); batched runs use the readable numpy laws on (N, 3, 3)
arrays (a few hundred numpy calls per step, independent of N up to cache effects).

Numerics of the continuous semantics (measured): RK4 of the joint system is stable at
h = 1e-4 s with Gamma = 1e6 while the projection is inactive (the fast Omega_hat-theta_hat loop at
~sqrt(Gamma sigma(P)^2 / lam(J)) <= 2.1e4 rad/s needs h < 2.8/omega ~ 1.3e-4 s). When theta_hat is
driven into the projection's boundary layer (f > 0) its radial dynamics are far stiffer
(~Gamma |y| |grad f| ~ 1e7 1/s): RK4 then diverges even at h = 1e-5 s (it held at 3e-6 s). The
discrete semantics (implicit scheme + discrete projection) has no such limit.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from geol1.frames import e3
from geol1.onboard.attitude import euler_l1, l1, pd, pid
from geol1.onboard.attitude.pd import T, mv
from geol1.onboard.attitude.types import AttitudeMeas, AttitudeRef
from geol1.sim_plant.dynamics import PlantParams, gravity_moment
from geol1.sim_plant.integrator import rk4_step
from geol1.so3 import Psi, hat

LAWS: dict[str, Any] = {"pd": pd, "pid": pid, "l1": l1, "euler_l1": euler_l1}
GAINS: dict[str, Any] = {"pd": pd.PDGains, "pid": pid.PIDGains, "l1": l1.L1Gains,
                         "euler_l1": euler_l1.EulerL1Gains}


@dataclass(frozen=True)
class Series:
    """Logged time series; arrays have shape (K, *batch, ...) with K log instants.

    t (K,) s; R, R_d, R_hat (…,3,3); Omega (…,3) rad/s; Psi, Psi_hat, Psi_tilde (eq:att_config_error,
    eq:Psitilde); e_Omega_norm, e_Omega_hat_norm, e_Omega_tilde_norm (rad/s); theta (eq:theta_def,
    from J_true and the mu actually applied), theta_hat, theta_f (N m); M (N m, after saturation);
    f (N); x, x_d (m, NED; zeros in attitude-only mode). Fields a law does not have are NaN.
    """

    t: np.ndarray
    x: np.ndarray
    x_d: np.ndarray
    R: np.ndarray
    R_d: np.ndarray
    R_hat: np.ndarray
    Omega: np.ndarray
    Psi: np.ndarray
    Psi_hat: np.ndarray
    Psi_tilde: np.ndarray
    e_Omega_norm: np.ndarray
    e_Omega_hat_norm: np.ndarray
    e_Omega_tilde_norm: np.ndarray
    theta: np.ndarray
    theta_hat: np.ndarray
    theta_f: np.ndarray
    M: np.ndarray
    f: np.ndarray

    def final(self) -> dict[str, np.ndarray]:
        return {k.name: getattr(self, k.name)[-1] for k in dataclasses.fields(self)}


def theta_fn(theta_t: Any) -> Callable[[float], np.ndarray]:
    """Normalise a disturbance spec to t -> theta_t(t) (N m, body)."""
    if theta_t is None:
        return lambda t: np.zeros(3)
    if hasattr(theta_t, "theta_t"):
        return lambda t: np.asarray(theta_t.theta_t(float(t)), dtype=float)
    if callable(theta_t):
        return lambda t: np.asarray(theta_t(t), dtype=float)
    c = np.asarray(theta_t, dtype=float)
    return lambda t: c


def _cross(a, b):
    """Batched 3-vector cross product by components (np.cross's axis handling costs ~40 us)."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


@dataclass(frozen=True)
class PlantBatch:
    """Several plants of one vehicle along the first batch axis of a batched `run_attitude`:
    element [i, ...] of the run flies plants[i] (e.g. the sweep's three added masses in one state).

    Derived (read-only): J_true, J_true_inv (k, 3, 3) kg m^2; mg_r = m_a g r_a (k, 3) N m (the
    gravity moment's arm, body); m_true (k,) kg.
    """

    plants: tuple[PlantParams, ...]

    def __post_init__(self) -> None:
        ps = tuple(self.plants)
        if not ps:
            raise ValueError("PlantBatch: needs at least one plant")
        v = ps[0].vehicle
        if any(q.vehicle != v for q in ps):
            raise ValueError("PlantBatch: every plant must share one vehicle (the law's nominal J)")
        object.__setattr__(self, "plants", ps)
        object.__setattr__(self, "J_true", np.stack([q.J_true for q in ps]))
        object.__setattr__(self, "J_true_inv", np.stack([q.J_true_inv for q in ps]))
        object.__setattr__(self, "mg_r", np.stack([q.added.m_a * v.g * np.asarray(q.added.r_a, float) for q in ps]))
        object.__setattr__(self, "m_true", np.array([q.m_true for q in ps]))

    @property
    def vehicle(self):
        return self.plants[0].vehicle

    def __len__(self) -> int:
        return len(self.plants)

    def per_element(self, a: np.ndarray, batch_ndim: int) -> np.ndarray:
        """A per-plant array (k, ...) reshaped to broadcast against a batch of rank batch_ndim."""
        return a.reshape((len(self),) + (1,) * (batch_ndim - 1) + a.shape[1:])


def _check_plant_batch(p, batch: tuple[int, ...]) -> None:
    if isinstance(p, PlantBatch) and (not batch or batch[0] != len(p)):
        raise ValueError(f"PlantBatch of {len(p)} plants needs a batch whose first axis is {len(p)}, "
                         f"got batch shape {batch}")


def gravity_moment_of(R: np.ndarray, p) -> np.ndarray:
    """m_a g (r_a x R^T e3) (N m, body) for a PlantParams or a PlantBatch (sim_plant.dynamics.gravity_moment)."""
    if isinstance(p, PlantBatch):
        return _cross(p.per_element(p.mg_r, R.ndim - 2), R[..., 2, :])
    return gravity_moment(R, p)  # sim_plant's


def _plant_consts(p):
    """(J_true^T, J_true^-T, G^T) shaped for `attitude_derivative` (per plant for a PlantBatch), with
    G = hat(m_a g r_a): the gravity moment m_a g (r_a x b) = G b is linear in b = R^T e3."""
    if isinstance(p, PlantBatch):
        return p.J_true.transpose(0, 2, 1), p.J_true_inv.transpose(0, 2, 1), hat(p.mg_r).transpose(0, 2, 1)
    mgr = (p.added.m_a * p.vehicle.g) * np.asarray(p.added.r_a, float)
    return p.J_true.T, p.J_true_inv.T, hat(mgr).T


def attitude_derivative(R, Omega, M, theta_t, p, consts=None):
    """eq:R_real, eq:Omega_real: (R_dot, Omega_dot) with J_true and theta_e (same as dynamics.derivative).

    Written by components for the batched sweep (tested equal to sim_plant.dynamics.derivative).
    `p`: PlantParams, or a PlantBatch (then the batch's first axis runs over its plants).
    `consts`: `_plant_consts(p)`, precomputed by a caller in a loop.
    """
    JtT, JtiT, GT = _plant_consts(p) if consts is None else consts
    b = R[..., 2, :]  # R^T e3
    shp = Omega.shape
    if isinstance(p, PlantBatch):  # (k, n, 3) @ (k, 3, 3): one small GEMM per plant
        k = shp[0]
        JOm = (Omega.reshape(k, -1, 3) @ JtT).reshape(shp)
        grav = (b.reshape(k, -1, 3) @ GT).reshape(shp)
        tau = M - _cross(Omega, JOm) + theta_t + grav
        Omega_dot = (tau.reshape(k, -1, 3) @ JtiT).reshape(shp)
    else:
        tau = M - _cross(Omega, Omega @ JtT) + theta_t + b @ GT
        Omega_dot = tau @ JtiT
    w0, w1, w2 = Omega[..., None, 0], Omega[..., None, 1], Omega[..., None, 2]
    c0, c1, c2 = R[..., :, 0], R[..., :, 1], R[..., :, 2]
    # R hat(w): column 0 = c1 w2 - c2 w1, column 1 = c2 w0 - c0 w2, column 2 = c0 w1 - c1 w0
    R_dot = np.stack([c1 * w2 - c2 * w1, c2 * w0 - c0 * w2, c0 * w1 - c1 * w0], axis=-1)
    return R_dot, Omega_dot


def _saturate(M, M_max):
    return M if M_max is None else np.clip(M, -M_max, M_max)


def _fields(s) -> tuple[np.ndarray, ...]:
    return tuple(getattr(s, f.name) for f in dataclasses.fields(s))


def _rebuild(template, arrays):
    return type(template)(*arrays)


class _Logger:
    def __init__(self):
        self.rows: dict[str, list] = {k.name: [] for k in dataclasses.fields(Series)}

    def add(self, **kw):
        for k, v in kw.items():
            self.rows[k].append(np.array(v, dtype=float, copy=True))

    def series(self) -> Series:
        return Series(**{k: np.stack(v) if v else np.zeros((0,)) for k, v in self.rows.items()})


def _log_attitude(log, t, R, Omega, ref, s, tel, M, theta_e, p: PlantParams, J, x, x_d, f):
    nan3 = np.full(np.shape(Omega), np.nan)
    R_hat = getattr(s, "R_hat", None)
    e_Om = np.linalg.norm(tel.e_Omega, axis=-1)
    J_true = p.per_element(p.J_true, np.ndim(R) - 2) if isinstance(p, PlantBatch) else p.J_true
    theta = l1.true_theta(tel.mu, R, Omega, ref.R_d, ref.Omega_d, ref.dOmega_d, J, J_true, theta_e)
    if isinstance(tel, l1.L1Telemetry):
        Ps_h, Ps_t = tel.Psi_hat, tel.Psi_tilde
        eh, et = np.linalg.norm(tel.e_Omega_hat, axis=-1), np.linalg.norm(tel.e_Omega_tilde, axis=-1)
        th, tf = tel.theta_hat, tel.theta_f
    elif hasattr(tel, "Psi_hat"):
        Ps_h, Ps_t = tel.Psi_hat, tel.Psi_tilde
        eh, et = tel.e_Omega_hat_norm, tel.e_Omega_tilde_norm
        th, tf = tel.theta_hat, tel.theta_f
    else:
        Ps_h = Ps_t = eh = et = np.full(np.shape(e_Om), np.nan)
        th = tf = nan3
    if R_hat is None:
        R_hat = getattr(tel, "R_hat", np.full(np.shape(R), np.nan))
    log.add(t=t, x=x, x_d=x_d, R=R, R_d=np.broadcast_to(ref.R_d, np.shape(R)), R_hat=R_hat,
            Omega=Omega, Psi=Psi(R, ref.R_d), Psi_hat=Ps_h, Psi_tilde=Ps_t, e_Omega_norm=e_Om,
            e_Omega_hat_norm=eh, e_Omega_tilde_norm=et, theta=theta, theta_hat=th, theta_f=tf,
            M=M, f=f)


def _ref_fn(R_d: Any) -> Callable[[float], AttitudeRef]:
    if callable(R_d):
        return R_d
    ref = AttitudeRef.hold(np.asarray(R_d, dtype=float))
    return lambda t: ref


def _check_steps(T_end, h, dt_ctrl, log_dt, semantics):
    if semantics not in ("continuous", "discrete"):
        raise ValueError(f"semantics must be 'continuous' or 'discrete', got {semantics!r}")
    for name, v in (("T_end", T_end), ("h", h), ("dt_ctrl", dt_ctrl), ("log_dt", log_dt)):
        if not (math.isfinite(v) and v > 0):
            raise ValueError(f"{name} must be positive, got {v!r}")
    base = h if semantics == "continuous" else dt_ctrl
    n_sub = 1
    if semantics == "discrete":
        n_sub = round(dt_ctrl / h)
        if n_sub < 1 or abs(n_sub * h - dt_ctrl) > 1e-9 * dt_ctrl:
            raise ValueError(f"h={h} must divide dt_ctrl={dt_ctrl}")
    n_steps = int(round(T_end / base))
    log_every = max(1, int(round(log_dt / base)))
    return n_steps, n_sub, log_every, base


def run_attitude(
    law: str,
    R0: np.ndarray,
    R_d: Any,
    s0: Any = None,
    *,
    gains: Any = None,
    plant: PlantParams | None = None,
    Omega0: np.ndarray | None = None,
    theta_t: Any = None,
    T_end: float = 3.0,
    semantics: str = "discrete",
    h: float | None = None,
    dt_ctrl: float = 1e-3,
    log_dt: float = 0.01,
    M_max: float | None = None,
    fast: bool | None = None,
) -> Series:
    """Attitude-only closed loop, batched over the leading dims of R0 (..., 3, 3).

    `fast`: scalar L1 runs use the float fast path (`l1_fast.deriv` / `l1_fast.step` with a float
    plant and RK4; tested equal to the readable path) — None picks it automatically when it
    applies (law "l1", unbatched, and scheme "implicit" for the discrete semantics).

    `R_d`: constant (…,3,3) or a callable t -> AttitudeRef. `s0`: the law's initial state (default:
    `law.init` at the true attitude, i.e. the reference model started at R0). `h`: plant RK4 step
    (default 1e-4 s continuous, dt_ctrl discrete).
    """
    mod = LAWS[law]
    g = GAINS[law]() if gains is None else gains
    p = PlantParams() if plant is None else plant
    J = p.vehicle.J
    J_inv = p.vehicle.J_inv
    R0 = np.asarray(R0, dtype=float)
    batch = R0.shape[:-2]
    Omega = np.zeros(batch + (3,)) if Omega0 is None else np.broadcast_to(Omega0, batch + (3,)).astype(float)
    if s0 is None:
        s0 = _default_state(law, R0, Omega, g)
    h = (1e-4 if semantics == "continuous" else dt_ctrl) if h is None else h
    n_steps, n_sub, log_every, base = _check_steps(T_end, h, dt_ctrl, log_dt, semantics)
    ref_at = _ref_fn(R_d)
    th_at = theta_fn(theta_t)
    can_fast = law == "l1" and R0.ndim == 2 and (semantics == "continuous" or g.scheme == "implicit")
    if fast is None:
        fast = can_fast
    if fast and not can_fast:
        raise ValueError("fast path: needs law 'l1', one vehicle, and scheme 'implicit' when discrete")
    if fast:
        return _run_l1_fast(R0, Omega, s0, g, p, ref_at, th_at, R_d, theta_t, n_steps, n_sub,
                            log_every, base, h, dt_ctrl, semantics, M_max)
    zeros3 = np.zeros(batch + (3,))
    _check_plant_batch(p, batch)
    m_true = p.per_element(p.m_true, len(batch)) if isinstance(p, PlantBatch) else p.m_true
    f_hover = np.broadcast_to(m_true * p.vehicle.g, batch).copy()
    kw = {"J_inv": J_inv} if law in ("l1", "euler_l1") else {}
    log = _Logger()
    R, s = R0.copy(), s0
    so3 = (0,) + tuple(2 + i for i in _so3_slots(mod, s0))

    def log_now(t, R, Omega, s, M_applied=None):
        ref = ref_at(t)
        _, M, tel = mod.deriv(s, AttitudeMeas(R, Omega), ref, g, J, **kw)
        M = _saturate(M, M_max) if M_applied is None else M_applied
        th_e = th_at(t) + gravity_moment_of(R, p)
        _log_attitude(log, t, R, Omega, ref, s, tel, M, th_e, p, J, zeros3, zeros3, f_hover)

    pc = _plant_consts(p)
    if semantics == "continuous":
        def F(t, y):
            R, Omega = y[0], y[1]
            sc = _rebuild(s0, y[2:])
            sd, M, _ = mod.deriv(sc, AttitudeMeas(R, Omega), ref_at(t), g, J, **kw)
            M = _saturate(M, M_max)
            Rd, Od = attitude_derivative(R, Omega, M, th_at(t), p, pc)
            return (Rd, Od) + _fields(sd)

        y = (R, Omega) + _fields(s)
        for k in range(n_steps + 1):
            t = k * base
            if k % log_every == 0:
                log_now(t, y[0], y[1], _rebuild(s0, y[2:]))
            if k == n_steps:
                break
            y = rk4_step(F, t, y, h, so3)
        return log.series()

    # discrete: controller tick, ZOH, plant RK4 sub-steps
    for k in range(n_steps + 1):
        t = k * base
        ref = ref_at(t)
        s_next, M, tel = mod.step(s, AttitudeMeas(R, Omega), ref, g, J, dt_ctrl, **kw)
        M = _saturate(M, M_max)
        if k % log_every == 0:
            th_e = th_at(t) + gravity_moment_of(R, p)
            _log_attitude(log, t, R, Omega, ref, s, tel, M, th_e, p, J, zeros3, zeros3, f_hover)
        if k == n_steps:
            break
        for j in range(n_sub):
            tj = t + j * h
            def Fp(tt, y, M=M):
                return attitude_derivative(y[0], y[1], M, th_at(tt), p, pc)
            R, Omega = rk4_step(Fp, tj, (R, Omega), h, (0,))
        s = s_next
    return log.series()


def _flat(a) -> tuple:
    return tuple(np.asarray(a, dtype=float).reshape(-1).tolist())


def _reortho9(R) -> tuple:
    """One polar Newton step R (3I - R^T R)/2 on a flat 3x3 (as geol1.so3.reorthonormalize_fast)."""
    a, b, c, d, e, f, g, h, i = R
    # S = R^T R
    s00 = a * a + d * d + g * g
    s01 = a * b + d * e + g * h
    s02 = a * c + d * f + g * i
    s11 = b * b + e * e + h * h
    s12 = b * c + e * f + h * i
    s22 = c * c + f * f + i * i
    t00, t11, t22 = 1.5 - 0.5 * s00, 1.5 - 0.5 * s11, 1.5 - 0.5 * s22
    t01, t02, t12 = -0.5 * s01, -0.5 * s02, -0.5 * s12
    return (a * t00 + b * t01 + c * t02, a * t01 + b * t11 + c * t12, a * t02 + b * t12 + c * t22,
            d * t00 + e * t01 + f * t02, d * t01 + e * t11 + f * t12, d * t02 + e * t12 + f * t22,
            g * t00 + h * t01 + i * t02, g * t01 + h * t11 + i * t12, g * t02 + h * t12 + i * t22)


def _plant_fast(p: PlantParams):
    """Float twin of `attitude_derivative` (eq:R_real, eq:Omega_real)."""
    Jt = _flat(p.J_true)
    Jti = _flat(p.J_true_inv)
    mg = p.added.m_a * p.vehicle.g
    ra0, ra1, ra2 = _flat(p.added.r_a)
    T00, T01, T02, T10, T11, T12, T20, T21, T22 = Jt
    K00, K01, K02, K10, K11, K12, K20, K21, K22 = Jti

    def f(R, W, M, th):
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = R
        w0, w1, w2 = W
        j0 = T00 * w0 + T01 * w1 + T02 * w2
        j1 = T10 * w0 + T11 * w1 + T12 * w2
        j2 = T20 * w0 + T21 * w1 + T22 * w2
        # b = R^T e3 = third row of R; gravity moment m_a g (r_a x b)
        u0 = M[0] - (w1 * j2 - w2 * j1) + th[0] + mg * (ra1 * r22 - ra2 * r21)
        u1 = M[1] - (w2 * j0 - w0 * j2) + th[1] + mg * (ra2 * r20 - ra0 * r22)
        u2 = M[2] - (w0 * j1 - w1 * j0) + th[2] + mg * (ra0 * r21 - ra1 * r20)
        return (
            r01 * w2 - r02 * w1, r02 * w0 - r00 * w2, r00 * w1 - r01 * w0,
            r11 * w2 - r12 * w1, r12 * w0 - r10 * w2, r10 * w1 - r11 * w0,
            r21 * w2 - r22 * w1, r22 * w0 - r20 * w2, r20 * w1 - r21 * w0,
            K00 * u0 + K01 * u1 + K02 * u2, K10 * u0 + K11 * u1 + K12 * u2,
            K20 * u0 + K21 * u1 + K22 * u2,
        )

    return f


def _plant_full_fast(p: PlantParams):
    """Float twin of sim_plant.dynamics.derivative on (x, v, R, Omega) flat (3 + 3 + 9 + 3)."""
    att = _plant_fast(p)
    g = p.vehicle.g
    im = 1.0 / p.m_true

    def f(y, fthr, M, th, Fx):
        R = y[6:15]
        a0 = -fthr * im * R[2]
        a1 = -fthr * im * R[5]
        a2 = g - fthr * im * R[8]
        if Fx is not None:
            a0, a1, a2 = a0 + Fx[0] * im, a1 + Fx[1] * im, a2 + Fx[2] * im
        return (y[3], y[4], y[5], a0, a1, a2) + att(R, y[15:18], M, th)

    return f


def _rk4_flat(F, t, y, h):
    k1 = F(t, y)
    hh = 0.5 * h
    k2 = F(t + hh, [a + hh * k for a, k in zip(y, k1)])
    k3 = F(t + hh, [a + hh * k for a, k in zip(y, k2)])
    k4 = F(t + h, [a + h * k for a, k in zip(y, k3)])
    h6 = h / 6.0
    return [a + h6 * (p + 2.0 * q + 2.0 * r + s) for a, p, q, r, s in zip(y, k1, k2, k3, k4)]


def _run_l1_fast(R0, Omega0, s0, g, p, ref_at, th_at, R_d, theta_t, n_steps, n_sub, log_every,
                 base, h, dt_ctrl, semantics, M_max):
    from geol1.onboard.attitude import l1_fast

    J = p.vehicle.J
    plant = _plant_fast(p)
    const_ref = not callable(R_d)
    const_th = not (callable(theta_t) or hasattr(theta_t, "theta_t"))

    def ref_flat(t):
        r = ref_at(t)
        return _flat(r.R_d), _flat(r.Omega_d), _flat(r.dOmega_d)

    def th_flat(t):
        return _flat(th_at(t))

    ref0 = ref_flat(0.0) if const_ref else None
    th0 = th_flat(0.0) if const_th else None
    lo, hi = (-M_max, M_max) if M_max is not None else (None, None)

    def sat(M):
        if M_max is None:
            return M
        return tuple(min(max(m, lo), hi) for m in M)

    log = _Logger()
    zeros3 = np.zeros(3)
    f_hover = p.m_true * p.vehicle.g

    def log_now(t, R, W, x, M):
        Ra, Wa = np.array(R).reshape(3, 3), np.array(W)
        s = l1_fast.state_to(x)
        ref = ref_at(t)
        _, _, tel = l1.deriv(s, AttitudeMeas(Ra, Wa), ref, g, J, p.vehicle.J_inv)
        th_e = th_at(t) + gravity_moment(Ra, p)
        _log_attitude(log, t, Ra, Wa, ref, s, tel, np.array(M), th_e, p, J, zeros3, zeros3, f_hover)

    R, W = _flat(R0), _flat(Omega0)
    x = l1_fast.state_from(s0)
    if semantics == "continuous":
        c = l1_fast.compile_gains(g, J, h, for_deriv=True)
        deriv = l1_fast.deriv

        def F(t, y):
            Rd, Od, dOd = ref0 if const_ref else ref_flat(t)
            xd, M, _ = deriv(y[12:], y[0:9], y[9:12], Rd, Od, dOd, c)
            pd_ = plant(y[0:9], y[9:12], sat(M), th0 if const_th else th_flat(t))
            return pd_ + xd

        y = list(R + W + x)
        for k in range(n_steps + 1):
            t = k * base
            if k % log_every == 0:
                Rd, Od, dOd = ref0 if const_ref else ref_flat(t)
                _, M, _ = deriv(tuple(y[12:]), y[0:9], y[9:12], Rd, Od, dOd, c)
                log_now(t, y[0:9], y[9:12], tuple(y[12:]), sat(M))
            if k == n_steps:
                break
            y = _rk4_flat(F, t, y, h)
            y[0:9] = _reortho9(y[0:9])
            y[12:21] = _reortho9(y[12:21])
        return log.series()

    c = l1_fast.compile_gains(g, J, dt_ctrl)
    step = l1_fast.step
    for k in range(n_steps + 1):
        t = k * base
        Rd, Od, dOd = ref0 if const_ref else ref_flat(t)
        xn, M, ok = step(x, R, W, Rd, Od, dOd, c)
        M = sat(M)
        if k % log_every == 0:
            log_now(t, R, W, x, M)
        if k == n_steps:
            break
        y = list(R + W)
        for j in range(n_sub):
            tj = t + j * h

            def Fp(tt, yy, M=M):
                return plant(yy[0:9], yy[9:12], M, th0 if const_th else th_flat(tt))

            y = _rk4_flat(Fp, tj, y, h)
            y[0:9] = _reortho9(y[0:9])
        R, W = tuple(y[0:9]), tuple(y[9:12])
        x = xn
    return log.series()


def _so3_slots(mod, s) -> tuple[int, ...]:
    """Indices of the SO(3) fields of a law's state (the state type's, else the module's)."""
    return tuple(getattr(s, "SO3_SLOTS", getattr(mod, "SO3_SLOTS", ())))


def _default_state(law: str, R0, Omega0, g=None):
    if law == "l1":
        return l1.init(R0, Omega0)
    if law == "euler_l1":
        return euler_l1.init(R0, Omega0, g)
    if law == "pid":
        return pid.init(R0.shape[:-2])
    return pd.init()


# --- full loop: trajectory -> position law -> thrust vector -> R_d -> attitude law -> plant --------


def _pos_arrays(ps) -> tuple[np.ndarray, ...]:
    return (ps.v_hat, ps.sigma_hat, ps.sigma_f)


def run_full(
    law: str,
    trajectory: Any,
    *,
    plant: PlantParams | None = None,
    gains: Any = None,
    pos_gains: Any = None,
    x0: np.ndarray | None = None,
    v0: np.ndarray | None = None,
    R0: np.ndarray | None = None,
    Omega0: np.ndarray | None = None,
    s0: Any = None,
    theta_t: Any = None,
    F_ext: Any = None,
    T_end: float = 10.0,
    semantics: str = "continuous",
    h: float | None = None,
    dt_ctrl: float = 1e-3,
    dt_pos: float | None = None,
    log_dt: float = 0.01,
    M_max: float | None = None,
    fast: bool | None = None,
) -> Series:
    """One vehicle, full loop (module docstring). `trajectory`: a ground.trajectories.Trajectory.

    x0 defaults to x_d(0), v0 to v_d(0), R0 to I; `s0` is the attitude law's initial state
    (default: reference model at R0). `pos_gains`: ground.position.PositionGains (paper k_x = 4,
    k_v = 3.2, with its position L1). Discrete semantics: attitude law every dt_ctrl, position
    law every dt_pos (default dt_ctrl; a multiple of it), both ZOH; the onboard computes
    f = -F . R e3 (eq:f) from the held thrust vector at each attitude tick. `F_ext`: optional
    external force (N, inertial) as an array, callable of t, or object with `.F_ext(t)`.
    `fast` (default: when law is "l1", and scheme "implicit" if discrete) uses l1_fast for the
    attitude law (tested equal to l1).
    """
    from geol1.ground import position as gp
    from geol1.onboard.attitude import l1_fast

    mod = LAWS[law]
    g = GAINS[law]() if gains is None else gains
    p = PlantParams() if plant is None else plant
    veh = p.vehicle
    J = veh.J
    pg = gp.PositionGains() if pos_gains is None else pos_gains
    r0 = trajectory.ref(0.0)
    x = np.array(r0.x_d if x0 is None else x0, dtype=float)
    v = np.array(r0.v_d if v0 is None else v0, dtype=float)
    R = np.eye(3) if R0 is None else np.array(R0, dtype=float)
    Om = np.zeros(3) if Omega0 is None else np.array(Omega0, dtype=float)
    s = _default_state(law, R, Om, g) if s0 is None else s0
    h = (1e-4 if semantics == "continuous" else dt_ctrl) if h is None else h
    n_steps, n_sub, log_every, base = _check_steps(T_end, h, dt_ctrl, log_dt, semantics)
    dt_pos = dt_ctrl if dt_pos is None else dt_pos
    pos_every = round(dt_pos / dt_ctrl)
    if semantics == "discrete" and (pos_every < 1 or abs(pos_every * dt_ctrl - dt_pos) > 1e-9 * dt_pos):
        raise ValueError(f"dt_pos={dt_pos} must be a multiple of dt_ctrl={dt_ctrl}")
    can_fast = law == "l1" and (semantics == "continuous" or g.scheme == "implicit")
    fast = can_fast if fast is None else fast
    if fast and not can_fast:
        raise ValueError("fast path: needs law 'l1' and scheme 'implicit' when discrete")
    th_at = theta_fn(theta_t)
    if F_ext is None:
        Fx_at = None
    elif hasattr(F_ext, "F_ext"):
        Fx_at = lambda t: F_ext.F_ext(t)  # noqa: E731
    else:
        Fx_at = theta_fn(F_ext)
    kw = {"J_inv": veh.J_inv} if law == "l1" else {}
    ps = gp.position_init(gp.PositionMeas(x, v), pg)
    log = _Logger()
    c = None
    if fast:
        c = l1_fast.compile_gains(g, J, dt_ctrl, for_deriv=semantics == "continuous")

    def att_ref(sp):
        return AttitudeRef(np.asarray(sp.R_d, float), np.asarray(sp.Omega_d, float),
                           np.asarray(sp.dOmega_d, float))

    def log_now(t, x, v, R, Om, s, ps, sp, M_applied):
        aref = att_ref(sp)
        _, _, tel = mod.deriv(s, AttitudeMeas(R, Om), aref, g, J, **kw)
        th_e = th_at(t) + gravity_moment(R, p)
        f = float(gp.thrust_magnitude(sp.F, R))
        _log_attitude(log, t, R, Om, aref, s, tel, M_applied, th_e, p, J, x,
                      trajectory.ref(t).x_d, f)

    na = len(_fields(s))
    so3 = (2,) + tuple(4 + i for i in _so3_slots(mod, s))

    if semantics == "continuous":
        fplant_c = _plant_full_fast(p)

        def att_deriv(sa, R, Om, aref):
            if fast:
                xd, M, _ = l1_fast.deriv(
                    _flat(sa.R_hat) + _flat(sa.Omega_hat) + _flat(sa.theta_hat) + _flat(sa.theta_f),
                    _flat(R), _flat(Om), _flat(aref.R_d), _flat(aref.Omega_d), _flat(aref.dOmega_d), c)
                a = np.array(xd)
                return (a[:9].reshape(3, 3), a[9:12], a[12:15], a[15:18]), np.array(M)
            sd, M, _ = mod.deriv(sa, AttitudeMeas(R, Om), aref, g, J, **kw)
            return _fields(sd), M

        def F(t, y):
            x, v, R, Om = y[:4]
            sa = _rebuild(s, y[4:4 + na])
            psd = gp.PositionState(*y[4 + na:])
            sdp, sp, _ = gp.position_deriv(psd, gp.PositionMeas(x, v), trajectory.ref(t), pg, veh)
            ad, M = att_deriv(sa, R, Om, att_ref(sp))
            M = _saturate(M, M_max)
            f = gp.thrust_magnitude(sp.F, R)
            Fx = None if Fx_at is None else Fx_at(t)
            # float plant (tested equal to sim_plant.dynamics.derivative)
            q = np.array(fplant_c(_flat(x) + _flat(v) + _flat(R) + _flat(Om), float(f),
                                  _flat(M), _flat(th_at(t)), None if Fx is None else _flat(Fx)))
            pdv = (q[0:3], q[3:6], q[6:15].reshape(3, 3), q[15:18])
            return tuple(pdv) + tuple(ad) + (sdp.v_hat, sdp.sigma_hat, sdp.sigma_f)

        y = (x, v, R, Om) + _fields(s) + _pos_arrays(ps)
        for k in range(n_steps + 1):
            t = k * base
            if k % log_every == 0:
                x, v, R, Om = y[:4]
                sa = _rebuild(s, y[4:4 + na])
                psd = gp.PositionState(*y[4 + na:])
                _, sp, _ = gp.position_deriv(psd, gp.PositionMeas(x, v), trajectory.ref(t), pg, veh)
                _, M = att_deriv(sa, R, Om, att_ref(sp))
                log_now(t, x, v, R, Om, sa, psd, sp, _saturate(M, M_max))
            if k == n_steps:
                break
            y = rk4_step(F, t, y, h, so3)
        return log.series()

    # discrete semantics
    fplant = _plant_full_fast(p)
    sp = None
    xa = l1_fast.state_from(s) if fast else None
    for k in range(n_steps + 1):
        t = k * base
        if k % pos_every == 0:
            ps, sp, _ = gp.position_step(ps, gp.PositionMeas(x, v), trajectory.ref(t), pg, veh, dt_pos)
        aref = att_ref(sp)
        if fast:
            xn, Mt, ok = l1_fast.step(xa, _flat(R), _flat(Om), _flat(aref.R_d), _flat(aref.Omega_d),
                                      _flat(aref.dOmega_d), c)
            M = np.array(Mt)
            s = l1_fast.state_to(xa)
        else:
            s_next, M, _ = mod.step(s, AttitudeMeas(R, Om), aref, g, J, dt_ctrl, **kw)
        M = _saturate(M, M_max)
        f = gp.thrust_magnitude(sp.F, R)
        if k % log_every == 0:
            log_now(t, x, v, R, Om, s, ps, sp, M)
        if k == n_steps:
            break
        # float plant (tested equal to sim_plant.dynamics.derivative)
        yl = list(_flat(x) + _flat(v) + _flat(R) + _flat(Om))
        Mf, ff = tuple(float(m) for m in M), float(f)
        for j in range(n_sub):
            tj = t + j * h

            def Fq(tt, y, Mf=Mf, ff=ff):
                return fplant(y, ff, Mf, _flat(th_at(tt)), None if Fx_at is None else _flat(Fx_at(tt)))

            yl = _rk4_flat(Fq, tj, yl, h)
            yl[6:15] = _reortho9(yl[6:15])
        x, v = np.array(yl[0:3]), np.array(yl[3:6])
        R, Om = np.array(yl[6:15]).reshape(3, 3), np.array(yl[15:18])
        if fast:
            xa = xn
        else:
            s = s_next
    return log.series()
