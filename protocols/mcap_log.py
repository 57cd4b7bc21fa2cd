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

Reader: `read_log(path)` -> `Log` with per-topic numpy arrays, from `iter_records`, which checks
every chunk's CRC (mcap's readers do not by default): an indexed file chunk by chunk through its
chunk index, a truncated one (no summary) record by record up to its cut tail; a damaged chunk
costs only its own messages and is named (`Damage`: chunk, bytes, log-time span, messages lost).
`recover(src, dst)` rewrites a truncated or damaged log into an indexed one (channels per (topic,
schema), metadata kept); `merge(srcs, dst)` makes one log of several (each process's own), poses
derived over the merged stream; `read_metadata(path)` gives a log's Metadata records.
"""

from __future__ import annotations

import io
import json
import math
import os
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


class Damage(str):
    """One line saying what of a log could not be read (a ``str``); ``lost``: the messages it
    took with it when the file says (a damaged chunk's message index), else None."""

    lost: int | None = None


def _damage(text: str, lost: int | None) -> Damage:
    d = Damage(text)
    d.lost = lost
    return d


def _read_record(fh: Any, offset: int, opcode: int) -> bytes:
    """The body of the record of type `opcode` at byte `offset` (ValueError: not that there)."""
    fh.seek(offset)
    head = fh.read(9)
    if len(head) < 9:
        raise ValueError(f"byte {offset} is past the file's end")
    op, ln = struct.unpack("<BQ", head)
    if op != opcode:
        raise ValueError(f"byte {offset} holds record opcode {op:#04x}, not {opcode:#04x}")
    body = fh.read(ln)
    if len(body) < ln:
        raise ValueError(f"the record at byte {offset} ends past the file's end")
    return body


def _index_times(fh: Any, offsets: dict[int, int]) -> dict[int, list[int]] | None:
    """A chunk's message index records (at `offsets`, by channel id): the log times they list per
    channel id; None when they do not read."""
    from mcap.data_stream import ReadDataStream
    from mcap.opcode import Opcode
    from mcap.records import MessageIndex

    out: dict[int, list[int]] = {}
    try:
        for cid, off in offsets.items():
            mi = MessageIndex.read(ReadDataStream(io.BytesIO(_read_record(fh, off, Opcode.MESSAGE_INDEX))))
            out.setdefault(mi.channel_id, []).extend(t for t, _ in mi.records)
    except Exception:  # noqa: BLE001 -- a damaged index: the count is unknown
        return None
    return out


def _index_counts(fh: Any, offsets: dict[int, int], channels: dict[int, Any]) -> dict[str, int] | None:
    """Messages per topic in a chunk by its message index records; None when they do not read."""
    times = _index_times(fh, offsets)
    if times is None:
        return None
    out: dict[str, int] = {}
    for cid, ts in times.items():
        ch = channels.get(cid)
        name = ch.topic if ch is not None else f"channel {cid}"
        out[name] = out.get(name, 0) + len(ts)
    return out


def _chunk_damage(k: int, n_chunks: int | None, offset: int, t0: int, t1: int, t_ref: int | None,
                  exc: BaseException, counts: dict[str, int] | None) -> Damage:
    ref = t0 if t_ref is None else t_ref
    of = f" of {n_chunks}" if n_chunks else ""
    what = f"chunk {k}{of} (byte {offset}, log time {(t0 - ref) / 1e9:+.3f} .. {(t1 - ref) / 1e9:+.3f} s " \
           f"from the log's first message)"
    why = f"{type(exc).__name__}: {exc}"
    if counts is None:
        return _damage(f"{what} does not read ({why}); its messages are lost (how many: unknown, "
                       "its message index is unreadable)", None)
    lost = sum(counts.values())
    top = sorted(counts.items(), key=lambda kv: -kv[1])
    per = ", ".join(f"{t} {c}" for t, c in top[:4]) + (f", ... ({len(top)} topics)" if len(top) > 4 else "")
    return _damage(f"{what} does not read ({why}): {lost} messages lost ({per})", lost)


def _iter_raw(path: str | Path, damage: list[str] | None = None,
              metadata: list[Any] | None = None) -> Iterator[tuple[Any, Any, Any]]:
    """(schema, channel, message) of every message that reads intact, in file order.

    Every chunk's CRC is checked (QA: mcap's readers do not by default, and a corrupted chunk
    read as garbage or vanished without a word). An indexed file (with a summary) is read chunk
    by chunk through its chunk index, so a damaged chunk costs only its own messages, which its
    message index counts; a file without a summary (a killed writer) is read record by record
    to its truncated tail, skipping a damaged chunk whose record length still holds. What could
    not be read goes to `damage` (when given) as `Damage` lines naming the chunk, its bytes,
    its log-time span and the messages lost. `metadata` (a list, when given) gets the file's
    Metadata records."""
    from mcap.data_stream import ReadDataStream
    from mcap.opcode import Opcode
    from mcap.records import Channel, Chunk, Message, MessageIndex, Metadata, Schema
    from mcap.stream_reader import breakup_chunk

    note = damage.append if damage is not None else (lambda _d: None)
    summary = _summary(path)
    schemas: dict[int, Any] = dict(summary.schemas) if summary is not None else {}
    channels: dict[int, Any] = dict(summary.channels) if summary is not None else {}
    orphans = 0  # messages of a channel never defined (its Channel record was in a lost chunk)

    def messages(records: list[Any]) -> Iterator[tuple[Any, Any, Any]]:
        nonlocal orphans
        for r in records:
            if isinstance(r, Message):
                ch = channels.get(r.channel_id)
                if ch is None:
                    orphans += 1
                    continue
                yield schemas.get(ch.schema_id), ch, r
            elif isinstance(r, Channel):
                channels.setdefault(r.id, r)
            elif isinstance(r, Schema):
                schemas.setdefault(r.id, r)

    with open(path, "rb") as fh:
        if fh.read(8) != b"\x89MCAP0\r\n":
            raise ValueError(f"{path}: not an MCAP file (no MCAP magic bytes)")
        size = os.fstat(fh.fileno()).st_size
        if summary is not None and summary.chunk_indexes:
            if metadata is not None:
                _summary_metadata(fh, summary, note, metadata)
            cis = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
            st = summary.statistics
            t_ref = st.message_start_time if st is not None and st.message_count else None
            for k, ci in enumerate(cis, 1):
                try:
                    body = _read_record(fh, ci.chunk_start_offset, Opcode.CHUNK)
                    if 9 + len(body) != ci.chunk_length:
                        raise ValueError(f"{9 + len(body)} bytes, the index says {ci.chunk_length}")
                    records = breakup_chunk(Chunk.read(ReadDataStream(io.BytesIO(body))), validate_crc=True)
                except Exception as exc:  # noqa: BLE001 -- mcap/zstd raise several kinds
                    note(_chunk_damage(k, len(cis), ci.chunk_start_offset, ci.message_start_time,
                                       ci.message_end_time, t_ref, exc,
                                       _index_counts(fh, ci.message_index_offsets, channels)))
                    continue
                if ci.message_index_offsets:  # our writer indexes every chunk: check the index
                    have: dict[int, list[int]] = {}
                    for r in records:
                        if isinstance(r, Message):
                            have.setdefault(r.channel_id, []).append(r.log_time)
                    listed = _index_times(fh, ci.message_index_offsets)
                    if listed is None or {c: sorted(t) for c, t in listed.items()} != \
                            {c: sorted(t) for c, t in have.items()}:
                        note(_damage(f"the message index of chunk {k} of {len(cis)} (byte {ci.chunk_start_offset}"
                                     f" + {ci.chunk_length}) is damaged: its {sum(map(len, have.values()))} messages read "
                                     "intact, but indexed readers (Foxglove, time-range queries) miss or "
                                     "misplace them; `geol1 log recover` rewrites the index", 0))
                yield from messages(records)
        else:
            offset, k, n = 8, 0, 0
            t_ref: int | None = None
            bad: tuple[int, int, int, int, BaseException] | None = None  # a damaged chunk
            bad_counts: dict[str, int] = {}

            def flush_bad() -> None:
                nonlocal bad
                if bad is not None:
                    note(_chunk_damage(bad[0], None, bad[1], bad[2], bad[3], t_ref, bad[4],
                                       dict(bad_counts) if bad_counts else None))
                    bad = None
                    bad_counts.clear()

            while True:
                fh.seek(offset)
                head = fh.read(9)
                if len(head) < 9:
                    flush_bad()
                    note(_damage(f"truncated after {n} messages: the file ends at byte {size} "
                                 "without its data end and footer (a writer stopped early)", None))
                    break
                op, ln = struct.unpack("<BQ", head)
                known = op in _OPCODES
                if offset + 9 + ln > size:
                    flush_bad()
                    if known:
                        note(_damage(f"truncated after {n} messages: the record at byte {offset} "
                                     f"(opcode {op:#04x}, {9 + ln} bytes) ends past the file's end "
                                     f"(byte {size}; a writer stopped early, or a damaged record "
                                     f"length: the {size - offset} bytes from there are not read)", None))
                    else:
                        note(_damage(f"damaged after {n} messages: byte {offset} holds no MCAP record "
                                     f"(opcode {op:#04x}, a length past the file's end): the "
                                     f"{size - offset} bytes from there are not read", None))
                    break
                if not known:  # (our writer writes none; a private record, or damage: said)
                    flush_bad()
                    note(_damage(f"a record of unknown opcode {op:#04x} at byte {offset} ({9 + ln} bytes) "
                                 "skipped (damage, or another writer's private record)", None))
                    offset += 9 + ln
                    continue
                body = fh.read(ln)
                offset += 9 + ln
                if op != Opcode.MESSAGE_INDEX:
                    flush_bad()
                try:
                    if op == Opcode.CHUNK:
                        k += 1
                        chunk = Chunk.read(ReadDataStream(io.BytesIO(body)))
                        if t_ref is None:
                            t_ref = chunk.message_start_time
                        try:
                            records = breakup_chunk(chunk, validate_crc=True)
                        except Exception as exc:  # noqa: BLE001
                            bad = (k, offset - 9 - ln, chunk.message_start_time, chunk.message_end_time, exc)
                            continue
                        for m in messages(records):
                            n += 1
                            yield m
                    elif op == Opcode.MESSAGE_INDEX:
                        if bad is not None:
                            mi = MessageIndex.read(ReadDataStream(io.BytesIO(body)))
                            ch = channels.get(mi.channel_id)
                            name = ch.topic if ch is not None else f"channel {mi.channel_id}"
                            bad_counts[name] = bad_counts.get(name, 0) + len(mi.records)
                    elif op == Opcode.MESSAGE:
                        m = Message.read(ReadDataStream(io.BytesIO(body)), ln)
                        if t_ref is None:
                            t_ref = m.log_time
                        for x in messages([m]):
                            n += 1
                            yield x
                    elif op in (Opcode.SCHEMA, Opcode.CHANNEL):
                        rec = (Schema if op == Opcode.SCHEMA else Channel).read(ReadDataStream(io.BytesIO(body)))
                        list(messages([rec]))
                    elif op == Opcode.METADATA and metadata is not None:
                        metadata.append(Metadata.read(ReadDataStream(io.BytesIO(body))))
                    elif op in (Opcode.DATA_END, Opcode.FOOTER):
                        break
                    elif op == 0:
                        raise ValueError("opcode 0x00 is no MCAP record")
                except GeneratorExit:
                    raise
                except Exception as exc:  # noqa: BLE001
                    note(_damage(f"damaged after {n} messages: the record at byte {offset - 9 - ln} "
                                 f"(opcode {op:#04x}) does not read ({type(exc).__name__}: {exc}); "
                                 "what follows is not read", None))
                    break
            flush_bad()
    if orphans:
        note(_damage(f"{orphans} messages of channels defined in a lost chunk are dropped", orphans))


def _opcodes() -> frozenset[int]:
    from mcap.opcode import Opcode

    return frozenset(int(o) for o in Opcode)


_OPCODES = _opcodes()


def _summary(path: str | Path) -> Any:
    """The file's summary (mcap's seeking reader), None when it has none or it does not read."""
    from mcap.reader import make_reader

    try:
        with open(path, "rb") as fh:
            return make_reader(fh).get_summary()
    except Exception:  # noqa: BLE001
        return None


def iter_records(path: str | Path, damage: list[str] | None = None) -> Iterator[Record]:
    """Every message of a log that reads intact; a truncated or damaged file yields what reads,
    and says what it could not read in `damage` (a list, when given: `Damage` lines)."""
    for sch, ch, m in _iter_raw(path, damage):
        yield Record(ch.topic, sch.name if sch else "", ch.message_encoding, m.log_time,
                     m.publish_time, m.data)


def is_indexed(path: str | Path) -> bool:
    """Does the file open with mcap's seeking reader (has a summary)?"""
    return _summary(path) is not None


def read_metadata(path: str | Path, damage: list[str] | None = None) -> dict[str, dict[str, str]]:
    """The file's Metadata records by name (e.g. ``geol1``: the run's scenario, seed, ...)."""
    md: list[Any] = []
    summary = _summary(path)
    if summary is not None and summary.chunk_indexes:
        with open(path, "rb") as fh:
            _summary_metadata(fh, summary, damage.append if damage is not None else (lambda _d: None), md)
    else:
        for _ in _iter_raw(path, damage, md):
            pass
    out: dict[str, dict[str, str]] = {}
    for m in md:
        out.setdefault(m.name, {}).update(m.metadata)
    return out


def _summary_metadata(fh: Any, summary: Any, note: Any, out: list[Any]) -> None:
    """An indexed file's Metadata records, found through its summary's metadata index."""
    from mcap.data_stream import ReadDataStream
    from mcap.opcode import Opcode
    from mcap.records import Metadata

    for mi in summary.metadata_indexes:
        try:
            out.append(Metadata.read(ReadDataStream(io.BytesIO(_read_record(fh, mi.offset, Opcode.METADATA)))))
        except Exception as exc:  # noqa: BLE001
            note(_damage(f"metadata {mi.name!r} at byte {mi.offset} does not read "
                         f"({type(exc).__name__}: {exc})", 0))


def recover(src: str | Path, dst: str | Path, damage: list[str] | None = None) -> int:
    """Rewrite a truncated or damaged log into an indexed one: every message that reads intact,
    each on a channel of its own (topic, schema) as in the source (a key's bad frames apart from
    its good ones), and the source's metadata records. What could not be read goes to `damage`
    (a list, when given). Returns the messages copied."""
    schemas_out: dict[tuple[str, str, bytes], int] = {}
    ch_out: dict[tuple[Any, ...], int] = {}  # (topic, schema name, encoding, data, message encoding)
    md: list[Any] = []
    n = 0
    with open(dst, "wb") as out:
        w = Writer(out, compression=CompressionType.ZSTD)
        w.start(profile="", library="geol1 log recover")
        for sch, ch, rec in _iter_raw(src, damage, md):
            k = (sch.name, sch.encoding, bytes(sch.data)) if sch else ("", "", b"")
            if k not in schemas_out:
                schemas_out[k] = w.register_schema(name=k[0], encoding=k[1], data=k[2])
            ck = (ch.topic, *k[:3], ch.message_encoding)
            if ck not in ch_out:
                ch_out[ck] = w.register_channel(topic=ch.topic, message_encoding=ch.message_encoding,
                                                schema_id=schemas_out[k])
            w.add_message(channel_id=ch_out[ck], log_time=rec.log_time, publish_time=rec.publish_time,
                          data=rec.data, sequence=rec.sequence)
            n += 1
        for m in md:
            w.add_metadata(m.name, dict(m.metadata))
        w.finish()
    return n


POSE_SOURCES = ("LOCAL_POSITION_NED", "HIL_STATE_QUATERNION", "GEOL1_L1_TELEMETRY")


def merge(sources: Sequence[str | Path], dst: str | Path, *, metadata: dict[str, str] | None = None,
          poses: bool = True, damage: list[str] | None = None) -> int:
    """One log from several (e.g. each process's own, `geol1 sil --lockstep` over Zenoh): every bus
    message of the sources in log-time order (equal times: the sources' order, then file order, so
    each topic keeps its order), with its schema and channel; the Foxglove pose channels (/tf,
    /pose/...) are derived afresh over the merged stream, as one logger seeing every frame would
    (a source's own pose channels are left out). Truncated or damaged sources give what reads
    intact; what does not goes to `damage` (a list, when given: "<source>: <Damage>"). Returns
    the messages written."""
    import heapq

    def stream(path: str | Path) -> Iterator[tuple[int, str, tuple[str, str, bytes], str, Any]]:
        dmg: list[str] = []
        for topic, sk, menc, m in _iter_full(path, dmg):
            if topic == "/tf" or topic.startswith("/pose/"):
                continue
            yield m.log_time, topic, sk, menc, m
        if damage is not None:
            damage.extend(f"{path}: {d}" for d in dmg)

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


def _iter_full(path: str | Path, damage: list[str] | None = None,
               ) -> Iterator[tuple[str, tuple[str, str, bytes], str, Any]]:
    for sch, ch, m in _iter_raw(path, damage):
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
