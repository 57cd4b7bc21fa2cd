"""Register-level fakes of the Navio2's IMU chips and a fake RCIO sysfs tree, for HIL and tests.

Each chip fake is an SPI slave with `spidev.SpiDev.xfer2` semantics, written from the datasheets
independently of onboard's drivers (sim_plant may not import onboard; a driver bug therefore shows
up as a disagreement instead of cancelling out):

* the first transmitted byte is the address: bit 7 = read; MPU9250 and LSM9DS1 accel/gyro use
  bits 6:0 as the register and auto-increment (the LSM9DS1 only while CTRL_REG8.IF_ADD_INC is set);
  the LSM9DS1 magnetometer uses bits 5:0 and auto-increments only when bit 6 (MS) is set;
* the reply has as many bytes as were sent; its first byte is a dummy (`DUMMY`, not 0, so a driver
  that uses it is caught);
* writes go to writable configuration registers, are stored and logged (`writes`); writes to
  read-only registers are ignored and counted; a reset bit (MPU9250 PWR_MGMT_1.H_RESET, LSM9DS1
  CTRL_REG8.SW_RESET, CTRL_REG2_M.SOFT_RST) restores the reset values;
* the sensor registers are set from physical values by `set_physical` (the plant's IMU truth +
  noise): body FRD -> chip axes through the chip's mounting on the board, then the inverse of the
  datasheet scaling *for the full-scale bits currently in the chip's registers* (as the silicon
  does), rounded and saturated to int16, stored big-endian (MPU9250) or little-endian (LSM9DS1).
  A powered-down LSM9DS1 (ODR = 0, MD = power-down) keeps its output registers unchanged.

Failure injection: `fail = "dead0"` / `"deadff"` (every reply byte 0x00 / 0xFF: a chip that
stopped answering) or `"stuck"` (output registers frozen).

Mounting (chip axes in body FRD, `body = C chip`): MPU9250 "y,x,-z", LSM9DS1 accel/gyro "x,y,-z",
magnetometer "x,-y,-z", as onboard's drivers document them (from ArduPilot's Navio2 support).

`FakeSysfs` builds the RCIO tree in a directory (real files): the plant reads the motors' duty
cycles from it and writes RC input, ADC and the alive flag. `service()` plays the kernel's part for
`pwmchip0/export` (creating pwmN/). `Esc` turns a pulse width into rotor speed and thrust.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

G0 = 9.80665  # the datasheets' g
DUMMY = 0xA5

MOUNT_MPU9250 = "y,x,-z"
MOUNT_LSM9DS1 = "x,y,-z"
MOUNT_LSM9DS1_MAG = "x,-y,-z"


def mount_matrix(spec: str) -> np.ndarray:
    """"y,x,-z" -> C with body = C chip (so chip = C^T body: C is a signed permutation)."""
    C = np.zeros((3, 3))
    for i, p in enumerate(spec.split(",")):
        p = p.strip()
        C[i, "xyz".index(p.lstrip("+-"))] = -1.0 if p.startswith("-") else 1.0
    if not np.allclose(np.abs(C).sum(axis=0), 1) or not np.allclose(np.abs(C).sum(axis=1), 1):
        raise ValueError(f"not a signed permutation: {spec!r}")
    return C


def _counts(x: np.ndarray, lsb: float) -> list[int]:
    return [int(max(-32768, min(32767, round(float(v) / lsb)))) for v in x]


class RegisterChip:
    """A 128-register SPI slave. Subclasses set `defaults`, `read_only`, and the hooks."""

    name = "chip"
    addr_mask = 0x7F
    ms_bit = 0  # nonzero: auto-increment only when this bit of the address byte is set
    defaults: dict[int, int] = {}
    read_only: frozenset[int] = frozenset()
    data_regs: frozenset[int] = frozenset()

    def __init__(self) -> None:
        self.regs = bytearray(128)
        self._reset()
        self.transfers = 0
        self.writes: list[tuple[int, int]] = []
        self.ignored_writes = 0
        self.speeds: list[int] = []
        self.fail = ""
        self.closed = False
        self.on_sample: Callable[[], None] | None = None  # called before a data read (sample clock)

    def _reset(self) -> None:
        self.regs[:] = bytes(128)
        for r, v in self.defaults.items():
            self.regs[r] = v

    def _auto_inc(self, addr_byte: int) -> bool:
        return bool(addr_byte & self.ms_bit) if self.ms_bit else True

    def _on_write(self, reg: int, val: int) -> None:
        pass

    def xfer2(self, tx: Sequence[int], speed_hz: int = 0) -> list[int]:
        if self.closed:
            raise OSError("fake SPI device closed")
        self.transfers += 1
        self.speeds.append(int(speed_hz))
        n = len(tx)
        if self.fail == "dead0":
            return [0x00] * n
        if self.fail == "deadff":
            return [0xFF] * n
        a = int(tx[0])
        reg = a & self.addr_mask
        inc = self._auto_inc(a)
        regs = [(reg + i if inc else reg) & 0x7F for i in range(n - 1)]
        if a & 0x80:
            if self.on_sample is not None and any(r in self.data_regs for r in regs):
                self.on_sample()
            return [DUMMY] + [self.regs[r] for r in regs]
        for r, v in zip(regs, tx[1:]):
            v = int(v) & 0xFF
            if r in self.read_only:
                self.ignored_writes += 1
                continue
            self.writes.append((r, v))
            self.regs[r] = v
            self._on_write(r, v)
        return [DUMMY] * n

    def close(self) -> None:
        self.closed = True

    def written(self, reg: int) -> list[int]:
        """Every value written to `reg`, in order."""
        return [v for r, v in self.writes if r == reg]


class FakeMPU9250(RegisterChip):
    """MPU-9250: WHO_AM_I 0x71, big-endian 0x3B..0x48, reset values 0 except PWR_MGMT_1 = 0x01."""

    name = "mpu9250"
    defaults = {0x6B: 0x01, 0x75: 0x71}
    read_only = frozenset(range(0x3B, 0x61)) | {0x75}
    data_regs = frozenset(range(0x3B, 0x49))
    GYRO_LSB_PER_DPS = (131.0, 65.5, 32.8, 16.4)
    ACCEL_LSB_PER_G = (16384.0, 8192.0, 4096.0, 2048.0)

    def __init__(self, mount: str = MOUNT_MPU9250) -> None:
        super().__init__()
        self.C = mount_matrix(mount)

    def _on_write(self, reg: int, val: int) -> None:
        if reg == 0x6B and val & 0x80:  # H_RESET: every register to its reset value
            self._reset()

    def set_physical(self, accel: np.ndarray, gyro: np.ndarray, temperature: float) -> None:
        """Body FRD specific force (m/s^2), rate (rad/s), temperature (degC) -> registers."""
        if self.fail == "stuck" or self.regs[0x6B] & 0x40:  # frozen, or SLEEP
            return
        fs_g = (self.regs[0x1B] >> 3) & 3
        fs_a = (self.regs[0x1C] >> 3) & 3
        a = _counts(self.C.T @ np.asarray(accel, float) / G0, 1.0 / self.ACCEL_LSB_PER_G[fs_a])
        w = _counts(self.C.T @ np.degrees(np.asarray(gyro, float)), 1.0 / self.GYRO_LSB_PER_DPS[fs_g])
        t = int(max(-32768, min(32767, round((temperature - 21.0) * 333.87))))
        out = b"".join(int(v).to_bytes(2, "big", signed=True) for v in (*a, t, *w))
        self.regs[0x3B:0x49] = out


class FakeLSM9DS1AG(RegisterChip):
    """LSM9DS1 accel/gyro: WHO_AM_I 0x68, little-endian, CTRL_REG8 = 0x04 at reset."""

    name = "lsm9ds1"
    defaults = {0x0F: 0x68, 0x22: 0x04}
    read_only = frozenset({0x0F, 0x14, 0x26, 0x2F} | set(range(0x15, 0x1E)) | set(range(0x27, 0x2E)))
    data_regs = frozenset(set(range(0x15, 0x1E)) | set(range(0x28, 0x2E)))
    GYRO_MDPS = {0: 8.75, 1: 17.5, 3: 70.0}
    ACCEL_MG = {0: 0.061, 1: 0.732, 2: 0.122, 3: 0.244}

    def __init__(self, mount: str = MOUNT_LSM9DS1) -> None:
        super().__init__()
        self.C = mount_matrix(mount)

    def _auto_inc(self, addr_byte: int) -> bool:
        return bool(self.regs[0x22] & 0x04)  # CTRL_REG8.IF_ADD_INC

    def _on_write(self, reg: int, val: int) -> None:
        if reg == 0x22 and val & 0x01:  # SW_RESET (self-clearing)
            self._reset()

    def set_physical(self, accel: np.ndarray, gyro: np.ndarray, temperature: float) -> None:
        if self.fail == "stuck":
            return
        odr_g = self.regs[0x10] >> 5
        odr_xl = self.regs[0x20] >> 5
        if odr_g:
            fs = (self.regs[0x10] >> 3) & 3
            if fs not in self.GYRO_MDPS:  # FS_G = 10 is "not available"
                fs = 0
            w = _counts(self.C.T @ np.degrees(np.asarray(gyro, float)), self.GYRO_MDPS[fs] * 1e-3)
            self.regs[0x18:0x1E] = b"".join(v.to_bytes(2, "little", signed=True) for v in w)
            t = int(max(-32768, min(32767, round((temperature - 25.0) * 16.0))))
            self.regs[0x15:0x17] = t.to_bytes(2, "little", signed=True)
        if odr_xl or odr_g:  # with the gyro on, the accelerometer runs at the gyro's ODR
            fs = (self.regs[0x20] >> 3) & 3
            a = _counts(self.C.T @ np.asarray(accel, float) / G0, self.ACCEL_MG[fs] * 1e-3)
            self.regs[0x28:0x2E] = b"".join(v.to_bytes(2, "little", signed=True) for v in a)
        self.regs[0x17] = (0x02 if odr_g else 0) | (0x01 if (odr_xl or odr_g) else 0) | (0x04 if odr_g else 0)


class FakeLSM9DS1M(RegisterChip):
    """LSM9DS1 magnetometer: WHO_AM_I 0x3D, MS-bit auto-increment, power-down (MD = 11) at reset."""

    name = "lsm9ds1_m"
    addr_mask = 0x3F
    ms_bit = 0x40
    defaults = {0x0F: 0x3D, 0x22: 0x03}
    read_only = frozenset({0x0F, 0x27, 0x31} | set(range(0x28, 0x2E)))
    data_regs = frozenset(range(0x28, 0x2E))
    MGAUSS = (0.14, 0.29, 0.43, 0.58)

    def __init__(self, mount: str = MOUNT_LSM9DS1_MAG) -> None:
        super().__init__()
        self.C = mount_matrix(mount)

    def _on_write(self, reg: int, val: int) -> None:
        if reg == 0x21 and val & 0x04:  # SOFT_RST
            self._reset()

    def set_field(self, B: np.ndarray) -> None:
        """Body FRD magnetic field (T) -> registers (continuous or single conversion mode)."""
        if self.fail == "stuck" or (self.regs[0x22] & 0x03) >= 2:
            return
        fs = (self.regs[0x21] >> 5) & 3
        m = _counts(self.C.T @ (np.asarray(B, float) * 1e4), self.MGAUSS[fs] * 1e-3)
        self.regs[0x28:0x2E] = b"".join(v.to_bytes(2, "little", signed=True) for v in m)
        self.regs[0x27] = 0x08


# --- sysfs -----------------------------------------------------------------------------------


def _write(p: Path, text: str) -> None:
    with open(p, "w") as fh:
        fh.write(text)


class FakeSysfs:
    """The RCIO sysfs tree under `root` (a directory that exists), as real files.

    rc_us / adc_mV: initial RC channel (us) and ADC (mV) values; exported: PWM channels that
    exist from the start (the rest appear on `service()` after a write to export).
    """

    N_PWM = 14
    N_RC = 16
    N_ADC = 6

    def __init__(self, root: str | Path, exported: Sequence[int] = (), alive: bool = True,
                 rc_us: dict[int, int] | None = None, adc_mV: dict[int, int] | None = None) -> None:
        self._paths(root)
        self.chip.mkdir(parents=True, exist_ok=True)
        _write(self.chip / "export", "")
        _write(self.chip / "npwm", f"{self.N_PWM}\n")
        for d in ("rcin", "adc", "status"):
            (self.rcio / d).mkdir(parents=True, exist_ok=True)
        rc = {c: 0 for c in range(self.N_RC)} | (rc_us or {})
        for c, v in rc.items():
            _write(self.rcio / "rcin" / f"ch{c}", f"{v}\n")
        adc = {0: 5000, 1: 5000, 2: 0, 3: 0, 4: 0, 5: 0} | (adc_mV or {})
        for c, v in adc.items():
            _write(self.rcio / "adc" / f"ch{c}", f"{v}\n")
        self.set_alive(alive)
        for i in range(3):
            (self.leds / f"rgb_led{i}").mkdir(parents=True, exist_ok=True)
            _write(self.leds / f"rgb_led{i}" / "brightness", "1\n")  # active-low: off
        for c in exported:
            self._create(c)
        self.pwm_reads = 0
        self._last_us: dict[int, float] = {}
        self._fds: dict[tuple[int, str], int] = {}

    def _paths(self, root: str | Path) -> None:
        self.root = Path(root)
        self.chip = self.root / "sys/class/pwm/pwmchip0"
        self.rcio = self.root / "sys/kernel/rcio"
        self.leds = self.root / "sys/class/leds"

    @classmethod
    def attach(cls, root: str | Path) -> "FakeSysfs":
        """The tree another process built under `root`, opened without writing anything (to
        watch its PWM outputs from outside, e.g. after that process was killed)."""
        self = cls.__new__(cls)
        self._paths(root)
        self.pwm_reads = 0
        self._last_us = {}
        self._fds = {}
        return self

    def _create(self, c: int) -> None:
        d = self.chip / f"pwm{c}"
        d.mkdir(exist_ok=True)
        for f in ("period", "duty_cycle", "enable"):
            if not (d / f).exists():
                _write(d / f, "0\n")

    def service(self) -> None:
        """The kernel's part of `export`: a written channel number creates pwmN/."""
        txt = (self.chip / "export").read_text().strip()
        if txt:
            try:
                c = int(txt)
            except ValueError:
                c = -1
            if 0 <= c < self.N_PWM:
                self._create(c)
            _write(self.chip / "export", "")

    def _read_int(self, p: Path) -> int | None:
        try:
            with open(p, "rb") as fh:
                txt = fh.read(64).decode().strip()
            return int(txt) if txt else None
        except (OSError, ValueError):
            return None

    def _fd(self, c: int, name: str) -> int | None:
        key = (c, name)
        fd = self._fds.get(key)
        if fd is None:
            try:
                fd = os.open(str(self.chip / f"pwm{c}" / name), os.O_RDONLY)
            except OSError:
                return None
            self._fds[key] = fd
        return fd

    def _pread_int(self, c: int, name: str) -> int | None:
        fd = self._fd(c, name)
        if fd is None:
            return None
        try:
            txt = os.pread(fd, 64, 0).decode().strip()
            return int(txt) if txt else None
        except (OSError, ValueError):
            return None

    def pwm_us(self, c: int) -> float:
        """Pulse width (us) the RCIO would emit on channel c: 0 when not exported, disabled or
        inconsistent (duty > period); an empty file (a write in progress) keeps the last value.
        The files are kept open (the pwmN/ attributes live as long as the export)."""
        self.pwm_reads += 1
        en = self._pread_int(c, "enable")
        per = self._pread_int(c, "period")
        duty = self._pread_int(c, "duty_cycle")
        if duty is None and c in self._last_us:
            return self._last_us[c]
        if not en or not per or duty is None or duty > per:
            us = 0.0
        else:
            us = duty / 1e3
        self._last_us[c] = us
        return us

    def close(self) -> None:
        for fd in self._fds.values():
            try:
                os.close(fd)
            except OSError:
                pass
        self._fds.clear()

    def period_ns(self, c: int) -> int | None:
        return self._read_int(self.chip / f"pwm{c}" / "period")

    def enabled(self, c: int) -> bool:
        return self._read_int(self.chip / f"pwm{c}" / "enable") == 1

    def set_rc(self, c: int, us: int) -> None:
        _write(self.rcio / "rcin" / f"ch{c}", f"{int(us)}\n")

    def set_adc(self, c: int, mV: float) -> None:
        _write(self.rcio / "adc" / f"ch{c}", f"{int(round(mV))}\n")

    def set_alive(self, alive: bool) -> None:
        _write(self.rcio / "status" / "alive", "1\n" if alive else "0\n")

    def led(self) -> tuple[bool, bool, bool]:
        """(red, green, blue) on? (rgb_led0 red, rgb_led1 blue, rgb_led2 green; 0 = on)."""
        v = [self._read_int(self.leds / f"rgb_led{i}" / "brightness") for i in range(3)]
        return (v[0] == 0, v[2] == 0, v[1] == 0)


@dataclass(frozen=True)
class Esc:
    """ESC + motor + propeller of the simulated vehicle: pulse (us) -> rotor speed -> thrust.

    Below `start_us` the motor is stopped; between min_us and max_us the throttle
    x = (pulse - min_us)/(max_us - min_us) maps to speed through the table throttle -> omega
    (rad/s); T = k_f omega^2 (N).
    """

    min_us: float
    max_us: float
    throttle: tuple[float, ...]
    omega: tuple[float, ...]
    k_f: float
    start_us: float = 1050.0

    def speed(self, pulse_us: float) -> float:
        if not math.isfinite(pulse_us) or pulse_us < self.start_us:
            return 0.0
        x = min(max((pulse_us - self.min_us) / (self.max_us - self.min_us), 0.0), 1.0)
        return float(np.interp(x, self.throttle, self.omega))

    def thrust(self, pulse_us: float) -> float:
        w = self.speed(pulse_us)
        return self.k_f * w * w


@dataclass
class FakeNavio2:
    """The three chips (+ the sysfs tree when `root` is given) wired as on a Navio2."""

    mpu: FakeMPU9250
    lsm: FakeLSM9DS1AG
    mag: FakeLSM9DS1M
    sysfs: FakeSysfs | None = None

    @staticmethod
    def create(root: str | Path | None = None, **sysfs_kw) -> "FakeNavio2":
        return FakeNavio2(
            FakeMPU9250(), FakeLSM9DS1AG(), FakeLSM9DS1M(),
            FakeSysfs(root, **sysfs_kw) if root is not None else None,
        )

    def spi(self, path: str) -> RegisterChip:
        """The chip on a spidev path (what `open(/dev/spidevB.C)` would reach)."""
        m = {"/dev/spidev0.1": self.mpu, "/dev/spidev0.3": self.lsm, "/dev/spidev0.2": self.mag}
        if path not in m:
            raise FileNotFoundError(f"no fake SPI device at {path}")
        return m[path]

    def set_imu(self, accel: np.ndarray, gyro: np.ndarray, temperature: float = 25.0,
                B: np.ndarray | None = None) -> None:
        """Write one IMU reading (body FRD, SI) into both IMUs (and the field into the magnetometer)."""
        self.mpu.set_physical(accel, gyro, temperature)
        self.lsm.set_physical(accel, gyro, temperature)
        if B is not None:
            self.mag.set_field(B)

    @property
    def spi_transfers(self) -> int:
        return self.mpu.transfers + self.lsm.transfers + self.mag.transfers


def make_tree(root: str | Path) -> Path:
    """Create an empty directory for a fake tree (helper for callers without a temp dir)."""
    p = Path(root)
    os.makedirs(p, exist_ok=True)
    return p
