"""Velocity (and position) from motion-capture positions: a constant-velocity Kalman filter.

The ground gets mocap positions (250 Hz in the experiment, with latency and noise, possibly
dropped, duplicated or reordered by the link) and needs v for the position law (eq:ev). Model,
per inertial axis (the three axes share dt and noise, hence one 2x2 covariance):

    state [x, v],  x_dot = v,  v_dot = w,  w white acceleration noise of PSD q_acc (m^2/s^3)
    F = [[1, dt], [0, 1]],  Q = q_acc [[dt^3/3, dt^2/2], [dt^2/2, dt]]
    measurement z = x + n,  n ~ N(0, r_pos),  r_pos = sigma_pos^2

dt is taken from the samples' own timestamps (the capture time, e.g. ATT_POS_MOCAP.time_usec),
never from arrival time, so link jitter does not become velocity noise. The estimate refers to
the last sample's timestamp; `filter_predict(s, t)` extrapolates it to another time (e.g. now,
to compensate the mocap latency: x + v (t - t_s)).

Robustness (each case returns the state unchanged and says why in the telemetry):
  * non-finite position or timestamp: rejected;
  * timestamp not after the last accepted one (duplicate or out of order): rejected;
  * innovation beyond `gate_sigma` standard deviations (mocap glitch): rejected, but after
    `max_rejects` consecutive gate rejections the filter re-initialises at the measurement
    (the vehicle really is there, e.g. after a reset);
  * a gap longer than `reset_after` seconds: re-initialise at the measurement with v = 0 and the
    initial covariance (a velocity extrapolated across a long outage is not trustworthy);
    shorter gaps (e.g. 100 ms) are simply predicted across, the covariance growing with dt.
Defaults (q_acc = 1 m^2/s^3, sigma_pos = 1 mm), measured at 250 Hz on the paper's circle
(2 m/s, 4 m/s^2): velocity error 2.2 cm/s rms noise-free (lag), 5.5 cm/s rms with 1 mm noise;
a larger q_acc trades lag for noise (q = 20: 0.4 cm/s lag, 15 cm/s noise). Passing the known
acceleration `a_in` removes most of the lag at the same noise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import NamedTuple

import numpy as np

from geol1.config import from_dict, positive, require

Array = np.ndarray


@dataclass(frozen=True)
class FilterConfig:
    """q_acc m^2/s^3 acceleration PSD; sigma_pos m mocap noise std; reset_after s; gate_sigma
    (0 = no gate); max_rejects consecutive gate rejections before re-initialising; sigma_v0 m/s
    initial velocity std."""

    q_acc: float = 1.0
    sigma_pos: float = 1e-3
    reset_after: float = 0.5
    gate_sigma: float = 8.0
    max_rejects: int = 5
    sigma_v0: float = 1.0

    def __post_init__(self) -> None:
        positive(self.q_acc, "q_acc")
        positive(self.sigma_pos, "sigma_pos")
        positive(self.reset_after, "reset_after")
        positive(self.gate_sigma, "gate_sigma", allow_zero=True)
        require(self.max_rejects >= 1, "max_rejects", f"must be >= 1, got {self.max_rejects!r}")
        positive(self.sigma_v0, "sigma_v0")


def config_from_dict(d: dict, where: str = "ground.velocity_filter") -> FilterConfig:
    """FilterConfig from a TOML table; errors name the dotted field."""
    return from_dict(FilterConfig, d, where)


@dataclass(frozen=True)
class FilterState:
    """t s (timestamp of the last accepted sample), x m, v m/s (inertial), P = [[p00, p01],
    [p01, p11]] shared by the axes (m^2, m^2/s, m^2/s^2); `initialised`; `rejects` consecutive
    gate rejections."""

    t: float = -math.inf
    x: Array = field(default_factory=lambda: np.zeros(3))
    v: Array = field(default_factory=lambda: np.zeros(3))
    p00: float = 0.0
    p01: float = 0.0
    p11: float = 0.0
    initialised: bool = False
    rejects: int = 0


@dataclass(frozen=True)
class FilterTelemetry:
    """accepted; reason ('' | 'init' | 'reset' | 'non-finite' | 'stale' | 'gate');
    innovation m (zeros when not updated); dt s since the previous accepted sample."""

    accepted: bool
    reason: str
    innovation: Array
    dt: float


def filter_init() -> FilterState:
    """An empty filter; the first valid sample initialises it."""
    return FilterState()


def _start(t: float, x: Array, cfg: FilterConfig) -> FilterState:
    return FilterState(
        t=t, x=x.copy(), v=np.zeros(3), p00=cfg.sigma_pos**2, p01=0.0, p11=cfg.sigma_v0**2,
        initialised=True, rejects=0,
    )


def filter_step(
    s: FilterState, t: float, x_meas: Array, cfg: FilterConfig, a_in: Array | None = None
) -> tuple[FilterState, FilterTelemetry]:
    """Fuse one mocap position sample x_meas (m, inertial) taken at time t (s).

    `a_in` (m/s^2, inertial, optional): a known acceleration over the interval, e.g. the ground's
    model acceleration g e3 + F/m + sigma_f for the thrust it commanded. The prediction then
    integrates it (x += v dt + a dt^2/2, v += a dt) and the process noise only has to cover the
    residual, which removes the constant-velocity model's lag (test: 2 cm/s -> < 1 mm/s rms on
    the paper's circle). A non-finite a_in is ignored.
    """
    x_meas = np.asarray(x_meas, dtype=float)
    zero = np.zeros(3)
    if not (math.isfinite(t) and x_meas.shape == (3,) and np.all(np.isfinite(x_meas))):
        return s, FilterTelemetry(False, "non-finite", zero, 0.0)
    if not s.initialised:
        return _start(t, x_meas, cfg), FilterTelemetry(True, "init", zero, 0.0)
    dt = t - s.t
    if not dt > 0.0:
        return s, FilterTelemetry(False, "stale", zero, dt)
    if dt > cfg.reset_after:
        return _start(t, x_meas, cfg), FilterTelemetry(True, "reset", zero, dt)
    # predict
    q = cfg.q_acc
    p00 = s.p00 + 2.0 * dt * s.p01 + dt * dt * s.p11 + q * dt**3 / 3.0
    p01 = s.p01 + dt * s.p11 + q * dt * dt / 2.0
    p11 = s.p11 + q * dt
    x = s.x + dt * s.v
    v = s.v
    if a_in is not None:
        a_in = np.asarray(a_in, dtype=float)
        if a_in.shape == (3,) and np.all(np.isfinite(a_in)):
            x = x + 0.5 * dt * dt * a_in
            v = v + dt * a_in
    # update, H = [1, 0]
    r = cfg.sigma_pos**2
    S = p00 + r
    innov = x_meas - x
    if cfg.gate_sigma > 0.0 and float(np.max(np.abs(innov))) > cfg.gate_sigma * math.sqrt(S):
        if s.rejects + 1 >= cfg.max_rejects:
            return _start(t, x_meas, cfg), FilterTelemetry(True, "reset", innov, dt)
        return replace(s, rejects=s.rejects + 1), FilterTelemetry(False, "gate", innov, dt)
    k0, k1 = p00 / S, p01 / S
    x = x + k0 * innov
    v = v + k1 * innov
    n00 = (1.0 - k0) * p00
    n01 = (1.0 - k0) * p01
    n11 = p11 - k1 * p01
    out = FilterState(t=t, x=x, v=v, p00=n00, p01=n01, p11=n11, initialised=True, rejects=0)
    return out, FilterTelemetry(True, "", innov, dt)


def filter_predict(s: FilterState, t: float) -> tuple[Array, Array]:
    """(x, v) extrapolated at constant velocity to time t (s); zeros if not initialised."""
    if not s.initialised:
        return np.zeros(3), np.zeros(3)
    h = t - s.t if math.isfinite(t) else 0.0
    return s.x + h * s.v, s.v.copy()


# --- float twin for the 250 Hz ground path (numpy's per-call overhead dominates on 3-vectors) ---


class FilterEntries(NamedTuple):
    """`FilterState` in plain floats: t s, x m and v m/s as 3-tuples, P entries, flags."""

    t: float = -math.inf
    x: tuple = (0.0, 0.0, 0.0)
    v: tuple = (0.0, 0.0, 0.0)
    p00: float = 0.0
    p01: float = 0.0
    p11: float = 0.0
    initialised: bool = False
    rejects: int = 0


def entries_from(s: FilterState) -> FilterEntries:
    """FilterState -> FilterEntries."""
    return FilterEntries(float(s.t), tuple(float(c) for c in s.x), tuple(float(c) for c in s.v),
                         float(s.p00), float(s.p01), float(s.p11), bool(s.initialised), int(s.rejects))


def entries_to(s: FilterEntries) -> FilterState:
    """FilterEntries -> FilterState."""
    return FilterState(t=s.t, x=np.array(s.x, dtype=float), v=np.array(s.v, dtype=float), p00=s.p00,
                       p01=s.p01, p11=s.p11, initialised=s.initialised, rejects=s.rejects)


def _start_f(t: float, x: tuple, cfg: FilterConfig) -> FilterEntries:
    return FilterEntries(t, x, (0.0, 0.0, 0.0), cfg.sigma_pos**2, 0.0, cfg.sigma_v0**2, True, 0)


def filter_step_fast(
    s: FilterEntries, t: float, x_meas: tuple, cfg: FilterConfig, a_in: tuple | None = None
) -> tuple[FilterEntries, bool, str]:
    """`filter_step` in floats: (state, accepted, reason); same rules (tests compare the two).
    x_meas: 3 floats (m, inertial); a_in: None or 3 floats (m/s^2)."""
    z0, z1, z2 = float(x_meas[0]), float(x_meas[1]), float(x_meas[2])
    if not (math.isfinite(t) and math.isfinite(z0) and math.isfinite(z1) and math.isfinite(z2)):
        return s, False, "non-finite"
    if not s.initialised:
        return _start_f(t, (z0, z1, z2), cfg), True, "init"
    dt = t - s.t
    if not dt > 0.0:
        return s, False, "stale"
    if dt > cfg.reset_after:
        return _start_f(t, (z0, z1, z2), cfg), True, "reset"
    q = cfg.q_acc
    p00 = s.p00 + 2.0 * dt * s.p01 + dt * dt * s.p11 + q * dt**3 / 3.0
    p01 = s.p01 + dt * s.p11 + q * dt * dt / 2.0
    p11 = s.p11 + q * dt
    (x0, x1, x2), (v0, v1, v2) = s.x, s.v
    x0, x1, x2 = x0 + dt * v0, x1 + dt * v1, x2 + dt * v2
    if a_in is not None and all(math.isfinite(c) for c in a_in) and len(a_in) == 3:
        h = 0.5 * dt * dt
        x0, x1, x2 = x0 + h * a_in[0], x1 + h * a_in[1], x2 + h * a_in[2]
        v0, v1, v2 = v0 + dt * a_in[0], v1 + dt * a_in[1], v2 + dt * a_in[2]
    S = p00 + cfg.sigma_pos**2
    i0, i1, i2 = z0 - x0, z1 - x1, z2 - x2
    if cfg.gate_sigma > 0.0 and max(abs(i0), abs(i1), abs(i2)) > cfg.gate_sigma * math.sqrt(S):
        if s.rejects + 1 >= cfg.max_rejects:
            return _start_f(t, (z0, z1, z2), cfg), True, "reset"
        return s._replace(rejects=s.rejects + 1), False, "gate"
    k0, k1 = p00 / S, p01 / S
    out = FilterEntries(t, (x0 + k0 * i0, x1 + k0 * i1, x2 + k0 * i2), (v0 + k1 * i0, v1 + k1 * i1, v2 + k1 * i2),
                        (1.0 - k0) * p00, (1.0 - k0) * p01, p11 - k1 * p01, True, 0)
    return out, True, ""


def filter_predict_fast(s: FilterEntries, t: float) -> tuple[tuple, tuple]:
    """`filter_predict` in floats: (x, v) 3-tuples extrapolated at constant velocity to t (s)."""
    if not s.initialised:
        return (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
    h = t - s.t if math.isfinite(t) else 0.0
    (x0, x1, x2), v = s.x, s.v
    return (x0 + h * v[0], x1 + h * v[1], x2 + h * v[2]), v
