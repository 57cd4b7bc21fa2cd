"""`ZenohBus`: the `Bus` over a real Zenoh session (eclipse-zenoh 1.x), one per OS process.

* Payload = one MAVLink 2 frame; attachment = the publish time (8 bytes, little-endian float64 s
  on the publisher's bus clock, `time.time` by default) for delay statistics and link emulation.
* Publishers are declared per key with the link class of `keys.qos_for`: control links
  REAL_TIME + express + congestion DROP; commands INTERACTIVE_HIGH + BLOCK; telemetry DATA;
  bulk BACKGROUND.
* Subscribers use zenoh's own channels, drained with `try_recv()` by `Subscription.poll()`:
  `RingChannel(1)` for latest-value (control) links, `FifoChannel` otherwise. Polling a channel
  from the consuming thread avoids a Python callback + thread wake-up per sample (FACTS.md:
  ~130 us vs ~230 us ping-pong RTT on this machine).
* Liveliness: each bus declares ``geol1/<vehicle>/<process>/alive``; `watch_alive` reports peers
  appearing and disappearing (a closed or killed session drops its token).

Default config (`zenoh_config()`): peer mode, TCP on 127.0.0.1 only, multicast scouting off, no
router. Give one process ``listen=["tcp/127.0.0.1:7447"]`` and the others
``connect=["tcp/127.0.0.1:7447"]``; gossip scouting over that connection introduces the rest.
A JSON5 file (`--zenoh-config FILE`) replaces the whole default, e.g. for client mode with a
router on the vehicle (README, *Protocols*); `--listen` / `--connect` given with it replace the
file's endpoints.

Errors: a bad endpoint, mode or file, and a session that fails to open (an endpoint in use, a
router not running), are ValueErrors naming the flag or file (`check_endpoint`,
`load_config_file`, `open_session`), so every command reports them on one line (tools.cli).
"""

from __future__ import annotations

import json
import math
import os
import re
import socket
import struct
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

#: zenoh's runtimes (env ZENOH_RUNTIME, RON syntax, read once when the first session opens).
#: By default a link's socket is registered on the `net` (connected) or `acc` (accepted)
#: runtime's reactor while its reader task runs on `rx`, so every received frame costs two
#: thread wake-ups (the reactor's thread, then the reader's); with `acc` and `net` handed over
#: to one single-worker `rx` runtime it costs one. Measured on the 2-core machine (busy-polled
#: ping-pong of a HIL_SENSOR frame, `geol1 bench sil`): round trip p50 164-186 us -> 109-144 us;
#: Zenoh lockstep RTF 3.65-3.69 -> 3.87-4.30 (4 interleaved pairs of 30 s circle-exp runs against
#: ZENOH_RUNTIME="()", zenoh's own defaults: +6 % median). A ZENOH_RUNTIME set by the user wins.
ZENOH_RUNTIME = "(acc: (handover: rx), net: (handover: rx), rx: (worker_threads: 1))"
if not os.environ.get("ZENOH_RUNTIME", "").strip():  # (unset, or emptied: `export ZENOH_RUNTIME=`)
    os.environ["ZENOH_RUNTIME"] = ZENOH_RUNTIME


def _runtime_error(exc: BaseException) -> ValueError | None:
    """zenoh panics (pyo3 PanicException, not an Exception) on a ZENOH_RUNTIME it cannot parse:
    that, as the one-line error every geol1 command gives for bad input."""
    text = str(exc)
    if type(exc).__name__ != "PanicException" or not any(w in text for w in ("SpannedError", "RuntimeParam")):
        return None
    first = text.splitlines()[0] if text else type(exc).__name__
    return ValueError(f"ZENOH_RUNTIME={os.environ.get('ZENOH_RUNTIME', '')!r} is not a zenoh runtime config "
                      f"(RON, e.g. {ZENOH_RUNTIME!r}): {first[:300]}")


def check_runtime_env() -> None:
    """Refuse a ZENOH_RUNTIME zenoh would accept and then hang on: zero worker or blocking threads
    (zenoh's threads panic one by one and the session never connects)."""
    v = os.environ.get("ZENOH_RUNTIME", "")
    if re.search(r"\b(worker_threads|max_blocking_threads)\s*:\s*0+\b", v):
        raise ValueError(f"ZENOH_RUNTIME={v!r}: worker_threads and max_blocking_threads must be >= 1")

import zenoh  # noqa: E402  (after ZENOH_RUNTIME: its runtimes read it)

from geol1.protocols import keys
from geol1.protocols.bus import Bus, Clock, Sample, Subscription, WallClock
from geol1.protocols.link import LinkEmulator

_T = struct.Struct("<d")
DEFAULT_PORT = 7447
WAKE_CHUNK = "_wake"  # key chunk of the local wake-up puts that stand in for a wildcard
WAKE_S = 0.02  # a `ZenohSubscription.wait` returns at least this often (the waker thread)


#: zenoh's link protocols (a build may lack some: zenoh then refuses them when the session opens)
LINK_PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws", "unixsock-stream", "unixpipe", "serial", "vsock")
_HOST_PORT = ("tcp", "udp", "tls", "quic", "ws")
_ORIGINS: dict[int, tuple[Any, str, tuple[tuple[str, str], ...]]] = {}  # id(config) -> (config, file, flags)


def zenoh_error(exc: BaseException) -> str:
    """zenoh's error text on one line, without its Rust source locations (`at /root/.cargo/...rs:86.`)
    and its serde wrappers (`Json5Err(Message { msg: "...", location: ... })`)."""
    text = str(exc)
    m = re.search(r"-->\s*(\d+):(\d+).*?=\s*(.+)", text, re.S)  # a JSON5 syntax error (pest)
    if m:
        text = f"invalid JSON5 at line {m[1]}, column {m[2]}: {m[3]}"
    text = re.sub(r"\s*at /\S+?\.rs:\d+\.?", "", text)
    m = re.search(r'msg: "(.*?)", location: Some\(Location \{ line: (\d+), column: (\d+) \}\)', text, re.S)
    if m:
        text = m[1] + (f" (line {m[2]}, column {m[3]})" if text.startswith("JSON error") else "")
    text = re.sub(r"Single\(([^()]*)\)", r"\1", text)
    return " ".join(text.split()).rstrip(".! ")


def check_endpoint(endpoint: str, flag: str, *, listen: bool) -> None:
    """Refuse what zenoh would accept and then never use (`tcp/127.0.0.1:` connects to nothing for
    ever) or would only refuse when the session opens: `<protocol>/<address>` with a zenoh link
    protocol, and host:port (port 1..65535; a listen endpoint's may be 0) for the IP links."""
    proto, sep, rest = str(endpoint).partition("/")
    addr = rest.split("?")[0].split("#")[0]
    if not sep or not addr:
        raise ValueError(f"{flag} {endpoint!r}: an endpoint is <protocol>/<address>, e.g. tcp/127.0.0.1:7447")
    if proto not in LINK_PROTOCOLS:
        raise ValueError(f"{flag} {endpoint!r}: unknown protocol {proto!r} (zenoh's: {', '.join(LINK_PROTOCOLS)})")
    if proto in _HOST_PORT:
        host, colon, port = addr.rpartition(":")
        low = 0 if listen else 1
        if not colon or not host or not port.isdigit() or not low <= int(port) <= 65535:
            raise ValueError(f"{flag} {endpoint!r}: the address must be host:port, the port in {low}..65535")


def _insert(cfg: Any, key: str, value: Any, what: str) -> None:
    try:
        cfg.insert_json5(key, json.dumps(value))
    except zenoh.ZError as exc:
        raise ValueError(f"{what}: {zenoh_error(exc)}") from None


def load_config_file(file: str | Path, flag: str = "--zenoh-config") -> zenoh.Config:
    """A zenoh JSON5 config file; a missing file, bad JSON5 or an unknown field is a ValueError
    naming the flag and the file (zenoh's own error names neither)."""
    path = Path(file)
    if not path.is_file():
        raise ValueError(f"{flag} {file}: " + ("not a file" if path.exists() else "no such file"))
    try:
        return zenoh.Config.from_file(str(path))
    except zenoh.ZError as exc:
        raise ValueError(f"{flag} {file}: {zenoh_error(exc)}") from None


def default_listen(connect: Sequence[str]) -> list[str]:
    """Where a peer listens without --listen: port 0 on the address of the interface facing each
    IP --connect endpoint (tcp/10.77.0.1:0 on a ground laptop connecting to tcp/10.77.0.2:7447;
    tcp/127.0.0.1:0 when connecting to 127.0.0.1), else tcp/127.0.0.1:0.

    Why: a peer gossips its listen locators to the peers it connects to, and two peers talk only
    over a direct link (zenoh's peers do not forward between two others). The former default,
    127.0.0.1 whatever the connect endpoint, told the ground laptop a vehicle-side locator it could
    not reach, so the ground and the onboard never heard each other (QA, two network namespaces).
    Interface facing = the source address the kernel picks for the destination (a connected UDP
    socket; nothing is sent). Hostnames are resolved; an unresolvable or unroutable endpoint adds
    nothing (zenoh then reports or retries the connect itself)."""
    out: list[str] = []
    for ep in connect:
        proto, _, rest = str(ep).partition("/")
        if proto not in _HOST_PORT:
            continue
        host, _, port = rest.split("?")[0].split("#")[0].rpartition(":")
        try:
            fam, _, _, _, sa = socket.getaddrinfo(host.strip("[]"), int(port), type=socket.SOCK_DGRAM)[0]
            with socket.socket(fam, socket.SOCK_DGRAM) as s:
                s.connect(sa)
                local = s.getsockname()[0]
        except (OSError, ValueError, IndexError):
            continue
        e = f"{'udp' if proto == 'udp' else 'tcp'}/{f'[{local}]' if ':' in local else local}:0"
        if e not in out:
            out.append(e)
    return out or ["tcp/127.0.0.1:0"]


def zenoh_config(*, mode: str | None = None, listen: Sequence[str] | None = None,
                 connect: Sequence[str] | None = None, file: str | Path | None = None,
                 multicast: bool = False, lowlatency: bool = False) -> zenoh.Config:
    """A zenoh.Config: the file (JSON5) when given, else peer/TCP-loopback/no-multicast.

    Endpoints and mode given explicitly (not None) override the file's (`--listen` and `--connect`
    with `--zenoh-config`); without a file, mode defaults to peer and listen to port 0 on the
    interface facing the connect endpoints (`default_listen`; tcp/127.0.0.1:0 without any).
    Bad endpoints, modes and files are ValueErrors naming the flag (--listen, --connect,
    --zenoh-config FILE), and so is a session that then fails to open (`open_session`)."""
    flags = tuple([("--listen", e) for e in (listen or ())] + [("--connect", e) for e in (connect or ())])
    for flag, e in flags:
        check_endpoint(e, flag, listen=flag == "--listen")
    if file is not None:
        cfg = load_config_file(file)
        if mode is not None:
            _insert(cfg, "mode", mode, "mode")
        if listen is not None:
            _insert(cfg, "listen/endpoints", list(listen), "--listen")
        if connect is not None:
            _insert(cfg, "connect/endpoints", list(connect), "--connect")
        _remember(cfg, str(file), flags)
        return cfg
    cfg = zenoh.Config()
    _insert(cfg, "mode", mode or "peer", "mode")
    _insert(cfg, "scouting/multicast/enabled", bool(multicast), "multicast")
    _insert(cfg, "listen/endpoints", default_listen(connect or ()) if listen is None else list(listen), "--listen")
    _insert(cfg, "connect/endpoints", list(connect or ()), "--connect")
    # zenoh's default keeps 2 batches per priority and drops after waiting 1 ms: an express
    # control frame is then lost whenever the TX thread is descheduled for ~2 ms (seen on a
    # loaded 2-core machine). 16 batches (the maximum) absorb such stalls.
    for prio in ("real_time", "interactive_high", "data"):
        cfg.insert_json5(f"transport/link/tx/queue/size/{prio}", "16")
    if lowlatency:
        cfg.insert_json5("transport/unicast/lowlatency", "true")
        cfg.insert_json5("transport/unicast/qos/enabled", "false")
    _remember(cfg, "", flags)
    return cfg


def _remember(cfg: Any, file: str, flags: tuple[tuple[str, str], ...]) -> None:
    """Where a config came from, for `open_session`'s error (a zenoh.Config takes no attributes)."""
    while len(_ORIGINS) >= 64:
        _ORIGINS.pop(next(iter(_ORIGINS)))
    _ORIGINS[id(cfg)] = (cfg, file, flags)


def _origin(cfg: Any, text: str) -> str:
    """The flags (or file) a session's open error is about: the endpoints the error names, else
    the config file, else every endpoint flag, else the default config."""
    entry = _ORIGINS.get(id(cfg))
    if entry is None or entry[0] is not cfg:
        return "zenoh"
    _, file, flags = entry
    named = [f"{f} {e}" for f, e in flags if e in text]
    if named:
        return ", ".join(named)
    if file:
        return f"--zenoh-config {file}"
    return ", ".join(f"{f} {e}" for f, e in flags) or "the default zenoh config"


def open_session(config: zenoh.Config) -> zenoh.Session:
    """`zenoh.open`, its errors as one ValueError naming the flag or file they are about: an
    endpoint in use, an unknown protocol, a router that is not there (client mode), a bad
    ZENOH_RUNTIME (a panic)."""
    check_runtime_env()
    try:
        return zenoh.open(config)
    except zenoh.ZError as exc:
        text = zenoh_error(exc)
        hint = ""
        if text.startswith("Unable to connect"):
            hint = " (is the router or peer running and reachable?)"
        raise ValueError(f"{_origin(config, text)}: cannot open the zenoh session: {text}{hint}") from None
    except BaseException as exc:  # noqa: BLE001 -- a zenoh panic is a BaseException
        err = _runtime_error(exc)
        if err is None:
            raise
        raise err from None


def _priority(name: str) -> Any:
    return getattr(zenoh.Priority, name)


class ZenohSubscription(Subscription):
    def __init__(self, session: zenoh.Session, key_expr: str, *, latest: bool,
                 link: LinkEmulator | None, clock: Clock, capacity: int, wake_token: bytes | None = None,
                 bound: int | None = None) -> None:
        super().__init__(key_expr, latest=latest, link=link, clock=clock, bound=bound)
        ring = latest and link is None  # with a link, loss/latest must act after the emulator
        if ring:
            handler = zenoh.handlers.RingChannel(1)
        elif bound is not None:  # drops the oldest when full instead of blocking zenoh's receive
            handler = zenoh.handlers.RingChannel(bound)  # (those drops are zenoh's, not counted)
        else:
            handler = zenoh.handlers.FifoChannel(capacity)
        self._zsub = session.declare_subscriber(key_expr, handler)
        self._try_recv = self._zsub.try_recv
        self._direct = link is None  # no emulator: zenoh's channel already is the queue
        self._session = session
        self._ring = ring
        self._held: Any = None  # a sample `wait` took from the channel, for the next poll
        self.waiting = False
        self._wake_key = key_expr.replace("**", WAKE_CHUNK).replace("*", WAKE_CHUNK)
        # marks this session's wake-ups (shared by its subscriptions: another one on the same key
        # discards them too); an empty frame from a peer stays a (malformed) frame
        self._wake_token = wake_token if wake_token is not None else os.urandom(16)

    def wait(self) -> None:
        """Block until the transport holds a sample for this subscription (or `wake()`),
        without using the CPU: zenoh's channel `recv()` releases the GIL and parks the thread
        until its receive thread pushes a sample. The sample stays queued for the next `poll`.
        The lockstep ground parks here between mocap frames (it is off the 1 kHz critical path;
        the plant and onboard poll and yield instead: a parked thread's wake-up per frame
        measured slower for them, RTF 2.2 vs 2.8). Only FIFO channels: on a latest-value
        RingChannel(1) a wake-up could overwrite the sample, so it returns at once there.
        `ZenohBus.waker` ends it at least every `WAKE_S` so signals and stop flags are seen."""
        if self._held is not None or self._ring:  # (a wake-up would overwrite a RingChannel's sample)
            return
        self.waiting = True
        try:
            self._held = self._zsub.recv()
        except Exception:  # closed session or handler
            pass
        finally:
            self.waiting = False

    def wake(self) -> None:
        """Return a `wait` now: an empty sample with the session's wake token as attachment,
        local to this session (no other process sees it), which `poll` discards."""
        try:
            self._session.put(self._wake_key, b"", attachment=self._wake_token,
                              allowed_destination=zenoh.Locality.SESSION_LOCAL)
        except Exception:  # closed session
            pass

    def _next(self) -> Any:
        s = self._held
        if s is not None:
            self._held = None
            return s
        return self._try_recv()

    def poll(self) -> Sample | None:
        if not self._direct:
            return super().poll()
        # fast path (the 1 kHz loops' receive): one try_recv, no generator, no lock. A FIFO
        # channel keeps order; a RingChannel(1) keeps the newest (its overwrites are not counted).
        try:
            s = self._next()
        except Exception:  # closed session or handler
            return None
        if s is None:
            return None
        frame = s.payload.to_bytes()
        att = s.attachment
        if not frame and att is not None and att.to_bytes() == self._wake_token:  # a `wake`, not a frame
            return None
        t = self.clock()
        t_pub = _T.unpack(att.to_bytes())[0] if att is not None and len(att) == 8 else t
        if t_pub != t_pub:
            t_pub = t
        self.delays.add(t - t_pub)
        return Sample(str(s.key_expr), frame, t_pub, t)

    def _pull(self) -> Iterator[tuple[str, bytes, float]]:
        while True:
            try:
                s = self._next()
            except Exception:  # closed session or handler
                return
            if s is None:
                return
            if not s.payload.to_bytes():
                att = s.attachment
                if att is not None and att.to_bytes() == self._wake_token:  # a `wake`, not a frame
                    continue
            yield _unpack(s)

    def close(self) -> None:
        super().close()
        try:
            self._zsub.undeclare()
        except Exception:
            pass


def _unpack(s: Any) -> tuple[str, bytes, float]:
    t_pub = math.nan
    att = s.attachment
    if att is not None:
        b = att.to_bytes()
        if len(b) == 8:
            t_pub = _T.unpack(b)[0]
    return str(s.key_expr), s.payload.to_bytes(), t_pub


class ZenohBus(Bus):
    """A Zenoh session for one process: frames on ``geol1/<vehicle>/<process>/<MSG>``."""

    #: how long an exclusive bus waits for another holder of its token: zenoh.open returns before
    #: the peers gossip introduces are connected (a peer forwards neither the other peers' tokens
    #: nor a liveliness query to them), ~1 ms later on loopback (measured: 0.5-2 ms)
    EXCLUSIVE_WAIT_S = 0.5

    def __init__(self, vehicle: str, process: str, config: zenoh.Config | None = None, *,
                 clock: Clock | None = None, capacity: int = 4096, exclusive: bool = False) -> None:
        """`exclusive`: refuse (ValueError, session closed) when another session already holds
        this vehicle's and process's liveliness token (`holders`): a second onboard of a vehicle
        mixed its ~1 kHz disarmed actuator frames with the real one's (QA: the vehicle fell).
        Two processes opening within the same ~ms can both pass (the query precedes the token)."""
        self.vehicle = vehicle
        self.process = process
        self.clock = clock if clock is not None else WallClock()
        self.capacity = capacity
        self.alive_key = keys.alive_key(vehicle, process)
        self.session = open_session(config if config is not None else zenoh_config())
        if exclusive:
            try:
                other = self._other_holder(self.EXCLUSIVE_WAIT_S)
            except BaseException:
                self.session.close()
                raise
            if other is not None:
                self.session.close()
                raise ValueError(f"another {process} of vehicle {vehicle!r} is already running ({self.alive_key} "
                                 f"is alive{', zenoh id ' + other if other else ''}); a second one's frames would "
                                 f"mix with its frames. Stop it first, or give this one another --vehicle-id (a token whose "
                                 f"process was cut off goes when zenoh's lease ends, 10 s by default)")
        self._pubs: dict[str, Any] = {}
        self._subs: list[Any] = []
        self._alive: set[str] = set()
        self._alive_lock = threading.Lock()
        self._closed = False
        self._token = self.session.liveliness().declare_token(self.alive_key)
        self._waker: threading.Thread | None = None
        self._wake_token = os.urandom(16)  # see ZenohSubscription.wake

    def _other_holder(self, wait_s: float) -> str | None:
        """None, or the zenoh id ("" when zenoh does not say) of a session that holds this bus's
        liveliness token: a liveliness subscriber with history (the tokens known now, then those
        of the peers connected within `wait_s`). Called before this bus declares its own."""
        seen: list[str] = []
        found = threading.Event()  # (not a signal handler's: set on zenoh's thread)

        def cb(s: Any) -> None:
            if s.kind == zenoh.SampleKind.PUT and str(s.key_expr) == self.alive_key:
                info = getattr(s, "source_info", None)
                zid = getattr(info, "source_id", None) if info is not None else None
                seen.append(str(getattr(zid, "zid", zid)) if zid is not None else "")
                found.set()

        sub = self.session.liveliness().declare_subscriber(self.alive_key, cb, history=True)
        try:
            found.wait(wait_s)
        finally:
            sub.undeclare()
        return seen[0] if seen else None

    def waker(self) -> None:
        """Start (once) the thread that wakes this bus's waiting subscriptions every `WAKE_S`:
        a thread parked in zenoh's `recv()` cannot run Python signal handlers, so SIGTERM, the
        stop event and liveliness changes are seen within `WAKE_S` of happening."""
        if self._waker is not None:
            return

        def loop() -> None:
            while not self._closed:
                time.sleep(WAKE_S)
                for s in list(self._subs):
                    if isinstance(s, ZenohSubscription) and s.waiting:
                        s.wake()

        self._waker = threading.Thread(target=loop, name="zenoh-waker", daemon=True)
        self._waker.start()

    def publisher(self, key: str) -> Any:
        """The zenoh publisher of a key (declared on first use with the key's link class)."""
        pub = self._pubs.get(key)
        if pub is None:
            q = keys.qos_for(key)
            pub = self.session.declare_publisher(
                key,
                priority=_priority(q.priority),
                express=q.express,
                congestion_control=zenoh.CongestionControl.BLOCK if q.block else zenoh.CongestionControl.DROP,
            )
            self._pubs[key] = pub
        return pub

    def publish(self, key: str, frame: bytes, t_pub: float | None = None) -> None:
        if self._closed:
            raise RuntimeError(f"bus {self.process} is closed")
        t = self.clock() if t_pub is None else float(t_pub)
        self.publisher(key).put(frame, attachment=_T.pack(t))

    def matched(self, key: str) -> bool:
        """zenoh's matching status of this key's publisher (declared here if it is not yet)."""
        try:
            return bool(self.publisher(key).matching_status.matching)
        except Exception:  # closed session
            return False

    def subscribe(self, key_expr: str, *, latest: bool | None = None, link: LinkEmulator | None = None,
                  callback: Callable[[Sample], None] | None = None, bound: int | None = None) -> Subscription:
        lat = keys.qos_for(key_expr).latest if latest is None else latest
        if callback is not None:
            if link is not None:
                raise ValueError("subscribe: a callback subscription cannot have a link emulator")
            sub = Subscription(key_expr, latest=lat, link=None, clock=self.clock)
            clock = self.clock

            def on_sample(s: Any) -> None:
                try:
                    k, frame, t_pub = _unpack(s)
                    callback(Sample(k, frame, t_pub, clock()))
                except Exception as exc:  # a callback must never kill zenoh's thread
                    sub.stats.count("malformed", f"callback raised {type(exc).__name__}: {exc}")

            sub._zsub = self.session.declare_subscriber(key_expr, on_sample)  # type: ignore[attr-defined]
            self._subs.append(sub)
            return sub
        sub = ZenohSubscription(self.session, key_expr, latest=lat, link=link, clock=self.clock,
                                capacity=self.capacity, wake_token=self._wake_token, bound=bound)
        self._subs.append(sub)
        return sub

    def watch_alive(self, key_expr: str = keys.ALL_ALIVE,
                    on_change: Callable[[str, bool], None] | None = None) -> Any:
        def cb(s: Any) -> None:
            k = str(s.key_expr)
            alive = s.kind == zenoh.SampleKind.PUT
            with self._alive_lock:
                (self._alive.add if alive else self._alive.discard)(k)
            if on_change is not None:
                try:
                    on_change(k, alive)
                except Exception:
                    pass

        w = self.session.liveliness().declare_subscriber(key_expr, cb, history=True)
        self._subs.append(w)
        return w

    def alive(self) -> set[str]:
        with self._alive_lock:
            return set(self._alive)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        for s in self._subs:
            try:
                (s.close if isinstance(s, Subscription) else s.undeclare)()
                if isinstance(s, Subscription) and hasattr(s, "_zsub"):
                    s._zsub.undeclare()
            except Exception:
                pass
        try:
            self._token.undeclare()
        except Exception:
            pass
        self.session.close()


def add_arguments(parser: Any) -> None:
    """The transport flags every process shares: --zenoh-config, --listen, --connect."""
    g = parser.add_argument_group("transport (Zenoh)")
    g.add_argument("--zenoh-config", metavar="FILE",
                   help="Zenoh JSON5 config (replaces the default; --listen/--connect override its endpoints)")
    g.add_argument("--listen", action="append", default=None, metavar="ENDPOINT",
                   help="listen endpoint, e.g. tcp/127.0.0.1:7447 (repeatable; default: port 0 on the interface "
                        "facing the --connect endpoints, tcp/127.0.0.1:0 without any)")
    g.add_argument("--connect", action="append", default=None, metavar="ENDPOINT",
                   help="connect endpoint, e.g. tcp/127.0.0.1:7447 (repeatable)")


def config_from_args(args: Any) -> zenoh.Config:
    """The config of --zenoh-config / --listen / --connect (explicit endpoints override the file's)."""
    return zenoh_config(file=getattr(args, "zenoh_config", None) or None, listen=args.listen, connect=args.connect)
