"""`geol1 plant`: the simulated vehicle as a process (it owns simulation time).

Every tick k (T = 1 ms, t = k T) the plant publishes, in this order:
    ATT_POS_MOCAP          k % 4 == 0 (250 Hz), the newest mocap frame released by then (the sensor
                           model's latency and noise); a fixed schedule: when no new frame was
                           released (dropout) the last one is repeated with its old time_usec,
                           which receivers treat as "no new data"; at k = 0, before the first
                           release, the noiseless initial pose (time_usec 0);
    LOCAL_POSITION_NED +   k % truth_every == 0: ground truth (x, v; R, Omega) for logs, metrics,
    HIL_STATE_QUATERNION   dashboards and `--truth-attitude`; never used by the control loop;
    HIL_SENSOR             the IMU sample at t (time_usec = k * 1000: the tick);
    GEOL1_PLANT_TRUTH      k % 10 == 0: the moment disturbance theta_e (and theta_t) the L1
                           estimates, for logs and the dashboard (sim only; after HIL_SENSOR);
then applies the onboard's HIL_ACTUATOR_CONTROLS through the rotor model and advances one tick.

Lockstep: before advancing from k to k + 1 the plant waits for the onboard's actuator frame of
tick k - d (d = `actuator_delay` ticks, default 1). d = 1 models the 1 ms compute + ESC-update
latency of a real 1 kHz loop (the command computed from IMU sample k acts from t_{k+1}) and lets
the plant integrate tick k while the onboard computes tick k: the two processes overlap, so a
lockstep tick costs about half a transport round trip plus the larger of the two compute times
instead of a full round trip plus both (`# not in paper`; d = 0 is the strict alternative).
Real time: a wall-clock loop at 1 kHz that applies the newest actuator frame each tick and
counts deadline misses and jitter.

Messages carry the plant's sim time as publish time (attachment), so a receiver knows the tick
of every frame. Frames and units: NED/FRD (MAVLink's), SI; HIL_ACTUATOR_CONTROLS controls[0..3]
are rotor thrust fractions of T_max (geol1.vehicle.thrust_to_command).

Cost: the per-tick path builds no numpy arrays: it reads the samples and the truth through the
plant's float interface (`imu_entries`, `mocap_entries`, `truth_entries`; commands through
`apply_fractions`) when the plant has one (SimPlant), else through the `Plant` protocol; both give
the same frames (a test).
"""

from __future__ import annotations

import argparse
import os
import time
from math import isfinite
from typing import Any

import numpy as np
from geol1.protocols.keys import HB_BOUND, LOCKSTEP_BIT, PEER_BITS, mode_clash

from geol1.config import arg_number, require
from geol1.so3 import quat_from_entries
from geol1.vehicle import Vehicle

from .rotor import RotorCommand

DT = 1e-3
IMU_RATE = 1.0 / DT  # Hz: one IMU sample per tick
MOCAP_EVERY = 4
# HEARTBEAT type and autopilot: MAV_TYPE_GENERIC, MAV_AUTOPILOT_INVALID (a simulator component, not a
# flight controller: it said MAV_TYPE_HEXAROTOR 13 on the quadrotor's sysid, QA)
_HB_PLANT = (0, 8)
THETA_EVERY = 10  # ticks between GEOL1_PLANT_TRUTH frames (100 Hz, the onboard's L1 telemetry rate)
_ZERO21 = [0.0] * 21


def _i16(a: float) -> int:
    return int(max(-32767, min(32767, round(a))))


def _clip01(u: float) -> float:
    """np.clip(u, 0, 1) for one finite float."""
    return 0.0 if u < 0.0 else (1.0 if u > 1.0 else u)


class PlantNode:
    """The plant shell: a `Plant` (SimPlant by default), its publications, and the lockstep wait.

    `pump()` does one step of work and returns whether it did: publish tick k's frames, or (once
    the actuator frame it needs is here) apply it and advance to k + 1. It never blocks."""

    def __init__(self, bus: Any, plant: Any, vehicle: Vehicle, *, lockstep: bool, duration: float,
                 recorder: Any = None, actuator_delay: int = 1, truth_every: int = 4, codec: Any = None) -> None:
        from geol1.protocols import mavlink_geol1 as dialect
        from geol1.protocols.bus import Node
        from geol1.protocols.codec import Codec

        self.bus = bus
        self.node = Node(bus, codec or Codec(system_id=1, component_id=200))
        self.plant = plant
        self.vehicle = vehicle
        self.lockstep = lockstep
        self.rec = recorder
        self.d = int(actuator_delay)
        if self.d < 0:
            raise ValueError(f"actuator_delay must be >= 0 ticks, got {actuator_delay}")
        rate = getattr(getattr(plant, "cfg", None), "imu_rate", IMU_RATE)
        require(abs(rate - IMU_RATE) < 1e-9, "plant.imu_rate",
                f"a plant process samples its IMU at {IMU_RATE:g} Hz, one HIL_SENSOR per 1 ms tick: the "
                f"onboard's loop runs on each sample (its laws are discretised at 1 ms; QA: 500 Hz stalled "
                f"the lockstep), got {rate:g}")
        self.truth_every = int(truth_every)
        self.n_end = int(round(duration / DT))
        self.M = dialect
        self.act_sub = self.node.subscribe("HIL_ACTUATOR_CONTROLS", "onboard", latest=not lockstep)
        self.hb_sub = self.node.subscribe("HEARTBEAT", "*", latest=False, bound=HB_BOUND)
        self.k = 0
        self.sent = False
        self.done = False
        self.peers: dict[str, int] = {}
        self.clash: str | None = None  # a peer runs the other time mode (keys.mode_clash)
        self._mode_bit = LOCKSTEP_BIT if lockstep else 0
        self._acts: dict[int, tuple] = {}
        self._entries = all(hasattr(plant, n) for n in ("imu_entries", "mocap_entries", "truth_entries",
                                                         "theta_entries"))
        self._apply_fractions = getattr(plant, "apply_fractions", None)
        self._keys = {n: bus.key(n) for n in ("ATT_POS_MOCAP", "LOCAL_POSITION_NED", "HIL_STATE_QUATERNION",
                                               "HIL_SENSOR", "HEARTBEAT", "GEOL1_LOOP_TIMING", "GEOL1_PLANT_TRUTH")}
        self.n_act = 0
        self.t_wall0: float | None = None
        self.t_wall1: float | None = None
        self.misses = 0
        self.slips: list[tuple[float, float]] = []  # real time: (sim t s, wall s given up) per re-anchoring
        self.periods: list[float] = []
        self.exec_s: list[float] = []
        self.bad_actuators = 0
        x, _, _, R, _ = self._truth()
        self._mocap_last = (0, list(quat_from_entries(*R)), x[0], x[1], x[2])  # (time_usec, q, x) floats

    # --- publications ---
    def _pub(self, name: str, msg: Any, t: float) -> None:
        self._send(name, self.node.codec.encode(msg), t)

    def _pub_fields(self, name: str, cls: type, t: float, *values: Any) -> None:
        """`_pub(name, cls(*values), t)` without the message object (Codec.encode_fields)."""
        self._send(name, self.node.codec.encode_fields(cls, *values), t)

    def _send(self, name: str, frame: bytes, t: float) -> None:
        key = self._keys[name]
        self.bus.publish(key, frame, t)
        if self.rec is not None:
            ns = int(round(t * 1e9))
            self.rec.record(key, frame, ns if self.lockstep else None, ns)

    def _samples(self) -> tuple[list, list]:
        """(mocap frames, IMU samples) since the last call as flat float tuples: the plant's float
        interface when it has one (SimPlant), else its `Plant` methods."""
        p = self.plant
        if self._entries:
            return p.mocap_entries(), p.imu_entries()
        moc = [(s.t, *map(float, s.x), *map(float, s.q)) for s in p.mocap()]
        imu = [(s.t, *map(float, s.gyro), *map(float, s.accel), float(s.temperature)) for s in p.imu()]
        return moc, imu

    def _truth(self) -> tuple:
        """(x, v, a, R 9 entries row-major, Omega) float tuples."""
        if self._entries:
            return self.plant.truth_entries()
        tr = self.plant.truth()
        return (tuple(map(float, tr.x)), tuple(map(float, tr.v)), tuple(map(float, tr.a)),
                tuple(map(float, np.ravel(tr.R))), tuple(map(float, tr.Omega)))

    def _theta(self) -> tuple:
        """(theta_t, theta_e) float tuples, N m body."""
        if self._entries:
            return self.plant.theta_entries()
        tr = self.plant.truth()
        return tuple(map(float, tr.theta_t)), tuple(map(float, tr.theta_e))

    def _publish_tick(self) -> None:
        k, t, M = self.k, self.k * DT, self.M
        moc, imus = self._samples()
        if imus:  # first: the onboard's tick waits for it (lockstep: the critical path)
            s = imus[-1]
            self._pub_fields("HIL_SENSOR", M.MAVLink_hil_sensor_message, t,
                             k * 1000, s[4], s[5], s[6], s[1], s[2], s[3], 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, float(s[7]),
                             0x3F, 0)
        if moc:
            e = moc[-1]
            self._mocap_last = (int(round(e[0] * 1e6)), list(e[4:8]), e[1], e[2], e[3])
        if k % MOCAP_EVERY == 0:
            us, q, x0, x1, x2 = self._mocap_last
            self._pub_fields("ATT_POS_MOCAP", M.MAVLink_att_pos_mocap_message, t, us, q, x0, x1, x2, _ZERO21)
        if k % self.truth_every == 0:
            x, v, a, R, Om = self._truth()
            self._pub_fields("LOCAL_POSITION_NED", M.MAVLink_local_position_ned_message, t,
                             k, x[0], x[1], x[2], v[0], v[1], v[2])
            self._pub_fields("HIL_STATE_QUATERNION", M.MAVLink_hil_state_quaternion_message, t,
                             k * 1000, quat_from_entries(*R), Om[0], Om[1], Om[2], 0, 0,
                             int(round(-x[2] * 1000)), _i16(v[0] * 100), _i16(v[1] * 100), _i16(v[2] * 100), 0, 0,
                             _i16(a[0] / 9.81e-3), _i16(a[1] / 9.81e-3), _i16(a[2] / 9.81e-3))
        if k % THETA_EVERY == 0:  # the disturbance the L1 estimates (the dashboard's theta vs theta_hat)
            th, te = self._theta()
            self._pub_fields("GEOL1_PLANT_TRUTH", M.MAVLink_geol1_plant_truth_message, t, k * 1000, te, th)
        if k % 1000 == 0:
            while self.hb_sub.poll() is not None:  # the peers' (in flight: read only to keep the queue short)
                pass
            self._pub("HEARTBEAT", M.MAVLink_heartbeat_message(*_HB_PLANT, 0, self._mode_bit, 4, 3), t)
            if k > 0 and self.periods:  # real time: the 1 kHz loop's timing over the last second
                e = np.asarray(self.exec_s[-1000:] or [0.0]) * 1e6
                pp = np.asarray(self.periods[-1000:]) * 1e6
                self._pub("GEOL1_LOOP_TIMING", M.MAVLink_geol1_loop_timing_message(
                    k * 1000, b"plant", 1000.0, k, self.misses, float(np.percentile(pp, 50)),
                    float(np.percentile(pp, 99)), float(np.percentile(e, 50)), float(np.percentile(e, 99)),
                    float(e.max())), t)

    def _collect_actuators(self) -> None:
        Act = self.M.MAVLink_hil_actuator_controls_message
        while (v := self.act_sub.poll_values(Act)) is not None:  # (time_usec, controls, mode, flags)
            c = v[1]
            u0, u1, u2, u3 = float(c[0]), float(c[1]), float(c[2]), float(c[3])
            if not (isfinite(u0) and isfinite(u1) and isfinite(u2) and isfinite(u3)):
                self.bad_actuators += 1
                continue
            self._acts[int(round(v[0] / 1000))] = (_clip01(u0), _clip01(u1), _clip01(u2), _clip01(u3))

    def _apply(self, u: tuple) -> None:
        if self._apply_fractions is not None:  # the float interface (SimPlant)
            self._apply_fractions(u)
        else:
            self.plant.apply(RotorCommand(u))
        self.n_act += 1

    def pump(self) -> bool:
        """Lockstep step: publish tick k, then advance once the actuator of tick k - d is here."""
        if self.done:
            return False
        if self.t_wall0 is None:
            self.t_wall0 = time.perf_counter()
        if not self.sent:
            self._publish_tick()
            self.sent = True
            if self.k >= self.n_end:
                self.done = True
                self.t_wall1 = time.perf_counter()
            return True
        need = self.k - self.d
        if need >= 0:
            self._collect_actuators()
            u = self._acts.pop(need, None)
            if u is None:
                return False
            for kk in [kk for kk in self._acts if kk < need]:
                del self._acts[kk]
            self._apply(u)
        self.plant.advance(DT)
        self.k += 1
        self.sent = False
        return True

    def realtime_tick(self) -> None:
        """Real time: apply the newest actuator frame, advance, publish the new tick."""
        self._collect_actuators()
        if self._acts:
            newest = max(self._acts)
            self._apply(self._acts[newest])
            self._acts.clear()
        if self.k > 0 or self.sent:
            self.plant.advance(DT)
            self.k += 1
        self._publish_tick()
        self.sent = True
        if self.k >= self.n_end:
            self.done = True

    # --- start-up: who has heard from whom (HEARTBEAT.custom_mode bits) ---
    def startup_heartbeat(self) -> None:
        while (m := self.hb_sub.poll()) is not None:
            who = self.hb_sub.last.key.split("/")[2]
            self.peers[who] = int(m.custom_mode)
            self.clash = self.clash or mode_clash(who, int(m.custom_mode), self.lockstep)
        bits = sum(PEER_BITS[p] for p in self.peers if p in PEER_BITS)
        frame = self.node.codec.encode(self.M.MAVLink_heartbeat_message(*_HB_PLANT, 0, bits | self._mode_bit, 3, 3))
        self.bus.publish(self._keys["HEARTBEAT"], frame, -1.0)  # negative: before the run (not flight data)

    def waiting_for(self, need_ground: bool = True) -> list[str]:
        """What tick 0 still waits for (empty: start). Every peer must have heard the others
        (HEARTBEAT bits; a peer sets the bit of a process it sends control frames to only once
        zenoh matches those publishers with that process's subscribers) and this plant's own
        control publishers must be matched: HIL_SENSOR (the onboard), ATT_POS_MOCAP (the
        ground), the truth when it is published every tick (`truth_every` 1: a --truth-attitude
        onboard waits for it). A frame sent before its subscriber is routed here would be lost,
        and the lockstep with it."""
        out = []
        ob = self.peers.get("onboard", -1)
        if ob < 0:
            out.append("the onboard's heartbeat")
        elif not ob & PEER_BITS["plant"]:
            out.append("the onboard to hear this plant (and route its actuator frames here)")
        if not self.bus.matched(self._keys["HIL_SENSOR"]):
            out.append("a HIL_SENSOR subscriber (the onboard)")
        if self.truth_every == 1 and not self.bus.matched(self._keys["HIL_STATE_QUATERNION"]):
            out.append("a HIL_STATE_QUATERNION subscriber (a --truth-attitude onboard)")
        if not need_ground:
            return out
        gr = self.peers.get("ground", -1)
        if gr < 0:
            out.append("the ground's heartbeat")
        elif not gr & PEER_BITS["onboard"]:
            out.append("the ground to hear the onboard (and route its setpoints there)")
        if ob >= 0 and not ob & PEER_BITS["ground"]:
            out.append("the onboard to hear the ground")
        if not self.bus.matched(self._keys["ATT_POS_MOCAP"]):
            out.append("an ATT_POS_MOCAP subscriber (the ground)")
        return out

    def peers_ready(self, need_ground: bool = True) -> bool:
        """May tick 0 start? (`waiting_for` is empty.)"""
        return not self.waiting_for(need_ground)

    def summary(self) -> dict:
        wall = (self.t_wall1 or time.perf_counter()) - (self.t_wall0 or time.perf_counter())
        sim = self.k * DT
        out = {"ticks": self.k, "sim_time_s": sim, "wall_time_s": wall, "rtf": sim / wall if wall > 0 else 0.0,
               "actuator_frames": self.n_act, "bad_actuator_frames": self.bad_actuators,
               "actuator_rx": self.act_sub.stats.as_dict(),
               "slips": len(self.slips), "slipped_s": sum(d for _, d in self.slips)}
        if self.periods:
            p = np.asarray(self.periods) * 1e6
            e = np.asarray(self.exec_s) * 1e6
            out.update(deadline_misses=self.misses, deadline_miss_ratio=self.misses / len(p),
                       jitter_p99_us=float(np.percentile(np.abs(p - 1e3), 99)),
                       period_p50_us=float(np.percentile(p, 50)), exec_p99_us=float(np.percentile(e, 99)))
        return out


SLIP_S = 0.05  # s: a real-time plant further behind than this re-anchors its clock (PlantNode.slips)


def plant_from_scenario(sc: Any, seed: int) -> Any:
    from geol1.sim_plant.plant import PlantConfig, SimPlant

    cfg = PlantConfig.from_dict(sc.section("plant"), "plant")
    return SimPlant(sc.vehicle, cfg, seed=seed)


# --- CLI -----------------------------------------------------------------------------------------


def add_arguments(p: argparse.ArgumentParser) -> None:
    from geol1.protocols.shell import add_process_arguments

    add_process_arguments(p, lockstep_help="wait for the onboard's actuators every tick",
                          link_help="(accepted for symmetry; the plant's links are wired)")
    p.add_argument("--actuator-delay", type=int, default=1, help="ticks between IMU sample and its command (1)")
    p.add_argument("--truth-every", type=arg_number(int, minimum=1, allow_min=True, what="an integer"), default=4,
                   help="ticks between truth frames (4 = 250 Hz)")
    p.add_argument("--no-ground", action="store_true", help="start without waiting for a ground process")
    p.add_argument("--progress", action="store_true", help="print sim time every 5 s of sim time")


def run(args: argparse.Namespace) -> int:
    import sys

    from geol1.protocols.shell import close_process, end_code, open_process, refuse_time_mode_clash, watch_peer

    from geol1.scenario import load_scenario

    sc = load_scenario(args.scenario)
    duration = sc.duration if args.duration is None else args.duration
    plant = plant_from_scenario(sc, args.seed)
    bus, rec, stop, out = open_process(args, "plant", sc.name)
    node = PlantNode(bus, plant, sc.vehicle, lockstep=args.lockstep, duration=duration, recorder=rec,
                     actuator_delay=args.actuator_delay, truth_every=args.truth_every)
    try:
        last = 0.0
        t_wait0 = next_note = time.monotonic()
        while not stop.is_set() and (missing := node.waiting_for(not args.no_ground)):
            now = time.monotonic()
            if now - last > 0.02:
                node.startup_heartbeat()
                last = now
                if node.clash:  # a peer in the other time mode
                    return refuse_time_mode_clash("plant", node)
            if now - next_note >= 5.0:  # a peer on another machine may not be reachable: say what is missing
                next_note = now
                print(f"plant: waiting {now - t_wait0:.0f} s for: " + "; ".join(missing), flush=True)
            time.sleep(1e-3)
        print("plant: stopped before tick 0" if stop.is_set() else "plant: peers ready, starting", flush=True)
        next_progress = 5.0
        onboard_alive = watch_peer(bus, "onboard")  # lockstep: no onboard, no actuator frames, no clock
        onboard_said = False
        if args.lockstep:
            # waiting for the onboard's actuator frame: poll and yield the core at every miss
            # (sched_yield). The frame is a transport round trip away, and what must run to
            # deliver it (zenoh's receive thread, the onboard) needs this core on a 2-core
            # machine: yielding beat spinning (RTF 2.0 -> 2.8 here), napping in time.sleep and
            # parking in zenoh's blocking recv (a wake-up per frame: 2.2) (tools/sil.py pins
            # plant and onboard to different CPUs, which adds to it)
            wall_next = time.monotonic() + 1.0
            while not stop.is_set() and not node.done:
                if not node.pump():
                    if not onboard_alive():  # (it waited for ever, silently, at full CPU)
                        break
                    os.sched_yield()
                if args.progress and node.k * DT >= next_progress:
                    print(f"plant: t = {node.k * DT:.1f} s", flush=True)
                    next_progress += 5.0
                elif args.progress and node.k % 1000 == 0 and time.monotonic() > wall_next:
                    # also once per wall second: the launcher's stall watch reads these lines
                    print(f"plant: t = {node.k * DT:.1f} s", flush=True)
                    wall_next = time.monotonic() + 1.0
        else:
            t0 = time.perf_counter()
            node.t_wall0 = t0
            last_start = None
            while not stop.is_set() and not node.done:
                deadline = t0 + node.k * DT if node.sent else t0
                if node.sent:
                    deadline = t0 + (node.k + 1) * DT
                while (now := time.perf_counter()) < deadline - 2e-4:
                    time.sleep(1e-4)
                while (now := time.perf_counter()) < deadline:
                    pass
                if now - deadline > SLIP_S:  # stalled (SIGSTOP, a host hiccup): real time resumes from
                    # now instead of racing through the backlog (sim time then ran ahead of the wall
                    # clock and the others' setpoints fell behind: a false setpoint-loss failsafe)
                    node.slips.append((node.k * DT, now - deadline))
                    print(f"plant: {now - deadline:.3f} s behind real time at t = {node.k * DT:.3f} s: "
                          f"resuming from now (not catching up)", flush=True)
                    node.misses += 1
                    t0 += now - deadline
                    deadline = now
                if last_start is not None:
                    per = now - last_start
                    node.periods.append(per)
                    if now - deadline > DT:
                        node.misses += 1
                last_start = now
                node.realtime_tick()
                node.exec_s.append(time.perf_counter() - now)
                if not onboard_said and node.k % 100 == 0 and not onboard_alive():
                    onboard_said = True  # real time: the physics go on (a vehicle without its controller)
                    print(f"plant: the onboard went away at t = {node.k * DT:.3f} s; the vehicle flies on "
                          f"without a controller", file=sys.stderr, flush=True)
                if args.progress and node.k * DT >= next_progress:
                    print(f"plant: t = {node.k * DT:.0f} s", flush=True)
                    next_progress += 5.0
            node.t_wall1 = time.perf_counter()
    except Exception as exc:  # report and exit non-zero: the launcher stops the others
        print(f"plant: error: {type(exc).__name__}: {exc}", file=sys.stderr, flush=True)
        raise
    finally:
        close_process(bus, rec, out, "plant", node.summary())
    return end_code("plant", stop.is_set(), node.done, node.k * DT, duration, peer="onboard")
