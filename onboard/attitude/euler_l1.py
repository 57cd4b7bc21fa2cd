"""Euler-angle (ZYX) L1 adaptive attitude law, for the paper's Sec. V-B comparison (Fig. 6).

The paper gives no equations for it ("an Euler L1 control consists of a reference model and a
true model, with the control moment computed using Euler angles and body-rates. The L1
adaptation is implemented by considering a Lyapunov candidate for the Euler dynamics"). This is
the same construction as the geometric law (`l1`) with the attitude written as eta = (roll phi,
pitch theta, yaw psi), R = Rz(psi) Ry(theta) Rx(phi) (`geol1.so3.euler_zyx_to_R`), and every
error a *plain difference of angles* — all `# not in paper`, mirroring Section IV term by term:

    Omega = W(eta) eta_dot,  W = [[1, 0, -s_th], [0, c_ph, s_ph c_th], [0, -s_ph, c_ph c_th]]
    true model in Euler coordinates:  J eta_ddot = mu + sigma   (sigma: all uncertainty)
    reference model:  J eta_hat_ddot = mu_hat,
        mu_hat = J eta_d_ddot - k_R_hat e_eta_hat - k_Omega_tilde e_w_hat + sigma_hat - sigma_f
    true-model input:
        mu = J eta_d_ddot - k_R_hat e_eta_hat - k_Omega_tilde e_w_hat - sigma_f
             + k_R_tilde e_eta_tilde + k_Omega_tilde e_w_tilde
    so that J e_w_tilde_dot = -k_R_tilde e_eta_tilde - k_Omega_tilde e_w_tilde + sigma_tilde, and the
    Lyapunov candidate V = 1/2 e_w~.J e_w~ + k_R_tilde/2 |e_eta~|^2 + c e_eta~.e_w~ + 1/2 s~^T G^-1 s~
    gives the adaptation  sigma_hat_dot = Proj_Gamma(sigma_hat, y),  y = -(e_w_tilde + c J^-1 e_eta_tilde)
    (the geometric y of eq:y with P = I), C(s) = a/(s + a) on sigma_hat.
    moment (feedback linearisation through the kinematics, nominal J):
        M = Omega x J Omega + J (W(eta) J^-1 mu + W_dot(eta, eta_dot) eta_dot)
with e_eta_hat = eta_hat - eta_d, e_w_hat = eta_hat_dot - eta_d_dot, e_eta_tilde = eta_hat - eta,
e_w_tilde = eta_hat_dot - eta_dot, eta = R_to_euler_zyx(R) (roll, yaw in (-pi, pi], pitch in
[-pi/2, pi/2]), eta_dot = W(eta)^-1 Omega; eta_d, eta_d_dot, eta_d_ddot from (R_d, Omega_d, dOmega_d).

Where the reference model evolves (`EulerL1Gains.reference`):
  * "so3" (default): on SO(3), eq:R_ref, eq:Om_ref, R_hat_dot = R_hat Omega_hat^,
    J Omega_hat_dot = M_hat - Omega_hat x J Omega_hat, with the Euler-angle moment
    M_hat = Omega_hat x J Omega_hat + J (W(eta_hat) J^-1 mu_hat + W_dot eta_hat_dot); the law reads
    the reference model's angles from R_hat exactly as it reads the true model's from R (wrapped),
    eta_hat = R_to_euler_zyx(R_hat), eta_hat_dot = W(eta_hat)^-1 Omega_hat. State `EulerL1SO3State`.
  * "euler": integrated in Euler coordinates, J eta_hat_ddot = mu_hat, its angles never wrapped
    (roll-only runs stay 1-D and linear). State `EulerL1State`.
  Why "so3" is the default: Sec. V-B says "in order to keep the comparison fair and avoid
  singularities, both controllers are simulated with the geometric rotational dynamics in
  eq:R-eq:Omega" and that the Euler L1, like the geometric one, "consists of a reference model and a
  true model, with the control moment computed using Euler angles and body-rates". Read literally,
  both models are rotational dynamics on SO(3) and only the *law* works in Euler angles; an
  Euler-coordinate reference model would itself carry the W(eta) singularity the sentence avoids.
  Away from the wrap both options are the same law (tested: equal derivatives, ticks equal to
  O(dt^2)). The discrete ticks advance the stiff (eta_hat_dot, sigma_hat) pair as the "euler"
  option does (implicit: one 3x3 solve with the angles frozen), then map the new Euler rate w+ to
  Omega_hat+ = Omega_hat + W (w+ - eta_hat_dot) + dt W_dot eta_hat_dot and R_hat+ = R_hat exp(dt Omega_hat+).

Where it could fail, and why (nothing is planted): the measured angles wrap at +-180 deg, so when a
model crosses roll = 180 deg the plain difference e_eta_tilde jumps by 2 pi and the feedback pushes
the long way round (with "euler" the unwrapped reference model and the wrapped true model also
disagree by 2 pi for the same attitude); W is singular at pitch +-90 deg (tan, 1/cos blow up); and
k |delta eta| is not a metric on SO(3), so large errors get gains unlike the geometric law's.
What the paper's sweep (fig:evsg1, roll-only starts in [0, 179] deg) shows with either option,
measured (tools/reproduce, tests/tools/test_reproduce_runs.py): no failure. Neither model crosses
roll = 180 deg: with the paper's gains the roll loop is overdamped (zeta = k_Omega / (2 sqrt(k_R J_xx))
= 1.06), and the fast adaptation (Gamma = 1e6 drives y -> 0, i.e. e_w_tilde ~ -c J^-1 e_eta_tilde)
pulls the reference model towards the true model at first order (~c / J_xx = 5.7 1/s), so both slide
towards roll 0 from the same side (on the 10 x 10 x 3 grid logged every 2 ms: 0 crossings in 300
runs, |roll_hat| at most 21 deg beyond max(phi(0), phi_hat(0)), pitch at most 48 deg at m_a = 0.5,
sigma_hat reaching the 20 N m bound). Same gains, projection and discrete schemes as `l1`
(`L1Gains`; "pwc" is not offered here). Batchable.

Bad input (or a non-finite moment from the singular kinematics): M = 0, previous state kept,
`tel.valid = False`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from functools import cached_property
from typing import ClassVar

import numpy as np
from geol1.onboard.attitude.l1 import L1Gains, _solve3, lowpass_step, proj_ball, proj_gamma
from geol1.onboard.attitude.pd import T, mv
from geol1.onboard.attitude.types import AttitudeMeas, AttitudeRef, sanitize

from geol1.config import require
from geol1.so3 import Psi, R_to_euler_zyx, e_Omega, e_R, euler_zyx_to_R, exp, hat

KINEMATICS = ("exact", "small_angle")
REFERENCES = ("so3", "euler")


@dataclass(frozen=True)
class EulerL1Gains(L1Gains):
    """Same fields and defaults as `L1Gains`; `scheme` in implicit | semi_implicit | euler.

    `reference`: "so3" (default) or "euler", see the module docstring.
    `kinematics`: "exact" (default) maps through W(eta) and W_dot as in the module docstring;
    "small_angle" is the common near-hover Euler model (eta_dot = Omega, W = I, W_dot = 0, also for
    the desired trajectory), offered for comparison.
    """

    kinematics: str = "exact"
    reference: str = "so3"  # where the reference model evolves; module docstring

    def __post_init__(self) -> None:
        super().__post_init__()
        require(self.scheme != "pwc", "scheme", "pwc is not offered for the Euler L1 law")
        require(self.kinematics in KINEMATICS, "kinematics",
                f"must be one of {KINEMATICS}, got {self.kinematics!r}")
        require(self.reference in REFERENCES, "reference",
                f"must be one of {REFERENCES}, got {self.reference!r}")


@dataclass(frozen=True)
class EulerL1State:
    """reference = "euler": eta_hat, eta_hat_dot (rad, rad/s; reference model in Euler coordinates,
    unwrapped), sigma_hat, sigma_f (N m)."""

    eta_hat: np.ndarray
    eta_hat_dot: np.ndarray
    sigma_hat: np.ndarray
    sigma_f: np.ndarray

    SO3_SLOTS: ClassVar[tuple[int, ...]] = ()


@dataclass(frozen=True)
class EulerL1SO3State:
    """reference = "so3": reference model R_hat (..., 3, 3) (body -> inertial) and body rate
    Omega_hat (..., 3) rad/s, on SO(3) as eq:R_ref, eq:Om_ref; sigma_hat, sigma_f (N m)."""

    R_hat: np.ndarray
    Omega_hat: np.ndarray
    sigma_hat: np.ndarray
    sigma_f: np.ndarray

    SO3_SLOTS: ClassVar[tuple[int, ...]] = (0,)  # R_hat, for the integrator


class EulerL1Telemetry:
    """Geometric errors for comparison (e_R, e_Omega, Psi vs R_d; Psi_hat, Psi_tilde of R_hat) and
    the law's own: mu (N m, the moment-space mu of eq:Mactual equivalent to M, for theta of
    eq:theta_def), R_hat (reference model's attitude), e_Omega_hat_norm, e_Omega_tilde_norm (rad/s),
    e_eta_tilde (rad), theta_hat = sigma_hat, theta_f = sigma_f (N m), valid.

    Every field but e_eta_tilde, theta_hat, theta_f and valid is computed on first access (a 1 kHz
    loop that logs at 100 Hz reads it one tick in ten; pure speed). The state, measurement and
    setpoint arrays are held, not copied: mutate none of them in place before reading a field.
    """

    def __init__(self, s, meas: AttitudeMeas, ref: AttitudeRef, e_eta_tilde, M, J, ok):
        self._s, self._meas, self._ref, self._M, self._J = s, meas, ref, M, J
        self.e_eta_tilde, self.theta_hat, self.theta_f, self.valid = e_eta_tilde, s.sigma_hat, s.sigma_f, ok

    @cached_property
    def R_hat(self) -> np.ndarray:
        s = self._s
        if isinstance(s, EulerL1SO3State):
            return s.R_hat
        return euler_zyx_to_R(s.eta_hat[..., 0], s.eta_hat[..., 1], s.eta_hat[..., 2])

    @cached_property
    def _Omega_hat(self) -> np.ndarray:
        s = self._s
        return s.Omega_hat if isinstance(s, EulerL1SO3State) else mv(W_mat(s.eta_hat), s.eta_hat_dot)

    @cached_property
    def e_R(self) -> np.ndarray:
        return e_R(self._meas.R, self._ref.R_d)

    @cached_property
    def e_Omega(self) -> np.ndarray:
        return e_Omega(self._meas.R, self._meas.Omega, self._ref.R_d, self._ref.Omega_d)

    @cached_property
    def Psi(self) -> np.ndarray:
        return Psi(self._meas.R, self._ref.R_d)

    @cached_property
    def mu(self) -> np.ndarray:
        R, Omega, ref, J = self._meas.R, self._meas.Omega, self._ref, self._J
        RtRd = T(R) @ ref.R_d
        return (self._M - np.cross(Omega, mv(J, Omega))
                + mv(J, np.cross(Omega, mv(RtRd, ref.Omega_d)) - mv(RtRd, ref.dOmega_d)))

    @cached_property
    def Psi_hat(self) -> np.ndarray:
        return Psi(self.R_hat, self._ref.R_d)

    @cached_property
    def Psi_tilde(self) -> np.ndarray:
        return Psi(self.R_hat, self._meas.R)

    @cached_property
    def e_Omega_hat_norm(self) -> np.ndarray:
        return np.linalg.norm(e_Omega(self.R_hat, self._Omega_hat, self._ref.R_d, self._ref.Omega_d), axis=-1)

    @cached_property
    def e_Omega_tilde_norm(self) -> np.ndarray:
        return np.linalg.norm(self._Omega_hat - mv(T(self.R_hat) @ self._meas.R, self._meas.Omega), axis=-1)


def W_mat(eta: np.ndarray) -> np.ndarray:
    """Omega = W(eta) eta_dot for ZYX angles (..., 3) -> (..., 3, 3)."""
    ph, th = eta[..., 0], eta[..., 1]
    cp, sp, ct, st = np.cos(ph), np.sin(ph), np.cos(th), np.sin(th)
    z, o = np.zeros_like(ph), np.ones_like(ph)
    return np.stack([np.stack([o, z, -st], -1), np.stack([z, cp, sp * ct], -1),
                     np.stack([z, -sp, cp * ct], -1)], -2)


def W_inv(eta: np.ndarray) -> np.ndarray:
    """eta_dot = W^-1 Omega (singular at pitch +-pi/2)."""
    ph, th = eta[..., 0], eta[..., 1]
    cp, sp, ct, tt = np.cos(ph), np.sin(ph), np.cos(th), np.tan(th)
    z, o = np.zeros_like(ph), np.ones_like(ph)
    return np.stack([np.stack([o, sp * tt, cp * tt], -1), np.stack([z, cp, -sp], -1),
                     np.stack([z, sp / ct, cp / ct], -1)], -2)


def W_dot(eta: np.ndarray, eta_dot: np.ndarray) -> np.ndarray:
    """d/dt W(eta(t))."""
    ph, th = eta[..., 0], eta[..., 1]
    dph, dth = eta_dot[..., 0], eta_dot[..., 1]
    cp, sp, ct, st = np.cos(ph), np.sin(ph), np.cos(th), np.sin(th)
    z = np.zeros_like(ph)
    return np.stack([
        np.stack([z, z, -ct * dth], -1),
        np.stack([z, -sp * dph, cp * ct * dph - sp * st * dth], -1),
        np.stack([z, -cp * dph, -sp * ct * dph - cp * st * dth], -1),
    ], -2)


def _trig(eta: np.ndarray):
    """(cos phi, sin phi, cos theta, sin theta) of ZYX angles (..., 3)."""
    ph, th = eta[..., 0], eta[..., 1]
    return np.cos(ph), np.sin(ph), np.cos(th), np.sin(th)


# By components (the batched sweep's hot path; tested equal to W_mat, W_inv, W_dot):


def W_apply(tr, v: np.ndarray) -> np.ndarray:
    """W(eta) v, tr = _trig(eta)."""
    cp, sp, ct, st = tr
    v0, v1, v2 = v[..., 0], v[..., 1], v[..., 2]
    return np.stack([v0 - st * v2, cp * v1 + sp * ct * v2, cp * ct * v2 - sp * v1], -1)


def W_inv_apply(tr, v: np.ndarray) -> np.ndarray:
    """W(eta)^-1 v, tr = _trig(eta) (singular at pitch +-pi/2)."""
    cp, sp, ct, st = tr
    v0, v1, v2 = v[..., 0], v[..., 1], v[..., 2]
    q = (sp * v1 + cp * v2) / ct
    return np.stack([v0 + st * q, cp * v1 - sp * v2, q], -1)


def W_dot_apply(tr, eta_dot: np.ndarray, v: np.ndarray) -> np.ndarray:
    """W_dot(eta, eta_dot) v, tr = _trig(eta)."""
    cp, sp, ct, st = tr
    dph, dth = eta_dot[..., 0], eta_dot[..., 1]
    v1, v2 = v[..., 1], v[..., 2]
    a, b = ct * dph, st * dth
    return np.stack([-ct * dth * v2, cp * (a * v2) - sp * (dph * v1 + b * v2),
                     -cp * (dph * v1 + b * v2) - sp * (a * v2)], -1)


def _Jv(J: np.ndarray, v: np.ndarray) -> np.ndarray:
    """J v for one shared 3x3 J (a BLAS product) or a batch of them."""
    return v @ J.T if J.ndim == 2 else mv(J, v)


def init(R_hat: np.ndarray, Omega_hat: np.ndarray | None = None,
         g: EulerL1Gains | None = None) -> EulerL1State | EulerL1SO3State:
    """Reference model at R_hat (body rate Omega_hat, rad/s; default at rest); estimates zero.

    The state type follows `g.reference` (default gains: "so3"): `EulerL1SO3State(R_hat, Omega_hat)`
    for "so3", `EulerL1State(eta(R_hat), W^-1 Omega_hat)` for "euler".
    """
    reference = EulerL1Gains().reference if g is None else g.reference
    R_hat = np.array(R_hat, dtype=float)
    z = np.zeros(R_hat.shape[:-1])
    Om = z.copy() if Omega_hat is None else np.broadcast_to(np.asarray(Omega_hat, float), z.shape).copy()
    if reference == "so3":
        return EulerL1SO3State(R_hat, Om, z.copy(), z.copy())
    eta = R_to_euler_zyx(R_hat)
    return EulerL1State(eta, W_inv_apply(_trig(eta), Om), z.copy(), z.copy())


def _check_state(s, g: L1Gains) -> None:
    want = EulerL1SO3State if getattr(g, "reference", "so3") == "so3" else EulerL1State
    if not isinstance(s, want):
        raise TypeError(f"reference={getattr(g, 'reference', 'so3')!r} needs a {want.__name__}, "
                         f"got {type(s).__name__} (build it with euler_l1.init(R_hat, g=gains))")


def _desired(ref: AttitudeRef, small_angle: bool = False):
    eta_d = R_to_euler_zyx(ref.R_d)
    if small_angle:
        return eta_d, ref.Omega_d, ref.dOmega_d
    tr = _trig(eta_d)
    eta_d_dot = W_inv_apply(tr, ref.Omega_d)
    eta_d_ddot = W_inv_apply(tr, ref.dOmega_d - W_dot_apply(tr, eta_d_dot, eta_d_dot))
    return eta_d, eta_d_dot, eta_d_ddot


def _ref_angles(s, small: bool):
    """(eta_hat, eta_hat_dot, trig) of the reference model: its own unwrapped coordinates ("euler"),
    or measured from R_hat and Omega_hat like the true model's ("so3": wrapped, eta_dot = W^-1 Omega)."""
    if isinstance(s, EulerL1SO3State):
        eta_hat = R_to_euler_zyx(s.R_hat)
        tr = _trig(eta_hat)
        return eta_hat, (s.Omega_hat if small else W_inv_apply(tr, s.Omega_hat)), tr
    return s.eta_hat, s.eta_hat_dot, None


def _Omega_dot(tr, eta_dot, eta_ddot, small: bool):
    """Body angular acceleration of a given Euler-angle acceleration: W eta_ddot + W_dot eta_dot
    (tr = _trig(eta))."""
    if small:
        return eta_ddot
    return W_apply(tr, eta_ddot) + W_dot_apply(tr, eta_dot, eta_dot)


def _law(s, meas: AttitudeMeas, ref: AttitudeRef, g: L1Gains, J, J_inv):
    R, Omega = meas.R, meas.Omega
    small = getattr(g, "kinematics", "exact") == "small_angle"
    eta = R_to_euler_zyx(R)
    tr = _trig(eta)
    eta_dot = Omega if small else W_inv_apply(tr, Omega)
    eta_hat, eta_hat_dot, tr_hat = _ref_angles(s, small)
    eta_d, eta_d_dot, eta_d_ddot = _desired(ref, small)
    e_eta_h = eta_hat - eta_d  # plain differences of angles
    e_w_h = eta_hat_dot - eta_d_dot
    e_eta_t = eta_hat - eta
    e_w_t = eta_hat_dot - eta_dot
    base = _Jv(J, eta_d_ddot) - g.k_R_hat * e_eta_h - g.k_Omega_tilde * e_w_h
    mu_hat = base + s.sigma_hat - s.sigma_f
    mu_e = base - s.sigma_f + g.k_R_tilde * e_eta_t + g.k_Omega_tilde * e_w_t
    JOm = _Jv(J, Omega)
    if small:
        M = np.cross(Omega, JOm) + mu_e
    else:
        M = np.cross(Omega, JOm) + _Jv(J, W_apply(tr, _Jv(J_inv, mu_e)) + W_dot_apply(tr, eta_dot, eta_dot))
    y = -(e_w_t + g.c * _Jv(T(J_inv), e_eta_t))
    return dict(eta=eta, eta_dot=eta_dot, eta_hat=eta_hat, eta_hat_dot=eta_hat_dot, tr_hat=tr_hat, eta_d=eta_d,
                eta_d_dot=eta_d_dot, eta_d_ddot=eta_d_ddot, e_eta_h=e_eta_h, e_w_h=e_w_h, e_eta_t=e_eta_t,
                e_w_t=e_w_t, mu_hat=mu_hat, M=M, y=y, small=small)


def _guard(ok, M):
    ok = ok & np.all(np.isfinite(M), axis=-1)
    return ok, np.where(ok[..., None], M, 0.0)


def _keep(ok, new, old):
    """Per batch element: `new` where ok, else `old` (same state type)."""
    if np.all(ok):
        return new
    out = []
    for f in fields(new):
        a, b = getattr(new, f.name), getattr(old, f.name)
        k = ok.reshape(ok.shape + (1,) * (a.ndim - ok.ndim))
        out.append(np.where(k, a, b))
    return type(new)(*out)


def _finite(s) -> np.ndarray:
    ok = None
    for f in fields(s):
        a = getattr(s, f.name)
        v = np.all(np.isfinite(a.reshape(a.shape[: a.ndim - (2 if f.name == "R_hat" else 1)] + (-1,))), -1)
        ok = v if ok is None else ok & v
    return ok


def deriv(s, meas: AttitudeMeas, ref: AttitudeRef, g: L1Gains, J: np.ndarray,
          J_inv: np.ndarray | None = None):
    """Continuous semantics: (s_dot, M, tel); s_dot has the type of s ("so3": R_hat_dot = R_hat
    Omega_hat^ in the 3x3 embedding, Omega_hat_dot = W(eta_hat) J^-1 mu_hat + W_dot eta_hat_dot)."""
    _check_state(s, g)
    J_inv = np.linalg.inv(J) if J_inv is None else J_inv
    meas, ref, ok = sanitize(meas, ref)
    with np.errstate(all="ignore"):
        d = _law(s, meas, ref, g, J, J_inv)
        eta_hat_ddot = mv(J_inv, d["mu_hat"])
        sig_dot = proj_gamma(s.sigma_hat, d["y"], g)
        sf_dot = g.a * (s.sigma_hat - s.sigma_f)
        if isinstance(s, EulerL1SO3State):
            # eq:R_ref, eq:Om_ref with M_hat = Omega_hat x J Omega_hat + J (W J^-1 mu_hat + W_dot eta_hat_dot)
            sd = EulerL1SO3State(s.R_hat @ hat(s.Omega_hat),
                                 _Omega_dot(d["tr_hat"], d["eta_hat_dot"], eta_hat_ddot, d["small"]),
                                 sig_dot, sf_dot)
        else:
            sd = EulerL1State(s.eta_hat_dot, eta_hat_ddot, sig_dot, sf_dot)
    ok, M = _guard(ok & _finite(sd), d["M"])
    zero = type(sd)(*(np.zeros_like(getattr(sd, f.name)) for f in fields(sd)))
    return _keep(ok, sd, zero), M, EulerL1Telemetry(s, meas, ref, d["e_eta_t"], M, J, ok)


def _implicit_pair(d, eta_hat_dot, s, g: L1Gains, J, J_inv, h: float):
    """Backward Euler of the stiff (eta_hat_dot, sigma_hat) pair, angles frozen over the tick:
    (J + h k_Omega_tilde I + h^2 Gamma I) w+ = rhs; returns (w+, sigma_hat+), sigma_hat+ projected
    (when it clips, w+ is recomputed with the clipped sigma_hat+)."""
    G = g.Gamma
    I = np.eye(3)
    A = J + (h * g.k_Omega_tilde + h * h * G) * I
    base = _Jv(J, d["eta_d_ddot"]) - g.k_R_hat * d["e_eta_h"] + g.k_Omega_tilde * d["eta_d_dot"]
    w_t = d["eta_dot"] - g.c * _Jv(T(J_inv), d["e_eta_t"])
    rhs = _Jv(J, eta_hat_dot) + h * (base - s.sigma_f) + h * (s.sigma_hat + h * G * w_t)
    w = _solve(A, rhs)
    sig_raw = s.sigma_hat + h * G * (w_t - w)
    sig = proj_ball(sig_raw, g)
    clipped = np.linalg.norm(sig_raw, axis=-1) > g.theta_max
    if np.any(clipped):
        A2 = J + h * g.k_Omega_tilde * I
        rhs2 = _Jv(J, eta_hat_dot) + h * (base - s.sigma_f + sig)
        w2 = _solve(A2, rhs2)
        w = np.where(clipped[..., None], w2, w)
    return w, sig


def _solve(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """A x = b: one shared 3x3 A (the nominal J makes it constant) by its inverse, one BLAS
    product for the whole batch; a batch of A by the adjugate (`l1._solve3`)."""
    return b @ np.linalg.inv(A).T if A.ndim == 2 else _solve3(A, b)


def _step_so3(s: EulerL1SO3State, meas, ref, d, g: L1Gains, J, J_inv, dt: float) -> EulerL1SO3State:
    """One tick of the reference model on SO(3) (eq:R_ref, eq:Om_ref) driven by the Euler-angle
    M_hat, in the same schemes as the Euler-coordinate model and as `l1` (R_hat+ = R_hat exp(dt Omega))."""
    small = d["small"]
    if g.scheme == "euler":
        sig = proj_ball(s.sigma_hat + dt * proj_gamma(s.sigma_hat, d["y"], g), g)
        Om = s.Omega_hat + dt * _Omega_dot(d["tr_hat"], d["eta_hat_dot"], _Jv(J_inv, d["mu_hat"]), small)
        return EulerL1SO3State(s.R_hat @ exp(dt * s.Omega_hat), Om, sig,
                               lowpass_step(s.sigma_f, s.sigma_hat, g.a, dt))
    if g.scheme == "semi_implicit":
        n = g.substeps
        hh = dt / n
        x = s
        for _ in range(n):
            dd = _law(x, meas, ref, g, J, J_inv)
            Om = x.Omega_hat + hh * _Omega_dot(dd["tr_hat"], dd["eta_hat_dot"], _Jv(J_inv, dd["mu_hat"]), small)
            Rh = x.R_hat @ exp(hh * Om)
            eta_h = R_to_euler_zyx(Rh)
            w = Om if small else W_inv_apply(_trig(eta_h), Om)
            y = -((w - dd["eta_dot"]) + g.c * _Jv(T(J_inv), eta_h - dd["eta"]))
            sig = proj_ball(x.sigma_hat + hh * proj_gamma(x.sigma_hat, y, g), g)
            x = EulerL1SO3State(Rh, Om, sig, lowpass_step(x.sigma_f, sig, g.a, hh))
        return x
    # implicit: w+ in Euler rates at the tick's angles, mapped to Omega_hat+ through
    # Omega_hat_dot = W (w+ - eta_hat_dot) / dt + W_dot eta_hat_dot (the same M_hat as deriv)
    ehd = d["eta_hat_dot"]
    w, sig = _implicit_pair(d, ehd, s, g, J, J_inv, dt)
    Om = s.Omega_hat + dt * _Omega_dot(d["tr_hat"], ehd, (w - ehd) / dt, small)
    return EulerL1SO3State(s.R_hat @ exp(dt * Om), Om, sig, lowpass_step(s.sigma_f, sig, g.a, dt))


def step(s, meas: AttitudeMeas, ref: AttitudeRef, g: L1Gains, J: np.ndarray,
         dt: float, J_inv: np.ndarray | None = None):
    """Discrete semantics (one tick); the stiff reference-rate/sigma_hat pair as in `l1` (default
    implicit: (J + dt k_Omega_tilde I + dt^2 Gamma I) eta_hat_dot+ = rhs)."""
    if not (math.isfinite(dt) and dt > 0.0):
        raise ValueError(f"dt must be a positive finite number, got {dt!r}")
    _check_state(s, g)
    J_inv = np.linalg.inv(J) if J_inv is None else J_inv
    meas, ref, ok = sanitize(meas, ref)
    with np.errstate(all="ignore"):
        d = _law(s, meas, ref, g, J, J_inv)
        if isinstance(s, EulerL1SO3State):
            new = _step_so3(s, meas, ref, d, g, J, J_inv, dt)
        elif g.scheme == "euler":
            sig = proj_ball(s.sigma_hat + dt * proj_gamma(s.sigma_hat, d["y"], g), g)
            new = EulerL1State(s.eta_hat + dt * s.eta_hat_dot, s.eta_hat_dot + dt * mv(J_inv, d["mu_hat"]),
                               sig, lowpass_step(s.sigma_f, s.sigma_hat, g.a, dt))
        elif g.scheme == "semi_implicit":
            n = g.substeps
            hh = dt / n
            x = s
            for _ in range(n):
                dd = _law(x, meas, ref, g, J, J_inv)
                w = x.eta_hat_dot + hh * mv(J_inv, dd["mu_hat"])
                eta_h = x.eta_hat + hh * w
                y = -((w - dd["eta_dot"]) + g.c * mv(T(J_inv), eta_h - dd["eta"]))
                sig = proj_ball(x.sigma_hat + hh * proj_gamma(x.sigma_hat, y, g), g)
                x = EulerL1State(eta_h, w, sig, lowpass_step(x.sigma_f, sig, g.a, hh))
            new = x
        else:  # implicit
            w, sig = _implicit_pair(d, s.eta_hat_dot, s, g, J, J_inv, dt)
            new = EulerL1State(s.eta_hat + dt * w, w, sig, lowpass_step(s.sigma_f, sig, g.a, dt))
    ok, M = _guard(ok & _finite(new), d["M"])
    return _keep(ok, new, s), M, EulerL1Telemetry(s, meas, ref, d["e_eta_t"], M, J, ok)
