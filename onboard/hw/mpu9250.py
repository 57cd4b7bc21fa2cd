"""InvenSense MPU-9250 over SPI (Navio2: /dev/spidev0.1): register map, configuration, decoding.

Source: MPU-9250 Register Map and Descriptions RM-MPU-9250A-00 rev 1.4 and Product Specification
PS-MPU-9250A-01 rev 1.1. Facts used here:

* SPI mode 0/3, read bit 0x80 on the address byte, burst reads auto-increment; 1 MHz max for
  writing configuration registers, 20 MHz max for reading sensor and interrupt registers.
* WHO_AM_I (0x75) reads 0x71. Reset values are 0x00 except PWR_MGMT_1 (0x01) and WHO_AM_I.
* Sensor registers 0x3B..0x48 hold ACCEL_X/Y/Z, TEMP, GYRO_X/Y/Z as 16-bit two's complement,
  **big-endian** (high byte at the lower address): one 14-byte burst gives a coherent sample.
* Sensitivities: accel 16384/8192/4096/2048 LSB/g for +-2/4/8/16 g (ACCEL_FS_SEL bits 4:3 of
  ACCEL_CONFIG 0x1C); gyro 131/65.5/32.8/16.4 LSB/(deg/s) for +-250/500/1000/2000 deg/s (GYRO_FS_SEL
  bits 4:3 of GYRO_CONFIG 0x1B); temperature (TEMP_OUT - 0)/333.87 + 21 degC.
* Gyro DLPF: CONFIG (0x1A) DLPF_CFG with FCHOICE_B = 00: 1 -> 184 Hz (delay 2.9 ms), 2 -> 92 Hz,
  3 -> 41 Hz ..., at a 1 kHz internal rate divided by 1 + SMPLRT_DIV (0x19). Accel DLPF:
  ACCEL_CONFIG2 (0x1D) A_DLPF_CFG with ACCEL_FCHOICE_B (bit 3) = 0: 1 -> 218 Hz, 2 -> 99 Hz,
  3 -> 45 Hz ... (bit 3 set bypasses the filter: 1.13 kHz bandwidth, which Emlid's example
  writes while its comment says "184 Hz").
* USER_CTRL (0x6A) bit 4 I2C_IF_DIS puts the serial interface in SPI-only mode; PWR_MGMT_1 bit 7
  H_RESET resets every register (wait 100 ms), CLKSEL = 1 selects the gyro PLL when ready.

Not implemented (`# not in the issue`): the AK8963 magnetometer behind the MPU9250's I2C master
(onboard takes yaw from mocap; the LSM9DS1 driver reads its own magnetometer).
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

# registers
SMPLRT_DIV = 0x19
CONFIG = 0x1A
GYRO_CONFIG = 0x1B
ACCEL_CONFIG = 0x1C
ACCEL_CONFIG2 = 0x1D
ACCEL_XOUT_H = 0x3B
TEMP_OUT_H = 0x41
GYRO_XOUT_H = 0x43
USER_CTRL = 0x6A
PWR_MGMT_1 = 0x6B
PWR_MGMT_2 = 0x6C
WHO_AM_I = 0x75

WHO_AM_I_VALUE = 0x71
H_RESET = 0x80
CLKSEL_PLL = 0x01
I2C_IF_DIS = 0x10
FRAME_LEN = 14  # ACCEL_XOUT_H .. GYRO_ZOUT_L

GYRO_FS = {250: 0, 500: 1, 1000: 2, 2000: 3}  # deg/s -> GYRO_FS_SEL
GYRO_LSB_PER_DPS = {250: 131.0, 500: 65.5, 1000: 32.8, 2000: 16.4}
ACCEL_FS = {2: 0, 4: 1, 8: 2, 16: 3}  # g -> ACCEL_FS_SEL
ACCEL_LSB_PER_G = {2: 16384.0, 4: 8192.0, 8: 4096.0, 16: 2048.0}
TEMP_LSB_PER_DEGC = 333.87
TEMP_OFFSET_DEGC = 21.0


@dataclass(frozen=True)
class Mpu9250Config:
    """device: spidev path; ranges in deg/s and g; DLPF codes as in the register map (see module
    docstring); sample_rate_div: SMPLRT_DIV (output rate 1 kHz / (1 + div)); SPI clocks in Hz."""

    device: str = "/dev/spidev0.1"
    gyro_range_dps: int = 2000
    accel_range_g: int = 16
    gyro_dlpf_cfg: int = 1  # 184 Hz, 2.9 ms delay: the widest filter that still gives 1 kHz output
    accel_dlpf_cfg: int = 1  # 218 Hz
    sample_rate_div: int = 0  # 1 kHz
    spi_hz_config: int = 1_000_000  # datasheet max for register writes
    spi_hz_read: int = 10_000_000  # <= 20 MHz datasheet max for sensor reads

    def __post_init__(self) -> None:
        require(self.gyro_range_dps in GYRO_FS, "gyro_range_dps", f"must be one of {sorted(GYRO_FS)}")
        require(self.accel_range_g in ACCEL_FS, "accel_range_g", f"must be one of {sorted(ACCEL_FS)}")
        require(1 <= self.gyro_dlpf_cfg <= 6, "gyro_dlpf_cfg", "must be in 1..6 (1 kHz modes)")
        require(0 <= self.accel_dlpf_cfg <= 7, "accel_dlpf_cfg", "must be in 0..7")
        require(0 <= self.sample_rate_div <= 255, "sample_rate_div", "must be in 0..255")
        require(0 < self.spi_hz_config <= 1_000_000, "spi_hz_config", "must be in (0, 1 MHz]")
        require(0 < self.spi_hz_read <= 20_000_000, "spi_hz_read", "must be in (0, 20 MHz]")


def config_writes(cfg: Mpu9250Config) -> tuple[tuple[int, int], ...]:
    """The (register, value) writes after the reset, in order; each is verified by read-back."""
    return (
        (PWR_MGMT_1, CLKSEL_PLL),
        (USER_CTRL, I2C_IF_DIS),
        (PWR_MGMT_2, 0x00),  # accel and gyro axes all enabled
        (SMPLRT_DIV, cfg.sample_rate_div),
        (CONFIG, cfg.gyro_dlpf_cfg),  # FIFO_MODE 0, EXT_SYNC off
        (GYRO_CONFIG, GYRO_FS[cfg.gyro_range_dps] << 3),  # FCHOICE_B = 00
        (ACCEL_CONFIG, ACCEL_FS[cfg.accel_range_g] << 3),
        (ACCEL_CONFIG2, cfg.accel_dlpf_cfg),  # ACCEL_FCHOICE_B = 0: DLPF in use
    )


def accel_scale(cfg: Mpu9250Config) -> float:
    """m/s^2 per LSB."""
    return G0 / ACCEL_LSB_PER_G[cfg.accel_range_g]


def gyro_scale(cfg: Mpu9250Config) -> float:
    """rad/s per LSB."""
    return math.radians(1.0) / GYRO_LSB_PER_DPS[cfg.gyro_range_dps]


def decode_frame(raw: bytes) -> tuple[tuple[int, int, int], int, tuple[int, int, int]]:
    """14 bytes from ACCEL_XOUT_H -> (accel counts, temp count, gyro counts), big-endian int16."""
    if len(raw) != FRAME_LEN:
        raise ValueError(f"MPU9250 frame must be {FRAME_LEN} bytes, got {len(raw)}")
    v = struct.unpack(">7h", raw)  # big-endian int16 x 7
    return (v[0], v[1], v[2]), v[3], (v[4], v[5], v[6])


def scale_frame(raw: bytes, cfg: Mpu9250Config) -> ChipSample:
    """Decode and scale one frame to SI, chip axes."""
    a, t, g = decode_frame(raw)
    ka, kg = accel_scale(cfg), gyro_scale(cfg)
    return ChipSample(
        accel=np.array([a[0] * ka, a[1] * ka, a[2] * ka]),
        gyro=np.array([g[0] * kg, g[1] * kg, g[2] * kg]),
        temperature=t / TEMP_LSB_PER_DEGC + TEMP_OFFSET_DEGC,
        raw=raw,
    )


class Mpu9250:
    """The chip on one kept-open SPI bus. `sleep` is injectable (the fakes need no real waits)."""

    name = "mpu9250"

    def __init__(self, bus: SpiBus, cfg: Mpu9250Config | None = None, sleep=time.sleep) -> None:
        self.bus = bus
        self.cfg = cfg or Mpu9250Config()
        self._sleep = sleep
        self._n = 0

    def _read(self, reg: int, n: int, hz: int) -> bytes:
        self._n += 1
        return read_regs(self.bus, reg, n, hz)

    def _write(self, reg: int, value: int) -> None:
        self._n += 1
        write_reg(self.bus, reg, value, self.cfg.spi_hz_config)

    def transfers(self) -> int:
        return self._n

    def whoami(self) -> int:
        return self._read(WHO_AM_I, 1, self.cfg.spi_hz_config)[0]

    def probe(self) -> None:
        w = self.whoami()
        if w != WHO_AM_I_VALUE:
            raise ProbeError(f"MPU9250 on {self.cfg.device}: WHO_AM_I 0x{w:02x}, expected 0x71")

    def configure(self) -> None:
        """Reset, then write and read back every configuration register."""
        self._write(PWR_MGMT_1, H_RESET)
        self._sleep(0.1)  # register map: wait after H_RESET
        for reg, val in config_writes(self.cfg):
            self._write(reg, val)
            self._sleep(0.001)
        self.verify()

    def verify(self) -> None:
        """Read back every configuration register (no writes): ProbeError on a mismatch."""
        for reg, val in config_writes(self.cfg):
            got = self._read(reg, 1, self.cfg.spi_hz_config)[0]
            if got != val:
                raise ProbeError(
                    f"MPU9250 on {self.cfg.device}: register 0x{reg:02x} reads 0x{got:02x} "
                    f"after writing 0x{val:02x}"
                )

    def read(self) -> ChipSample:
        """One 14-byte burst from ACCEL_XOUT_H (one SPI transfer of 15 bytes)."""
        return scale_frame(self._read(ACCEL_XOUT_H, FRAME_LEN, self.cfg.spi_hz_read), self.cfg)

    def close(self) -> None:
        self.bus.close()
