"""The simulated plant behind a swappable interface: config, the pure step, and `SimPlant`.

`Plant` (a `typing.Protocol`) is all a plant process needs: reset(seed), apply(actuators),
advance(dt), imu(), mocap(), truth(). Another simulator, or the real vehicle's driver, can take
`SimPlant`'s place. The onboard side sees only what a real vehicle gives: IMU samples and mocap
frames (both from seeded sensor models); `truth()` exists for logging and metrics only.

`SimPlant` = `dynamics.derivative` (eq:x..eq:Omega_real with added mass, eq:theta_e_sim)
+ `integrator.rk4_step` (on SO(3)) + `rotor` (limits, exact motor lag, shared unmix; or direct
f, M with moment saturation) + `disturbances` + `sensors`. Its pure core is `sim_init` /
`sim_step` over the frozen `SimState`; the class only holds the state, the RNG and the sample
queues. By default it steps with `fast.fast_step`, the float-unrolled twin of `sim_step` (same
random draws, equal to rounding; ~5 us with the compiled `kernel` instead of ~750 us per 1 kHz
tick here). All sensor noise comes from one `sensors.NoiseStream` over the seeded Generator
(block-drawn; without mocap dropouts the very same numbers as direct draws).

Besides the `Plant` protocol, `SimPlant` offers a float interface that the plant process uses
when present (optional for other plants): `imu_entries()`, `mocap_entries()` (the samples as
flat float tuples), `truth_entries()` ((x, v, a, R, Omega) float tuples) and
`apply_fractions(u)` (`apply(RotorCommand(u))` for four floats).

A non-finite state after a step (an integration blow-up) raises `FloatingPointError` and restores
the plant, its sample queues and its RNG to where `advance` started; a bad command raises
`ValueError`/`TypeError` before anything changes.

Scenario `[plant]` section (all optional; see `sim_plant/example_plant.toml`):

    input_mode = "rotors"      # rotors (HIL_ACTUATOR_CONTROLS u in [0, 1]) | direct (f, M)
    dt = 0.001                 # integration step (s); advance(dt) must be a multiple of it
    imu_rate = 1000.0          # Hz; 1 / imu_rate must be a multiple of dt
    M_max = 0.0                # direct mode: ||M||_inf <= M_max (N m), 0 = no saturation
    motor_tau = -1.0           # s; < 0: the vehicle's motor_tau; 0: no lag
    ground = false             # a flat ground at ground_height (m, up) the vehicle rests on
    ground_height = 0.0
    [plant.added_mass]   m_a = 0.5, r_a = [0.2, 0.2, 0.2]     (kg, m body FRD)
    [plant.initial]      position (m, z-up file frame), velocity (m/s, z-up), attitude_deg
                         (roll, pitch, yaw; ZYX, FRD w.r.t. NED), Omega (rad/s, body FRD),
                         rotors = "hover" | "off"
    [plant.disturbance]  see `disturbances`
    [plant.imu], [plant.imu.gyro], [plant.imu.accel], [plant.mocap]   see `sensors`
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field, replace
from typing import Any, Protocol, runtime_checkable

import numpy as np

from geol1.config import ConfigError, from_dict, frozen_array, positive, require
from geol1.frames import up_to_ned
from geol1.so3 import R_to_euler_zyx, R_to_quat, euler_zyx_to_R
from geol1.vehicle import AddedMass, Vehicle

from . import fast as _fast
from . import kernel as _kernel
from . import rotor as rot
from .disturbances import Disturbance, disturbance_from_dict
from .dynamics import SO3_SLOTS, PlantParams, PlantState, derivative, gravity_moment
from .integrator import rk4_step
from .sensors import (
    ImuModel,
    ImuSample,
    ImuState,
    ImuTruth,
    MocapModel,
    MocapSample,
    MocapState,
    MocapTruth,
    NoiseStream,
)

INPUT_MODES = ("rotors", "direct")
_TOL = 1e-9  # relative tolerance for "dt is a multiple of the step"

_tnew = tuple.__new__  # _tnew(NamedTupleClass, fields): its generated __new__'s half cost, per tick


# --- config ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class InitialState:
    """Initial truth. position/velocity in the z-up file frame (converted once to NED by
    `geol1.frames.up_to_ned`); attitude_deg = (roll, pitch, yaw) deg, ZYX, body FRD w.r.t. NED;
    Omega rad/s body FRD; rotors "hover" (spun up to the true hover thrust) or "off"."""

    position: np.ndarray = field(default_factory=lambda: np.zeros(3))
    velocity: np.ndarray = field(default_factory=lambda: np.zeros(3))
    attitude_deg: np.ndarray = field(default_factory=lambda: np.zeros(3))
    Omega: np.ndarray = field(default_factory=lambda: np.zeros(3))
    rotors: str = "hover"

    def __post_init__(self) -> None:
        for name in ("position", "velocity", "attitude_deg", "Omega"):
            object.__setattr__(self, name, frozen_array(getattr(self, name), name, (3,)))
        require(self.rotors in ("hover", "off"), "rotors", f"must be 'hover' or 'off', got {self.rotors!r}")

    def plant_state(self) -> PlantState:
        """The initial true state in the inertial NED frame."""
        r, p, y = np.deg2rad(self.attitude_deg)
        return PlantState(
            x=up_to_ned(self.position),
            v=up_to_ned(self.velocity),
            R=euler_zyx_to_R(r, p, y),
            Omega=np.array(self.Omega, dtype=float),
        )


@dataclass(frozen=True)
class PlantConfig:
    """The `[plant]` section (see the module docstring for units and frames)."""

    input_mode: str = "rotors"
    dt: float = 1e-3
    imu_rate: float = 1000.0
    M_max: float = 0.0
    motor_tau: float = -1.0
    ground: bool = False
    ground_height: float = 0.0
    added_mass: AddedMass = field(default_factory=AddedMass)
    initial: InitialState = field(default_factory=InitialState)
    disturbance: Disturbance = field(default_factory=Disturbance)
    imu: ImuModel = field(default_factory=ImuModel)
    mocap: MocapModel = field(default_factory=MocapModel)

    def __post_init__(self) -> None:
        require(
            self.input_mode in INPUT_MODES,
            "input_mode",
            f"must be one of {', '.join(INPUT_MODES)}, got {self.input_mode!r}",
        )
        positive(self.dt, "dt")
        require(self.dt <= 0.01, "dt", f"integration step must be <= 0.01 s, got {self.dt}")
        positive(self.imu_rate, "imu_rate")
        k = (1.0 / self.imu_rate) / self.dt
        require(
            abs(k - round(k)) < 1e-6 and round(k) >= 1,
            "imu_rate",
            f"the IMU period 1/{self.imu_rate} s must be a multiple of dt = {self.dt} s",
        )
        positive(self.M_max, "M_max", allow_zero=True)
        require(math.isfinite(self.motor_tau), "motor_tau", "must be finite")
        require(math.isfinite(self.ground_height), "ground_height", "must be finite")

    @property
    def imu_every(self) -> int:
        """Integration steps per IMU sample."""
        return int(round((1.0 / self.imu_rate) / self.dt))

    def tau(self, vehicle: Vehicle) -> float:
        """Motor time constant in use (s)."""
        return vehicle.motor_tau if self.motor_tau < 0.0 else self.motor_tau

    @staticmethod
    def from_dict(d: dict[str, Any] | None, where: str = "plant") -> "PlantConfig":
        """Build from a scenario's raw `[plant]` table; errors name the dotted field."""
        d = dict(d or {})
        dist = d.pop("disturbance", None)
        cfg = from_dict(PlantConfig, d, where)
        return dataclasses.replace(cfg, disturbance=disturbance_from_dict(dist, f"{where}.disturbance"))


def plant_config_from_dict(d: dict[str, Any] | None, where: str = "plant") -> PlantConfig:
    """Same as `PlantConfig.from_dict`."""
    return PlantConfig.from_dict(d, where)


# --- truth -----------------------------------------------------------------------------------


@dataclass(frozen=True)
class Truth:
    """Ground truth for logging (never for the onboard side).

    t s; x m, v m/s, a m/s^2 (inertial NED); R body FRD -> NED; Omega rad/s body; f N, M N m
    (the wrench acting now); T (4,) rotor thrusts N (direct mode: A^-1 [f, M], unconstrained);
    theta_t, theta_e N m body (eq:theta_e_sim); F_ext N inertial; contact: resting on the ground.
    """

    t: float
    x: np.ndarray
    v: np.ndarray
    a: np.ndarray
    R: np.ndarray
    Omega: np.ndarray
    f: float
    M: np.ndarray
    T: np.ndarray
    theta_t: np.ndarray
    theta_e: np.ndarray
    F_ext: np.ndarray
    contact: bool

    @property
    def q(self) -> np.ndarray:
        """Attitude quaternion (w, x, y, z), body FRD -> NED, w >= 0 (HIL_STATE_QUATERNION)."""
        return R_to_quat(self.R)

    @property
    def euler(self) -> np.ndarray:
        """(roll, pitch, yaw) rad, ZYX."""
        return R_to_euler_zyx(self.R)


# --- the pure core ---------------------------------------------------------------------------


@dataclass(frozen=True)
class SimState:
    """Everything that evolves: time (s), body state, rotors, held wrench (direct mode),
    sensor states, step counter, inertial acceleration now (for the accelerometer), contact."""

    t: float
    k: int
    body: PlantState
    rotor: rot.RotorState
    f_M: tuple[float, np.ndarray]
    imu: ImuState
    mocap: MocapState
    a: np.ndarray
    contact: bool


@dataclass(frozen=True)
class SimModel:
    """What the plant is: vehicle, config and the derived params (built once)."""

    vehicle: Vehicle
    cfg: PlantConfig

    def __post_init__(self) -> None:
        object.__setattr__(self, "params", PlantParams(self.vehicle, self.cfg.added_mass))
        object.__setattr__(self, "tau", self.cfg.tau(self.vehicle))
        object.__setattr__(self, "z_ground", -self.cfg.ground_height)

    params: PlantParams = field(init=False, repr=False)
    tau: float = field(init=False, repr=False)
    z_ground: float = field(init=False, repr=False)


def _wrench(m: SimModel, s: SimState, elapsed: float) -> tuple[Any, np.ndarray, np.ndarray]:
    """(f, M, T) acting `elapsed` s after state s (exact motor lag in rotors mode)."""
    if m.cfg.input_mode == "rotors":
        T = rot.thrust_at(s.rotor, m.tau, elapsed)
        f, M = rot.rotor_wrench(T, m.vehicle)
        return f, M, T
    f, M = s.f_M
    return f, M, np.asarray(m.vehicle.A_inv @ np.array([f, *M]))


def _accel(m: SimModel, s: SimState, body: PlantState, t: float, elapsed: float) -> np.ndarray:
    f, M, _ = _wrench(m, s, elapsed)
    d = m.cfg.disturbance
    return derivative(body.as_tuple(), np.asarray(f), M, d.theta_t(t), m.params, d.F_ext(t))[1]


def _ground(m: SimModel, body: PlantState, a: np.ndarray, v_prev: np.ndarray | None = None,
            h: float = 0.0) -> tuple[PlantState, np.ndarray, bool]:
    """Inelastic flat ground (`# not in paper`, for take-off and touchdown in SIL): below it the
    vehicle stops, levels (yaw kept) and stays at rest until the thrust lifts it.

    The acceleration of a step that ends in contact is the step's mean, (0 - v_prev) / h, with
    v_prev the velocity at the step's start: 0 at rest, and at touchdown the impact's jolt, which
    the accelerometer senses (saturated at its range) as a real one does; the onboard's land
    detector uses it (onboard.node). Without v_prev (the initial state): at rest."""
    if not m.cfg.ground or body.x[2] < m.z_ground or (body.x[2] == m.z_ground and a[2] < 0.0):
        return body, a, False
    yaw = float(R_to_euler_zyx(body.R)[2])
    x = np.array([body.x[0], body.x[1], m.z_ground])
    rest = PlantState(x=x, v=np.zeros(3), R=euler_zyx_to_R(0.0, 0.0, yaw), Omega=np.zeros(3))
    a_mean = np.zeros(3) if v_prev is None else (0.0 - np.asarray(v_prev, dtype=float)) / h
    return rest, a_mean, True


def sim_init(m: SimModel, rng: np.random.Generator) -> tuple[SimState, ImuSample, MocapSample | None]:
    """Initial state and the samples at t = 0 (RNG draw order: IMU biases, IMU, mocap)."""
    body = m.cfg.initial.plant_state()
    v = m.vehicle
    T0 = rot.hover_thrusts(m.params.m_true * v.g) if m.cfg.initial.rotors == "hover" else np.zeros(4)
    rs = rot.rotor_init(T0, v)
    f0, M0 = rot.rotor_wrench(rs.T, v)
    if m.cfg.input_mode == "direct":
        f0, M0 = (float(f0), np.asarray(M0)) if m.cfg.initial.rotors == "hover" else (0.0, np.zeros(3))
    imu_state = m.cfg.imu.init(rng)
    s = SimState(
        t=0.0, k=0, body=body, rotor=rs, f_M=(float(f0), np.asarray(M0)), imu=imu_state,
        mocap=m.cfg.mocap.init(0.0), a=np.zeros(3), contact=False,
    )
    a = _accel(m, s, body, 0.0, 0.0)
    body, a, contact = _ground(m, body, a)
    s = replace(s, body=body, a=a, contact=contact)
    return _sense(m, s, rng, imu_due=True)


def _sense(
    m: SimModel, s: SimState, rng: np.random.Generator, imu_due: bool
) -> tuple[SimState, ImuSample | None, MocapSample | None]:
    imu_sample = None
    if imu_due:
        imu_state, imu_sample = m.cfg.imu.step(
            s.imu, ImuTruth(s.t, s.body.R, s.body.Omega, s.a), rng, 1.0 / m.cfg.imu_rate
        )
        s = replace(s, imu=imu_state)
    mocap_state, mocap_sample = m.cfg.mocap.step(s.mocap, MocapTruth(s.t, s.body.x, s.body.R), rng, m.cfg.dt)
    return replace(s, mocap=mocap_state), imu_sample, mocap_sample


def sim_apply(m: SimModel, s: SimState, cmd: rot.RotorCommand | rot.WrenchCommand) -> SimState:
    """Hold a new actuator command; a bad command raises (ValueError/TypeError), s unchanged."""
    if m.cfg.input_mode == "rotors":
        if not isinstance(cmd, rot.RotorCommand):
            raise TypeError(f"input_mode 'rotors' takes a RotorCommand, got {type(cmd).__name__}")
        u = np.asarray(cmd.u, dtype=float)
        if u.shape != (4,):
            raise ValueError(f"rotor command must have shape (4,), got {u.shape}")
        return replace(s, rotor=rot.rotor_command(s.rotor, u, m.vehicle))
    if not isinstance(cmd, rot.WrenchCommand):
        raise TypeError(f"input_mode 'direct' takes a WrenchCommand, got {type(cmd).__name__}")
    return replace(s, f_M=rot.wrench_command(cmd, m.cfg.M_max))


def sim_step(
    m: SimModel, s: SimState, rng: np.random.Generator
) -> tuple[SimState, ImuSample | None, MocapSample | None]:
    """Advance one integration step m.cfg.dt: RK4 (exact lag inside), ground, then sensors."""
    h = m.cfg.dt
    t0 = s.t
    d = m.cfg.disturbance
    p = m.params

    def deriv(t: float, y: tuple[np.ndarray, ...]) -> tuple[np.ndarray, ...]:
        f, M, _ = _wrench(m, s, t - t0)
        return derivative(y, np.asarray(f), M, d.theta_t(t), p, d.F_ext(t))

    y = rk4_step(deriv, t0, s.body.as_tuple(), h, SO3_SLOTS)
    body = PlantState.from_tuple(y)
    rs = rot.rotor_advance(s.rotor, m.tau, h) if m.cfg.input_mode == "rotors" else s.rotor
    k = s.k + 1
    t = k * h  # no drift from summing h
    s1 = replace(s, t=t, k=k, body=body, rotor=rs)
    a = _accel(m, s1, body, t, 0.0)
    body, a, contact = _ground(m, body, a, s.body.v, h)
    s1 = replace(s1, body=body, a=a, contact=contact)
    return _sense(m, s1, rng, imu_due=(k % m.cfg.imu_every == 0))


def sim_truth(m: SimModel, s: SimState) -> Truth:
    f, M, T = _wrench(m, s, 0.0)
    d = m.cfg.disturbance
    theta_t = np.asarray(d.theta_t(s.t))
    F = d.F_ext(s.t)
    return Truth(
        t=s.t, x=s.body.x, v=s.body.v, a=s.a, R=s.body.R, Omega=s.body.Omega, f=float(f),
        M=np.asarray(M), T=np.asarray(T), theta_t=theta_t,
        theta_e=theta_t + gravity_moment(s.body.R, m.params),
        F_ext=np.zeros(3) if F is None else np.asarray(F), contact=s.contact,
    )


# --- the swappable interface -----------------------------------------------------------------


@runtime_checkable
class Plant(Protocol):
    """What a plant process drives: a simulator or the real vehicle's I/O.

    reset(seed) starts over at t = 0; apply(cmd) holds an actuator command until the next apply;
    advance(dt) moves time on by dt (s); imu() / mocap() return the samples produced since the
    previous call (oldest first); truth() is for logging only; t is the plant's time (s).
    Optional (used by the plant process when all three exist, see `SimPlant`): imu_entries(),
    mocap_entries(), truth_entries(), the same data as float tuples.
    """

    @property
    def t(self) -> float: ...

    def reset(self, seed: int) -> None: ...

    def apply(self, actuators: rot.RotorCommand | rot.WrenchCommand) -> None: ...

    def advance(self, dt: float) -> None: ...

    def imu(self) -> tuple[ImuSample, ...]: ...

    def mocap(self) -> tuple[MocapSample, ...]: ...

    def truth(self) -> Truth: ...


class SimPlant:
    """`Plant` implemented by the pure step functions, with a seeded numpy Generator.

    `fast=True` (default) steps with the float-unrolled twin `fast.fast_step`; `fast=False` with
    the readable `sim_step`. Both draw the same random numbers and agree to rounding.
    """

    def __init__(
        self, vehicle: Vehicle, cfg: PlantConfig | None = None, seed: int = 0, fast: bool = True
    ) -> None:
        self.model = SimModel(vehicle, cfg or PlantConfig())
        self.fast = fast
        self._P = _fast.FastParams.of(self.model)
        self._dropouts = self.model.cfg.mocap.dropout_prob > 0.0
        self.reset(seed)
        if fast:  # load (or compile) the numba kernel now, not inside the first tick of a run
            fs, z = self._fs, (0.0, 0.0, 0.0)
            _kernel.rk4_step(fs.y, fs.T, fs.T_cmd, fs.fM, self._P.rotors, z, z, z, z, z, z, self._P.kp)

    @property
    def t(self) -> float:
        return self._fs.t if self.fast else self._s.t

    @property
    def cfg(self) -> PlantConfig:
        return self.model.cfg

    @property
    def state(self) -> SimState:
        """The full simulator state (for tests and snapshots; never for the onboard side)."""
        return _fast.to_sim_state(self._fs) if self.fast else self._s

    def reset(self, seed: int) -> None:
        self.rng = np.random.default_rng(seed)
        self.noise = NoiseStream(self.rng)  # every sensor draw comes from here (block-drawn)
        s, imu0, mocap0 = sim_init(self.model, self.noise)
        self._s = s
        self._fs = _fast.from_sim_state(s)
        self._imu: list[tuple] = [_imu_entry(imu0)]
        self._mocap: list[tuple] = [] if mocap0 is None else [_mocap_entry(mocap0)]

    def apply(self, actuators: rot.RotorCommand | rot.WrenchCommand) -> None:
        if not self.fast:
            self._s = sim_apply(self.model, self._s, actuators)
            return
        m = self.model
        if self._P.rotors:
            if not isinstance(actuators, rot.RotorCommand):
                raise TypeError(
                    f"input_mode 'rotors' takes a RotorCommand, got {type(actuators).__name__}"
                )
            self.apply_fractions(actuators.u)
            return
        if not isinstance(actuators, rot.WrenchCommand):
            raise TypeError(f"input_mode 'direct' takes a WrenchCommand, got {type(actuators).__name__}")
        f, M = rot.wrench_command(actuators, m.cfg.M_max)
        self._fs = self._fs._replace(fM=(float(f), float(M[0]), float(M[1]), float(M[2])))

    def apply_fractions(self, u: tuple[float, float, float, float]) -> None:
        """`apply(RotorCommand(u))` for four floats (rotor thrust fractions of T_max): the float
        interface's apply, without the command object (the plant process's 1 kHz path)."""
        if not (self.fast and self._P.rotors):
            self.apply(rot.RotorCommand(u))
            return
        s = self._fs
        self._fs = _tnew(_fast.FastState, (s.t, s.k, s.y, s.T, _rotor_cmd_floats(u, self._P), *s[5:]))

    def advance(self, dt: float) -> None:
        """Advance by dt (s), a positive multiple of cfg.dt (ValueError otherwise)."""
        h = self.model.cfg.dt
        n = round(dt / h) if math.isfinite(dt) else 0
        if n < 1 or abs(n * h - dt) > _TOL * max(1.0, dt):
            raise ValueError(f"advance(dt={dt!r}): dt must be a positive multiple of plant.dt = {h}")
        # rollback point: at most 12 (IMU) + 6 (mocap) normals and 1 uniform (dropouts) per step
        saved = (self._s, self._fs, len(self._imu), len(self._mocap),
                 self.noise.mark(18 * n, n if self._dropouts else 0))
        for _ in range(n):
            if self.fast:
                self._fs, imu, mocap = _fast.fast_step(self._P, self._fs, self.noise)
                finite = math.isfinite(sum(self._fs.y))
            else:
                with np.errstate(over="ignore", invalid="ignore"):  # checked just below
                    self._s, imu_s, mocap_s = sim_step(self.model, self._s, self.noise)
                imu = None if imu_s is None else _imu_entry(imu_s)
                mocap = None if mocap_s is None else _mocap_entry(mocap_s)
                finite = all(bool(np.all(np.isfinite(a))) for a in self._s.body.as_tuple())
            if not finite:  # the integration blew up: restore everything, then say so
                self._s, self._fs = saved[0], saved[1]
                del self._imu[saved[2]:], self._mocap[saved[3]:]
                self.noise.restore(saved[4])
                raise FloatingPointError(
                    f"plant state became non-finite in advance(dt={dt}) from t = {self.t}; state kept"
                )
            if imu is not None:
                self._imu.append(imu)
            if mocap is not None:
                self._mocap.append(mocap)

    def imu(self) -> tuple[ImuSample, ...]:
        out, self._imu = tuple(_fast.imu_sample(e) for e in self._imu), []
        return out

    def mocap(self) -> tuple[MocapSample, ...]:
        out, self._mocap = tuple(_fast.mocap_sample(e) for e in self._mocap), []
        return out

    def truth(self) -> Truth:
        if self.fast:
            return fast_truth(self._P, self._fs)
        return sim_truth(self.model, self._s)

    # --- the float interface (optional for a `Plant`; the plant process uses it when present) ---

    def imu_entries(self) -> list[tuple]:
        """`imu()` as flat float tuples (t, gyro 3, accel 3, temperature), without numpy."""
        out, self._imu = self._imu, []
        return out

    def mocap_entries(self) -> list[tuple]:
        """`mocap()` as flat float tuples (t, x 3, q 4 (w, x, y, z)), without numpy."""
        out, self._mocap = self._mocap, []
        return out

    def theta_entries(self) -> tuple[tuple, tuple]:
        """(theta_t, theta_e) of `truth()` as float tuples (N m, body)."""
        if not self.fast:
            tr = sim_truth(self.model, self._s)
            return tuple(map(float, tr.theta_t)), tuple(map(float, tr.theta_e))
        return fast_theta(self._P, self._fs)

    def truth_entries(self) -> tuple[tuple, tuple, tuple, tuple, tuple]:
        """(x, v, a, R 9 entries row-major, Omega) of `truth()` as float tuples."""
        if not self.fast:
            tr = sim_truth(self.model, self._s)
            return (tuple(map(float, tr.x)), tuple(map(float, tr.v)), tuple(map(float, tr.a)),
                    tuple(map(float, np.ravel(tr.R))), tuple(map(float, tr.Omega)))
        s = self._fs
        y = s.y
        return y[0:3], y[3:6], s.a, y[6:15], y[15:18]


def _imu_entry(smp: ImuSample) -> tuple:
    g, a = smp.gyro, smp.accel
    return (smp.t, float(g[0]), float(g[1]), float(g[2]), float(a[0]), float(a[1]), float(a[2]), smp.temperature)


def _mocap_entry(smp: MocapSample) -> tuple:
    return (smp.t, *map(float, smp.x), *map(float, smp.q))


def _rotor_cmd_floats(u: Any, P: _fast.FastParams) -> tuple:
    """`rotor.command_to_thrust` in floats (same clip, same errors) for the 1 kHz apply path."""
    if isinstance(u, np.ndarray):
        if u.shape != (4,):
            raise ValueError(f"rotor command must have shape (4,), got {u.shape}")
        u = u.tolist()
    elif not isinstance(u, (list, tuple)) or len(u) != 4:
        raise ValueError(f"rotor command must have shape (4,), got {u!r}")
    lo, hi = P.T_lo, P.T_hi
    u0, u1, u2, u3 = u
    if type(u0) is float and type(u1) is float and type(u2) is float and type(u3) is float and (
            math.isfinite(u0 + u1 + u2 + u3)):  # the 1 kHz case: four finite floats
        T0, T1, T2, T3 = u0 * hi, u1 * hi, u2 * hi, u3 * hi
        return (lo if T0 < lo else (hi if T0 > hi else T0), lo if T1 < lo else (hi if T1 > hi else T1),
                lo if T2 < lo else (hi if T2 > hi else T2), lo if T3 < lo else (hi if T3 > hi else T3))
    out = []
    for v in u:
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ValueError(f"actuator commands not finite: {u!r}")
        T = v * hi
        out.append(lo if T < lo else (hi if T > hi else float(T)))
    return tuple(out)


def fast_truth(P: _fast.FastParams, s: _fast.FastState) -> Truth:
    """`sim_truth` from a FastState, without rebuilding the SimState."""
    y = s.y
    f, M0, M1, M2 = _fast.wrench_now(P, s)
    T = _fast.thrust_now(P, s) if P.rotors else tuple((P.Ai[4 * i] * f + P.Ai[4 * i + 1] * M0 + P.Ai[4 * i + 2] * M1
                                    + P.Ai[4 * i + 3] * M2) for i in range(4))
    th, te = fast_theta(P, s)
    return Truth(
        t=s.t, x=np.array(y[0:3]), v=np.array(y[3:6]), a=np.array(s.a),
        R=np.array(y[6:15]).reshape(3, 3), Omega=np.array(y[15:18]), f=float(f),
        M=np.array((M0, M1, M2)), T=np.array(T), theta_t=np.array(th), theta_e=np.array(te),
        F_ext=np.array(P.force(s.t)), contact=s.contact,
    )  # fmt: skip


def fast_theta(P: _fast.FastParams, s: _fast.FastState) -> tuple[tuple, tuple]:
    """(theta_t, theta_e) N m body as float tuples: theta_e = theta_t + m_a g (r_a x R^T e3)
    (eq:theta_e_sim; R^T e3 is R's third row)."""
    y = s.y
    th = P.theta(s.t)
    c0, c1, c2 = P.mgr
    r20, r21, r22 = y[12], y[13], y[14]
    gm = (c1 * r22 - c2 * r21, c2 * r20 - c0 * r22, c0 * r21 - c1 * r20)
    return tuple(th), (th[0] + gm[0], th[1] + gm[1], th[2] + gm[2])


__all__ = [
    "ConfigError",
    "InitialState",
    "PlantConfig",
    "plant_config_from_dict",
    "Truth",
    "SimState",
    "SimModel",
    "sim_init",
    "sim_apply",
    "sim_step",
    "sim_truth",
    "Plant",
    "SimPlant",
]
