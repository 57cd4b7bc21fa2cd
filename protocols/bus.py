"""The `Bus` interface (raw MAVLink 2 frames on keys) and its in-process implementation; `Node`
adds the codec on top (pure Python: no zenoh import here; see `zenoh_bus.ZenohBus`).

A bus is one process's session: it publishes frames on ``geol1/<vehicle>/<process>/<MSG>`` keys,
subscribes with key expressions, and holds a liveliness token ``.../alive``. Two implementations
share this interface and the same frames:

* `ZenohBus` (protocols/zenoh_bus.py): real Zenoh sessions, one per OS process.
* `InProcBus`: buses made by one `InProcNetwork`, in one OS process, for lockstep batch runs.
  Delivery is synchronous and deterministic: `publish` hands the frame to every matching
  subscription, in subscription order, before it returns; time is whatever clock the network has
  (a `SimClock` in lockstep).

Receive path (both): frame -> optional `LinkEmulator` (delay/loss on the publish time) -> queue
(latest value for control links, FIFO otherwise) -> `Subscription.poll()`. `Node` decodes with a
`Codec`; bad frames are counted in `Subscription.stats` and never raise.
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator
from typing import Any, NamedTuple

from geol1.protocols import keys
from geol1.protocols.codec import Codec, RxStats
from geol1.protocols.link import DelayStats, LinkEmulator


_tnew = tuple.__new__  # _tnew(NamedTupleClass, fields): its generated __new__'s half cost, per tick


class Sample(NamedTuple):
    """One received frame. Times in s on the bus clock (t_pub = t_rx if the publisher gave none).

    A NamedTuple (immutable): building one costs a fraction of a frozen dataclass, and this is on
    every receive path."""

    key: str
    frame: bytes
    t_pub: float
    t_rx: float


class WallClock:
    """Wall-clock seconds (`time.time`, shared by every process of one machine)."""

    def __call__(self) -> float:
        return time.time()


class SimClock:
    """Simulation time in s, advanced by the lockstep runner (the plant owns the clock)."""

    def __init__(self, t: float = 0.0) -> None:
        self.t = float(t)

    def __call__(self) -> float:
        return self.t

    def set(self, t: float) -> None:
        if not t >= self.t:
            raise ValueError(f"SimClock: time must not go backwards ({t} < {self.t})")
        self.t = float(t)

    def advance(self, dt: float) -> float:
        self.set(self.t + dt)
        return self.t


Clock = Callable[[], float]


class Subscription:
    """Frames matching one key expression. `poll`/`drain`/`recv`; thread-safe.

    latest: keep only the newest due sample (older ones count as `stats.dropped`).
    link:   a `LinkEmulator` applied to every frame (delay from its publish time).
    bound:  keep at most this many queued samples, dropping the oldest (counted as dropped); for
            streams a peer could flood or a process reads only now and then (HEARTBEAT), so that
            they can never fill up and stall the transport (a full zenoh FIFO blocks its session).
    """

    def __init__(self, key_expr: str, *, latest: bool, link: LinkEmulator | None, clock: Clock,
                 spin_s: float = 2e-4, bound: int | None = None) -> None:
        self.key_expr = key_expr
        self.latest = latest
        self.link = link
        self.clock = clock
        self.stats = RxStats()
        self.delays = DelayStats()
        self.spin_s = spin_s
        self.bound = bound
        self._q: deque[Sample] = deque()
        self._lock = threading.Lock()
        self._closed = False
        self._t_spin = 0.0
        # transports with their own queue override `_pull` (zenoh); the in-process bus does not
        self._pulls = type(self)._pull is not Subscription._pull

    # transports override: pull raw (key, frame, t_pub) tuples that arrived
    def _pull(self) -> Iterator[tuple[str, bytes, float]]:
        return iter(())

    def _arrive(self, key: str, frame: bytes, t_pub: float) -> None:
        """Transport side: one frame arrived now."""
        t = self.clock()
        if not math.isfinite(t_pub):
            t_pub = t
        with self._lock:
            if self.link is not None:
                if not self.link.send((key, frame, t_pub), t_pub):
                    self.stats.dropped += 1
                return
            self._enqueue(_tnew(Sample, (key, frame, t_pub, t)))

    def _enqueue(self, s: Sample) -> None:
        if self.latest and self._q:
            self.stats.dropped += len(self._q)
            self._q.clear()
        elif self.bound is not None and len(self._q) >= self.bound:
            self.stats.dropped += 1
            self._q.popleft()
        self._q.append(s)

    def _service(self) -> None:
        for key, frame, t_pub in self._pull():
            self._arrive(key, frame, t_pub)
        link = self.link
        if link is not None:
            due = link.next_due()  # (a read of the heap's head: nothing due -> no lock, no pop)
            if due is None:
                return
            now = self.clock()
            if due > now:
                return
            with self._lock:
                for t_del, (key, frame, t_pub) in link.pop_due(now):
                    self._enqueue(_tnew(Sample, (key, frame, t_pub, t_del)))

    def poll(self) -> Sample | None:
        """Next due sample, or None (never blocks)."""
        if self._pulls or self.link is not None:
            self._service()
        q = self._q
        if not q:  # nothing queued (a frame arriving right now is for the next poll)
            return None
        with self._lock:
            if not q:
                return None
            s = q.popleft()
        self.delays.add(s.t_rx - s.t_pub)
        return s

    def drain(self) -> list[Sample]:
        out = []
        while (s := self.poll()) is not None:
            out.append(s)
        return out

    def recv(self, timeout: float | None = None, *, spin_s: float | None = None,
             nap_s: float = 5e-5, cycle: bool = False) -> Sample | None:
        """Wait (wall clock) up to `timeout` s for a sample.

        Default: poll continuously for the first `spin_s` (default `self.spin_s`, 200 us) of the
        call, then sleep `nap_s` between polls, so a waiting process costs little CPU.
        `cycle=True`: spin `spin_s`, nap `nap_s`, and repeat, on a duty cycle that runs on wall
        time across calls (it cannot phase-lock with periodic traffic); it keeps latency low at a
        bounded CPU share spin/(spin+nap), which a SCHED_FIFO thread needs to stay clear of the
        kernel's RT throttling (see tools/bench/transport.py)."""
        spin = self.spin_s if spin_s is None else spin_s
        t0 = time.perf_counter()
        if not cycle or t0 - self._t_spin > spin + nap_s:  # a fresh spin window
            self._t_spin = t0
        while True:
            s = self.poll()
            if s is not None or self._closed:
                return s
            now = time.perf_counter()
            if timeout is not None and now - t0 >= timeout:
                return None
            if now - self._t_spin > spin:
                time.sleep(nap_s)
                if cycle:
                    self._t_spin = time.perf_counter()

    def next_due(self) -> float | None:
        """When the link emulator releases its next frame (bus clock), if any is queued."""
        return None if self.link is None else self.link.next_due()

    def close(self) -> None:
        self._closed = True


class Bus:
    """One process's session. Subclasses: `InProcBus`, `zenoh_bus.ZenohBus`."""

    vehicle: str
    process: str
    clock: Clock

    def key(self, msg_name: str) -> str:
        """This process's key for a message: ``geol1/<vehicle>/<process>/<msg_name>``."""
        return keys.key(self.vehicle, self.process, msg_name)

    def publish(self, key: str, frame: bytes, t_pub: float | None = None) -> None:
        raise NotImplementedError

    def matched(self, key: str) -> bool:
        """Does a subscriber (of any process) match frames published on `key` right now?

        Start-up readiness (a lockstep cannot lose its first frames): a peer's heartbeat proves
        that its frames reach this process, not that this process's frames reach it — its
        subscriptions are routed to this session separately, and a frame published before they
        are is not delivered to it. Measured with zenoh's lowlatency transport (not offered,
        README): in 4 of 14 lockstep starts the plant's first HIL_SENSOR or ATT_POS_MOCAP had no
        matching subscriber yet and the run stalled at tick 0."""
        raise NotImplementedError

    def subscribe(self, key_expr: str, *, latest: bool | None = None, link: LinkEmulator | None = None,
                  callback: Callable[[Sample], None] | None = None, bound: int | None = None) -> Subscription:
        """Subscribe. `latest` defaults to the link class of the key (`keys.qos_for`).
        With `callback`, each sample is passed to it on arrival (transport thread) instead.
        `bound`: see `Subscription`."""
        raise NotImplementedError

    def watch_alive(self, key_expr: str = keys.ALL_ALIVE,
                    on_change: Callable[[str, bool], None] | None = None) -> Any:
        """Report liveliness tokens appearing (True) and disappearing (False); current ones too."""
        raise NotImplementedError

    def alive(self) -> set[str]:
        """Liveliness keys currently seen by `watch_alive` watchers of this bus."""
        return set(self._alive)

    def close(self) -> None:
        raise NotImplementedError

    def __enter__(self) -> Bus:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


# ---- in-process ---------------------------------------------------------------------------
class InProcNetwork:
    """A set of in-process buses that see each other (one OS process, deterministic order)."""

    def __init__(self, clock: Clock | None = None) -> None:
        self.clock: Clock = clock if clock is not None else SimClock()
        self._subs: list[tuple[InProcBus, Subscription, Callable[[Sample], None] | None]] = []
        # key -> the (subscription, callback) pairs whose expression matches it, in subscription
        # order; rebuilt lazily after every subscribe/close (not in zenoh: its own routing tables)
        self._routes: dict[str, tuple[tuple[Subscription, Callable[[Sample], None] | None], ...]] = {}
        self._tokens: dict[str, InProcBus] = {}
        self._watchers: list[tuple[InProcBus, str, Callable[[str, bool], None] | None]] = []
        self._taps: list[tuple[str, Callable[[str, bytes, float], None]]] = []
        self._tap_routes: dict[str, tuple[Callable[[str, bytes, float], None], ...]] = {}

    def bus(self, vehicle: str, process: str) -> InProcBus:
        return InProcBus(self, vehicle, process)

    def tap(self, key_expr: str, fn: Callable[[str, bytes, float], None]) -> Callable[[], None]:
        """`fn(key, frame, t_pub)` for every frame published on this network whose key matches
        `key_expr`, in publish order, before its subscribers get it: a recorder's path without
        a `Sample` or a clock read per frame (`tools.sil.FlightLog`; a zenoh recorder
        subscribes instead). Returns the function that removes the tap."""
        entry = (key_expr, fn)
        self._taps = [*self._taps, entry]
        self._tap_routes = {}

        def remove() -> None:
            self._taps = [t for t in self._taps if t is not entry]
            self._tap_routes = {}

        return remove

    def _deliver(self, key: str, frame: bytes, t_pub: float) -> None:
        if self._taps:
            taps = self._tap_routes.get(key)
            if taps is None:
                taps = tuple(fn for expr, fn in self._taps if keys.intersects(expr, key))
                if len(self._tap_routes) >= 4096:
                    self._tap_routes = {}
                self._tap_routes[key] = taps
            for fn in taps:
                fn(key, frame, t_pub)
        route = self._routes.get(key)
        if route is None:
            route = tuple((sub, cb) for _, sub, cb in self._subs if keys.intersects(sub.key_expr, key))
            if len(self._routes) >= 4096:  # bounded, whatever keys a caller invents
                self._routes = {}
            self._routes[key] = route
        for sub, cb in route:  # a snapshot: subscribing or closing during delivery acts next time
            if cb is not None:
                cb(Sample(key, frame, t_pub, self.clock()))
            else:
                sub._arrive(key, frame, t_pub)

    def _set_subs(self, subs: list[tuple[InProcBus, Subscription, Callable[[Sample], None] | None]]) -> None:
        self._subs = subs
        self._routes = {}

    def _token(self, k: str, owner: InProcBus, alive: bool) -> None:
        if alive:
            self._tokens[k] = owner
        else:
            self._tokens.pop(k, None)
        for bus, expr, cb in list(self._watchers):
            if keys.intersects(expr, k):
                bus._on_alive(k, alive, cb)


class InProcBus(Bus):
    def __init__(self, net: InProcNetwork, vehicle: str, process: str) -> None:
        self.net = net
        self.vehicle = vehicle
        self.process = process
        self.clock = net.clock
        self._alive: set[str] = set()
        self._closed = False
        self.alive_key = keys.alive_key(vehicle, process)
        net._token(self.alive_key, self, True)

    def publish(self, key: str, frame: bytes, t_pub: float | None = None) -> None:
        if self._closed:
            raise RuntimeError(f"bus {self.process} is closed")
        self.net._deliver(key, bytes(frame), self.clock() if t_pub is None else float(t_pub))

    def matched(self, key: str) -> bool:
        return any(not sub._closed and keys.intersects(sub.key_expr, key) for _, sub, _ in self.net._subs)

    def subscribe(self, key_expr: str, *, latest: bool | None = None, link: LinkEmulator | None = None,
                  callback: Callable[[Sample], None] | None = None, bound: int | None = None) -> Subscription:
        if callback is not None and link is not None:
            raise ValueError("subscribe: a callback subscription cannot have a link emulator")
        lat = keys.qos_for(key_expr).latest if latest is None else latest
        sub = Subscription(key_expr, latest=lat, link=link, clock=self.clock, bound=bound)
        self.net._set_subs([*self.net._subs, (self, sub, callback)])
        return sub

    def watch_alive(self, key_expr: str = keys.ALL_ALIVE,
                    on_change: Callable[[str, bool], None] | None = None) -> Any:
        self.net._watchers.append((self, key_expr, on_change))
        for k in list(self.net._tokens):
            if keys.intersects(key_expr, k):
                self._on_alive(k, True, on_change)
        return key_expr

    def _on_alive(self, k: str, alive: bool, cb: Callable[[str, bool], None] | None) -> None:
        (self._alive.add if alive else self._alive.discard)(k)
        if cb is not None:
            cb(k, alive)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self.net._set_subs([s for s in self.net._subs if s[0] is not self])
        self.net._watchers = [w for w in self.net._watchers if w[0] is not self]
        self.net._token(self.alive_key, self, False)


# ---- codec layer --------------------------------------------------------------------------
class MsgSubscription:
    """Decoded messages of one subscription; malformed/rejected/invalid frames are counted in
    `stats` (an `RxStats`) and skipped, never raised."""

    def __init__(self, sub: Subscription, codec: Codec) -> None:
        self.sub = sub
        self.codec = codec
        self.stats = sub.stats
        self.last: Sample | None = None  # the sample of the last returned message

    def poll(self) -> Any:
        """Next valid decoded message, or None."""
        while (s := self.sub.poll()) is not None:
            m = self.codec.decode(s.frame, self.stats)
            if m is not None:
                self.stats.delivered += 1
                self.last = s
                return m
        return None

    def poll_values(self, cls: type) -> tuple | None:
        """`poll` for a subscription that carries message class `cls` only: the next valid
        message's field values (`Codec.decode_values`: constructor order), or None."""
        while (s := self.sub.poll()) is not None:
            v = self.codec.decode_values(s.frame, cls, self.stats)
            if v is not None:
                self.stats.delivered += 1
                self.last = s
                return v
        return None

    def drain(self) -> list[Any]:
        out = []
        while (m := self.poll()) is not None:
            out.append(m)
        return out

    def recv(self, timeout: float | None = None) -> Any:
        t0 = time.perf_counter()
        while True:
            rem = None if timeout is None else max(0.0, timeout - (time.perf_counter() - t0))
            s = self.sub.recv(rem)
            if s is None:
                return None
            m = self.codec.decode(s.frame, self.stats)
            if m is not None:
                self.stats.delivered += 1
                self.last = s
                return m

    @property
    def delays(self) -> DelayStats:
        return self.sub.delays

    def link_stats(self, time_usec: int = 0) -> Any:
        """A GEOL1_LINK_STATS message for this subscription."""
        st, d = self.stats, self.sub.delays
        us = lambda x: float(x * 1e6) if math.isfinite(x) else 0.0  # noqa: E731
        return Codec.message(
            "GEOL1_LINK_STATS", time_usec=time_usec, link=self.sub.key_expr[-48:],
            delivered=st.delivered, dropped=st.dropped, malformed=st.malformed_total,
            rejected=st.rejected, invalid=st.invalid, delay_p50_us=us(d.p50),
            delay_p99_us=us(d.p99), delay_max_us=us(d.max),
        )


class Node:
    """A bus plus a codec: publish and subscribe to *messages* by name.

    >>> node = Node(bus, Codec(system_id=1, component_id=1))
    >>> node.send("HEARTBEAT", type=2, autopilot=0)          # on geol1/<vehicle>/<process>/HEARTBEAT
    >>> imu = node.subscribe("HIL_SENSOR", process="plant")  # latest value (control link)
    >>> msg = imu.poll()                                     # decoded message or None
    """

    def __init__(self, bus: Bus, codec: Codec | None = None) -> None:
        self.bus = bus
        self.codec = codec if codec is not None else Codec()
        self.vehicle = bus.vehicle
        self.process = bus.process

    def send(self, name: str, /, t_pub: float | None = None, **fields: Any) -> bytes:
        frame = self.codec.pack(name, **fields)
        self.bus.publish(self.bus.key(name), frame, t_pub)
        return frame

    def send_msg(self, msg: Any, t_pub: float | None = None) -> bytes:
        frame = self.codec.encode(msg)
        self.bus.publish(self.bus.key(msg.msgname), frame, t_pub)
        return frame

    def subscribe(self, name: str, process: str = "*", *, vehicle: str | None = None,
                  latest: bool | None = None, link: LinkEmulator | None = None,
                  bound: int | None = None) -> MsgSubscription:
        """Message `name` from `process` (``*``: any) of `vehicle` (default: this bus's);
        `bound`: see `Subscription`."""
        k = f"{keys.ROOT}/{vehicle or self.vehicle}/{process}/{name}"
        return MsgSubscription(self.bus.subscribe(k, latest=latest, link=link, bound=bound), self.codec)

    def close(self) -> None:
        self.bus.close()
