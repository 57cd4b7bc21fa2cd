"""Seeded sensor models of the simulated plant: an IMU (gyro + accelerometer) and motion capture.

Every model is a frozen config with `init(rng)` and a pure
`step(state, truth, rng, dt) -> (state, sample)`; randomness comes only from the numpy
`Generator` passed in, so the same seed gives identical samples.

IMU (body FRD, at the body origin; `# not in paper`: no lever arm, no g-sensitivity)
    gyro  = S C Omega        + b_g + n_g
    accel = S C R^T (a - g e3) + b_a + n_a     (specific force; at rest level: [0, 0, -g])
with C = exp(misalignment^) a small fixed rotation of the sensor axes, S = diag(1 + scale),
n ~ N(0, sigma_d^2) white with sigma_d = noise_density * sqrt(1/dt) (dt = sample period, so
sigma_d = N sqrt(rate)), b = bias + b_rw, b_rw a random walk b_rw[k+1] = b_rw[k] +
bias_random_walk sqrt(dt) w[k] (variance grows as bias_random_walk^2 t), a turn-on bias drawn
once at `init` with std `bias_init_std`, then saturation at +-range (and optional quantisation).

Defaults, typical of the InvenSense MPU-9250 (Navio2's IMU; datasheet rev 1.1):
  gyro: noise density 0.01 deg/s/sqrt(Hz) = 1.745e-4 rad/s/sqrt(Hz) (datasheet), full scale
    +-2000 deg/s = 34.91 rad/s (the flight-control setting), LSB 1/16.4 deg/s (quantisation off by
    default); bias random walk 3e-5 rad/s^2/sqrt(Hz) and turn-on bias residual 5e-3 rad/s (0.3
    deg/s, after a level calibration; the datasheet's uncalibrated ZRO is +-5 deg/s) are typical
    Allan-variance figures for MPU-class MEMS, not datasheet numbers.
  accel: noise density 300 ug/sqrt(Hz) = 2.94e-3 m/s^2/sqrt(Hz) (datasheet), full scale +-16 g;
    bias random walk 6e-4 m/s^3/sqrt(Hz), turn-on residual 0.02 m/s^2 (~2 mg; typical figures).
  temperature: constant 25 degC.

Mocap (OptiTrack-like: Prime-series cameras streaming rigid bodies from Motive)
    capture at `rate` (250 Hz, the paper's experiment); position (m, inertial NED) with white noise
    `position_std` (0.3 mm, a typical well-calibrated volume), attitude R exp(delta^) with delta ~
    N(0, attitude_std^2) per axis (1.5e-3 rad ~ 0.09 deg); each frame is delivered `latency` s after
    capture (5 ms: camera exposure + Motive solve + streaming, typical end-to-end figures), through a
    delay line at the caller's step resolution; optional burst dropouts (a frame starts a dropout
    with probability `dropout_prob`, a dropout lasts a geometric number of frames of mean
    `dropout_mean_frames`). A sample's `t` is its capture time (the mocap system's timestamp);
    the pose is NED/FRD as MAVLink's ATT_POS_MOCAP (quaternion w, x, y, z, body -> NED).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from geol1.config import frozen_array, positive, require
from geol1.frames import G, e3
from geol1.so3 import R_to_quat, exp

Array = np.ndarray

DEG = math.pi / 180.0


def specific_force(R: Array, a: Array, g: float = G) -> Array:
    """Specific force R^T (a - g e3) (m/s^2, body FRD) for inertial acceleration a (NED)."""
    v = np.asarray(a, dtype=float) - g * e3
    return (v[..., None, :] @ np.asarray(R, dtype=float))[..., 0, :]


# --- the noise source ------------------------------------------------------------------------


class NoiseStream:
    """A seeded numpy Generator's draws served from blocks: what the plant's sensor models take as
    `rng`. It answers the two calls the models make, `standard_normal(size)` and `random()`,
    plus `normals(n)` (a list of floats, for the float step of `sim_plant.fast`). Normals come from
    blocks of `block` drawn with `gen.standard_normal(block)`, uniforms from blocks of `ublock`
    drawn with `gen.random(ublock)`, each refilled when exhausted. The sequence is a pure function
    of the seed and of the order of requests, so the same seed gives the same samples. numpy's
    normals are drawn sequentially from the bit generator, so while only normals are requested
    (the default sensors: no mocap dropouts) the samples are exactly those of direct
    `gen.standard_normal` calls; with dropouts enabled the uniforms come from their own blocks and
    the sequence differs from drawing each request directly (documented change; a direct draw
    costs ~1 us per call on the 1 kHz path, plus a Generator-state snapshot per step for the
    plant's rollback).

    `mark(n_normals, n_uniforms)` / `restore(mark)`: a cheap rollback point for the next requests
    of up to that many draws (the Generator's own state is saved only when a refill could happen
    within them)."""

    def __init__(self, gen: np.random.Generator, block: int = 4096, ublock: int = 256) -> None:
        if block < 1 or ublock < 1:
            raise ValueError(f"NoiseStream blocks must be >= 1, got {block}, {ublock}")
        self.gen = gen
        self.block = int(block)
        self.ublock = int(ublock)
        self._n: list[float] = []
        self._i = 0
        self._u: list[float] = []
        self._ui = 0

    def normals(self, n: int) -> list[float]:
        """The next n standard normals."""
        i = self._i
        j = i + n
        if j > len(self._n):
            rest = self._n[i:]
            self._n = rest + self.gen.standard_normal(max(self.block, n - len(rest))).tolist()
            i, j = 0, n
        self._i = j
        return self._n[i:j]

    def standard_normal(self, size: Any = None) -> Any:
        """Generator.standard_normal's interface (a float for size None, else an array)."""
        if size is None:
            return self.normals(1)[0]
        shape = (size,) if isinstance(size, int) else tuple(size)
        n = int(np.prod(shape)) if shape else 1
        return np.array(self.normals(n), dtype=float).reshape(shape)

    def random(self) -> float:
        """One uniform draw in [0, 1)."""
        if self._ui >= len(self._u):
            self._u = self.gen.random(self.ublock).tolist()
            self._ui = 0
        u = self._u[self._ui]
        self._ui += 1
        return u

    def mark(self, n_normals: int, n_uniforms: int) -> tuple:
        st = None
        if self._i + n_normals > len(self._n) or self._ui + n_uniforms > len(self._u):
            st = self.gen.bit_generator.state
        return (self._n, self._i, self._u, self._ui, st)

    def restore(self, mark: tuple) -> None:
        self._n, self._i, self._u, self._ui, st = mark
        if st is not None:
            self.gen.bit_generator.state = st


# --- IMU -------------------------------------------------------------------------------------


@dataclass(frozen=True)
class AxisModel:
    """One 3-axis inertial sensor. Units: gyro rad/s (density rad/s/sqrt(Hz), random walk
    rad/s^2/sqrt(Hz)); accel m/s^2 (density m/s^2/sqrt(Hz), random walk m/s^3/sqrt(Hz)).

    bias: constant bias (3,); bias_init_std: std of a turn-on bias drawn at `init`;
    misalignment: rotation vector (rad) of the sensor axes w.r.t. body; scale: scale-factor
    errors (3,) (reading = (1 + scale) * true); range: saturation (+-); resolution: quantum
    (0 = none).
    """

    noise_density: float
    bias_random_walk: float
    range: float
    bias_init_std: float = 0.0
    bias: Array = field(default_factory=lambda: np.zeros(3))
    misalignment: Array = field(default_factory=lambda: np.zeros(3))
    scale: Array = field(default_factory=lambda: np.zeros(3))
    resolution: float = 0.0

    def __post_init__(self) -> None:
        positive(self.noise_density, "noise_density", allow_zero=True)
        positive(self.bias_random_walk, "bias_random_walk", allow_zero=True)
        positive(self.bias_init_std, "bias_init_std", allow_zero=True)
        positive(self.range, "range")
        positive(self.resolution, "resolution", allow_zero=True)
        object.__setattr__(self, "bias", frozen_array(self.bias, "bias", (3,)))
        object.__setattr__(self, "misalignment", frozen_array(self.misalignment, "misalignment", (3,)))
        object.__setattr__(self, "scale", frozen_array(self.scale, "scale", (3,)))
        require(bool(np.all(self.scale > -1.0)), "scale", f"must be > -1 per axis, got {self.scale}")
        require(
            float(np.linalg.norm(self.misalignment)) < 0.5,
            "misalignment",
            f"must be a small rotation (< 0.5 rad), got {self.misalignment}",
        )
        K = np.diag(1.0 + self.scale) @ exp(self.misalignment)  # S C
        K.setflags(write=False)
        object.__setattr__(self, "K", K)

    K: Array = field(init=False, repr=False, compare=False)

    def measure(self, true: Array, b: Array, rng: np.random.Generator, dt: float) -> Array:
        """One reading (..., 3) of the true quantity with total bias b; draws 3 normals/sample."""
        n = rng.standard_normal(np.shape(true)) * (self.noise_density / math.sqrt(dt))
        y = true @ self.K.T + b + n
        if self.resolution > 0.0:
            y = np.round(y / self.resolution) * self.resolution
        return np.clip(y, -self.range, self.range)


@dataclass(frozen=True)
class GyroModel(AxisModel):
    """Gyro (rad/s) with MPU-9250-like defaults (module docstring)."""

    noise_density: float = 0.01 * DEG  # rad/s/sqrt(Hz), datasheet 0.01 deg/s/sqrt(Hz)
    bias_random_walk: float = 3e-5  # rad/s^2/sqrt(Hz), typical MEMS
    range: float = 2000 * DEG  # rad/s, +-2000 deg/s full scale
    bias_init_std: float = 5e-3  # rad/s, residual after calibration


@dataclass(frozen=True)
class AccelModel(AxisModel):
    """Accelerometer (m/s^2) with MPU-9250-like defaults (module docstring)."""

    noise_density: float = 300e-6 * G  # m/s^2/sqrt(Hz), datasheet 300 ug/sqrt(Hz)
    bias_random_walk: float = 6e-4  # m/s^3/sqrt(Hz), typical MEMS
    range: float = 16 * G  # m/s^2, +-16 g full scale
    bias_init_std: float = 0.02  # m/s^2, residual after calibration


@dataclass(frozen=True)
class ImuTruth:
    """What the IMU senses: R (body FRD -> NED), Omega (rad/s body), a (m/s^2 inertial NED), t (s)."""

    t: float
    R: Array
    Omega: Array
    a: Array


@dataclass(frozen=True)
class ImuState:
    """Bias states (..., 3): b_g (rad/s), b_a (m/s^2), each turn-on + random walk (no constant)."""

    b_g: Array
    b_a: Array


@dataclass(frozen=True)
class ImuSample:
    """One IMU reading (HIL_SENSOR-like): t (s), gyro (rad/s, FRD), accel (m/s^2, FRD), temperature (degC)."""

    t: float
    gyro: Array
    accel: Array
    temperature: float


@dataclass(frozen=True)
class ImuModel:
    """IMU config (MPU-9250-like defaults, see the module docstring); g in m/s^2."""

    gyro: GyroModel = field(default_factory=GyroModel)
    accel: AccelModel = field(default_factory=AccelModel)
    temperature: float = 25.0
    g: float = G

    def __post_init__(self) -> None:
        positive(self.g, "g")

    def init(self, rng: np.random.Generator, shape: tuple[int, ...] = ()) -> ImuState:
        """Draw the turn-on biases (gyro first, then accel)."""
        b_g = rng.standard_normal(shape + (3,)) * self.gyro.bias_init_std
        b_a = rng.standard_normal(shape + (3,)) * self.accel.bias_init_std
        return ImuState(b_g=b_g, b_a=b_a)

    def step(
        self, s: ImuState, truth: ImuTruth, rng: np.random.Generator, dt: float
    ) -> tuple[ImuState, ImuSample]:
        """Sample at truth.t, then random-walk the biases over the sample period dt (s).

        Draw order (fixed, for reproducibility): gyro noise, accel noise, gyro walk, accel walk.
        """
        f_b = specific_force(truth.R, truth.a, self.g)
        gyro = self.gyro.measure(np.asarray(truth.Omega, dtype=float), s.b_g + self.gyro.bias, rng, dt)
        accel = self.accel.measure(f_b, s.b_a + self.accel.bias, rng, dt)
        sq = math.sqrt(dt)
        b_g = s.b_g + rng.standard_normal(np.shape(s.b_g)) * (self.gyro.bias_random_walk * sq)
        b_a = s.b_a + rng.standard_normal(np.shape(s.b_a)) * (self.accel.bias_random_walk * sq)
        return ImuState(b_g=b_g, b_a=b_a), ImuSample(truth.t, gyro, accel, self.temperature)


# --- motion capture --------------------------------------------------------------------------


@dataclass(frozen=True)
class MocapTruth:
    """Pose the mocap sees at time t (s): x (m, NED), R (body FRD -> NED)."""

    t: float
    x: Array
    R: Array


@dataclass(frozen=True)
class MocapSample:
    """A mocap frame (ATT_POS_MOCAP-like): capture time t (s), x (m, NED), q (w, x, y, z) body->NED."""

    t: float
    x: Array
    q: Array


@dataclass(frozen=True)
class MocapState:
    """t_next: next capture time (s); queue: frames in flight as (t_release, sample); in_dropout."""

    t_next: float
    queue: tuple[tuple[float, MocapSample], ...] = ()
    in_dropout: bool = False
    dropped: int = 0


@dataclass(frozen=True)
class MocapModel:
    """Mocap config (OptiTrack-like defaults, see the module docstring). rate Hz, latency s."""

    rate: float = 250.0
    position_std: float = 3e-4
    attitude_std: float = 1.5e-3
    latency: float = 5e-3
    dropout_prob: float = 0.0
    dropout_mean_frames: float = 1.0

    def __post_init__(self) -> None:
        positive(self.rate, "rate")
        positive(self.position_std, "position_std", allow_zero=True)
        positive(self.attitude_std, "attitude_std", allow_zero=True)
        positive(self.latency, "latency", allow_zero=True)
        require(
            math.isfinite(self.dropout_prob) and 0.0 <= self.dropout_prob < 1.0,
            "dropout_prob",
            f"must be in [0, 1), got {self.dropout_prob!r}",
        )
        require(
            math.isfinite(self.dropout_mean_frames) and self.dropout_mean_frames >= 1.0,
            "dropout_mean_frames",
            f"must be >= 1, got {self.dropout_mean_frames!r}",
        )

    @property
    def period(self) -> float:
        return 1.0 / self.rate

    def init(self, t0: float = 0.0) -> MocapState:
        """First capture at t0."""
        return MocapState(t_next=float(t0))

    def step(
        self, s: MocapState, truth: MocapTruth, rng: np.random.Generator, dt: float
    ) -> tuple[MocapState, MocapSample | None]:
        """Called once per caller step at time truth.t (dt: the caller's step, s).

        Captures a frame when truth.t has reached the next capture time (at most one per call, so
        call at least at `rate`), queues it for release at capture + latency, and returns the
        newest frame whose release time has come (None if none; older released frames are
        superseded, as a latest-value stream does). Draws 6 normals per capture and, only when
        dropouts are enabled, one uniform per capture.
        """
        del dt
        t = float(truth.t)
        eps = 1e-9  # s, tolerance on the capture clock so float sums of dt do not skip frames
        queue = s.queue
        in_dropout, dropped, t_next = s.in_dropout, s.dropped, s.t_next
        if t + eps >= t_next:
            n = rng.standard_normal(6)
            drop = False
            if self.dropout_prob > 0.0:
                u = rng.random()
                if in_dropout:
                    in_dropout = u >= 1.0 / self.dropout_mean_frames  # leave w.p. 1/mean
                else:
                    in_dropout = u < self.dropout_prob
                drop = in_dropout
            if drop:
                dropped += 1
            else:
                x = np.asarray(truth.x, dtype=float) + self.position_std * n[:3]
                R = np.asarray(truth.R, dtype=float) @ exp(self.attitude_std * n[3:])
                sample = MocapSample(t=t, x=x, q=R_to_quat(R))
                queue = queue + ((t + self.latency, sample),)
            t_next = t_next + self.period
            if t_next <= t:  # the caller skipped frames: resynchronise, do not burst
                t_next = t + self.period
        out = None
        keep = []
        for tr, smp in queue:
            if tr <= t + eps:
                out = smp
            else:
                keep.append((tr, smp))
        return replace(s, t_next=t_next, queue=tuple(keep), in_dropout=in_dropout, dropped=dropped), out
