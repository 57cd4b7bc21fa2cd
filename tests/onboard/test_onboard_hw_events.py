"""The hardware backend's own news reaches the flight: an IMU failing over (Navio2Backend's
take_events) is an onboard event, in its summary and as STATUSTEXT at the ground (QA: it reached
only the backend's print, 0 of the log's messages mentioned it). Flown with the Navio2 drivers
against the fakes (tools.hil, lockstep with the plant)."""

from __future__ import annotations

from geol1.tools.hil import run_hil


def test_imu_failover_is_an_event_and_a_statustext(tmp_path):
    res = run_hil("hover", tmp_path, duration=1.6, fail_imu=("mpu9250", 1.0), log=lambda m: None)
    said = [s for s in res["ground"]["onboard_statustext"] if "mpu9250" in s]
    assert said and "lsm9ds1" in said[0]  # failed, and on which chip it flies now
    t_said = float(said[0].split()[0])  # when (the ground's time of the text)
    assert t_said >= 1.0 and t_said <= 1.1
    assert any("hardware: FLYING -> FLYING (IMU mpu9250 failed" in e for e in res["onboard"]["events"])
    assert not any("mpu9250" in e for e in res["onboard"]["failsafe_events"])  # a warning: a chip is left
    assert res["onboard"]["state"] == "FLYING"  # the fallback IMU flies on
