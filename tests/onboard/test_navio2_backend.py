"""Navio2Backend end to end against the fakes: start-up, IMU in body FRD, PWM through the gate,
RC kill, LED, fallback, non-finite thrusts, shutdown; and the real-time knobs."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from geol1.config import ConfigError
from geol1.onboard.backend import Backend
from geol1.onboard.hw.chip import G0
from geol1.onboard.hw.navio2 import Navio2Config, backend_from_dict
from geol1.onboard.hw.rt import LoopStats, RtConfig, apply_rt
from geol1.sim_plant.navio2_fakes import FakeNavio2
from geol1.vehicle import Vehicle

V = Vehicle()


class Sim:
    """A still vehicle with a gyro bias: writes noisy IMU values into the fakes at every read."""

    def __init__(self, fake, seed=0, omega=np.zeros(3)):
        self.fake, self.rng, self.t = fake, np.random.default_rng(seed), 0.0
        self.omega = np.array(omega, float)
        self.bias = np.array([0.01, -0.02, 0.005])
        for chip in (fake.mpu, fake.lsm):
            chip.on_sample = self.sample  # the chips' own sample clock during calibration

    def sample(self):
        a = np.array([0.0, 0.0, -G0]) + self.rng.normal(0, 0.03, 3)
        w = self.omega + self.bias + self.rng.normal(0, 0.004, 3)
        self.fake.set_imu(a, w, 31.0, B=np.array([2e-5, 0.0, 4e-5]))

    def clock(self):
        return self.t

    def before_read(self):
        self.t += 1e-3
        return self.t


def _backend(tmp_path, rc_arm=2000, **cfg):
    fake = FakeNavio2.create(tmp_path, rc_us={4: rc_arm}, adc_mV={2: 1050})
    sim = Sim(fake)
    logs = []
    d = {"sysfs_root": str(tmp_path), "calib_samples": 100, "watchdog_s": 0} | cfg  # test_navio2_watchdog
    b = backend_from_dict(d, V, open_spi=lambda path, hz: fake.spi(path), clock=sim.clock,
                          sleep=lambda s: None, before_read=sim.before_read, pace=False,
                          log=logs.append, pwm_poll=fake.sysfs.service)
    return fake, sim, b, logs


def _pulses(fake):
    return [fake.sysfs.pwm_us(c) for c in range(4)]


def test_backend_is_a_backend_and_flies_its_io(tmp_path):
    fake, sim, b, logs = _backend(tmp_path)
    assert isinstance(b, Backend)
    b.start()
    assert _pulses(fake) == pytest.approx([1000.0] * 4)  # PWM up at the disarmed pulse
    assert fake.sysfs.led() == (False, True, False)  # green: disarmed, IMU ok
    sim.omega = np.array([0.3, -0.2, 0.1])
    s = b.read_imu(0.01)
    np.testing.assert_allclose(s.gyro, sim.omega, atol=0.02)  # bias removed, body FRD
    np.testing.assert_allclose(s.accel, [0, 0, -G0], atol=0.15)
    assert s.tick == 1 and s.t == pytest.approx(sim.t)
    assert b.shared_clock  # HIL: the plant's time, the ground's too
    b2_ticks = []
    b._after_write = b2_ticks.append
    b.motors_safe(7)
    assert b2_ticks == [7]
    b._after_write = None
    assert b.status()["imu_active"] == "mpu9250"
    assert b.battery_V == pytest.approx(1.05 * 11.3)
    assert b.temperature == pytest.approx(31.0, abs=0.01)

    hover = V.m * V.g / 4
    b.write_thrusts((hover,) * 4)
    p = _pulses(fake)
    assert all(1100 < x < 1900 for x in p)
    assert fake.sysfs.led() == (True, False, False)  # red: armed
    b.motors_safe()
    assert _pulses(fake) == pytest.approx([1000.0] * 4)
    b.close()
    assert _pulses(fake) == pytest.approx([1000.0] * 4)
    assert all(fake.sysfs.enabled(c) for c in range(4))
    assert fake.sysfs.led() == (False, False, False)
    assert fake.mpu.closed and fake.lsm.closed and fake.mag.closed


def test_rc_switch_gates_and_kills(tmp_path):
    fake, sim, b, logs = _backend(tmp_path, rc_arm=1000)  # switch in DISARM
    b.start()
    b.write_thrusts((3.0,) * 4)
    assert _pulses(fake) == pytest.approx([1000.0] * 4)  # RC says no
    fake.sysfs.set_rc(4, 1950)
    for _ in range(b.cfg.rc_every):
        b.read_imu(0.01)
    b.write_thrusts((3.0,) * 4)
    assert min(_pulses(fake)) > 1100
    fake.sysfs.set_rc(4, 1000)  # pilot flips the switch: kill
    for _ in range(b.cfg.rc_every):
        b.read_imu(0.01)
    assert b.killed and _pulses(fake) == pytest.approx([1000.0] * 4)
    assert fake.sysfs.led() == (True, False, True)  # magenta
    assert any("RC kill" in m for m in logs)
    b.write_thrusts((3.0,) * 4)
    assert _pulses(fake) == pytest.approx([1000.0] * 4)  # latched
    b.close()


def test_nonfinite_thrusts_never_reach_the_motors(tmp_path):
    fake, sim, b, logs = _backend(tmp_path)
    b.start()
    b.write_thrusts((3.0,) * 4)
    b.write_thrusts((3.0, float("nan"), 3.0, 3.0))
    assert _pulses(fake) == pytest.approx([1000.0] * 4)
    assert b.nonfinite_rejected == 1 and any("non-finite" in m for m in logs)
    b.close()


def test_imu_fallback_in_flight_and_at_start(tmp_path):
    fake, sim, b, logs = _backend(tmp_path / "a")
    b.start()
    fake.mpu.fail = "deadff"
    for _ in range(b.cfg.bad_frame_limit):
        s = b.read_imu(0.01)
        assert s is not None  # dropped MPU9250 frames: the LSM9DS1's sample for that tick
    assert b.status()["imu_active"] == "lsm9ds1"
    np.testing.assert_allclose(s.accel, [0, 0, -G0], atol=0.15)
    assert any("mpu9250 failed" in m for m in logs)
    assert fake.sysfs.led() == (True, True, False)  # yellow: degraded
    fake.lsm.fail = "dead0"
    assert b.read_imu(0.01) is None and b.status()["imu_failures"] == 1
    b.close()
    fake2, sim2, b2, logs2 = _backend(tmp_path / "b")
    fake2.mpu.fail = "dead0"
    b2.start()
    assert b2.status()["imu_active"] == "lsm9ds1"
    assert "WHO_AM_I" in b2.status()["imu_start_errors"]["mpu9250"]
    b2.close()


def test_config_errors_name_the_field(tmp_path):
    with pytest.raises(ConfigError, match="onboard.navio2.imus"):
        backend_from_dict({"imus": ["bmi088"]}, V)
    with pytest.raises(ConfigError, match="onboard.navio2.motors"):
        backend_from_dict({"motors": {"frequency_hz": 2000.0}}, V)
    with pytest.raises(ConfigError, match="onboard.navio2.mpu9250.gyro_range_dps"):
        backend_from_dict({"mpu9250": {"gyro_range_dps": 300}}, V)
    assert Navio2Config().imus == ("mpu9250", "lsm9ds1")


def test_start_without_rcio_is_a_clear_error(tmp_path):
    b = backend_from_dict({"sysfs_root": str(tmp_path)}, V, open_spi=lambda p, hz: None)
    with pytest.raises(OSError, match="rcio"):
        b.start()


def test_loop_stats_count_misses_and_warn():
    warned = []
    s = LoopStats(1e-3, warn=warned.append, warn_every=2)
    t = 0.0
    for k in range(100):
        t += 3e-3 if k in (10, 20, 30) else 1e-3
        s.tick(t)
    out = s.summary()
    assert out["ticks"] == 99 and out["deadline_miss_ratio"] == pytest.approx(3 / 99)
    assert out["period_max_us"] == pytest.approx(3000.0)
    assert len(warned) == 2 and "budget" in warned[0]


_RT_CHILD = r"""
import json, os, sys
from geol1.onboard.hw.rt import RtConfig, apply_rt
if sys.argv[1] == "drop":
    os.setgid(65534); os.setuid(65534)
cpus = sorted(os.sched_getaffinity(0))[:1]
r = apply_rt(RtConfig(fifo_priority=1, cpus=tuple(cpus), mlockall=True))
print(json.dumps([[x.what, x.ok, x.message] for x in r]))
"""


@pytest.mark.parametrize("mode", ["drop", "keep"])
def test_rt_knobs_report_and_never_crash(mode):
    """In a child process (so the test runner itself is never made SCHED_FIFO)."""
    if mode == "drop" and os.geteuid() != 0:
        pytest.skip("needs root to drop privileges")
    out = subprocess.run([sys.executable, "-c", _RT_CHILD, mode], capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 0, out.stderr
    res = {w: (ok, msg) for w, ok, msg in json.loads(out.stdout)}
    assert set(res) == {"mlockall", "affinity", "sched_fifo"}
    assert res["affinity"][0]  # our own CPU set is always allowed
    if mode == "drop" or os.geteuid() != 0:
        assert not res["sched_fifo"][0] and "CAP_SYS_NICE" in res["sched_fifo"][1]
    else:
        assert res["sched_fifo"][0]


def test_rt_nothing_asked_nothing_done():
    assert apply_rt(RtConfig()) == []


def test_lockstep_no_new_sample_means_no_spi_access(tmp_path):
    fake, sim, b, logs = _backend(tmp_path)
    b.start()
    b._before_read = lambda: None  # the plant has not produced the next sample yet
    n = fake.spi_transfers
    assert b.read_imu(0.0) is None and fake.spi_transfers == n
    b._before_read = lambda: 0.123
    s = b.read_imu(0.0)
    assert s.t == 0.123 and s.tick == 123 and fake.spi_transfers == n + 1
    b.close()


def test_navio2_command_without_a_board_fails_clearly(tmp_path, capsys):
    import argparse

    from geol1.onboard.hw import cli

    p = argparse.ArgumentParser()
    cli.add_arguments(p)
    assert cli.run(p.parse_args(["--sysfs-root", str(tmp_path)])) == 1
    assert "rcio kernel modules" in capsys.readouterr().out


def test_make_backend_reads_a_navio2_file(tmp_path):
    from geol1.onboard.hw.cli import make_backend
    from geol1.scenario import load_scenario

    f = tmp_path / "board.toml"
    f.write_text("[onboard.navio2]\nimus = ['lsm9ds1']\nrc_arm_channel = 6\n")
    b = make_backend(load_scenario("hover"), V, str(f), str(tmp_path))
    assert b.cfg.imus == ("lsm9ds1",) and b.cfg.rc_arm_channel == 6
    assert b.cfg.sysfs_root == str(tmp_path)


def test_bench_procedure_against_the_fakes(tmp_path):
    from geol1.onboard.hw.bench import run_bench

    fake, sim, b, logs = _backend(tmp_path)
    b.cfg = type(b.cfg)(**{**b.cfg.__dict__, "rc_every": 1})
    b.start()
    sim.omega = np.array([0.0, 0.0, 0.5])  # yaw right
    lines = []
    res = run_bench(b, seconds=0.4, spin_s=0.05, out=lines.append, confirm=lambda prompt: "props off")
    assert len(res["imu"]) == 2
    np.testing.assert_allclose(res["imu"][0]["accel"], [0, 0, -G0], atol=0.05)
    assert res["imu"][0]["gyro"][2] == pytest.approx(0.5, abs=0.01)
    for i, p in enumerate(res["motor_pulses"]):  # one rotor at a time, the others disarmed
        assert p[i] > 1100 and all(p[j] == 1000.0 for j in range(4) if j != i)
    assert _pulses(fake) == pytest.approx([1000.0] * 4)
    skipped = run_bench(b, seconds=0.0, spin_s=0.05, out=lines.append, confirm=lambda prompt: "no")
    assert skipped["motor_pulses"] == [] and any("skipped" in m for m in lines)
    b.close()


def test_real_time_pacing_hits_deadlines_and_warns_on_misses(tmp_path):
    """pace=True with a fake monotonic clock: sleeps to 1 ms deadlines, counts and warns on misses."""
    fake = FakeNavio2.create(tmp_path, rc_us={4: 2000})
    sim = Sim(fake)
    now = [0.0]
    sleeps = []

    def clock():
        now[0] += 1e-6  # every clock read costs 1 us
        return now[0]

    def sleep(s):
        sleeps.append(s)
        now[0] += s + 50e-6  # the kernel overshoots by 50 us

    logs = []
    b = backend_from_dict({"sysfs_root": str(tmp_path), "calib_samples": 50, "watchdog_s": 0}, V,
                          open_spi=lambda path, hz: fake.spi(path), clock=clock, sleep=sleep,
                          pace=True, log=logs.append, pwm_poll=fake.sysfs.service)
    b.start()
    sleeps.clear()
    reads, ts, ks = [], [], []
    for k in range(200):
        sim.sample()
        s = b.read_imu(0.01)
        reads.append(now[0])
        ts.append(s.t)
        ks.append(s.tick)
        if k == 100:
            now[0] += 5e-3  # one slow iteration: a 5 ms stall
    # one time base (QA: the tick counted reads and fell behind the clock at every overrun): the
    # sample's time since start, its tick on that clock; the stall's ticks are skipped, not owed
    assert ks[0] == 1 and np.all(np.diff(ks) >= 1) and ks[-1] >= 204
    np.testing.assert_allclose(ts, np.array(ks) * 1e-3, atol=0.5e-3 + 1e-9)
    assert ts[-1] - ts[0] == pytest.approx(reads[-1] - reads[0], abs=20e-6)
    assert not b.shared_clock  # the board's own clock: the node synchronises to the ground
    per = np.diff(reads)
    ok = np.r_[per[:99], per[102:]]
    assert np.all(np.abs(ok - 1e-3) < 20e-6)  # sharp 1 kHz edges despite the sleep overshoot
    assert all(x < 1e-3 for x in sleeps)  # slept short of each deadline, spun the rest
    st = b.status()
    assert st["loop_ticks"] == 199 and 0 < st["loop_deadline_miss_ratio"] < 0.02
    assert any("missed its" in m for m in logs)
    b.close()


def test_rate_hz_other_than_1000_is_refused_naming_the_field():
    for bad in (500.0, 2000.0, 999.9):
        with pytest.raises(ConfigError, match=r"onboard.navio2.rate_hz: must be 1000"):
            backend_from_dict({"rate_hz": bad}, V)
    assert Navio2Config(rate_hz=1000).rate_hz == 1000.0
    with pytest.raises(ConfigError, match="onboard.navio2.bad_frame_limit"):
        backend_from_dict({"bad_frame_limit": 0}, V)
    with pytest.raises(ConfigError, match="onboard.navio2.imu_retry_every"):
        backend_from_dict({"imu_retry_every": 0}, V)
    for bad in (-1.0, 0.01, 11.0, float("nan")):
        with pytest.raises(ConfigError, match="onboard.navio2.watchdog_s"):
            backend_from_dict({"watchdog_s": bad}, V)
    with pytest.raises(ConfigError, match="onboard.navio2.lsm9ds1.mag_bad_limit"):
        backend_from_dict({"lsm9ds1": {"mag_bad_limit": 0}}, V)


def test_kill_seen_survives_close_and_is_in_the_status(tmp_path):
    fake, sim, b, logs = _backend(tmp_path, watchdog_s=0)
    b.start()
    b.write_thrusts((3.0,) * 4)
    assert b.armed and not b.status()["kill_seen"]
    fake.sysfs.set_rc(4, 1000)  # pilot flips the switch to DISARM: kill
    for _ in range(b.cfg.rc_every):
        b.read_imu(0.01)
    assert b.killed
    b.close()  # disarms: the gate's latch clears ...
    st = b.status()
    assert not st["killed"] and not st["armed"]
    assert st["kill_seen"] and "DISARM" in st["kill_reason"]  # ... the end-of-run record does not
    assert st["armed_at_close"] is False  # the kill had already taken the motors


def test_take_events_reports_each_event_once_with_a_severity(tmp_path):
    fake, sim, b, logs = _backend(tmp_path, rc_every=1, watchdog_s=0)
    fake.mag.fail = "deadff"
    b.start()
    ev = b.take_events()
    assert [s for s, t in ev if "magnetometer" in t] == [4]  # WARNING: the mag only
    assert b.take_events() == []  # cleared
    b.write_thrusts((3.0,) * 4)
    for k in range(3):
        b.write_thrusts((3.0, float("nan"), 3.0, 3.0))
    b.write_thrusts((3.0,) * 4)
    b.write_thrusts((float("inf"),) * 4)
    ev = b.take_events()
    assert [s for s, t in ev] == [3, 3] and all("non-finite" in t for s, t in ev)  # once per streak
    assert b.nonfinite_rejected == 4
    fake.mpu.fail = "deadff"
    for _ in range(b.cfg.bad_frame_limit):
        b.read_imu(0.01)
    ev = b.take_events()
    assert len(ev) == 1 and ev[0][0] == 4 and "mpu9250 failed" in ev[0][1] and "lsm9ds1" in ev[0][1]
    fake.sysfs.set_rc(4, 0)  # receiver off: RC lost while armed -> kill
    b.read_imu(0.01)
    ev = b.take_events()
    assert (4, "RC signal lost (rcin ch4)") in ev
    assert any(s == 2 and "RC kill" in t for s, t in ev)  # CRITICAL
    fake.sysfs.set_rc(4, 1000)
    b.read_imu(0.01)
    assert b.take_events() == [(6, "RC signal regained (rcin ch4)")]
    assert b.status()["rc_lost"] == 1
    assert len(logs) >= 6  # every event also went to the log
    b.close()


def test_imu_recovers_in_the_backend_and_says_so(tmp_path):
    fake, sim, b, logs = _backend(tmp_path, imu_retry_every=20, watchdog_s=0)
    b.start()
    fake.mpu.fail = fake.lsm.fail = "dead0"
    out = [b.read_imu(0.01) for _ in range(12)]
    assert out[-1] is None and b.imu.active < 0
    assert any(s == 2 and "no IMU left" in t for s, t in b.take_events())
    fake.lsm.fail = ""
    s = b.read_imu(0.01)  # no IMU: every read re-probes
    assert s is not None and b.status()["imu_active"] == "lsm9ds1"
    assert b.take_events() == [(5, "IMU lsm9ds1 recovered; now on it")]
    assert fake.sysfs.led() == (True, True, False)  # yellow: not on the preferred IMU
    assert b.status()["imu_recoveries"] == 1
    b.close()


def test_shutdown_runs_every_step_when_the_disarm_write_fails(tmp_path, capsys):
    """A PWM write error in close() still writes onboard.json and closes the bus and the log."""
    from geol1.onboard.hw.cli import _shutdown

    fake, sim, b, logs = _backend(tmp_path / "tree", watchdog_s=0)
    b.start()
    os.close(b.pwm._duty[1].fd)  # the channel's file descriptor goes bad under the driver
    closed = []

    class Part:
        def __init__(self, name):
            self.name = name

        def close(self):
            closed.append(self.name)

        def summary(self):
            return {"state": "IDLE"}

    out = tmp_path / "out"
    out.mkdir()
    with pytest.raises(OSError, match="duty_cycle"):
        _shutdown(b, Part("node"), Part("bus"), Part("rec"), out)
    assert closed == ["bus", "rec"]
    summ = json.loads((out / "onboard.json").read_text())
    assert summ["state"] == "IDLE" and "duty_cycle" in summ["shutdown_error"]
    assert "disarm write failed" in capsys.readouterr().out
    p = _pulses(fake)
    assert p[0] == p[2] == p[3] == 1000.0  # every other motor still got its disarmed pulse


def test_a_kill_during_the_bench_stops_the_whole_motor_test(tmp_path):
    from geol1.onboard.hw.bench import motor_test

    fake, sim, b, logs = _backend(tmp_path, rc_every=1, watchdog_s=0)
    b.start()
    n = [0]
    before = sim.before_read

    def flip():
        n[0] += 1
        if n[0] == 70:  # rotor 2 spinning: the pilot flips the switch to DISARM
            fake.sysfs.set_rc(4, 1000)
        return before()

    b._before_read = flip
    lines = []
    seen = motor_test(b, 0.05, lines.append, confirm=lambda p: "props off")
    assert len(seen) == 2 and seen[1][1] > 1100  # rotor 2 did spin, rotors 3 and 4 never ran
    assert any("motor test stopped" in m for m in lines)
    assert not any("rotor 3" in m for m in lines)
    assert _pulses(fake) == pytest.approx([1000.0] * 4)
    assert b.status()["kill_seen"]
    b.close()
