"""MPU9250 / LSM9DS1 drivers against the register-level fakes: SPI semantics, probe, config
bytes, scaling, endianness, axis maps, calibration, health and IMU fallback."""

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from geol1.onboard.hw import lsm9ds1 as lsm
from geol1.onboard.hw import mpu9250 as mpu
from geol1.onboard.hw.chip import G0, ProbeError
from geol1.onboard.hw.imu import (
    LSM9DS1_AXES,
    LSM9DS1_MAG_AXES,
    MPU9250_AXES,
    ImuConfig,
    ImuDevice,
    RedundantImu,
    axis_map,
)
from geol1.onboard.hw.spi import parse_spidev_path, read_regs
from geol1.sim_plant import navio2_fakes as fk

nosleep = lambda s: None  # noqa: E731


def _mpu(cfg=None):
    f = fk.FakeMPU9250()
    return f, mpu.Mpu9250(f, cfg or mpu.Mpu9250Config(), sleep=nosleep)


def _lsm(cfg=None, mag=True):
    fa, fm = fk.FakeLSM9DS1AG(), fk.FakeLSM9DS1M()
    return fa, fm, lsm.Lsm9ds1(fa, fm if mag else None, cfg or lsm.Lsm9ds1Config(), sleep=nosleep)


# --- the fakes' SPI semantics (what the drivers rely on) -------------------------------------


def test_fake_xfer2_dummy_first_byte_read_bit_and_auto_increment():
    f = fk.FakeMPU9250()
    rx = f.xfer2([0x75 | 0x80, 0x00])
    assert rx == [fk.DUMMY, 0x71]
    f.regs[0x3B:0x3E] = bytes([1, 2, 3])
    assert f.xfer2([0x3B | 0x80, 0, 0, 0]) == [fk.DUMMY, 1, 2, 3]
    assert f.xfer2([0x1B, 0x18]) == [fk.DUMMY, fk.DUMMY] and f.regs[0x1B] == 0x18
    f.xfer2([0x75, 0x00])  # WHO_AM_I is read-only
    assert f.regs[0x75] == 0x71 and f.ignored_writes == 1


def test_fake_lsm_auto_increment_needs_if_add_inc_and_mag_needs_ms_bit():
    a = fk.FakeLSM9DS1AG()
    a.regs[0x28:0x2A] = bytes([7, 9])
    assert a.xfer2([0x28 | 0x80, 0, 0])[1:] == [7, 9]  # IF_ADD_INC set at reset
    a.xfer2([0x22, 0x00])  # clear IF_ADD_INC
    assert a.xfer2([0x28 | 0x80, 0, 0])[1:] == [7, 7]
    m = fk.FakeLSM9DS1M()
    m.regs[0x28:0x2A] = bytes([5, 6])
    assert m.xfer2([0x28 | 0x80, 0, 0])[1:] == [5, 5]  # MS = 0: address does not move
    assert m.xfer2([0x28 | 0xC0, 0, 0])[1:] == [5, 6]


def test_spidev_path_parsing():
    assert parse_spidev_path("/dev/spidev0.3") == (0, 3)
    with pytest.raises(ValueError, match="spidev"):
        parse_spidev_path("/dev/i2c-1")


# --- probe and configuration ----------------------------------------------------------------


def test_mpu9250_probe_and_config_bytes():
    f, d = _mpu()
    d.probe()
    d.configure()
    assert f.writes[0] == (0x6B, 0x80)  # H_RESET first
    cfg = dict(f.writes[1:])
    assert cfg == {0x6B: 0x01, 0x6A: 0x10, 0x6C: 0x00, 0x19: 0x00, 0x1A: 0x01,
                   0x1B: 0x18, 0x1C: 0x18, 0x1D: 0x01}
    # register writes at <= 1 MHz (datasheet), the data burst at the read clock
    assert max(f.speeds) <= 1_000_000
    d.read()
    assert f.speeds[-1] == mpu.Mpu9250Config().spi_hz_read


def test_mpu9250_other_ranges_written():
    f, d = _mpu(mpu.Mpu9250Config(gyro_range_dps=500, accel_range_g=4, gyro_dlpf_cfg=3))
    d.configure()
    assert f.regs[0x1B] == 0x08 and f.regs[0x1C] == 0x08 and f.regs[0x1A] == 0x03


def test_lsm9ds1_probe_and_config_bytes():
    fa, fm, d = _lsm()
    d.probe()
    d.configure()
    assert fa.writes[0] == (0x22, 0x05)  # SW_RESET | IF_ADD_INC
    ag = dict(fa.writes[1:])
    assert ag[0x10] == 0xDB  # 952 Hz, 2000 dps, 100 Hz BW
    assert ag[0x20] == 0xCD  # 952 Hz, 16 g, BW_SCAL_ODR, 211 Hz
    assert ag[0x22] == 0x44 and ag[0x23] == 0x04 and ag[0x1E] == 0x38 and ag[0x1F] == 0x38
    assert fm.writes[0] == (0x21, 0x04)  # SOFT_RST
    m = dict(fm.writes[1:])
    assert m == {0x20: 0xFC, 0x21: 0x00, 0x22: 0x80, 0x23: 0x0C, 0x24: 0x40}


@pytest.mark.parametrize("fail", ["dead0", "deadff"])
def test_probe_fails_on_a_dead_chip(fail):
    f, d = _mpu()
    f.fail = fail
    with pytest.raises(ProbeError, match="WHO_AM_I"):
        d.probe()
    fa, fm, d2 = _lsm()
    fa.fail = fail
    with pytest.raises(ProbeError, match="accel/gyro.*WHO_AM_I"):
        d2.probe()


@pytest.mark.parametrize("fail", ["dead0", "deadff"])
def test_dead_magnetometer_disables_only_the_magnetometer(fail):
    """At start-up: the LSM9DS1 still probes, configures and reads as an accel/gyro IMU."""
    rng = np.random.default_rng(11)
    fa, fm, chip = _lsm()
    fm.fail = fail
    _noisy_feed(fa, rng)
    dev = ImuDevice(chip, ImuConfig(LSM9DS1_AXES, calib_samples=50), mag_axes=LSM9DS1_MAG_AXES)
    dev.start()
    assert dev.started and "magnetometer" in chip.mag_error and "WHO_AM_I" in chip.mag_error
    n = fm.transfers
    s = [dev.read() for _ in range(30)]
    assert all(x is not None and x.mag is None for x in s) and fm.transfers == n  # no more mag reads
    np.testing.assert_allclose(np.mean([x.accel for x in s], axis=0), [0, 0, -G0], atol=0.1)


def test_magnetometer_failing_in_flight_is_dropped_then_disabled():
    cfg = lsm.Lsm9ds1Config(mag_every=1, mag_bad_limit=3)
    fa, fm, chip = _lsm(cfg)
    chip.probe()
    chip.configure()
    fa.set_physical(np.array([0.0, 0.0, -G0]), np.zeros(3), 25.0)
    fm.set_field(np.array([2e-5, 0.0, 4e-5]))
    assert chip.read().mag is not None
    fm.fail = "deadff"
    assert chip.read().mag is None and chip.mag_enabled  # one bad frame: dropped
    fm.fail = ""
    assert chip.read().mag is not None and chip.mag_enabled  # the run is reset
    fm.close()  # OSError from now on
    out = [chip.read() for _ in range(5)]
    assert all(o.mag is None for o in out) and not chip.mag_enabled
    assert "3 bad frames" in chip.mag_error and "SPI error" in chip.mag_error
    assert chip.mag_bad_frames == 4


def test_config_readback_mismatch_is_a_probe_error():
    f, d = _mpu()
    f.read_only = f.read_only | {0x1B}  # a chip that ignores GYRO_CONFIG
    with pytest.raises(ProbeError, match="0x1b"):
        d.configure()


# --- decoding: endianness, scaling, temperature ----------------------------------------------


def test_endianness_of_each_chip():
    f, d = _mpu()
    d.configure()
    f.regs[0x3B:0x3D] = bytes([0x12, 0x34])  # ACCEL_XOUT_H, _L
    s = d.read()
    assert s.accel[0] == pytest.approx(0x1234 * G0 / 2048)
    fa, fm, d2 = _lsm()
    d2.configure()
    fa.regs[0x28:0x2A] = bytes([0x34, 0x12])  # OUT_X_L_XL, _H
    fa.regs[0x18:0x1A] = bytes([0xFF, 0xFF])  # gyro x = -1
    s2 = d2.read()
    assert s2.accel[0] == pytest.approx(0x1234 * 0.732e-3 * G0)
    assert s2.gyro[0] == pytest.approx(-math.radians(0.070))


def test_temperature_scaling():
    f, d = _mpu()
    d.configure()
    f.set_physical(np.zeros(3), np.zeros(3), 36.0)
    assert d.read().temperature == pytest.approx(36.0, abs=1 / 333.87)
    fa, fm, d2 = _lsm()
    d2.configure()
    fa.set_physical(np.zeros(3), np.zeros(3), 41.3)
    assert d2.read().temperature == pytest.approx(41.3, abs=1 / 16)


def test_unconfigured_lsm_outputs_nothing_configured_outputs_data():
    fa, fm, d = _lsm()
    fa.set_physical(np.array([0, 0, -G0]), np.zeros(3), 25.0)  # powered down: ODR = 0
    assert fa.regs[0x2C:0x2E] == bytes(2)
    d.configure()
    fa.set_physical(np.array([0, 0, -G0]), np.zeros(3), 25.0)
    assert d.read().accel[2] == pytest.approx(G0, abs=1e-2)  # chip z up reads +1 g


vec = st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3).map(np.array)


@settings(max_examples=60, deadline=None)
@given(a=vec, w=vec, gyro_fs=st.sampled_from([250, 500, 1000, 2000]),
       accel_fs=st.sampled_from([2, 4, 8, 16]))
def test_mpu9250_body_values_round_trip(a, w, gyro_fs, accel_fs):
    """Plant writes body values into the fake; driver + axis map returns them within 1 LSB."""
    cfg = mpu.Mpu9250Config(gyro_range_dps=gyro_fs, accel_range_g=accel_fs)
    f, chip = _mpu(cfg)
    dev = ImuDevice(chip, ImuConfig(MPU9250_AXES, calib_samples=1))
    chip.configure()
    acc = a * 0.9 * accel_fs * G0
    gyr = w * 0.9 * math.radians(gyro_fs)
    f.set_physical(acc, gyr, 30.0)
    s = dev.read()
    np.testing.assert_allclose(s.accel, acc, atol=mpu.accel_scale(cfg))
    np.testing.assert_allclose(s.gyro, gyr, atol=mpu.gyro_scale(cfg))


@settings(max_examples=60, deadline=None)
@given(a=vec, w=vec, B=vec, gyro_fs=st.sampled_from([245, 500, 2000]),
       accel_fs=st.sampled_from([2, 4, 8, 16]), mag_fs=st.sampled_from([4, 8, 12, 16]))
def test_lsm9ds1_body_values_round_trip(a, w, B, gyro_fs, accel_fs, mag_fs):
    cfg = lsm.Lsm9ds1Config(gyro_range_dps=gyro_fs, accel_range_g=accel_fs, mag_range_gauss=mag_fs,
                            mag_every=1)
    fa, fm, chip = _lsm(cfg)
    dev = ImuDevice(chip, ImuConfig(LSM9DS1_AXES, calib_samples=1), mag_axes=LSM9DS1_MAG_AXES)
    chip.configure()
    acc = a * 0.9 * accel_fs * G0
    gyr = w * 0.9 * math.radians(gyro_fs)
    field_T = B * 0.9 * mag_fs * 1e-4
    # an all-zero magnetometer frame reads as a dead chip (MISO held low), never as a field
    assume(np.any(np.abs(field_T) >= lsm.mag_scale(cfg)))
    fa.set_physical(acc, gyr, 30.0)
    fm.set_field(field_T)
    s = dev.read()
    np.testing.assert_allclose(s.accel, acc, atol=lsm.accel_scale(cfg))
    np.testing.assert_allclose(s.gyro, gyr, atol=lsm.gyro_scale(cfg))
    np.testing.assert_allclose(s.mag, field_T, atol=lsm.mag_scale(cfg))


def test_axis_maps_put_body_axes_on_the_documented_chip_axes():
    f, chip = _mpu()
    chip.configure()
    f.set_physical(np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0]), 25.0)
    raw = chip.read()  # chip frame
    assert raw.accel[1] > 0.99 and abs(raw.accel[0]) < 0.01  # body x = chip y
    assert raw.gyro[2] < -0.99  # body z = -chip z
    C = axis_map("y,x,-z")
    np.testing.assert_array_equal(C @ np.array([1, 2, 3]), [2, 1, -3])
    assert np.linalg.det(axis_map(LSM9DS1_AXES)) == pytest.approx(-1.0)
    with pytest.raises(ValueError, match="axes"):
        axis_map("x,x,z")
    with pytest.raises(ValueError, match="axes"):
        axis_map("x,y")


def test_read_is_one_transfer_for_mpu_two_for_lsm():
    f, d = _mpu()
    d.configure()
    n = f.transfers
    d.read()
    assert f.transfers == n + 1
    fa, fm, d2 = _lsm(lsm.Lsm9ds1Config(mag_every=10))
    d2.configure()
    na, nm = fa.transfers, fm.transfers
    for _ in range(10):
        d2.read()
    assert fa.transfers - na == 20 and fm.transfers - nm == 1


# --- calibration, health, fallback ------------------------------------------------------------


def _noisy_feed(fake, rng, bias=np.zeros(3), still=True):
    def on_sample():
        w = bias + rng.normal(0, 0.005, 3) + (0 if still else rng.normal(0, 1.0, 3))
        a = np.array([0.0, 0.0, -G0]) + rng.normal(0, 0.05, 3)
        fake.set_physical(a, w, 30.0)
    fake.on_sample = on_sample


def test_gyro_bias_calibration_removes_a_turn_on_bias():
    rng = np.random.default_rng(1)
    f, chip = _mpu()
    bias = np.array([0.02, -0.03, 0.01])
    _noisy_feed(f, rng, bias)
    dev = ImuDevice(chip, ImuConfig(MPU9250_AXES, calib_samples=400))
    dev.start()
    np.testing.assert_allclose(dev.gyro_bias, bias, atol=1.5e-3)
    m = np.mean([dev.read().gyro for _ in range(200)], axis=0)
    np.testing.assert_allclose(m, 0.0, atol=1.5e-3)


def test_calibration_refuses_a_moving_vehicle():
    rng = np.random.default_rng(2)
    f, chip = _mpu()
    _noisy_feed(f, rng, still=False)
    with pytest.raises(ProbeError, match="moving"):
        ImuDevice(chip, ImuConfig(MPU9250_AXES, calib_samples=100)).start()


def _pair(rng):
    fm_, mchip = _mpu()
    fa, fmag, lchip = _lsm(mag=False)
    _noisy_feed(fm_, rng)
    _noisy_feed(fa, rng)
    devs = [ImuDevice(mchip, ImuConfig(MPU9250_AXES, calib_samples=50, stuck_limit=20)),
            ImuDevice(lchip, ImuConfig(LSM9DS1_AXES, calib_samples=50, stuck_limit=20))]
    return fm_, fa, RedundantImu(devs)


def test_first_imu_dead_at_start_uses_the_second():
    rng = np.random.default_rng(3)
    fm_, fa, imu = _pair(rng)
    fm_.fail = "deadff"
    imu.start()
    assert imu.active_name == "lsm9ds1" and "WHO_AM_I" in imu.start_errors["mpu9250"]
    assert imu.read().source == "lsm9ds1"


@pytest.mark.parametrize("fail", ["dead0", "deadff", "stuck"])
def test_imu_failing_in_flight_falls_back(fail):
    rng = np.random.default_rng(4)
    fm_, fa, imu = _pair(rng)
    imu.start()
    assert imu.read().source == "mpu9250"
    fm_.fail = fail
    sources = [imu.read().source for _ in range(30)]
    assert sources[-1] == "lsm9ds1"
    # a dropped frame is replaced by the other IMU's sample; stuck is detected within stuck_limit
    assert sources.count("mpu9250") <= (20 if fail == "stuck" else 0)
    assert imu.events[0].frm == "mpu9250" and imu.events[0].to == "lsm9ds1"
    assert imu.active_name == "lsm9ds1"
    fa.fail = "dead0"
    assert [imu.read() for _ in range(5)] == [None] * 5 and imu.active < 0  # 5 bad in a row


def test_isolated_glitches_on_both_chips_lose_no_sample_and_no_chip():
    """One all-0xFF frame on each chip (one EMI hit each): counted and dropped, nothing fails."""
    rng = np.random.default_rng(12)
    fm_, fa, imu = _pair(rng)
    imu.start()
    srcs = []
    for k in range(40):
        fm_.fail = "deadff" if k == 10 else ""
        fa.fail = "dead0" if k == 20 else ""
        s = imu.read()
        srcs.append(s.source if s is not None else None)
    assert None not in srcs and srcs[10] == "lsm9ds1" and srcs.count("lsm9ds1") == 1
    assert imu.events == [] and imu.active_name == "mpu9250"
    assert all(d.health.ok for d in imu.devices)
    assert imu.devices[0].health.bad_frames == 1


@pytest.mark.parametrize("limit", [1, 3, 5])
def test_a_chip_fails_on_exactly_bad_frame_limit_bad_frames_in_a_row(limit):
    rng = np.random.default_rng(13)
    f, chip = _mpu()
    _noisy_feed(f, rng)
    dev = ImuDevice(chip, ImuConfig(MPU9250_AXES, calib_samples=20, bad_frame_limit=limit))
    dev.start()
    for n in range(1, limit + 1):
        f.fail = "deadff"
        assert dev.read() is None
        assert dev.health.ok == (n < limit) and dev.health.bad_run == n
    f.fail = ""
    assert dev.read() is None and not dev.health.ok  # failed stays failed without a re-probe


def test_failed_imu_is_reprobed_and_recovers_as_a_fallback():
    rng = np.random.default_rng(14)
    fm_, fa, imu = _pair(rng)
    imu.retry_every = 50
    imu.start()
    fm_.fail = "deadff"
    for _ in range(5):
        imu.read()
    assert imu.active_name == "lsm9ds1" and not imu.devices[0].health.ok
    fm_.fail = ""  # the chip answers again
    for _ in range(60):
        assert imu.read().source == "lsm9ds1"  # no switch back while the fallback is healthy
    assert imu.devices[0].health.ok and imu.devices[0].health.recoveries == 1
    assert [(r.name, r.active) for r in imu.recoveries] == [("mpu9250", False)]
    fa.fail = "dead0"  # now the fallback dies: the recovered MPU9250 takes over at once
    srcs = [imu.read().source for _ in range(10)]
    assert set(srcs) == {"mpu9250"} and imu.active_name == "mpu9250"


def test_no_imu_left_is_reprobed_every_read_and_the_first_good_one_flies():
    rng = np.random.default_rng(15)
    fm_, fa, imu = _pair(rng)
    imu.start()
    fm_.fail = fa.fail = "deadff"
    assert all(imu.read() is None for _ in range(12)) and imu.active < 0
    fa.fail = ""
    s = [imu.read() for _ in range(3)]
    assert s[-1] is not None and s[-1].source == "lsm9ds1" and imu.active_name == "lsm9ds1"
    assert imu.recoveries[-1].active


def test_a_chip_whose_registers_were_reset_stays_failed():
    """A brown-out reset loses the configuration: the read-back refuses it (no rewrite in flight)."""
    rng = np.random.default_rng(16)
    fm_, fa, imu = _pair(rng)
    imu.retry_every = 10
    imu.start()
    fm_.fail = "deadff"
    for _ in range(5):
        imu.read()
    fm_.fail = ""
    fm_._reset()
    for _ in range(30):
        imu.read()
    d = imu.devices[0]
    assert not d.health.ok and "re-probe failed" in d.health.reason and imu.recoveries == []


def test_no_imu_at_all_is_a_clear_error():
    rng = np.random.default_rng(5)
    fm_, fa, imu = _pair(rng)
    fm_.fail = fa.fail = "dead0"
    with pytest.raises(ProbeError, match="no IMU started"):
        imu.start()


def test_spi_error_at_run_time_is_a_failure_not_a_crash():
    rng = np.random.default_rng(6)
    fm_, fa, imu = _pair(rng)
    imu.start()
    fm_.close()  # the fake raises OSError from now on
    assert [imu.read().source for _ in range(5)] == ["lsm9ds1"] * 5
    assert "SPI error" in imu.events[0].reason and imu.devices[0].health.errors == 5


def test_short_reply_is_an_error():
    class Short:
        def xfer2(self, tx, speed_hz=0):
            return [0] * (len(tx) - 1)

    with pytest.raises(OSError, match="expected"):
        read_regs(Short(), 0x3B, 14)


def test_non_finite_reading_falls_back():
    """A chip path that yields NaN (e.g. a corrupted scale) is a failure like a dead chip."""
    from geol1.onboard.hw.chip import ChipSample

    class NanChip:
        name = "nanchip"
        n = 0

        def probe(self):
            pass

        def configure(self):
            pass

        def read(self):
            self.n += 1
            bad = self.n > 60
            v = np.array([math.nan, 0.0, 0.0]) if bad else np.array([0.0, 0.0, -G0])
            return ChipSample(accel=v, gyro=np.zeros(3), temperature=25.0,
                              raw=self.n.to_bytes(2, "big") * 7)

        def transfers(self):
            return self.n

        def close(self):
            pass

    rng = np.random.default_rng(7)
    fa, fmag, lchip = _lsm(mag=False)
    _noisy_feed(fa, rng)
    imu = RedundantImu([ImuDevice(NanChip(), ImuConfig("x,y,z", calib_samples=50)),
                        ImuDevice(lchip, ImuConfig(LSM9DS1_AXES, calib_samples=50))])
    imu.start()
    assert imu.active_name == "nanchip"
    sources = [imu.read().source for _ in range(20)]
    assert sources[:10] == ["nanchip"] * 10 and sources[-1] == "lsm9ds1"
    assert "non-finite reading" in imu.events[0].reason
    assert all(np.all(np.isfinite(imu.read().accel)) for _ in range(5))


def test_calibration_is_paced_at_the_chips_output_rate():
    """A chip that makes a new sample every 1 ms (its own clock): N calibration reads are N
    distinct samples spread over N ms, and the bias is their mean, not a dozen samples'."""
    rng = np.random.default_rng(17)
    f, chip = _mpu()
    now = [0.0]
    last = [-1.0]
    made = []
    bias = np.array([0.02, -0.01, 0.004])

    def sample_clock():
        if now[0] - last[0] >= 1e-3 - 1e-12:
            last[0] = now[0]
            made.append(now[0])
            f.set_physical(np.array([0.0, 0.0, -G0]) + rng.normal(0, 0.05, 3),
                           bias + rng.normal(0, 0.005, 3), 30.0)

    f.on_sample = sample_clock

    def sleep(s):
        assert s > 0
        now[0] += s + 30e-6  # the kernel's overshoot

    n = 300
    dev = ImuDevice(chip, ImuConfig(MPU9250_AXES, calib_samples=n), clock=lambda: now[0], sleep=sleep)
    dev.start()
    assert len(made) >= n  # every read saw a new chip sample (none stuck, none repeated)
    span = made[-1] - made[-n]
    assert (n - 1) * 1e-3 <= span <= (n - 1) * 1e-3 * 1.1  # paced at the output rate, not faster
    np.testing.assert_allclose(dev.gyro_bias, bias, atol=1.5e-3)


def test_unpaced_reads_of_a_1khz_chip_are_stuck_frames():
    """The same chip read back to back (no time passes): the stuck check refuses it."""
    rng = np.random.default_rng(18)
    f, chip = _mpu()
    n = [0]

    def once():
        if n[0] == 0:
            f.set_physical(np.array([0.0, 0.0, -G0]), rng.normal(0, 0.005, 3), 30.0)
        n[0] += 1

    f.on_sample = once
    dev = ImuDevice(chip, ImuConfig(MPU9250_AXES, calib_samples=100, stuck_limit=20),
                    clock=lambda: 0.0, sleep=lambda s: None)
    with pytest.raises(ProbeError, match="bad frames"):
        dev.start()
    assert "stuck" in dev.health.reason
