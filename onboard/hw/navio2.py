"""`Navio2Backend`: the onboard `Backend` (geol1.onboard.backend) for a Raspberry Pi + Navio2.

IMU: MPU9250 (preferred) and LSM9DS1 on kept-open spidev buses, probed, configured and
gyro-calibrated at `start()`, read once per `read_imu`; a failed IMU falls back to the other.
Motors: rotor thrusts -> PWM pulses through the thrust curve + ESC table and the arming gate
(`motors`), written to the RCIO sysfs PWM files. RC input (arm/kill switch), ADC (battery) and the
RGB LED are polled at lower rates. Real-time knobs (`rt`) are applied at start and reported.

Everything that touches the outside world is injectable so the same object runs against the
register-level fakes: `open_spi(path, hz)` opens a bus (default: `SpidevBus`), the sysfs root is
`cfg.sysfs_root`, `clock()` and `sleep()` are the time source. HIL lockstep adds two hooks:
`before_read()` is called at the start of every `read_imu` and returns the time (s) of a new
sample the plant has written into the chips, or None when there is none yet (the chip's
data-ready line has not fired: `read_imu` returns None without an SPI access); `after_write(tick)`
is called after every PWM update (the fake RCIO latches the duty cycles there). With `pace=True`
(hardware) `read_imu` sleeps to the next 1/rate_hz deadline; in lockstep it does not.

Arming: `set_armed(bool)` is the onboard state machine's decision. With `arm_follows_node`
(default) a `write_thrusts` call means "armed" and `motors_safe` means "disarmed" (the state
machine calls exactly those), so the gate's RC switch and kill latch still stand between the
node and the motors. LED: blue starting, green disarmed, red armed, yellow running on the fallback
IMU or low battery, magenta killed.

Events for the node (`take_events()`: (MAV_SEVERITY, text) pairs, returned once): IMU failed /
fallback / recovered, magnetometer disabled, RC kill, RC signal lost / regained, non-finite
rotor thrusts rejected (once per run of consecutive rejections; `nonfinite_rejected` counts every
one), watchdog trip. Each is also passed to `log`. `kill_seen` latches any kill for the end-of-run
status (a disarm, and `close()`, clear the gate's kill latch but not `kill_seen`).
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

from geol1.config import require
from geol1.onboard.backend import ImuSample
from geol1.onboard.hw import motors as mot
from geol1.onboard.hw.imu import (
    LSM9DS1_AXES,
    LSM9DS1_MAG_AXES,
    MPU9250_AXES,
    ImuConfig,
    ImuDevice,
    RedundantImu,
)
from geol1.onboard.hw.lsm9ds1 import Lsm9ds1, Lsm9ds1Config
from geol1.onboard.hw.mpu9250 import Mpu9250, Mpu9250Config
from geol1.onboard.hw.rcio import Adc, PwmOutputs, RcInput, RcioPaths, RgbLed, check_rcio
from geol1.onboard.hw.rt import LoopStats, RtConfig, RtResult, apply_rt
from geol1.onboard.hw.spi import SpiBus, SpidevBus
from geol1.onboard.hw.watchdog import Watchdog
from geol1.vehicle import Vehicle

IMU_NAMES = ("mpu9250", "lsm9ds1")
RATE_HZ = 1000.0  # the onboard node's tick (DT = 1 ms) is fixed

# MAV_SEVERITY (common.xml) of the backend's events
SEV_CRITICAL = 2
SEV_ERROR = 3
SEV_WARNING = 4
SEV_NOTICE = 5
SEV_INFO = 6


@dataclass(frozen=True)
class Navio2Config:
    """The `[onboard.navio2]` table. Units: Hz, us, V, s; see the submodules for each part.

    bad_frame_limit: bad IMU frames in a row that fail a chip (fewer are dropped one by one);
    imu_retry_every: reads between re-probes of a failed IMU (1000 = 1 s; every read while no IMU
    is healthy); rate_hz: must be 1000 (the node's DT is 1 ms); watchdog_s: a watchdog process
    writes the disarmed pulse to every motor when this process dies, or stops calling the backend
    for this long while a motor is above its disarmed pulse (0 = no watchdog)."""

    sysfs_root: str = "/"
    imus: tuple[str, ...] = ("mpu9250", "lsm9ds1")  # order of preference
    mpu9250: Mpu9250Config = field(default_factory=Mpu9250Config)
    lsm9ds1: Lsm9ds1Config = field(default_factory=Lsm9ds1Config)
    mpu9250_axes: str = MPU9250_AXES
    lsm9ds1_axes: str = LSM9DS1_AXES
    lsm9ds1_mag_axes: str = LSM9DS1_MAG_AXES
    use_mag: bool = True
    calib_samples: int = 500
    stuck_limit: int = 50
    bad_frame_limit: int = 5
    imu_retry_every: int = 1000
    motors: mot.MotorConfig = field(default_factory=mot.MotorConfig)
    gate: mot.GateConfig = field(default_factory=mot.GateConfig)
    arm_follows_node: bool = True
    rc_arm_channel: int = 4
    rc_every: int = 20  # RC switch read every 20 ticks (50 Hz)
    battery_adc_channel: int = 2  # power-module voltage
    battery_multiplier: float = 11.3  # V at the battery per V at the ADC: calibrate (README)
    battery_low_V: float = 0.0  # 0 disables the low-battery LED warning
    adc_every: int = 100
    led: bool = True
    rate_hz: float = 1000.0
    spin_us: float = 150.0  # busy-wait this long before each deadline (0: sleep only)
    rt: RtConfig = field(default_factory=RtConfig)
    check_rcio: bool = True
    watchdog_s: float = 0.1

    def __post_init__(self) -> None:
        require(len(self.imus) >= 1 and all(n in IMU_NAMES for n in self.imus), "imus",
                f"must list IMUs from {IMU_NAMES}, got {self.imus}")
        require(self.rate_hz == RATE_HZ, "rate_hz",
                f"must be {RATE_HZ:g} (the onboard node's tick is fixed at 1 ms), got {self.rate_hz}")
        require(self.bad_frame_limit >= 1, "bad_frame_limit", "must be >= 1")
        require(self.imu_retry_every >= 1, "imu_retry_every", "must be >= 1 read")
        require(self.watchdog_s == 0 or (math.isfinite(self.watchdog_s) and 0.02 <= self.watchdog_s <= 10),
                "watchdog_s", f"must be 0 (off) or in [0.02, 10] s, got {self.watchdog_s}")
        require(0 <= self.rc_arm_channel < 16, "rc_arm_channel", "must be in 0..15")
        require(self.rc_every >= 1 and self.adc_every >= 1, "rc_every", "rates must be >= 1 tick")
        require(self.battery_multiplier > 0, "battery_multiplier", "must be > 0")
        require(0.0 <= self.spin_us < 1e6 / self.rate_hz, "spin_us", "must be in [0, 1/rate_hz)")


class Navio2Backend:
    """See the module docstring. `start()` before use; `close()` leaves motors disarmed."""

    def __init__(
        self,
        cfg: Navio2Config,
        vehicle: Vehicle,
        open_spi: Callable[[str, int], SpiBus] = lambda path, hz: SpidevBus(path, hz),
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
        before_read: Callable[[], float | None] | None = None,
        after_write: Callable[[int], None] | None = None,
        pace: bool = True,
        log: Callable[[str], None] = print,
        pwm_poll: Callable[[], None] | None = None,
    ) -> None:
        self.cfg = cfg
        self.vehicle = vehicle
        self._open_spi = open_spi
        self._clock = clock
        self._sleep = sleep
        self._before_read = before_read
        self._after_write = after_write
        self._pace = pace
        self.log = log
        self._pwm_poll = pwm_poll
        self.paths = RcioPaths(root=cfg.sysfs_root)
        self.motor_map = mot.MotorMap.build(cfg.motors, vehicle)
        self.gate = mot.Gate()
        self.dt = 1.0 / cfg.rate_hz
        self.stats = LoopStats(self.dt, warn=self.log)
        self.rt_results: list[RtResult] = []
        self.imu: RedundantImu | None = None
        self.pwm: PwmOutputs | None = None
        self.rc: RcInput | None = None
        self.adc: Adc | None = None
        self.led: RgbLed | None = None
        self.tick = 0
        self._t0: float | None = None  # clock at tick 0 (one period before the first sample)
        self._k_last = 0  # the last sample's tick
        self._t_next = math.nan
        self.temperature = math.nan
        self.battery_V = math.nan
        self.nonfinite_rejected = 0
        self.imu_failures = 0
        self.last_pulses = cfg.motors.disarmed_us
        self._closed = False
        self._events_logged = 0
        self._recoveries_logged = 0
        self._pwm_writes_closed = 0
        self._events: deque[tuple[int, str]] = deque(maxlen=256)
        self._nonfinite_streak = False
        self._rc_ok: bool | None = None  # RC signal present at the last poll (None: not polled)
        self.rc_lost = 0
        self.kill_seen = False
        self.kill_reason = ""
        self.armed_at_close: bool | None = None
        self._mag_reported = False
        self.watchdog: Watchdog | None = None
        self._watchdog_seen = False

    # --- start-up -----------------------------------------------------------------------

    def _make_imus(self) -> RedundantImu:
        c = self.cfg
        devs = []
        for name in c.imus:
            if name == "mpu9250":
                chip = Mpu9250(self._open_spi(c.mpu9250.device, c.mpu9250.spi_hz_read), c.mpu9250,
                               sleep=self._sleep)
                devs.append(ImuDevice(chip, ImuConfig(c.mpu9250_axes, c.calib_samples,
                                                      stuck_limit=c.stuck_limit,
                                                      bad_frame_limit=c.bad_frame_limit),
                                      clock=self._clock, sleep=self._sleep))
            else:
                bus_m = self._open_spi(c.lsm9ds1.device_m, c.lsm9ds1.spi_hz) if c.use_mag else None
                chip = Lsm9ds1(self._open_spi(c.lsm9ds1.device_ag, c.lsm9ds1.spi_hz), bus_m,
                               c.lsm9ds1, sleep=self._sleep)
                devs.append(ImuDevice(chip, ImuConfig(c.lsm9ds1_axes, c.calib_samples,
                                                      stuck_limit=c.stuck_limit,
                                                      bad_frame_limit=c.bad_frame_limit),
                                      mag_axes=c.lsm9ds1_mag_axes, clock=self._clock,
                                      sleep=self._sleep))
        return RedundantImu(devs, retry_every=c.imu_retry_every)

    # --- events -------------------------------------------------------------------------

    def _event(self, severity: int, text: str) -> None:
        self._events.append((severity, text))
        self.log(f"navio2: {text}")

    def take_events(self) -> list[tuple[int, str]]:
        """The events since the last call, oldest first, as (MAV_SEVERITY, text); clears them.
        At most the last 256 are kept between calls."""
        out = list(self._events)
        self._events.clear()
        return out

    def _latch_kill(self, why: str) -> None:
        self.kill_seen = True
        self.kill_reason = self.kill_reason or why

    def _watchdog_tripped(self) -> None:
        self._watchdog_seen = True
        self.gate = mot.gate_kill(self.gate)
        self._latch_kill("watchdog")
        self._event(SEV_CRITICAL, f"watchdog: no progress for > {self.cfg.watchdog_s:g} s while "
                                  "armed: it disarmed the motors and exited (kill latched; no "
                                  "watchdog for the rest of this run)")
        self._output(None)

    def _lsm_mag_error(self) -> bool:
        return any(getattr(d.chip, "mag_error", "") for d in self.imu.devices) if self.imu else False

    def _check_imu_events(self) -> None:
        imu = self.imu
        assert imu is not None
        while self._events_logged < len(imu.events):
            e = imu.events[self._events_logged]
            self._events_logged += 1
            if e.to:
                self._event(SEV_WARNING, f"IMU {e.frm} failed ({e.reason}); now on {e.to}")
            else:
                self._event(SEV_CRITICAL, f"IMU {e.frm} failed ({e.reason}); no IMU left")
            self._update_led()
        while self._recoveries_logged < len(imu.recoveries):
            r = imu.recoveries[self._recoveries_logged]
            self._recoveries_logged += 1
            self._event(SEV_NOTICE, f"IMU {r.name} recovered" + ("; now on it" if r.active
                                                                 else "; available as fallback"))
            self._update_led()
        if not self._mag_reported:
            for d in imu.devices:
                err = getattr(d.chip, "mag_error", "")
                if err:
                    self._mag_reported = True
                    self._event(SEV_WARNING, f"{err} (accel/gyro unaffected)")

    def start(self) -> None:
        """Watchdog, RT knobs, RCIO check, PWM at the disarmed pulse, RC/ADC/LED, then the IMUs.

        The watchdog starts first, so that it inherits neither SCHED_FIFO nor the CPU affinity:
        a flight loop spinning at real-time priority cannot starve it."""
        c = self.cfg
        if c.watchdog_s > 0:
            chip = self.paths.p(self.paths.pwmchip)
            self.watchdog = Watchdog(
                [(str(chip / f"pwm{ch}" / "duty_cycle"), int(round(u * 1e3)))
                 for ch, u in zip(c.motors.channels, c.motors.disarmed_us)], c.watchdog_s)
            self.watchdog.start()
            self.log(f"navio2: motor watchdog pid {self.watchdog.pid} ({c.watchdog_s:g} s)")
        self.rt_results = apply_rt(c.rt)
        for r in self.rt_results:
            self.log(f"navio2: {r.what}: {'ok' if r.ok else 'FAILED'}: {r.message}")
        if c.check_rcio:
            check_rcio(self.paths)
        kw = {"poll": self._pwm_poll} if self._pwm_poll is not None else {}
        self.pwm = PwmOutputs(self.paths, c.motors.channels, c.motors.frequency_hz,
                              c.motors.disarmed_us, clock=self._clock, **kw)
        self.rc = RcInput(self.paths, [c.rc_arm_channel])
        self.adc = Adc(self.paths, [c.battery_adc_channel])
        if c.led:
            self.led = RgbLed(self.paths)
            self.led.set("blue")
        self._poll_slow(force=True)
        self.imu = self._make_imus()
        self.imu.start()
        for name, err in self.imu.start_errors.items():
            self._event(SEV_WARNING, f"IMU {name} did not start: {err}")
        self.log(f"navio2: active IMU {self.imu.active_name}")
        self._check_imu_events()
        self._update_led()

    # --- Backend ------------------------------------------------------------------------

    def clock(self) -> float:
        return self._clock()

    def read_imu(self, timeout: float) -> ImuSample | None:
        """Pace to the next tick (hardware), run the HIL hook (lockstep), read the IMU."""
        t_sample = None
        if self._before_read is not None:
            t_sample = self._before_read()
            if t_sample is None:
                return None
        now = self._clock()
        if self._pace:
            if not math.isfinite(self._t_next):
                self._t_next = now
            wait = self._t_next - now
            spin = self.cfg.spin_us * 1e-6
            if wait > spin:  # sleep most of the way (the kernel overshoots by ~50-100 us) ...
                self._sleep(wait - spin)
                now = self._clock()
            while now < self._t_next:  # ... and spin the rest for a sharp 1 kHz edge
                now = self._clock()
            self._t_next += self.dt
            if now - self._t_next > self.dt:  # far behind: resynchronise instead of bursting
                self._t_next = now + self.dt
        self.stats.tick(now)
        self._poll_slow()
        assert self.imu is not None, "start() first"
        s = self.imu.read()
        self.tick += 1
        imu = self.imu
        wd = self.watchdog
        if wd is not None:
            wd.beat()
            if wd.tripped and not self._watchdog_seen:
                self._watchdog_tripped()
        if (self._events_logged < len(imu.events) or self._recoveries_logged < len(imu.recoveries)
                or (not self._mag_reported and self._lsm_mag_error())):
            self._check_imu_events()
        if s is None:
            self.imu_failures += 1
            self._update_led()
            return None
        self.temperature = s.temperature
        if t_sample is not None:  # lockstep: the plant's sample time and tick
            return ImuSample(t=t_sample, gyro=s.gyro, accel=s.accel, tick=int(round(t_sample / self.dt)))
        # one time base for the node (QA: it ran on the count of reads, t = k dt, while the sample
        # carried the monotonic clock and fell behind it at every overrun): the sample's time since
        # start and its tick on that clock, strictly increasing (a late read skips ticks)
        if self._t0 is None:
            self._t0 = now - self.dt
        t = now - self._t0
        k = max(self._k_last + 1, int(round(t / self.dt)))
        self._k_last = k
        return ImuSample(t=t, gyro=s.gyro, accel=s.accel, tick=k)

    @property
    def shared_clock(self) -> bool:
        """True in HIL (the plant's time, which the ground's stamps are in too); on the board the
        time is this clock's own and the node synchronises to the ground by TIMESYNC."""
        return self._before_read is not None

    def set_armed(self, armed: bool) -> None:
        """The onboard state machine arms (True) or disarms (False)."""
        self.gate = mot.gate_software(self.gate, armed)
        self._update_led()

    def kill(self) -> None:
        """Latch a kill (cleared by a disarm); motors to the disarmed pulse at once."""
        self.gate = mot.gate_kill(self.gate)
        self._latch_kill("kill()")
        self._output(None)

    @property
    def armed(self) -> bool:
        return mot.gate_armed(self.gate, self.cfg.gate)

    @property
    def killed(self) -> bool:
        return self.gate.killed

    def write_thrusts(self, T, tick: int = -1) -> None:
        if self.cfg.arm_follows_node and not self.gate.sw_armed:
            self.set_armed(True)
        T = tuple(float(t) for t in T)
        if not all(math.isfinite(t) for t in T):
            self.nonfinite_rejected += 1
            if not self._nonfinite_streak:
                self._nonfinite_streak = True
                self._event(SEV_ERROR, f"non-finite rotor thrusts {T} rejected: motors to the "
                                       f"disarmed pulse ({self.nonfinite_rejected} rejected so far)")
            self._output(None, tick)
            return
        self._nonfinite_streak = False
        self._output(T, tick)

    def motors_safe(self, tick: int = -1) -> None:
        if self.cfg.arm_follows_node and self.gate.sw_armed:
            self.set_armed(False)
        self._output(None, tick)

    def spin_one(self, i: int, T_i: float) -> None:
        """Bench test: rotor i at thrust T_i (N), every other motor at its disarmed pulse; the
        arming gate (RC switch, kill latch) applies as in flight."""
        if self.cfg.arm_follows_node and not self.gate.sw_armed:
            self.set_armed(True)
        T = [0.0, 0.0, 0.0, 0.0]
        T[i] = float(T_i)
        pulses, used = mot.pulses_for(self.gate, self.cfg.gate, self.motor_map, T)
        if used:
            d = self.cfg.motors.disarmed_us
            pulses = tuple(p if j == i else d[j] for j, p in enumerate(pulses))
        self._write_pulses(pulses)

    def _write_pulses(self, pulses) -> None:
        wd = self.watchdog
        if wd is not None:
            if wd.tripped and not self._watchdog_seen:
                self._watchdog_tripped()  # recursion ends: the gate is killed, pulses disarmed
                return
            wd.set_armed(pulses != self.cfg.motors.disarmed_us)
        self.last_pulses = pulses
        if self.pwm is not None:
            self.pwm.write_us(pulses)

    def _output(self, T, tick: int = -1) -> None:
        pulses, _ = mot.pulses_for(self.gate, self.cfg.gate, self.motor_map, T)
        self._write_pulses(pulses)
        if self._after_write is not None and tick >= 0:
            self._after_write(tick)

    # --- slow I/O -----------------------------------------------------------------------

    def _poll_slow(self, force: bool = False) -> None:
        c = self.cfg
        if self.rc is not None and (force or self.tick % c.rc_every == 0):
            was = self.gate.killed
            us = self.rc.read(c.rc_arm_channel)
            if us is None and self._rc_ok is not False:
                self.rc_lost += 1
                self._event(SEV_WARNING, f"RC signal lost (rcin ch{c.rc_arm_channel})")
            elif us is not None and self._rc_ok is False:
                self._event(SEV_INFO, f"RC signal regained (rcin ch{c.rc_arm_channel})")
            self._rc_ok = us is not None
            self.gate = mot.gate_rc(self.gate, us, c.gate)
            if self.gate.killed and not was:
                why = "arm switch to DISARM" if us is not None else "RC signal lost"
                self._latch_kill(f"RC kill ({why} while armed)")
                self._event(SEV_CRITICAL, f"RC kill ({why} while armed): motors to the disarmed pulse")
                self._output(None)
            self._update_led()
        if self.adc is not None and (force or self.tick % c.adc_every == 0):
            mV = self.adc.read_mV(c.battery_adc_channel)
            self.battery_V = math.nan if mV is None else mV * 1e-3 * c.battery_multiplier
            self._update_led()

    def _update_led(self) -> None:
        if self.led is None:
            return
        degraded = (self.imu is not None and self.imu.active != self.imu.preferred) or (
            self.cfg.battery_low_V > 0 and math.isfinite(self.battery_V)
            and self.battery_V < self.cfg.battery_low_V)
        if self.gate.killed:
            color = "magenta"
        elif degraded:
            color = "yellow"
        elif self.armed:
            color = "red"
        elif self.imu is None or self.imu.active < 0:
            color = "blue"
        else:
            color = "green"
        self.led.set(color)

    # --- shutdown -----------------------------------------------------------------------

    def close(self) -> None:
        """Motors to their disarmed pulse (outputs stay enabled), LED off, devices closed."""
        if self._closed:
            return
        self._closed = True
        self.armed_at_close = self.armed
        self.gate = mot.gate_software(self.gate, False)
        errs = []
        if self.pwm is not None:
            try:
                self.pwm.shutdown(self.cfg.motors.disarmed_us)
            except OSError as exc:
                errs.append(exc)
            self._pwm_writes_closed = self.pwm.writes
        self.last_pulses = self.cfg.motors.disarmed_us
        if self.watchdog is not None:  # after our own writes; if they failed it writes once more
            self.watchdog.stop(disarm=bool(errs))
        if self.led is not None:
            try:
                self.led.set("off")
            except OSError:
                pass
            self.led.close()
        for part in (self.rc, self.adc, self.imu):
            if part is not None:
                part.close()
        if errs:
            raise errs[0]

    def status(self) -> dict:
        """Counters for logs and summaries."""
        imu = self.imu
        return {
            "imu_active": imu.active_name if imu else "",
            "imu_fallbacks": len(imu.events) if imu else 0,
            "imu_recoveries": len(imu.recoveries) if imu else 0,
            "imu_failures": self.imu_failures,
            "imu_bad_frames": sum(d.health.bad_frames + d.health.errors for d in imu.devices) if imu else 0,
            "mag_error": next((getattr(d.chip, "mag_error", "") for d in imu.devices
                               if getattr(d.chip, "mag_error", "")), "") if imu else "",
            "imu_start_errors": dict(imu.start_errors) if imu else {},
            "spi_transfers_driver": imu.transfers() if imu else 0,
            "pwm_writes": self.pwm.writes if self.pwm is not None else self._pwm_writes_closed,
            "nonfinite_rejected": self.nonfinite_rejected,
            "armed": self.armed,
            "killed": self.killed,
            "kill_seen": self.kill_seen,  # any kill during the run (not cleared by a disarm or close)
            "kill_reason": self.kill_reason,
            "armed_at_close": self.armed_at_close,
            "rc_lost": self.rc_lost,
            "watchdog_pid": self.watchdog.pid if self.watchdog is not None else -1,
            "watchdog_tripped": self.watchdog.tripped if self.watchdog is not None else False,
            "temperature_degC": self.temperature,
            "battery_V": self.battery_V,
            "rt": [r.__dict__ for r in self.rt_results],
            **{f"loop_{k}": v for k, v in self.stats.summary().items()},
        }


def backend_from_dict(d: dict, vehicle: Vehicle, **kw) -> Navio2Backend:
    """Build from the scenario's/vehicle's raw `[onboard.navio2]` table (errors name the field)."""
    from geol1.config import from_dict

    return Navio2Backend(from_dict(Navio2Config, d, "onboard.navio2"), vehicle, **kw)


__all__ = ["Navio2Config", "Navio2Backend", "backend_from_dict"]
