"""Where the dashboard's data comes from: an MCAP log (replay) or the live bus (Zenoh).

Replay decodes the log *once* with the protocols MCAP reader (`geol1.protocols.mcap_log`; never
a second reader) into per-topic arrays and builds a `FlightData`; seeking is then in memory.
A truncated log (writer killed: no summary, no index) is read linearly by that reader up to its
last flushed chunk; `FlightData.truncated` is set and the page offers `recover`.

Live mode subscribes to ``geol1/<vehicle>/**`` on a Zenoh session of its own, decodes each
MAVLink frame with the protocols codec and appends its fields to a `TopicBuffer`; the dashboard
rebuilds a `FlightData` from it several times a second. Its own process: nothing here runs in
the 1 kHz loop's process.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from geol1.tools.dashboard.data import FlightData, flight_from_topics

# --- columnar accumulation ------------------------------------------------------------------


@dataclass
class _Columns:
    rows: list[dict[str, Any]] = field(default_factory=list)
    t: list[float] = field(default_factory=list)
    chunks: list[dict[str, np.ndarray]] = field(default_factory=list)
    last_t: float = -math.inf


def _to_array(values: list[Any]) -> np.ndarray | None:
    v0 = values[0]
    try:
        if isinstance(v0, (str, bytes)):
            return np.array(
                [v.decode("utf-8", "replace") if isinstance(v, bytes) else str(v) for v in values]
            )
        return np.array(values, dtype=float)  # JSON null (a NaN in the log) -> nan
    except (TypeError, ValueError):
        return None


class TopicBuffer:
    """Appendable per-topic field arrays: ``add(topic, t, fields)``; ``arrays()`` -> topics dict.

    ``max_rate`` (Hz) thins high-rate topics at intake to one row per 1/max_rate — the newest
    sample of that interval, so the last sample received is always there (STATUSTEXT, HEARTBEAT,
    COMMAND_ACK are never thinned); ``window`` (s) keeps only the newest part of a live flight.
    """

    KEEP_ALL = ("STATUSTEXT", "HEARTBEAT", "COMMAND_ACK")
    #: thinning keeps a sample 1/max_rate minus this fraction after the last one: a stream at
    #: exactly max_rate stays whole (QA: 4 ms differences of float seconds, or of sim-time
    #: stamps rounded to ns, fell below 1/250 s and ~26 % of a 250 Hz topic was thinned away)
    SLACK = 1e-3

    def __init__(self, max_rate: float | None = None, window: float | None = None) -> None:
        self.max_rate = max_rate
        self.window = window
        self._cols: dict[str, _Columns] = {}
        self._lock = threading.Lock()
        self.count = 0
        self.version = 0

    def add(self, topic: str, t: float, fields: dict[str, Any]) -> None:
        if not math.isfinite(t):
            return
        with self._lock:
            c = self._cols.get(topic)
            if c is None:
                c = self._cols[topic] = _Columns()
            name = topic.rsplit("/", 1)[-1]
            if (self.max_rate and name not in self.KEEP_ALL
                    and t - c.last_t < (1.0 - self.SLACK) / self.max_rate):
                if c.rows:  # thinned, but the newest sample always stays (live follows it)
                    c.rows[-1] = fields
                    c.t[-1] = t
                    self.version += 1
                    return
                # the row it would replace was already handed out by take_new(): keep this
                # newest sample as a row of its own rather than lose it
            c.last_t = t
            c.rows.append(fields)
            c.t.append(t)
            self.count += 1
            self.version += 1

    def _flush(self, c: _Columns) -> None:
        if not c.rows:
            return
        chunk: dict[str, np.ndarray] = {"t": np.asarray(c.t, dtype=float)}
        for k in c.rows[0]:  # one topic, one message type: the same fields in every row
            a = _to_array([r.get(k) for r in c.rows])
            if a is not None:
                chunk[k] = a
        c.chunks.append(chunk)
        c.rows, c.t = [], []

    def take_new(self) -> dict[str, dict[str, np.ndarray]]:
        """The rows added since the last call, as one array chunk per topic (they leave here)."""
        out: dict[str, dict[str, np.ndarray]] = {}
        with self._lock:
            for topic, c in self._cols.items():
                self._flush(c)
                if c.chunks:
                    out[topic] = (
                        c.chunks[-1]
                        if len(c.chunks) == 1
                        else {k: np.concatenate([ch[k] for ch in c.chunks]) for k in c.chunks[0]}
                    )
                    c.chunks = []
        return out

    def add_chunks(self, chunks: dict[str, dict[str, np.ndarray]]) -> None:
        """Append chunks made by another buffer's `take_new` (e.g. in a decoding process)."""
        with self._lock:
            for topic, chunk in chunks.items():
                self._cols.setdefault(topic, _Columns()).chunks.append(chunk)
                self.count += len(chunk["t"])
                self.version += 1

    def arrays(self) -> dict[str, dict[str, np.ndarray]]:
        out: dict[str, dict[str, np.ndarray]] = {}
        with self._lock:
            for topic, c in self._cols.items():
                self._flush(c)
                if len(c.chunks) > 1:
                    keys = set(c.chunks[0])
                    for ch in c.chunks[1:]:
                        keys &= set(ch)
                    merged = {}
                    for k in keys:
                        try:
                            merged[k] = np.concatenate([ch[k] for ch in c.chunks])
                        except ValueError:
                            pass
                    c.chunks = [merged]
                if not c.chunks:
                    continue
                arr = c.chunks[0]
                if self.window is not None and len(arr["t"]):
                    keep = arr["t"] >= arr["t"][-1] - self.window
                    if not np.all(keep):
                        arr = {k: v[keep] for k, v in arr.items()}
                        c.chunks = [arr]
                out[topic] = dict(arr)
        return out


# --- replay ---------------------------------------------------------------------------------


def resolve_log(path: str | Path) -> Path:
    """A log file, or the first *.mcap of a directory (e.g. `geol1 sil --out DIR`)."""
    p = Path(path)
    if p.is_dir():
        logs = sorted(p.glob("*.mcap"))
        if not logs:
            raise FileNotFoundError(f"{p}: no *.mcap file in this directory")
        return logs[0]
    if not p.exists():
        raise FileNotFoundError(f"{p}: no such log")
    return p


def run_files(path: str | Path, *, siblings: bool = True) -> list[Path]:
    """The log files of one flight: each process of `geol1 sil` writes its own DIR/<process>.mcap.

    A directory gives all its *.mcap; a file in a run directory (one with a summary.json) brings
    its siblings along unless ``siblings=False``. A truncated file whose recovered copy
    (``<name>.recovered.mcap``) sits next to it is replaced by that copy. A merged flight.mcap
    beside the per-process logs it was merged from (`geol1 log merge` keeps its sources) stands
    for them: they are not read again (QA: every event and failsafe counted twice).
    """
    p = Path(path)
    first = resolve_log(p)
    if p.is_dir():
        files = sorted(p.glob("*.mcap"))
    elif siblings and (p.parent / "summary.json").exists():
        files = sorted(p.parent.glob("*.mcap"))
    else:
        return [first]
    names = {f.name for f in files}
    merged = "flight.mcap" if "flight.mcap" in names else (
        "flight.recovered.mcap" if "flight.recovered.mcap" in names else None)
    if merged is not None:
        sources = {f"{n}{ext}" for n in ("plant", "onboard", "ground") for ext in (".mcap", ".recovered.mcap")}
        files = [f for f in files if f.name not in sources]  # (a named source: the merged file is its flight)
        names = {f.name for f in files}
    named = None if p.is_dir() or merged is not None else first  # a file asked for by name is always read
    return [
        f for f in files if f.name.replace(".mcap", ".recovered.mcap") not in names or f == named
    ]


#: the fields the views use, per message (the log holds every field; only these are kept)
USED_FIELDS: dict[str, tuple[str, ...]] = {
    "HIL_STATE_QUATERNION": ("attitude_quaternion",),
    "LOCAL_POSITION_NED": ("x", "y", "z"),
    "ATT_POS_MOCAP": ("q", "x", "y", "z"),
    "ATTITUDE_QUATERNION": ("q1", "q2", "q3", "q4"),
    "POSITION_TARGET_LOCAL_NED": ("x", "y", "z"),
    "GEOL1_THRUST_SETPOINT": ("q_d", "F"),
    "SET_ATTITUDE_TARGET": ("q",),
    "GEOL1_L1_TELEMETRY": (
        "theta_hat",
        "theta_f",
        "Psi",
        "Psi_hat",
        "Psi_tilde",
        "e_Omega_norm",
        "e_Omega_tilde_norm",
        "q_hat",
        "q_d",
        "f",
    ),
    "GEOL1_PLANT_TRUTH": ("theta", "theta_e"),
    "HIL_ACTUATOR_CONTROLS": ("controls",),
    "GEOL1_LOOP_TIMING": ("process", "period_p99_us", "period_p50_us", "deadline_misses"),
    "GEOL1_LINK_STATS": ("link", "delay_p99_us", "delay_p50_us", "dropped"),
    "HEARTBEAT": ("base_mode", "system_status", "custom_mode"),
    "STATUSTEXT": ("severity", "text", "id", "chunk_seq"),
    "COMMAND_ACK": ("command", "result"),
}
#: the message names the views use
USED_MSGS = tuple(USED_FIELDS)


def topics_of_log(log: Any) -> dict[str, dict[str, np.ndarray]]:
    """The protocols reader's `Log` -> ``topic -> {"t": publish time s, field: array}``.

    Time axis: the publisher's time (the sample's own clock: simulation time in lockstep), the
    log time where a publish time is missing.
    """
    out: dict[str, dict[str, np.ndarray]] = {}
    for name, topic in log.topics.items():
        if not name.startswith("geol1/"):
            continue  # derived Foxglove poses duplicate the MAVLink channels
        t = np.asarray(topic.t_pub, dtype=float)
        t_log = np.asarray(topic.t, dtype=float)
        t = np.where(np.isfinite(t) & (t > 0), t, t_log)
        arr = {"t": t, "t_log": t_log}
        arr.update(topic.fields)
        out[name] = arr
    return out


CACHE_VERSION = 1


def cache_path(files: list[Path]) -> Path | None:
    """Where the decoded arrays of these log files are cached (None: caching off).

    ``$GEOL1_DASHBOARD_CACHE`` (a directory, or ``0`` for off), else ``~/.cache/geol1/dashboard``.
    The key covers each file's absolute path, size and mtime, so a rewritten log is decoded again.
    """
    import hashlib
    import os

    where = os.environ.get("GEOL1_DASHBOARD_CACHE")
    if where == "0":
        return None
    root = (
        Path(where)
        if where
        else Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "geol1" / "dashboard"
    )
    h = hashlib.sha1(f"v{CACHE_VERSION}".encode())
    for f in files:
        st = f.stat()
        h.update(f"{f.resolve()}|{st.st_size}|{st.st_mtime_ns};".encode())
    return root / f"{h.hexdigest()}.npz"


def _save_cache(path: Path, topics: dict[str, dict[str, np.ndarray]]) -> None:
    flat = {
        f"{topic}|{k}": v
        for topic, arr in topics.items()
        for k, v in arr.items()
        if v.dtype.kind in "fiub" or v.dtype.kind == "U"
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp.npz")
    np.savez(tmp, **flat)
    tmp.replace(path)


def _load_cache(path: Path) -> dict[str, dict[str, np.ndarray]] | None:
    try:
        with np.load(path, allow_pickle=False) as z:
            out: dict[str, dict[str, np.ndarray]] = {}
            for key in z.files:
                topic, k = key.rsplit("|", 1)
                out.setdefault(topic, {})[k] = z[key]
        return out
    except (OSError, ValueError, KeyError):
        return None


class LogLoader:
    """Decode a flight's log(s) once, in file order, into per-topic arrays (`TopicBuffer`).

    Records come from the protocols reader (`mcap_log.iter_records`: indexed, or linear up to the
    last complete chunk of a truncated file). Only the topics the views use are JSON-decoded,
    and a topic faster than ``max_rate`` (Hz, by publish time) is thinned *before* decoding —
    the plots hold ~1500 points and the scene needs no more than that, while a 160 s flight
    carries ~10^6 records. `run()` may be called on a thread while `flight()` is polled for a
    partial `FlightData` (the page fills in as the file is read).
    """

    def __init__(
        self, path: str | Path, *, siblings: bool = True, max_rate: float | None = 250.0
    ) -> None:
        self.files = run_files(path, siblings=siblings)
        self.max_rate = max_rate
        self.buffer = TopicBuffer()
        self.records = 0
        self.decoded = 0
        self.truncated: list[Path] = []
        self.damage: list[str] = []  # "<file name>: <what does not read>" (mcap_log.Damage lines)
        self.done = threading.Event()
        self.error: Exception | None = None
        self.seconds = 0.0
        self.cached = False  # True: read from the cache of an earlier decode
        n = len(self.files)
        self.label = (
            self.files[0].name
            if n == 1
            else f"{self.files[0].parent.name}/ ({', '.join(f.name for f in self.files)})"
        )

    def run(self) -> None:
        try:
            from msgspec.json import decode as loads  # viser's dependency; ~4x json.loads
        except ImportError:  # pragma: no cover
            from json import loads  # type: ignore[assignment]

        from geol1.protocols import mcap_log  # the project's one MCAP reader

        t_start = time.perf_counter()
        keep_all = set(TopicBuffer.KEEP_ALL)
        # thinning on integer ns (publish times), with TopicBuffer's slack: a topic at max_rate
        # keeps every sample
        min_dt = 0 if not self.max_rate else int((1.0 - TopicBuffer.SLACK) * 1e9 / self.max_rate)
        last: dict[str, int] = {}
        wanted: dict[str, bool] = {}
        try:
            for f in self.files:
                if not mcap_log.is_indexed(f):
                    self.truncated.append(f)
                dmg: list[str] = []
                try:
                    for r in mcap_log.iter_records(f, dmg):
                        self.records += 1
                        topic = r.topic
                        w = wanted.get(topic)
                        if w is None:
                            name = topic.rsplit("/", 1)[-1]
                            w = wanted[topic] = (
                                USED_FIELDS.get(name, ()) if topic.startswith("geol1/") else (),
                                name in keep_all,
                            )
                        keep, every = w
                        if not keep or r.encoding != "json":
                            continue
                        t_ns = r.publish_time or r.log_time
                        if not every and topic in last and t_ns - last[topic] < min_dt:
                            continue
                        try:
                            d = loads(r.data)
                        except ValueError:
                            continue
                        last[topic] = t_ns
                        self.buffer.add(topic, t_ns * 1e-9, {k: d[k] for k in keep if k in d})
                        self.decoded += 1
                except Exception as exc:  # not an MCAP file at all, unreadable header, ...
                    raise ValueError(
                        f"{f}: cannot read as an MCAP log ({type(exc).__name__}: {exc})"
                    ) from exc
                finally:
                    # a truncated file's cut tail is the note below; anything else (a damaged
                    # chunk, index, record) is said as the reader found it (QA: silently dropped)
                    self.damage.extend(
                        f"{f.name}: {d}" for d in dmg
                        if not (f in self.truncated and d.startswith("truncated after"))
                    )
        except Exception as exc:
            self.error = exc
        finally:
            self.seconds = time.perf_counter() - t_start
            self.done.set()

    def _from_cache(self) -> bool:
        """Fill the buffer from the cache of a previous decode of the same (complete) files."""
        cp = cache_path(self.files)
        if cp is None or not cp.exists():
            return False
        t_start = time.perf_counter()
        topics = _load_cache(cp)
        if not topics:
            return False
        self.buffer.add_chunks(topics)
        self.records = self.decoded = sum(len(a["t"]) for a in topics.values())
        self.cached = True
        self.seconds = time.perf_counter() - t_start
        self.done.set()
        return True

    def _to_cache(self) -> None:
        cp = cache_path(self.files)
        if cp is None or self.truncated or self.damage or self.error is not None:
            return  # a truncated file may still grow (or be recovered): decode it again
        try:
            _save_cache(cp, self.buffer.arrays())
        except OSError:
            pass

    def run_in_process(self, period: float = 0.5) -> None:
        """`run()` in a child process (spawned: nothing of ours is forked), so decoding never
        holds the GIL of the process serving the page; chunks arrive every ``period`` s.
        Call on a thread; returns when the child is done. Uses and fills the cache."""
        import multiprocessing as mp

        if self._from_cache():
            return

        ctx = mp.get_context("spawn")
        rx, tx = ctx.Pipe(duplex=False)
        child = ctx.Process(
            target=_decode_child,
            args=([str(f) for f in self.files], self.max_rate, tx, period),
            name="geol1-log-decode",
            daemon=True,
        )
        t_start = time.perf_counter()
        try:
            child.start()
            tx.close()
            while True:
                try:
                    kind, payload = rx.recv()
                except EOFError:
                    if self.error is None and not self.done.is_set():
                        self.error = RuntimeError(
                            f"log decoding process died (exit {child.exitcode})"
                        )
                    break
                if kind == "chunks":
                    self.buffer.add_chunks(payload)
                elif kind == "progress":
                    self.records, self.decoded = payload
                elif kind == "done":
                    self.records, self.decoded, truncated, damage, err = payload
                    self.truncated = [Path(f) for f in truncated]
                    self.damage = list(damage)
                    if err:
                        self.error = ValueError(err)
                    break
        except Exception:  # spawning failed: decode here instead
            self.error = None
            self.run()
            return
        finally:
            if child.pid is not None:
                child.join(timeout=5)
        self.seconds = time.perf_counter() - t_start
        self._to_cache()
        self.done.set()

    def flight(self, m_g: float | None = None) -> FlightData | None:
        """The flight decoded so far (None before any geol1 message), t from 0 s."""
        topics = self.buffer.arrays()
        if not topics:
            return None
        t0 = min(float(a["t"][0]) for a in topics.values() if len(a["t"]))
        topics = {k: dict(v, t=v["t"] - t0) for k, v in topics.items()}
        fd = flight_from_topics(topics, source=self.label, m_g=m_g)
        fd.files = list(self.files)
        fd.run_summary = _run_summary(self.files[0].parent)
        fd.truncated_files = list(self.truncated)
        fd.truncated = bool(self.truncated)
        fd.damage = list(self.damage)
        if self.done.is_set():
            for d in self.damage:
                fd.notes.append(f"damaged log: {d}. The plots miss what it lost.")
            for f in self.truncated:
                fd.notes.append(
                    f"{f.name} has no index or summary (its writer stopped early): read linearly up to "
                    "the last flushed chunk. “Recover log” rewrites it as an indexed file."
                )
        return fd


def _run_summary(run_dir: Path) -> dict[str, Any]:
    """The run's summary.json (written by `geol1 sil` at the end), {} when absent or unreadable."""
    import json

    try:
        d = json.loads((run_dir / "summary.json").read_text())
        return d if isinstance(d, dict) else {}
    except (OSError, ValueError):
        return {}


def _decode_child(files: list[str], max_rate: float | None, tx: Any, period: float) -> None:
    """Child of `LogLoader.run_in_process`: decode and stream chunks back through ``tx``."""
    loader = LogLoader.__new__(LogLoader)
    loader.files = [Path(f) for f in files]
    loader.max_rate = max_rate
    loader.buffer = TopicBuffer()
    loader.records = loader.decoded = 0
    loader.truncated = []
    loader.damage = []
    loader.done = threading.Event()
    loader.error = None
    loader.seconds = 0.0
    worker = threading.Thread(target=loader.run, daemon=True)
    worker.start()
    while not loader.done.wait(period):
        tx.send(("chunks", loader.buffer.take_new()))
        tx.send(("progress", (loader.records, loader.decoded)))
    tx.send(("chunks", loader.buffer.take_new()))
    err = None if loader.error is None else str(loader.error)
    tx.send(("done", (loader.records, loader.decoded, [str(f) for f in loader.truncated],
                      list(map(str, loader.damage)), err)))
    tx.close()


def load_log(
    path: str | Path,
    *,
    m_g: float | None = None,
    siblings: bool = True,
    max_rate: float | None = 250.0,
) -> FlightData:
    """Decode a flight's MCAP log(s) once into a `FlightData`, t from 0 s (see `LogLoader`).

    ``path``: a file or a run directory (`run_files`). Truncated files are read linearly up to
    their last flushed chunk; `FlightData.truncated` and `.notes` say so.
    """
    loader = LogLoader(path, siblings=siblings, max_rate=max_rate)
    loader.run()
    if loader.error is not None:
        raise loader.error
    fd = loader.flight(m_g)
    if fd is None:
        raise ValueError(f"{loader.label}: no geol1 messages in this log")
    return fd


def recover_log(path: str | Path) -> Path:
    """Rewrite a truncated log as an indexed one next to it (`<name>.recovered.mcap`)."""
    from geol1.protocols import mcap_log

    p = resolve_log(path)
    out = p.with_suffix(".recovered.mcap")
    mcap_log.recover(p, out)
    return out


# --- live -----------------------------------------------------------------------------------


class LiveFeed:
    """Subscribe to every key of a vehicle and accumulate decoded fields (own Zenoh session)."""

    def __init__(
        self, bus: Any, codec: Any, vehicle: str, *, window: float = 60.0, max_rate: float = 50.0
    ) -> None:
        from geol1.protocols import codec as codec_mod

        self.bus = bus
        self.codec = codec
        self.buffer = TopicBuffer(max_rate=max_rate, window=window)
        self.t0: float | None = None
        self.rejected = 0
        self._to_fields = codec_mod.to_fields
        self._sub = bus.subscribe(f"geol1/{vehicle}/**", latest=False, callback=self._on_sample)

    def _on_sample(self, s: Any) -> None:
        name = s.key.rsplit("/", 1)[-1]
        if name == "alive":
            return
        msg = self.codec.decode(s.frame)
        if msg is None:
            self.rejected += 1
            return
        t = s.t_pub if math.isfinite(s.t_pub) else s.t_rx
        if self.t0 is None:
            self.t0 = t
        self.buffer.add(s.key, t - self.t0, self._to_fields(msg))

    def flight(self, m_g: float | None = None) -> FlightData | None:
        topics = self.buffer.arrays()
        if not topics:
            return None
        return flight_from_topics(topics, source="live", m_g=m_g)


MAV_CMD_COMPONENT_ARM_DISARM = 400
FORCE_DISARM = 21196.0  # MAVLink's magic param2 for an emergency (kill) disarm


def command_sender(node_send: Callable[..., Any], target_system: int = 1) -> Callable[[str], str]:
    """``send(name)`` for the live command buttons: COMMAND_LONG arm / disarm / kill."""

    def send(name: str) -> str:
        p1, p2 = {"arm": (1.0, 0.0), "disarm": (0.0, 0.0), "kill": (0.0, FORCE_DISARM)}[name]
        node_send(
            "COMMAND_LONG",
            target_system=target_system,
            target_component=1,
            command=MAV_CMD_COMPONENT_ARM_DISARM,
            confirmation=0,
            param1=p1,
            param2=p2,
            param3=0.0,
            param4=0.0,
            param5=0.0,
            param6=0.0,
            param7=0.0,
        )
        return f"{name} sent (signed) at {time.strftime('%H:%M:%S')}"

    return send
