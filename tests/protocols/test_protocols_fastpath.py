"""The codec's compiled fast paths against pymavlink's own code, over every dialect message.

A codec with `_fast = False` is the reference (pymavlink's `MAVLink.decode` and `msg.pack`); the
default codec must give the same frames, the same message objects (class, every instance attribute
in the same order, header included), the same verdicts and the same counted reasons and texts.
"""

from __future__ import annotations

import math
import random
import struct

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from geol1.protocols import mavlink_geol1 as dialect
from geol1.protocols.codec import (MSG_CLASSES, Codec, SigningKey, _check_values, check_values, field_specs,
                                   frame_fields, to_fields)

CLASSES = sorted(MSG_CLASSES.values(), key=lambda c: c.id)
HYP = settings(deadline=None, derandomize=True, database=None, max_examples=400,
               suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])

_INT = {"int8_t": (-2**7, 2**7 - 1), "uint8_t": (0, 2**8 - 1), "int16_t": (-2**15, 2**15 - 1),
        "uint16_t": (0, 2**16 - 1), "int32_t": (-2**31, 2**31 - 1), "uint32_t": (0, 2**32 - 1),
        "int64_t": (-2**63, 2**63 - 1), "uint64_t": (0, 2**64 - 1)}


def _f32(x: float) -> float:
    return struct.unpack("<f", struct.pack("<f", x))[0]


def _value(rng: random.Random, ftype: str, special: bool) -> object:
    if ftype in _INT:
        lo, hi = _INT[ftype]
        return rng.choice([0, lo, hi, rng.randint(lo, hi)])
    if ftype in ("float", "double"):
        pool = [0.0, -0.0, 1.0, rng.uniform(-1e3, 1e3), rng.uniform(-1.5, 1.5)]
        if special:
            pool += [math.nan, math.inf, -math.inf, 3e38]
        x = rng.choice(pool)
        return _f32(x) if ftype == "float" else x
    raise AssertionError(ftype)


def random_msg(cls: type, rng: random.Random, *, zeros: float = 0.3, special: bool = True) -> object:
    """A message of `cls` with random values (many zeros, so MAVLink 2 truncation happens)."""
    args = {}
    for name, ftype, n in field_specs(cls):
        if ftype == "char":
            k = rng.randint(0, n or 1)
            args[name] = bytes(rng.choice([0, 65, 97, 255, rng.randint(1, 255)]) for _ in range(k))
        elif n:
            args[name] = [0 if rng.random() < zeros else _value(rng, ftype, special) for _ in range(n)]
        else:
            args[name] = 0 if rng.random() < zeros else _value(rng, ftype, special)
    return cls(**args)


def _norm(v: object) -> object:
    """Comparable form of an attribute value (NaN-safe, headers by their fields, types kept)."""
    if isinstance(v, dialect.MAVLink_header):
        return ("header", tuple(vars(v).items()))
    if isinstance(v, float):
        return ("f", struct.pack("<d", v))
    if isinstance(v, list):
        return ("list", tuple(_norm(x) for x in v))
    return (type(v).__name__, v)


def state(m: object) -> list[tuple[str, object]]:
    return [(k, _norm(v)) for k, v in vars(m).items()] + [("class", type(m).__name__)]


def _pair(sysid: int = 7, compid: int = 3, **kw) -> tuple[Codec, Codec]:
    fast, ref = Codec(sysid, compid, **kw), Codec(sysid, compid, **kw)
    ref._fast = False
    return fast, ref


def _stats(c: Codec) -> dict:
    return c.stats.as_dict()


@pytest.mark.parametrize("cls", CLASSES, ids=lambda c: c.msgname)
def test_encode_and_decode_match_pymavlink_for_every_message(cls):
    enc_f, enc_r = _pair()
    dec_f, dec_r = _pair(validate=False)
    val_f, val_r = _pair(2, 2)
    for i in range(12):
        z = 1.0 if i == 0 else 0.3  # the all-zero message first (a one-byte payload)
        m = random_msg(cls, random.Random(cls.id * 100 + i), zeros=z)
        m2 = random_msg(cls, random.Random(cls.id * 100 + i), zeros=z)  # the same, for pymavlink
        ff, fr = enc_f.encode(m), enc_r.encode(m2)
        assert ff == fr and type(ff) is bytes
        assert state(m) == state(m2)  # pack's side effects on the message too (_header, _msgbuf, ...)
        a, b = dec_f.classify(ff), dec_r.classify(fr)
        assert a[1:] == b[1:] and a[0] is not None
        assert state(a[0]) == state(b[0])
        ref_fields = to_fields(b[0])
        got = frame_fields(ff)
        if "char" in cls.fieldtypes:
            assert got is None  # the logger takes the object path for these
        else:
            assert got[0] == cls.msgname and got[2:] == (7, 3)
            assert [(k, _norm(v)) for k, v in got[1].items()] == [(k, _norm(v)) for k, v in ref_fields.items()]
        assert val_f.classify(ff)[1:] == val_r.classify(fr)[1:]
        pf, pr = val_f.decode(ff), val_r.decode(fr)
        assert (pf is None) == (pr is None) and (pf is None or state(pf) == state(pr))
    assert _stats(val_f) == _stats(val_r)


def _reframe(frame: bytes, payload: bytes, crc_extra: int, *, bad_crc: bool = False) -> bytes:
    """The frame with another payload (length byte and CRC recomputed)."""
    head = bytearray(frame[:10])
    head[1] = len(payload)
    body = bytes(head) + payload
    crc = dialect.x25crc(body[1:])
    crc.accumulate(bytes([crc_extra]))
    c = crc.crc ^ (0x5A5A if bad_crc else 0)
    return body + struct.pack("<H", c)


@given(data=st.data())
@HYP
def test_truncated_extended_and_corrupt_payloads_match_pymavlink(data):
    cls = data.draw(st.sampled_from(CLASSES))
    rng = random.Random(data.draw(st.integers(0, 2**32)))
    src = Codec(9, 4, validate=False)
    frame = src.encode(random_msg(cls, rng, zeros=0.1))
    full = cls.unpacker.size
    plen = data.draw(st.integers(0, min(255, full + 8)))
    payload = (frame[10:-2] + bytes(rng.randint(0, 255) for _ in range(full + 8)))[:plen]
    f = _reframe(frame, payload, cls.crc_extra, bad_crc=data.draw(st.booleans()))
    for validate in (False, True):
        fast, ref = _pair(validate=validate)
        a, b = fast.classify(f), ref.classify(f)
        assert a[1:] == b[1:]
        assert (a[0] is None) == (b[0] is None)
        if a[0] is not None:
            assert state(a[0]) == state(b[0])
        fast.decode(f), ref.decode(f)
        assert _stats(fast) == _stats(ref)


def test_signed_frames_and_signing_codecs_keep_pymavlink_behaviour():
    key = SigningKey(bytes(range(32)))
    gcs = Codec(255, 190, key=key)
    cmd = gcs.pack("COMMAND_LONG", target_system=1, target_component=1, command=400, param1=1.0)
    hb = gcs.pack("HEARTBEAT", type=2)
    assert cmd[2] & 1 and not hb[2] & 1
    # a keyless codec decodes a signed frame as pymavlink does (through pymavlink)
    fast, ref = _pair(validate=False)
    assert state(fast.decode(cmd)) == state(ref.decode(cmd))
    # a keyed codec: signed accepted once (replay rejected), unsigned telemetry accepted
    veh = Codec(1, 1, key=key)
    assert veh.decode(cmd) is not None and veh.decode(cmd) is None and veh.stats.replayed == 1
    assert veh.decode(hb) is not None
    assert veh.decode(Codec(255, 190).pack("COMMAND_LONG", command=400)) is None and veh.stats.unsigned == 1


@given(data=st.data())
@HYP
def test_check_values_screen_agrees_with_the_element_by_element_check(data):
    names = ["HIL_ACTUATOR_CONTROLS", "SET_ATTITUDE_TARGET", "HIL_SENSOR", "GEOL1_THRUST_SETPOINT",
             "ATT_POS_MOCAP", "HIL_STATE_QUATERNION", "GEOL1_L1_TELEMETRY", "ATTITUDE_QUATERNION",
             "COMMAND_LONG", "HEARTBEAT", "LOCAL_POSITION_NED"]
    cls = MSG_CLASSES[data.draw(st.sampled_from(names))]
    rng = random.Random(data.draw(st.integers(0, 2**32)))
    m = random_msg(cls, rng, zeros=data.draw(st.sampled_from([0.0, 0.5, 1.0])),
                   special=data.draw(st.booleans()))
    # quaternions near the 1 +- 0.1 norm bounds, the ranges' edges
    scale = data.draw(st.sampled_from([1.0, 0.9, 1.1, 0.8999999, 1.1000001, 0.905, 1.095]))
    for f, ftype, n in field_specs(cls):
        if n == 4 and ftype == "float" and f.startswith("q"):
            q = [rng.uniform(-1, 1) for _ in range(4)]
            s = math.sqrt(sum(x * x for x in q)) or 1.0
            setattr(m, f, [x / s * scale for x in q])
    assert check_values(m) == _check_values(m)


# ---- the logger's fast path (fields from the bytes, one-write MCAP records) ----------------
def _log_frames(rng: random.Random) -> list[tuple[str, object]]:
    """Bus traffic for the logger: every used message (random values incl. NaN/Inf, unit and
    non-unit quaternions), two vehicles, bad frames of every kind, odd keys and buffer types."""
    from geol1.protocols import keys

    names = sorted(set(keys.LINK_CLASS) | {n for n in MSG_CLASSES if n.startswith("GEOL1_")})
    plant, onboard, ground = Codec(1, 25, validate=False), Codec(1, 1, validate=False), Codec(1, 190, validate=False)
    signer = Codec(255, 190, key=SigningKey(bytes(range(32))))
    out: list[tuple[str, object]] = []
    for i in range(600):
        veh = rng.choice(["quad0", "quad1"])
        proc, c = rng.choice([("plant", plant), ("onboard", onboard), ("ground", ground)])
        name = rng.choice(names + ["HIL_STATE_QUATERNION", "GEOL1_L1_TELEMETRY", "LOCAL_POSITION_NED"] * 3)
        m = random_msg(MSG_CLASSES[name], rng, zeros=0.2, special=rng.random() < 0.2)
        for f in ("attitude_quaternion", "q_hat", "q_d"):
            if hasattr(m, f) and rng.random() < 0.8:
                setattr(m, f, [_f32(x) for x in (0.5, -0.5, 0.5, 0.5)])
        frame = c.encode(m)
        kind = rng.random()
        if kind < 0.03:
            frame = frame[:-1] + bytes([frame[-1] ^ 1])  # bad CRC
        elif kind < 0.05:
            frame = frame[: rng.randint(0, len(frame) - 1)]  # truncated
        elif kind < 0.06:
            frame = bytearray(frame)
        elif kind < 0.07:
            frame = memoryview(frame)
        elif kind < 0.08:
            frame = signer.pack("COMMAND_LONG", command=400)
        elif kind < 0.09:
            frame = bytes([0xFE]) + frame[1:]  # not MAVLink 2
        elif kind < 0.10:
            frame = frame[:7] + b"\xff\xff\x00" + frame[10:]  # unknown id
        key = f"geol1/{veh}/{proc}/{name}" if rng.random() > 0.02 else f"odd/{name}"
        out.append((key, frame))
    return out


def _ref_logger():
    from geol1.protocols.mcap_log import McapLogger

    class RefLogger(McapLogger):
        _fast = False

    return RefLogger


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_logger_fast_path_writes_the_same_file_as_the_object_path(tmp_path, seed):
    from geol1.protocols.mcap_log import McapLogger

    _RefLogger = _ref_logger()

    frames = _log_frames(random.Random(seed))
    paths = []
    for cls in (McapLogger, _RefLogger):
        p = tmp_path / f"log-{cls._fast}.mcap"
        log = cls(p, timer=False, chunk_size=4096)  # many chunks, incl. roll-over mid-run
        for i, (key, frame) in enumerate(frames):
            log.record(key, frame, 1000 * i + (7 if i % 5 == 0 else 0), 999 * i)
            if i == 300:
                log.flush()
        log.close()
        paths.append(p)
    # the same records, channels, schemas, indexes and summary; only the chunks' zstd level differs
    fast, ref = (_mcap_content(p) for p in paths)
    assert len(fast["messages"]) > 600 and fast == ref
    for cls in (McapLogger, _RefLogger):  # and byte for byte with compression off
        p = tmp_path / f"raw-{cls._fast}.mcap"
        log = cls(p, timer=False, chunk_size=4096, compression="none")
        for i, (key, frame) in enumerate(frames):
            log.record(key, frame, 1000 * i, 999 * i)
        log.close()
    assert (tmp_path / "raw-True.mcap").read_bytes() == (tmp_path / "raw-False.mcap").read_bytes()


def _mcap_content(path) -> dict:
    """Everything a reader sees in an MCAP file except the compressed bytes themselves."""
    from mcap.reader import NonSeekingReader, make_reader

    with open(path, "rb") as fh:
        r = make_reader(fh)
        summ = r.get_summary()
        msgs = [(c.topic, s.name if s else "", m.log_time, m.publish_time, m.sequence, m.data)
                for s, c, m in r.iter_messages(log_time_order=False)]
        st = summ.statistics
        chunks = [(ci.message_start_time, ci.message_end_time, ci.compression, ci.uncompressed_size,
                   sorted(ci.message_index_offsets)) for ci in summ.chunk_indexes]
        stats = (st.message_count, st.chunk_count, st.channel_count, st.schema_count, st.message_start_time,
                 st.message_end_time, dict(st.channel_message_counts))
        chans = sorted((c.id, c.topic, c.message_encoding, c.schema_id) for c in summ.channels.values())
        schemas = sorted((s.id, s.name, s.encoding, s.data) for s in summ.schemas.values())
    with open(path, "rb") as fh:  # the linear reader too (what a truncated log is read with)
        lin = [(c.topic, m.log_time, m.data) for _, c, m in NonSeekingReader(fh).iter_messages(log_time_order=False)]
    assert lin == [(t, lt, d) for t, _, lt, _, _, d in msgs]
    return {"messages": msgs, "chunks": chunks, "stats": stats, "channels": chans, "schemas": schemas}


def _outcome(fn, *a, **kw):
    try:
        m = fn(*a, **kw)
    except Exception as exc:  # noqa: BLE001 - the very exception is what is compared
        return ("raises", type(exc).__name__, str(exc))
    return ("ok", state(m))


@pytest.mark.parametrize("cls", CLASSES, ids=lambda c: c.msgname)
def test_compiled_message_builder_matches_the_interpreted_one(cls):
    rng = random.Random(cls.id + 7)
    specs = field_specs(cls)
    for i in range(6):
        kw = {}
        for name, ftype, n in specs:
            if rng.random() < 0.4:
                continue  # omitted: default
            if ftype == "char":
                kw[name] = rng.choice(["abc", b"xy", "", "é"])
            elif n:
                k = n if rng.random() < 0.85 else rng.choice([n - 1, n + 1, 0])
                kw[name] = [_value(rng, ftype, False) for _ in range(k)]
                if ftype in _INT and kw[name] and rng.random() < 0.3:
                    kw[name][0] = float(kw[name][0])  # converted with int()
            else:
                kw[name] = _value(rng, ftype, False)
        if i == 5:
            kw["no_such_field"] = 1
        assert _outcome(Codec.message, cls.msgname, **kw) == _outcome(Codec._message_ref, cls.msgname, **kw)
    assert _outcome(Codec.message, "NO_SUCH_MSG") == _outcome(Codec._message_ref, "NO_SUCH_MSG")


def test_the_sil_messages_take_the_fast_paths():
    """The SIL's traffic never reaches pymavlink's decode or pack (a regression guard: HIL_SENSOR's
    field `id` once shadowed the class id and sent every IMU frame down pymavlink's path).
    Observed with `sys.setprofile`, nothing replaced."""
    import sys

    from geol1.protocols import keys

    names = sorted(set(keys.LINK_CLASS) | {"POSITION_TARGET_LOCAL_NED", "GEOL1_L1_TELEMETRY"})
    slow = {dialect.MAVLink.decode.__code__, dialect.MAVLink_message._pack.__code__}
    c = Codec(3, 4)
    rng = random.Random(1)
    work = []
    for name in names:
        cls = MSG_CLASSES[name]
        m = random_msg(cls, rng, zeros=0.5, special=False)
        if name == "HIL_SENSOR":
            m.id = 3  # the sensor-instance field, not the message id
        work.append(m)
    hits = []

    def prof(frame, event, arg):
        if event == "call" and frame.f_code in slow:
            hits.append(frame.f_code.co_name)

    sys.setprofile(prof)
    try:
        for m in work:
            f = c.encode(m)
            c.classify(f)
            frame_fields(f)
    finally:
        sys.setprofile(None)
    assert hits == []


@pytest.mark.parametrize("cls", CLASSES, ids=lambda c: c.msgname)
def test_encode_fields_gives_the_frames_of_encode_for_every_message(cls):
    """`Codec.encode_fields(cls, *values)` (no message object) == `encode(cls(*values))`, the
    sequence numbers advancing alike; classes with char fields and signing codecs take encode."""
    a, b = Codec(7, 3), Codec(7, 3)
    for i in range(12):
        z = 1.0 if i == 0 else 0.3
        m = random_msg(cls, random.Random(cls.id * 100 + i), zeros=z)
        values = [getattr(m, f) for f in cls.fieldnames]
        if "char" in cls.fieldtypes:  # (constructors keep the raw bytes of char fields)
            values = [getattr(m, f"_{f}_raw", getattr(m, f)) for f in cls.fieldnames]
        assert a.encode_fields(cls, *values) == b.encode(cls(*values))
    key = SigningKey(bytes(range(32)), 1)
    s1, s2 = Codec(7, 3, key=key), Codec(7, 3, key=key)
    m = random_msg(cls, random.Random(cls.id), special=False)
    values = [getattr(m, f"_{f}_raw", getattr(m, f)) for f in cls.fieldnames]
    f1, f2 = s1.encode_fields(cls, *values), s2.encode(cls(*values))
    assert (f1[2] & 1, len(f1)) == (f2[2] & 1, len(f2))  # signed exactly where encode signs


@pytest.mark.parametrize("cls", CLASSES, ids=lambda c: c.msgname)
def test_decode_values_gives_decodes_fields_verdicts_and_counts(cls):
    """`Codec.decode_values(frame, cls)` == the fields of `decode(frame)` in constructor order
    (NaN-safe, types kept), and None exactly where decode rejects, with the same counted reasons:
    over random values (incl. NaN/Inf/out of range), corrupted and truncated frames; a good frame of
    another class is None and counts as invalid."""
    enc = Codec(7, 3)
    rng = random.Random(cls.id)
    frames = []
    for i in range(16):
        m = random_msg(cls, rng, zeros=1.0 if i == 0 else 0.3)
        f = enc.encode(m)
        frames.append(f)
        j = rng.randrange(len(f))
        frames.append(f[:j] + bytes([f[j] ^ 0x5A]) + f[j + 1:])  # one corrupted byte
        frames.append(f[:-3])  # truncated
    for fast in (True, False):
        a, b = Codec(1, 1), Codec(1, 1)
        a._fast = b._fast = fast
        for f in frames:
            m, v = b.decode(f), a.decode_values(f, cls)
            if m is not None and type(m) is cls:
                assert v is not None and [_norm(x) for x in v] == [_norm(getattr(m, n)) for n in cls.fieldnames]
            else:
                assert v is None
        assert a.stats.as_dict() == b.stats.as_dict()
    other = next(c for c in CLASSES if c is not cls and "char" not in c.fieldtypes)
    c = Codec(1, 1)
    good = enc.encode(random_msg(other, rng, special=False))
    if c.decode(good) is not None:
        assert c.decode_values(good, cls) is None and c.stats.invalid >= 1
