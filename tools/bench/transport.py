"""`geol1 bench transport [--json FILE]`: two-process Zenoh latency, codec cost, MCAP write rate.

Zenoh: the parent publishes HIL_SENSOR frames (full payload: a 77-byte MAVLink 2 frame) at `--rate`
Hz for `--seconds` on the control link class (REAL_TIME, express, QoS lanes on) through a
`ZenohBus`; a child OS process (a fresh interpreter via `subprocess`) receives through a
`ZenohBus` FIFO subscription. Both buses use `time.monotonic` as their clock, so the publish time
in each sample's attachment and the child's receive time are on the one CLOCK_MONOTONIC of the
machine: the latency is **one-way, measured directly** (not RTT/2), and includes our Python
receive path (`Subscription.recv` -> `Sample`). Loss = frames sent in the timed window minus
distinct sequence numbers received.

How the target is met on a loaded 2-core VM (measured, FACTS.md has the earlier numbers):
* both processes are pinned to one CPU (`rt.pin_cpu`): a cross-core wake-up costs ~100 us per hop
  here; on one core the hand-over is a same-core preemption (p50 ~50-65 us vs ~130-150 us);
* SCHED_FIFO (`rt.try_realtime`, before `zenoh.open` so zenoh's threads inherit it, at 30 in the
  receiver and 20 in the sender, the receiving loop itself at 10): the other helpers' processes
  cannot delay the transport (p99 ~0.3 ms instead of ~4 ms);
* the receiver polls zenoh's FifoChannel with `try_recv()` (no callback, no thread wake-up) but
  naps 60 us after every 0.6 ms of polling, which keeps a SCHED_FIFO thread clear of the kernel's
  95 % RT throttle (pure spinning at FIFO stalled 50 ms once a second: p99 30 ms);
* zenoh's TX queues are 16 batches per priority (`zenoh_config`): the default 2 dropped express
  frames whenever the TX thread was descheduled for ~2 ms.
`--no-pin`, `--no-rt`, `--receiver callback|spin`, `--lowlatency` measure the alternatives; the
default run also reports an unpinned comparison (`zenoh_unpinned_*`, shorter).

Codec: encode + decode of one HIL_SENSOR frame through `Codec`, mean us.
MCAP: `McapLogger.record` of bus frames (decode + JSON + chunked zstd write), messages per s.

Per frame (`frame_*`, CPU us by `time.thread_time`, best of 5 repetitions of many frames; the
lockstep SIL's hot path): `Codec.decode` (with value checks), `Codec.encode`, `Codec.pack`
(message + encode), in-process publish + deliver + poll per subscriber, and `McapLogger.record`
(incl. the foxglove poses) over the SIL's per-tick traffic mix. Each next to its pymavlink /
object-path baseline measured in the same run (`*_baseline_us`, `*_speedup`): the codec with its
compiled fast paths off (`Codec._fast = False`: pymavlink's decode and pack) and the logger on
its object path (a `McapLogger` subclass with `_fast = False`: mcap's own writer, that pymavlink
codec). `--frames-only` runs just these.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", metavar="FILE", help="write the results as JSON")
    parser.add_argument("--seconds", type=float, default=10.0, help="timed window (s), default 10")
    parser.add_argument("--rate", type=float, default=1000.0, help="publish rate (Hz), default 1000")
    parser.add_argument("--mcap-messages", type=int, default=50_000)
    parser.add_argument("--no-rt", dest="rt", action="store_false",
                        help="do not try SCHED_FIFO for the two bench processes")
    parser.add_argument("--receiver", choices=("callback", "recv", "spin"), default="recv",
                        help="recv (default): Subscription.recv, polling try_recv with a 60 us nap "
                             "every 0.6 ms; callback: zenoh callback subscription; spin: busy-poll")
    parser.add_argument("--no-compare", dest="compare", action="store_false",
                        help="skip the short unpinned comparison run")
    parser.add_argument("--cpu", type=int, default=None,
                        help="pin both processes to this CPU (default: the last one)")
    parser.add_argument("--no-pin", dest="pin", action="store_false",
                        help="let the scheduler place the two processes (usually on different cores)")
    parser.add_argument("--lowlatency", action="store_true",
                        help="zenoh lowlatency transport (no QoS lanes) instead of the default")
    parser.add_argument("--frames-only", action="store_true",
                        help="only the per-frame CPU figures (codec, in-process bus, logger); no Zenoh")
    parser.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--port", type=int, default=0, help=argparse.SUPPRESS)
    parser.add_argument("--expect", type=int, default=0, help=argparse.SUPPRESS)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _hil_sensor(codec, seq: int) -> bytes:
    # all fields non-zero so MAVLink 2 payload truncation keeps the full 65+1 bytes
    return codec.pack("HIL_SENSOR", time_usec=seq + 1, xacc=0.1, yacc=-0.2, zacc=-9.81, xgyro=0.01,
                      ygyro=-0.02, zgyro=0.03, xmag=0.2, ymag=0.1, zmag=0.4, abs_pressure=1013.0,
                      diff_pressure=0.1, pressure_alt=10.0, temperature=20.0, fields_updated=0x1FFF,
                      id=1)


def _child(args: argparse.Namespace) -> int:
    """Receiver: record one-way delays by sequence number, print them as JSON at the end."""
    from geol1.protocols.codec import Codec
    from geol1.protocols.rt import pin_cpu, try_realtime
    from geol1.protocols.zenoh_bus import ZenohBus, zenoh_config

    if args.pin and args.cpu is not None:
        pin_cpu(args.cpu)
    if args.rt:  # zenoh's threads (created by open) inherit FIFO 30, above our own loop's 10
        try_realtime(30)
    bus = ZenohBus("bench", "rx", zenoh_config(listen=[f"tcp/127.0.0.1:{args.port}"], lowlatency=args.lowlatency),
                   clock=time.monotonic, capacity=1 << 16)
    if args.rt:
        try_realtime(10)
    codec = Codec(validate=False)
    seen: dict[int, float] = {}
    done = threading.Event()

    def on_frame(frame: bytes, t_pub: float, t_rx: float) -> None:
        m = codec.decode(frame)
        if m is None:
            return
        seq = int(m.time_usec) - 1
        if seq < 0:  # warm-up frames
            return
        if seq >= 1_000_000_000:  # end marker
            done.set()
            return
        if seq not in seen:
            seen[seq] = t_rx - t_pub

    key = "geol1/bench/tx/HIL_SENSOR"
    if args.receiver == "callback":
        bus.subscribe(key, latest=False, callback=lambda s: on_frame(s.frame, s.t_pub, time.monotonic()))
        print("ready", flush=True)
        done.wait()
        time.sleep(0.2)
    else:
        sub = bus.subscribe(key, latest=False)
        print("ready", flush=True)
        deadline = None
        while deadline is None or time.monotonic() < deadline:
            if args.receiver == "spin":
                s = sub.poll()
            else:  # spin 0.6 ms, nap 60 us: ~90 % < the kernel's 95 % RT throttle
                s = sub.recv(0.05, spin_s=6e-4, nap_s=6e-5, cycle=True)
            if s is None:
                continue
            on_frame(s.frame, s.t_pub, time.monotonic())
            if done.is_set() and deadline is None:
                deadline = time.monotonic() + 0.2
    bus.close()
    json.dump({"delays": [seen.get(i) for i in range(args.expect)]}, sys.stdout)
    sys.stdout.write("\n")
    sys.stdout.flush()
    return 0


def _zenoh(args: argparse.Namespace) -> dict:
    import numpy as np

    from geol1.protocols.codec import Codec
    from geol1.protocols.rt import pin_cpu, policy, try_realtime
    from geol1.protocols.zenoh_bus import ZenohBus, zenoh_config

    port = free_port()
    n = int(round(args.seconds * args.rate))
    rt = try_realtime(20) if args.rt else False
    cpu = (args.cpu if args.cpu is not None else max(_ALL_CPUS)) if args.pin else None
    # one core only helps when the receiver's polling cannot starve the sender, i.e. with
    # SCHED_FIFO (or when asked for explicitly with --cpu)
    pinned = pin_cpu(cpu) if cpu is not None and (rt or args.cpu is not None) else False
    if not pinned:
        cpu = None
        pin_cpu(_ALL_CPUS)  # undo an earlier pinned run (the child inherits our affinity)
    extra = (["--receiver", args.receiver] + ([] if args.rt else ["--no-rt"])
             + (["--lowlatency"] if args.lowlatency else [])
             + (["--cpu", str(cpu)] if pinned else ["--no-pin"]))
    child = subprocess.Popen(
        [sys.executable, "-m", "geol1.tools.bench.transport", "--child", "--port", str(port),
         "--expect", str(n), *extra],
        stdout=subprocess.PIPE, text=True, env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    try:
        line = child.stdout.readline()
        if line.strip() != "ready":
            raise RuntimeError(f"bench child failed to start: {line!r}")
        bus = ZenohBus("bench", "tx", zenoh_config(connect=[f"tcp/127.0.0.1:{port}"], listen=[], lowlatency=args.lowlatency),
                       clock=time.monotonic)
        codec = Codec(validate=False)
        key = "geol1/bench/tx/HIL_SENSOR"
        warm = codec.pack("HIL_SENSOR", time_usec=0, xacc=1.0)
        # warm-up: 1 s of traffic so the route, the publisher and both interpreters are hot
        t_end = time.monotonic() + 1.0
        while time.monotonic() < t_end:
            bus.publish(key, warm)
            time.sleep(1.0 / args.rate)
        frames = [_hil_sensor(codec, i) for i in range(n)]
        period = 1.0 / args.rate
        t0 = time.monotonic() + 0.01
        late = 0
        for i, f in enumerate(frames):
            t_next = t0 + i * period
            dt = t_next - time.monotonic()
            if dt > 0:
                time.sleep(dt)
            else:
                late += 1
            bus.publish(key, f)
        bus.publish(key, codec.pack("HIL_SENSOR", time_usec=1_000_000_001))
        out, _ = child.communicate(timeout=60)
        bus.close()
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()
    delays = json.loads(out.strip().splitlines()[-1])["delays"]
    got = np.array([d for d in delays if d is not None]) * 1e6
    lost = n - len(got)
    return {
        "zenoh_frames": n,
        "zenoh_frame_bytes": len(frames[0]),
        "zenoh_rate_hz": args.rate,
        "zenoh_p50_us": round(float(np.percentile(got, 50)), 1),
        "zenoh_p90_us": round(float(np.percentile(got, 90)), 1),
        "zenoh_p99_us": round(float(np.percentile(got, 99)), 1),
        "zenoh_p999_us": round(float(np.percentile(got, 99.9)), 1),
        "zenoh_max_us": round(float(np.max(got)), 1),
        "zenoh_mean_us": round(float(np.mean(got)), 1),
        "zenoh_lost": int(lost),
        "zenoh_sender_late": late,
        "zenoh_latency_kind": "one-way, CLOCK_MONOTONIC shared by both processes",
        "zenoh_scheduling": policy() if rt else "SCHED_OTHER (SCHED_FIFO not used)",
        "zenoh_receiver": args.receiver,
        "zenoh_cpu_affinity": f"both processes on CPU {cpu}" if pinned else "not pinned",
        "zenoh_transport": "lowlatency (no QoS lanes)" if args.lowlatency else "default (QoS lanes)",
    }


def _codec() -> dict:
    from geol1.protocols.codec import Codec

    c = Codec()
    f = _hil_sensor(c, 1)
    m = c.decode(f)
    n = 20_000
    t0 = time.perf_counter()
    for _ in range(n):
        c.decode(c.encode(m))
    t_rt = (time.perf_counter() - t0) / n
    t0 = time.perf_counter()
    for _ in range(n):
        c.encode(m)
    t_enc = (time.perf_counter() - t0) / n
    return {"codec_us": round(t_rt * 1e6, 2), "codec_encode_us": round(t_enc * 1e6, 2),
            "codec_decode_us": round((t_rt - t_enc) * 1e6, 2)}


def _mcap(n: int) -> dict:
    from geol1.protocols.codec import Codec
    from geol1.protocols.mcap_log import McapLogger

    c = Codec()
    frames = [("geol1/bench/plant/HIL_SENSOR", _hil_sensor(c, i)) for i in range(256)]
    frames += [("geol1/bench/onboard/GEOL1_L1_TELEMETRY",
                c.pack("GEOL1_L1_TELEMETRY", time_usec=i, q_hat=[1, 0, 0, 0], q_d=[1, 0, 0, 0],
                       theta_hat=[0.1, 0.2, 0.3], Psi=0.01)) for i in range(256)]
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "bench.mcap"
        log = McapLogger(path)
        t0 = time.perf_counter()
        for i in range(n):
            k, f = frames[i % len(frames)]
            log.record(k, f, log_time_ns=1_000_000 * i, publish_time_ns=1_000_000 * i)
        log.close()
        dt = time.perf_counter() - t0
        size = path.stat().st_size
    return {"mcap_msgs_per_s": round(n / dt), "mcap_messages": n, "mcap_bytes": size}


# the lockstep SIL's traffic per 1 ms tick (circle-exp): name, publisher, every k ticks
_SIL_MIX = (("HIL_SENSOR", "plant", 1), ("HIL_ACTUATOR_CONTROLS", "onboard", 1), ("ATT_POS_MOCAP", "plant", 4),
            ("LOCAL_POSITION_NED", "plant", 4), ("HIL_STATE_QUATERNION", "plant", 4),
            ("ATT_POS_MOCAP", "ground", 8), ("LOCAL_POSITION_NED", "ground", 8),
            ("GEOL1_THRUST_SETPOINT", "ground", 8), ("POSITION_TARGET_LOCAL_NED", "ground", 8),
            ("ATTITUDE_QUATERNION", "onboard", 10), ("GEOL1_L1_TELEMETRY", "onboard", 10))


def _cpu_us(fn, n: int, reps: int = 5) -> float:
    """Best-of-`reps` CPU time of `fn()` in us per call (`n` calls per repetition)."""
    fn()
    best = float("inf")
    for _ in range(reps):
        t0 = time.thread_time()
        for _ in range(n):
            fn()
        best = min(best, time.thread_time() - t0)
    return best / n * 1e6


def _sil_frames(codec) -> list[tuple[str, bytes]]:
    """One second of the SIL's traffic (1000 ticks) as (key, frame), realistic values."""
    import math

    out = []
    for i in range(1000):
        t = i * 1e-3
        c, s_ = math.cos(t), math.sin(t)
        q = [math.cos(0.1 * t), 0.0, 0.0, math.sin(0.1 * t)]
        vals = {
            "HIL_SENSOR": dict(time_usec=i * 1000, xacc=0.1 * s_, yacc=-0.2 * c, zacc=-9.81, xgyro=0.01 * c,
                               ygyro=-0.02, zgyro=0.03 * s_, fields_updated=0x3F),
            "HIL_ACTUATOR_CONTROLS": dict(time_usec=i * 1000, controls=[0.4 + 0.01 * s_] * 4 + [0.0] * 12, mode=129),
            "ATT_POS_MOCAP": dict(time_usec=i * 1000, q=q, x=c, y=s_ - 1.0, z=-1.5),
            "LOCAL_POSITION_NED": dict(time_boot_ms=i, x=c, y=s_ - 1.0, z=-1.5, vx=-s_, vy=c, vz=0.01),
            "HIL_STATE_QUATERNION": dict(time_usec=i * 1000, attitude_quaternion=q, rollspeed=0.01,
                                         pitchspeed=-0.02, yawspeed=0.1, xacc=12, yacc=-3, zacc=-1000),
            "GEOL1_THRUST_SETPOINT": dict(time_usec=i * 1000, seq=i // 8, F=[0.1 * c, 0.1 * s_, -11.1], psi=0.0,
                                          Omega_d=[0.0, 0.0, 0.1], dOmega_d=[0.0, 0.0, 0.0], q_d=q),
            "POSITION_TARGET_LOCAL_NED": dict(time_boot_ms=i, x=c, y=s_ - 1.0, z=-1.5, vx=-s_, vy=c, afx=-c, afy=-s_),
            "ATTITUDE_QUATERNION": dict(time_boot_ms=i, q1=q[0], q2=q[1], q3=q[2], q4=q[3], rollspeed=0.01),
            "GEOL1_L1_TELEMETRY": dict(time_usec=i * 1000, theta_hat=[0.01, 0.02, -0.03], theta_f=[0.01, 0.02, -0.03],
                                       Psi=1e-4, e_R=[1e-3, -2e-3, 3e-4], q_hat=q, q_d=q, M=[0.01, 0.0, -0.02], f=11.1),
        }
        for name, proc, k in _SIL_MIX:
            if i % k == 0:
                out.append((f"geol1/bench/{proc}/{name}", codec.pack(name, **vals[name])))
    return out


def _per_frame() -> dict:
    """CPU us per frame of the lockstep hot path, fast paths vs the pymavlink baseline."""
    from geol1.protocols.bus import InProcNetwork
    from geol1.protocols.codec import Codec
    from geol1.protocols.mcap_log import McapLogger

    fast, ref = Codec(), Codec()
    ref._fast = False
    frames = _sil_frames(fast)
    ticks = 1000
    res: dict = {"frame_mix": f"{len(frames)} frames per 1000 SIL ticks ({len(frames) / ticks:.2f} per tick)"}
    msgs = [fast.decode(f) for _, f in frames]
    named = [(m.msgname, {f: getattr(m, f) for f in m.fieldnames}) for m in msgs]

    def cycle(seq):
        while True:
            yield from seq

    n = len(frames)
    cases = {
        "decode": lambda c: (lambda it=cycle([f for _, f in frames]): c.decode(next(it))),
        "encode": lambda c: (lambda it=cycle(msgs): c.encode(next(it))),
        # the baseline builds with the interpreted `Codec._message_ref` (what `message` was)
        "pack": lambda c: (lambda it=cycle(named): (lambda nv: c.encode(
            (Codec._message_ref if c is ref else c.message)(nv[0], **nv[1])))(next(it))),
    }
    for label, make in cases.items():
        t_fast, t_ref = _cpu_us(make(fast), 2 * n), _cpu_us(make(ref), 2 * n)
        res[f"frame_{label}_us"] = round(t_fast, 2)
        res[f"frame_{label}_baseline_us"] = round(t_ref, 2)
        res[f"frame_{label}_speedup"] = round(t_ref / t_fast, 2)

    # in-process bus: one publisher, 4 buses with the SIL's kind of subscriptions, 1 receiving
    net = InProcNetwork()
    pub = net.bus("bench", "plant")
    for proc in ("onboard", "ground", "logger", "gcs"):
        b = net.bus("bench", proc)
        for name in ("HEARTBEAT", "COMMAND_LONG", "STATUSTEXT", "GEOL1_THRUST_SETPOINT"):
            b.subscribe(f"geol1/bench/*/{name}")
    rx = net.bus("bench", "onboard").subscribe("geol1/bench/plant/HIL_SENSOR", latest=False)
    key, f0 = frames[0]

    def pub_poll():
        pub.publish(key, f0)
        rx.poll()

    res["frame_inproc_publish_deliver_poll_us"] = round(_cpu_us(pub_poll, 20_000), 2)

    # the logger over the SIL mix (incl. foxglove poses), fast vs object path + pymavlink codec
    class RefLogger(McapLogger):
        _fast = False  # object path, mcap's own writer

    def log_cost(fast_path: bool) -> float:
        with tempfile.TemporaryDirectory() as d:
            log = (McapLogger if fast_path else RefLogger)(Path(d) / "bench.mcap", timer=False)
            log._codec._fast = fast_path
            i = [0]

            def rec():
                k, f = frames[i[0] % n]
                i[0] += 1
                log.record(k, f, 1_000_000 * i[0], 1_000_000 * i[0])

            t = _cpu_us(rec, 2 * n, reps=3)
            log.close()
            return t

    t_fast, t_ref = log_cost(True), log_cost(False)
    res["frame_mcap_record_us"] = round(t_fast, 2)
    res["frame_mcap_record_baseline_us"] = round(t_ref, 2)
    res["frame_mcap_record_speedup"] = round(t_ref / t_fast, 2)
    res["tick_mcap_record_us"] = round(t_fast * n / ticks, 1)
    res["frame_targets"] = "decode<=4 encode<=4 inproc<=5/subscriber mcap_record<=20 us"
    return res


_ALL_CPUS = os.sched_getaffinity(0)


def run(args: argparse.Namespace) -> int:
    if args.child:
        return _child(args)
    if not args.seconds > 0 or not args.rate > 0 or args.mcap_messages < 1:
        raise ValueError(f"--seconds and --rate must be > 0 and --mcap-messages >= 1, got {args.seconds}, "
                         f"{args.rate}, {args.mcap_messages}")
    if args.cpu is not None and hasattr(os, "sched_getaffinity") and args.cpu not in os.sched_getaffinity(0):
        raise ValueError(f"--cpu {args.cpu}: not one of this process's CPUs {sorted(os.sched_getaffinity(0))}")
    from geol1.protocols.rt import policy

    res: dict = {"machine_load_1min": round(os.getloadavg()[0], 2), "cpus": os.cpu_count()}
    if args.frames_only:
        res.update(_per_frame())
        for k, v in res.items():
            print(f"{k:>36}: {v}")
        if args.json:
            Path(args.json).write_text(json.dumps(res, indent=2) + "\n")
        return 0
    res.update(_zenoh(args))
    # the CPU-bound parts run in the pinned SCHED_FIFO state the latency run left (other helpers'
    # processes then cannot take the CPU mid-measurement: these numbers are the code's cost)
    res["codec_mcap_scheduling"] = policy()
    res.update(_codec())
    res.update(_mcap(args.mcap_messages))
    res.update(_per_frame())
    if args.compare and args.pin:
        other = argparse.Namespace(**{**vars(args), "pin": False, "seconds": min(args.seconds, 3.0)})
        res.update({k.replace("zenoh_", "zenoh_unpinned_"): v for k, v in _zenoh(other).items()
                    if k in ("zenoh_p50_us", "zenoh_p99_us", "zenoh_max_us", "zenoh_lost")})
    for k, v in res.items():
        print(f"{k:>36}: {v}")
    goal = res["zenoh_p50_us"] <= 150 and res["zenoh_p99_us"] <= 1000 and res["zenoh_lost"] == 0
    print(f"{'targets':>36}: p50<=150us p99<=1000us lost=0 -> {'met' if goal else 'NOT met'}")
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    p = argparse.ArgumentParser()
    add_arguments(p)
    sys.exit(run(p.parse_args()))
