"""The onboard's sensor/actuator backend interface: what the 1 kHz loop needs from a vehicle.

The onboard loop cannot tell a simulated plant from hardware: it reads `ImuSample`s from a
`Backend`, writes rotor thrusts (N) to it, and reads time from its clock. Two implementations:

* SIL (`geol1.onboard.node.SilBackend`): HIL_SENSOR in, HIL_ACTUATOR_CONTROLS out, MAVLink over
  the bus; its clock is the plant's simulation time in lockstep.
* Navio2 (`geol1.onboard.hw`): SPI IMU (MPU9250 / LSM9DS1) in, RCIO PWM out, CLOCK_MONOTONIC.

Frames and units: body FRD; gyro rad/s; accel is the *specific force* (m/s^2), i.e. what an
accelerometer reads: at rest and level it is (0, 0, -g) (inertial e3 points down, see
geol1.frames). Rotor thrusts follow geol1.vehicle's rotor numbering (PX4 quad-x), N, >= 0.

This module is pure (no I/O): the interface and the sample type.
"""

from __future__ import annotations

import math
from typing import NamedTuple, Protocol, runtime_checkable

import numpy as np


class ImuSample(NamedTuple):
    """One IMU reading. t: sample time (s, the backend clock); gyro rad/s, accel m/s^2 (body FRD),
    each 3 floats (a tuple on the 1 kHz SIL path, an array from other callers).

    `tick` is the sample's integer 1 kHz tick when the backend has one (SIL: the plant's tick;
    hardware: a running counter), used for lockstep bookkeeping and logs. Immutable (a
    NamedTuple rather than a frozen dataclass: one is made per 1 kHz tick, at a third of the cost).
    """

    t: float
    gyro: np.ndarray | tuple[float, float, float]
    accel: np.ndarray | tuple[float, float, float]
    tick: int = -1

    def is_finite(self) -> bool:
        """True when t, gyro and accel are all finite (non-finite samples are rejected)."""
        g, a = self.gyro, self.accel
        if len(g) != 3 or len(a) != 3:
            return False
        f = math.isfinite
        return f(self.t) and f(g[0]) and f(g[1]) and f(g[2]) and f(a[0]) and f(a[1]) and f(a[2])


@runtime_checkable
class Backend(Protocol):
    """What the onboard loop needs from a vehicle (simulated or real).

    `read_imu(timeout)` returns the next sample (or None when none arrived within `timeout` s;
    the loop then counts the IMU as stale). `write_thrusts(T)` commands rotor thrusts (N, 4,
    finite, clipped by the caller to [T_min, T_max]); `motors_safe()` commands all motors off (and
    must work from any state, repeatedly). `clock()` is the backend's time (s): sim time in
    lockstep, monotonic wall time otherwise. `close()` releases the device.
    """

    def clock(self) -> float: ...

    def read_imu(self, timeout: float) -> ImuSample | None: ...

    def write_thrusts(self, T: tuple[float, float, float, float], tick: int = -1) -> None: ...

    def motors_safe(self, tick: int = -1) -> None: ...

    def close(self) -> None: ...


# Actuator normalisation (HIL_ACTUATOR_CONTROLS): geol1.vehicle.thrust_to_command / command_to_thrust.
