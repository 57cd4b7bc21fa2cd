"""The motor watchdog for real, on the fake sysfs tree: a flight process armed at hover is
SIGKILLed or SIGSTOPped, and the duty-cycle files must go to the disarmed pulse; a clean close
leaves no watchdog behind; a stall while disarmed trips nothing. Outcomes are awaited with
generous deadlines, never timed."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from geol1.onboard.hw.chip import G0
from geol1.onboard.hw.navio2 import backend_from_dict
from geol1.onboard.hw.watchdog import Watchdog
from geol1.sim_plant.navio2_fakes import FakeNavio2, FakeSysfs
from geol1.vehicle import Vehicle

V = Vehicle()
DEADLINE = 20.0  # s: generous (2 shared cores); the watchdog's own bound is 0.1 s

# The flight process: a Navio2Backend on the fakes, armed with the RC switch in ARM, writing a
# hover thrust at the real 1 kHz pace until it is killed (mode "fly") or told to close ("close").
_DRIVER = r"""
import sys, numpy as np
from geol1.onboard.hw.navio2 import backend_from_dict
from geol1.sim_plant.navio2_fakes import FakeNavio2
from geol1.vehicle import Vehicle
root, mode = sys.argv[1], sys.argv[2]
V = Vehicle()
fake = FakeNavio2.create(root, rc_us={4: 2000})
rng = np.random.default_rng(0)
def sample():
    fake.set_imu(np.array([0, 0, -9.80665]) + rng.normal(0, 0.03, 3), rng.normal(0, 0.003, 3), 30.0)
for c in (fake.mpu, fake.lsm):
    c.on_sample = sample
b = backend_from_dict({"sysfs_root": root, "calib_samples": 20, "watchdog_s": 0.1}, V,
                      open_spi=lambda p, hz: fake.spi(p), log=lambda m: None,
                      pwm_poll=fake.sysfs.service)
b.start()
T = V.m * V.g / 4
k = 0
while True:
    b.read_imu(0.01)
    b.write_thrusts((T,) * 4)
    k += 1
    if k == 50:
        print("ARMED", b.watchdog.pid, flush=True)
    if mode == "close" and k == 100:
        b.close()
        print("CLOSED", flush=True)
        break
"""


def _gone(pid: int) -> bool:
    """Exited (a zombie not yet reaped by whoever inherited it counts as exited)."""
    try:
        st = Path(f"/proc/{pid}/stat").read_text()
    except FileNotFoundError:
        return True
    return st.rsplit(")", 1)[1].split()[0] in ("Z", "X")


def _wait(cond, deadline=DEADLINE) -> bool:
    t0 = time.monotonic()
    while time.monotonic() - t0 < deadline:
        if cond():
            return True
        time.sleep(0.01)
    return cond()


def _pulses(tree: FakeSysfs):
    return [tree.pwm_us(c) for c in range(4)]


def _fly(tmp_path, mode):
    p = subprocess.Popen([sys.executable, "-c", _DRIVER, str(tmp_path), mode],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    line = p.stdout.readline().split()
    if not line or line[0] != "ARMED":
        p.kill()
        _, err = p.communicate()
        pytest.fail(f"driver did not arm: {line} {err}")
    return p, int(line[1])


def _cleanup(p, wd_pid) -> str:
    """Kill the driver (also when stopped) and make sure its watchdog is gone; its stderr."""
    if p.poll() is None:
        for sig in (signal.SIGKILL, signal.SIGCONT):
            try:
                os.kill(p.pid, sig)
            except ProcessLookupError:
                pass
    if not _wait(lambda: _gone(wd_pid), 10.0):
        os.kill(wd_pid, signal.SIGKILL)
    _, err = p.communicate(timeout=30)
    return err


def test_sigkilled_flight_process_leaves_the_motors_disarmed(tmp_path):
    p, wd_pid = _fly(tmp_path, "fly")
    tree = FakeSysfs.attach(tmp_path)  # the driver's tree, watched from here
    try:
        assert all(1100.0 < u < 1900.0 for u in _pulses(tree))  # armed, at hover
        assert not _gone(wd_pid)
        os.kill(p.pid, signal.SIGKILL)
        p.wait(timeout=30)
        assert _wait(lambda: _pulses(tree) == [1000.0] * 4), _pulses(tree)
        assert _wait(lambda: _gone(wd_pid))  # the watchdog's job is done: it exits
    finally:
        tree.close()
        err = _cleanup(p, wd_pid)
    assert "flight process gone: 4 of 4 motors to the disarmed pulse" in err


def test_stopped_flight_process_is_disarmed_and_then_stays_killed(tmp_path):
    p, wd_pid = _fly(tmp_path, "fly")
    tree = FakeSysfs.attach(tmp_path)
    try:
        assert all(1100.0 < u < 1900.0 for u in _pulses(tree))
        os.kill(p.pid, signal.SIGSTOP)  # a hung loop
        assert _wait(lambda: _pulses(tree) == [1000.0] * 4), _pulses(tree)
        assert _wait(lambda: _gone(wd_pid))
        os.kill(p.pid, signal.SIGCONT)  # the loop resumes: the backend sees the trip, kill latched
        time.sleep(0.3)
        assert p.poll() is None and _pulses(tree) == [1000.0] * 4
    finally:
        tree.close()
        err = _cleanup(p, wd_pid)
    assert "while armed: 4 of 4 motors to the disarmed pulse" in err


def test_clean_close_stops_the_watchdog(tmp_path):
    p, wd_pid = _fly(tmp_path, "close")
    try:
        assert p.stdout.readline().strip() == "CLOSED"
        assert p.wait(timeout=30) == 0
        assert _gone(wd_pid)  # close() waited for it
    finally:
        err = _cleanup(p, wd_pid)
    assert "geol1 watchdog" not in err  # released quietly: the backend had disarmed
    tree = FakeSysfs.attach(tmp_path)
    assert _pulses(tree) == [1000.0] * 4
    tree.close()


def test_in_process_stall_while_disarmed_trips_nothing_while_armed_trips(tmp_path):
    fake = FakeNavio2.create(tmp_path, rc_us={4: 2000})
    rng = np.random.default_rng(1)

    def sample():
        fake.set_imu(np.array([0, 0, -G0]) + rng.normal(0, 0.03, 3), rng.normal(0, 0.003, 3), 30.0)

    for c in (fake.mpu, fake.lsm):
        c.on_sample = sample
    b = backend_from_dict({"sysfs_root": str(tmp_path), "calib_samples": 20, "watchdog_s": 0.1}, V,
                          open_spi=lambda path, hz: fake.spi(path), log=lambda m: None,
                          pwm_poll=fake.sysfs.service)
    b.start()
    try:
        wd = b.watchdog
        b.read_imu(0.01)
        time.sleep(0.5)  # 5x the timeout, disarmed: nothing to protect
        assert wd.alive and not wd.tripped
        b.write_thrusts((V.m * V.g / 4,) * 4)
        assert min(_pulses(fake.sysfs)) > 1100
        assert _wait(lambda: wd.tripped)  # no further call while armed: a stall
        assert _pulses(fake.sysfs) == [1000.0] * 4  # written by the watchdog process
        assert b.read_imu(0.01) is not None
        assert b.killed and b.status()["kill_seen"] and b.status()["watchdog_tripped"]
        ev = b.take_events()
        assert any(s == 2 and "watchdog" in t for s, t in ev)
        b.write_thrusts((V.m * V.g / 4,) * 4)
        assert _pulses(fake.sysfs) == [1000.0] * 4  # latched
    finally:
        b.close()
    assert _wait(lambda: not wd.alive, 10.0)


def test_watchdog_refuses_a_bad_timeout_and_reports_a_missing_channel(tmp_path):
    with pytest.raises(ValueError, match="timeout"):
        Watchdog([], 0.0)
    good = tmp_path / "duty_cycle"
    good.write_text("1500000\n")
    wd = Watchdog([(str(tmp_path / "missing" / "duty_cycle"), 1000000), (str(good), 1000000)], 0.05)
    wd.start()
    wd.stop(disarm=True)  # as if close()'s own writes had failed: the child writes once more
    assert good.read_text().strip() == "1000000" and not wd.alive
