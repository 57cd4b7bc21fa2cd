"""`geol1 bench sil [--json FILE]`: lockstep SIL speed against the transport's own bound.

In one run, on this machine, headless, scenario circle-exp (30 s by default). Parts 1-2 run as
`--repeat` (3) ping-pong + lockstep pairs and part 3's logged run `--repeat` times; the JSON
gives the medians under the documented keys and every run under `*_runs` (this shared host's
speed swings by tens of percent within a minute: one sample is a poor estimate):

1. transport: a bare two-process Zenoh ping-pong (a HIL_SENSOR-sized frame each way, both sides
   busy-polling `Subscription.poll()` over `ZenohBus`, the same receive path the nodes use);
   `rtf_bound` = 1 ms / RTT p50: what a strict lockstep with one plant -> onboard -> plant round
   trip per 1 ms tick could reach with zero compute.
2. `rtf_zenoh_lockstep`: `geol1 sil --lockstep` over Zenoh (three OS processes). The plant's
   one-tick actuator delay lets plant and onboard compute concurrently (sim_plant/node.py), so
   this can exceed the strict bound; compute, not transport, is what limits it here.
3. `rtf_inproc`: the same nodes in one process over the in-process bus, full MCAP logging
   (written by a forked writer process, `protocols.log_writer`; `rtf_inproc_no_log` without;
   `inproc_cpu_us_per_tick`: each node's thread CPU and the writer's CPU per tick, from a 5 s
   run that measures it).
4. real time: `geol1 sil` on the wall clock (plant and onboard SCHED_FIFO when permitted, as
   `geol1 sil` runs them): the plant's 1 kHz deadline-miss ratio and period jitter p99, and the
   onboard's (its loop follows the plant's IMU stream: a miss is a gap > 2 ms between samples).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", metavar="FILE", help="write the results as JSON")
    parser.add_argument("--scenario", default="circle-exp")
    parser.add_argument("--duration", type=float, default=30.0, help="s of sim time per SIL run (30)")
    parser.add_argument("--pings", type=int, default=3000, help="ping-pong round trips per repeat (3000)")
    parser.add_argument("--repeat", type=int, default=3,
                        help="ping-pong + Zenoh lockstep pairs and in-process runs; medians reported (3)")
    parser.add_argument("--skip", default="", help="comma list of parts to skip: zenoh,inproc,realtime")
    parser.add_argument("--pong", default=None, help=argparse.SUPPRESS)


def _frame(codec, i: int) -> bytes:
    from geol1.protocols import mavlink_geol1 as d

    return codec.encode(d.MAVLink_hil_sensor_message(i + 1, 0.1, -0.2, -9.81, 0.01, -0.02, 0.03, 0.2, 0.1,
                                                     0.4, 1013.0, 0.1, 10.0, 20.0, 0x1FFF, 1))


def _pong(endpoint: str) -> int:
    from geol1.protocols.codec import Codec
    from geol1.protocols.zenoh_bus import ZenohBus, zenoh_config

    bus = ZenohBus("bench", "onboard", zenoh_config(connect=[endpoint]))
    sub = bus.subscribe("geol1/bench/plant/HIL_SENSOR", latest=False)
    key = bus.key("HIL_ACTUATOR_CONTROLS")
    frame = _frame(Codec(), 0)
    bus.publish(bus.key("HEARTBEAT"), frame)
    t_end = time.monotonic() + 300
    last_hb = time.monotonic()
    while time.monotonic() < t_end:
        s = sub.poll()
        if s is None:
            if time.monotonic() - last_hb > 0.05:
                bus.publish(bus.key("HEARTBEAT"), frame)
                last_hb = time.monotonic()
            continue
        if s.frame[:1] == b"\x00":
            break
        bus.publish(key, s.frame, s.t_pub)
    bus.close()
    return 0


def ping_pong(n: int) -> dict:
    """Round trips of a HIL_SENSOR frame between this process and a fresh child (busy-polled)."""
    import numpy as np

    from geol1.protocols.codec import Codec
    from geol1.protocols.zenoh_bus import ZenohBus, zenoh_config
    from geol1.tools.sil import free_port

    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    bus = ZenohBus("bench", "plant", zenoh_config(listen=[ep]))
    back = bus.subscribe("geol1/bench/onboard/HIL_ACTUATOR_CONTROLS", latest=False)
    hb = bus.subscribe("geol1/bench/onboard/HEARTBEAT", latest=False)
    child = subprocess.Popen([sys.executable, "-m", "geol1.tools.cli", "bench", "sil", "--pong", ep],
                             stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    key = bus.key("HIL_SENSOR")
    codec = Codec()
    t0 = time.monotonic()
    while hb.poll() is None:
        if time.monotonic() - t0 > 60 or child.poll() is not None:
            raise RuntimeError("bench sil: the pong process did not come up")
        time.sleep(0.01)
    time.sleep(0.2)
    while back.poll() is not None or hb.poll() is not None:
        pass
    rtts = []
    frames = [_frame(codec, i) for i in range(64)]
    for i in range(n + 200):
        t = time.perf_counter()
        bus.publish(key, frames[i % 64], float(i))
        while True:
            s = back.poll()
            if s is not None and s.t_pub == float(i):
                break
            if time.perf_counter() - t > 1.0:
                break
        if i >= 200:  # warm-up excluded
            rtts.append(time.perf_counter() - t)
    bus.publish(key, b"\x00" * 12, 0.0)
    try:
        child.wait(timeout=5)
    except subprocess.TimeoutExpired:
        child.kill()
    bus.close()
    r = np.asarray(rtts) * 1e6
    return {"transport_rtt_us_p50": float(np.percentile(r, 50)), "transport_rtt_us_p99": float(np.percentile(r, 99)),
            "transport_rtt_us_max": float(r.max()), "round_trips": int(r.size)}


def _median(xs: list[float]) -> float:
    ys = sorted(xs)
    m = len(ys) // 2
    return ys[m] if len(ys) % 2 else 0.5 * (ys[m - 1] + ys[m])


def host_speed_ms() -> float:
    """A fixed pure-Python workload (best of 5, ms): how fast this machine runs Python *now*.
    A shared VM's figure swings (here 3.9-6.4 ms within a minute), and every figure of this
    benchmark with it; printed at the start and the end so a reader can tell a loaded run."""
    import timeit

    return min(timeit.repeat("sum(i * i for i in range(100000))", number=10, repeat=5)) * 100.0


def run(args: argparse.Namespace) -> int:
    if args.pong:
        return _pong(args.pong)
    from geol1.tools.sil import run_inproc, run_zenoh

    skip = {s.strip() for s in args.skip.split(",") if s.strip()}
    res: dict = {"scenario": args.scenario, "duration_s": args.duration, "host_speed_ms_start": host_speed_ms()}
    print(f"bench sil: host speed {res['host_speed_ms_start']:.1f} ms (a fixed Python workload; lower is faster)",
          flush=True)
    n = max(1, int(args.repeat))
    rtts, zen, inp = [], [], []
    with tempfile.TemporaryDirectory(prefix="geol1-bench-sil-") as tmp:
        tmp = Path(tmp)
        for i in range(n):  # the bound and the lockstep side by side, n times: this host's speed swings
            print(f"bench sil: ping-pong ({args.pings} round trips) [{i + 1}/{n}] ...", flush=True)
            pp = ping_pong(args.pings)
            rtts.append(pp)
            print(f"  RTT p50 {pp['transport_rtt_us_p50']:.0f} us, p99 {pp['transport_rtt_us_p99']:.0f} us "
                  f"-> strict-lockstep bound {1000.0 / pp['transport_rtt_us_p50']:.2f}", flush=True)
            if "zenoh" in skip:
                continue
            print(f"bench sil: zenoh lockstep, three processes, {args.duration:.0f} s [{i + 1}/{n}] ...", flush=True)
            r = run_zenoh(args.scenario, out=tmp / f"zenoh{i}", duration=args.duration, lockstep=True, link="wifi",
                          seed=1, timeout=600)
            zen.append(r)
            print(f"  RTF {r['rtf']:.2f}", flush=True)
        p50s = [x["transport_rtt_us_p50"] for x in rtts]
        res.update(min(rtts, key=lambda d: abs(d["transport_rtt_us_p50"] - _median(p50s))))  # its p99, max
        res["transport_rtt_us_p50"], res["transport_rtt_us_p50_runs"] = _median(p50s), p50s
        res["rtf_bound"] = 1000.0 / res["transport_rtt_us_p50"]
        print(f"  median RTT p50 {res['transport_rtt_us_p50']:.0f} us -> bound {res['rtf_bound']:.2f}", flush=True)
        if zen:
            res["rtf_zenoh_lockstep"] = _median([r["rtf"] for r in zen])
            res["rtf_zenoh_lockstep_runs"] = [r["rtf"] for r in zen]
            mid = min(zen, key=lambda r: abs(r["rtf"] - res["rtf_zenoh_lockstep"]))
            res["zenoh_onboard_exec_p50_us"] = mid["onboard"].get("exec_p50_us", 0.0)
            res["zenoh_onboard_exec_p99_us"] = mid["onboard"].get("exec_p99_us", 0.0)
            res["zenoh_onboard_ground_held_ticks"] = mid["onboard"].get("ground_held_ticks", -1)
            res["rtf_zenoh_share_of_bound"] = res["rtf_zenoh_lockstep"] / res["rtf_bound"]
            print(f"  median lockstep RTF {res['rtf_zenoh_lockstep']:.2f} "
                  f"({100 * res['rtf_zenoh_share_of_bound']:.0f} % of the bound)", flush=True)
        if "inproc" not in skip:
            for i in range(n):
                print(f"bench sil: in-process, {args.duration:.0f} s, full MCAP logging [{i + 1}/{n}] ...", flush=True)
                r = run_inproc(args.scenario, out=tmp / f"inproc{i}", duration=args.duration, link="wifi", seed=1)
                inp.append(r["rtf"])
                print(f"  RTF {r['rtf']:.2f}", flush=True)
            res["rtf_inproc"] = _median(inp)
            res["rtf_inproc_runs"] = inp
            print(f"  median RTF {res['rtf_inproc']:.2f}", flush=True)
            r = run_inproc(args.scenario, out=None, duration=min(args.duration, 5.0), link="wifi", seed=1, log=False)
            res["rtf_inproc_no_log"] = r["rtf"]
            print(f"  RTF without logging {r['rtf']:.2f}", flush=True)
            r = run_inproc(args.scenario, out=tmp / "inproc-cpu", duration=min(args.duration, 5.0), link="wifi",
                           seed=1, cpu_breakdown=True)
            res["inproc_cpu_us_per_tick"] = r["cpu_us_per_tick"]
            print("  CPU per 1 ms tick (us; logger = the writer process, the hand-over is in the nodes' share): "
                  + ", ".join(f"{k} {v:.0f}" for k, v in r["cpu_us_per_tick"].items()), flush=True)
        if "realtime" not in skip:
            print(f"bench sil: real time, three processes, {args.duration:.0f} s ...", flush=True)
            r = run_zenoh(args.scenario, out=tmp / "rt", duration=args.duration, lockstep=False, link="wifi",
                          seed=1, timeout=args.duration * 3 + 120)
            pl = r["plant"]
            res["realtime_deadline_miss_ratio"] = pl.get("deadline_miss_ratio", float("nan"))
            res["realtime_jitter_p99_us"] = pl.get("jitter_p99_us", float("nan"))
            ob = r["onboard"]
            res["realtime_onboard_exec_p99_us"] = ob.get("exec_p99_us", float("nan"))
            res["realtime_onboard_deadline_miss_ratio"] = ob.get("deadline_miss_ratio", float("nan"))
            res["realtime_onboard_jitter_p99_us"] = ob.get("jitter_p99_us", float("nan"))
            res["realtime_scheduling"] = {n: r[n].get("scheduling", "?") for n in ("plant", "onboard", "ground")}
            print(f"  plant: deadline misses {100 * res['realtime_deadline_miss_ratio']:.2f} %, jitter p99 "
                  f"{res['realtime_jitter_p99_us']:.0f} us; onboard (IMU arrivals, a miss = a gap > 2 ms): "
                  f"{100 * res['realtime_onboard_deadline_miss_ratio']:.2f} %, jitter p99 "
                  f"{res['realtime_onboard_jitter_p99_us']:.0f} us; scheduling "
                  + ", ".join(f"{n} {v}" for n, v in res["realtime_scheduling"].items()), flush=True)
    res["host_speed_ms_end"] = host_speed_ms()
    print(f"bench sil: host speed at the end {res['host_speed_ms_end']:.1f} ms", flush=True)
    print(json.dumps(res, indent=1))
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=1))
    return 0
