"""SilBackend (the onboard's sensors and motors over the bus): HIL_SENSOR frames in, the same
ImuSample whichever way it is read (non-blocking poll of the frame's values, or a blocking recv
of the message), bad frames counted and skipped, actuator frames out."""

from __future__ import annotations

import math
import struct

from geol1.onboard.node import SilBackend
from geol1.protocols import mavlink_geol1 as dialect
from geol1.protocols.bus import InProcNetwork, Node, SimClock
from geol1.protocols.codec import Codec
from geol1.scenario import load_vehicle


def _setup():
    net = InProcNetwork(SimClock())
    plant = net.bus("quad0", "plant")
    onboard = Node(net.bus("quad0", "onboard"), Codec(1, 1))
    backend = SilBackend(onboard, load_vehicle("paper-exp"), lockstep=True)
    return plant, backend


def _sensor(k: int, gyro=(0.01, -0.02, 0.03), accel=(0.1, -0.2, -9.81)) -> bytes:
    return Codec(1, 200).encode(dialect.MAVLink_hil_sensor_message(
        k * 1000, accel[0], accel[1], accel[2], gyro[0], gyro[1], gyro[2], 0, 0, 0, 0, 0, 0, 25.0, 0x3F, 0))


def _f32(x: float) -> float:
    return struct.unpack("<f", struct.pack("<f", x))[0]


def test_poll_and_recv_give_the_same_imu_sample_and_skip_bad_frames():
    plant, backend = _setup()
    key = plant.key("HIL_SENSOR")
    got = {}
    for timeout in (0.0, 0.01):
        for f in (_sensor(7), b"\xfd\x01garbage", _sensor(8, gyro=(math.nan, 0.0, 0.0)), _sensor(9)):
            plant.publish(key, f, 7e-3)
        got[timeout] = [backend.read_imu(timeout), backend.read_imu(timeout)]
        assert backend.read_imu(timeout) is None  # nothing more arrived (recv: within its timeout)
    assert got[0.0] == got[0.01]
    s7, s9 = got[0.0]
    assert (s7.t, s7.tick, s9.tick) == (7000 * 1e-6, 7, 9)  # time_usec * 1e-6
    assert s7.gyro == tuple(_f32(x) for x in (0.01, -0.02, 0.03))
    assert s7.accel == tuple(_f32(x) for x in (0.1, -0.2, -9.81))
    st = backend.imu_sub.stats
    assert st.delivered == 4 and st.malformed == 2 and st.invalid == 2  # per pass: one garbage, one NaN
    assert backend.clock() == 9000 * 1e-6


def test_real_time_non_finite_sample_reaches_the_loop_as_nan():
    """Real time (latest-value subscription): a non-finite HIL_SENSOR is not just dropped (QA:
    counted, then nothing: no failsafe): the next read gives a NaN sample one tick after the last
    good one, which the onboard's IMU failsafe acts on (tests/tools/test_sil.py, lockstep)."""
    net = InProcNetwork(SimClock())
    plant = net.bus("quad0", "plant")
    backend = SilBackend(Node(net.bus("quad0", "onboard"), Codec(1, 1)), load_vehicle("paper-exp"), lockstep=False)
    key = plant.key("HIL_SENSOR")
    plant.publish(key, _sensor(7), 7e-3)
    good = backend.read_imu(0.0)
    plant.publish(key, _sensor(8, accel=(0.0, math.inf, -9.81)), 8e-3)
    bad = backend.read_imu(0.0)
    assert good.tick == 7 and bad is not None and bad.tick == 8 and abs(bad.t - 8e-3) < 1e-12
    assert not bad.is_finite() and backend.imu_sub.stats.invalid == 1
    assert backend.read_imu(0.0) is None  # nothing new: no sample (not a second NaN)
