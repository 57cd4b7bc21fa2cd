"""`geol1 sil`: a software-in-the-loop flight: plant + onboard + ground (+ dashboard).

    geol1 sil [--scenario NAME|FILE] [--controller l1|pd|pid] [--link PROFILE] [--lockstep]
              [--bus zenoh|inproc] [--duration S] [--seed N] [--headless] [--out DIR] [--gcs URL]

`--bus zenoh` (default) starts three OS processes (`geol1 plant`, `geol1 onboard`,
`geol1 ground`) joined by Zenoh on loopback; each runs unchanged on its own machine with
`--zenoh-config`. `--bus inproc` runs the same node classes in this one process over the
in-process bus (always lockstep): the Monte-Carlo batch mode.

Lockstep protocol (deterministic over any transport; see sim_plant/node.py, onboard/node.py):
  * the plant owns time: tick k = k ms; it publishes mocap (k % 4 == 0), truth, then the IMU
    sample k, and advances to k + 1 once the onboard's actuator frame of tick k - d has arrived
    (d = 1: a 1 ms compute/ESC latency, which lets plant and onboard overlap);
  * every message carries its sender's sim time (publish-time attachment), the ground sends on
    ticks k % 8 == 0, the onboard on every tick;
  * WiFi emulation (protocols.link, seeded per direction) is applied on the receiving side of the
    ground <-> onboard links, in sim time: the onboard at tick k first waits until every frame the
    ground sent at or before its last tick before k has reached it (consecutive MAVLink sequence
    numbers + the setpoint sent last: onboard.node.ArrivalTracker), then lets the emulator deliver
    what is due by (k - 1/2) ms;
  * so every node sees the same inputs at the same tick whatever the transport's timing, and two
    runs with the same seed log the same payloads; with `--link ideal` the Zenoh and in-process
    runs log the same payloads too (tests/tools/test_sil.py).
Real time (default without --lockstep): the plant paces a 1 kHz wall-clock loop; deadline misses
and jitter are counted and reported.

Outputs in DIR: flight.mcap (every frame that crossed the bus, recorded by the launcher as one
more subscriber, off the control path; log time = sim time in lockstep), <process>.json (loop and link statistics), summary.json (Table-3
metrics and run figures), and a Table-3-style summary on stdout next to the paper's values.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

DT = 1e-3

# Paper Table 3 (mean [std]) for the experiment; Case I-style values are not tabulated.
PAPER = {
    "hover": {"pd": (0.0152, 0.0118), "l1": (0.0182, 0.0132)},
    "circle-exp": {"pd": (0.0250, 0.0220), "l1": (0.0126, 0.0120), "psi_pd": 0.0056, "psi_l1": 0.0027},
}


RT_PRIORITY = 20  # SCHED_FIFO priority of the real-time plant and onboard loops (run_zenoh)
GROUND_RT_BELOW = 10  # the real-time ground runs SCHED_FIFO this much below them (ground_rt_priority)


def ground_rt_priority(rt_priority: int) -> int:
    """The real-time ground's SCHED_FIFO priority: below the 1 kHz loops (it must never delay a
    plant or onboard tick) and above every normal process. Measured on the 2-core machine with
    the dashboard open in a local Chromium (software WebGL): at normal priority the ground was
    starved to ~110 Hz (4386-4440 setpoints in 40 s instead of 5000, tick p99 9-10 ms, once a
    0.5 s gap that tripped the onboard's setpoint-loss failsafe), at FIFO 10 it kept 125 Hz
    (4990-4994, tick p99 1.1-1.8 ms) and the hover error halved (0.0022-0.0029 -> 0.0011-0.0012
    m); the plant's misses were unchanged. Its loop naps whenever idle, so it cannot starve
    the others. Always strictly below: N - 10, at least 1; 0 (normal scheduling) for N <= 1."""
    n = int(rt_priority)
    return max(1, n - GROUND_RT_BELOW) if n >= 2 else 0


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", default="hover", help="scenario name (hover, circle, circle-exp, step) or TOML file")
    p.add_argument("--controller", choices=("l1", "pd", "pid"), default=None, help="attitude law (default: scenario's)")
    p.add_argument("--link", default=None, metavar="PROFILE",
                   help="ground<->onboard link profile: ideal, wifi, wifi-congested, roaming, or FILE.toml:NAME "
                        "(a [profile.NAME] table of a TOML file); default: the scenario's [link]")
    p.add_argument("--lockstep", action="store_true", help="sim time owned by the plant, as fast as possible")
    p.add_argument("--bus", choices=("zenoh", "inproc"), default="zenoh", help="three processes (zenoh) or one (inproc)")
    p.add_argument("--duration", type=float, default=None, help="s of sim time (default: the scenario's)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--headless", action="store_true", help="do not open the dashboard")
    p.add_argument("--out", default=None, help="output directory (default runs/<scenario>-<controller>-<time>)")
    p.add_argument("--gcs", default=None, metavar="URL", help="forward to a ground station, e.g. udp:127.0.0.1:14550")
    p.add_argument("--key", default=None, metavar="FILE",
                   help="MAVLink 2 signing key (64 hex characters, 32 bytes or a passphrase): the ground signs its "
                        "commands and setpoints, the onboard and the --gcs bridge require commands signed")
    p.add_argument("--truth-attitude", action="store_true", help="debug: onboard uses the true attitude")
    p.add_argument("--actuator-delay", type=int, default=1, help="lockstep: ticks from IMU sample to command (1)")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.add_argument("--stall-timeout", type=float, default=120.0, metavar="S",
                   help="Zenoh lockstep: stop when sim time has not advanced for S s of wall time (120; 0: never)")
    p.add_argument("--no-pin", action="store_true",
                   help="Zenoh lockstep: leave CPU placement to the OS (default on 2-3 CPUs: plant and onboard on different ones)")
    p.add_argument("--rt-priority", type=int, default=RT_PRIORITY, metavar="N",
                   help=f"Zenoh real time: SCHED_FIFO priority of the plant and onboard loops ({RT_PRIORITY}; the ground "
                        f"{GROUND_RT_BELOW} below; 0: off; refused without root/CAP_SYS_NICE, the run goes on)")


# --- in-process ------------------------------------------------------------------------------


class FlightLog:
    """The run's MCAP: every frame crossing the bus, recorded off the control path.

    Attached to the bus as one more subscriber of ``geol1/**`` (in the launcher's own process for
    a real-time `--bus zenoh` run, so logging costs the flight processes nothing; for `--bus
    inproc` the callback runs inside the publishing node's pump, and with `writer="process"`
    (run_inproc's default) it only hands the frame to a forked writer process
    (`protocols.log_writer`: the same `McapLogger.record`, on the other core); a lockstep Zenoh
    run merges the processes' own logs instead, `merge_process_logs`). Log time = publish time (sim time) in lockstep, the wall clock otherwise; frames
    published with a negative time (the start-up handshake's heartbeats) are not flight data
    and are skipped."""

    def __init__(self, path: Path, meta: dict, lockstep: bool, writer: str = "inline") -> None:
        from geol1.protocols import log_writer
        from geol1.protocols.mcap_log import McapLogger

        if writer not in ("inline", "process"):
            raise ValueError(f"FlightLog writer must be 'inline' or 'process', got {writer!r}")
        if writer == "process" and not (lockstep and log_writer.available()):
            writer = "inline"  # (wall-clock stamps are taken where the frame arrives; no fork)
        self.writer = writer
        self.log = (log_writer.McapWriterProcess(path, metadata=meta) if writer == "process"
                    else McapLogger(path, metadata=meta))
        self.lockstep = lockstep
        self.timed = False  # run_inproc(cpu_breakdown=True): thread CPU spent recording, in cpu_s
        self.cpu_s = 0.0

    def on_sample(self, s: Any) -> None:
        self.on_frame(s.key, s.frame, s.t_pub)

    def on_frame(self, key: str, frame: bytes, t_pub: float) -> None:
        """Record one frame (an in-process network's tap calls this directly: no Sample)."""
        if not (t_pub >= 0.0):
            return
        # lockstep: log and publish time = the sender's sim time; real time: both the logger's
        # wall clock at arrival (one clock: the senders' stamps mix the plant's sim time with the
        # ground's wall clock, which made a 57-year timeline; each message's own time field
        # still carries its sender's time)
        pub = int(round(t_pub * 1e9)) if self.lockstep else None
        if self.timed:
            c = time.thread_time()
            self.log.record(key, frame, pub, pub)
            self.cpu_s += time.thread_time() - c
        else:
            self.log.record(key, frame, pub, pub)

    def attach(self, bus: Any) -> Any:
        net = getattr(bus, "net", None)
        if net is not None and hasattr(net, "tap"):  # in-process: the network's tap
            direct = self.lockstep and not self.timed and hasattr(self.log, "record_at")
            return net.tap("geol1/**", self.log.record_at if direct else self.on_frame)
        return bus.subscribe("geol1/**", callback=self.on_sample)

    def close(self) -> None:
        self.log.close()
        if self.writer == "process":
            self.cpu_s += self.log.cpu_s  # the writer's own CPU, on the other core


def run_inproc(scenario: str, *, controller: str | None = None, link: str | None = None, seed: int = 0,
               duration: float | None = None, out: Path | None = None, truth_attitude: bool = False,
               actuator_delay: int = 1, progress: Any = None, faults: Any = None,
               stop: threading.Event | None = None, log: bool = True, cpu_breakdown: bool = False,
               log_writer: str = "process", key: Any = None) -> dict:
    """Fly one scenario in this process (lockstep, in-process bus); returns the per-process summaries.

    `faults(t, nodes)` (tests) is called once per tick with the sim time and the node dict, to
    inject faults (e.g. close a bus, change a link profile). `cpu_breakdown` (`geol1 bench sil`):
    also measure the thread CPU time of each node's pumps and of the logger, in us per tick, as
    ``res["cpu_us_per_tick"]`` ("logger": the writer process's CPU plus the hand-over inside
    the publishing nodes' pumps, which is also in their figures; with `log_writer="inline"` the
    whole logging is inside them). `log_writer`: "process" (default: `FlightLog` hands frames
    to a forked writer, `protocols.log_writer`, so the log is written on another core) or
    "inline" (`McapLogger` in this thread). The wall time (and RTF) includes closing the log."""
    from geol1.ground.node import config_from_dict as ground_cfg
    from geol1.onboard.node import PEER_BITS, link_factory
    from geol1.onboard.node import config_from_dict as onboard_cfg
    from geol1.protocols.bus import InProcNetwork
    from geol1.scenario import load_scenario

    sc = load_scenario(scenario)
    dur = sc.duration if duration is None else float(duration)
    raw = sc.section("onboard")
    if controller:
        raw["controller"] = controller
    ocfg = onboard_cfg(raw)
    gcfg = ground_cfg(sc.section("ground"))
    prof, links = link_factory(link, sc, seed)
    meta = {"scenario": sc.name, "seed": str(seed), "controller": ocfg.controller, "link": prof.name,
            "bus": "inproc", "lockstep": "true"}
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
    net = InProcNetwork()
    flog = None
    if log and out is not None:
        flog = FlightLog(out / "flight.mcap", meta, lockstep=True, writer=log_writer)
        flog.timed = cpu_breakdown  # (before attach: it picks the tap's function)
        if stop is not None and hasattr(flog.log, "abort"):  # Ctrl-C ends a wait for a stuck writer
            flog.log.abort = stop.is_set
        flog.attach(net.bus("quad0", "logger"))
    onboard, ground, plant = build_nodes(net, sc, ocfg, gcfg, links, dur, seed, truth_attitude, actuator_delay, key)
    onboard.peers = ground.peers = sum(PEER_BITS.values())  # in one process everyone is connected
    nodes = {"plant": plant, "onboard": onboard, "ground": ground}
    n_end = plant.n_end
    cpu = [0.0, 0.0, 0.0]
    tt = time.thread_time
    t0 = time.perf_counter()
    next_p = 5.0
    last_k = -1
    try:
        while not (plant.done and onboard.k >= n_end):
            if stop is not None and stop.is_set():
                break
            # the plant publishes tick k + 1 as soon as it has advanced, so that one pass of the
            # three pumps is one tick (no idle pumps of the ground and onboard in between)
            if cpu_breakdown:
                c0 = tt()
                a = plant.pump()
                if a and not plant.sent:
                    plant.pump()
                c1 = tt()
                b = ground.pump()
                c2 = tt()
                c = onboard.pump()
                c3 = tt()
                cpu[0] += c1 - c0
                cpu[1] += c2 - c1
                cpu[2] += c3 - c2
            else:
                a = plant.pump()
                if a and not plant.sent:
                    plant.pump()
                b = ground.pump()
                c = onboard.pump()
            if not (a or b or c):
                raise RuntimeError(f"in-process lockstep stalled at tick {plant.k} (onboard at {onboard.k})")
            if faults is not None and plant.k != last_k:
                last_k = plant.k
                faults(plant.k * DT, nodes)
            if progress is not None and plant.k * DT >= next_p:
                progress(plant.k * DT, dur, time.perf_counter() - t0)
                next_p += 5.0
    finally:
        if flog is not None:
            flog.close()
        wall = time.perf_counter() - t0
    res = {"plant": plant.summary(), "onboard": onboard.summary(), "ground": ground.summary(),
           "wall_time_s": wall, "sim_time_s": plant.k * DT, "link": prof.name, "bus": "inproc",
           "controller": ocfg.controller, "scenario": sc.name, "metrics_start": gcfg.metrics_start}
    res["rtf"] = res["sim_time_s"] / wall if wall > 0 else 0.0
    if cpu_breakdown and plant.k > 0:
        us = 1e6 / plant.k
        res["cpu_us_per_tick"] = {"plant": cpu[0] * us, "ground": cpu[1] * us, "onboard": cpu[2] * us,
                                  "logger": (flog.cpu_s if flog is not None else 0.0) * us}
    if out is not None:
        for n in ("plant", "onboard", "ground"):
            (out / f"{n}.json").write_text(json.dumps(res[n], indent=1))
    return res


# --- three processes over Zenoh ---------------------------------------------------------------


def start_gcs(url: str, bus: Any, key_file: str | None = None) -> Any:
    """`--gcs URL`: forward telemetry to a ground station (protocols.gcs.GcsBridge, relay mode):
    its COMMAND_LONGs go to the onboard on ``geol1/<vehicle>/gcs/COMMAND_LONG`` and the onboard's
    COMMAND_ACKs back; no HEARTBEAT of the bridge's own (the onboard's is the vehicle's)."""
    from geol1.protocols.codec import SigningKey
    from geol1.protocols.gcs import GcsBridge

    bridge = GcsBridge(url, key=SigningKey.from_file(key_file) if key_file else None)
    bridge.attach(bus)
    return bridge.start()


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _cmd(name: str, extra: list[str]) -> list[str]:
    return [sys.executable, "-m", "geol1.tools.cli", name, *extra]


FINISH_GRACE_S = 10.0  # s: after the first process finished, how long the others may take to follow


def run_zenoh(scenario: str, *, controller: str | None = None, link: str | None = None, seed: int = 0,
              duration: float | None = None, out: Path, lockstep: bool = True, truth_attitude: bool = False,
              actuator_delay: int = 1, progress: Any = None, stop: threading.Event | None = None,
              kill_after: tuple | None = None, timeout: float | None = None,
              gcs: str | None = None, stall_s: float | None = 120.0,
              pause_after: tuple[str, float] | None = None, pin: bool = True,
              rt_priority: int = RT_PRIORITY, finish_grace_s: float = FINISH_GRACE_S,
              key_file: str | None = None) -> dict:
    """Start plant, onboard and ground as OS processes and supervise them.

    A process that exits non-zero (or dies) stops the run: the others get SIGTERM (then SIGKILL
    after 1.5 s) and RuntimeError names the culprit with the tail of its log. In lockstep a
    process that stops answering without exiting would hold the plant's clock for ever: when
    the plant's sim time has not advanced for `stall_s` wall seconds (its progress lines, every
    5 s of sim time; None: no watchdog) the run stops the same way, "lockstep stalled". Once one
    process has finished (exit 0: normally the plant, at the end of sim time), the others get
    `finish_grace_s` to follow, else the run stops naming them (a real-time process that hung or
    was stopped kept the launcher waiting for ever). Tests: `kill_after = (name, sim_s)` SIGKILLs
    one process (a third element: another signal), `pause_after = (name, sim_s)` SIGSTOPs it,
    once the plant reports that sim time. Lockstep, `pin`: place the processes on CPUs by `cpu_plan` (each
    child is pinned right after it starts, before it opens its session, so zenoh's threads
    inherit it) and their zenoh threads by `zenoh_cpu_plan` (`--zenoh-cpus`). Real time,
    `rt_priority` > 0: the plant and the onboard run SCHED_FIFO at that priority (`--rt-priority`, with their zenoh threads) when the OS permits, unpinned: measured
    here on the 2-core machine, plant deadline misses 1.2 % -> 0.13 % and period jitter p99
    ~890 -> ~63 us, the onboard's IMU-arrival misses 4.4 % -> 0.3 %; the ground runs FIFO
    below them (`ground_rt_priority`: a local browser showing the dashboard starved it), the
    launcher's logger and the dashboard stay at normal priority. Pinning real-time FIFO loops measured worse (a
    FIFO thread then cannot move to the idle CPU), polling FIFO loops in lockstep would starve
    zenoh's threads, so each mode gets only its own measure."""
    from geol1.scenario import load_scenario

    sc = load_scenario(scenario)
    dur = sc.duration if duration is None else float(duration)
    out.mkdir(parents=True, exist_ok=True)
    from geol1.protocols.shell import END_PEER_GONE
    from geol1.protocols.zenoh_bus import ZenohBus, zenoh_config

    port = free_port()
    # the flight log: in lockstep each process records what it publishes (no extra copy of every
    # frame to the launcher's session: that copy, its wake-ups and its logging cost ~30 % of the
    # lockstep rate on two cores) and the logs are merged into flight.mcap at the end (sim-time
    # stamps: the same records as the launcher's logger would write); in real time the launcher
    # records every frame as it arrives (wall-clock stamps of one clock)
    common = ["--scenario", str(sc.source), "--seed", str(seed), "--duration", str(dur), "--out", str(out),
              *(["--no-poses"] if lockstep else ["--no-log"])]
    if lockstep:
        common.append("--lockstep")
    if key_file:
        common += ["--key", str(key_file)]
    if link:
        common += ["--link", link]
    ep = f"tcp/127.0.0.1:{port}"
    if gcs:
        from geol1.protocols.gcs import parse_target

        parse_target(gcs)  # (a bad URL before any session is open: nothing left running)
    hub = ZenohBus("quad0", "gcs", zenoh_config(listen=[ep]))  # logger + GCS bridge; the others connect here
    if progress is not None:  # (QA: a dashboard --live or log record could not find the flight)
        print(f"sil: Zenoh endpoint {ep} (e.g. geol1 dashboard --live --connect {ep})", file=sys.stderr, flush=True)
    ctl_name = controller or sc.section("onboard").get("controller", "l1")
    from geol1.protocols.shell import link_factory

    link_name = link_factory(link, sc, seed)[0].name  # (the profile the processes will use)
    meta = {"scenario": sc.name, "seed": str(seed), "controller": str(ctl_name), "link": str(link_name),
            "bus": "zenoh", "lockstep": str(lockstep).lower()}
    flog = bridge = None
    try:
        flog = None if lockstep else FlightLog(out / "flight.mcap", meta, lockstep)
        if flog is not None:
            flog.attach(hub)
        bridge = start_gcs(gcs, hub, key_file) if gcs else None
    except BaseException:
        if flog is not None:
            flog.close()
        hub.close()
        raise
    cmds = {
        "plant": _cmd("plant", [*common, "--connect", ep, "--progress", "--actuator-delay", str(actuator_delay),
                                "--truth-every", "1" if truth_attitude else "4"]),
        "onboard": _cmd("onboard", [*common, "--connect", ep, *(["--controller", controller] if controller else []),
                                    *(["--truth-attitude"] if truth_attitude else [])]),
        "ground": _cmd("ground", [*common, "--connect", ep]),
    }
    procs: dict[str, subprocess.Popen] = {}
    mine = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_setaffinity") else []
    plan = cpu_plan(mine) if lockstep and pin and mine else {}
    if plan:
        for n, zc in zenoh_cpu_plan(mine).items():
            cmds[n] += ["--zenoh-cpus", ",".join(map(str, sorted(zc)))]
    if rt_priority and not lockstep:
        for n in ("plant", "onboard"):
            cmds[n] += ["--rt-priority", str(int(rt_priority))]
        g_prio = ground_rt_priority(rt_priority)
        if g_prio:
            cmds["ground"] += ["--rt-priority", str(g_prio)]
    logs = {n: open(out / f"{n}.log", "w") for n in cmds}
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    t_start = time.perf_counter()
    failure = None
    try:
        for n in ("plant", "onboard", "ground"):
            procs[n] = subprocess.Popen(cmds[n], stdout=logs[n], stderr=subprocess.STDOUT, env=env,
                                        start_new_session=True, preexec_fn=die_with_parent)
            if n in plan:
                try:
                    os.sched_setaffinity(procs[n].pid, plan[n])
                except OSError:  # (a process that already exited: the supervisor reports it)
                    pass
        last_p = 0.0
        killed = paused = False
        first_done: tuple[str, float] | None = None  # (name, wall s) of the first process to finish
        sim_t, sim_t_since = None, 0.0  # the plant's last reported sim time, and since when (wall)
        last_check = 0.0
        while True:
            if stop is not None and stop.is_set():
                failure = "interrupted"
                break
            codes = {n: p.poll() for n, p in procs.items()}
            bad = {n: c for n, c in codes.items() if c is not None and c != 0}
            if bad:
                # blame the cause, not a reaction: a peer exits 3 ("my peer went away") as soon as
                # the culprit's session closes, which may be before the culprit has finished
                # writing its log and exited itself
                t_bad = time.monotonic()
                while all(c == END_PEER_GONE for c in bad.values()) and time.monotonic() - t_bad < 3.0:
                    time.sleep(0.05)
                    codes = {n: p.poll() for n, p in procs.items()}
                    bad = {n: c for n, c in codes.items() if c is not None and c != 0}
                n, c = min(bad.items(), key=lambda nc: nc[1] == END_PEER_GONE)
                failure = f"{n} exited with code {c}" + (" (killed by a signal)" if c < 0 else "")
                break
            if all(c == 0 for c in codes.values()):
                break
            el = time.perf_counter() - t_start
            if first_done is None and any(c == 0 for c in codes.values()):
                first_done = (next(n for n, c in codes.items() if c == 0), el)
            if first_done is not None and el - first_done[1] > finish_grace_s:
                late = ", ".join(n for n, c in codes.items() if c is None)
                failure = (f"{late} did not finish within {finish_grace_s:.0f} s after the {first_done[0]} "
                           f"ended (a process that hung or was stopped)")
                break
            t_sim = (_progress_time(out / "plant.log") or 0.0) if (kill_after and not killed) or (
                pause_after and not paused) else 0.0  # (tests only: the plant's reported sim time)
            if kill_after is not None and not killed and t_sim >= kill_after[1]:
                procs[kill_after[0]].send_signal(kill_after[2] if len(kill_after) > 2 else signal.SIGKILL)
                killed = True
            if pause_after is not None and not paused and t_sim >= pause_after[1]:
                procs[pause_after[0]].send_signal(signal.SIGSTOP)
                paused = True
            if lockstep and stall_s and el - last_check > 1.0:
                # the plant reports its sim time at least once per wall second once it ticks; the
                # start-up handshake (peers connecting, under load ~8 s) gets max(stall_s, 60 s)
                last_check = el
                t_now = _progress_time(out / "plant.log")
                if t_now != sim_t:
                    sim_t, sim_t_since = t_now, el
                elif el - sim_t_since > (stall_s if sim_t is not None else max(stall_s, STARTUP_S)):
                    at = "before its first tick" if sim_t is None else f"at t = {sim_t:.1f} s"
                    waited = stall_s if sim_t is not None else max(stall_s, STARTUP_S)
                    stopped = [n for n, p in procs.items() if _proc_state(p.pid) in ("T", "t")]
                    who = (f"{', '.join(stopped)} {'is' if len(stopped) == 1 else 'are'} stopped (SIGSTOP?)"
                           if stopped else "a process stopped answering")
                    failure = (f"lockstep stalled: the plant's sim time has not advanced for {waited:.0f} s "
                               f"of wall time ({at}); {who}")
                    break
            if timeout is not None and el > timeout:
                failure = f"timeout after {timeout:.0f} s"
                break
            if progress is not None and el - last_p > 5.0:
                last_p = el
                t = _progress_time(out / "plant.log")
                if t is not None:
                    progress(t, dur, el)
            time.sleep(0.05)
    except KeyboardInterrupt:
        failure = "interrupted"
    finally:
        wall = time.perf_counter() - t_start
        _stop_all(procs)
        for f in logs.values():
            f.close()
        time.sleep(0.3)  # frames still in flight to the logger
        if bridge is not None:
            bridge.close()
        hub.close()
        if flog is not None:
            flog.close()
        elif failure == "interrupted":  # Ctrl-C stops within ~1 s; a merge would grow with the log
            left = [n for n in PROCESS_LOGS if (out / f"{n}.mcap").exists()]
            if left:
                print(f"sil: the processes' logs are finished but not merged (interrupted): "
                      f"geol1 log merge {' '.join(str(out / f'{n}.mcap') for n in left)} -o {out / 'flight.mcap'}",
                      file=sys.stderr)
        else:
            merge_process_logs(out, meta)
    if failure == "interrupted":
        raise KeyboardInterrupt
    if failure is not None:
        tails = []
        for n in procs:
            lines = (out / f"{n}.log").read_text(errors="replace").strip().splitlines()[-4:]
            if lines:
                tails.append(f"--- {n}.log:\n" + "\n".join(lines))
        raise RuntimeError(f"SIL run stopped: {failure}\n" + "\n".join(tails))
    res: dict[str, Any] = {"wall_time_s": wall, "bus": "zenoh", "scenario": sc.name, "link": link_name,
                           "controller": ctl_name}
    if bridge is not None:
        res["gcs"] = bridge.summary()
    for n in ("plant", "onboard", "ground"):
        p = out / f"{n}.json"
        res[n] = json.loads(p.read_text()) if p.exists() else {}
    res["sim_time_s"] = res["plant"].get("sim_time_s", 0.0)
    res["rtf"] = res["plant"].get("rtf", 0.0)
    res["metrics_start"] = sc.section("ground").get("metrics_start", 0.0)
    return res


def cpu_plan(cpus: list[int]) -> dict[str, set[int]]:
    """CPU sets for the SIL processes, given the CPUs this launcher may use.

    The plant and the onboard are the two 1 kHz loops; in lockstep they hand a frame to each
    other every tick and poll while they wait. On 2 or 3 CPUs the OS scheduler often stacks
    them on one CPU, where each waits for the other's time slice; one CPU each measured RTF
    2.2 -> 2.8 on this 2-core machine (both on one CPU: 1.2-1.7). The ground (125 Hz) has its
    own CPU on 3 and shares the plant's on 2: the onboard's tick is the longer leg of the
    lockstep chain, and beside the ground its p50 was 130-138 us against 97-127 us beside
    nothing (RTF medians 3.5 -> 3.6 over 8 runs each, within the host's noise). With 4 or more
    CPUs there is room for every thread and nothing is pinned; with 1 there is no choice."""
    if not 2 <= len(cpus) <= 3:
        return {}
    return {"plant": {cpus[0]}, "onboard": {cpus[1]}, "ground": {cpus[2] if len(cpus) == 3 else cpus[0]}}


def zenoh_cpu_plan(cpus: list[int]) -> dict[str, set[int]]:
    """CPUs for the SIL processes' *zenoh threads* in lockstep (`--zenoh-cpus`), given the CPUs
    this launcher may use; a process not named keeps them with its main thread (`cpu_plan`).

    On 2 CPUs the plant's and the ground's zenoh threads run on the onboard's CPU while their
    main threads stay on the other. This VM (nested virtualisation) makes waking a thread on the
    other CPU expensive (~20 us of the waker's time) and a process's own TX thread preempts its
    main thread on every put (58-85 us per put of a subscribed key, measured inside a run): so an
    onboard -> plant frame now lands in the plant's receive thread on the onboard's own CPU, where
    the plant's polling main thread picks it up without any wake-up, and the plant's and the
    ground's transport work leaves the busier CPU (plant + ground) for the onboard's, which had
    slack. Measured in back-to-back 30 s circle-exp lockstep runs: RTF 3.64, 3.79, 4.05 against
    2.29-3.11 with every thread beside its main thread and 2.90-3.07 with the whole ground on the
    onboard's CPU; the plant's and onboard's zenoh threads swapped (each on the other's CPU) was
    worse (1.8). With 3 or more CPUs every thread keeps its process's CPUs."""
    if len(cpus) != 2:
        return {}
    onboard = cpu_plan(cpus)["onboard"]
    return {"plant": set(onboard), "ground": set(onboard)}


PROCESS_LOGS = ("plant", "ground", "onboard")
# what a run writes into its --out directory (a re-used one has them removed first)
RUN_FILES = ("flight.mcap", "summary.json", *(f"{n}.{e}" for n in PROCESS_LOGS for e in ("mcap", "json", "log")))


def _fresh_run_dir(parent: Path, stem: str) -> Path:
    """parent/<stem>-<YYYYmmdd-HHMMSS>, made now; -2, -3, ... when it exists (QA: two runs started
    in the same second shared one directory and corrupted each other's log)."""
    parent.mkdir(parents=True, exist_ok=True)
    base = f"{stem}-{time.strftime('%Y%m%d-%H%M%S')}"
    for i in range(1, 1000):
        p = parent / (base if i == 1 else f"{base}-{i}")
        try:
            p.mkdir()
            return p
        except FileExistsError:
            continue
    raise RuntimeError(f"sil: no free run directory {parent / base}-N")


def merge_process_logs(out: Path, meta: dict) -> int:
    """`out/{plant,ground,onboard}.mcap` -> `out/flight.mcap` (protocols.mcap_log.merge); the
    per-process logs are removed once merged (a run directory then replays as one log), kept if
    the merge fails. Returns the messages merged."""
    from geol1.protocols.mcap_log import merge

    srcs = [out / f"{n}.mcap" for n in PROCESS_LOGS if (out / f"{n}.mcap").exists()]
    if not srcs:
        return 0
    try:
        n = merge(srcs, out / "flight.mcap", metadata=meta)
    except Exception as exc:  # keep what the processes wrote
        print(f"sil: merging the process logs failed ({exc}); they stay in {out}/", file=sys.stderr)
        return 0
    for p in srcs:
        p.unlink()
    return n


STARTUP_S = 60.0  # s of wall time the lockstep stall watch allows the start-up handshake


def _proc_state(pid: int) -> str:
    """The process's state letter from /proc (R, S, T stopped, Z ...; "" when unknown)."""
    try:
        st = Path(f"/proc/{pid}/stat").read_text()
        return st[st.rindex(")") + 2]
    except (OSError, ValueError, IndexError):
        return ""


def _progress_time(path: Path) -> float | None:
    try:
        lines = path.read_text(errors="replace").splitlines()
    except OSError:
        return None
    for line in reversed(lines):
        if line.startswith("plant: t = "):
            try:
                return float(line.split("=")[1].split()[0])
            except (IndexError, ValueError):
                return None
    return None


def die_with_parent() -> None:
    """In a child before exec (Linux): SIGTERM it when the launcher dies, even by SIGKILL
    (prctl PR_SET_PDEATHSIG), so a killed launcher leaves no process flying on; the child's
    SIGTERM handler closes its log and summary as at a normal stop. Elsewhere: nothing."""
    if not sys.platform.startswith("linux"):
        return
    try:
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGTERM))  # PR_SET_PDEATHSIG = 1
    except Exception:  # noqa: BLE001 -- best effort: the launcher's own stop still applies
        pass


def _stop_all(procs: dict[str, subprocess.Popen], grace: float = 1.5) -> None:
    for p in procs.values():
        if p.poll() is None:
            try:
                p.send_signal(signal.SIGTERM)
            except ProcessLookupError:
                pass
    t0 = time.monotonic()
    for p in procs.values():
        try:
            p.wait(timeout=max(0.05, grace - (time.monotonic() - t0)))
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(timeout=2.0)


# --- metrics ---------------------------------------------------------------------------------


def metrics(out: Path, metrics_start: float = 0.0) -> dict:
    """Table-3 metrics from the logs: |x - x_d| (plant truth vs ground's x_d, matched by tick) and
    Psi(R, R_d) (plant truth vs onboard's R_d, matched by tick), over t >= metrics_start."""
    import numpy as np

    from geol1.protocols.mcap_log import read_log
    from geol1.so3 import Psi, quat_to_R

    pl = gr = ob = read_log(out / "flight.mcap", ["plant/LOCAL_POSITION_NED", "plant/HIL_STATE_QUATERNION",
                                                   "ground/POSITION_TARGET_LOCAL_NED", "onboard/GEOL1_L1_TELEMETRY"])
    res: dict[str, Any] = {}
    x = pl.find("plant/LOCAL_POSITION_NED")
    xd = gr.find("ground/POSITION_TARGET_LOCAL_NED")
    kx = {int(k): i for i, k in enumerate(x["time_boot_ms"])}
    idx = [(kx[int(k)], i) for i, k in enumerate(xd["time_boot_ms"]) if int(k) in kx and k * DT >= metrics_start]
    if idx:
        a, b = np.array(idx).T
        P = np.stack([x["x"][a], x["y"][a], x["z"][a]], -1)
        Pd = np.stack([xd["x"][b], xd["y"][b], xd["z"][b]], -1)
        e = np.linalg.norm(P - Pd, axis=-1)
        res.update(pos_err_mean=float(e.mean()), pos_err_std=float(e.std()), pos_err_max=float(e.max()),
                   pos_err_samples=int(e.size))
    else:
        res.update(pos_err_mean=float("nan"), pos_err_std=float("nan"))
    try:
        tq = pl.find("plant/HIL_STATE_QUATERNION")
        tl = ob.find("onboard/GEOL1_L1_TELEMETRY")
        kq = {int(round(u / 1000)): i for i, u in enumerate(tq["time_usec"])}
        idx = [(kq[int(round(u / 1000))], i) for i, u in enumerate(tl["time_usec"])
               if int(round(u / 1000)) in kq and u * 1e-6 >= metrics_start]
        a, b = np.array(idx).T
        R = quat_to_R(tq["attitude_quaternion"][a])
        R_d = quat_to_R(tl["q_d"][b])
        ps = Psi(R, R_d)
        res.update(psi_mean=float(ps.mean()), psi_std=float(ps.std()), psi_samples=int(ps.size))
    except (KeyError, ValueError):
        res.update(psi_mean=float("nan"), psi_std=float("nan"))
    return res


def summarize(res: dict, out: Path | None, lockstep: bool) -> dict:
    s: dict[str, Any] = {"scenario": res["scenario"], "controller": res["controller"], "link": res["link"],
                         "bus": res["bus"], "lockstep": lockstep, "sim_time_s": res["sim_time_s"],
                         "wall_time_s": res["wall_time_s"], "rtf": res["rtf"],
                         "metrics_start": float(res.get("metrics_start", 0.0))}
    if out is not None:
        s.update(metrics(out, float(res.get("metrics_start", 0.0))))
    ob, pl, gr = res["onboard"], res["plant"], res["ground"]
    rt = pl if not lockstep else {}
    s["deadline_miss_ratio"] = float(rt.get("deadline_miss_ratio", ob.get("deadline_miss_ratio", 0.0)) if not lockstep else 0.0)
    s["loop_jitter_p99_us"] = float(rt.get("jitter_p99_us", 0.0)) if not lockstep else 0.0
    s["onboard_exec_p99_us"] = ob.get("exec_p99_us", 0.0)
    if not lockstep:  # the onboard's IMU-arrival figures and who got real-time scheduling
        s["onboard_deadline_miss_ratio"] = float(ob.get("deadline_miss_ratio", 0.0))
        s["onboard_jitter_p99_us"] = float(ob.get("jitter_p99_us", 0.0))
    s["scheduling"] = {n: r.get("scheduling", "") for n, r in (("plant", pl), ("onboard", ob), ("ground", gr))
                       if r.get("scheduling")}
    s["link_dropped"] = int(ob.get("link_dropped_ground_to_onboard", 0)) + int(gr.get("link_dropped_onboard_to_ground", 0))
    s["failsafe_events"] = len(ob.get("failsafe_events", [])) + sum(1 for e in gr.get("events", []) if "lost" in e)
    s["events"] = ob.get("events", []) + [f"ground: {e}" for e in gr.get("events", [])]
    s["final_state"] = ob.get("state", "")
    # frames received but dropped as malformed, bad CRC, unknown, unsigned, badly signed, replayed
    # or invalid (NaN/out of range), per stream (each process's summary has the full counts)
    bad = ("malformed", "bad_crc", "unknown_id", "unsigned", "bad_signature", "replayed", "invalid")
    s["rx_errors"] = {name: sum(int(rx.get(k, 0)) for k in bad) for name, rx in (
        ("onboard_imu", ob.get("imu_rx", {})), ("onboard_commands", ob.get("command_rx", {})),
        ("onboard_setpoints", ob.get("setpoint_rx", {})), ("onboard_mocap", ob.get("mocap_rx", {})),
        ("onboard_gcs_commands", ob.get("gcs_command_rx", {})),
        ("ground_mocap", gr.get("mocap_rx", {})), ("plant_actuators", pl.get("actuator_rx", {})))}
    if "gcs" in res:  # --gcs: the bridge's counts (protocols.gcs.GcsBridge.summary)
        s["gcs"] = res["gcs"]
    if out is not None:  # strict JSON: a figure that could not be computed (no samples) is null
        (out / "summary.json").write_text(json.dumps(_json_safe(s), indent=1, allow_nan=False))
    return s


def _json_safe(v: Any) -> Any:
    """NaN/Inf -> None, recursively (json.dumps writes bare NaN, which is not JSON)."""
    if isinstance(v, float):
        return v if math.isfinite(v) else None
    if isinstance(v, dict):
        return {k: _json_safe(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_json_safe(x) for x in v]
    return v


def table(s: dict) -> str:
    paper = PAPER.get(s["scenario"], {})
    c = s["controller"]
    ref = paper.get(c)
    name = {"l1": "with L1", "pd": "without L1 (PD)", "pid": "geometric PID"}.get(c, c)
    lines = [
        f"geol1 sil  scenario={s['scenario']}  controller={c} ({name})  link={s['link']}  bus={s['bus']}"
        f"  lockstep={s['lockstep']}",
        f"  {'':26s}{'this run':>20s}{'paper Table 3':>20s}",
        f"  {'|x - x_d| mean [std] (m)':26s}{_ms(s.get('pos_err_mean'), s.get('pos_err_std')):>20s}"
        f"{_ms(*ref) if ref else '—':>20s}",
        f"  {'Psi mean [std]':26s}{_ms(s.get('psi_mean'), s.get('psi_std')):>20s}"
        f"{(format(paper['psi_' + c], '.4f') if 'psi_' + c in paper else '—'):>20s}",
        f"  sim {s['sim_time_s']:.1f} s in {s['wall_time_s']:.1f} s wall with start-up (the loop's RTF {s['rtf']:.2f}); "
        f"link dropped {s['link_dropped']}; failsafe events {s['failsafe_events']}; final state {s['final_state']}",
    ]
    ms = s.get("metrics_start", 0.0) or 0.0
    m = s.get("pos_err_mean")
    if (m is None or not math.isfinite(m)) and s["sim_time_s"] <= ms:
        lines.append(f"  (n/a: the errors are averaged from [ground] metrics_start = {ms:g} s, after the start "
                     f"transient; this run flew {s['sim_time_s']:.1f} s)")
    if not s["lockstep"]:
        sched = s.get("scheduling", {})
        lines.append(f"  real time: deadline misses {100 * s['deadline_miss_ratio']:.2f} %, "
                     f"1 kHz jitter p99 {s['loop_jitter_p99_us']:.0f} us (plant {sched.get('plant', '?')}); "
                     f"onboard IMU gaps > 2 ms {100 * s.get('onboard_deadline_miss_ratio', 0.0):.2f} % "
                     f"({sched.get('onboard', '?')})")
        if s["deadline_miss_ratio"] > 0.05:
            lines.append("  this machine did not keep up with 1 kHz in real time (busy CPU?): the flight above is "
                         "not representative; --lockstep gives the same flight at whatever speed the CPU allows")
    return "\n".join(lines)


def _ms(m: Any, sd: Any) -> str:
    """mean [std], to 3 significant digits (L1's Psi on hover is ~4e-5: '0.0000' said nothing)."""
    if m is None or not math.isfinite(m):
        return "n/a"
    return f"{m:.3g} [{sd:.3g}]"


# --- the command --------------------------------------------------------------------------------


def open_dashboard(out: Path, args: argparse.Namespace) -> Any:
    """Hook for the dashboard (tools/dashboard): start it on the live bus when it is installed."""
    try:
        from geol1.tools.dashboard import live  # type: ignore[attr-defined]
    except Exception:
        print("sil: dashboard not available yet (--headless to silence)", file=sys.stderr)
        return None
    try:
        return live.start(out=out, args=args)
    except Exception as exc:  # the flight goes on without it
        print(f"sil: dashboard failed to start: {exc}", file=sys.stderr)
        return None


def build_nodes(net: Any, sc: Any, ocfg: Any, gcfg: Any, links: Any, dur: float, seed: int,
                truth_attitude: bool = False, actuator_delay: int = 1, key: Any = None) -> tuple[Any, Any, Any]:
    """(onboard, ground, plant) lockstep nodes on an in-process network (buses made in that order);
    `key` (codec.SigningKey): the ground signs, the onboard requires signed commands and setpoints."""
    from geol1.ground.node import GroundNode
    from geol1.onboard.node import OnboardNode
    from geol1.sim_plant.node import PlantNode, plant_from_scenario

    b_onboard = net.bus("quad0", "onboard")
    b_ground = net.bus("quad0", "ground")
    b_plant = net.bus("quad0", "plant")
    onboard = OnboardNode(b_onboard, ocfg, sc.vehicle, lockstep=True, link=links, truth_attitude=truth_attitude,
                          ground_period=gcfg.period, key=key)
    ground = GroundNode(b_ground, gcfg, sc.vehicle, lockstep=True, duration=dur, link=links, key=key)
    plant = PlantNode(b_plant, plant_from_scenario(sc, seed), sc.vehicle, lockstep=True, duration=dur,
                      actuator_delay=actuator_delay, truth_every=1 if truth_attitude else 4)
    return onboard, ground, plant


def check_run(args: argparse.Namespace) -> None:
    """Everything a run would reject, before any process starts or any directory is made: the
    flags' values, the `--gcs` URL, and the scenario's role sections, checked by building the
    three nodes on a throwaway in-process network (the very constructors the plant, onboard and
    ground processes run, so a bad `[plant]` section is not found only in the plant's log).
    Raises ValueError (ConfigError) naming the flag or field."""
    from geol1.ground.node import config_from_dict as ground_cfg
    from geol1.onboard.node import link_factory
    from geol1.onboard.node import config_from_dict as onboard_cfg
    from geol1.protocols.bus import InProcNetwork
    from geol1.scenario import load_scenario

    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        raise ValueError(f"--duration: must be a positive number of seconds, got {args.duration}")
    if args.seed < 0:
        raise ValueError(f"--seed: must be >= 0, got {args.seed}")
    if args.actuator_delay < 0:
        raise ValueError(f"--actuator-delay: must be >= 0 ticks, got {args.actuator_delay}")
    if args.stall_timeout is not None and not args.stall_timeout >= 0:
        raise ValueError(f"--stall-timeout: must be >= 0 s (0: off), got {args.stall_timeout}")
    if not 0 <= int(args.rt_priority or 0) <= 99:
        raise ValueError(f"--rt-priority must be in 1..99 (0: off), got {args.rt_priority}")
    if (args.lockstep or args.bus == "inproc") and args.rt_priority not in (0, RT_PRIORITY):
        print("sil: --rt-priority applies to real time only (lockstep loops poll: SCHED_FIFO would starve "
              "zenoh's threads); ignored", file=sys.stderr)
    if args.gcs and args.bus == "inproc":
        raise ValueError("--gcs needs --bus zenoh (the bridge is a session on the live bus)")
    if args.gcs:
        from geol1.protocols.gcs import check_target

        check_target(args.gcs)  # the URL, its host resolved, a udpin address free to bind
    from geol1.protocols.shell import signing_key

    signing_key(args)  # a missing or empty key file, named
    sc = load_scenario(args.scenario)
    raw = sc.section("onboard")
    if args.controller:
        raw["controller"] = args.controller
    dur = sc.duration if args.duration is None else float(args.duration)
    _, links = link_factory(args.link, sc, args.seed)
    build_nodes(InProcNetwork(), sc, onboard_cfg(raw), ground_cfg(sc.section("ground")), links, dur, args.seed,
                args.truth_attitude, args.actuator_delay)


def _key(args: argparse.Namespace) -> Any:
    from geol1.protocols.codec import SigningKey
    from geol1.protocols.shell import signing_key

    secret = signing_key(args)
    return None if secret is None else SigningKey(secret)


def run(args: argparse.Namespace) -> int:
    check_run(args)
    from geol1.scenario import load_scenario

    ctl = args.controller or load_scenario(args.scenario).section("onboard").get("controller", "l1")
    out = Path(args.out) if args.out else _fresh_run_dir(Path("runs"), f"{Path(args.scenario).stem}-{ctl}")
    out.mkdir(parents=True, exist_ok=True)
    old = [n for n in RUN_FILES if (out / n).exists()]
    if old:  # a re-used --out: the dashboard and `log` read every log there, so none may be stale
        print(f"sil: replacing the previous run's files in {out} ({', '.join(old)})", file=sys.stderr)
        for n in old:
            (out / n).unlink()
    lockstep = args.lockstep or args.bus == "inproc"
    if args.bus == "inproc" and not args.lockstep:
        print("sil: --bus inproc always runs in lockstep (sim time)", file=sys.stderr)

    last: list[float] = []  # (t, wall) of the previous progress line

    def progress(t: float, dur: float, wall: float) -> None:
        """One line per ~5 s: sim time, wall time, and the rate since the previous line (the
        whole-run ratio would count the start-up handshake, several seconds over Zenoh)."""
        if not args.quiet:
            if last and wall > last[1] and t >= last[0]:
                rate = f"RTF {(t - last[0]) / (wall - last[1]):.2f} since the last line"
            else:
                rate = "with start-up"
            try:
                print(f"sil: t = {t:6.1f} / {dur:.0f} s  ({wall:.1f} s wall, {rate})", flush=True)
            except BrokenPipeError:  # `geol1 sil | head -1`: the reader left; the flight goes on
                args.quiet = True  # (QA: it aborted the flight, exit 0, no summary.json)
                os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        last[:] = (t, wall)

    dash = None if args.headless else open_dashboard(out, args)
    from geol1.protocols.shell import StopFlag

    stop = StopFlag()  # (lock-free: an Event's set() in a handler deadlocked on a second signal)
    # SIGTERM (kill, timeout, a service manager) stops the run like Ctrl-C: every process stopped,
    # logs finished (it once left the three processes flying on)
    old_term = signal.signal(signal.SIGTERM, lambda *_: stop.set())
    try:
        try:
            if args.bus == "inproc":
                old = signal.signal(signal.SIGINT, lambda *_: stop.set())
                try:
                    res = run_inproc(args.scenario, controller=args.controller, link=args.link, seed=args.seed,
                                     duration=args.duration, out=out, truth_attitude=args.truth_attitude,
                                     actuator_delay=args.actuator_delay, progress=progress, stop=stop,
                                     key=_key(args))
                finally:
                    signal.signal(signal.SIGINT, old)
            else:
                res = run_zenoh(args.scenario, controller=args.controller, link=args.link, seed=args.seed,
                                duration=args.duration, out=out, lockstep=lockstep,
                                truth_attitude=args.truth_attitude, actuator_delay=args.actuator_delay,
                                progress=progress, stop=stop, gcs=args.gcs, stall_s=args.stall_timeout or None,
                                pin=not args.no_pin, rt_priority=args.rt_priority, key_file=args.key)
        except RuntimeError as exc:
            left = ", ".join(n for n in RUN_FILES if (out / n).exists())
            print(f"sil: {exc}\nsil: no summary.json (the run did not finish); what was written is in {out}/: "
                  f"{left or 'nothing'}", file=sys.stderr)
            return 1
        except KeyboardInterrupt:
            print(f"sil: interrupted; all processes stopped, logs closed in {out}/", file=sys.stderr)
            return 130
        interrupted = stop.is_set()  # (a signal after the flight ended does not void its summary)
        s = None if interrupted else summarize(res, out, lockstep)
        if not interrupted:
            print(table(s))
            if s.get("gcs"):
                from geol1.protocols.gcs import summary_line

                print(f"sil: {summary_line(s['gcs'])}")
            print(f"sil: logs and summary in {out}/", flush=True)
        if dash is not None and not interrupted:
            _keep_dashboard(dash, out, stop)
    finally:
        if dash is not None and hasattr(dash, "close"):
            dash.close()
        signal.signal(signal.SIGTERM, old_term)  # (only now: a SIGTERM while closing is handled too)
    if interrupted:
        print("sil: interrupted; logs closed", file=sys.stderr)
        return 130
    return 0


def _keep_dashboard(dash: Any, out: Path, stop: Any) -> None:
    """After the flight: at a terminal the dashboard (following the run directory) shows the
    finished flight until Ctrl-C (QA: it was closed with the flight, its printed URL went dead);
    elsewhere (a script, CI) it closes with the run, and says how to replay."""
    proc = getattr(dash, "proc", None)
    if not (sys.stdin.isatty() and sys.stdout.isatty()) or proc is None:
        print(f"sil: dashboard closed with the run (not a terminal); replay: geol1 dashboard --log {out}",
              file=sys.stderr)
        return
    print(f"sil: the dashboard stays at {getattr(dash, 'url', '?')} with the finished flight; Ctrl-C closes it",
          flush=True)
    old_int = signal.signal(signal.SIGINT, lambda *_: stop.set())
    try:
        while not stop.is_set() and proc.poll() is None:
            time.sleep(0.2)
    finally:
        signal.signal(signal.SIGINT, old_int)
