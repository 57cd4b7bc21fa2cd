"""`geol1 hil --fake-navio2`: the drivers in the loop hold a hover; IMU fallback mid-flight."""

import argparse
import json

import numpy as np

from geol1.tools import hil


def _args(tmp_path, **kw):
    p = argparse.ArgumentParser()
    hil.add_arguments(p)
    argv = ["--fake-navio2", "--scenario", "hover", "--lockstep", "--out", str(tmp_path / "out"), "--quiet"]
    for k, v in kw.items():
        argv += [f"--{k.replace('_', '-')}", str(v)]
    return p.parse_args(argv)


def _dur(extra=1.0):
    """A flight long enough for the scenario's metrics window (errors averaged after metrics_start)."""
    from geol1.scenario import load_scenario

    return max(3.0, float(load_scenario("hover").section("ground").get("metrics_start", 0.0)) + extra)


def _summary(tmp_path):
    return json.loads((tmp_path / "out" / "summary.json").read_text())


def test_hil_hover_holds_position_with_the_drivers_in_the_loop(tmp_path):
    dur = _dur()
    assert hil.run(_args(tmp_path, duration=dur)) == 0
    s = _summary(tmp_path)
    assert s["pos_err_mean"] <= 0.05  # the acceptance bound (20 s in ../shared/acceptance/navio2)
    assert s["final_state"] == "FLYING" and s["failsafe_events"] == 0
    # the drivers really ran: SPI bursts at the chips, duty-cycle writes, latched by the RCIO fake
    n = int(dur * 1000)
    assert s["spi_transfers"] > n and s["pwm_writes"] > 1000 and s["pwm_latches"] >= n - 10
    assert s["imu_active"] == "mpu9250" and s["imu_fallbacks"] == 0
    assert s["pwm_after_close_us"] == [1000.0] * 4  # clean shutdown: the disarmed pulse
    assert all(1100.0 < p < 1900.0 for p in s["pwm_us_mean"])
    # the start-up calibration found the plant's turn-on gyro bias (both IMUs)
    for b in s["gyro_bias_calibrated"]:
        np.testing.assert_allclose(b, s["gyro_bias_true"], atol=1.5e-3)
    for key in ("pos_err_std", "psi_mean", "psi_std", "rtf", "deadline_miss_ratio",
                "loop_jitter_p99_us", "link_dropped"):
        assert key in s
    assert any(f.stat().st_size > 0 for f in (tmp_path / "out").glob("*.mcap"))  # SIL's logging
    # differential: the same flight in SIL (HIL_SENSOR / HIL_ACTUATOR_CONTROLS instead of the
    # drivers) flies the same to within the chips' and the RCIO's quantisation
    from geol1.tools.sil import run_inproc, summarize

    sil = summarize(run_inproc("hover", duration=dur, out=tmp_path / "sil"), tmp_path / "sil", True)
    assert abs(s["pos_err_mean"] - sil["pos_err_mean"]) <= 0.1 * sil["pos_err_mean"] + 2e-4


def test_hil_imu_failure_mid_flight_falls_back_and_keeps_flying(tmp_path):
    dur = _dur(0.5)
    assert hil.run(_args(tmp_path, duration=dur, fail_imu=f"mpu9250:{dur - 0.3}")) == 0
    s = _summary(tmp_path)
    assert s["imu_active"] == "lsm9ds1" and s["imu_fallbacks"] == 1
    assert s["imu_failures"] == 0  # the switch happens inside the same read: no tick lost
    assert s["final_state"] == "FLYING" and s["pos_err_mean"] <= 0.05


def test_hil_cli_errors_are_clear(tmp_path, capsys):
    a = _args(tmp_path)
    a.fake_navio2 = False
    assert hil.run(a) == 1  # one line "geol1 hil: error: ..." on stderr, exit 1 (as every geol1 command)
    assert "geol1 hil: error:" in capsys.readouterr().err
    assert hil.run(_args(tmp_path, fail_imu="bmi088:1")) == 1
    b = _args(tmp_path)
    b.scenario = "no-such-scenario"
    assert hil.run(b) == 1
    assert "unknown scenario" in capsys.readouterr().err
