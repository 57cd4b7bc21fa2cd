"""Bench test with the propellers OFF: IMU signs in body FRD, then each motor alone at idle.

Step 1 prints the body-frame IMU (mean over 0.2 s windows) while you move the board; what each
pose must show (FRD body, specific force, geol1.frames):

    level, still            accel ~ (0, 0, -9.8)    gyro ~ 0
    nose down (pitch -90)   accel x ~ -9.8
    right side down         accel y ~ -9.8
    roll right / pitch up / yaw right (nose to the right)   gyro x / y / z > 0

Step 2 (after the typed confirmation "props off" and with the RC arm switch in ARM) spins
rotor 1, 2, 3, 4 in turn at the armed idle thrust for `spin_s` seconds each: check the position
(geol1.vehicle: 1 front-right CCW, 2 rear-left CCW, 3 front-left CW, 4 rear-right CW, seen from
above) and the direction (a strip of tape on the bell). Motors return to the disarmed pulse
between rotors and at the end, whatever happens (Ctrl-C included); a kill (RC switch to DISARM
while a rotor spins, or RC lost) stops the whole motor test.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np


def imu_report(backend, seconds: float, out: Callable[[str], None], window: int = 200) -> list[dict]:
    """Read the IMU for `seconds`; one line (and one dict) per `window` samples."""
    rows = []
    n = int(round(seconds * backend.cfg.rate_hz))
    acc, gyr = [], []
    for _ in range(n):
        s = backend.read_imu(0.01)
        if s is None:
            out(f"bench: IMU read failed ({backend.imu.devices[max(backend.imu.active, 0)].health.reason})")
            continue
        acc.append(s.accel)
        gyr.append(s.gyro)
        if len(acc) == window:
            a, g = np.mean(acc, axis=0), np.mean(gyr, axis=0)
            row = {"accel": a.tolist(), "gyro": g.tolist(), "imu": backend.imu.active_name,
                   "temperature": backend.temperature, "battery_V": backend.battery_V}
            rows.append(row)
            out(f"bench: {row['imu']:8s} accel [{a[0]:+6.2f} {a[1]:+6.2f} {a[2]:+6.2f}] m/s^2  "
                f"gyro [{g[0]:+6.3f} {g[1]:+6.3f} {g[2]:+6.3f}] rad/s  {backend.temperature:5.1f} degC  "
                f"battery {backend.battery_V:5.2f} V")
            acc, gyr = [], []
    return rows


def motor_test(backend, spin_s: float, out: Callable[[str], None],
               confirm: Callable[[str], str] = input) -> list[tuple[float, ...]]:
    """Each rotor alone at the idle thrust; returns the pulses written while each one spun."""
    if confirm("bench: type 'props off' to spin each motor at idle: ").strip() != "props off":
        out("bench: motor test skipped")
        return []
    v = backend.vehicle
    T_idle = v.T_min + 0.05 * (v.T_max - v.T_min)
    seen = []
    try:
        for i in range(4):
            out(f"bench: rotor {i + 1} (channel {backend.cfg.motors.channels[i]}) at idle for {spin_s:g} s")
            pulses = None
            for _ in range(int(round(spin_s * backend.cfg.rate_hz))):
                backend.read_imu(0.01)  # keeps the 1 kHz pace and polls the RC switch
                if backend.killed:
                    break
                backend.spin_one(i, T_idle)
                pulses = backend.last_pulses
            seen.append(tuple(pulses) if pulses is not None else ())
            if backend.killed:  # checked before motors_safe(), whose disarm clears the latch
                out("bench: kill (RC switch to DISARM or RC lost): motor test stopped")
                break
            if not backend.armed:
                out("bench: not armed: put the RC arm switch in ARM")
            backend.motors_safe()
    finally:
        backend.motors_safe()
    return seen


def run_bench(backend, seconds: float = 10.0, spin_s: float = 2.0, out: Callable[[str], None] = print,
              confirm: Callable[[str], str] = input) -> dict:
    out(__doc__.split("\n\n")[1])
    rows = imu_report(backend, seconds, out)
    pulses = motor_test(backend, spin_s, out, confirm)
    return {"imu": rows, "motor_pulses": pulses, "status": backend.status()}
