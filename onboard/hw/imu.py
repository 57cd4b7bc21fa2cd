"""Chip -> body FRD axis maps, start-up gyro-bias calibration, health checks and IMU fallback.

Axis maps (body = C chip, C a signed permutation written as a string such as "y,x,-z": body x is
chip y, body y is chip x, body z is minus chip z). Defaults for a Navio2 mounted in Emlid's
documented orientation on the frame (ArduPilot's `AHRS_ORIENTATION` = None on Navio2):

* MPU9250: "y,x,-z". ArduPilot's Invensense driver swaps x/y and negates z to reach its FRD body
  frame, and ArduPilot's Navio2 board definition probes the MPU9250 with ROTATION_NONE.
* LSM9DS1 accel/gyro: "x,y,-z". ArduPilot's LSM9DS1 driver maps (x, y, -z) and probes it with
  ROTATION_NONE on Navio2. The map has determinant -1: the LSM9DS1's accel/gyro output axes, as
  ArduPilot treats them, form a left-handed triad. Verify on the bench (README, *Hardware*).
* LSM9DS1 magnetometer: "x,-y,-z" (ArduPilot's Navio2 compass probe uses ROTATION_ROLL_180 on the
  raw axes). The magnetometer is not used by onboard's estimator (yaw comes from mocap).

None of these could be checked against a board here; the bench test in the README checks every
sign (tilt nose-down, roll right, yaw right).

Health (`ImuDevice.read` returns None and records why). A *bad frame* is an SPI error, a frame of
all 0x00 or all 0xFF bytes (MISO floating or held: a chip that stopped answering, or one EMI hit)
or a non-finite value: it is counted (`health.bad_frames`, `health.errors`) and dropped, and the
chip is declared failed only after `bad_frame_limit` bad frames in a row (one glitch is not a dead
chip). `stuck_limit` bit-identical frames in a row also fail it (real sensor noise is several LSB
per sample, so a frozen output is a dead chip).

`RedundantImu` reads the active IMU; on a dropped frame it returns the next healthy IMU's sample
for that read (no tick lost, no switch); on a failure it falls back to the next healthy IMU. A
failed IMU is re-probed every `retry_every` reads (every read while no IMU is healthy): WHO_AM_I,
a read-back of its configuration registers (no writes, no reset: nothing in the 1 kHz loop
sleeps) and one good frame bring it back with its start-up gyro bias. A recovered IMU becomes
available as a fallback again; the active IMU is not switched back to it (no step between two
chips' biases in flight), except when no IMU was active. A chip whose registers were reset (a
brown-out) fails the read-back and stays failed until a restart re-configures and re-calibrates it.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from geol1.config import require
from geol1.onboard.hw.chip import G0, Chip, ProbeError


def axis_map(spec: str) -> np.ndarray:
    """"y,x,-z" -> 3x3 signed permutation C with body = C @ chip; a clear error otherwise."""
    parts = [p.strip() for p in spec.split(",")]
    require(len(parts) == 3, "axes", f"expected three comma-separated axes, got {spec!r}")
    C = np.zeros((3, 3))
    seen = set()
    for i, p in enumerate(parts):
        sign = -1.0 if p.startswith("-") else 1.0
        name = p.lstrip("+-")
        require(name in ("x", "y", "z"), "axes", f"unknown axis {p!r} in {spec!r}")
        require(name not in seen, "axes", f"axis {name!r} used twice in {spec!r}")
        seen.add(name)
        C[i, "xyz".index(name)] = sign
    C.setflags(write=False)
    return C


@dataclass(frozen=True)
class ImuConfig:
    """axes: chip -> body map; calib_samples: gyro-bias samples at start-up (vehicle still);
    calib_max_std: the largest gyro std (rad/s) accepted as "still"; calib_accel_tol: allowed
    | |accel| - g0 | (m/s^2) while calibrating; stuck_limit: identical frames that mean a dead chip;
    bad_frame_limit: bad frames in a row that mean a dead chip (fewer are dropped one by one);
    sample_period_s: the chip's output period (s): calibration reads are paced at it, so
    `calib_samples` reads are that many distinct chip samples."""

    axes: str
    calib_samples: int = 500
    calib_max_std: float = 0.02
    calib_accel_tol: float = 1.0
    stuck_limit: int = 50
    bad_frame_limit: int = 5
    sample_period_s: float = 1e-3

    def __post_init__(self) -> None:
        axis_map(self.axes)
        require(self.calib_samples >= 1, "calib_samples", "must be >= 1")
        require(self.calib_max_std > 0, "calib_max_std", "must be > 0")
        require(self.calib_accel_tol > 0, "calib_accel_tol", "must be > 0")
        require(self.stuck_limit >= 2, "stuck_limit", "must be >= 2")
        require(self.bad_frame_limit >= 1, "bad_frame_limit", "must be >= 1")
        require(0 < self.sample_period_s < 1 and math.isfinite(self.sample_period_s),
                "sample_period_s", "must be in (0, 1) s")


MPU9250_AXES = "y,x,-z"
LSM9DS1_AXES = "x,y,-z"
LSM9DS1_MAG_AXES = "x,-y,-z"


@dataclass(frozen=True)
class BodySample:
    """Body FRD reading: gyro (rad/s, bias removed), accel (m/s^2 specific force), temperature
    (degC), mag (T, body) or None; source: the chip's name."""

    gyro: np.ndarray
    accel: np.ndarray
    temperature: float
    source: str
    mag: np.ndarray | None = None


@dataclass
class ImuHealth:
    """ok False = failed (reason says why); bad_frames: dropped frames (all 0x00/0xFF, non-finite),
    errors: SPI errors, bad_run: bad frames or errors in a row, stuck_run: identical frames in a
    row, last_bad: why the last frame was dropped; recoveries: times a failed chip came back."""

    ok: bool = True
    reason: str = ""
    bad_frames: int = 0
    errors: int = 0
    bad_run: int = 0
    stuck_run: int = 0
    last_bad: str = ""
    recoveries: int = 0


class ImuDevice:
    """One chip with its axis map, gyro bias and health bookkeeping."""

    def __init__(self, chip: Chip, cfg: ImuConfig, mag_axes: str | None = None,
                 clock: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], None] = time.sleep) -> None:
        self.chip = chip
        self._clock = clock
        self._sleep = sleep
        self.cfg = cfg
        self.C = axis_map(cfg.axes)
        self.C_mag = axis_map(mag_axes) if mag_axes else self.C
        self.gyro_bias = np.zeros(3)  # body frame, rad/s
        self.health = ImuHealth(ok=False, reason="not started")
        self._last_raw: bytes | None = None
        self.started = False

    @property
    def name(self) -> str:
        return self.chip.name

    def start(self) -> None:
        """Probe, configure and calibrate; raises ProbeError (with the reason) on failure."""
        self.chip.probe()
        self.chip.configure()
        self.health = ImuHealth()
        self.calibrate()
        self.health = ImuHealth()  # calibration passed: any transient bad frame is forgiven
        self.started = True

    def calibrate(self) -> None:
        """Gyro bias = mean body gyro over `calib_samples` reads while the vehicle is still, one
        read per `sample_period_s` (sleeps to each deadline; a late read is not made up for), so
        the mean covers that many distinct chip samples."""
        n = self.cfg.calib_samples
        T = self.cfg.sample_period_s
        g = np.empty((n, 3))
        a = np.empty((n, 3))
        i = 0
        tries = 0
        t_next = self._clock()
        while i < n:
            tries += 1
            if tries > 3 * n:
                raise ProbeError(f"{self.name}: too many bad frames during gyro calibration")
            wait = t_next - self._clock()
            if wait > 0:
                self._sleep(wait)
            t_next = max(t_next + T, self._clock())
            s = self._read_body(apply_bias=False)
            if s is None:
                continue
            g[i], a[i] = s.gyro, s.accel
            i += 1
        std = float(np.max(np.std(g, axis=0)))
        if std > self.cfg.calib_max_std:
            raise ProbeError(
                f"{self.name}: vehicle moving during gyro calibration (gyro std {std:.3g} rad/s "
                f"> {self.cfg.calib_max_std})"
            )
        amag = float(np.linalg.norm(np.mean(a, axis=0)))
        if abs(amag - G0) > self.cfg.calib_accel_tol:
            raise ProbeError(
                f"{self.name}: |accel| = {amag:.3f} m/s^2 during calibration, expected ~{G0}"
            )
        self.gyro_bias = np.mean(g, axis=0)

    def _fail(self, reason: str) -> None:
        self.health.ok = False
        self.health.reason = reason

    def _bad(self, why: str) -> None:
        """Drop this frame; fail the chip after `bad_frame_limit` of them in a row."""
        h = self.health
        h.bad_run += 1
        h.last_bad = why
        if h.bad_run >= self.cfg.bad_frame_limit:
            self._fail(why if h.bad_run == 1 else f"{h.bad_run} bad frames in a row, last: {why}")

    def _read_body(self, apply_bias: bool = True) -> BodySample | None:
        try:
            s = self.chip.read()
        except (OSError, ValueError) as exc:
            self.health.errors += 1
            self._bad(f"SPI error: {exc}")
            return None
        raw = s.raw
        if raw and (raw.count(0) == len(raw) or raw.count(0xFF) == len(raw)):
            self.health.bad_frames += 1
            self._bad(f"frame of all 0x{raw[0]:02x} bytes (chip not answering)")
            return None
        if raw == self._last_raw:
            self.health.stuck_run += 1
            if self.health.stuck_run + 1 >= self.cfg.stuck_limit:
                self._fail(f"output stuck for {self.health.stuck_run + 1} frames")
                return None
        else:
            self.health.stuck_run = 0
        self._last_raw = raw
        gyro = self.C @ s.gyro
        if apply_bias:
            gyro = gyro - self.gyro_bias
        accel = self.C @ s.accel
        if not (np.all(np.isfinite(gyro)) and np.all(np.isfinite(accel)) and math.isfinite(s.temperature)):
            self.health.bad_frames += 1
            self._bad("non-finite reading")
            return None
        self.health.bad_run = 0
        mag = None if s.mag is None else self.C_mag @ s.mag
        return BodySample(gyro=gyro, accel=accel, temperature=s.temperature, source=self.name, mag=mag)

    def try_recover(self) -> bool:
        """A failed, started chip: WHO_AM_I, configuration read-back, one good frame -> healthy
        again (same gyro bias). False (and still failed, reason updated) otherwise."""
        if not self.started or self.health.ok:
            return self.health.ok
        try:
            self.chip.probe()
            verify = getattr(self.chip, "verify", None)
            if verify is not None:
                verify()
        except (ProbeError, OSError, ValueError) as exc:
            self.health.reason = f"re-probe failed: {exc}"
            return False
        old = self.health
        self.health = ImuHealth(bad_frames=old.bad_frames, errors=old.errors,
                                recoveries=old.recoveries + 1)
        self._last_raw = None
        if self._read_body() is None or not self.health.ok:
            self.health.ok = False
            self.health.recoveries = old.recoveries
            self.health.reason = f"re-probe: bad frame ({self.health.last_bad or self.health.reason})"
            return False
        return True

    def read(self) -> BodySample | None:
        """One body-frame sample, or None: a dropped frame (health.last_bad says why) or a failed
        chip (health.ok False, health.reason; a failed chip is not read until `try_recover`)."""
        if self.started and not self.health.ok:
            return None
        return self._read_body()

    def transfers(self) -> int:
        return self.chip.transfers()

    def close(self) -> None:
        self.chip.close()


@dataclass
class FallbackEvent:
    """An IMU switch: from -> to ("" = no IMU left), and why (the failed IMU's health reason)."""

    frm: str
    to: str
    reason: str


@dataclass
class RecoveryEvent:
    """A failed IMU read well again after a re-probe; `active`: it became the active IMU."""

    name: str
    active: bool


@dataclass
class RedundantImu:
    """IMUs in order of preference; the first that starts is active, failures fall back, a failed
    IMU is re-probed every `retry_every` reads (module docstring). `start_errors` keeps why an IMU
    did not start (those are never retried: they were never calibrated); `events` the fallbacks,
    `recoveries` the recoveries, in order."""

    devices: list[ImuDevice]
    active: int = -1
    events: list[FallbackEvent] = field(default_factory=list)
    start_errors: dict[str, str] = field(default_factory=dict)
    retry_every: int = 1000
    recoveries: list[RecoveryEvent] = field(default_factory=list)
    preferred: int = -1  # the first IMU that started
    _reads: int = 0
    _retry_next: int = 0

    def start(self) -> None:
        require(self.retry_every >= 1, "retry_every", "must be >= 1 read")
        for i, d in enumerate(self.devices):
            try:
                d.start()
            except (ProbeError, OSError, ValueError) as exc:
                d.health.ok = False
                d.health.reason = str(exc)
                self.start_errors[d.name] = str(exc)
                continue
            if self.active < 0:
                self.active = i
        if self.active < 0:
            raise ProbeError(
                "no IMU started: " + "; ".join(f"{k}: {v}" for k, v in self.start_errors.items())
            )
        self.preferred = self.active

    @property
    def active_name(self) -> str:
        return self.devices[self.active].name if self.active >= 0 else ""

    def _healthy(self, exclude: int) -> list[int]:
        return [j for j, d in enumerate(self.devices)
                if j != exclude and d.started and d.health.ok]

    def _retry(self) -> None:
        """Re-probe one failed started IMU (round robin)."""
        failed = [j for j, d in enumerate(self.devices) if d.started and not d.health.ok]
        if not failed:
            return
        j = next((k for k in failed if k >= self._retry_next), failed[0])
        self._retry_next = j + 1
        if self.devices[j].try_recover():
            became = self.active < 0
            if became:
                self.active = j
            self.recoveries.append(RecoveryEvent(self.devices[j].name, became))

    def read(self) -> BodySample | None:
        """Read the active IMU. A dropped frame: the next healthy IMU's sample for this read; a
        failure: switch to the next healthy IMU (same call). None when no IMU gives a sample."""
        self._reads += 1
        if self.active < 0 or self._reads % self.retry_every == 0:
            self._retry()
        while self.active >= 0:
            d = self.devices[self.active]
            s = d.read()
            if s is not None:
                return s
            others = self._healthy(self.active)
            if d.health.ok:  # one dropped frame: borrow another IMU's sample, do not switch
                for j in others:
                    s = self.devices[j].read()
                    if s is not None:
                        return s
                return None
            nxt = others[0] if others else -1
            self.events.append(
                FallbackEvent(d.name, self.devices[nxt].name if nxt >= 0 else "", d.health.reason)
            )
            self.active = nxt
        return None

    def transfers(self) -> int:
        return sum(d.transfers() for d in self.devices)

    def close(self) -> None:
        for d in self.devices:
            try:
                d.close()
            except OSError:
                pass
