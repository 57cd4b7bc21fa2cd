"""ST LSM9DS1 over SPI (Navio2: accel/gyro on /dev/spidev0.3, magnetometer on /dev/spidev0.2).

Source: LSM9DS1 datasheet DocID025715 rev 3. Facts used here:

* Accel/gyro SPI: bit 0 of the address byte is R/W (0x80 = read), bits 1-7 the address; a
  multi-byte access auto-increments when CTRL_REG8.IF_ADD_INC (bit 2, set at reset) is 1.
  Magnetometer SPI: bit 0 R/W, **bit 1 MS** (0x40) = auto-increment, bits 2-7 the address; with
  MS = 0 every further byte repeats the same register.
* WHO_AM_I (0x0F) reads 0x68 (accel/gyro) and 0x3D (magnetometer).
* Output registers are 16-bit two's complement, **little-endian** (low byte at the lower
  address): OUT_TEMP 0x15-0x16, STATUS 0x17, OUT_X/Y/Z_G 0x18-0x1D, OUT_X/Y/Z_XL 0x28-0x2D;
  magnetometer OUT_X/Y/Z_M 0x28-0x2D.
* CTRL_REG1_G (0x10): ODR_G bits 7:5 (110 = 952 Hz), FS_G bits 4:3 (00 245, 01 500, 11 2000 dps),
  BW_G bits 1:0 (at 952 Hz: 00 33 Hz, 01 40 Hz, 10 58 Hz, 11 100 Hz). Gyro sensitivity 8.75 /
  17.50 / 70 mdps/LSB.
* CTRL_REG6_XL (0x20): ODR_XL bits 7:5 (110 = 952 Hz), FS_XL bits 4:3 (00 2 g, 01 16 g, 10 4 g,
  11 8 g), BW_SCAL_ODR bit 2, BW_XL bits 1:0 (00 408, 01 211, 10 105, 11 50 Hz). Accel
  sensitivity 0.061 / 0.122 / 0.244 / 0.732 mg/LSB for 2 / 4 / 8 / 16 g.
* CTRL_REG4 (0x1E) bits 5:3 and CTRL_REG5_XL (0x1F) bits 5:3 enable the gyro / accel axes;
  CTRL_REG8 (0x22): BDU bit 6, IF_ADD_INC bit 2, SW_RESET bit 0; CTRL_REG9 (0x23) I2C_DISABLE bit 2.
* Temperature: 16 LSB/degC, 0 LSB at 25 degC (datasheet Table 5, typical).
* Magnetometer: CTRL_REG1_M (0x20) TEMP_COMP bit 7, OM bits 6:5 (11 ultra-high), DO bits 4:2
  (111 = 80 Hz); CTRL_REG2_M (0x21) FS bits 6:5 (00 4, 01 8, 10 12, 11 16 gauss; 0.14 / 0.29 /
  0.43 / 0.58 mgauss/LSB), SOFT_RST bit 2; CTRL_REG3_M (0x22) I2C_DISABLE bit 7, SIM bit 2, MD
  bits 1:0 (00 continuous); CTRL_REG4_M (0x23) OMZ bits 3:2, BLE bit 1;
  CTRL_REG5_M (0x24) BDU bit 6. 1 gauss = 1e-4 T.

Each accel/gyro sample costs two transfers (temperature + gyro from 0x15, accel from 0x28); the
magnetometer (80 Hz) is read every `mag_every` samples.

The magnetometer is not used by onboard's estimator, so it never stops the accel/gyro: a wrong
magnetometer WHO_AM_I or configuration read-back at start-up, or `mag_bad_limit` bad magnetometer
frames in a row in flight (SPI error, all 0x00 / 0xFF bytes), disables the magnetometer only
(`mag_error` says why; the backend reports it) and the chip goes on as an accel/gyro IMU.
WHO_AM_I is read before any magnetometer register is written, as Emlid's Navio2 driver does
(its probe reads both WHO_AM_Is first; it then writes CTRL_REG3_M = 0x00, SIM = 0, and reads the
magnetometer over the same 4-wire bus): on the Navio2 the magnetometer answers reads without
CTRL_REG3_M being written first.
"""

from __future__ import annotations

import math
import struct
import time
from dataclasses import dataclass

import numpy as np

from geol1.config import require
from geol1.onboard.hw.chip import G0, ChipSample, ProbeError
from geol1.onboard.hw.spi import SpiBus, read_regs, write_reg

# accel/gyro registers
WHO_AM_I = 0x0F
CTRL_REG1_G = 0x10
CTRL_REG2_G = 0x11
CTRL_REG3_G = 0x12
OUT_TEMP_L = 0x15
OUT_X_L_G = 0x18
CTRL_REG4 = 0x1E
CTRL_REG5_XL = 0x1F
CTRL_REG6_XL = 0x20
CTRL_REG7_XL = 0x21
CTRL_REG8 = 0x22
CTRL_REG9 = 0x23
OUT_X_L_XL = 0x28
WHO_AM_I_AG_VALUE = 0x68

# magnetometer registers
CTRL_REG1_M = 0x20
CTRL_REG2_M = 0x21
CTRL_REG3_M = 0x22
CTRL_REG4_M = 0x23
CTRL_REG5_M = 0x24
OUT_X_L_M = 0x28
WHO_AM_I_M_VALUE = 0x3D
MS = 0x40  # magnetometer auto-increment bit of the address byte

ODR_952 = 0b110 << 5
GYRO_FS = {245: 0b00, 500: 0b01, 2000: 0b11}
GYRO_MDPS_PER_LSB = {245: 8.75, 500: 17.50, 2000: 70.0}
ACCEL_FS = {2: 0b00, 16: 0b01, 4: 0b10, 8: 0b11}
ACCEL_MG_PER_LSB = {2: 0.061, 4: 0.122, 8: 0.244, 16: 0.732}
MAG_FS = {4: 0b00, 8: 0b01, 12: 0b10, 16: 0b11}
MAG_MGAUSS_PER_LSB = {4: 0.14, 8: 0.29, 12: 0.43, 16: 0.58}
TEMP_LSB_PER_DEGC = 16.0
TEMP_OFFSET_DEGC = 25.0
GT_LEN = 9  # OUT_TEMP_L .. OUT_Z_H_G (0x15..0x1D, STATUS at 0x17 in between)
XL_LEN = 6


@dataclass(frozen=True)
class Lsm9ds1Config:
    """Devices (spidev paths; mag_device "" = no magnetometer), ranges, filter codes, SPI clock."""

    device_ag: str = "/dev/spidev0.3"
    device_m: str = "/dev/spidev0.2"
    gyro_range_dps: int = 2000
    accel_range_g: int = 16
    gyro_bw: int = 0b11  # 100 Hz at 952 Hz ODR
    accel_bw: int = 0b01  # 211 Hz (BW_SCAL_ODR = 1: bandwidth from BW_XL, not from the ODR)
    mag_range_gauss: int = 4  # Earth's field is 0.25..0.65 gauss: finest resolution
    mag_every: int = 12  # read the 80 Hz magnetometer every 12th 1 kHz sample
    mag_bad_limit: int = 5  # bad magnetometer frames in a row that disable the magnetometer
    spi_hz: int = 10_000_000  # datasheet max 10 MHz

    def __post_init__(self) -> None:
        require(self.gyro_range_dps in GYRO_FS, "gyro_range_dps", f"must be one of {sorted(GYRO_FS)}")
        require(self.accel_range_g in ACCEL_FS, "accel_range_g", f"must be one of {sorted(ACCEL_FS)}")
        require(self.mag_range_gauss in MAG_FS, "mag_range_gauss", f"must be one of {sorted(MAG_FS)}")
        require(0 <= self.gyro_bw <= 3, "gyro_bw", "must be in 0..3")
        require(0 <= self.accel_bw <= 3, "accel_bw", "must be in 0..3")
        require(self.mag_every >= 1, "mag_every", "must be >= 1")
        require(self.mag_bad_limit >= 1, "mag_bad_limit", "must be >= 1")
        require(0 < self.spi_hz <= 10_000_000, "spi_hz", "must be in (0, 10 MHz]")


def ag_config_writes(cfg: Lsm9ds1Config) -> tuple[tuple[int, int], ...]:
    """Accel/gyro (register, value) writes after the software reset; each verified by read-back."""
    return (
        (CTRL_REG8, 0x44),  # BDU | IF_ADD_INC
        (CTRL_REG9, 0x04),  # I2C_DISABLE, FIFO off (we read the latest sample at 1 kHz)
        (CTRL_REG1_G, ODR_952 | GYRO_FS[cfg.gyro_range_dps] << 3 | cfg.gyro_bw),
        (CTRL_REG2_G, 0x00),  # OUT_SEL 00: output after LPF1 only
        (CTRL_REG3_G, 0x00),  # gyro high-pass off
        (CTRL_REG4, 0x38),  # Zen_G | Yen_G | Xen_G
        (CTRL_REG5_XL, 0x38),  # Zen_XL | Yen_XL | Xen_XL
        (CTRL_REG6_XL, ODR_952 | ACCEL_FS[cfg.accel_range_g] << 3 | 0x04 | cfg.accel_bw),
        (CTRL_REG7_XL, 0x00),
    )


def m_config_writes(cfg: Lsm9ds1Config) -> tuple[tuple[int, int], ...]:
    """Magnetometer writes after its soft reset."""
    return (
        (CTRL_REG1_M, 0x80 | 0x60 | 0x1C),  # TEMP_COMP, XY ultra-high performance, 80 Hz
        (CTRL_REG2_M, MAG_FS[cfg.mag_range_gauss] << 5),
        # I2C_DISABLE, continuous. SIM stays 0: the datasheet words it "SPI read enabled", but on
        # ST's sibling magnetometers SIM = 1 selects 3-wire SPI, and the Navio2 wires 4-wire SPI
        # (ArduPilot and Emlid both leave SIM at 0 and read the chip fine).
        (CTRL_REG3_M, 0x80),
        (CTRL_REG4_M, 0x0C),  # Z ultra-high performance, little-endian
        (CTRL_REG5_M, 0x40),  # BDU
    )


def accel_scale(cfg: Lsm9ds1Config) -> float:
    return ACCEL_MG_PER_LSB[cfg.accel_range_g] * 1e-3 * G0


def gyro_scale(cfg: Lsm9ds1Config) -> float:
    return math.radians(GYRO_MDPS_PER_LSB[cfg.gyro_range_dps] * 1e-3)


def mag_scale(cfg: Lsm9ds1Config) -> float:
    """tesla per LSB."""
    return MAG_MGAUSS_PER_LSB[cfg.mag_range_gauss] * 1e-3 * 1e-4


def _le3(raw: bytes) -> tuple[int, int, int]:
    return struct.unpack("<3h", raw)  # type: ignore[return-value]  # little-endian int16 x 3


def decode_gt(raw: bytes) -> tuple[int, tuple[int, int, int]]:
    """9 bytes from OUT_TEMP_L -> (temp count, gyro counts); byte 2 is STATUS_REG."""
    if len(raw) != GT_LEN:
        raise ValueError(f"LSM9DS1 temp+gyro frame must be {GT_LEN} bytes, got {len(raw)}")
    return struct.unpack("<h", raw[0:2])[0], _le3(raw[3:9])


def decode_xyz(raw: bytes) -> tuple[int, int, int]:
    """6 bytes X_L, X_H, Y_L, Y_H, Z_L, Z_H -> counts (little-endian int16)."""
    if len(raw) != XL_LEN:
        raise ValueError(f"LSM9DS1 xyz frame must be {XL_LEN} bytes, got {len(raw)}")
    return _le3(raw)


class Lsm9ds1:
    """Accel/gyro (+ magnetometer) on two kept-open SPI buses; `bus_m` None = no magnetometer."""

    name = "lsm9ds1"

    def __init__(
        self, bus_ag: SpiBus, bus_m: SpiBus | None = None, cfg: Lsm9ds1Config | None = None,
        sleep=time.sleep,
    ) -> None:
        self.bus_ag = bus_ag
        self.bus_m = bus_m
        self.cfg = cfg or Lsm9ds1Config()
        self._sleep = sleep
        self._n = 0
        self._k = 0
        self._mag: np.ndarray | None = None
        self.mag_error = ""  # why the magnetometer was disabled ("" = enabled or absent)
        self.mag_bad_frames = 0
        self._mag_bad_run = 0

    @property
    def mag_enabled(self) -> bool:
        return self.bus_m is not None and not self.mag_error

    def _disable_mag(self, why: str) -> None:
        if not self.mag_error:
            self.mag_error = f"LSM9DS1 magnetometer on {self.cfg.device_m} disabled: {why}"
        self._mag = None

    def transfers(self) -> int:
        return self._n

    def _read(self, bus: SpiBus, reg: int, n: int, flags: int = 0) -> bytes:
        self._n += 1
        return read_regs(bus, reg, n, self.cfg.spi_hz, flags)

    def _write(self, bus: SpiBus, reg: int, value: int) -> None:
        self._n += 1
        write_reg(bus, reg, value, self.cfg.spi_hz)

    def probe(self) -> None:
        """Accel/gyro WHO_AM_I (ProbeError on a mismatch); magnetometer WHO_AM_I (a mismatch or
        an SPI error disables the magnetometer only)."""
        w = self._read(self.bus_ag, WHO_AM_I, 1)[0]
        if w != WHO_AM_I_AG_VALUE:
            raise ProbeError(
                f"LSM9DS1 accel/gyro on {self.cfg.device_ag}: WHO_AM_I 0x{w:02x}, expected 0x68"
            )
        if self.mag_enabled:
            try:
                w = self._read(self.bus_m, WHO_AM_I, 1)[0]
            except OSError as exc:
                self._disable_mag(f"SPI error reading WHO_AM_I: {exc}")
                return
            if w != WHO_AM_I_M_VALUE:
                self._disable_mag(f"WHO_AM_I 0x{w:02x}, expected 0x3D")

    def _verify(self, bus: SpiBus, writes, what: str) -> None:
        for reg, val in writes:
            got = self._read(bus, reg, 1)[0]
            if got != val:
                raise ProbeError(
                    f"LSM9DS1 {what}: register 0x{reg:02x} reads 0x{got:02x} after writing 0x{val:02x}"
                )

    def configure(self) -> None:
        self._write(self.bus_ag, CTRL_REG8, 0x05)  # SW_RESET | IF_ADD_INC
        self._sleep(0.01)
        for reg, val in ag_config_writes(self.cfg):
            self._write(self.bus_ag, reg, val)
        self._verify(self.bus_ag, ag_config_writes(self.cfg), "accel/gyro")
        if self.mag_enabled:
            try:
                self._write(self.bus_m, CTRL_REG2_M, 0x04)  # SOFT_RST
                self._sleep(0.01)
                for reg, val in m_config_writes(self.cfg):
                    self._write(self.bus_m, reg, val)
                self._verify(self.bus_m, m_config_writes(self.cfg), "magnetometer")
            except (ProbeError, OSError) as exc:
                self._disable_mag(str(exc))

    def verify(self) -> None:
        """Read back the configuration (no writes): ProbeError on an accel/gyro mismatch; a
        magnetometer mismatch disables the magnetometer only."""
        self._verify(self.bus_ag, ag_config_writes(self.cfg), "accel/gyro")
        if self.mag_enabled:
            try:
                self._verify(self.bus_m, m_config_writes(self.cfg), "magnetometer")
            except (ProbeError, OSError) as exc:
                self._disable_mag(str(exc))

    def _read_mag(self) -> None:
        try:
            raw = self._read(self.bus_m, OUT_X_L_M, XL_LEN, MS)
            m = decode_xyz(raw)
            bad = raw.count(0) == len(raw) or raw.count(0xFF) == len(raw)
            why = f"frame of all 0x{raw[0]:02x} bytes"
        except (OSError, ValueError) as exc:
            bad, why = True, f"SPI error: {exc}"
        if bad:
            self.mag_bad_frames += 1
            self._mag_bad_run += 1
            self._mag = None
            if self._mag_bad_run >= self.cfg.mag_bad_limit:
                self._disable_mag(f"{self._mag_bad_run} bad frames in a row, last: {why}")
            return
        self._mag_bad_run = 0
        km = mag_scale(self.cfg)
        self._mag = np.array([m[0] * km, m[1] * km, m[2] * km])

    def read(self) -> ChipSample:
        gt = self._read(self.bus_ag, OUT_TEMP_L, GT_LEN)
        xl = self._read(self.bus_ag, OUT_X_L_XL, XL_LEN)
        t, g = decode_gt(gt)
        a = decode_xyz(xl)
        ka, kg = accel_scale(self.cfg), gyro_scale(self.cfg)
        if self.mag_enabled and self._k % self.cfg.mag_every == 0:
            self._read_mag()
        self._k += 1
        return ChipSample(
            accel=np.array([a[0] * ka, a[1] * ka, a[2] * ka]),
            gyro=np.array([g[0] * kg, g[1] * kg, g[2] * kg]),
            temperature=t / TEMP_LSB_PER_DEGC + TEMP_OFFSET_DEGC,
            raw=gt[:2] + gt[3:] + xl,
            mag=self._mag,
        )

    def close(self) -> None:
        self.bus_ag.close()
        if self.bus_m is not None:
            self.bus_m.close()
