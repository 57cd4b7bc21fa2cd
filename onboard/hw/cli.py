"""`geol1 navio2`: the onboard process on a Raspberry Pi + Navio2 (real SPI IMU, RCIO PWM).

The same `geol1.onboard.node.OnboardNode` as `geol1 onboard` (estimator, state machine, attitude
law, mixer, Zenoh links to ground, MCAP log), with `Navio2Backend` in place of the SIL backend:
the loop is paced by the backend (1 kHz deadlines on CLOCK_MONOTONIC), never lockstep. The
`[onboard.navio2]` table of the scenario (or `--navio2 FILE`, a TOML file holding that table's
fields) configures the board; `--sysfs-root` points the RCIO files elsewhere (a fake tree, a
bench rig). Start it with the vehicle still (gyro calibration) and the RC arm switch in DISARM.
Ctrl-C / SIGTERM: motors to the disarmed pulse, logs closed.
"""

from __future__ import annotations

import argparse
import math


def add_arguments(p: argparse.ArgumentParser) -> None:
    from geol1.onboard.node import add_node_arguments

    add_node_arguments(p)
    p.add_argument("--controller", choices=("l1", "pd", "pid"), default=None)
    add_navio2_arguments(p)


def add_navio2_arguments(p: argparse.ArgumentParser) -> None:
    """The Navio2-only flags (also offered by `geol1 onboard --hw navio2`)."""
    p.add_argument("--navio2", metavar="FILE", default=None,
                   help="TOML file with [onboard.navio2] fields (overrides the scenario's table)")
    p.add_argument("--sysfs-root", default=None, help="root of the RCIO sysfs tree (default /)")
    p.add_argument("--bench", action="store_true",
                   help="bench test with propellers OFF: IMU signs, then each motor at idle (no Zenoh)")
    p.add_argument("--bench-seconds", type=float, default=10.0, help="IMU part of the bench test (s)")


def make_backend(scenario, vehicle, navio2_file: str | None = None, sysfs_root: str | None = None,
                 **kw):
    """Navio2Backend from the scenario's [onboard.navio2] table (+ file, + root override)."""
    from geol1.config import load_toml
    from geol1.onboard.hw.navio2 import backend_from_dict

    d = dict(scenario.section("onboard").get("navio2", {}) or {})
    if navio2_file:
        extra = load_toml(navio2_file)
        d.update(extra.get("onboard", {}).get("navio2", extra))
    if sysfs_root:
        d["sysfs_root"] = sysfs_root
    return backend_from_dict(d, vehicle, **kw)


def run(args: argparse.Namespace) -> int:
    import json
    from pathlib import Path

    from geol1.onboard.node import OnboardNode, config_from_dict, link_factory, run_loop
    from geol1.protocols.shell import open_process
    from geol1.scenario import load_scenario

    if args.lockstep:
        print("navio2: real hardware runs in real time; --lockstep ignored")
    sc = load_scenario(args.scenario)
    raw = sc.section("onboard")
    raw.pop("navio2", None)
    if args.controller:
        raw["controller"] = args.controller
    cfg = config_from_dict(raw)
    from geol1.protocols.codec import SigningKey
    from geol1.protocols.shell import signing_key

    secret = signing_key(args)  # (before the board starts: a bad key file stops nothing half-way)
    from geol1.config import ConfigError
    from geol1.onboard.hw.chip import ProbeError

    try:
        backend = make_backend(sc, sc.vehicle, args.navio2, args.sysfs_root)
    except ConfigError as exc:
        print(f"navio2: {exc}")
        return 2
    try:
        backend.start()  # RT knobs, RCIO check, PWM at the disarmed pulse, IMU probe + calibration
    except (OSError, ProbeError, RuntimeError) as exc:
        print(f"navio2: start-up failed: {exc}")
        try:
            backend.close()
        except OSError:
            pass
        return 1
    if args.bench:
        from geol1.onboard.hw.bench import run_bench

        res: dict = {}
        try:
            res = run_bench(backend, seconds=args.bench_seconds)
        except KeyboardInterrupt:
            res = {"interrupted": True}
        finally:
            try:
                backend.close()
            finally:  # the bench record is written even when the disarm write failed
                if args.out:
                    Path(args.out).mkdir(parents=True, exist_ok=True)
                    (Path(args.out) / "bench.json").write_text(json.dumps(res, indent=1, default=str))
        return 0
    _, links = link_factory(args.link, sc, args.seed)
    duration = 1e9 if args.duration is None or not math.isfinite(args.duration) else args.duration
    bus, rec, stop, out = open_process(args, "onboard", sc.name, metadata={"hw": "navio2"})
    node = OnboardNode(bus, cfg, sc.vehicle, lockstep=False, link=links, recorder=rec,
                       key=None if secret is None else SigningKey(secret))
    node.backend = backend
    try:
        return run_loop(node, duration, stop)
    finally:
        _shutdown(backend, node, bus, rec, out)


def _shutdown(backend, node, bus, rec, out) -> None:
    """Motors to the disarmed pulse first, then the summary, bus and log: every step runs even
    when an earlier one raises (a failed PWM write must not lose the log); the first error is
    re-raised at the end (the backend's is reported first, on stdout too)."""
    import json

    errs: list[BaseException] = []
    try:
        backend.close()
    except BaseException as exc:  # noqa: BLE001 - re-raised below, after the other steps
        print(f"navio2: shutdown: motors' disarm write failed: {exc}")
        errs.append(exc)
    try:
        summ = {**node.summary(), "navio2": backend.status()}
        if errs:
            summ["shutdown_error"] = str(errs[0])
        if out is not None:
            (out / "onboard.json").write_text(json.dumps(summ, indent=1, default=str))
    except BaseException as exc:  # noqa: BLE001
        errs.append(exc)
    for part in (bus, rec):
        if part is None:
            continue
        try:
            part.close()
        except BaseException as exc:  # noqa: BLE001
            errs.append(exc)
    if errs:
        raise errs[0]
