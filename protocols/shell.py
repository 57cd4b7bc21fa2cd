"""What every process shell (`geol1 plant|onboard|ground`) opens the same way.

The Zenoh session from the shared command-line flags (`--zenoh-config FILE`, else peer mode
listening on `--listen` / the interface facing `--connect` / 127.0.0.1, and connecting to
`--connect`; `zenoh_bus.zenoh_config`), refused when another process of the same vehicle and
role is already on the bus; the process's own MCAP log in `--out` (unless `--no-log`), opened
after the bus; SIGINT/SIGTERM turned into a stop flag the loop polls (`StopFlag`: no lock in
the handler); optionally SCHED_FIFO (`--rt-priority N`, what `geol1 sil` asks for in real
time); the MAVLink signing key of `--key FILE` (`signing_key`).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from geol1.config import arg_number
from geol1.protocols.mcap_log import McapLogger
from geol1.protocols.rt import policy, try_realtime
from geol1.protocols.zenoh_bus import ZenohBus, config_from_args


def add_process_arguments(
    p: argparse.ArgumentParser,
    *,
    lockstep_help: str = "advance on the plant's ticks (sim time)",
    link_help: str = "WiFi link profile for ground<->onboard (default: scenario's or ideal)",
) -> None:
    """Flags every process shell shares (scenario, time, output, Zenoh transport)."""
    p.add_argument("--scenario", default="hover", help="scenario name or TOML file (default hover)")
    p.add_argument("--lockstep", action="store_true", help=lockstep_help)
    p.add_argument("--link", default=None, help=link_help)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--duration", type=arg_number(what="a number of seconds"), default=None,
                   help="s of sim time (default: the scenario's)")
    p.add_argument("--out", default=None, help="directory for this process's MCAP log and summary JSON")
    p.add_argument("--vehicle-id", default="quad0", help="key chunk of this vehicle (geol1/<id>/...)")
    p.add_argument("--no-log", action="store_true", help="no MCAP of this process (geol1 sil logs centrally)")
    p.add_argument("--no-poses", action="store_true",
                   help="no Foxglove pose channels in this process's MCAP (geol1 sil derives them when it merges the logs)")
    p.add_argument("--rt-priority", type=int, default=0, metavar="N",
                   help="SCHED_FIFO priority 1-99 for this process and its zenoh threads (0: off, the default); "
                        "needs root or CAP_SYS_NICE, else a message and the run goes on")
    p.add_argument("--key", metavar="FILE", default=None,
                   help="MAVLink 2 signing key file: 64 hex characters, 32 raw bytes, or a passphrase "
                        "(its SHA-256, as MAVProxy's `signing setup`); default: no signing")
    g = p.add_argument_group("transport (Zenoh)")
    g.add_argument("--zenoh-config", metavar="FILE",
                   help="Zenoh JSON5 config (replaces the default; --listen/--connect override its endpoints)")
    g.add_argument("--zenoh-cpus", default=None, metavar="LIST",
                   help="CPUs (comma list) for this process's zenoh threads; the main thread keeps its own "
                        "(geol1 sil --lockstep on 2 CPUs: see tools.sil.zenoh_cpu_plan)")
    g.add_argument("--listen", action="append", default=None, metavar="ENDPOINT",
                   help="listen endpoint, e.g. tcp/127.0.0.1:7447 (repeatable; default: port 0 on the interface "
                        "facing the --connect endpoints, tcp/127.0.0.1:0 without any)")
    g.add_argument("--connect", action="append", default=None, metavar="ENDPOINT",
                   help="endpoint of a peer or router to connect to, e.g. tcp/10.0.0.2:7447 (repeatable)")


def signing_key(args: argparse.Namespace) -> bytes | None:
    """The 32-byte MAVLink 2 signing secret of `--key FILE` (`codec.SigningKey.from_file`, the
    loader the dashboard's --key uses), or None without the flag. A missing, unreadable or empty
    file is a ValueError naming the flag and the file."""
    from geol1.protocols.codec import SigningKey

    path = getattr(args, "key", None)
    if not path:
        return None
    try:
        return SigningKey.from_file(path).secret
    except OSError as exc:
        raise ValueError(f"--key {path}: cannot read the signing key: {exc.strerror or exc}") from None
    except ValueError as exc:
        raise ValueError(f"--key {path}: {exc}") from None


def link_factory(profile_name: str | None, scenario: Any, seed: int):
    """(profile, direction name -> seeded LinkEmulator): the profile from --link, else the
    scenario's [link] table, else ideal."""
    from geol1.protocols.link import LinkEmulator, get_profile, profile_from_dict

    sec = scenario.section("link")
    if profile_name is not None:
        prof = get_profile(profile_name)
    elif sec:
        prof = profile_from_dict(sec, "link")
    else:
        prof = get_profile("ideal")
    return prof, (lambda direction: LinkEmulator(prof, seed, direction))


def open_process(
    args: argparse.Namespace, process: str, scenario_name: str, metadata: dict[str, str] | None = None
) -> tuple[ZenohBus, McapLogger | None, StopFlag, Path | None]:
    """(bus, recorder or None, stop flag (`StopFlag`: SIGINT/SIGTERM set it), output directory or
    None) for one process; `metadata` is added to the log's (scenario, seed)."""
    zcfg = config_from_args(args)  # (bad endpoints and files: ValueErrors naming the flag)
    # the handlers before the bus: a signal while the session opens (or waits for another holder
    # of its token) stops the run at its first loop, the log closed, instead of a KeyboardInterrupt
    stop = stop_on_signals()
    cpus = parse_cpus(getattr(args, "zenoh_cpus", None), "--zenoh-cpus")
    prio = int(getattr(args, "rt_priority", 0) or 0)
    if prio and not 1 <= prio <= 99:
        raise ValueError(f"--rt-priority must be in 1..99 (0: off), got {prio}")
    out = Path(args.out) if args.out else None
    rt = False
    if prio:  # before zenoh.open: its runtime threads inherit the policy (protocols.rt)
        rt = try_realtime(prio)
        print(f"{process}: SCHED_FIFO {prio}" if rt else
              f"{process}: SCHED_FIFO {prio} refused (needs root or CAP_SYS_NICE); normal scheduling", flush=True)
    # the bus before the log: a second process of this vehicle and role is refused before it
    # truncates the running one's <out>/<process>.mcap
    bus = open_bus(args.vehicle_id, process, zcfg, cpus)
    rec = None
    try:
        if out is not None:  # (after the bus: a refused second process leaves no empty directory)
            out.mkdir(parents=True, exist_ok=True)
        if out is not None and not getattr(args, "no_log", False):
            if rt:  # the log's flush thread (it inherits the policy) runs at normal scheduling
                os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
            try:
                rec = McapLogger(out / f"{process}.mcap", poses=not getattr(args, "no_poses", False),
                                 metadata={"scenario": scenario_name, "seed": str(args.seed), **(metadata or {})})
            finally:
                if rt:
                    try_realtime(prio)
    except BaseException:
        bus.close()
        raise
    return bus, rec, stop, out


class StopFlag:
    """A stop request a signal handler may set: `set()` is one attribute store, no lock.

    `threading.Event.set` takes its Condition's lock; a second signal arriving while the first
    handler holds it runs the handler again inside it, which blocks on that same lock for ever
    (two quick Ctrl-Cs hung a process: QA, py-spy Event.set -> handler -> Event.set). The reads
    are an Event's: `is_set()`, and `wait(timeout)`, which polls every `POLL_S` (a sleep the
    signal interrupts, its handler run, the sleep resumed) and needs no lock either."""

    POLL_S = 0.02
    __slots__ = ("_set",)

    def __init__(self) -> None:
        self._set = False

    def set(self) -> None:
        self._set = True

    def is_set(self) -> bool:
        return self._set

    def wait(self, timeout: float | None = None) -> bool:
        end = None if timeout is None else time.monotonic() + max(0.0, timeout)
        while not self._set:
            left = self.POLL_S if end is None else min(self.POLL_S, end - time.monotonic())
            if left <= 0:
                break
            time.sleep(left)
        return self._set


def refuse_time_mode_clash(process: str, node: Any) -> int:
    """A peer runs the other time mode (`node.clash`, keys.mode_clash): say so, keep heartbeating
    for CLASH_LINGER_S (peers still opening their sessions hear this process's mode too) and
    return the exit code 2."""
    from geol1.protocols.keys import CLASH_LINGER_S

    print(f"{process}: error: {node.clash}", file=sys.stderr, flush=True)
    for _ in range(int(CLASH_LINGER_S / 0.05)):
        time.sleep(0.05)
        node.startup_heartbeat()
    return 2


def stop_on_signals(signals: tuple[int, ...] = (signal.SIGINT, signal.SIGTERM)) -> StopFlag:
    """A `StopFlag` that SIGINT and SIGTERM set (from the main thread: Python's rule)."""
    stop = StopFlag()

    def handler(signum: int, frame: Any) -> None:  # no lock, no I/O: safe when re-entered
        stop.set()

    for sig in signals:
        signal.signal(sig, handler)
    return stop


def parse_cpus(text: str | None, what: str) -> set[int] | None:
    """"0,2" -> {0, 2}; None or "" -> None. A bad list names the flag."""
    if not text:
        return None
    try:
        cpus = {int(c) for c in text.split(",") if c.strip()}
    except ValueError:
        raise ValueError(f"{what}: a comma list of CPU numbers, got {text!r}") from None
    if not cpus or min(cpus) < 0:
        raise ValueError(f"{what}: a comma list of CPU numbers, got {text!r}")
    return cpus


def open_bus(vehicle: str, process: str, zcfg: Any, zenoh_cpus: set[int] | None = None, *,
             exclusive: bool = True) -> ZenohBus:
    """The process's `ZenohBus`, refused (`exclusive`, ValueError) when another process of this
    vehicle and role is already on the bus (`ZenohBus(exclusive=True)`); with `zenoh_cpus`, zenoh's threads (created as the session opens,
    inheriting the opening thread's CPU mask) run there while the main thread keeps its CPUs.
    Why (tools.sil.zenoh_cpu_plan): on this 2-CPU VM a frame that wakes a thread on the other
    CPU costs ~20 us of the waker's time, and a process's own TX thread on its CPU preempts it on
    every put."""
    if not zenoh_cpus or not hasattr(os, "sched_setaffinity"):
        return ZenohBus(vehicle, process, zcfg, exclusive=exclusive)
    main = os.sched_getaffinity(0)
    try:
        os.sched_setaffinity(0, zenoh_cpus)
    except OSError as exc:
        raise ValueError(f"--zenoh-cpus: cannot run on CPUs {sorted(zenoh_cpus)}: {exc}") from None
    try:
        bus = ZenohBus(vehicle, process, zcfg, exclusive=exclusive)
    finally:
        os.sched_setaffinity(0, main)
    bus.zenoh_cpus = sorted(zenoh_cpus)  # type: ignore[attr-defined]  (for the summary)
    return bus


def close_process(bus: ZenohBus, rec: McapLogger | None, out: Path | None, process: str,
                  summary: dict) -> None:
    """Let the last frames leave, close the session, the log and write `<out>/<process>.json`.

    The log and the summary come first-class: a session whose close fails (zenoh's "close
    operation timed out" when a peer is stopped) is reported on stderr and re-raised only after
    both are written, so the process still leaves a finished log and its summary."""
    time.sleep(0.1)  # let the transport send the last frames before the session closes
    err: Exception | None = None
    try:
        bus.close()
    except Exception as exc:  # noqa: BLE001 -- reported below, after the log and summary
        err = exc
        print(f"{process}: closing the zenoh session failed: {type(exc).__name__}: {exc}", file=sys.stderr, flush=True)
    try:
        if rec is not None:
            rec.close()
    finally:
        if out is not None:
            cpus = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
            summary = {**summary, "scheduling": policy(), "cpus": cpus, "zenoh_cpus": getattr(bus, "zenoh_cpus", [])}
            (out / f"{process}.json").write_text(json.dumps(summary, indent=1))
    if err is not None:
        raise err


def watch_peer(bus: ZenohBus, process: str) -> Callable[[], bool]:
    """A callable: False once `process`'s liveliness token, after being seen, has disappeared
    (its session closed or its process died: zenoh drops the token)."""
    state = {"seen": False, "gone": False}

    def cb(key: str, alive: bool) -> None:
        if alive:
            state["seen"] = True
        elif state["seen"]:
            state["gone"] = True

    bus.watch_alive(f"geol1/{bus.vehicle}/{process}/alive", cb)
    return lambda: not state["gone"]


END_PEER_GONE = 3  # exit code: the process's peer went away mid-flight (`end_code`)


def end_code(process: str, stopped: bool, done: bool, t: float, duration: float, peer: str = "plant") -> int:
    """The exit code of a process whose loop ended: 0 at the run's end (done, or within the last
    0.1 s: a real-time process may miss the very last frame), 130 when stopped by a signal, else
    `peer` went away mid-flight (the plant, the clock; for the lockstep plant, the onboard whose
    actuator frames it waits for): said on stderr and 3, so that a supervisor cannot take it for
    a finished run (it exited 0 silently, or the lockstep plant waited for ever)."""
    if done or t >= duration - 0.1:
        return 0
    if stopped:
        return 130
    print(f"{process}: the {peer} went away at t = {t:.3f} s, before the run's end ({duration:g} s)",
          file=sys.stderr, flush=True)
    return END_PEER_GONE
