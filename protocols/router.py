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
    """The router's zenoh.Config: the file's (mode forced to router), --listen / --connect over
    it; bad flags and files are ValueErrors naming them (protocols.zenoh_bus)."""
    from geol1.protocols.zenoh_bus import _insert, _remember, check_endpoint, load_config_file

    flags = [("--listen", e) for e in args.listen or ()] + [("--connect", e) for e in args.connect or ()]
    for flag, e in flags:
        check_endpoint(e, flag, listen=flag == "--listen")
    if args.zenoh_config:
        cfg = load_config_file(args.zenoh_config)
    else:
        import zenoh

        cfg = zenoh.Config()
    _insert(cfg, "mode", "router", "mode")
    if args.listen or not args.zenoh_config:
        _insert(cfg, "listen/endpoints", args.listen or ["tcp/0.0.0.0:7447"], "--listen")
        if not args.listen:
            flags.append(("the default listen", "tcp/0.0.0.0:7447"))
    if args.connect:
        _insert(cfg, "connect/endpoints", args.connect, "--connect")
    if not args.zenoh_config:
        _insert(cfg, "scouting/multicast/enabled", False, "multicast")
    _remember(cfg, args.zenoh_config or "", tuple(flags))
    return cfg


def run(args: argparse.Namespace) -> int:
    from geol1.protocols.zenoh_bus import open_session

    cfg = router_config(args)
    eps = json.loads(cfg.get_json("listen/endpoints"))
    session = open_session(cfg)
    stop = stop_on_signals()  # (a lock-free flag: a threading.Event deadlocked on a second Ctrl-C)
    print(f"geol1 router: zid {session.info.zid()} listening on {', '.join(eps) if isinstance(eps, list) else eps}",
          flush=True)
    stop.wait(args.seconds if args.seconds > 0 else None)
    session.close()
    return 0
