"""WiFi link emulation: a seeded delivery-time queue (pure: numpy only, no I/O, no clocks).

A `LinkEmulator` sits on the receive side of one direction of one link. Each frame is `send`-ed
with the time it was published; the emulator drops it or gives it a delivery time, and
`pop_due(t_now)` releases the frames whose time has come. Times are plain seconds from any clock:
the sim clock in lockstep runs, the wall clock in real time. Nothing here reads a clock.

Model (per frame, in this order):
1. **Outages** (roaming): outage starts form a Poisson process of rate `outage_rate_hz`, each lasts
   U(`outage_min_ms`, `outage_max_ms`); a frame sent during an outage is lost.
2. **Gilbert-Elliott burst loss**: a two-state Markov chain stepped once per frame, Good -> Bad with
   probability `p_good_bad`, Bad -> Good with `p_bad_good`; a frame is lost with `loss_good` or
   `loss_bad` in the current state. Stationary loss = pi_B loss_bad + (1 - pi_B) loss_good with
   pi_B = p_good_bad / (p_good_bad + p_bad_good); with loss_bad = 1 and loss_good = 0 the mean
   loss-burst length is 1 / p_bad_good frames.
3. **Delay**: `delay_ms` + jitter (`jitter_dist`: exponential with mean `jitter_ms`, half-normal
   with scale `jitter_ms`, uniform on [0, 2 jitter_ms], or none).
4. **Periodic stalls** (power-save / DTIM buffering): in every `stall_period_s` a window of
   `stall_ms` (random phase) holds frames; a frame that would arrive inside it arrives at its end.
5. **Order**: unless `reorder`, a frame is never delivered before the one sent before it (a WiFi
   queue is FIFO); with `reorder` each frame keeps its own delay and may overtake.

Each direction gets its own `numpy.random.Generator` (`direction_seed(seed, name)`), so changing
the traffic on one direction never changes the other's losses.
"""

from __future__ import annotations

import heapq
import math
import zlib
from collections import deque
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any, Generic, TypeVar

import numpy as np

from geol1.config import ConfigError, from_dict, in_range, load_toml, positive, require

T = TypeVar("T")

_JITTER = ("none", "exponential", "normal", "uniform")


@dataclass(frozen=True)
class LinkProfile:
    """One direction of an emulated link. Times in ms unless the name says s."""

    name: str = "custom"
    delay_ms: float = 0.0  # fixed one-way delay
    jitter_ms: float = 0.0  # jitter scale (see jitter_dist)
    jitter_dist: str = "exponential"
    loss_good: float = 0.0  # loss probability in the Good state
    loss_bad: float = 1.0  # loss probability in the Bad state
    p_good_bad: float = 0.0  # per-frame transition probability Good -> Bad
    p_bad_good: float = 1.0  # per-frame transition probability Bad -> Good
    stall_period_s: float = 0.0  # 0 = no stalls
    stall_ms: float = 0.0
    outage_rate_hz: float = 0.0  # 0 = no outages
    outage_min_ms: float = 50.0
    outage_max_ms: float = 500.0
    reorder: bool = False

    def __post_init__(self) -> None:
        for f in ("delay_ms", "jitter_ms", "stall_ms", "outage_rate_hz", "stall_period_s"):
            positive(getattr(self, f), f, allow_zero=True)
        require(self.jitter_dist in _JITTER, "jitter_dist", f"must be one of {_JITTER}, got {self.jitter_dist!r}")
        for f in ("loss_good", "loss_bad", "p_good_bad", "p_bad_good"):
            in_range(getattr(self, f), 0.0, 1.0, f)
        require(self.p_good_bad == 0.0 or self.p_bad_good > 0.0, "p_bad_good",
                "must be > 0 when p_good_bad > 0 (the Bad state must be left)")
        require(self.stall_period_s == 0.0 or self.stall_ms < 1e3 * self.stall_period_s, "stall_ms",
                f"must be shorter than stall_period_s ({self.stall_period_s} s)")
        positive(self.outage_min_ms, "outage_min_ms", allow_zero=True)
        require(self.outage_max_ms >= self.outage_min_ms, "outage_max_ms", "must be >= outage_min_ms")

    # ---- what the model should produce (used by tests and `geol1 log info`) ----
    @property
    def pi_bad(self) -> float:
        s = self.p_good_bad + self.p_bad_good
        return self.p_good_bad / s if s > 0 else 0.0

    @property
    def expected_ge_loss(self) -> float:
        """Stationary Gilbert-Elliott loss rate (without outages)."""
        return self.pi_bad * self.loss_bad + (1.0 - self.pi_bad) * self.loss_good

    @property
    def expected_mean_delay_ms(self) -> float:
        """Mean delay without stalls and FIFO hold-back."""
        j = {"none": 0.0, "exponential": self.jitter_ms, "uniform": self.jitter_ms,
             "normal": self.jitter_ms * math.sqrt(2.0 / math.pi)}[self.jitter_dist]
        return self.delay_ms + j

    @property
    def is_ideal(self) -> bool:
        return self == replace(IDEAL, name=self.name)


IDEAL = LinkProfile(name="ideal")
PROFILES: dict[str, LinkProfile] = {
    "ideal": IDEAL,
    # typical 5 GHz WiFi, power-save off: ~1-3 ms one-way, ~0.3 % loss in short bursts (FACTS.md)
    "wifi": LinkProfile(name="wifi", delay_ms=1.0, jitter_ms=0.8, jitter_dist="exponential",
                        loss_good=0.0005, loss_bad=0.8, p_good_bad=0.002, p_bad_good=0.5),
    # a busy channel: longer queueing, 3-4 % loss in bursts of ~5, DTIM/power-save stalls
    "wifi-congested": LinkProfile(name="wifi-congested", delay_ms=3.0, jitter_ms=4.0,
                                  jitter_dist="exponential", loss_good=0.002, loss_bad=0.9,
                                  p_good_bad=0.008, p_bad_good=0.2, stall_period_s=1.024,
                                  stall_ms=80.0, reorder=False),
    # wifi plus a roaming outage (50-500 ms) every ~10 s on average
    "roaming": LinkProfile(name="roaming", delay_ms=1.0, jitter_ms=0.8, jitter_dist="exponential",
                           loss_good=0.0005, loss_bad=0.8, p_good_bad=0.002, p_bad_good=0.5,
                           outage_rate_hz=0.1, outage_min_ms=50.0, outage_max_ms=500.0),
}


def load_profiles(path: str | Path) -> dict[str, LinkProfile]:
    """Custom profiles from TOML: ``[profile.NAME]`` tables, optionally ``base = "wifi"``."""
    data = load_toml(path)
    tables = data.get("profile", {})
    if not isinstance(tables, dict):
        raise ConfigError(f"{path}: 'profile' must be a table of [profile.NAME] tables")
    out = {}
    for name, table in tables.items():
        if not isinstance(table, dict):
            raise ConfigError(f"{path}: profile.{name} must be a [profile.{name}] table, got {table!r}")
        out[name] = profile_from_dict(dict(table, name=name), f"profile.{name}")
    return out


def profile_from_dict(d: dict[str, Any], where: str = "link") -> LinkProfile:
    """A profile from a dict: ``{"base": "wifi", "delay_ms": 2}`` overrides a named profile."""
    d = dict(d)
    base = d.pop("base", d.pop("profile", None))
    if base is not None:
        if base not in PROFILES:
            raise ConfigError(f"{where}.base: unknown link profile {base!r} (known: {', '.join(PROFILES)})")
        merged = {f.name: getattr(PROFILES[base], f.name) for f in fields(LinkProfile)}
        if "name" not in d and len(d) > 0:  # overridden: not the base profile any more (QA: logged as it)
            merged["name"] = f"{base}+custom"
        merged.update(d)
        d = merged
    return from_dict(LinkProfile, d, where)


def get_profile(name_or_path: str, extra: dict[str, LinkProfile] | None = None) -> LinkProfile:
    """A named profile (`PROFILES` or `extra`), or ``file.toml:NAME``."""
    if ":" in name_or_path and name_or_path.split(":", 1)[0].endswith(".toml"):
        path, name = name_or_path.split(":", 1)
        found = load_profiles(path)
        if name not in found:
            raise ConfigError(f"link.profile: {path} has no [profile.{name}] table "
                              f"(it has: {', '.join(f'[profile.{n}]' for n in found) or 'none'})")
        extra = {**(extra or {}), **found}
        name_or_path = name
    table = {**PROFILES, **(extra or {})}
    if name_or_path not in table:
        raise ConfigError(f"link.profile: unknown link profile {name_or_path!r} (known: {', '.join(table)})")
    return table[name_or_path]


def direction_seed(seed: int, direction: str) -> np.random.SeedSequence:
    """Independent, reproducible stream per direction (e.g. ``"ground->onboard"``)."""
    return np.random.SeedSequence([int(seed) & 0xFFFFFFFF, zlib.crc32(direction.encode())])


class DelayStats:
    """Rolling publish-to-delivery delay statistics (s) over the last `window` deliveries."""

    def __init__(self, window: int = 10_000) -> None:
        self._d: deque[float] = deque(maxlen=window)
        self.count = 0
        self.max = 0.0

    def add(self, delay_s: float) -> None:
        if math.isfinite(delay_s):
            self._d.append(delay_s)
            self.count += 1
            if delay_s > self.max:
                self.max = delay_s

    def percentile(self, q: float) -> float:
        """q-th percentile (0..100) in s; NaN with no data."""
        if not self._d:
            return float("nan")
        return float(np.percentile(np.fromiter(self._d, float, len(self._d)), q))

    @property
    def p50(self) -> float:
        return self.percentile(50.0)

    @property
    def p99(self) -> float:
        return self.percentile(99.0)


@dataclass
class LinkCounters:
    sent: int = 0
    delivered: int = 0
    lost_ge: int = 0  # Gilbert-Elliott loss
    lost_outage: int = 0
    stalled: int = 0  # frames held by a stall window
    reordered: int = 0  # frames delivered before an earlier-sent frame

    @property
    def dropped(self) -> int:
        return self.lost_ge + self.lost_outage


class LinkEmulator(Generic[T]):
    """Delivery-time queue for one direction. Items are opaque (frames, samples)."""

    _BATCH = 4096

    def __init__(self, profile: LinkProfile = IDEAL, seed: int | np.random.SeedSequence = 0,
                 direction: str = "") -> None:
        self.profile = profile
        ss = direction_seed(seed, direction) if isinstance(seed, int) else seed
        self._rng = np.random.default_rng(ss)
        self._u = np.empty(0)
        self._ui = 0
        self._bad = False
        self._heap: list[tuple[float, int, float, T]] = []
        self._n = 0
        self._last_delivery = -math.inf
        self._max_seq_out = -1
        self.counters = LinkCounters()
        self.delays = DelayStats()
        self.loss_bursts: list[int] = []  # lengths of completed runs of consecutive losses
        self._run = 0
        p = profile
        self._stall_phase = float(self._uniform()) * p.stall_period_s if p.stall_period_s > 0 else 0.0
        self._outage_next = -math.inf if p.outage_rate_hz > 0 else math.inf
        self._outage_end = -math.inf
        self._t0: float | None = None

    # -- random numbers in batches (numpy per-scalar calls cost ~1 us each) --
    def _uniform(self) -> float:
        if self._ui >= len(self._u):
            self._u = self._rng.random(self._BATCH)
            self._ui = 0
        x = self._u[self._ui]
        self._ui += 1
        return float(x)

    def _in_outage(self, t: float) -> bool:
        p = self.profile
        if p.outage_rate_hz <= 0:
            return False
        if self._t0 is None:
            self._t0 = t
            self._outage_next = t + (-math.log(1.0 - self._uniform()) / p.outage_rate_hz)
        while t >= self._outage_next:
            start = self._outage_next
            dur = 1e-3 * (p.outage_min_ms + (p.outage_max_ms - p.outage_min_ms) * self._uniform())
            self._outage_end = max(self._outage_end, start + dur)
            self._outage_next = start + dur + (-math.log(1.0 - self._uniform()) / p.outage_rate_hz)
        return t < self._outage_end

    def _jitter_s(self) -> float:
        p = self.profile
        if p.jitter_ms <= 0 or p.jitter_dist == "none":
            return 0.0
        u = self._uniform()
        if p.jitter_dist == "exponential":
            j = -math.log(1.0 - u) * p.jitter_ms
        elif p.jitter_dist == "uniform":
            j = 2.0 * p.jitter_ms * u
        else:  # half-normal via Box-Muller
            u2 = self._uniform()
            j = abs(math.sqrt(-2.0 * math.log(1.0 - u)) * math.cos(2.0 * math.pi * u2)) * p.jitter_ms
        return 1e-3 * j

    def _lost(self, t: float) -> bool:
        p = self.profile
        if self._in_outage(t):
            self.counters.lost_outage += 1
            return True
        if p.p_good_bad > 0 or p.loss_good > 0:
            if self._bad:
                if self._uniform() < p.p_bad_good:
                    self._bad = False
            elif self._uniform() < p.p_good_bad:
                self._bad = True
            loss = p.loss_bad if self._bad else p.loss_good
            if loss > 0 and self._uniform() < loss:
                self.counters.lost_ge += 1
                return True
        return False

    def send(self, item: T, t_send: float) -> bool:
        """Offer one item published at `t_send` (s). False when the link drops it."""
        p = self.profile
        self.counters.sent += 1
        if self._lost(t_send):
            self._run += 1
            return False
        if self._run:
            self.loss_bursts.append(self._run)
            self._run = 0
        t = t_send + 1e-3 * p.delay_ms + self._jitter_s()
        if p.stall_period_s > 0 and p.stall_ms > 0:
            k = math.floor((t - self._stall_phase) / p.stall_period_s)
            w0 = self._stall_phase + k * p.stall_period_s
            if t < w0 + 1e-3 * p.stall_ms:
                t = w0 + 1e-3 * p.stall_ms
                self.counters.stalled += 1
        if not p.reorder:
            t = max(t, self._last_delivery)
            self._last_delivery = t
        heapq.heappush(self._heap, (t, self._n, t_send, item))
        self._n += 1
        return True

    def next_due(self) -> float | None:
        """Delivery time of the next queued item (s), or None."""
        return self._heap[0][0] if self._heap else None

    def pending(self) -> int:
        return len(self._heap)

    def pop_due(self, t_now: float) -> list[tuple[float, T]]:
        """Items due by `t_now`, in delivery order: [(t_delivery, item)]."""
        out = []
        h = self._heap
        while h and h[0][0] <= t_now:
            t, n, t_send, item = heapq.heappop(h)
            if n < self._max_seq_out:
                self.counters.reordered += 1
            else:
                self._max_seq_out = n
            self.counters.delivered += 1
            self.delays.add(t - t_send)
            out.append((t, item))
        return out
