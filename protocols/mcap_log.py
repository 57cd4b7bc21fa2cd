"""Crash-safe MCAP logging of every frame crossing the bus, and a reader into per-topic arrays.

Writer (`McapLogger`):
* one channel per bus key (topic = the key, e.g. ``geol1/quad0/plant/HIL_SENSOR``), schema
  ``mavlink.<MSG>`` = JSON Schema of the decoded fields (`codec.json_schema`), message encoding
  ``json``; log time = when the logger got it, publish time = the publisher's attachment time;
  frames that do not decode go to ``<key>`` with schema ``geol1.bad_frame`` (hex + reason), so a
  log shows the bad input a link saw;
* ``/tf`` (`foxglove.FrameTransform`) and ``/pose/true``, ``/pose/reference``, ``/pose/desired``
  (`foxglove.PoseInFrame`), protobuf with the schemas carried by `foxglove-sdk`, derived from the
  plant's HIL_STATE_QUATERNION/LOCAL_POSITION_NED and the onboard's GEOL1_L1_TELEMETRY (R_hat,
  R_d); poses are in frame ``ned``; a static ``world`` (z-up) -> ``ned`` transform makes Foxglove's
  3D panel upright;
* crash safety: the chunk in progress is closed and flushed to the OS every `flush_interval_s`
  (default 0.5 s, by the next `record` or by a timer thread) or when it reaches `chunk_size`, so a
  SIGKILLed writer loses at most the last interval. `close()` writes the summary/index.
* cost (the in-process lockstep logs every frame synchronously): a good frame's fields come
  straight from its bytes (`codec.frame_fields`), message records are written in one write and
  chunks are compressed at zstd level 1; the records are the same as through pymavlink objects and
  mcap's own writer (tests/protocols/test_protocols_fastpath.py compares them).

Reader: `read_log(path)` -> `Log` with per-topic numpy arrays; it uses the indexed reader when the
file has a summary and falls back to mcap's linear `NonSeekingReader` for a truncated file (all
complete chunks). `recover(src, dst)` rewrites a truncated log into an indexed one; `merge(srcs,
dst)` makes one log of several (each process's own), poses derived over the merged stream.
"""

from __future__ import annotations

import json
import math
import struct
import threading
import time
from collections import defaultdict
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from mcap.writer import CompressionType, Writer

from geol1.protocols import keys
from geol1.protocols.codec import Codec, frame_fields, json_schema, to_fields

_BAD_NAME = "geol1.bad_frame"
BAD_SUFFIX = ":bad_frame"  # read_log: the topic of a bus key's bad frames
_BAD_SLOT = "\x00bad:"  # McapLogger._channels key of a topic's bad-frame channel
_BAD_SCHEMA = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": "geol1.bad_frame",
    "type": "object",
    "properties": {"hex": {"type": "string"}, "reason": {"type": "string"}},
}


def _clean(v: Any) -> Any:
    if isinstance(v, float):
        return v if math.isfinite(v) else None
    if isinstance(v, list):
        return [_clean(x) for x in v]
    return v


try:  # msgspec (a viser dependency) encodes ~4x faster than json and writes NaN/Inf as null
    import msgspec as _msgspec

    _enc = _msgspec.json.Encoder()
    _dumps = _enc.encode  # dict -> JSON bytes (the bound method itself: one call less per frame)

except ImportError:  # pragma: no cover - viser (and so msgspec) is a runtime dependency

    def _dumps(d: dict[str, Any]) -> bytes:
        try:
            return json.dumps(d, allow_nan=False, separators=(",", ":")).encode()
        except ValueError:  # NaN/Inf -> null (valid JSON; the schema allows null numbers)
            return json.dumps({k: _clean(v) for k, v in d.items()}, separators=(",", ":")).encode()


def foxglove_schema(name: str) -> tuple[str, str, bytes]:
    """(schema name, encoding, data) of a foxglove message type from foxglove-sdk."""
    import foxglove.messages as fm

    s = getattr(fm, name).get_schema()
    return s.name, s.encoding, bytes(s.data)


class _Writer(Writer):
    """mcap's Writer with its chunk compression at zstd level 1 instead of zstandard's default 3
    (half the CPU on our JSON chunks, and smaller here: 63 vs 68 kB per 256 kB chunk); the chunk
    contents, indexes and summary are the base class's (mcap 1.x's `__finalize_chunk`, repeated
    with only the compressor changed: not in mcap, which takes no level). Any other layout of
    mcap's private state: the base class's method."""

    def _Writer__finalize_chunk(self) -> None:  # overrides Writer.__finalize_chunk (name-mangled)
        try:
            import zlib

            import zstandard
            from mcap.records import Chunk, ChunkIndex
            from mcap.writer import IndexType

            cb = self._Writer__chunk_builder
            comp = self._Writer__compression
            zc = getattr(self, "_geol1_zstd", None)
            if zc is None:
                zc = self._geol1_zstd = zstandard.ZstdCompressor(level=1)
        except (AttributeError, ImportError):
            return Writer._Writer__finalize_chunk(self)  # type: ignore[attr-defined]
        if comp != CompressionType.ZSTD:
            return Writer._Writer__finalize_chunk(self)  # type: ignore[attr-defined]
        if not cb or cb.num_messages == 0:
            return None
        self._Writer__statistics.chunk_count += 1
        chunk_data = cb.end()
        compressed = zc.compress(chunk_data)
        chunk = Chunk(compression="zstd", data=compressed, message_start_time=cb.message_start_time,
                      message_end_time=cb.message_end_time,
                      uncompressed_crc=zlib.crc32(chunk_data) if self._Writer__enable_crcs else 0,
                      uncompressed_size=len(chunk_data))
        self._Writer__flush()
        stream, rb = self._Writer__stream, self._Writer__record_builder
        chunk_start_offset = stream.tell()
        chunk.write(rb)
        chunk_index = ChunkIndex(message_start_time=chunk.message_start_time,
                                 message_end_time=chunk.message_end_time, chunk_start_offset=chunk_start_offset,
                                 chunk_length=rb.count, message_index_offsets={}, message_index_length=0,
                                 compression=chunk.compression, compressed_size=len(compressed),
                                 uncompressed_size=chunk.uncompressed_size)
        self._Writer__flush()
        message_index_start_offset = stream.tell()
        if self._Writer__index_types & IndexType.MESSAGE:
            for cid, index in cb.message_indices.items():
                chunk_index.message_index_offsets[cid] = message_index_start_offset + rb.count
                index.write(rb)
        chunk_index.message_index_length = rb.count
        self._Writer__flush()
        self._Writer__chunk_indices.append(chunk_index)
        cb.reset()
        return None


_MSG_HEAD = struct.Struct("<BQHIQQ")  # MCAP Message record: opcode, length, channel, seq, log, pub
_INDEX_HEAD = struct.Struct("<BQHI")  # MCAP MessageIndex record: opcode, length, channel, bytes


class _MessageAdder:
    """`Writer.add_message` of mcap 1.x in one write: the same record bytes, statistics, chunk
    message index and chunk roll-over, without its per-field writes and seeks (not in mcap: its
    private state is reached by name; any other mcap layout falls back to `add_message`, and
    tests/protocols compare the files byte for byte)."""

    def __init__(self, w: Writer) -> None:
        self.w = w
        try:
            from mcap.opcode import Opcode
            from mcap.records import MessageIndex

            self.stats = w._Writer__statistics  # type: ignore[attr-defined]
            self.chunk = w._Writer__chunk_builder  # type: ignore[attr-defined]
            self.finalize = w._Writer__maybe_finalize_chunk  # type: ignore[attr-defined]
            self.opcode = int(Opcode.MESSAGE)
            self.chunk_size = w._Writer__chunk_size  # type: ignore[attr-defined]

            class _Index(MessageIndex):
                """MessageIndex that writes its (log time, offset) pairs in one pack."""

                def write(self, stream: Any) -> None:
                    n = len(self.records)
                    stream.write(_INDEX_HEAD.pack(int(Opcode.MESSAGE_INDEX), 6 + 16 * n, self.channel_id, 16 * n))
                    stream.write(struct.pack(f"<{2 * n}Q", *(v for r in self.records for v in r)))

            self.MessageIndex = _Index
            ok = (self.chunk is not None and hasattr(self.chunk.record_writer, "_buffer")
                  and all(hasattr(self.stats, a) for a in ("message_count", "message_start_time",
                                                           "message_end_time", "channel_message_counts"))
                  and all(hasattr(self.chunk, a) for a in ("num_messages", "message_start_time",
                                                           "message_end_time", "message_indices")))
        except (AttributeError, ImportError):
            ok = False
        self.ok = ok

    def add(self, cid: int, log_ns: int, pub_ns: int, data: bytes, seq: int) -> None:
        if not self.ok:
            self.w.add_message(channel_id=cid, log_time=log_ns, publish_time=pub_ns, data=data, sequence=seq)
            return
        st = self.stats  # the min/max updates of Writer.add_message and ChunkBuilder.add_message
        if st.message_count == 0 or log_ns < st.message_start_time:
            st.message_start_time = log_ns
        if log_ns > st.message_end_time:
            st.message_end_time = log_ns
        st.channel_message_counts[cid] += 1
        st.message_count += 1
        cb = self.chunk
        if cb.num_messages == 0 or log_ns < cb.message_start_time:
            cb.message_start_time = log_ns
        if log_ns > cb.message_end_time:
            cb.message_end_time = log_ns
        mi = cb.message_indices.get(cid)
        if mi is None:
            mi = cb.message_indices[cid] = self.MessageIndex(channel_id=cid, records=[])
        out = cb.record_writer._buffer
        mi.records.append((log_ns, out.tell()))
        cb.num_messages += 1
        out.write(_MSG_HEAD.pack(self.opcode, 22 + len(data), cid, seq, log_ns, pub_ns))
        out.write(data)
        if out.tell() > self.chunk_size:  # Writer.__maybe_finalize_chunk's test
            self.finalize()


_FM: Any = None


def _foxglove_messages() -> Any:
    global _FM
    if _FM is None:
        import foxglove.messages as fm

        _FM = fm
    return _FM


_POSE_MSGS = frozenset({"LOCAL_POSITION_NED", "HIL_STATE_QUATERNION", "GEOL1_L1_TELEMETRY"})


class McapLogger:
    """Record bus frames into an MCAP file. Thread-safe (zenoh callbacks may call `record`)."""

    #: False (a subclass's): the object path and mcap's own writer only, the reference the tests
    #: and `geol1 bench transport` compare the fast paths with
    _fast = True

    def __init__(self, path: str | Path, *, flush_interval_s: float = 0.5, chunk_size: int = 256 * 1024,
                 compression: str = "zstd", timer: bool = True, poses: bool = True,
                 metadata: dict[str, str] | None = None) -> None:
        self.path = Path(path)
        self._fh = open(self.path, "wb")
        comp = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}[compression]
        self._w = (_Writer if self._fast else Writer)(self._fh, chunk_size=chunk_size, compression=comp)
        self._w.start(profile="", library="geol1")
        if metadata:
            self._w.add_metadata("geol1", {str(k): str(v) for k, v in metadata.items()})
        self._codec = Codec(validate=False)
        self._add = _MessageAdder(self._w)
        self._parsed: dict[str, tuple[str, str, str] | None] = {}  # key -> keys.parse(key)
        self._fox: dict[str, tuple[str, str, bytes]] = {}  # foxglove schemas by type name
        self._pose_names: dict[tuple[str, str, str | None], tuple[str, str, str]] = {}
        self._lock = threading.RLock()
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._seq: dict[int, int] = defaultdict(int)
        self.flush_interval_s = flush_interval_s
        self._last_flush = time.monotonic()
        self._dirty = False
        self._closed = False
        self.count = 0
        self.poses = poses
        self._x: dict[str, list[float]] = {}  # latest position per vehicle (NED, m)
        self._world_sent: set[str] = set()
        self._stop = threading.Event()
        self._timer = None
        if timer and flush_interval_s > 0:
            self._timer = threading.Thread(target=self._flush_loop, name="mcap-flush", daemon=True)
            self._timer.start()

    # ---- channels ----
    def _schema_id(self, name: str, encoding: str, data: bytes) -> int:
        sid = self._schemas.get(name)
        if sid is None:
            sid = self._w.register_schema(name=name, encoding=encoding, data=data)
            self._schemas[name] = sid
        return sid

    def _channel(self, topic: str, schema: str, encoding: str, data: bytes, msg_enc: str) -> int:
        # one channel per topic, and a second one for its bad frames (schema geol1.bad_frame):
        # whichever kind comes first, the good frames keep their message's schema (a garbage
        # frame seen first once typed the whole topic as bad frames)
        slot = topic if schema != _BAD_NAME else _BAD_SLOT + topic
        cid = self._channels.get(slot)
        if cid is None:
            sid = self._schema_id(schema, encoding, data)
            cid = self._w.register_channel(topic=topic, message_encoding=msg_enc, schema_id=sid)
            self._channels[slot] = cid
        return cid

    def _json_channel(self, topic: str, msg_name: str) -> int:
        cid = self._channels.get(topic if msg_name != _BAD_NAME else _BAD_SLOT + topic)
        if cid is not None:
            return cid
        sch = json_schema(msg_name) if msg_name != "geol1.bad_frame" else _BAD_SCHEMA
        name = f"mavlink.{msg_name}" if msg_name != "geol1.bad_frame" else msg_name
        return self._channel(topic, name, "jsonschema", json.dumps(sch).encode(), "json")

    def _write(self, cid: int, data: bytes, log_ns: int, pub_ns: int) -> None:
        seq = self._seq[cid]
        self._seq[cid] = seq + 1
        if self._fast:
            self._add.add(cid, log_ns, pub_ns, data, seq)
        else:
            self._w.add_message(channel_id=cid, log_time=log_ns, publish_time=pub_ns, data=data, sequence=seq)
        self.count += 1
        self._dirty = True

    # ---- recording ----
    def record(self, key: str, frame: bytes, log_time_ns: int | None = None,
               publish_time_ns: int | None = None) -> None:
        """Record one bus frame on channel `key` (decoded to JSON)."""
        log_ns = time.time_ns() if log_time_ns is None else int(log_time_ns)
        pub_ns = log_ns if publish_time_ns is None else int(publish_time_ns)
        ff = frame_fields(frame) if self._fast else None
        if ff is not None:  # a good frame: its fields straight from the bytes
            name, d, sysid, compid = ff
            reason = detail = ""
        else:
            msg, reason, detail = self._codec.classify(frame)
            if msg is not None:
                name, d = msg.msgname, to_fields(msg)
                sysid, compid = msg.get_srcSystem(), msg.get_srcComponent()
        with self._lock:
            if self._closed:
                return
            if reason:
                cid = self._json_channel(key, "geol1.bad_frame")
                self._write(cid, _dumps({"hex": bytes(frame).hex(), "reason": f"{reason}: {detail}"}),
                            log_ns, pub_ns)
            else:
                d["_sysid"], d["_compid"] = sysid, compid
                cid = self._channels.get(key)
                if cid is None:
                    cid = self._json_channel(key, name)
                self._write(cid, _dumps(d), log_ns, pub_ns)
                if self.poses and name in _POSE_MSGS:
                    self._derive_poses(key, name, d, log_ns, pub_ns)
            if time.monotonic() - self._last_flush >= self.flush_interval_s:  # _maybe_flush, inline
                self.flush()

    def record_sample(self, sample: Any) -> None:
        """Record a `bus.Sample` (times in s on the bus clock)."""
        pub = sample.t_pub if math.isfinite(sample.t_pub) else sample.t_rx
        self.record(sample.key, sample.frame, int(sample.t_rx * 1e9), int(pub * 1e9))

    def attach(self, bus: Any, key_expr: str = keys.ALL) -> Any:
        """Record everything matching `key_expr` on `bus` (a callback subscription)."""
        return bus.subscribe(key_expr, callback=self.record_sample)

    def record_json(self, topic: str, schema_title: str, d: dict[str, Any], log_time_ns: int) -> None:
        """A non-MAVLink JSON record (e.g. run metadata per tick); schema inferred as open object."""
        with self._lock:
            cid = self._channels.get(topic)
            if cid is None:
                sch = {"$schema": "https://json-schema.org/draft/2020-12/schema", "title": schema_title,
                       "type": "object"}
                cid = self._channel(topic, schema_title, "jsonschema", json.dumps(sch).encode(), "json")
            self._write(cid, _dumps(d), log_time_ns, log_time_ns)
            self._maybe_flush()

    # ---- foxglove poses ----
    def log_pose(self, name: str, t_ns: int, x: Any, q_wxyz: Any, *, vehicle: str = "",
                 child_frame: str | None = None, log_ns: int | None = None) -> None:
        """A pose (position NED m, quaternion w,x,y,z body FRD -> NED) as /tf + /pose/<name>:
        stamped t_ns (the message's timestamp and publish time), logged at log_ns (default t_ns;
        a real-time log's wall-clock arrival, so its poses sit on the same time axis as the
        frames they come from)."""
        lg = t_ns if log_ns is None else log_ns
        fm = _foxglove_messages()
        with self._lock:
            ts = fm.Timestamp(sec=int(t_ns // 1_000_000_000), nsec=int(t_ns % 1_000_000_000))
            w, qx, qy, qz = map(float, q_wxyz)
            px, py, pz = map(float, x)
            rot = fm.Quaternion(x=qx, y=qy, z=qz, w=w)
            pos = fm.Vector3(x=px, y=py, z=pz)
            names = self._pose_names.get((vehicle, name, child_frame))
            if names is None:  # (prefix, child frame, pose topic) of this pose
                prefix = f"{vehicle}/" if vehicle else ""
                child = child_frame or f"{prefix}base_link{'' if name == 'true' else '_' + name}"
                names = self._pose_names[(vehicle, name, child_frame)] = (prefix, child, f"/pose/{prefix}{name}")
            prefix, child, topic = names
            tf_id = self._channels.get("/tf")
            if tf_id is None:
                tf_id = self._channel("/tf", *self._fox_schema("FrameTransform"), "protobuf")
            if prefix not in self._world_sent:
                # world (z-up, x north, y west) -> ned: 180 deg about x (geol1.frames)
                self._world_sent.add(prefix)
                stat = fm.FrameTransform(timestamp=ts, parent_frame_id="world", child_frame_id="ned",
                                         translation=fm.Vector3(x=0.0, y=0.0, z=0.0),
                                         rotation=fm.Quaternion(x=1.0, y=0.0, z=0.0, w=0.0))
                self._write(tf_id, stat.encode(), lg, t_ns)
            tf = fm.FrameTransform(timestamp=ts, parent_frame_id="ned", child_frame_id=child,
                                   translation=pos, rotation=rot)
            self._write(tf_id, tf.encode(), lg, t_ns)
            pid = self._channels.get(topic)
            if pid is None:
                pid = self._channel(topic, *self._fox_schema("PoseInFrame"), "protobuf")
            pif = fm.PoseInFrame(timestamp=ts, frame_id="ned", pose=fm.Pose(position=pos, orientation=rot))
            self._write(pid, pif.encode(), lg, t_ns)

    def _fox_schema(self, name: str) -> tuple[str, str, bytes]:
        s = self._fox.get(name)
        if s is None:
            s = self._fox[name] = foxglove_schema(name)
        return s

    def _derive_poses(self, key: str, name: str, d: dict[str, Any], log_ns: int, pub_ns: int) -> None:
        """Poses from a decoded message's fields `d` (`to_fields`) on bus key `key`."""
        if key in self._parsed:
            parsed = self._parsed[key]
        else:
            try:
                parsed = keys.parse(key)
            except ValueError:
                parsed = None
            if len(self._parsed) < 4096:
                self._parsed[key] = parsed
        if parsed is None:
            return
        vehicle, process, _ = parsed
        if name == "LOCAL_POSITION_NED" and (process == keys.PLANT or vehicle not in self._x):
            self._x[vehicle] = [d["x"], d["y"], d["z"]]
        elif name == "HIL_STATE_QUATERNION":
            x = self._x.get(vehicle, [0.0, 0.0, 0.0])
            self._pose_if_unit("true", pub_ns, x, d["attitude_quaternion"], vehicle, log_ns)
        elif name == "GEOL1_L1_TELEMETRY":
            x = self._x.get(vehicle, [0.0, 0.0, 0.0])
            self._pose_if_unit("reference", pub_ns, x, d["q_hat"], vehicle, log_ns)
            self._pose_if_unit("desired", pub_ns, x, d["q_d"], vehicle, log_ns)

    def _pose_if_unit(self, name: str, t_ns: int, x: Any, q: Any, vehicle: str, log_ns: int) -> None:
        n = math.sqrt(sum(v * v for v in q))
        if math.isfinite(n) and 0.5 < n < 1.5 and math.isfinite(x[0]) and math.isfinite(x[1]) \
                and math.isfinite(x[2]):
            self.log_pose(name, t_ns, x, [v / n for v in q], vehicle=vehicle, log_ns=log_ns)

    # ---- flushing ----
    def _maybe_flush(self) -> None:
        if time.monotonic() - self._last_flush >= self.flush_interval_s:
            self.flush()

    def flush(self) -> None:
        """Close the chunk in progress and hand everything to the OS (survives SIGKILL)."""
        with self._lock:
            if self._closed:
                return
            if self._dirty:
                self._w.flush()
                self._dirty = False
            self._last_flush = time.monotonic()

    def _flush_loop(self) -> None:
        while not self._stop.wait(self.flush_interval_s / 2):
            if time.monotonic() - self._last_flush >= self.flush_interval_s:
                self.flush()

    def close(self) -> None:
        """Write the summary (indexes, statistics) and close the file."""
        self._stop.set()
        with self._lock:
            if self._closed:
                return
            self._w.finish()
            self._closed = True
            self._fh.close()
        if self._timer is not None:
            self._timer.join(timeout=2.0)

    def __enter__(self) -> McapLogger:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


# ---- reading ------------------------------------------------------------------------------
@dataclass
class Record:
    topic: str
    schema: str
    encoding: str
    log_time: int
    publish_time: int
    data: bytes


def _iter_raw(path: str | Path, damage: list[str] | None = None) -> Iterator[tuple[Any, Any, Any]]:
    """(schema, channel, message) in file order: mcap's seeking reader when the file has a
    summary, else its linear `NonSeekingReader`, stopping at a truncated tail or a corrupt chunk
    (said in `damage`, when given: what, after how many messages). When the seeking reader fails (QA: a corrupt chunk in an indexed file
    read as an empty log: it fails at once), the linear reader goes on from the start and yields
    what it can read past what was already yielded."""
    from mcap.reader import NonSeekingReader, make_reader

    indexed = is_indexed(path)
    n = 0
    err: Exception | None = None
    with open(path, "rb") as fh:
        reader = make_reader(fh) if indexed else NonSeekingReader(fh)
        # file order: NonSeekingReader's default log-time order sorts everything first and so
        # raises at a truncated tail before yielding a single message
        try:
            for m in reader.iter_messages(log_time_order=False):
                yield m
                n += 1
            return
        except GeneratorExit:
            raise
        except Exception as exc:  # noqa: BLE001 -- mcap raises several kinds on a damaged file
            err = exc
    if indexed:
        with open(path, "rb") as fh:
            k = 0
            try:
                for m in NonSeekingReader(fh).iter_messages(log_time_order=False):
                    k += 1
                    if k > n:
                        yield m
                        n += 1
            except GeneratorExit:
                raise
            except Exception as exc:  # noqa: BLE001
                err = exc
            else:
                err = None
    if err is not None and damage is not None:
        damage.append(f"damaged after {n} messages ({type(err).__name__}: {err})")


def iter_records(path: str | Path, damage: list[str] | None = None) -> Iterator[Record]:
    """Every message of a log; a truncated or damaged file yields what reads, and says what
    stopped it in `damage` (a list, when given)."""
    for sch, ch, m in _iter_raw(path, damage):
        yield Record(ch.topic, sch.name if sch else "", ch.message_encoding, m.log_time,
                     m.publish_time, m.data)


def is_indexed(path: str | Path) -> bool:
    """Does the file open with mcap's seeking reader (has a summary)?"""
    from mcap.reader import make_reader

    try:
        with open(path, "rb") as fh:
            return make_reader(fh).get_summary() is not None
    except Exception:
        return False


def recover(src: str | Path, dst: str | Path) -> int:
    """Rewrite a (possibly truncated) log into an indexed one; returns the messages copied."""
    schemas_out: dict[tuple[str, str, bytes], int] = {}
    ch_out: dict[str, int] = {}
    n = 0
    with open(dst, "wb") as out:
        w = Writer(out, compression=CompressionType.ZSTD)
        w.start(profile="", library="geol1 log recover")
        for topic, (sname, senc, sdata), menc, rec in _iter_full(src):
            k = (sname, senc, sdata)
            if k not in schemas_out:
                schemas_out[k] = w.register_schema(name=sname, encoding=senc, data=sdata)
            if topic not in ch_out:
                ch_out[topic] = w.register_channel(topic=topic, message_encoding=menc, schema_id=schemas_out[k])
            w.add_message(channel_id=ch_out[topic], log_time=rec.log_time, publish_time=rec.publish_time,
                          data=rec.data, sequence=rec.sequence)
            n += 1
        w.finish()
    return n


POSE_SOURCES = ("LOCAL_POSITION_NED", "HIL_STATE_QUATERNION", "GEOL1_L1_TELEMETRY")


def merge(sources: Sequence[str | Path], dst: str | Path, *, metadata: dict[str, str] | None = None,
          poses: bool = True) -> int:
    """One log from several (e.g. each process's own, `geol1 sil --lockstep` over Zenoh): every bus
    message of the sources in log-time order (equal times: the sources' order, then file order, so
    each topic keeps its order), with its schema and channel; the Foxglove pose channels (/tf,
    /pose/...) are derived afresh over the merged stream, as one logger seeing every frame would
    (a source's own pose channels are left out). Truncated sources give what they hold. Returns
    the messages written."""
    import heapq

    def stream(path: str | Path) -> Iterator[tuple[int, str, tuple[str, str, bytes], str, Any]]:
        for topic, sk, menc, m in _iter_full(path):
            if topic == "/tf" or topic.startswith("/pose/"):
                continue
            yield m.log_time, topic, sk, menc, m

    lg = McapLogger(dst, timer=False, poses=poses, metadata=metadata)
    n = 0
    try:
        for log_ns, topic, (sname, senc, sdata), menc, m in heapq.merge(*(stream(p) for p in sources),
                                                                        key=lambda r: r[0]):
            cid = lg._channel(topic, sname, senc, sdata, menc)
            lg._write(cid, m.data, log_ns, m.publish_time)
            n += 1
            if poses and menc == "json" and sname.startswith("mavlink.") and sname[8:] in POSE_SOURCES:
                lg._derive_poses(topic, sname[8:], json.loads(m.data), log_ns, m.publish_time)
    finally:
        lg.close()
    return n


def _iter_full(path: str | Path) -> Iterator[tuple[str, tuple[str, str, bytes], str, Any]]:
    for sch, ch, m in _iter_raw(path):
        sk = (sch.name, sch.encoding, bytes(sch.data)) if sch else ("", "", b"")
        yield ch.topic, sk, ch.message_encoding, m


@dataclass
class Topic:
    """One topic's decoded messages as arrays: `t` (log time, s), `t_pub` (s), fields by name."""

    name: str
    schema: str
    t: np.ndarray
    t_pub: np.ndarray
    fields: dict[str, np.ndarray] = field(default_factory=dict)

    def __getitem__(self, k: str) -> np.ndarray:
        return self.fields[k]

    def __len__(self) -> int:
        return len(self.t)


@dataclass
class Log:
    path: str
    topics: dict[str, Topic]
    indexed: bool  # False: file had no summary (read linearly up to the last complete chunk)

    def __getitem__(self, k: str) -> Topic:
        return self.topics[k]

    def find(self, suffix: str) -> Topic:
        """The topic whose name ends with `suffix` (e.g. "plant/HIL_SENSOR")."""
        hits = [t for name, t in self.topics.items() if name.endswith(suffix)]
        if len(hits) != 1:
            raise KeyError(f"{suffix!r}: {len(hits)} matching topics in {self.path} ({sorted(self.topics)})")
        return hits[0]


def read_log(path: str | Path, topics: list[str] | None = None) -> Log:
    """Load a log into per-topic arrays (JSON channels: fields; protobuf pose channels: x, q).

    Numeric fields become float arrays (arrays of arrays become 2-D); strings stay object arrays.
    A topic's bad frames (schema geol1.bad_frame: hex, reason) are the topic `<topic>:bad_frame`,
    apart from its good messages.
    `topics`: only these (exact names or names ending with them)."""
    rows: dict[str, list[Any]] = defaultdict(list)
    times: dict[str, list[tuple[int, int]]] = defaultdict(list)
    schema: dict[str, str] = {}
    want = None if topics is None else list(topics)
    for r in iter_records(path):
        if want is not None and not any(r.topic == w or r.topic.endswith(w) for w in want):
            continue
        name = r.topic if r.schema != _BAD_NAME else r.topic + BAD_SUFFIX
        if r.encoding == "json":
            try:
                rows[name].append(json.loads(r.data))
            except ValueError:
                continue
        elif r.schema in ("foxglove.PoseInFrame", "foxglove.FrameTransform"):
            rows[name].append(_decode_pose(r.schema, r.data))
        else:
            continue
        times[name].append((r.log_time, r.publish_time))
        schema[name] = r.schema
    out = {}
    for name, rs in rows.items():
        tt = np.array(times[name], dtype=np.int64).reshape(-1, 2)
        cols: dict[str, np.ndarray] = {}
        fields_ = list(dict.fromkeys(k for row in rs for k in row))
        for f in fields_:
            vals = [row.get(f) for row in rs]
            cols[f] = _column(vals)
        out[name] = Topic(name, schema[name], tt[:, 0] / 1e9, tt[:, 1] / 1e9, cols)
    return Log(str(path), out, is_indexed(path))


def _column(vals: list[Any]) -> np.ndarray:
    if all(isinstance(v, str) or v is None for v in vals):
        return np.array(vals, dtype=object)
    try:
        return np.array([np.nan if v is None else v for v in vals], dtype=float)
    except (TypeError, ValueError):
        try:
            return np.array([[np.nan if x is None else x for x in v] for v in vals], dtype=float)
        except (TypeError, ValueError):
            return np.array(vals, dtype=object)


def _decode_pose(schema: str, data: bytes) -> dict[str, Any]:
    """Decode our own foxglove pose records with the protobuf descriptors from the schema, when
    `protobuf` is installed; otherwise leave the fields empty (the arrays then only carry times)."""
    try:
        msg = _pb_class(schema)()
    except Exception:
        return {}
    msg.ParseFromString(data)
    if schema == "foxglove.PoseInFrame":
        p, q = msg.pose.position, msg.pose.orientation
        return {"frame_id": msg.frame_id, "x": [p.x, p.y, p.z], "q": [q.w, q.x, q.y, q.z]}
    p, q = msg.translation, msg.rotation
    return {"parent": msg.parent_frame_id, "child": msg.child_frame_id, "x": [p.x, p.y, p.z],
            "q": [q.w, q.x, q.y, q.z]}


_PB: dict[str, Any] = {}


def _pb_class(schema: str) -> Any:
    """A protobuf message class built from foxglove-sdk's FileDescriptorSet (needs `protobuf`)."""
    if schema in _PB:
        return _PB[schema]
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    name = schema.split(".", 1)[1]
    _, _, data = foxglove_schema(name)
    fds = descriptor_pb2.FileDescriptorSet.FromString(data)
    pool = descriptor_pool.DescriptorPool()
    for fd in fds.file:
        pool.Add(fd)
    cls = message_factory.GetMessageClass(pool.FindMessageTypeByName(schema))
    _PB[schema] = cls
    return cls
