"""Reference trajectories for the ground position law: x_d and its derivatives up to snap, psi.

Every trajectory is a frozen dataclass with `ref(t) -> PositionRef`; all derivatives are
analytic (tests compare them with finite differences). Frame: inertial NED-like, z down
(geol1/frames.py). TOML tables may give positions in the z-up mocap frame instead (fields ending
in `_up`, converted once by `geol1.frames.up_to_ned`), because the experiment's numbers are:
hover x_d = [0, -1, 1] (mocap) is x_d = [0, 1, -1] in NED; a circle centre at height 1.5 m is
z = -1.5.

Kinds (`trajectory_from_dict`, a `[ground.trajectory]` table with `kind = ...`):

* ``hover``          Hover(x_d, psi)                               (paper Sec. VI-C hover)
* ``circle``         Circle(rho, omega, center, psi)               (eq:circ_traj)
* ``ramped_circle``  RampedCircle(rho, center, a, b, c, t0, psi)  (eq:trajectory_flat)
* ``attitude_step``  AttitudeStep(x_d, t_step, t_hold, roll/pitch/yaw_deg, psi)  (Sec. V step)

Circles lie in a horizontal plane: x_d = center + rho [cos w(t), sin w(t), 0] in NED, i.e.
traversed clockwise seen from above for w increasing (north to east). The experiment's circle was
written in the mocap frame; its direction is immaterial to the tracking metrics.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np

from geol1 import so3
from geol1.config import ConfigError, from_dict, frozen_array, positive, require
from geol1.desired import psi_for_attitude
from geol1.frames import up_to_ned

Array = np.ndarray


@dataclass(frozen=True)
class PositionRef:
    """Desired flat outputs at one instant (inertial NED).

    x_d m, v_d m/s, a_d m/s^2, j_d m/s^3 (jerk), s_d m/s^4 (snap); psi rad, psi_dot rad/s,
    psi_ddot rad/s^2. `R_step` (not in paper's position law): when set, the ground commands this
    fixed attitude instead of the position law (attitude-step experiments); see
    `geol1.ground.position.position_step`.
    """

    x_d: Array
    v_d: Array = field(default_factory=lambda: np.zeros(3))
    a_d: Array = field(default_factory=lambda: np.zeros(3))
    j_d: Array = field(default_factory=lambda: np.zeros(3))
    s_d: Array = field(default_factory=lambda: np.zeros(3))
    psi: float = 0.0
    psi_dot: float = 0.0
    psi_ddot: float = 0.0
    R_step: Array | None = None


class RefEntries(NamedTuple):
    """`PositionRef` as plain floats for the float tick (ground.position_fast): 3-tuples x_d m,
    v_d m/s, a_d m/s^2, j_d m/s^3, s_d m/s^4; psi rad, psi_dot rad/s, psi_ddot rad/s^2; R_step
    None or its 9 entries row-major."""

    x_d: tuple
    v_d: tuple
    a_d: tuple
    j_d: tuple
    s_d: tuple
    psi: float
    psi_dot: float
    psi_ddot: float
    R_step: tuple | None


_Z3 = (0.0, 0.0, 0.0)


def _entries(r: PositionRef) -> RefEntries:
    def t3(a: Array) -> tuple:
        return (float(a[0]), float(a[1]), float(a[2]))

    return RefEntries(t3(r.x_d), t3(r.v_d), t3(r.a_d), t3(r.j_d), t3(r.s_d), float(r.psi), float(r.psi_dot),
                      float(r.psi_ddot), None if r.R_step is None else tuple(float(v) for v in np.ravel(r.R_step)))


class Trajectory:
    """Base of all trajectories: a pure function of time, `ref(t: float) -> PositionRef`, and
    its float twin `ref_entries(t) -> RefEntries` (same values; tests compare the two)."""

    def ref(self, t: float) -> PositionRef:  # pragma: no cover - abstract
        raise NotImplementedError

    def ref_entries(self, t: float) -> RefEntries:
        """`ref(t)` as floats (subclasses override with a numpy-free path)."""
        return _entries(self.ref(t))


def _circle_ref(
    center: Array, rho: float, phi: tuple[float, float, float, float, float], psi: float
) -> PositionRef:
    """x = center + rho [cos phi, sin phi, 0] for a phase phi(t) given with 4 derivatives.

    With p = [cos, sin, 0], Jp = [-sin, cos, 0] (dp/dphi = Jp, dJp/dphi = -p):
      v = rho phi1 Jp
      a = rho (phi2 Jp - phi1^2 p)
      j = rho ((phi3 - phi1^3) Jp - 3 phi1 phi2 p)
      s = rho ((phi4 - 6 phi1^2 phi2) Jp + (phi1^4 - 4 phi1 phi3 - 3 phi2^2) p)
    """
    p0, p1, p2, p3, p4 = phi
    c, s = math.cos(p0), math.sin(p0)
    p = np.array([c, s, 0.0])
    Jp = np.array([-s, c, 0.0])
    return PositionRef(
        x_d=center + rho * p,
        v_d=rho * p1 * Jp,
        a_d=rho * (p2 * Jp - p1**2 * p),
        j_d=rho * ((p3 - p1**3) * Jp - 3.0 * p1 * p2 * p),
        s_d=rho * ((p4 - 6.0 * p1**2 * p2) * Jp + (p1**4 - 4.0 * p1 * p3 - 3.0 * p2**2) * p),
        psi=psi,
    )


def _circle_entries(
    center: tuple, rho: float, phi: tuple[float, float, float, float, float], psi: float
) -> RefEntries:
    """`_circle_ref` in floats (same formulas, z components: the centre and zeros)."""
    p0, p1, p2, p3, p4 = phi
    c, s = math.cos(p0), math.sin(p0)
    kv = rho * p1
    ka, kb = p2, p1**2
    ja, jb = p3 - p1**3, 3.0 * p1 * p2
    sa, sb = p4 - 6.0 * p1**2 * p2, p1**4 - 4.0 * p1 * p3 - 3.0 * p2**2
    # p = [c, s, 0], Jp = [-s, c, 0]; a = rho (ka Jp - kb p), j = rho (ja Jp - jb p), s = rho (sa Jp + sb p)
    return RefEntries(
        (center[0] + rho * c, center[1] + rho * s, center[2] + rho * 0.0),
        (kv * -s, kv * c, 0.0),
        (rho * (ka * -s - kb * c), rho * (ka * c - kb * s), 0.0),
        (rho * (ja * -s - jb * c), rho * (ja * c - jb * s), 0.0),
        (rho * (sa * -s + sb * c), rho * (sa * c + sb * s), 0.0),
        psi, 0.0, 0.0, None,
    )


@dataclass(frozen=True)
class Hover(Trajectory):
    """Hold x_d (m, NED) with yaw psi (rad)."""

    x_d: Array = field(default_factory=lambda: np.zeros(3))
    psi: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "x_d", frozen_array(self.x_d, "x_d", (3,)))
        require(math.isfinite(self.psi), "psi", f"must be finite, got {self.psi!r}")
        object.__setattr__(self, "_entries", _entries(PositionRef(x_d=self.x_d, psi=self.psi)))

    def ref(self, t: float) -> PositionRef:
        return PositionRef(x_d=self.x_d.copy(), psi=self.psi)

    def ref_entries(self, t: float) -> RefEntries:
        return self._entries  # type: ignore[attr-defined]


@dataclass(frozen=True)
class Circle(Trajectory):
    """Paper eq:circ_traj: x_d = center + [rho cos(omega t), rho sin(omega t), 0], psi const.

    rho m (> 0), omega rad/s, center m (NED), psi rad. Paper: rho = 1, omega = 2, psi = 0.
    """

    rho: float = 1.0
    omega: float = 2.0
    center: Array = field(default_factory=lambda: np.zeros(3))
    psi: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "center", frozen_array(self.center, "center", (3,)))
        object.__setattr__(self, "_c", tuple(float(v) for v in self.center))
        positive(self.rho, "rho")
        require(math.isfinite(self.omega), "omega", f"must be finite, got {self.omega!r}")
        require(math.isfinite(self.psi), "psi", f"must be finite, got {self.psi!r}")

    def ref(self, t: float) -> PositionRef:
        w = self.omega
        return _circle_ref(self.center, self.rho, (w * t, w, 0.0, 0.0, 0.0), self.psi)

    def ref_entries(self, t: float) -> RefEntries:
        w = self.omega
        return _circle_entries(self._c, self.rho, (w * t, w, 0.0, 0.0, 0.0), self.psi)


@dataclass(frozen=True)
class RampedCircle(Trajectory):
    """Experiment eq:trajectory_flat: circle with phase w(t) = 2 pi a / (b + exp(-c (t - t0))).

    w(t) is the phase *angle* (rad). Defaults are the paper's: a = 13 (revolutions in total for
    b = 1), b = 1, c = 0.1 1/s, t0 = 80 s, rho = 1 m, centre height 1.5 m (NED z = -1.5). For
    b = 1 the angular rate peaks at t = t0 with w' = 2 pi a c / 4, speed rho 2 pi a c / 4
    ≈ 2.04 m/s.

    Derivatives: with y = 1/(b + E), E = exp(-c (t - t0)), y obeys the logistic equation
    y' = c y (1 - b y); hence y'' = c (1 - 2 b y) y', y''' = c ((1 - 2 b y) y'' - 2 b y'^2),
    y'''' = c ((1 - 2 b y) y''' - 6 b y' y''), and w^(k) = 2 pi a y^(k).
    """

    rho: float = 1.0
    center: Array = field(default_factory=lambda: np.array([0.0, 0.0, -1.5]))
    a: float = 13.0
    b: float = 1.0
    c: float = 0.1
    t0: float = 80.0
    psi: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "center", frozen_array(self.center, "center", (3,)))
        object.__setattr__(self, "_c", tuple(float(v) for v in self.center))
        positive(self.rho, "rho")
        require(math.isfinite(self.a), "a", f"must be finite, got {self.a!r}")
        positive(self.b, "b")
        positive(self.c, "c")
        require(math.isfinite(self.t0), "t0", f"must be finite, got {self.t0!r}")
        require(math.isfinite(self.psi), "psi", f"must be finite, got {self.psi!r}")

    def phase(self, t: float) -> tuple[float, float, float, float, float]:
        """w(t) and its first four derivatives (rad, rad/s, ...)."""
        b, c = self.b, self.c
        arg = -c * (t - self.t0)
        y = 0.0 if arg > 700.0 else 1.0 / (b + math.exp(arg))  # exp overflow -> y = 0
        h = 1.0 - 2.0 * b * y
        y1 = c * y * (1.0 - b * y)
        y2 = c * h * y1
        y3 = c * (h * y2 - 2.0 * b * y1 * y1)
        y4 = c * (h * y3 - 6.0 * b * y1 * y2)
        K = 2.0 * math.pi * self.a
        return (K * y, K * y1, K * y2, K * y3, K * y4)

    def peak_speed(self) -> float:
        """Maximum speed (m/s), rho max w'(t); for the logistic phase max y' = c / (4 b)."""
        return self.rho * 2.0 * math.pi * abs(self.a) * self.c / (4.0 * self.b)

    def ref(self, t: float) -> PositionRef:
        return _circle_ref(self.center, self.rho, self.phase(t), self.psi)

    def ref_entries(self, t: float) -> RefEntries:
        return _circle_entries(self._c, self.rho, self.phase(t), self.psi)


@dataclass(frozen=True)
class AttitudeStep(Trajectory):
    """Hover at x_d; from t_step for t_hold seconds command a fixed attitude (paper Sec. V step).

    Target R_t = Rz(yaw) Ry(pitch) Rx(roll) (ZYX, degrees in the fields; paper: 30, 30, 30).
    How it is expressed as a setpoint (the onboard only accepts a thrust vector and a yaw): the
    ground sends F = -m g R_t e3 (hover magnitude, tilted to the target's b3; the vehicle therefore
    accelerates sideways and sinks slightly while tilted, which is why the step is held only
    t_hold seconds, after which the position law brings it back) and psi_step =
    `psi_for_attitude(R_t)`, the heading for which R_d_from_thrust reproduces R_t exactly
    (for 30/30/30 it is 13.9 deg, not 30 deg: the R_d construction's yaw is not the Euler yaw).
    `ref(t)` inside the window carries R_step = R_t and psi = psi_step, zero rates.
    """

    x_d: Array = field(default_factory=lambda: np.zeros(3))
    t_step: float = 1.0
    t_hold: float = 2.0
    roll_deg: float = 30.0
    pitch_deg: float = 30.0
    yaw_deg: float = 30.0
    psi: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "x_d", frozen_array(self.x_d, "x_d", (3,)))
        positive(self.t_step, "t_step", allow_zero=True)
        positive(self.t_hold, "t_hold")
        for name in ("roll_deg", "pitch_deg", "yaw_deg", "psi"):
            v = getattr(self, name)
            require(math.isfinite(v), name, f"must be finite, got {v!r}")
        require(
            abs(self.roll_deg) < 80.0 and abs(self.pitch_deg) < 80.0,
            "roll_deg",
            f"roll and pitch must be within +-80 deg to be expressible as a thrust vector, got "
            f"roll {self.roll_deg}, pitch {self.pitch_deg}",
        )
        R_t = so3.euler_zyx_to_R(*np.deg2rad([self.roll_deg, self.pitch_deg, self.yaw_deg]))
        R_t.setflags(write=False)
        object.__setattr__(self, "_R_t", R_t)
        object.__setattr__(self, "_psi_step", float(psi_for_attitude(R_t)))
        object.__setattr__(self, "_e_step", _entries(PositionRef(x_d=self.x_d, psi=self.psi_step, R_step=R_t)))
        object.__setattr__(self, "_e_hover", _entries(PositionRef(x_d=self.x_d, psi=self.psi)))

    @property
    def R_t(self) -> Array:
        """Target attitude (body FRD -> NED)."""
        return self._R_t  # type: ignore[attr-defined]

    @property
    def psi_step(self) -> float:
        return self._psi_step  # type: ignore[attr-defined]

    def active(self, t: float) -> bool:
        return self.t_step <= t < self.t_step + self.t_hold

    def ref(self, t: float) -> PositionRef:
        if self.active(t):
            return PositionRef(x_d=self.x_d.copy(), psi=self.psi_step, R_step=self.R_t)
        return PositionRef(x_d=self.x_d.copy(), psi=self.psi)

    def ref_entries(self, t: float) -> RefEntries:
        return self._e_step if self.active(t) else self._e_hover  # type: ignore[attr-defined]


KINDS: dict[str, type] = {
    "hover": Hover,
    "circle": Circle,
    "ramped_circle": RampedCircle,
    "attitude_step": AttitudeStep,
}

# fields that may be given in the z-up (mocap) frame instead: name_up -> name
_UP_FIELDS = {"x_d_up": "x_d", "center_up": "center"}


def trajectory_from_dict(d: dict[str, Any], where: str = "ground.trajectory") -> Trajectory:
    """Build a trajectory from a TOML table; errors name the dotted field.

    `kind` selects the class (KINDS); other keys are that class's fields (NED), or `x_d_up` /
    `center_up` in the z-up mocap frame (converted with up_to_ned). Example:
    ``{kind = "ramped_circle", center_up = [0, 0, 1.5]}``.
    """
    if not isinstance(d, dict):
        raise ConfigError(f"{where}: expected a table, got {d!r}")
    data = dict(d)
    kind = data.pop("kind", None)
    if kind is None:
        raise ConfigError(f"{where}.kind: missing required field (one of {', '.join(KINDS)})")
    if kind not in KINDS:
        known = ", ".join(KINDS)
        raise ConfigError(f"{where}.kind: unknown trajectory kind {kind!r} (known: {known})")
    for up, name in _UP_FIELDS.items():
        if up in data:
            if name in data:
                raise ConfigError(
                    f"{where}.{up}: give either {name} (NED) or {up} (z-up), not both"
                )
            val = frozen_array(data.pop(up), f"{where}.{up}", (3,))
            data[name] = up_to_ned(val).tolist()
    return from_dict(KINDS[kind], data, where)
