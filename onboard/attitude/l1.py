"""Geometric L1 adaptive attitude law, Kotaru, Edmonson, Sreenath, Section IV (readable version).

Notation of the paper (Table 2): no mark = true model, hat = reference model, tilde = true vs
reference. Q := R_hat^T R is a shorthand of this file. All functions broadcast over a leading
batch (R (..., 3, 3), vectors (..., 3)); `l1_fast` is the float-unrolled 1 kHz twin of `step`.

Reference model (state predictor), eq:R_ref, eq:Om_ref with eq:controlMomentMhat:
    R_hat_dot = R_hat Omega_hat^
    J Omega_hat_dot = mu_hat - J (Omega_hat^ R_hat^T R_d Omega_d - R_hat^T R_d dOmega_d)
    mu_hat = mu_hat_1 + mu_hat_2,  mu_hat_1 = -k_R_hat e_R_hat - k_Omega_tilde e_Omega_hat,
    mu_hat_2 = P theta_hat - theta_f                      (P of eq:Rho_def, theta_f = C(s) theta_hat)
True-model moment, eq:controlMomentM_first, then eq:Mactual:
    mu_1 = J Q^T J^-1 (mu_hat_1 - theta_f + k_R_tilde e_R_tilde + k_Omega_tilde e_Omega_tilde)
    mu_2 = J Q^T e_Omega_tilde^ Q e_Omega
    M = mu + Omega x J Omega - J (Omega^ R^T R_d Omega_d - R^T R_d dOmega_d)
Adaptation, eq:adapt, eq:y:  theta_hat_dot = Proj_Gamma(theta_hat, y),
    y = -(P^T e_Omega_tilde + c P^T J^-T e_R_tilde)
Filter: C(s) = a / (s + a):  theta_f_dot = a (theta_hat - theta_f); discretely the exact
zero-order-hold update theta_f += alpha (theta_hat - theta_f), alpha = 1 - exp(-a T).

Gains: the paper's k_R_tilde = 2, k_Omega_tilde = 0.25 (= k_Omega_hat; eq. hatmu1 prints k_Omega_tilde
on e_Omega_hat, so one gain serves both), a = 2 rad/s, Gamma = 1e6 I. `# not in paper`:
  * k_R_hat = 2: the reference model then has the nominal PD closed loop (eq:g_pd, k_R = 2) that the
    L1 loop makes the true model follow.
  * c = 0.04 (Appendix C). W is positive definite iff c < k_R k_Om / lam_M / (k_R/lam_M +
    k_Om^2/(4 lam_m^2)) = 0.0808 for the paper J (lam_m = 6.211e-3, lam_M = 10.34e-3); W_1 needs
    c < sqrt(k_R lam_m) = 0.111; W_2 needs c^2 < 2 k_R lam_M / (2 - psi), c < 0.144 at psi = 0.
    At c = 0.04: eig W = (0.125, 7.82), eig W_1 = (0.00270, 1.0004), eig W_2(psi=0) =
    (0.00477, 1.0004); beta = lam_m(W)/lam_M(W_2) = 0.125 1/s (the largest beta, 0.237, is at
    c = 0.0023). c matters beyond the bound: with a large Gamma the adaptation drives y -> 0
    fast, i.e. e_Omega_tilde ~ -c J^-1 e_R_tilde, so e_R_tilde decays at ~c/lam(J). Measured on
    Case I (attitude only, 1 kHz, reference model started at level, true model at 178 deg roll):
    Psi_tilde(3 s) = 2.2e-4 at c = 0.02, 2.0e-10 at c = 0.04, 6.3e-10 at c = 0.07; Psi(5 s) =
    5.8e-4, 2.6e-5, 9.0e-6. c = 0.04 keeps W, W_1, W_2 positive definite with a 2x margin and
    gives the paper's Fig. 3 behaviour (Psi_tilde ~1e-9 within 3 s).
  * The projection (remark:gamma) uses Lavretsky & Gibson's denominator grad_f^T Gamma grad_f; the
    paper prints grad_f^T grad_f, which is right only for Gamma = I and over-corrects by the factor
    Gamma (1e6x at the paper's Gamma). Gamma is isotropic here (Gamma * I, as in the paper).
  * f(theta) = ((1 + eps) |theta|^2 - theta_max^2) / (eps theta_max^2) (convex; f = 0 on
    |theta| = theta_max/sqrt(1+eps), f = 1 on |theta| = theta_max); theta_max = 20 N m, eps = 0.1.

Discrete semantics (`step`, one controller tick of T = dt, measurement and setpoint held). With
Gamma = 1e6 the Omega_hat-theta_hat loop is an oscillator at ~sqrt(Gamma/lam(J)) ~ 1.2e4 rad/s
with damping ~0.002, so explicit Euler diverges at any practical step. Schemes (`g.scheme`):
  * "euler": explicit Euler of every controller state (kept only for the stability map).
  * "semi_implicit": `substeps` sub-steps of T/n; each updates Omega_hat, then R_hat with the new
    Omega_hat, then theta_hat from the *new* y (symplectic Euler on the stiff pair; stable while
    (T/n) omega < 2 with omega^2 = Gamma lam_max(J^-1 P P^T): n >= 7 at T = 1 ms, Gamma = 1e6
    when R_hat = R (P = I, omega = sqrt(Gamma/lam_m(J))), but P = J Q J^-1 Q^T grows omega to
    ~1.64e4 rad/s for the worst Q of this J, so n >= 9 (QA, spectral radius of the tick; the
    default 10 holds).
  * "implicit" (default): one linearly-implicit (backward-Euler) update of the stiff pair with
    Q, P, e_R_tilde frozen at the tick's start:
        theta_hat+ = theta_hat + T Gamma y(Omega_hat+)
        J Omega_hat+ = J Omega_hat + T (mu_hat(Omega_hat+, theta_hat+) - J(Omega_hat^ w_d - dw_d))
    (the k_Omega_tilde damping is implicit too; the gyroscopic Omega_hat^ w_d term explicit).
    Eliminating theta_hat+ leaves one exact 3x3 solve
        (J + T k_Omega_tilde I + T^2 Gamma P P^T) Omega_hat+ = rhs.
    Backward Euler of a linear system with eigenvalues in the closed left half-plane is A-stable,
    so the fast loop is stable for every Gamma and T: tests/onboard/test_attitude_stability.py
    checks the spectral radius of the linearised tick (< 1 for Gamma = 1e2..1e10, T = 1e-5..1e-2 s)
    and `geol1 bench control`'s closed-loop stability map finds it stable in every cell (Gamma =
    1e2..1e8, T = 0.1..2 ms), where explicit Euler fails for every Gamma >= 1e4 and semi_implicit
    (10 sub-steps) fails at Gamma = 1e6, T = 2 ms and at Gamma = 1e8, T >= 0.25 ms (measured).
    It damps the fast ~1e4 rad/s ringing of theta_hat numerically (the continuous law rings at
    damping ~0.002; theta_f, which drives M, is unaffected to within the C(s) bandwidth).
    Chosen as default by measurement: stable in every cell of the map, one 3x3 solve per tick
    (semi_implicit needs >= 9 re-evaluations of the law at 1 kHz and loses stability beyond
    that), the float tick costs ~18 us median here (`geol1 bench control`), and at T = 1 ms it
    follows the continuous semantics (Case I attitude run: |Psi_discrete - Psi_continuous| < 2e-2
    over the transient, tests/tools/test_simulate.py). "pwc" is stable everywhere too but leaves
    an O(T) predictor bias (z sits at ~T J^-1 P theta, so e_R_tilde settles at ~T theta / c): in
    Case I (attitude-only, 1 kHz) Psi_tilde stalls at ~1.2e-3 (c = 0.04; ~4e-3 at c = 0.02)
    instead of falling to ~1e-9.
  * "pwc": the piecewise-constant adaptation law (Hovakimyan & Cao 2010, Sec. 3.3) for the same
    reference model: theta_hat is not integrated but set once per tick so that the predictor
    error the gradient law drives to zero, z = e_Omega_tilde + c J^-1 e_R_tilde (y = -P^T z),
    would be nulled at the next sample by the e_Omega_tilde subsystem
    J e_Omega_tilde_dot = -k_Omega_tilde e_Omega_tilde + P theta_tilde (A_s = -k_Omega_tilde J^-1):
        theta_hat = -P^-1 Phi(T)^-1 e^{A_s T} z,  Phi(T) = A_s^-1 (e^{A_s T} - I) J^-1.
    Gamma plays no role in it. `# not in paper`.
  eq:adapt's continuous operator Proj_Gamma (and so its boundary layer `eps`) acts only in the
  schemes that integrate the law explicitly (euler, semi_implicit); implicit and pwc keep
  theta_hat in the ball by the discrete projection alone (`# not in paper`: at a 1 ms step the
  continuous operator's boundary layer is crossed within one step anyway), so `eps` has no
  effect on them.
  Every scheme ends with the discrete projection: theta_hat is mapped to the closest point of the
  ball |theta_hat| <= theta_max (the Euclidean = Gamma^-1-metric projection for isotropic Gamma),
  so the bound holds after every step (the continuous operator alone can overshoot in one step)
  and |theta_hat+ - theta| never grows for any theta in the ball (the discrete eq:Proj). When it
  clips, Omega_hat+ is recomputed from the reference model with the clipped theta_hat+.
  M of a tick is computed from the state at the tick's start; the filter uses the ZOH-exact alpha
  with the theta_hat that the scheme holds over the tick (the new one for implicit, semi_implicit
  and pwc, the old one for euler).

Bad input: if any entry of the measurement or setpoint of a batch element is not finite, that
element returns M = 0, its previous state unchanged and `tel.valid = False` (the caller decides
what to do; the mixer refuses non-finite input as well). Nothing non-finite reaches M or the state.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from geol1 import projection
from geol1.config import ConfigError, positive, require
from geol1.onboard.attitude.pd import T, moment_from_mu, mv
from geol1.onboard.attitude.types import AttitudeMeas, AttitudeRef, L1Telemetry, sanitize
from geol1.so3 import Psi, e_Omega, e_R, exp, hat, vee

SCHEMES = ("implicit", "semi_implicit", "pwc", "euler")


@dataclass(frozen=True)
class L1Gains:
    """Geometric L1 gains (paper Sec. V unless marked). Units: k_R_* N m, k_Omega_tilde N m s/rad,
    c N m s (Appendix C cross term), a rad/s, Gamma N m (theta_hat_dot = Gamma y with y in 1/s), theta_max N m."""

    k_R_hat: float = 2.0  # not in paper (k_R_hat not given): = k_R, see module docstring
    k_R_tilde: float = 2.0
    k_Omega_tilde: float = 0.25
    c: float = 0.04  # not in paper: chosen from Appendix C's W, W1, W2 (module docstring)
    a: float = 2.0
    Gamma: float = 1e6
    theta_max: float = 20.0  # not in paper: projection bound |theta_hat| <= theta_max
    eps: float = 0.1  # not in paper: projection tolerance of f (euler, semi_implicit only: see below)
    scheme: str = "implicit"  # discrete scheme; see module docstring
    substeps: int = 10  # for scheme = "semi_implicit"

    def __post_init__(self) -> None:
        for name in ("k_R_hat", "k_R_tilde", "k_Omega_tilde", "c", "a", "Gamma", "theta_max", "eps"):
            positive(float(getattr(self, name)), name)
        require(self.scheme in SCHEMES, "scheme", f"must be one of {SCHEMES}, got {self.scheme!r}")
        require(
            isinstance(self.substeps, int) and self.substeps >= 1,
            "substeps",
            f"must be an integer >= 1, got {self.substeps!r}",
        )


@dataclass(frozen=True)
class L1State:
    """Controller state: reference model R_hat (..., 3, 3), Omega_hat (..., 3) rad/s (body of the
    reference model), estimate theta_hat (..., 3) N m and its filtered value theta_f = C(s) theta_hat."""

    R_hat: np.ndarray
    Omega_hat: np.ndarray
    theta_hat: np.ndarray
    theta_f: np.ndarray

    def as_tuple(self) -> tuple[np.ndarray, ...]:
        return (self.R_hat, self.Omega_hat, self.theta_hat, self.theta_f)

    @staticmethod
    def from_tuple(y) -> "L1State":
        return L1State(*y)


SO3_SLOTS = (0,)  # index of R_hat in L1State.as_tuple(), for the integrator


def init(R_hat: np.ndarray, Omega_hat: np.ndarray | None = None,
         theta_hat: np.ndarray | None = None, theta_f: np.ndarray | None = None) -> L1State:
    """Reference model started at (R_hat, Omega_hat); estimates zero unless given."""
    R_hat = np.array(R_hat, dtype=float)
    z = np.zeros(R_hat.shape[:-1])
    def _v(v):
        return z.copy() if v is None else np.broadcast_to(np.asarray(v, dtype=float), z.shape).copy()
    return L1State(R_hat, _v(Omega_hat), _v(theta_hat), _v(theta_f))


# --- projection (remark:gamma, Lavretsky & Gibson 2011) --------------------------------------


def f_proj(theta: np.ndarray, g: L1Gains) -> np.ndarray:
    """Convex bound function of the shared operator (geol1.projection.f_ball) at g's bound."""
    return projection.f_ball(theta, g.theta_max, g.eps)


def grad_f(theta: np.ndarray, g: L1Gains) -> np.ndarray:
    return projection.grad_f_ball(theta, g.theta_max, g.eps)


def proj_gamma(theta: np.ndarray, y: np.ndarray, g: L1Gains) -> np.ndarray:
    """Proj_Gamma(theta, y) (remark:gamma) with Lavretsky & Gibson's denominator
    grad_f^T Gamma grad_f, not the printed grad_f^T grad_f (see geol1.projection). Gamma = g.Gamma I."""
    return projection.proj_gamma(theta, y, g.Gamma, g.theta_max, g.eps)


def proj_ball(theta: np.ndarray, g: L1Gains) -> np.ndarray:
    """Discrete projection: closest point of the ball |theta| <= theta_max (radial clip)."""
    return projection.clip_to_ball(theta, g.theta_max)


def lowpass_alpha(a: float, dt: float) -> float:
    """Exact zero-order-hold coefficient of C(s) = a/(s+a) over dt: alpha = 1 - exp(-a dt)."""
    return -math.expm1(-a * dt)


def lowpass_step(theta_f: np.ndarray, u: np.ndarray, a: float, dt: float) -> np.ndarray:
    """theta_f(t + dt) for C(s) = a/(s+a) with the input u held over dt (exact)."""
    return theta_f + lowpass_alpha(a, dt) * (u - theta_f)


# --- the law ----------------------------------------------------------------------------------


class Terms(NamedTuple):
    """Every intermediate quantity of the law at one instant (for telemetry and tests)."""

    e_R: np.ndarray
    e_Omega: np.ndarray
    e_R_hat: np.ndarray
    e_Omega_hat: np.ndarray
    e_R_tilde: np.ndarray
    e_Omega_tilde: np.ndarray
    Q: np.ndarray  # R_hat^T R
    P: np.ndarray  # eq:Rho_def
    w_d_hat: np.ndarray  # R_hat^T R_d Omega_d
    dw_d_hat: np.ndarray  # R_hat^T R_d dOmega_d
    mu_hat_1: np.ndarray
    mu_hat: np.ndarray
    mu_1: np.ndarray
    mu_2: np.ndarray
    mu: np.ndarray
    M: np.ndarray
    M_hat: np.ndarray
    y: np.ndarray
    Omega_hat_dot: np.ndarray


def _tilde(R_hat, Omega_hat, R, Omega, J, J_inv, g: L1Gains):
    """Q, P, e_R_tilde, e_Omega_tilde and y (eq:eRtilde, eq:eOmtilde, eq:Rho_def, eq:y)."""
    Q = T(R_hat) @ R  # R_hat^T R
    P = J @ Q @ J_inv @ T(Q)  # eq:Rho_def: J R_hat^T R J^-1 R^T R_hat
    eR_t = 0.5 * vee(T(Q) - Q)  # eq:eRtilde: (R^T R_hat - R_hat^T R)^vee / 2
    eOm_t = Omega_hat - mv(Q, Omega)  # eq:eOmtilde
    y = -(mv(T(P), eOm_t) + g.c * mv(T(P), mv(T(J_inv), eR_t)))  # eq:y
    return Q, P, eR_t, eOm_t, y


def terms(s: L1State, meas: AttitudeMeas, ref: AttitudeRef, g: L1Gains, J: np.ndarray,
          J_inv: np.ndarray | None = None) -> Terms:
    """Evaluate the paper's equations at one instant (inputs assumed finite)."""
    J_inv = np.linalg.inv(J) if J_inv is None else J_inv
    R, Omega, R_d, Omega_d, dOmega_d = meas.R, meas.Omega, ref.R_d, ref.Omega_d, ref.dOmega_d
    R_hat, Omega_hat, theta_hat, theta_f = s.R_hat, s.Omega_hat, s.theta_hat, s.theta_f
    eR = e_R(R, R_d)  # eq:eRdef
    eOm = e_Omega(R, Omega, R_d, Omega_d)  # eq:eOmdef
    eR_h = e_R(R_hat, R_d)  # eq:eRhat
    RhtRd = T(R_hat) @ R_d
    w_d_hat = mv(RhtRd, Omega_d)
    dw_d_hat = mv(RhtRd, dOmega_d)
    eOm_h = Omega_hat - w_d_hat  # eq:eOmhat
    Q, P, eR_t, eOm_t, y = _tilde(R_hat, Omega_hat, R, Omega, J, J_inv, g)
    # eq:controlMomentMhat
    mu_hat_1 = -g.k_R_hat * eR_h - g.k_Omega_tilde * eOm_h  # (hatmu1)
    mu_hat_2 = mv(P, theta_hat) - theta_f
    mu_hat = mu_hat_1 + mu_hat_2
    gyro_hat = mv(J, np.cross(Omega_hat, w_d_hat) - dw_d_hat)
    M_hat = mu_hat + np.cross(Omega_hat, mv(J, Omega_hat)) - gyro_hat
    # eq:Om_ref: J Omega_hat_dot = M_hat - Omega_hat x J Omega_hat
    Omega_hat_dot = mv(J_inv, mu_hat - gyro_hat)
    # eq:controlMomentM_first
    JQtJi = J @ T(Q) @ J_inv
    mu_1 = mv(JQtJi, mu_hat_1 - theta_f + g.k_R_tilde * eR_t + g.k_Omega_tilde * eOm_t)  # (mu1)
    mu_2 = mv(J @ T(Q) @ hat(eOm_t) @ Q, eOm)
    mu = mu_1 + mu_2
    M = moment_from_mu(mu, R, Omega, R_d, Omega_d, dOmega_d, J)  # eq:Mactual
    return Terms(eR, eOm, eR_h, eOm_h, eR_t, eOm_t, Q, P, w_d_hat, dw_d_hat, mu_hat_1, mu_hat,
                 mu_1, mu_2, mu, M, M_hat, y, Omega_hat_dot)


def _telemetry(s: L1State, meas, ref, t: Terms, ok) -> L1Telemetry:
    return L1Telemetry(
        e_R=t.e_R, e_Omega=t.e_Omega, Psi=Psi(meas.R, ref.R_d),
        e_R_hat=t.e_R_hat, e_Omega_hat=t.e_Omega_hat, Psi_hat=Psi(s.R_hat, ref.R_d),
        e_R_tilde=t.e_R_tilde, e_Omega_tilde=t.e_Omega_tilde, Psi_tilde=Psi(s.R_hat, meas.R),
        mu=t.mu, mu_hat=t.mu_hat, P=t.P, theta_hat=s.theta_hat, theta_f=s.theta_f, valid=ok,
    )


def _keep(ok: np.ndarray, new: L1State, old: L1State) -> L1State:
    if np.all(ok):
        return new
    k1, k2 = ok[..., None], ok[..., None, None]
    return L1State(np.where(k2, new.R_hat, old.R_hat), np.where(k1, new.Omega_hat, old.Omega_hat),
                   np.where(k1, new.theta_hat, old.theta_hat), np.where(k1, new.theta_f, old.theta_f))


def deriv(s: L1State, meas: AttitudeMeas, ref: AttitudeRef, g: L1Gains, J: np.ndarray,
          J_inv: np.ndarray | None = None):
    """Continuous semantics: (s_dot, M, tel), s_dot = (R_hat_dot, Omega_hat_dot, theta_hat_dot, theta_f_dot).

    R_hat_dot = R_hat Omega_hat^ (eq:R_ref) lives in the 3x3 embedding, for an SO(3)-aware RK4.
    Non-finite input: zero derivative and M = 0 for that element.
    """
    meas, ref, ok = sanitize(meas, ref)
    t = terms(s, meas, ref, g, J, J_inv)
    sd = L1State(s.R_hat @ hat(s.Omega_hat), t.Omega_hat_dot, proj_gamma(s.theta_hat, t.y, g),
                 g.a * (s.theta_hat - s.theta_f))
    zero = L1State(np.zeros_like(sd.R_hat), np.zeros_like(sd.Omega_hat),
                   np.zeros_like(sd.theta_hat), np.zeros_like(sd.theta_f))
    M = np.where(ok[..., None], t.M, 0.0)
    return _keep(ok, sd, zero), M, _telemetry(s, meas, ref, t, ok)


def _solve3(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Batched exact 3x3 solve A x = b by the adjugate (np.linalg.solve's per-matrix LAPACK call
    dominated the 4,107-run sweep step)."""
    A = np.broadcast_to(A, np.broadcast_shapes(A.shape, b.shape[:-1] + (3, 3)))
    a00, a01, a02 = A[..., 0, 0], A[..., 0, 1], A[..., 0, 2]
    a10, a11, a12 = A[..., 1, 0], A[..., 1, 1], A[..., 1, 2]
    a20, a21, a22 = A[..., 2, 0], A[..., 2, 1], A[..., 2, 2]
    c00 = a11 * a22 - a12 * a21
    c01 = a02 * a21 - a01 * a22
    c02 = a01 * a12 - a02 * a11
    c10 = a12 * a20 - a10 * a22
    c11 = a00 * a22 - a02 * a20
    c12 = a02 * a10 - a00 * a12
    c20 = a10 * a21 - a11 * a20
    c21 = a01 * a20 - a00 * a21
    c22 = a00 * a11 - a01 * a10
    idet = 1.0 / (a00 * c00 + a01 * c10 + a02 * c20)
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([(c00 * b0 + c01 * b1 + c02 * b2) * idet, (c10 * b0 + c11 * b1 + c12 * b2) * idet,
                     (c20 * b0 + c21 * b1 + c22 * b2) * idet], axis=-1)


def _ref_update(s: L1State, t: Terms, theta_new: np.ndarray, g: L1Gains, J, h: float):
    """Omega_hat+ from J (Omega_hat+ - Omega_hat)/h = mu_hat(Omega_hat+, theta_new) - J(Omega_hat^ w_d - dw_d),
    damping implicit, P frozen: (J + h k_Omega_tilde I) Omega_hat+ = b + h P theta_new."""
    A = J + h * g.k_Omega_tilde * np.eye(3)
    return _solve3(A, _rhs_base(s, t, g, J, h) + h * mv(t.P, theta_new))


def _rhs_base(s: L1State, t: Terms, g: L1Gains, J, h: float) -> np.ndarray:
    """J Omega_hat + h (-k_R_hat e_R_hat + k_Omega_tilde w_d_hat - theta_f - J(Omega_hat^ w_d_hat - dw_d_hat))."""
    gyro = mv(J, np.cross(s.Omega_hat, t.w_d_hat) - t.dw_d_hat)
    return mv(J, s.Omega_hat) + h * (
        -g.k_R_hat * t.e_R_hat + g.k_Omega_tilde * t.w_d_hat - s.theta_f - gyro
    )


def _advance(s: L1State, meas: AttitudeMeas, ref: AttitudeRef, t: Terms, g: L1Gains, J, J_inv,
             dt: float) -> L1State:
    if g.scheme == "euler":
        theta = proj_ball(s.theta_hat + dt * proj_gamma(s.theta_hat, t.y, g), g)
        return L1State(s.R_hat @ exp(dt * s.Omega_hat), s.Omega_hat + dt * t.Omega_hat_dot, theta,
                       lowpass_step(s.theta_f, s.theta_hat, g.a, dt))
    if g.scheme == "semi_implicit":
        n = g.substeps
        h = dt / n
        R_d, Omega_d, dOmega_d = ref.R_d, ref.Omega_d, ref.dOmega_d
        x, P = s, t.P  # P of the current R_hat, refreshed after each R_hat update
        for _ in range(n):
            # eq:Om_ref at x (the same expressions as `terms`, without the true-model moment)
            RhtRd = T(x.R_hat) @ R_d
            w_d_hat = mv(RhtRd, Omega_d)
            mu_hat = (-g.k_R_hat * e_R(x.R_hat, R_d) - g.k_Omega_tilde * (x.Omega_hat - w_d_hat)
                      + (mv(P, x.theta_hat) - x.theta_f))
            gyro_hat = mv(J, np.cross(x.Omega_hat, w_d_hat) - mv(RhtRd, dOmega_d))
            Om = x.Omega_hat + h * mv(J_inv, mu_hat - gyro_hat)
            Rh = x.R_hat @ exp(h * Om)
            _, P, _, _, y = _tilde(Rh, Om, meas.R, meas.Omega, J, J_inv, g)
            theta = proj_ball(x.theta_hat + h * proj_gamma(x.theta_hat, y, g), g)
            x = L1State(Rh, Om, theta, lowpass_step(x.theta_f, theta, g.a, h))
        return x
    if g.scheme == "implicit":
        P, h, G = t.P, dt, g.Gamma
        Pt = T(P)
        # theta_hat+ = theta_hat + h G (-P^T Omega_hat+ + P^T (Q Omega - c J^-1 e_R_tilde))
        w = mv(t.Q, meas.Omega) - g.c * mv(T(J_inv), t.e_R_tilde)
        A = J + h * g.k_Omega_tilde * np.eye(3) + (h * h * G) * (P @ Pt)
        rhs = _rhs_base(s, t, g, J, h) + h * mv(P, s.theta_hat + (h * G) * mv(Pt, w))
        Om = _solve3(A, rhs)
        theta_raw = s.theta_hat + (h * G) * mv(Pt, w - Om)
        theta = proj_ball(theta_raw, g)
        clipped = np.linalg.norm(theta_raw, axis=-1) > g.theta_max
        if np.any(clipped):
            Om = np.where(clipped[..., None], _ref_update(s, t, theta, g, J, h), Om)
    elif g.scheme == "pwc":
        theta = proj_ball(pwc_theta(t, g, J, J_inv, dt), g)
        Om = _ref_update(s, t, theta, g, J, dt)
    else:  # pragma: no cover - guarded by L1Gains
        raise ConfigError(f"scheme: unknown {g.scheme!r}")
    return L1State(s.R_hat @ exp(dt * Om), Om, theta, lowpass_step(s.theta_f, theta, g.a, dt))


def pwc_gain(g: L1Gains, J: np.ndarray, dt: float) -> np.ndarray:
    """K = Phi(T)^-1 e^{A_s T} without P (a constant symmetric 3x3): theta_hat = -P^-1 K z.

    A_s = -k_Omega_tilde J^-1 and J^-1 commute, so with J = V diag(lam) V^T:
    Phi(T) = A_s^-1 (e^{A_s T} - I) J^-1 = V diag((1 - e^{-k T/lam}) / k) V^T (no P), hence
    K = V diag(k e^{-k T/lam} / (1 - e^{-k T/lam})) V^T  (-> J / T for small T).
    """
    lam, V = np.linalg.eigh(np.asarray(J, dtype=float))
    k = g.k_Omega_tilde
    r = np.exp(-k * dt / lam)
    return (V * (k * r / -np.expm1(-k * dt / lam))) @ V.T


def pwc_theta(t: Terms, g: L1Gains, J, J_inv, dt: float) -> np.ndarray:
    """Piecewise-constant estimate -P^-1 K z, z = e_Omega_tilde + c J^-1 e_R_tilde; P^-1 = Q J Q^T J^-1."""
    z = t.e_Omega_tilde + g.c * mv(T(J_inv), t.e_R_tilde)
    P_inv = t.Q @ J @ T(t.Q) @ J_inv
    return -mv(P_inv, mv(pwc_gain(g, J, dt), z))


def step(s: L1State, meas: AttitudeMeas, ref: AttitudeRef, g: L1Gains, J: np.ndarray, dt: float,
         J_inv: np.ndarray | None = None):
    """Discrete semantics, one tick of dt (s): M from the current state, then the state advanced
    by `g.scheme` with meas/ref held. Returns (s_next, M, tel)."""
    if not (math.isfinite(dt) and dt > 0.0):
        raise ValueError(f"dt must be a positive finite number, got {dt!r}")
    J_inv = np.linalg.inv(J) if J_inv is None else J_inv
    meas, ref, ok = sanitize(meas, ref)
    t = terms(s, meas, ref, g, J, J_inv)
    new = _advance(s, meas, ref, t, g, J, J_inv, dt)
    M = np.where(ok[..., None], t.M, 0.0)
    return _keep(ok, new, s), M, _telemetry(s, meas, ref, t, ok)


def true_theta(mu: np.ndarray, R, Omega, R_d, Omega_d, dOmega_d, J, J_true, theta_e) -> np.ndarray:
    """The true uncertainty theta of eq:theta_def for the mu actually applied:

    theta = dJ mu + J J_true^-1 (theta_m + theta_e),  dJ = J J_true^-1 - I,
    theta_m = -Omega x (J_true - J) Omega + (J_true - J)(Omega^ R^T R_d Omega_d - R^T R_d dOmega_d).
    """
    JJt = J @ np.linalg.inv(J_true)
    dJ = JJt - np.eye(3)
    DJ = J_true - J
    RtRd = T(R) @ R_d
    theta_m = -np.cross(Omega, mv(DJ, Omega)) + mv(DJ, np.cross(Omega, mv(RtRd, Omega_d)) - mv(RtRd, dOmega_d))
    return mv(dJ, mu) + mv(JJt, theta_m + theta_e)


__all__ = [
    "L1Gains", "L1State", "SCHEMES", "SO3_SLOTS", "Terms", "deriv", "f_proj", "grad_f", "init",
    "lowpass_alpha", "lowpass_step", "proj_ball", "proj_gamma", "pwc_gain", "pwc_theta", "step",
    "terms", "true_theta",
]
