"""`geol1 hil --fake-navio2`: hardware-in-the-loop through register-level Navio2 fakes.

The flight is `geol1 sil --bus inproc`'s (the same node classes over the same in-process bus,
the same lockstep protocol, link emulation, MCAP logs and Table-3 metrics from tools/sil.py),
with the vehicle's I/O swapped for the Navio2 path:

* onboard (`geol1.onboard.node.OnboardNode`) runs with `geol1.onboard.hw.Navio2Backend` in
  place of its SIL backend: real SPI register traffic to the fake MPU9250 / LSM9DS1 (probe,
  configuration, 14-byte bursts, scaling, axis maps, gyro calibration, IMU fallback) and real
  sysfs writes to a fake RCIO tree in a temporary directory (thrust -> pulse through the ESC
  table, arming gate with the RC switch, PWM files);
* the plant (`HilPlantNode`, a `sim_plant.node.PlantNode`) writes its IMU sample of tick k (truth
  + the seeded sensor model) into the fake chips' registers instead of publishing HIL_SENSOR, and
  takes its rotor commands from the PWM duty cycles the fake RCIO latched when onboard wrote them
  (pulse -> ESC speed table -> T = k_f w^2, quantised to the RCIO's 1 us), instead of
  HIL_ACTUATOR_CONTROLS; mocap and truth still go over the bus to ground and the logs.

Lockstep: the chips' "data ready" is the plant's sample of tick k; onboard's backend reads it once
(`before_read`), and the PWM latch is stamped with onboard's tick (`after_write`), so the plant's
actuator_delay wait works unchanged. Before t = 0 the vehicle is held still at its initial pose
and the chips sample the plant's IMU model (turn-on biases, noise) for the start-up gyro
calibration; then the fake RC arm switch goes to ARM and ground arms at its `arm_at`.

`DIR/summary.json` = sil's summary keys (pos_err_mean/std, psi_mean/std, rtf, deadline_miss_ratio,
loop_jitter_p99_us, link_dropped, failsafe_events, ...) + spi_transfers (at the fake chips),
pwm_writes (duty-cycle writes by the driver), pwm_latches, imu_active, imu_fallbacks, and the
calibrated vs true gyro bias; the MCAP log(s) as in SIL; DIR/pwm.npz the latched pulses.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from geol1.config import arg_number

DT = 1e-3
MAG_NED = np.array([2.0e-5, 0.0, 4.3e-5])  # T: a mid-latitude field for the magnetometer fake


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--fake-navio2", action="store_true",
                   help="run against register-level Navio2 fakes (the only HIL target here)")
    p.add_argument("--scenario", default="hover", help="scenario name or TOML file (default hover)")
    p.add_argument("--lockstep", action="store_true",
                   help="sim time, as fast as possible (always: the fakes live in this process)")
    p.add_argument("--duration", type=arg_number(what="a number of seconds"), default=None,
                   help="s of sim time (default: the scenario's)")
    p.add_argument("--out", default=None, help="output directory (default runs/hil-<scenario>-<time>)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--controller", choices=("l1", "pd", "pid"), default=None)
    p.add_argument("--link", default=None, help="ground<->onboard link profile (default: scenario's or ideal)")
    p.add_argument("--fail-imu", default="", metavar="CHIP:T",
                   help="inject a failure: e.g. mpu9250:5 (the chip stops answering at t = 5 s)")
    p.add_argument("--quiet", action="store_true", help="no progress lines (the summary is still printed)")


def _plant_node_class():
    from geol1.sim_plant.node import PlantNode

    class HilPlantNode(PlantNode):
        """PlantNode whose IMU goes into the fake chips and whose actuators come from the fake PWM."""

        def __init__(self, *a, fake: Any, escs: list, channels: tuple[int, ...], **kw) -> None:
            super().__init__(*a, **kw)
            self.fake = fake
            self.escs = escs
            self.channels = channels
            self.ready_t: float | None = None
            self._latched: dict[int, list[float]] = {}
            self.pulses_log: list[tuple[int, list[float]]] = []
            self.fail_at: tuple[Any, float] | None = None

        def _publish_tick(self) -> None:
            imus = self.plant.imu()  # taken first: the base class then finds none to publish
            super()._publish_tick()
            t = self.k * DT
            if self.fail_at is not None and t >= self.fail_at[1]:
                self.fail_at[0].fail = "deadff"
                self.fail_at = None
            if imus:
                s = imus[-1]
                B = self.plant.truth().R.T @ MAG_NED
                self.fake.set_imu(s.accel, s.gyro, s.temperature, B=B)
                self.ready_t = t

        def take_sample(self) -> float | None:
            """Onboard's data-ready: the time of the newest unread sample, once."""
            t, self.ready_t = self.ready_t, None
            return t

        def latch(self, tick: int) -> None:
            """The RCIO latches the duty cycles onboard just wrote (read back from the files)."""
            self._latched[tick] = [self.fake.sysfs.pwm_us(c) for c in self.channels]

        def _collect_actuators(self) -> None:
            Tm = self.vehicle.T_max
            for tick in sorted(self._latched):
                pulses = self._latched.pop(tick)
                self.pulses_log.append((tick, pulses))
                T = [self.escs[i].thrust(round(pulses[i])) for i in range(4)]  # 1 us resolution
                self._acts[tick] = np.clip(np.asarray(T) / Tm, 0.0, 1.0)

    return HilPlantNode


def run_hil(scenario: str, root: Path, *, controller: str | None = None, link: str | None = None,
            seed: int = 0, duration: float | None = None, out: Path | None = None,
            fail_imu: tuple[str, float] | None = None, progress: Any = None, log=print) -> dict:
    """Fly one scenario with the Navio2 drivers against the fakes under `root`; returns the
    per-process summaries like tools.sil.run_inproc, plus an "hil" entry."""
    from geol1.config import from_dict
    from geol1.ground.node import GroundNode
    from geol1.ground.node import config_from_dict as ground_cfg
    from geol1.onboard.hw.navio2 import Navio2Backend, Navio2Config
    from geol1.onboard.node import OnboardNode, link_factory
    from geol1.onboard.node import config_from_dict as onboard_cfg
    from geol1.protocols.bus import InProcNetwork
    from geol1.scenario import load_scenario
    from geol1.sim_plant.navio2_fakes import Esc, FakeNavio2
    from geol1.sim_plant.node import plant_from_scenario
    from geol1.onboard.node import PEER_BITS
    from geol1.tools import sil as silmod

    sc = load_scenario(scenario)
    v = sc.vehicle
    dur = sc.duration if duration is None else float(duration)
    raw = sc.section("onboard")
    nav = dict(raw.pop("navio2", None) or {})
    if controller:
        raw["controller"] = controller
    ocfg = onboard_cfg(raw)
    nav["sysfs_root"] = str(root)
    # no motor watchdog by default: lockstep runs on sim time and may stall freely in wall time
    nav.setdefault("watchdog_s", 0.0)
    ncfg = from_dict(Navio2Config, nav, "onboard.navio2")
    gcfg = ground_cfg(sc.section("ground"))
    prof, links = link_factory(link, sc, seed)
    meta = {"scenario": sc.name, "seed": str(seed), "controller": ocfg.controller, "link": prof.name,
            "bus": "inproc", "lockstep": "true", "hil": "fake-navio2"}
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
    net = InProcNetwork()
    # the SIL launcher's logging, whichever form it has: one flight.mcap recorded off the bus
    # (FlightLog) or one MCAP per process (Recorder)
    flog = None
    recs: dict[str, Any] = {n: None for n in ("plant", "onboard", "ground")}
    if out is not None and hasattr(silmod, "FlightLog"):
        flog = silmod.FlightLog(out / "flight.mcap", meta, lockstep=True)
        flog.attach(net.bus("quad0", "logger"))
    elif out is not None and hasattr(silmod, "Recorder"):
        recs = {n: silmod.Recorder(out, n, meta) for n in recs}

    # the board: chips + RCIO tree; the vehicle's ESCs share onboard's speed table (one physical ESC)
    mc = ncfg.motors
    fake = FakeNavio2.create(root, rc_us={ncfg.rc_arm_channel: 1000},
                             adc_mV={ncfg.battery_adc_channel: 1100})
    omega = mc.calib_omega or tuple(x * math.sqrt(v.T_max / v.k_f) for x in mc.calib_throttle)
    escs = [Esc(mc.min_us[i], mc.max_us[i], tuple(mc.calib_throttle), tuple(omega), v.k_f,
                start_us=0.5 * (mc.disarmed_us[i] + mc.min_us[i])) for i in range(4)]

    plant_sim = plant_from_scenario(sc, seed)
    plant = _plant_node_class()(net.bus("quad0", "plant"), plant_sim, v, lockstep=True, duration=dur,
                                recorder=recs["plant"], actuator_delay=1, truth_every=4,
                                fake=fake, escs=escs, channels=mc.channels)
    messages: list[str] = []

    def blog(msg: str) -> None:
        messages.append(msg)
        log(msg)

    pre = [0.0]  # pre-flight time (s): advanced by the backend's sleeps during start() only
    starting = [True]

    def pre_sleep(s: float) -> None:
        if starting[0]:
            pre[0] += max(float(s), 0.0)

    backend = Navio2Backend(ncfg, v, open_spi=lambda path, hz: fake.spi(path),
                            clock=lambda: plant.k * DT + pre[0], sleep=pre_sleep,
                            before_read=plant.take_sample, after_write=plant.latch, pace=False,
                            log=blog, pwm_poll=fake.sysfs.service)
    onboard = OnboardNode(net.bus("quad0", "onboard"), ocfg, v, lockstep=True, link=links,
                          recorder=recs["onboard"])
    onboard.backend = backend  # the Navio2 path instead of HIL_SENSOR / HIL_ACTUATOR_CONTROLS
    ground = GroundNode(net.bus("quad0", "ground"), gcfg, v, lockstep=True, duration=dur, link=links,
                        recorder=recs["ground"])
    onboard.peers = ground.peers = sum(PEER_BITS.values())  # in one process everyone is connected
    if fail_imu is not None:
        plant.fail_at = ({"mpu9250": fake.mpu, "lsm9ds1": fake.lsm}[fail_imu[0]], fail_imu[1])

    # pre-flight: held still at the initial pose; the chips sample at 1 kHz on the pre-flight
    # clock (a read sooner than 1 ms after the last sample sees the same registers), so an unpaced
    # calibration reads stuck frames here as it would on the board
    rng = np.random.default_rng(seed + 7919)
    imu_m = plant_sim.cfg.imu
    st = plant_sim.state

    last = [-1.0]

    def held() -> None:
        from geol1.frames import e3

        if pre[0] - last[0] < 0.5 * DT:
            return
        last[0] = pre[0]
        R = st.body.R
        gyro = imu_m.gyro.measure(np.zeros(3), st.imu.b_g + imu_m.gyro.bias, rng, DT)
        accel = imu_m.accel.measure(R.T @ (-imu_m.g * e3), st.imu.b_a + imu_m.accel.bias, rng, DT)
        fake.set_imu(accel, gyro, imu_m.temperature, B=R.T @ MAG_NED)

    for chip in (fake.mpu, fake.lsm):
        chip.on_sample = held
    backend.start()
    starting[0], pre[0] = False, 0.0  # from here on the backend's clock is the plant's
    for chip in (fake.mpu, fake.lsm):
        chip.on_sample = None
    gyro_bias_true = np.asarray(st.imu.b_g + imu_m.gyro.bias).tolist()
    fake.sysfs.set_rc(ncfg.rc_arm_channel, 2000)  # the pilot puts the arm switch to ARM

    n_end = plant.n_end
    t0 = time.perf_counter()
    next_p = 5.0
    try:
        while not (plant.done and onboard.k >= n_end):
            a = plant.pump()
            b = ground.pump()
            c = onboard.pump()
            if not (a or b or c):
                raise RuntimeError(f"HIL lockstep stalled at tick {plant.k} (onboard at {onboard.k})")
            if progress is not None and plant.k * DT >= next_p:
                progress(plant.k * DT, dur, time.perf_counter() - t0)
                next_p += 5.0
    finally:
        wall = time.perf_counter() - t0
        for r in recs.values():
            if r is not None:
                r.close()
        if flog is not None:
            flog.close()
        backend.close()
        pulses_after = [fake.sysfs.pwm_us(c) for c in mc.channels]
        fake.sysfs.close()
    bst = backend.status()
    res = {"plant": plant.summary(), "onboard": onboard.summary(), "ground": ground.summary(),
           "wall_time_s": wall, "sim_time_s": plant.k * DT, "link": prof.name, "bus": "inproc",
           "controller": ocfg.controller, "scenario": sc.name, "metrics_start": gcfg.metrics_start}
    res["rtf"] = res["sim_time_s"] / wall if wall > 0 else 0.0
    pl = np.array([p for _, p in plant.pulses_log]) if plant.pulses_log else np.zeros((0, 4))
    res["hil"] = {
        "mode": "fake-navio2",
        "spi_transfers": fake.spi_transfers,
        "spi_transfers_mpu9250": fake.mpu.transfers,
        "spi_transfers_lsm9ds1": fake.lsm.transfers + fake.mag.transfers,
        "pwm_writes": bst["pwm_writes"],
        "pwm_latches": len(plant.pulses_log),
        "pwm_us_mean": pl.mean(axis=0).tolist() if len(pl) else [],
        "pwm_after_close_us": pulses_after,
        "imu_active": bst["imu_active"],
        "imu_fallbacks": bst["imu_fallbacks"],
        "imu_failures": bst["imu_failures"],
        "imu_start_errors": bst["imu_start_errors"],
        "nonfinite_rejected": bst["nonfinite_rejected"],
        "rc_killed": bst["kill_seen"],  # latched: close() disarms, which clears the gate's kill
        "gyro_bias_calibrated": [d.gyro_bias.tolist() for d in backend.imu.devices],
        "gyro_bias_true": gyro_bias_true,
        "battery_V": bst["battery_V"],
        "backend_messages": messages[-20:],
    }
    if out is not None:
        for n in ("plant", "onboard", "ground"):
            (out / f"{n}.json").write_text(json.dumps(res[n], indent=1, default=str))
        np.savez_compressed(out / "pwm.npz", tick=np.array([k for k, _ in plant.pulses_log]), pulses_us=pl)
    return res


def run(args: argparse.Namespace) -> int:
    from geol1.config import ConfigError
    from geol1.tools.sil import summarize, table

    if not args.fake_navio2:
        print("geol1 hil: error: only --fake-navio2 is supported here; a real board runs onboard with the "
              "Navio2 backend (README, Hardware)", file=sys.stderr)
        return 1
    fail = None
    if args.fail_imu:
        chip, _, tt = args.fail_imu.partition(":")
        try:
            fail = (chip, float(tt))
        except ValueError:
            fail = None
        if chip not in ("mpu9250", "lsm9ds1") or fail is None:
            print(f"geol1 hil: error: --fail-imu expects mpu9250:T or lsm9ds1:T, got {args.fail_imu!r}",
                  file=sys.stderr)
            return 1
    out = Path(args.out) if args.out else Path("runs") / f"hil-{Path(args.scenario).stem}-{time.strftime('%Y%m%d-%H%M%S')}"
    say = (lambda *a: None) if args.quiet else (lambda *a: print(*a, flush=True))

    def progress(t: float, dur: float, wall: float) -> None:
        say(f"hil: t = {t:6.1f} / {dur:.0f} s  ({wall:.1f} s wall, RTF {t / max(wall, 1e-9):.2f})")

    shm = "/dev/shm" if Path("/dev/shm").is_dir() else None  # tmpfs: cheap writes, like sysfs
    try:
        with tempfile.TemporaryDirectory(prefix="geol1-navio2-", dir=shm) as root:
            say(f"hil: fake Navio2 (SPI chips + RCIO sysfs under {root})")
            res = run_hil(args.scenario, Path(root), controller=args.controller, link=args.link,
                          seed=args.seed, duration=args.duration, out=out, fail_imu=fail,
                          progress=progress, log=say)
    except (ConfigError, ValueError, OSError, RuntimeError) as exc:
        print(f"geol1 hil: error: {exc}", file=sys.stderr)  # (one line, as every geol1 command)
        return 1
    s = summarize(res, out, True)
    s.update(res["hil"])
    (out / "summary.json").write_text(json.dumps(s, indent=1, default=str))
    print(table(s).replace("geol1 sil", "geol1 hil --fake-navio2", 1))  # (--quiet: progress only, as sil)
    h = res["hil"]
    print(f"  drivers: {h['spi_transfers']} SPI transfers at the fake chips, {h['pwm_writes']} PWM "
          f"duty writes; IMU {h['imu_active']} (fallbacks {h['imu_fallbacks']}); "
          f"after close PWM {h['pwm_after_close_us']} us")
    print(f"hil: logs and summary in {out}/")
    ok = math.isfinite(s.get("pos_err_mean", float("nan")))
    return 0 if ok else 1
