"""The dashboard's data model: per-topic arrays -> named signals, derived series, seek by time.

No viser here (the views live in `app.py`), so everything below is unit-testable on arrays.

Input is a mapping ``topic -> {"t": (n,) s, field: (n,) or (n, k)}`` of decoded MAVLink fields,
as the protocols MCAP reader returns them (`geol1.tools.dashboard.source` adapts it), keyed
``geol1/<vehicle>/<process>/<MSG_NAME>``. Signals are looked up by message name (the last key
component) and field, so the dashboard works with whatever subset a log holds; a missing
signal only hides its plot series.

Frames: positions and rotations stay in the paper's inertial NED-like frame (e3 down) and body
FRD inside `FlightData`; `ViewerTrack` converts them *once* to the viewer's z-up frame
(`geol1.frames.ned_to_up`, `R_ned_to_up`) at load.
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field

import numpy as np

from geol1.frames import R_ned_to_up, ned_to_up
from geol1.protocols.statustext import Joiner
from geol1.so3 import Psi as psi_of
from geol1.so3 import R_to_quat, quat_to_R

Topics = Mapping[str, Mapping[str, np.ndarray]]

PLOT_POINTS = 1500  # decimation target per plot (a few thousand points at most, issue 6)


# --- signals --------------------------------------------------------------------------------


@dataclass(frozen=True)
class Signal:
    """One sampled signal: times ``t`` (n,) in s, sorted, and values ``y`` (n,) or (n, k).

    Only finite rows are kept (`make`), so nothing derived from a signal can carry NaN to a plot.
    """

    t: np.ndarray
    y: np.ndarray

    @staticmethod
    def make(t: np.ndarray, y: np.ndarray) -> Signal | None:
        """Drop non-finite rows, sort by time; None when nothing finite is left."""
        t = np.asarray(t, dtype=float).reshape(-1)
        y = np.asarray(y, dtype=float)
        if y.shape[0] != t.shape[0]:
            raise ValueError(f"signal: {t.shape[0]} times but {y.shape[0]} values")
        ok = np.isfinite(t)
        ok &= np.all(np.isfinite(y.reshape(len(t), -1)), axis=1) if len(t) else ok
        t, y = t[ok], y[ok]
        if t.size == 0:
            return None
        if np.any(np.diff(t) < 0):
            order = np.argsort(t, kind="stable")
            t, y = t[order], y[order]
        t.setflags(write=False)
        y.setflags(write=False)
        return Signal(t, y)

    def __len__(self) -> int:
        return int(self.t.size)

    def index(self, t: float) -> int:
        """Index of the last sample at or before ``t`` (zero-order hold; 0 before the first)."""
        return max(int(np.searchsorted(self.t, t, side="right")) - 1, 0)

    def at(self, t: float) -> np.ndarray:
        return self.y[self.index(t)]

    def column(self, k: int) -> Signal:
        return Signal(self.t, self.y[:, k])

    def norm(self) -> Signal:
        """Row-wise Euclidean norm of a vector signal."""
        return Signal(self.t, np.linalg.norm(self.y.reshape(len(self.t), -1), axis=1))

    def hold_onto(self, t: np.ndarray) -> np.ndarray:
        """Values resampled at times ``t`` by zero-order hold (edge values outside the range)."""
        idx = np.clip(np.searchsorted(self.t, t, side="right") - 1, 0, len(self.t) - 1)
        return self.y[idx]


def decimate(sig: Signal, grid: np.ndarray, *, peak: bool = False) -> np.ndarray:
    """Values of a scalar signal on a uniform time ``grid`` (n,): always finite.

    ``peak=False`` interpolates linearly (smooth signals); ``peak=True`` takes, per grid cell,
    the sample of largest magnitude so short spikes (link delay, loop overruns) survive
    decimation. Empty cells are filled by interpolation; outside the signal's span, edge values.
    """
    y = np.asarray(sig.y, dtype=float)
    if y.ndim != 1:
        raise ValueError("decimate: scalar signal expected")
    if len(sig) == 1:
        return np.full(grid.shape, y[0])
    if not peak or len(sig) <= grid.size:
        return np.interp(grid, sig.t, y)
    # Cell k is [grid[k] - h/2, grid[k] + h/2).
    h = (grid[-1] - grid[0]) / max(grid.size - 1, 1)
    cell = (
        np.floor((sig.t - grid[0]) / h + 0.5).astype(np.int64)
        if h > 0
        else np.zeros(len(sig), np.int64)
    )
    inside = (cell >= 0) & (cell < grid.size)
    cell, yy = cell[inside], y[inside]
    out = np.interp(grid, sig.t, y)
    if cell.size:
        mag = np.abs(yy)
        order = np.lexsort((mag, cell))  # by cell, then magnitude ascending: last per cell wins
        cs, ys = cell[order], yy[order]
        last = np.r_[cs[1:] != cs[:-1], True]
        out[cs[last]] = ys[last]
    return out


# --- topic lookup ---------------------------------------------------------------------------


def msg_name(topic: str) -> str:
    return topic.rstrip("/").rsplit("/", 1)[-1]


def process_name(topic: str) -> str:
    parts = topic.strip("/").split("/")
    return parts[-2] if len(parts) >= 2 else ""


def find_topic(
    topics: Topics, names: Iterable[str], process: str | None = None, prefer: str | None = None
) -> str | None:
    """First topic whose message name is in ``names`` (in order of ``names``), or None.

    ``process`` requires that publisher; ``prefer`` takes it first when several publish it.
    """
    for name in names:
        hits = [
            t
            for t in sorted(topics)
            if msg_name(t) == name and (process is None or process_name(t) == process)
        ]
        if hits:
            preferred = [t for t in hits if process_name(t) == prefer]
            return (preferred or hits)[0]
    return None


def field_of(arrays: Mapping[str, np.ndarray], *names: str) -> np.ndarray | None:
    for n in names:
        if n in arrays:
            return np.asarray(arrays[n], dtype=float)
    return None


def signal_of(
    topics: Topics, msgs: Iterable[str], *fields: str, process: str | None = None
) -> Signal | None:
    """Signal of the first matching message that has one of ``fields``."""
    for m in msgs:
        topic = find_topic(topics, [m], process)
        if topic is None:
            continue
        arr = topics[topic]
        y = field_of(arr, *fields)
        if y is not None and "t" in arr and len(arr["t"]) == len(y):
            return Signal.make(arr["t"], y)
    return None


def vec3_of(
    topics: Topics,
    msgs: Iterable[str],
    names: tuple[str, str, str],
    array_name: str | None = None,
    prefer: str | None = None,
) -> Signal | None:
    """A 3-vector signal from three scalar fields (x, y, z) or one array field."""
    for m in msgs:
        topic = find_topic(topics, [m], prefer=prefer)
        if topic is None:
            continue
        arr = topics[topic]
        if array_name and array_name in arr:
            y = np.asarray(arr[array_name], dtype=float)
            if y.ndim == 2 and y.shape[1] >= 3:
                return Signal.make(arr["t"], y[:, :3])
        if all(n in arr for n in names):
            return Signal.make(
                arr["t"], np.stack([np.asarray(arr[n], float) for n in names], axis=1)
            )
    return None


# --- events ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class Event:
    """A timeline marker: flight-state change, failsafe or STATUSTEXT line (t in s)."""

    t: float
    kind: str  # "state", "failsafe", "status"
    text: str
    severity: int = 6  # MAVLink MAV_SEVERITY (0 emergency .. 7 debug)


SEVERITY = ("EMERG", "ALERT", "CRIT", "ERROR", "WARN", "NOTICE", "INFO", "DEBUG")
_FAILSAFE_WORDS = ("failsafe", "fail-safe", "lost", "stale", "kill", "non-finite", "timeout")


def _text_of(v: object) -> str:
    if isinstance(v, bytes):
        v = v.split(b"\0", 1)[0].decode("utf-8", "replace")
    return str(v).split("\0", 1)[0].strip()


def _int0(v: object) -> int:
    try:
        f = float(v)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return 0
    return int(f) if math.isfinite(f) else 0


#: an onboard state-machine event as its STATUSTEXT says it (onboard.state_machine.Event.text)
_TRANSITION = re.compile(r"^(?P<kind>[\w-]+): (?P<src>[A-Z][A-Z_]*) -> (?P<dst>[A-Z][A-Z_]*) \((?P<why>.*)\)$",
                         re.DOTALL)
_MAV_STATE = {0: "UNINIT", 1: "BOOT", 2: "CALIBRATING", 3: "STANDBY", 4: "ACTIVE", 5: "CRITICAL",
              6: "EMERGENCY", 7: "POWEROFF", 8: "FLIGHT_TERMINATION"}


def events_of(topics: Topics) -> tuple[list[Event], list[Event]]:
    """(state/failsafe markers, STATUSTEXT log) from STATUSTEXT and HEARTBEAT topics.

    Flight-state changes are the onboard's state-machine events, "kind: SRC -> DST (reason)"
    STATUSTEXTs (chunked ones joined), at their own times (QA: dated from the 1 Hz HEARTBEAT
    they were up to 1 s late, and ARMED -> FLYING, which the heartbeat does not show, was never
    there). Only a log without such texts falls back to the onboard's HEARTBEAT (armed flag and
    MAV_STATE; its custom_mode is the peers bitmask, no flight mode)."""
    markers: list[Event] = []
    status: list[Event] = []
    # flight state is the onboard's (the plant's and ground's heartbeats only say they are up)
    beats = [t for t in topics if msg_name(t) == "HEARTBEAT"]
    state_from = {t for t in beats if process_name(t) == "onboard"} or set(beats)
    transitions = False
    for topic in sorted(topics):
        arr = topics[topic]
        name = msg_name(topic)
        if name == "STATUSTEXT" and "text" in arr:
            n = len(arr["t"])
            sev = arr.get("severity", np.full(n, 6))
            ids, seqs = arr.get("id", np.zeros(n)), arr.get("chunk_seq", np.zeros(n))
            joiner = Joiner()  # MAVLink 2 chunks of a long text, joined (protocols.statustext)
            for t, text, s, i, q in zip(arr["t"], arr["text"], sev, ids, seqs):
                # the chunk as sent (a chunk's edge may be a space: stripping it merged words and
                # made a full 50-byte chunk look like the last one); the joined text is stripped
                raw = text.split(b"\0", 1)[0].decode("utf-8", "replace") if isinstance(text, bytes) else str(text)
                whole = joiner.add(float(t), int(s), raw, _int0(i), _int0(q))
                if whole is None:
                    continue
                body = _text_of(whole[2])
                ev = Event(whole[0], "status", f"[{process_name(topic)}] {body}", whole[1])
                status.append(ev)
                low = ev.text.lower()
                failsafe = any(w in low for w in _FAILSAFE_WORDS)
                m = _TRANSITION.match(body) if process_name(topic) in ("onboard", "") else None
                if m is not None and m["src"] != m["dst"]:
                    transitions = True
                    markers.append(Event(ev.t, "failsafe" if failsafe else "state",
                                         f"[{process_name(topic)}] {m['src']} → {m['dst']}: {m['kind']} "
                                         f"({m['why']})", ev.severity))
                elif failsafe:
                    markers.append(Event(ev.t, "failsafe", ev.text, ev.severity))
    for topic in sorted(state_from) if not transitions else ():
        arr = topics[topic]
        if "base_mode" not in arr:
            continue
        mode = np.asarray(arr["base_mode"]).astype(np.int64)
        sysst = np.asarray(arr.get("system_status", np.zeros(len(mode)))).astype(np.int64)
        prev = None
        for t, b, st in zip(arr["t"], mode, sysst):
            cur = (bool(b & 128), int(st))  # MAV_MODE_FLAG_SAFETY_ARMED = 128
            if cur != prev:
                armed = "armed" if cur[0] else "disarmed"
                text = (f"[{process_name(topic)}] {armed}, {_MAV_STATE.get(cur[1], f'MAV_STATE {cur[1]}')}"
                        " (HEARTBEAT, 1 Hz: up to 1 s late)")
                markers.append(Event(float(t), "state", text))
                prev = cur
    markers.sort(key=lambda e: e.t)
    status.sort(key=lambda e: e.t)
    return markers, status


# --- the flight ---------------------------------------------------------------------------


@dataclass(frozen=True)
class PlotSeries:
    label: str
    signal: Signal  # scalar
    color: str
    peak: bool = False
    dash: bool = False


@dataclass(frozen=True)
class PlotSpec:
    """One uPlot chart: title, unit and its scalar series (only those the log has)."""

    key: str
    title: str
    unit: str
    series: tuple[PlotSeries, ...]


@dataclass
class FlightData:
    """A flight as named signals (NED/FRD, SI units) on their own time bases, t in s from start.

    Each attribute is a `Signal` or None when the log lacks it. `seek(t)` gives the state at a
    time; `plots()` the decimated, NaN-free plot data; `summary()` the Table-3 figures.
    """

    x: Signal | None = None  # true position (n, 3), m
    R: Signal | None = None  # true attitude (n, 3, 3) body FRD -> NED
    x_d: Signal | None = None  # desired position (n, 3)
    R_d: Signal | None = None  # desired attitude
    R_hat: Signal | None = None  # reference-model attitude
    f: Signal | None = None  # collective thrust, N
    Psi: Signal | None = None
    Psi_hat: Signal | None = None
    Psi_tilde: Signal | None = None
    e_Omega: Signal | None = None  # (n, 3) rad/s
    e_Omega_tilde: Signal | None = None  # (n, 3) rad/s
    theta: Signal | None = None  # (n, 3) N m, true uncertainty (simulation only)
    theta_hat: Signal | None = None
    theta_f: Signal | None = None  # C(s) theta_hat
    rotors: Signal | None = None  # (n, 4) actuator commands, -1..1 or N
    link_delay: Signal | None = None  # ms
    link_drops: Signal | None = None  # cumulative count
    loop_dt: Signal | None = None  # onboard loop period or jitter, us
    deadline_miss: Signal | None = None  # cumulative count: the onboard's (else the one process)
    events: list[Event] = field(default_factory=list)
    status: list[Event] = field(default_factory=list)
    t_start: float = 0.0
    t_end: float = 0.0
    source: str = ""
    notes: list[str] = field(default_factory=list)  # e.g. "truncated log: read linearly"
    truncated: bool = False
    damage: list = field(default_factory=list)  # "<file>: <what does not read>" (mcap_log.Damage)
    files: list = field(default_factory=list)  # the log files read (replay)
    run_summary: dict = field(default_factory=dict)  # summary.json of a geol1 sil run, if any
    truncated_files: list = field(default_factory=list)
    m_g: float = 1.129 * 9.81  # hover thrust for the arrow scale, N
    link_delays: dict[str, Signal] = field(default_factory=dict)  # p99 delay per link, ms
    loop_periods: dict[str, Signal] = field(default_factory=dict)  # p99 period per process, us
    #: cumulative deadline misses per process (GEOL1_LOOP_TIMING; QA: plant + onboard summed,
    #: unlabeled, disagreed with summary.json's per-process ratios)
    deadline_misses: dict[str, Signal] = field(default_factory=dict)

    def signals(self) -> dict[str, Signal]:
        return {k: v for k, v in vars(self).items() if isinstance(v, Signal)}

    def __post_init__(self) -> None:
        sigs = list(self.signals().values())
        if sigs and self.t_end <= self.t_start:
            self.t_start = min(float(s.t[0]) for s in sigs)
            self.t_end = max(float(s.t[-1]) for s in sigs)

    @property
    def duration(self) -> float:
        return max(self.t_end - self.t_start, 0.0)

    @property
    def pos_err(self) -> Signal | None:
        """‖x − x_d‖ on x's time base (x_d held), m."""
        if self.x is None or self.x_d is None:
            return None
        return Signal(self.x.t, np.linalg.norm(self.x.y - self.x_d.hold_onto(self.x.t), axis=1))

    def sample_times(self) -> np.ndarray:
        """The playhead's sample grid for ±1-sample steps: the pose signal, else any signal."""
        for s in (self.x, self.R, self.Psi, *self.signals().values()):
            if s is not None:
                return s.t
        return np.array([self.t_start])

    # ---- plots ----
    def plots(self) -> list[PlotSpec]:
        C = ("#e6194b", "#3cb44b", "#4363d8", "#f58231", "#911eb4", "#42d4f4")
        out: list[PlotSpec] = []

        def add(key: str, title: str, unit: str, *series: PlotSeries | None) -> None:
            ss = tuple(s for s in series if s is not None)
            if ss:
                out.append(PlotSpec(key, title, unit, ss))

        def ps(label: str, sig: Signal | None, color: str, **kw: bool) -> PlotSeries | None:
            return None if sig is None else PlotSeries(label, sig, color, **kw)

        add("pos_err", "‖x − x_d‖", "m", ps("‖x − x_d‖", self.pos_err, C[0]))
        add(
            "psi",
            "Ψ (true), Ψ_hat (reference), Ψ_tilde (true vs reference)",
            "",
            ps("Ψ", self.Psi, C[0]),
            ps("Ψ_hat", self.Psi_hat, C[2]),
            ps("Ψ_tilde", self.Psi_tilde, C[1]),
        )
        add(
            "e_Omega",
            "‖e_Ω‖, ‖ẽ_Ω‖",
            "rad/s",
            ps("‖e_Ω‖", None if self.e_Omega is None else self.e_Omega.norm(), C[0]),
            ps("‖ẽ_Ω‖", None if self.e_Omega_tilde is None else self.e_Omega_tilde.norm(), C[1]),
        )
        for k, axis in enumerate("xyz"):
            add(
                f"theta_{axis}",
                f"θ vs θ̂ vs C(s)θ̂, {axis}",
                "N m",
                ps(f"θ_{axis}", None if self.theta is None else self.theta.column(k), C[0]),
                ps(f"θ̂_{axis}", None if self.theta_hat is None else self.theta_hat.column(k), C[3]),
                ps(f"C(s)θ̂_{axis}", None if self.theta_f is None else self.theta_f.column(k), C[2]),
            )
        if self.rotors is not None:
            add(
                "rotors",
                "rotor commands",
                "",
                *(
                    ps(f"u{i + 1}", self.rotors.column(i), C[i])
                    for i in range(min(4, self.rotors.y.shape[1]))
                ),
            )
        delays = self.link_delays or (
            {"delay": self.link_delay} if self.link_delay is not None else {}
        )
        add(
            "link",
            "link delay p99 [ms] and drops",
            "",
            *(
                ps(f"{k} [ms]", v, C[i % 6], peak=True)
                for i, (k, v) in enumerate(list(delays.items())[:3])
            ),
            ps("dropped", self.link_drops, C[4], peak=True),
        )
        periods = self.loop_periods or ({"loop": self.loop_dt} if self.loop_dt is not None else {})
        add(
            "timing",
            "loop period p99 [µs] and deadline misses",
            "",
            *(
                ps(f"{k} [µs]", v, C[(i + 2) % 6], peak=True)
                for i, (k, v) in enumerate(list(periods.items())[:3])
            ),
            *(
                ps(f"deadline misses, {k}" if k else "deadline misses", v, C[(i + 5) % 6], peak=True)
                for i, (k, v) in enumerate(
                    list((self.deadline_misses or {"": self.deadline_miss}).items())[:3]
                )
            ),
        )
        return out

    def plot_grid(self, n: int = PLOT_POINTS) -> np.ndarray:
        return np.linspace(self.t_start, max(self.t_end, self.t_start + 1e-6), n)

    def plot_data(self, spec: PlotSpec, grid: np.ndarray) -> tuple[np.ndarray, ...]:
        """(x, y1, ..., yk) for uPlot, each finite, on ``grid`` (x in s from start of the flight)."""
        ys = tuple(decimate(s.signal, grid, peak=s.peak) for s in spec.series)
        return (grid - self.t_start, *ys)

    # ---- summary ----
    def summary(self) -> dict[str, float]:
        """Table-3 figures (mean and std of ‖x − x_d‖ and Ψ) plus a few run facts."""
        out: dict[str, float] = {"duration_s": self.duration}
        for name, sig in (("pos_err", self.pos_err), ("psi", self.Psi)):
            if sig is not None and len(sig):
                out[f"{name}_mean"] = float(np.mean(sig.y))
                out[f"{name}_std"] = float(np.std(sig.y))
                out[f"{name}_max"] = float(np.max(sig.y))
        if self.link_drops is not None:
            out["link_dropped"] = float(self.link_drops.y[-1])
        for proc, sig in self.deadline_misses.items():  # per process, never summed
            out[f"deadline_misses_{proc}"] = float(sig.y[-1])
        out["failsafe_events"] = float(sum(1 for e in self.events if e.kind == "failsafe"))
        return out

    # ---- seek ----
    def seek(self, t: float) -> Snapshot:
        """State at time ``t`` (s, absolute like the signals), by zero-order hold."""
        t = min(max(t, self.t_start), self.t_end)

        def at(s: Signal | None) -> np.ndarray | None:
            return None if s is None else s.at(t)

        return Snapshot(
            t=t,
            x=at(self.x),
            R=at(self.R),
            x_d=at(self.x_d),
            R_d=at(self.R_d),
            R_hat=at(self.R_hat),
            f=None if self.f is None else float(self.f.at(t)),
            rotors=at(self.rotors),
            Psi=None if self.Psi is None else float(self.Psi.at(t)),
        )


@dataclass(frozen=True)
class Snapshot:
    """The flight at one time (NED/FRD); fields None when the log lacks them."""

    t: float
    x: np.ndarray | None
    R: np.ndarray | None
    x_d: np.ndarray | None
    R_d: np.ndarray | None
    R_hat: np.ndarray | None
    f: float | None
    rotors: np.ndarray | None
    Psi: float | None


# --- viewer frame ---------------------------------------------------------------------------


@dataclass(frozen=True)
class ViewerTrack:
    """Poses converted once to the viewer's z-up frame: positions (n, 3), quaternions wxyz (n, 4).

    Each is aligned with the time base of its source signal in `FlightData`.
    """

    t_x: np.ndarray
    p: np.ndarray  # true position, z-up
    t_R: np.ndarray
    q: np.ndarray  # true attitude, body FLU -> z-up
    t_xd: np.ndarray
    p_d: np.ndarray
    t_Rd: np.ndarray
    q_d: np.ndarray
    t_Rhat: np.ndarray
    q_hat: np.ndarray

    @staticmethod
    def of(fd: FlightData) -> ViewerTrack:
        def pos(s: Signal | None) -> tuple[np.ndarray, np.ndarray]:
            if s is None:
                return np.zeros(1), np.zeros((1, 3))
            return s.t, ned_to_up(s.y)

        def rot(s: Signal | None) -> tuple[np.ndarray, np.ndarray]:
            if s is None:
                return np.zeros(1), np.array([[1.0, 0.0, 0.0, 0.0]])
            return s.t, R_to_quat(R_ned_to_up(s.y))

        t_x, p = pos(fd.x)
        t_R, q = rot(fd.R)
        t_xd, p_d = pos(fd.x_d)
        t_Rd, q_d = rot(fd.R_d)
        t_Rh, q_h = rot(fd.R_hat)
        return ViewerTrack(t_x, p, t_R, q, t_xd, p_d, t_Rd, q_d, t_Rh, q_h)

    @staticmethod
    def _i(t_axis: np.ndarray, t: float) -> int:
        return max(int(np.searchsorted(t_axis, t, side="right")) - 1, 0)

    def at(self, t: float) -> dict[str, np.ndarray]:
        """Viewer-frame pose of each body at time ``t`` (zero-order hold)."""
        return {
            "p": self.p[self._i(self.t_x, t)],
            "q": self.q[self._i(self.t_R, t)],
            "p_d": self.p_d[self._i(self.t_xd, t)],
            "q_d": self.q_d[self._i(self.t_Rd, t)],
            "q_hat": self.q_hat[self._i(self.t_Rhat, t)],
        }

    def path(self, which: str, t_hi: float | None = None, n: int = 2000) -> np.ndarray:
        """Decimated polyline (m, 3) of the true ('p') or desired ('p_d') path up to ``t_hi``."""
        t_axis, p = (self.t_x, self.p) if which == "p" else (self.t_xd, self.p_d)
        k = len(p) if t_hi is None else self._i(t_axis, t_hi) + 1
        if k <= n:
            return p[:k]
        idx = np.unique(np.r_[np.linspace(0, k - 1, n).astype(np.int64), k - 1])
        return p[idx]


# --- building from topics ----------------------------------------------------------------

# Message names per signal, in order of preference: the geol1 dialect (protocols/geol1.xml)
# first, common.xml fallbacks after.
L1_MSGS = ("GEOL1_L1_TELEMETRY",)
TRUTH_MSGS = ("GEOL1_PLANT_TRUTH", "GEOL1_TRUTH")


def _quat_signal(
    topics: Topics, msgs: Iterable[str], fields: tuple[str, ...], prefer: str | None = None
) -> Signal | None:
    """Attitude from a quaternion (w, x, y, z) array field or q1..q4 scalars -> (n, 3, 3)."""
    for m in msgs:
        topic = find_topic(topics, [m], prefer=prefer)
        if topic is None:
            continue
        arr = topics[topic]
        q = None
        for f in fields:
            if f in arr and np.ndim(arr[f]) == 2 and np.shape(arr[f])[1] == 4:
                q = np.asarray(arr[f], float)
                break
        if q is None and all(k in arr for k in ("q1", "q2", "q3", "q4")):
            q = np.stack([np.asarray(arr[k], float) for k in ("q1", "q2", "q3", "q4")], axis=1)
        if q is None:
            continue
        n = np.linalg.norm(q, axis=1)
        ok = np.isfinite(n) & (n > 1e-9)
        R = np.full((len(q), 3, 3), np.nan)
        if np.any(ok):
            R[ok] = quat_to_R(q[ok])
        return Signal.make(arr["t"], R)
    return None


def _grouped(arr: Mapping[str, np.ndarray], by: str) -> dict[str, np.ndarray]:
    """Row masks per value of a string field (e.g. GEOL1_LINK_STATS.link)."""
    if by not in arr:
        return {"": np.ones(len(arr["t"]), bool)}
    labels = np.array([_text_of(v) for v in arr[by]])
    return {str(v): labels == v for v in np.unique(labels)}


def _sum_of_latest(parts: list[Signal]) -> Signal | None:
    """Sum of cumulative counters that live on different time bases (held between samples)."""
    parts = [p for p in parts if p is not None]
    if not parts:
        return None
    t = np.unique(np.concatenate([p.t for p in parts]))
    return Signal.make(t, sum(p.hold_onto(t) for p in parts))


def flight_from_topics(topics: Topics, *, source: str = "", m_g: float | None = None) -> FlightData:
    """Build a `FlightData` from decoded per-topic arrays (see the module docstring).

    Sources (first found wins): true pose from the logged Foxglove pose (`POSE_TRUE`), the
    plant's LOCAL_POSITION_NED / HIL_STATE_QUATERNION, else mocap; desired position from the
    desired pose or POSITION_TARGET_LOCAL_NED; R_hat, R_d, f, Ψ, Ψ̂, Ψ̃, θ̂, C(s)θ̂ and the
    angular-velocity errors from GEOL1_L1_TELEMETRY; rotor commands from HIL_ACTUATOR_CONTROLS;
    link delay and drops from GEOL1_LINK_STATS (per link); loop timing from GEOL1_LOOP_TIMING.
    """
    topics = {k: v for k, v in topics.items() if "t" in v and len(v["t"]) > 0}
    kw: dict[str, object] = {}

    kw["x"] = vec3_of(
        topics, ("LOCAL_POSITION_NED", "ATT_POS_MOCAP"), ("x", "y", "z"), prefer="plant"
    )
    kw["R"] = _quat_signal(
        topics,
        ("HIL_STATE_QUATERNION", "ATTITUDE_QUATERNION", "ATT_POS_MOCAP"),
        ("attitude_quaternion", "q"),
        prefer="plant",
    )
    kw["x_d"] = vec3_of(topics, ("POSITION_TARGET_LOCAL_NED",), ("x", "y", "z"), prefer="ground")
    kw["R_d"] = _quat_signal(
        topics, (*L1_MSGS, "GEOL1_THRUST_SETPOINT", "SET_ATTITUDE_TARGET"), ("q_d", "q")
    )
    kw["R_hat"] = _quat_signal(topics, L1_MSGS, ("q_hat",))
    kw["f"] = signal_of(topics, L1_MSGS, "f")
    for name in ("Psi", "Psi_hat", "Psi_tilde", "theta_hat", "theta_f"):
        kw[name] = signal_of(topics, L1_MSGS, name)
    for name in ("e_Omega", "e_Omega_tilde"):  # the logged norm when there, else the vector
        n = signal_of(topics, L1_MSGS, f"{name}_norm")
        kw[name] = Signal(n.t, n.y[:, None]) if n is not None else signal_of(topics, L1_MSGS, name)
    kw["theta"] = signal_of(topics, TRUTH_MSGS, "theta", "theta_e")
    rot = signal_of(topics, ("HIL_ACTUATOR_CONTROLS",), "controls")
    if rot is not None and rot.y.ndim == 2:
        rot = Signal(rot.t, rot.y[:, :4])
    kw["rotors"] = rot

    link_delay: dict[str, Signal] = {}
    drops: list[Signal] = []
    for topic in sorted(topics):
        if msg_name(topic) != "GEOL1_LINK_STATS":
            continue
        arr = topics[topic]
        for link, mask in _grouped(arr, "link").items():
            sub = {k: np.asarray(v)[mask] for k, v in arr.items()}
            d = field_of(sub, "delay_p99_us", "delay_p50_us")
            if d is not None:
                s = Signal.make(sub["t"], d * 1e-3)
                if s is not None:
                    link_delay[f"{process_name(topic)}←{msg_name(link) or link}"] = s
            dr = field_of(sub, "dropped")
            if dr is not None:
                drops.append(Signal.make(sub["t"], dr))
    kw["link_delay"] = None
    if link_delay:  # the worst link (largest p99) for the single-series fields; all in extra
        kw["link_delay"] = max(link_delay.values(), key=lambda s: float(np.max(s.y)))
    kw["link_drops"] = _sum_of_latest(drops)

    loop: dict[str, Signal] = {}
    misses: dict[str, Signal] = {}
    for topic in sorted(topics):
        if msg_name(topic) != "GEOL1_LOOP_TIMING":
            continue
        arr = topics[topic]
        for proc, mask in _grouped(arr, "process").items():
            sub = {k: np.asarray(v)[mask] for k, v in arr.items()}
            p = field_of(sub, "period_p99_us", "period_p50_us")
            if p is not None:
                s = Signal.make(sub["t"], p)
                if s is not None:
                    loop[proc or process_name(topic)] = s
            m = field_of(sub, "deadline_misses")
            if m is not None:
                s = Signal.make(sub["t"], m)
                if s is not None:
                    misses[proc or process_name(topic)] = s
    kw["loop_dt"] = loop.get("onboard") or (next(iter(loop.values())) if loop else None)
    kw["deadline_miss"] = misses.get("onboard") or (next(iter(misses.values())) if misses else None)

    # Psi from poses when the controller did not log it (eq:att_config_error)
    if kw["Psi"] is None and kw["R"] is not None and kw["R_d"] is not None:
        R: Signal = kw["R"]  # type: ignore[assignment]
        R_d: Signal = kw["R_d"]  # type: ignore[assignment]
        kw["Psi"] = Signal.make(R.t, psi_of(R.y, R_d.hold_onto(R.t)))

    markers, status = events_of(topics)
    fd = FlightData(**kw, events=markers, status=status, source=source)  # type: ignore[arg-type]
    fd.link_delays = link_delay
    fd.loop_periods = loop
    fd.deadline_misses = misses
    if m_g is not None and math.isfinite(m_g) and m_g > 0:
        fd.m_g = m_g
    return fd
