"""`geol1 router`: a Zenoh session in router mode (zenohd is not on PyPI).

For a vehicle on WiFi and a ground laptop: run the router on the vehicle (or the laptop), and give
every process a client-mode config that connects to it (README, *Protocols*). It speaks the
standard Zenoh protocol, so stock `zenohd` routers and clients interoperate with it. A JSON5 file
(`--zenoh-config`) may add TLS and user/password authentication; `--listen` adds endpoints.
"""

from __future__ import annotations

import argparse
import json

from geol1.protocols.shell import stop_on_signals


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--zenoh-config", metavar="FILE", help="router JSON5 config (mode is forced to router)")
    parser.add_argument("--listen", action="append", default=None, metavar="ENDPOINT",
                        help="listen endpoint (repeatable); default tcp/0.0.0.0:7447 without a config file")
    parser.add_argument("--connect", action="append", default=None, metavar="ENDPOINT",
                        help="another router to connect to (repeatable)")
    parser.add_argument("--seconds", type=float, default=0.0, help="stop after this long (0: until Ctrl-C)")


def router_config(args: argparse.Namespace):
    import zenoh

    cfg = zenoh.Config.from_file(args.zenoh_config) if args.zenoh_config else zenoh.Config()
    cfg.insert_json5("mode", '"router"')
    if args.listen or not args.zenoh_config:
        cfg.insert_json5("listen/endpoints", json.dumps(args.listen or ["tcp/0.0.0.0:7447"]))
    if args.connect:
        cfg.insert_json5("connect/endpoints", json.dumps(args.connect))
    if not args.zenoh_config:
        cfg.insert_json5("scouting/multicast/enabled", "false")
    return cfg


def run(args: argparse.Namespace) -> int:
    import zenoh

    session = zenoh.open(router_config(args))
    stop = stop_on_signals()  # (a lock-free flag: a threading.Event deadlocked on a second Ctrl-C)
    info = session.info
    eps = json.loads(router_config(args).get_json("listen/endpoints"))
    print(f"geol1 router: zid {info.zid()} listening on {', '.join(eps)}", flush=True)
    stop.wait(args.seconds if args.seconds > 0 else None)
    session.close()
    return 0
