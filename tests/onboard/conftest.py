"""Shared by the onboard node tests that play the plant: the frames of a vehicle at rest, level."""

from __future__ import annotations

import pytest

from geol1.frames import G
from geol1.protocols import mavlink_geol1 as dialect
from geol1.protocols.codec import Codec


class StillVehicle:
    """HIL_SENSOR (gyro 0, accel -g e3) and level ATT_POS_MOCAP frames, published as the plant would."""

    def __init__(self) -> None:
        self.codec = Codec(1, 200)

    def imu(self, bus, i: int) -> None:
        """The IMU sample of tick i (time_usec = i ms, published at i ms)."""
        bus.publish(bus.key("HIL_SENSOR"), self.codec.encode(dialect.MAVLink_hil_sensor_message(
            i * 1000, 0.0, 0.0, -G, 0.0, 0.0, 0.0, 0, 0, 0, 0, 0, 0, 25.0, 0x3F, 0)), i * 1e-3)

    def mocap(self, bus, x, t_capture: float, t_pub: float) -> None:
        """A level mocap frame at NED position x captured at t_capture s, published at t_pub s."""
        bus.publish(bus.key("ATT_POS_MOCAP"), self.codec.encode(dialect.MAVLink_att_pos_mocap_message(
            int(round(t_capture * 1e6)), [1.0, 0.0, 0.0, 0.0], *x, [0.0] * 21)), t_pub)


@pytest.fixture
def still():
    return StillVehicle()
