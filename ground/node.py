"""`geol1 ground`: the ground computer's 125 Hz position process (paper Sec. VI: position control on
the ground laptop, mocap at 250 Hz, setpoints to the vehicle over WiFi at 125 Hz).

On every mocap frame (ATT_POS_MOCAP from the plant or a real mocap bridge, 250 Hz): the velocity
filter (ground.velocity_filter, a constant-velocity Kalman filter on the capture timestamps).
On every second one (every `period` = 8 ticks of 1 ms): the position law + position L1
(ground.position.position_step, eq:thrust_vector) at the trajectory's reference, with the mocap
latency compensated by extrapolating the filter to the tick's time, then, to the onboard, in this
order (the onboard's lockstep bookkeeping relies on the setpoint being last):

    COMMAND_LONG            arm at `arm_at` s (and land at `land_at`), only when due
    ATT_POS_MOCAP           the newest mocap pose, forwarded for the onboard's yaw correction
    GEOL1_THRUST_SETPOINT   F (eq:thrust_vector), psi, Omega_d, dOmega_d feed-forward, q_d

plus POSITION_TARGET_LOCAL_NED (x_d, v_d, a_d) and LOCAL_POSITION_NED (the filter's estimate)
for logs and dashboards. Onboard-bound frames carry consecutive MAVLink sequence numbers of
their own codec (see onboard.node.ArrivalTracker). If the onboard's liveliness token disappears
the ground stops sending setpoints, reports it (STATUSTEXT + event) and resumes when it is back.

Cost: the tick runs on the float twins (ground.position_fast.step, velocity_filter's
filter_step_fast / filter_predict_fast, the trajectories' ref_entries), each tested equal to its
readable function; ~40 us per 125 Hz tick here instead of ~300 us.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass, field
from math import isfinite
from typing import Any

import numpy as np
from geol1.protocols.freshness import RESYNC, STALE, NewestGate
from geol1.protocols.keys import HB_BOUND, LOCKSTEP_BIT, PEER_BITS, mode_clash
from geol1.protocols.statustext import Joiner

from geol1.config import from_dict, positive, require
from geol1.so3 import quat_from_entries
from geol1.vehicle import Vehicle

DT = 1e-3
MOCAP_EVERY = 4  # ticks between the plant's mocap frames (250 Hz), which drive the ground's ticks
_TO_ONBOARD = ("COMMAND_LONG", "ATT_POS_MOCAP", "GEOL1_THRUST_SETPOINT")  # the onboard subscribes to these
MAV_CMD_COMPONENT_ARM_DISARM = 400
MAV_CMD_NAV_LAND = 21
_ZERO21 = [0.0] * 21


def _clip4(a: float) -> float:
    """The setpoint's dOmega_d bound (+-1e4 rad/s^2, as np.clip)."""
    return -1e4 if a < -1e4 else (1e4 if a > 1e4 else a)


@dataclass(frozen=True)
class GroundConfig:
    """The `[ground]` section: trajectory table (ground.trajectories), position gains
    (ground.position.PositionGains), velocity_filter (ground.velocity_filter.FilterConfig),
    period ticks (8 = 125 Hz), arm_at s (< 0: never, a GCS arms), land_at s (< 0: never; else after arm_at),
    latency_compensation (extrapolate mocap to the tick time), forward_mocap (for onboard yaw),
    onboard_silent_after s: no onboard HEARTBEAT (1 Hz) for this long is reported (event + a
    STATUSTEXT) and its return too; setpoints go on (`# not in paper`: zenoh's liveliness token,
    which stops them, outlives a hung onboard loop whose session threads still run, and a
    stopped process until the session's lease expires, 10 s by default)."""

    trajectory: dict = field(default_factory=lambda: {"kind": "hover"})
    position: dict = field(default_factory=dict)
    velocity_filter: dict = field(default_factory=dict)
    period: int = 8
    arm_at: float = 0.0
    land_at: float = -1.0
    latency_compensation: bool = True
    forward_mocap: bool = True
    metrics_start: float = 0.0
    onboard_silent_after: float = 3.0

    def __post_init__(self) -> None:
        require(isinstance(self.period, int) and 4 <= self.period <= 100 and self.period % MOCAP_EVERY == 0,
                "period", f"must be a multiple of {MOCAP_EVERY} ticks of 1 ms in [4, 100] (the 250 Hz mocap "
                f"frames drive the ground's ticks), got {self.period!r}")
        positive(self.metrics_start, "metrics_start", allow_zero=True)
        positive(self.onboard_silent_after, "onboard_silent_after")
        if self.land_at >= 0:  # a land command needs a vehicle in flight: after the arm and its take-off
            require(self.arm_at < 0 or self.land_at > self.arm_at, "land_at",
                    f"must be < 0 (never) or after arm_at ({self.arm_at} s): a land sent with the arm is "
                    f"denied by the disarmed onboard, got {self.land_at}")


def config_from_dict(d: dict | None, where: str = "ground") -> GroundConfig:
    return from_dict(GroundConfig, dict(d or {}), where)


class GroundNode:
    """The ground shell: mocap in, setpoints out; `pump()` handles one mocap frame, never blocks."""

    def __init__(self, bus: Any, cfg: GroundConfig, vehicle: Vehicle, *, lockstep: bool, duration: float,
                 link: Any = None, recorder: Any = None, key: Any = None) -> None:
        """`key`: a codec.SigningKey (`--key`): the onboard-bound commands and setpoints are signed."""
        from geol1.ground import position as pos
        from geol1.ground import position_fast as pf
        from geol1.ground import velocity_filter as vf
        from geol1.ground.trajectories import trajectory_from_dict
        from geol1.protocols import mavlink_geol1 as dialect
        from geol1.protocols.bus import Node
        from geol1.protocols.codec import Codec

        self.bus = bus
        self.cfg = cfg
        self.vehicle = vehicle
        self.lockstep = lockstep
        self.rec = recorder
        self.t_now = 0.0
        self.M = dialect
        self.pos, self.vf, self.pf = pos, vf, pf
        self.traj = trajectory_from_dict(cfg.trajectory, "ground.trajectory")
        self.gains = pos.gains_from_dict(cfg.position, "ground.position")
        self.pc = pf.compile_gains(self.gains, vehicle, cfg.period * DT)
        self.fcfg = vf.config_from_dict(cfg.velocity_filter, "ground.velocity_filter")
        self.node = Node(bus, Codec(system_id=255, component_id=191))  # telemetry, start-up
        # onboard-bound, numbered frames; with a signing key (`--key`) its commands and setpoints are signed
        self.ctl_codec = Codec(system_id=255, component_id=190, key=key)
        self.seq = 0
        self.n_end = int(round(duration / DT))
        self.mocap_sub = self.node.subscribe("ATT_POS_MOCAP", "plant", latest=not lockstep)
        # a real vehicle's onboard runs on its own clock: its TIMESYNC requests are answered with
        # this process's time (the mocap stream's), so it can read our stamps (protocols.timesync)
        self.ts_sub = self.node.subscribe("TIMESYNC", "onboard", latest=False, bound=HB_BOUND)
        self.timesync_replies = 0
        self._t_now_mono: float | None = None  # time.monotonic() when t_now was last set
        self.hb_sub = self.node.subscribe("HEARTBEAT", "*", latest=False, bound=HB_BOUND)
        self.links: list[Any] = []
        self.rx_subs = []
        for name in ("STATUSTEXT", "COMMAND_ACK"):
            lk = link(f"onboard->ground/{name}") if link is not None else None
            if lk is not None:
                self.links.append(lk)
            s = self.node.subscribe(name, "onboard", latest=False, link=lk)
            if lockstep:
                s.sub.clock = self._sim_clock
            self.rx_subs.append(s)
        self.fs = vf.entries_from(vf.filter_init())
        self.ps: Any = None
        self.sp_seq = 0
        self.armed_sent = False
        self.land_sent = False
        self.onboard_alive = True
        self.onboard_seen = False
        self.onboard_hb_t: float | None = None  # ground time (s) of the onboard's last HEARTBEAT
        self.onboard_silent = False
        self.events: list[str] = []
        self.say: Any = None  # the process shell's stderr printer: events said as they happen (QA: silent)
        self.onboard_msgs: list[str] = []
        self.peers = 0
        self.clash: str | None = None  # a peer runs the other time mode (keys.mode_clash)
        self.j = -1
        self.t_now = 0.0
        self.done = False
        self.last_mocap: tuple[int, list, tuple] | None = None  # (time_usec, q, x) floats
        self.mocap_gate = NewestGate()  # newest mocap frame by its time (protocols.freshness)
        self.text_joiner = Joiner()  # the onboard's chunked STATUSTEXT
        self.exec_s: list[float] = []
        self.keys = {n: bus.key(n) for n in ("COMMAND_LONG", "ATT_POS_MOCAP", "GEOL1_THRUST_SETPOINT",
                                              "POSITION_TARGET_LOCAL_NED", "LOCAL_POSITION_NED",
                                              "STATUSTEXT", "HEARTBEAT", "TIMESYNC")}
        bus.watch_alive(f"geol1/{bus.vehicle}/onboard/alive", self._on_alive)

    def _event(self, text: str) -> None:
        self.events.append(text)
        if self.say is not None:
            self.say(f"ground: {text}")

    def _sim_clock(self) -> float:
        return self.t_now

    def _on_alive(self, key: str, alive: bool) -> None:
        if alive:
            if self.onboard_seen and not self.onboard_alive:
                self._event(f"{self.t_now:.3f} onboard back: resuming setpoints")
            self.onboard_seen = True
            self.onboard_alive = True
        elif self.onboard_seen and self.onboard_alive:
            if self.done or self.t_now >= (self.n_end - self.cfg.period) * DT:
                return  # the onboard finished its run first: a normal shutdown
            self.onboard_alive = False
            self._event(f"{self.t_now:.3f} onboard liveliness lost: setpoints stopped")
            try:
                self._pub_tel(self.M.MAVLink_statustext_message(2, b"ground: onboard lost, setpoints stopped", 0, 0),
                              self.t_now)
            except Exception:
                pass

    # --- publishing ---
    def _pub_ctl(self, msg: Any, t: float) -> None:
        self._ctl(msg.msgname, lambda: self.ctl_codec.encode(msg), t)

    def _pub_ctl_fields(self, cls: type, t: float, *values: Any) -> None:
        """`_pub_ctl(cls(*values), t)` without the message object (Codec.encode_fields)."""
        self._ctl(cls.msgname, lambda: self.ctl_codec.encode_fields(cls, *values), t)

    def _ctl(self, name: str, encode: Any, t: float) -> None:
        # consecutive header sequence numbers on the onboard-bound stream (pymavlink's counter;
        # the codec packs without advancing it): the onboard's ArrivalTracker counts on them
        self.ctl_codec._mav.seq = self.seq
        frame = encode()
        self.seq = (self.seq + 1) % 256
        key = self.keys[name]
        self.bus.publish(key, frame, t if self.lockstep else None)
        self._record(key, frame, t)

    def _pub_tel(self, msg: Any, t: float) -> None:
        self._tel(msg.msgname, self.node.codec.encode(msg), t)

    def _pub_tel_fields(self, cls: type, t: float, *values: Any) -> None:
        self._tel(cls.msgname, self.node.codec.encode_fields(cls, *values), t)

    def _tel(self, name: str, frame: bytes, t: float) -> None:
        key = self.keys[name]
        self.bus.publish(key, frame, t if self.lockstep else None)
        self._record(key, frame, t)

    def _record(self, key: str, frame: bytes, t: float) -> None:
        if self.rec is not None:
            ns = int(round(t * 1e9))
            self.rec.record(key, frame, ns if self.lockstep else None, ns)

    def startup_heartbeat(self) -> None:
        while (m := self.hb_sub.poll()) is not None:
            who = self.hb_sub.last.key.split("/")[2]
            bit = PEER_BITS.get(who, 0)
            if who != "ground":
                self.clash = self.clash or mode_clash(who, int(m.custom_mode), self.lockstep)
            # the onboard's bit only once zenoh routes the onboard-bound frames to a subscriber
            # (sim_plant.node.PlantNode.peers_ready: no arm command or setpoint lost at the start)
            if bit != PEER_BITS["onboard"] or all(self.bus.matched(self.keys[n]) for n in _TO_ONBOARD):
                self.peers |= bit
        frame = self.node.codec.encode(self.M.MAVLink_heartbeat_message(
            6, 8, 0, self.peers | (LOCKSTEP_BIT if self.lockstep else 0), 3, 3))
        self.bus.publish(self.keys["HEARTBEAT"], frame, -1.0)  # negative: before the run (not flight data)

    def _watch_heartbeats(self) -> None:
        """The onboard's 1 Hz HEARTBEAT: its silence for `onboard_silent_after` s, and its return,
        become events and STATUSTEXTs (GroundConfig)."""
        while (self.hb_sub.poll()) is not None:
            if self.hb_sub.last.key.split("/")[2] == "onboard":
                self.onboard_hb_t = self.t_now
                if self.onboard_silent:
                    self.onboard_silent = False
                    self._event(f"{self.t_now:.3f} onboard heard again")
                    self._pub_tel(self.M.MAVLink_statustext_message(6, b"ground: onboard heard again", 0, 0), self.t_now)
        if self.onboard_hb_t is None or self.onboard_silent:
            return
        if self.t_now - self.onboard_hb_t > self.cfg.onboard_silent_after and not self.done:
            self.onboard_silent = True
            self._event(f"{self.t_now:.3f} onboard silent: no HEARTBEAT for "
                               f"{self.t_now - self.onboard_hb_t:.1f} s")
            self._pub_tel(self.M.MAVLink_statustext_message(
                2, b"ground: onboard silent (no heartbeat)", 0, 0), self.t_now)

    # --- the loop ---
    def _answer_timesync(self) -> None:
        """TIMESYNC requests (tc1 = 0) answered at once with this process's time in ns: t_now, in
        real time plus the wall time since t_now was set (the mocap stream's time *now*)."""
        while (m := self.ts_sub.poll()) is not None:
            if m.tc1 != 0:
                continue  # a reply: not ours to answer
            now = self.t_now
            if not self.lockstep and self._t_now_mono is not None:
                now += time.monotonic() - self._t_now_mono
            self._pub_tel(self.M.MAVLink_timesync_message(int(round(now * 1e9)), int(m.ts1)), self.t_now)
            self.timesync_replies += 1

    def pump(self) -> bool:
        self._answer_timesync()
        m = self.mocap_sub.poll()
        if m is None:
            return False
        s = self.mocap_sub.last
        j = int(round(s.t_pub / DT))  # the plant's tick (its sim time rides as publish time)
        t0 = time.perf_counter()
        self.t_now = j * DT
        self._t_now_mono = time.monotonic()
        us = int(m.time_usec)
        verdict = self.mocap_gate.admit(us)
        if verdict == RESYNC:  # the frames ran behind a future-stamped one: follow them, filter anew
            self._event(f"{self.t_now:.3f} mocap times went back: following the stream again")
            self.fs = self.vf.entries_from(self.vf.filter_init())
        if verdict != STALE:
            x = (float(m.x), float(m.y), float(m.z))
            self.last_mocap = (us, [float(a) for a in m.q], x)
            self.fs = self.vf.filter_step_fast(self.fs, us * 1e-6, x, self.fcfg)[0]
        self._watch_heartbeats()
        for sub in self.rx_subs:
            for msg in sub.drain():
                if msg.msgname == "STATUSTEXT":  # (MAVLink 2 chunks joined: protocols.statustext)
                    whole = self.text_joiner.add(self.t_now, msg.severity, msg.text, getattr(msg, "id", 0),
                                                 getattr(msg, "chunk_seq", 0))
                    if whole is not None:
                        self.onboard_msgs.append(f"{whole[0]:.3f} {whole[2]}")
        if self.lockstep:
            run_ctl = j % self.cfg.period == 0
        else:  # real time: every second mocap frame, whatever its phase
            run_ctl = self.j < 0 or j - self.j >= self.cfg.period - MOCAP_HALF
        if run_ctl:
            self._control(j)
            self.j = j
        if j + 4 > self.n_end:  # the last mocap tick (frames every 4 ticks)
            self.done = True
        self.exec_s.append(time.perf_counter() - t0)
        return True

    def _control(self, j: int) -> None:
        """One 125 Hz tick on the float paths (ground.position_fast, velocity_filter's and the
        trajectories' float twins; each tested equal to its readable function)."""
        t = j * DT
        M, pf = self.M, self.pf
        ref = self.traj.ref_entries(t)
        fs = self.fs
        if not fs.initialised:
            return
        x, v = self.vf.filter_predict_fast(fs, t) if self.cfg.latency_compensation else (fs.x, fs.v)
        if self.ps is None:
            meas = self.pos.PositionMeas(x=np.array(x), v=np.array(v))
            self.ps = pf.state_from(self.pos.position_init(meas, self.gains))
        self.ps, sp = pf.step(self.ps, x, v, ref, self.pc, self.cfg.period * DT)
        xd, vd, ad = ref.x_d, ref.v_d, ref.a_d
        self._pub_tel_fields(M.MAVLink_position_target_local_ned_message, t,
                             j, 1, 0, xd[0], xd[1], xd[2], vd[0], vd[1], vd[2], ad[0], ad[1], ad[2], ref.psi, ref.psi_dot)
        self._pub_tel_fields(M.MAVLink_local_position_ned_message, t, j, x[0], x[1], x[2], v[0], v[1], v[2])
        if not self.onboard_alive:
            return
        if self.cfg.arm_at >= 0 and not self.armed_sent and t >= self.cfg.arm_at:
            self._pub_ctl(M.MAVLink_command_long_message(1, 1, MAV_CMD_COMPONENT_ARM_DISARM, 0, 1.0, 0, 0, 0, 0, 0, 0), t)
            self.armed_sent = True
        if self.cfg.land_at >= 0 and not self.land_sent and t >= self.cfg.land_at:
            self._pub_ctl(M.MAVLink_command_long_message(1, 1, MAV_CMD_NAV_LAND, 0, 0, 0, 0, 0, 0, 0, 0), t)
            self.land_sent = True
        if self.cfg.forward_mocap and self.last_mocap is not None:
            us, q, xm = self.last_mocap
            self._pub_ctl_fields(M.MAVLink_att_pos_mocap_message, t, us, q, xm[0], xm[1], xm[2], _ZERO21)
        F, Om, dOm = sp.F, sp.Omega_d, sp.dOmega_d
        if not isfinite(F[0] + F[1] + F[2] + Om[0] + Om[1] + Om[2] + dOm[0] + dOm[1] + dOm[2]) and not all(
                isfinite(a) for a in (*F, *Om, *dOm)):
            self._event(f"{t:.3f} non-finite setpoint not sent")
            return
        self._pub_ctl_fields(M.MAVLink_geol1_thrust_setpoint_message, t,
                             j * 1000, self.sp_seq, F, sp.psi, Om, [_clip4(a) for a in dOm],
                             quat_from_entries(*sp.R_d), 1, 1)
        self.sp_seq += 1

    def link_dropped(self) -> int:
        return int(sum(lk.counters.dropped for lk in self.links))

    def summary(self) -> dict:
        e = np.asarray(self.exec_s) * 1e6
        return {"events": self.events, "onboard_statustext": self.onboard_msgs,
                "setpoints": self.sp_seq, "link_dropped_onboard_to_ground": self.link_dropped(),
                "mocap_stale": self.mocap_gate.n_stale, "mocap_resyncs": self.mocap_gate.n_resync,
                "mocap_rx": self.mocap_sub.stats.as_dict(), "timesync_replies": self.timesync_replies,
                "signing": self.ctl_codec.signing,  # its commands and setpoints signed (--key)
                "exec_p50_us": float(np.percentile(e, 50)) if e.size else 0.0,
                "exec_p99_us": float(np.percentile(e, 99)) if e.size else 0.0}


MOCAP_HALF = 2  # real time: a control tick once >= period - 2 ms (half a mocap interval) have passed:
# every second 4 ms mocap frame at period 8, and a frame up to 2 ms late still counts (at 4, every
# frame qualified: the ground ran at 250 Hz while its law advanced 8 ms per tick)


# --- CLI -----------------------------------------------------------------------------------------


def add_arguments(p: argparse.ArgumentParser) -> None:
    from geol1.protocols.shell import add_process_arguments

    add_process_arguments(p, lockstep_help="sim time: every mocap frame, in order",
                          link_help="WiFi link profile for onboard->ground (default: scenario's or ideal)")


def run(args: argparse.Namespace) -> int:

    from geol1.protocols.codec import SigningKey
    from geol1.protocols.shell import (close_process, end_code, link_factory, open_process, refuse_time_mode_clash,
                                       signing_key, watch_peer)

    from geol1.scenario import load_scenario

    sc = load_scenario(args.scenario)
    cfg = config_from_dict(sc.section("ground"))
    duration = sc.duration if args.duration is None else args.duration
    secret = signing_key(args)
    bus, rec, stop, out = open_process(args, "ground", sc.name)
    node = GroundNode(bus, cfg, sc.vehicle, lockstep=args.lockstep, duration=duration,
                      link=link_factory(args.link, sc, args.seed)[1], recorder=rec,
                      key=None if secret is None else SigningKey(secret))
    node.say = lambda text: print(text, file=sys.stderr, flush=True)
    try:
        last = 0.0
        t_wait0 = next_note = time.monotonic()
        while not stop.is_set() and node.j < 0 and node.last_mocap is None:
            if time.monotonic() - last > 0.02:
                node.startup_heartbeat()
                last = time.monotonic()
                if node.clash:  # a peer in the other time mode
                    return refuse_time_mode_clash("ground", node)
            if last - next_note >= 5.0:  # a peer on another machine may not be reachable: say so
                next_note = last
                print(f"ground: waiting {last - t_wait0:.0f} s for the plant's first mocap frame "
                      f"(heard from: {', '.join(n for n, b in PEER_BITS.items() if node.peers & b and n != 'ground') or 'nobody'})",
                      flush=True)
            if node.pump():
                break
            time.sleep(2e-4)
        idle = 0
        plant_alive = watch_peer(bus, "plant")
        wait = getattr(node.mocap_sub.sub, "wait", None) if args.lockstep else None
        if wait is not None:
            bus.waker()
        while not stop.is_set() and not node.done and plant_alive():
            if node.pump():
                idle = 0
            elif wait is not None:
                # lockstep: park until the next mocap frame (zenoh's recv, GIL released), so the
                # setpoint leaves as soon as its frame is here and the wait costs no CPU
                wait()
            else:
                idle += 1
                if idle > 2:  # off the 1 kHz critical path: never spin
                    time.sleep(2e-4)
    finally:
        close_process(bus, rec, out, "ground", node.summary())
    return end_code("ground", stop.is_set(), node.done, node.t_now, duration)

