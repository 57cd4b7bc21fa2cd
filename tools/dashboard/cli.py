"""`geol1 dashboard [--live] [--log FILE.mcap|DIR] [--port 8080] [--host 127.0.0.1]`.

A viser server in its own process (so it can never slow the 1 kHz loop), loopback by default.
Replay: the log is decoded once and seeked in memory. Live: a Zenoh session of its own follows
the newest sample; arm / disarm / kill buttons send signed COMMAND_LONGs when ``--key`` is given.
"""

from __future__ import annotations

import argparse
import os
import sys
import threading
import time
from pathlib import Path

from geol1.config import arg_number


LIVE_PERIOD = 0.04  # s between live view updates (the goal is >= 20 Hz)


class Follower:
    """Re-reads a run directory's logs when they grow (each writer flushes every 0.5 s).

    The reader has no resume point, so each look decodes the log again: the period stretches to
    three times the last decode (the viewer then takes at most ~1/4 of a core beside a flight).
    """

    MIN_PERIOD = 1.0  # s between looks

    def __init__(self, run_dir: Path) -> None:
        self.run_dir = run_dir
        self._seen: tuple = ()
        self.period = self.MIN_PERIOD

    def poll(self):  # -> FlightData | None (None: nothing new)
        from geol1.tools.dashboard import source

        files = sorted(self.run_dir.glob("*.mcap")) if self.run_dir.is_dir() else []
        stamp = tuple((f.name, f.stat().st_size) for f in files)
        if not files or stamp == self._seen:
            return None
        t0 = time.perf_counter()
        try:
            fd = source.load_log(self.run_dir)
        except (ValueError, OSError):  # nothing flushed yet
            return None
        self.period = max(self.MIN_PERIOD, 3.0 * (time.perf_counter() - t0))
        self._seen = stamp
        # a log being written has no summary yet: that is expected here; damage is not
        fd.notes = [n for n in fd.notes if n.startswith("damaged log:")]
        fd.truncated = False
        fd.source = f"{self.run_dir} (following)"
        return fd


def add_arguments(parser: argparse.ArgumentParser) -> None:
    src = parser.add_argument_group("source")
    src.add_argument(
        "--log", metavar="FILE", help="replay an MCAP log, or a run directory (all its *.mcap)"
    )
    src.add_argument(
        "--live", action="store_true", help="follow a flight live over Zenoh (see --connect)"
    )
    src.add_argument(
        "--follow",
        metavar="DIR",
        help="follow a run directory whose logs are being written (geol1 sil opens this)",
    )
    src.add_argument(
        "--only",
        action="store_true",
        help="replay just this file, not the other process logs of its run directory",
    )
    src.add_argument(
        "--demo", action="store_true", help="a synthetic flight (no log needed; for a look)"
    )
    parser.add_argument("--host", default="127.0.0.1", help="bind address (default loopback only)")
    parser.add_argument("--port", type=int, default=8080, help="HTTP/websocket port (default 8080)")
    parser.add_argument("--vehicle", default="quad0", help="vehicle name in the keys (live)")
    parser.add_argument(
        "--key", metavar="FILE", help="MAVLink signing key file: enables live commands"
    )
    parser.add_argument(
        "--serve-for",
        type=arg_number(what="a number of seconds"),
        default=None,
        metavar="S",
        help="stop after S seconds (tests, benchmarks); default: until Ctrl-C",
    )
    try:
        from geol1.protocols import zenoh_bus

        zenoh_bus.add_arguments(parser)
    except ImportError:  # protocols without zenoh: replay still works
        pass


def run(args: argparse.Namespace) -> int:
    if sum(bool(x) for x in (args.log, args.live, args.demo, args.follow)) != 1:
        print(
            "geol1 dashboard: give one of --log FILE.mcap|DIR, --live, --follow DIR, --demo",
            file=sys.stderr,
        )
        return 2
    import viser
    from geol1.tools.dashboard import app, source

    loader = None
    if args.log:
        try:
            loader = source.LogLoader(args.log, siblings=not args.only)
        except (FileNotFoundError, ValueError, OSError) as exc:
            print(f"geol1 dashboard: {exc}", file=sys.stderr)
            return 1

    if args.host not in ("127.0.0.1", "localhost", "::1"):
        print(
            f"geol1 dashboard: warning: serving on {args.host} — reachable from other hosts",
            file=sys.stderr,
        )
    if not 0 <= args.port <= 65535:  # (viser's thread raised on it and the command hung)
        print(f"geol1 dashboard: error: --port must be in 0..65535, got {args.port}", file=sys.stderr)
        return 1
    try:
        server = viser.ViserServer(host=args.host, port=args.port, label="geol1", verbose=False)
    except OSError as exc:
        print(f"geol1 dashboard: cannot serve on {args.host}:{args.port}: {exc}", file=sys.stderr)
        return 1
    port = server.get_port()  # viser moves to the next free port when the asked one is taken
    if port != args.port:
        print(f"geol1 dashboard: port {args.port} is taken; serving on {port}", file=sys.stderr)
    url = f"http://{'127.0.0.1' if args.host in ('0.0.0.0', '') else args.host}:{port}/"

    from geol1.protocols.shell import stop_on_signals

    stop = stop_on_signals()  # (lock-free: an Event's set() in a handler deadlocked on a second signal)
    # --serve-for counts from here: waiting for data and decoding are serving too (QA: it was
    # ignored while the page waited for a first sample, and the command never returned)
    end = None if args.serve_for is None else time.monotonic() + args.serve_for

    bus = feed = follow = dash = None
    try:
        if loader is not None:
            dash = _replay(server, loader, stop, url, end)
            if dash is None:
                return 0 if stop.is_set() or _over(end) else 1
        elif args.demo:
            from geol1.tools.dashboard.data import flight_from_topics
            from geol1.tools.dashboard.demo import demo_topics

            dash = app.Dashboard(
                server, flight_from_topics(demo_topics(), source="synthetic demo flight")
            )
            print(f"geol1 dashboard: {url}  (synthetic demo flight)", flush=True)
        elif args.follow:
            try:  # a viewer beside a flight: the flight's processes get the CPU first
                os.nice(10)
            except OSError:
                pass
            follow = Follower(Path(args.follow))
            print(f"geol1 dashboard: {url}  (following {args.follow})", flush=True)
            fd = _wait_for(
                server, f"waiting for logs in `{args.follow}` …", follow.poll, stop, 0.3, end
            )
            if fd is None:
                return 0
            dash = app.Dashboard(server, fd, live=True)
        else:
            try:  # a viewer: the flight's processes get the CPU first
                os.nice(10)
            except OSError:
                pass
            bus, feed, commands = _live_bus(args, app, source)
            print(f"geol1 dashboard: {url}  (live: vehicle {args.vehicle})", flush=True)
            fd = _wait_for(
                server, "waiting for the first samples on the bus …", feed.flight, stop, 0.2, end
            )
            if fd is None:
                return 0
            dash = app.Dashboard(server, fd, live=True, commands=commands)

        tick = time.monotonic()
        while not stop.is_set() and (end is None or time.monotonic() < end):
            if feed is not None:
                newer = feed.flight()
                if newer is not None:
                    dash.set_flight(newer)
                tick = max(tick + LIVE_PERIOD, time.monotonic() - LIVE_PERIOD)
                stop.wait(max(0.0, tick - time.monotonic()))  # live: 25 view updates per second
            elif follow is not None:
                newer = follow.poll()
                if newer is not None:
                    dash.set_flight(newer)
                stop.wait(follow.period)
            else:
                stop.wait(0.5)
    finally:
        if dash is not None:
            dash.stop()
        if bus is not None:
            bus.close()
        server.stop()
    return 0


def _over(end: float | None) -> bool:
    """Is the --serve-for deadline (a time.monotonic(); None: none) past?"""
    return end is not None and time.monotonic() >= end


def _wait_for(server, text, poll, stop, period, end=None):
    """Show ``text`` until ``poll()`` returns a flight (None: we were stopped, or the
    --serve-for deadline ``end`` passed first, which is said on stderr)."""
    note = server.gui.add_markdown(text)
    fd = None
    while fd is None and not stop.is_set() and not _over(end):
        fd = poll()
        if fd is None:
            stop.wait(period if end is None else max(0.0, min(period, end - time.monotonic())))
    note.remove()
    if fd is None and not stop.is_set():
        print(f"geol1 dashboard: --serve-for over before any data ({text.rstrip(' …')})",
              file=sys.stderr, flush=True)
    return fd


def _replay(server, loader, stop, url, end=None):
    """Serve at once and fill the page in while the log decodes (a 160 s flight has ~10^6
    records and mcap's reader is pure Python); returns the Dashboard, None on failure."""
    from geol1.tools.dashboard import app, source

    worker = threading.Thread(target=loader.run_in_process, name="log-decode", daemon=True)
    worker.start()
    print(
        f"geol1 dashboard: {url}  (replaying {', '.join(f.name for f in loader.files)} "
        f"from {loader.files[0].parent})",
        flush=True,
    )
    note = server.gui.add_markdown(f"decoding `{loader.label}` …")
    fd = None
    while fd is None and not stop.is_set() and not _over(end):
        loader.done.wait(0.3)
        fd = loader.flight()
        if loader.done.is_set() and fd is None:
            break
    note.remove()
    if fd is None and _over(end) and not loader.done.is_set():
        print(f"geol1 dashboard: --serve-for over while decoding `{loader.label}`", file=sys.stderr)
        return None
    if fd is None:
        err = loader.error or ValueError(f"{loader.label}: no geol1 messages in this log")
        print(f"geol1 dashboard: {err}", file=sys.stderr)
        return None
    recover = None
    dash = app.Dashboard(server, fd, recover=None)
    period = 2.0  # partial rebuilds: each one re-derives the whole flight so far
    while not loader.done.is_set() and not stop.is_set() and not _over(end):
        dash.set_status(
            f"decoding … {fd.duration:.1f} s of flight so far, {loader.records} records"
        )
        loader.done.wait(period)
        if not loader.done.is_set():
            fd = loader.flight() or fd
            dash.set_flight(fd)
    if not loader.done.is_set():  # stopped, or --serve-for over, mid-decode
        print(f"geol1 dashboard: stopped while decoding `{loader.label}` ({loader.records} records read)",
              file=sys.stderr)
        return dash
    if loader.error is not None:
        print(f"geol1 dashboard: {loader.error}", file=sys.stderr)
    fd = loader.flight() or fd
    if fd.truncated:

        def recover() -> str:
            outs = [source.recover_log(f) for f in fd.truncated_files]
            return (
                "recovered: wrote " + ", ".join(f"`{o}`" for o in outs) + " (indexed); replay with "
                f"`geol1 dashboard --log {outs[0] if len(outs) == 1 else outs[0].parent}`"
            )

        dash.offer_recovery(recover)
    dash.set_flight(fd)
    what = (
        f"{loader.records} rows from the cache of an earlier decode"
        if loader.cached
        else f"{loader.records} records"
    )
    dash.set_status(f"decoded {what} in {loader.seconds:.2f} s")
    print(
        f"geol1 dashboard: decoded {fd.duration:.1f} s of flight ({what}) in {loader.seconds:.2f} s",
        flush=True,
    )
    return dash


def _live_bus(args, app, source):
    from geol1.protocols.bus import Node
    from geol1.protocols.codec import Codec, SigningKey
    from geol1.protocols.zenoh_bus import ZenohBus, config_from_args

    key = None
    reason = ""
    if args.key:
        try:
            key = SigningKey.from_file(args.key)
        except (OSError, ValueError) as exc:
            reason = f"signing key unusable ({exc})"
    else:
        reason = "no signing key configured (start with --key FILE)"
    bus = ZenohBus(args.vehicle, "gcs", config_from_args(args))
    feed = source.LiveFeed(bus, Codec(system_id=255, component_id=190, key=key), args.vehicle)
    if key is not None:
        node = Node(bus, Codec(system_id=255, component_id=190, key=key))
        commands = app.CommandPanel(source.command_sender(node.send))
    else:
        commands = app.CommandPanel(None, reason)
    return bus, feed, commands
