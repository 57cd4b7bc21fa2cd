"""MAVLink 2 codec over the generated geol1 dialect: encode, decode, sign, validate, count.

Framing, CRC and signing follow pymavlink (the generated `mavlink_geol1` module); this file
classifies what pymavlink rejects and adds value checks (NaN/Inf, ranges) a flight stack needs.
For speed (the 1 kHz lockstep runs several frames per tick through here) unsigned traffic of a
codec without a key goes through per-message decoders/encoders compiled from pymavlink's own
layout tables ("fast paths" below); they give pymavlink's very objects and bytes (tested over every
dialect message), and everything else (signing, a bad CRC) is pymavlink's code itself.

* One frame per payload: `Codec.decode(frame)` decodes exactly one MAVLink 2 frame; it never raises
  on bad input, it returns ``None`` and counts the reason in an `RxStats`.
* Signing (MAVLink 2, pymavlink's): with a key, messages in `SIGNED_MSGS` (commands and setpoints)
  are signed on send and *required* signed on receive; a signed frame whose signature or timestamp
  fails is rejected whatever its type. Reasons are counted apart: ``unsigned``, ``bad_signature``,
  ``replayed`` (timestamp not newer than the stream's, or a new stream > 60 s old). The key never
  appears in a repr, log or error message.

Quaternions are MAVLink's (w, x, y, z), body FRD -> NED, as `geol1.so3.R_to_quat`.
"""

from __future__ import annotations

import math
import struct
import threading
import time
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, Callable

from geol1.protocols import mavlink_geol1 as dialect

MAVLink_message = dialect.MAVLink_message

#: messages that carry commands or setpoints: signed when a key is configured (issue 4, item 6)
SIGNED_MSGS = frozenset({"COMMAND_LONG", "SET_ATTITUDE_TARGET", "GEOL1_THRUST_SETPOINT"})

#: name -> generated message class, id -> class
MSG_CLASSES: dict[str, type] = {c.msgname: c for c in dialect.mavlink_map.values()}
MSG_IDS: dict[int, type] = dict(dialect.mavlink_map)

#: 2015-01-01 00:00 UTC, the MAVLink signing epoch (timestamps are in 10 us units since then)
SIGNING_EPOCH = 1420070400.0
_REPLAY_WINDOW = 6000 * 1000  # pymavlink's: a new stream may be at most 60 s behind (10 us units)

# ---- value checks -------------------------------------------------------------------------
# (message, field) -> (lo, hi) for every element; everything float must also be finite unless
# listed in _NAN_OK (MAVLink uses NaN for "unused" command params).
_RANGES: dict[str, dict[str, tuple[float, float]]] = {
    "HIL_ACTUATOR_CONTROLS": {"controls": (-1.0, 1.0)},  # MAVLink: -1..1
    "SET_ATTITUDE_TARGET": {"thrust": (-1.0, 1.0), "body_roll_rate": (-100.0, 100.0),
                            "body_pitch_rate": (-100.0, 100.0), "body_yaw_rate": (-100.0, 100.0)},
    "HIL_SENSOR": {"xacc": (-1e3, 1e3), "yacc": (-1e3, 1e3), "zacc": (-1e3, 1e3),
                   "xgyro": (-100.0, 100.0), "ygyro": (-100.0, 100.0), "zgyro": (-100.0, 100.0)},
    "GEOL1_THRUST_SETPOINT": {"F": (-1e3, 1e3), "psi": (-100.0, 100.0),
                              "Omega_d": (-100.0, 100.0), "dOmega_d": (-1e4, 1e4)},
    "ATT_POS_MOCAP": {"x": (-1e4, 1e4), "y": (-1e4, 1e4), "z": (-1e4, 1e4)},
}
# unit quaternions (norm within 1 +- 0.1); a zero quaternion is never valid in these messages
_QUATS: dict[str, tuple[str, ...]] = {
    "HIL_STATE_QUATERNION": ("attitude_quaternion",),
    "ATT_POS_MOCAP": ("q",),
    "SET_ATTITUDE_TARGET": ("q",),
    "GEOL1_THRUST_SETPOINT": ("q_d",),
    "GEOL1_L1_TELEMETRY": ("q_hat", "q_d"),
}
_QUAT_SCALARS = {"ATTITUDE_QUATERNION": ("q1", "q2", "q3", "q4")}
_NAN_OK = {"COMMAND_LONG": {f"param{i}" for i in range(1, 8)}}


def field_specs(cls: type) -> list[tuple[str, str, int]]:
    """(name, type, array length or 0) in XML order. pymavlink keeps `fieldtypes` in XML order
    but `array_lengths` in wire order, so they are joined by name here."""
    n_by_name = dict(zip(cls.ordered_fieldnames, cls.array_lengths))
    return [(f, t, n_by_name[f]) for f, t in zip(cls.fieldnames, cls.fieldtypes)]


def _float_fields(cls: type) -> tuple[str, ...]:
    return tuple(n for n, t in zip(cls.fieldnames, cls.fieldtypes) if t in ("float", "double"))


_FLOATS = {name: _float_fields(c) for name, c in MSG_CLASSES.items()}


def check_values(msg: Any) -> str | None:
    """Return why a decoded message's values are unacceptable, or None when they are fine."""
    chk = _CHECKS.get(msg.msgname)
    if chk is None:
        chk = _CHECKS[msg.msgname] = _compile_check(msg.msgname)
    return chk(msg)


def _compile_check(name: str) -> Any:
    """A screen for one message type generated from the tables above: it passes a message only
    when every value is certainly fine (sum of all floats finite, each range held, quaternion
    norms well inside 1 +- 0.1); anything else goes to `_check_values`, which words the reason
    (so the verdicts and texts are `_check_values`'s exactly). Not in the paper: speed only."""
    cls = MSG_CLASSES.get(name)
    if cls is None:
        return _check_values
    conds = _screen(cls, lambda f: f"m.{f}")
    if not conds:
        return _no_check
    src = "def chk(m):\n    if " + " and ".join(f"({c})" for c in conds) + ":\n        return None\n" \
          "    return slow(m)\n"
    ns: dict[str, Any] = {"isfinite": math.isfinite, "slow": _check_values}
    exec(compile(src, f"<geol1 check {name}>", "exec"), ns)
    return ns["chk"]


def _screen(cls: type, ref: Callable[[str], str]) -> list[str]:
    """The conditions of `_compile_check`'s screen for one class, as source over the field
    expressions `ref(field name)` (``m.<field>`` on a message, ``v[<i>]`` on a values tuple)."""
    name = cls.msgname
    n_by_name = dict(zip(cls.ordered_fieldnames, cls.array_lengths))
    terms = [f"sum({ref(f)})" if n_by_name[f] else ref(f) for f in _FLOATS.get(name, ())]
    conds = []
    if terms:
        conds.append(f"isfinite({' + '.join(terms)})")
    for f, (lo, hi) in _RANGES.get(name, {}).items():
        if n_by_name[f]:
            conds.append(f"{lo!r} <= min({ref(f)}) and max({ref(f)}) <= {hi!r}")
        else:
            conds.append(f"{lo!r} <= {ref(f)} <= {hi!r}")
    for f in _QUATS.get(name, ()):
        conds.append(f"0.82 <= (q := {ref(f)})[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3] <= 1.2"
                     if n_by_name[f] == 4 else f"0.82 <= sum(x * x for x in {ref(f)}) <= 1.2")
    fs = _QUAT_SCALARS.get(name)
    if fs is not None:
        conds.append("0.82 <= " + " + ".join(f"{ref(f)} * {ref(f)}" for f in fs) + " <= 1.2")
    return conds


def _no_check(msg: Any) -> None:
    return None


_CHECKS: dict[str, Any] = {}


def _check_values(msg: Any) -> str | None:
    """`check_values`, element by element (the reference; words the first failure)."""
    name = msg.msgname
    nan_ok = _NAN_OK.get(name, ())
    for f in _FLOATS.get(name, ()):
        v = getattr(msg, f)
        for x in v if isinstance(v, list) else (v,):
            if not math.isfinite(x) and not (f in nan_ok and math.isnan(x)):
                return f"{name}.{f}: non-finite value {x!r}"
    for f, (lo, hi) in _RANGES.get(name, {}).items():
        v = getattr(msg, f)
        for x in v if isinstance(v, list) else (v,):
            if not lo <= x <= hi:
                return f"{name}.{f}: {x!r} outside [{lo}, {hi}]"
    for f in _QUATS.get(name, ()):
        n = math.sqrt(sum(x * x for x in getattr(msg, f)))
        if not 0.9 <= n <= 1.1:
            return f"{name}.{f}: quaternion norm {n:.3g} not 1"
    fs = _QUAT_SCALARS.get(name)
    if fs is not None:
        n = math.sqrt(sum(getattr(msg, f) ** 2 for f in fs))
        if not 0.9 <= n <= 1.1:
            return f"{name}.q: quaternion norm {n:.3g} not 1"
    return None


# ---- statistics ---------------------------------------------------------------------------
@dataclass
class RxStats:
    """Receive counters of one link (or one codec). All counts since creation."""

    delivered: int = 0  # frames handed to the application
    dropped: int = 0  # lost on the (emulated) link or overwritten by a latest-value subscriber
    malformed: int = 0  # too short, bad magic (incl. MAVLink 1), bad length or incompat flags
    bad_crc: int = 0  # CRC mismatch (also: same id from another dialect, different CRC extra)
    unknown_id: int = 0  # message id not in the geol1 dialect
    unsigned: int = 0  # a message that must be signed arrived unsigned
    bad_signature: int = 0  # signature does not verify with our key
    replayed: int = 0  # signature timestamp not newer than the stream's (or too old)
    invalid: int = 0  # decoded but NaN/Inf or out of range
    last_error: str = ""

    @property
    def rejected(self) -> int:
        return self.unsigned + self.bad_signature + self.replayed

    @property
    def malformed_total(self) -> int:
        return self.malformed + self.bad_crc + self.unknown_id

    def count(self, reason: str, detail: str = "") -> None:
        setattr(self, reason, getattr(self, reason) + 1)
        self.last_error = f"{reason}: {detail}" if detail else reason

    def as_dict(self) -> dict[str, Any]:
        d = {f.name: getattr(self, f.name) for f in fields(self)}
        d["rejected"] = self.rejected
        return d


# ---- signing ------------------------------------------------------------------------------
@dataclass(frozen=True)
class SigningKey:
    """A 32-byte MAVLink 2 signing secret. `repr` never shows it."""

    secret: bytes = field(repr=False)
    link_id: int = 0

    def __post_init__(self) -> None:
        if not isinstance(self.secret, bytes) or len(self.secret) != 32:
            raise ValueError("signing key: must be exactly 32 bytes")
        if not 0 <= self.link_id <= 255:
            raise ValueError(f"signing key: link_id must be in [0, 255], got {self.link_id}")

    def __repr__(self) -> str:
        return f"SigningKey(<secret hidden>, link_id={self.link_id})"

    @classmethod
    def from_file(cls, path: str | Path, link_id: int = 0) -> SigningKey:
        """Read a key file: 64 hex characters, or 32 raw bytes; or any passphrase (SHA-256 of it,
        as MAVProxy's `signing setup` does)."""
        import hashlib

        raw = Path(path).read_bytes()
        text = raw.strip()
        try:
            if len(text) == 64:
                return cls(bytes.fromhex(text.decode("ascii")), link_id)
        except (ValueError, UnicodeDecodeError):
            pass
        if len(raw) == 32:
            return cls(raw, link_id)
        if not text:
            raise ValueError(f"signing key file {path}: empty")
        return cls(hashlib.sha256(text).digest(), link_id)


def signing_timestamp(t_unix: float | None = None) -> int:
    """MAVLink signing timestamp (10 us units since 2015-01-01) for a Unix time."""
    t = time.time() if t_unix is None else t_unix
    return int((t - SIGNING_EPOCH) * 100_000)


# ---- fast paths -----------------------------------------------------------------------------
# not in pymavlink: a per-message decoder/encoder compiled once per message id. They produce the
# very objects and bytes pymavlink's `MAVLink.decode` / `msg.pack` do (same class, same instance
# attributes in the same order, same header, same frame bytes; tests/protocols compare the two over
# every dialect message), for the common case only: an unsigned frame, a codec without a signing
# key, a good CRC. Everything else (signed frames, signing codecs, a CRC mismatch, whose exact
# error text the stats keep) goes through pymavlink as before.
_H = dialect.MAVLink_header
_HDR = struct.Struct("<BBBBBBBHB")
try:
    import fastcrc as _fastcrc

    _crc16 = _fastcrc.crc16.mcrf4xx
except ImportError:  # pragma: no cover - fastcrc is a pymavlink extra we depend on

    def _crc16(data: Any, crc: int = 0xFFFF) -> int:
        c = dialect._x25crc_slow()  # type: ignore[attr-defined]
        c.crc = crc
        c.accumulate(bytes(data))
        return c.crc


def _checked_unpack(csize: int) -> str:
    """Source of the generated decoders' prologue: return None on a CRC mismatch, else unpack
    the (possibly truncated, zero-padded) payload of a `csize`-byte layout into `t`."""
    return (f"    if crc16(extra, crc16(buf[1:n - 2])) != buf[n - 2] | (buf[n - 1] << 8):\n"
            f"        return None\n"
            f"    if mlen >= {csize}:\n"
            f"        t = unpack_from(buf, 10)\n"
            f"    else:\n"
            f"        t = unpack(bytes(buf[10:10 + mlen]) + ZPAD[:{csize} - mlen])")


def _field_exprs(cls: type) -> list[str]:
    """Source of each field's value (XML order) from the unpacked wire tuple `t`, as pymavlink's
    decode: t[tip] or the list t[tip:tip+L], bytes rstripped."""
    zero = cls.unpacker.unpack(bytes(cls.unpacker.size))
    exprs = []
    for order in cls.orders:
        L = cls.lengths[order]
        tip = sum(cls.lengths[:order])
        if L == 1 or isinstance(zero[tip], bytes):
            exprs.append(f"t[{tip}].rstrip(b'\\x00')" if isinstance(zero[tip], bytes) else f"t[{tip}]")
        else:
            exprs.append("[" + ", ".join(f"t[{j}]" for j in range(tip, tip + L)) + "]")
    return exprs


_VALUE_DECODERS: dict[type, Any] = {}


def _value_decoder(cls: type) -> Any:
    """values(frame, n, mlen, check) -> the field values of one good unsigned frame of `cls` as a
    tuple in the constructor's (XML) order, arrays as lists (`decode`'s attributes), or None when
    the CRC fails or, with `check`, the values screen (`_screen`, as `check_values`'s) does not
    pass them; `Codec.decode_values` then takes the general path, which counts and words the
    reason. False for classes with char fields or not the dialect's for their id."""
    f = _VALUE_DECODERS.get(cls)
    if f is None:
        if "char" in cls.fieldtypes or MSG_IDS.get(cls.id) is not cls:
            f = False
        else:
            csize = cls.unpacker.size
            exprs = _field_exprs(cls)
            conds = _screen(cls, lambda name: f"v[{cls.fieldnames.index(name)}]")
            screen = " and ".join(f"({c})" for c in conds) if conds else "True"
            src = f"""
def values(buf, n, mlen, check):
{_checked_unpack(csize)}
    v = ({', '.join(exprs)},)
    if not check or ({screen}):
        return v
    return None
"""
            ns = {"crc16": _crc16, "extra": bytes([cls.crc_extra]), "unpack_from": cls.unpacker.unpack_from,
                  "unpack": cls.unpacker.unpack, "ZPAD": bytes(csize), "isfinite": math.isfinite}
            exec(compile(src, f"<geol1 fast values decode {cls.msgname}>", "exec"), ns)
            f = ns["values"]
        _VALUE_DECODERS[cls] = f
    return f


def _compile_msg(cls: type) -> tuple[Any, Any]:
    """(decode(buf, n, mlen, seq, sysid, compid) -> message | None, payload(msg) -> bytes) of
    one message class, generated from its pymavlink layout (`orders`, `lengths`, `unpacker`)."""
    unpacker = cls.unpacker
    csize = unpacker.size
    zero = unpacker.unpack(bytes(csize))
    exprs = _field_exprs(cls)
    extra = bytes([cls.crc_extra])
    src = f"""
def decode(buf, n, mlen, seq, sysid, compid):
    _crc = buf[n - 2] | (buf[n - 1] << 8)
    if crc16(extra, crc16(buf[1:n - 2])) != _crc:
        return None
    if mlen >= {csize}:
        t = unpack_from(buf, 10)
    else:
        t = unpack(bytes(buf[10:10 + mlen]) + ZPAD[:{csize} - mlen])
{_construct(cls, exprs)}
    return m
"""
    if "char" not in cls.fieldtypes:  # to_fields(decode(frame)) without the object (the logger's)
        items = ", ".join(f"{f!r}: {e}" for f, e in zip(cls.fieldnames, exprs))
        src += f"""
def fields(buf, n, mlen):
{_checked_unpack(csize)}
    return {{{items}}}
"""
    ns = {"crc16": _crc16, "extra": extra, "unpack_from": unpacker.unpack_from, "unpack": unpacker.unpack,
          "ZPAD": bytes(csize), "H": _H, "cls": cls, "new": object.__new__}
    exec(compile(src, f"<geol1 fast decode {cls.msgname}>", "exec"), ns)
    _FIELDS[cls.id] = ns.get("fields")
    # pymavlink's generated pack(): wire order, arrays element by element, char arrays whole
    # from the raw bytes the constructor keeps (`_<name>_raw`; the attribute is the decoded str)
    proto = cls(*_zero_args(cls, zero))
    args = []
    n_by_name = dict(zip(cls.ordered_fieldnames, cls.array_lengths))
    t_by_name = dict(zip(cls.fieldnames, cls.fieldtypes))
    for f in cls.ordered_fieldnames:
        L = n_by_name[f]
        if L and t_by_name[f] != "char":
            args += [f"m.{f}[{j}]" for j in range(L)]
        elif t_by_name[f] == "char" and hasattr(proto, f"_{f}_raw"):
            args.append(f"m._{f}_raw")
        else:
            args.append(f"m.{f}")
    psrc = f"def payload(m):\n    return pack({', '.join(args)})\n"
    pns = {"pack": unpacker.pack}
    exec(compile(psrc, f"<geol1 fast payload {cls.msgname}>", "exec"), pns)
    return ns["decode"], pns["payload"]


_PER_FRAME = {"_header": "H({id}, 0, 0, mlen, seq, sysid, compid)", "_payload": "buf[6:n - 2]",
              "_msgbuf": "buf", "_crc": "_crc"}


def _construct(cls: type, exprs: list[str]) -> str:
    """Source making the decoded message `m` from the unpacked tuple `t`: pymavlink's constructor
    then decode's attribute updates; or, when the constructor provably only stores its arguments
    and constants, the same attribute assignments in the constructor's order on `object.__new__`
    (half the cost: no wasted header, no two-level __init__). Attributes stay inline either way."""
    zero = cls.unpacker.unpack(bytes(cls.unpacker.size))
    probe_args = [object() for _ in cls.fieldnames]
    ctor = (f"    m = cls({', '.join(exprs)})\n    m._msgbuf = buf\n    m._payload = buf[6:n - 2]\n"
            f"    m._crc = _crc\n    m._header = H({cls.id}, 0, 0, mlen, seq, sysid, compid)")
    try:
        probe = cls(*probe_args)
    except Exception:
        return ctor
    stored = all(getattr(probe, f, None) is a for f, a in zip(cls.fieldnames, probe_args))
    proto = cls(*_zero_args(cls, zero))
    lines = ["    m = new(cls)"]
    for a in vars(proto):
        if a in _PER_FRAME:
            lines.append(f"    m.{a} = {_PER_FRAME[a].format(id=cls.id)}")
        elif a in cls.fieldnames:
            lines.append(f"    m.{a} = {exprs[cls.fieldnames.index(a)]}")
        else:
            v = getattr(proto, a)
            if v is getattr(cls, "fieldnames"):
                lines.append(f"    m.{a} = cls.fieldnames")
            elif v is None or type(v) in (bool, int, str):
                lines.append(f"    m.{a} = {v!r}")
            else:
                return ctor
    ok = (stored and list(vars(probe)) == list(vars(proto)) and set(_PER_FRAME) <= set(vars(proto))
          and "char" not in cls.fieldtypes)
    return "\n".join(lines) if ok else ctor


def _zero_args(cls: type, zero: tuple[Any, ...]) -> list[Any]:
    out = []
    for order in cls.orders:
        L = cls.lengths[order]
        tip = sum(cls.lengths[:order])
        out.append(zero[tip] if L == 1 or isinstance(zero[tip], bytes) else list(zero[tip:tip + L]))
    return out


_FAST: dict[int, tuple[Any, Any]] = {}
_EXTRA = [bytes((i,)) for i in range(256)]
_IGNORE_CRC = bool(dialect.MAVLINK_IGNORE_CRC)  # MAV_IGNORE_CRC set: pymavlink's path only


def _fast(msg_id: int) -> tuple[Any, Any]:
    f = _FAST.get(msg_id)
    if f is None:
        f = _FAST[msg_id] = _compile_msg(MSG_IDS[msg_id])
    return f


_FIELDS: dict[int, Any] = {}
_BUILDERS: dict[str, Any] = {}
_MISSING = object()


def _compile_builder(cls: type) -> Any:
    """`Codec.message` for one class as a function of keyword arguments (same defaults,
    conversions and errors as `Codec._message_ref`)."""
    name = cls.msgname
    params, body = [], []
    for fname, ftype, n in field_specs(cls):
        params.append(f"{fname}=_MISSING")
        if ftype == "char":
            body.append(f"    if {fname} is _MISSING:\n        {fname} = b''\n"
                        f"    elif _isinstance({fname}, _str):\n        {fname} = {fname}.encode()")
        elif n:
            conv = "_float" if ftype in ("float", "double") else "_int"
            body.append(f"    if {fname} is _MISSING:\n        {fname} = [0] * {n}\n    else:\n"
                        f"        {fname} = _list(_map({conv}, {fname}))\n"
                        f"        if _len({fname}) != {n}:\n"
                        f"            raise _ValueError(f\"{name}.{fname}: expected {n} values, got {{_len({fname})}}\")")
        else:
            body.append(f"    if {fname} is _MISSING:\n        {fname} = 0")
    src = (f"def build({', '.join(params + ['**_unknown'])}):\n" + "\n".join(body) + "\n"
           f"    if _unknown:\n        raise _ValueError(f\"{name}: unknown field(s) {{_sorted(_unknown)}} (known: {{_cls.fieldnames}})\")\n"
           f"    return _cls({', '.join(f'{f}={f}' for f in cls.fieldnames)})\n")
    # builtins under private names: fields may be called `len`, `type`, ...
    ns = {"_MISSING": _MISSING, "_cls": cls, "_float": float, "_int": int, "_list": list, "_map": map,
          "_len": len, "_isinstance": isinstance, "_str": str, "_sorted": sorted, "_ValueError": ValueError}
    exec(compile(src, f"<geol1 message {name}>", "exec"), ns)
    return ns["build"]


def frame_fields(frame: Any) -> tuple[str, dict[str, Any], int, int] | None:
    """(message name, `to_fields` dict, sysid, compid) of a good unsigned frame, straight from
    the bytes (no message object); None for anything else (bad, signed, with char fields), for
    which `Codec.classify` + `to_fields` give the answer. Equal to that path's (tested)."""
    if type(frame) is not bytes and type(frame) is not bytearray:
        return None
    n = len(frame)
    if n < 12 or frame[0] != 0xFD or frame[2] or n != 12 + frame[1] or _IGNORE_CRC:
        return None
    msg_id = frame[7] | (frame[8] << 8) | (frame[9] << 16)
    f = _FIELDS.get(msg_id)
    if f is None:
        if msg_id not in MSG_IDS or msg_id in _FAST:
            return None
        _fast(msg_id)
        f = _FIELDS.get(msg_id)
        if f is None:
            return None
    d = f(frame, n, frame[1])
    if d is None:
        return None
    return MSG_IDS[msg_id].msgname, d, frame[5], frame[6]


def frame_intact(frame: bytes | bytearray | memoryview) -> bool:
    """Is `frame` structurally one MAVLink 2 frame of a dialect message with a good CRC (signed or
    not; the signature itself is not checked)? A cheap screen for code that reads header fields
    (sequence, message id) off raw frames before decoding them (onboard.node.ArrivalTracker)."""
    n = len(frame)
    if n < 12 or frame[0] != dialect.PROTOCOL_MARKER_V2 or frame[2] & ~dialect.MAVLINK_IFLAG_SIGNED:
        return False
    signed = frame[2] & dialect.MAVLINK_IFLAG_SIGNED
    end = 12 + frame[1]
    if n != end + (13 if signed else 0):
        return False
    cls = MSG_IDS.get(frame[7] | (frame[8] << 8) | (frame[9] << 16))
    if cls is None:
        return False
    return _crc16(_EXTRA[cls.crc_extra], _crc16(frame[1:end - 2])) == frame[end - 2] | (frame[end - 1] << 8)


def _frame(cls: type, payload: bytes, seq: int, sysid: int, compid: int) -> tuple[bytes, bytes, int]:
    """(unsigned MAVLink 2 frame, truncated payload, CRC) of one packed full-length payload."""
    # MAVLink 2 trailing-zero truncation, as pymavlink's loop: strip zeros but keep one byte
    payload = payload.rstrip(b"\x00") or payload[:1]
    mid = cls.id  # (the class's: a field of that name shadows it on instances, HIL_SENSOR.id)
    body = _HDR.pack(253, len(payload), 0, 0, seq, sysid, compid, mid & 0xFFFF, mid >> 16) + payload
    crc = _crc16(_EXTRA[cls.crc_extra], _crc16(body[1:]))
    return body + crc.to_bytes(2, "little"), payload, crc


def _encode_fast(msg: Any, seq: int, sysid: int, compid: int) -> bytes:
    """pymavlink's `msg.pack(mav)` for an unsigned MAVLink 2 frame, incl. its side effects on
    `msg` (`_payload`, `_header`, `_msgbuf`, `_crc`)."""
    cls = type(msg)
    frame, payload, crc = _frame(cls, _fast(cls.id)[1](msg), seq, sysid, compid)
    msg._payload = payload
    msg._header = _H(cls.id, 0, 0, len(payload), seq, sysid, compid)
    msg._msgbuf = bytearray(frame)
    msg._crc = crc
    return frame


_VALUES: dict[int, Any] = {}


def _values_packer(cls: type) -> Any:
    """payload(*values) -> full-length payload bytes, the values in the constructor's (XML)
    order, as `_compile_msg`'s payload(cls(*values)); None for classes with char fields (their
    constructors keep raw bytes beside the decoded text)."""
    f = _VALUES.get(cls.id)
    if f is None:
        if "char" in cls.fieldtypes:
            f = False
        else:
            arg = {name: f"a{i}" for i, name in enumerate(cls.fieldnames)}
            n_by_name = dict(zip(cls.ordered_fieldnames, cls.array_lengths))
            args = []
            for name in cls.ordered_fieldnames:  # wire order; arrays element by element
                L = n_by_name[name]
                args += [f"{arg[name]}[{j}]" for j in range(L)] if L else [arg[name]]
            src = f"def payload({', '.join(arg[n] for n in cls.fieldnames)}):\n    return pack({', '.join(args)})\n"
            ns = {"pack": cls.unpacker.pack}
            exec(compile(src, f"<geol1 fast values {cls.msgname}>", "exec"), ns)
            f = ns["payload"]
        _VALUES[cls.id] = f
    return f or None


_FRAMERS: dict[type, Any] = {}


def _framer(cls: type) -> Any:
    """frame(seq, sysid, compid, *values) -> the unsigned MAVLink 2 frame of `cls(*values)`
    (values in the constructor's order): `_values_packer` and `_frame` in one generated
    function, for `Codec.encode_fields`; False for classes that take `encode` (char fields,
    a class that is not the dialect's for its id)."""
    f = _FRAMERS.get(cls)
    if f is None:
        pv = _values_packer(cls) if MSG_IDS.get(cls.id) is cls else None
        if pv is None:
            f = False
        else:
            arg = [f"a{i}" for i in range(len(cls.fieldnames))]
            mid = cls.id
            src = (f"def frame(seq, sysid, compid, {', '.join(arg)}):\n"
                   f"    p = payload({', '.join(arg)})\n"
                   f"    p = p.rstrip(ZERO) or p[:1]\n"  # MAVLink 2 trailing-zero truncation (`_frame`)
                   f"    body = hdr(253, len(p), 0, 0, seq, sysid, compid, {mid & 0xFFFF}, {mid >> 16}) + p\n"
                   f"    return body + crc16(EXTRA, crc16(body[1:])).to_bytes(2, 'little')\n")
            ns = {"payload": pv, "ZERO": b"\x00", "hdr": _HDR.pack, "crc16": _crc16, "EXTRA": _EXTRA[cls.crc_extra]}
            exec(compile(src, f"<geol1 fast frame {cls.msgname}>", "exec"), ns)
            f = ns["frame"]
        _FRAMERS[cls] = f
    return f


# ---- codec --------------------------------------------------------------------------------
_TS = struct.Struct("<IH")


class Codec:
    """Encode/decode MAVLink 2 frames of the geol1 dialect for one (system, component).

    Thread-safe (one lock; pymavlink's MAVLink object holds the sequence and signing state).
    """

    def __init__(
        self,
        system_id: int = 1,
        component_id: int = 1,
        *,
        key: SigningKey | None = None,
        signed_msgs: frozenset[str] = SIGNED_MSGS,
        validate: bool = True,
    ) -> None:
        self._mav = dialect.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self._mav.robust_parsing = True
        self._lock = threading.Lock()
        self.system_id = system_id
        self.component_id = component_id
        self.validate = validate
        self.stats = RxStats()  # aggregate over every decode through this codec
        self._signed_ids = frozenset(MSG_CLASSES[n].id for n in signed_msgs)
        self._frame_signed = False
        self.signing = key is not None
        # the compiled fast paths (unsigned traffic of a codec without a key); False: pymavlink only
        self._fast = not self.signing and not _IGNORE_CRC
        if key is not None:
            s = self._mav.signing
            s.secret_key = key.secret
            s.link_id = key.link_id
            s.timestamp = signing_timestamp()
            s.allow_unsigned_callback = self._allow_unsigned

    def __repr__(self) -> str:
        return f"Codec(sys={self.system_id}, comp={self.component_id}, signing={self.signing})"

    def _allow_unsigned(self, _mav: Any, msg_id: int) -> bool:
        # a frame that *is* signed but fails verification is never accepted (not in pymavlink)
        return not self._frame_signed and msg_id not in self._signed_ids

    # -- building --
    @staticmethod
    def message(name: str, /, **values: Any) -> Any:
        """Build a dialect message by name; omitted fields are 0 (arrays of 0, empty strings)."""
        build = _BUILDERS.get(name)
        if build is None:
            if name not in MSG_CLASSES:
                raise ValueError(f"unknown MAVLink message {name!r} in the geol1 dialect")
            build = _BUILDERS[name] = _compile_builder(MSG_CLASSES[name])
        return build(**values)

    @staticmethod
    def _message_ref(name: str, /, **values: Any) -> Any:
        """`message`, interpreted field by field (the reference the compiled builders follow)."""
        try:
            cls = MSG_CLASSES[name]
        except KeyError:
            raise ValueError(f"unknown MAVLink message {name!r} in the geol1 dialect") from None
        args = {}
        for fname, ftype, n in field_specs(cls):
            if fname in values:
                v = values.pop(fname)
                if n and ftype != "char":
                    v = [float(x) if ftype in ("float", "double") else int(x) for x in v]
                    if len(v) != n:
                        raise ValueError(f"{name}.{fname}: expected {n} values, got {len(v)}")
                elif ftype == "char" and isinstance(v, str):
                    v = v.encode()
                args[fname] = v
            elif ftype == "char":
                args[fname] = b""
            elif n:
                args[fname] = [0] * n
            else:
                args[fname] = 0
        if values:
            raise ValueError(f"{name}: unknown field(s) {sorted(values)} (known: {cls.fieldnames})")
        return cls(**args)

    def encode(self, msg: Any) -> bytes:
        """Pack one message into a MAVLink 2 frame (signed if it is in `signed_msgs`)."""
        with self._lock:
            sign = self.signing and msg.id in self._signed_ids  # pymavlink's own test (msg.id)
            self._mav.signing.sign_outgoing = sign
            if not sign and self._fast and MSG_IDS.get(type(msg).id) is type(msg):
                mav = self._mav
                frame = _encode_fast(msg, mav.seq, mav.srcSystem, mav.srcComponent)
            else:
                frame = bytes(msg.pack(self._mav))
            # pymavlink advances the header sequence in MAVLink.send(), which we bypass: advance it
            # here so receivers can count gaps (MAVLink 2 seq, mod 256)
            self._mav.seq = (self._mav.seq + 1) % 256
            return frame

    def encode_fields(self, cls: type, *values: Any) -> bytes:
        """`encode(cls(*values))` (values in the constructor's order) without building the
        message object: the same frame, for the 1 kHz publishers (~3 us less per frame here).
        Signed messages, signing codecs and classes with char fields take `encode`."""
        fr = _FRAMERS.get(cls)
        if fr is None:
            fr = _framer(cls)
        if not fr or not self._fast or self.signing:
            return self.encode(cls(*values))
        with self._lock:
            mav = self._mav
            seq = mav.seq
            mav.seq = (seq + 1) % 256
            return fr(seq, mav.srcSystem, mav.srcComponent, *values)

    def pack(self, name: str, /, **values: Any) -> bytes:
        """`encode(message(name, **values))`."""
        return self.encode(self.message(name, **values))

    # -- parsing --
    def decode(self, frame: bytes | bytearray | memoryview, stats: RxStats | None = None) -> Any:
        """Decode one frame; on any problem return None and count the reason (never raises)."""
        if self._fast and type(frame) is bytes:  # the good unsigned frame of a compiled message:
            n = len(frame)  # `classify`'s own fast path, inline (anything else takes classify)
            if n >= 12 and frame[0] == 0xFD and not frame[2] and n == 12 + frame[1]:
                f = _FAST.get(frame[7] | (frame[8] << 8) | (frame[9] << 16))
                if f is not None:
                    buf = bytearray(frame)
                    msg = f[0](buf, n, buf[1], buf[4], buf[5], buf[6])
                    if msg is not None and (not self.validate or check_values(msg) is None):
                        return msg
        msg, reason, detail = self.classify(frame)
        if msg is None:
            self.stats.count(reason, detail)
            if stats is not None:
                stats.count(reason, detail)
        return msg

    def decode_values(self, frame: bytes | bytearray | memoryview, cls: type, stats: RxStats | None = None) -> Any:
        """The field values of one frame of message class `cls` as a tuple in the constructor's
        order (``cls.fieldnames``; arrays as lists): `decode`'s verdicts and counts, without the
        message object, for the 1 kHz subscribers. A good frame of another message counts as
        `invalid` (that key carries `cls` only) and gives None, like every rejected frame."""
        if self._fast and type(frame) is bytes:
            n = len(frame)
            if (n >= 12 and frame[0] == 0xFD and not frame[2] and n == 12 + frame[1]
                    and frame[7] | (frame[8] << 8) | (frame[9] << 16) == cls.id):
                f = _VALUE_DECODERS.get(cls)
                if f is None:
                    f = _value_decoder(cls)
                if f:
                    v = f(frame, n, frame[1], self.validate)
                    if v is not None:
                        return v
        msg = self.decode(frame, stats)  # the general path: it counts the reason of a rejection
        if msg is None:
            return None
        if type(msg) is not cls:
            detail = f"{msg.msgname} where {cls.msgname} was expected"
            self.stats.count("invalid", detail)
            if stats is not None:
                stats.count("invalid", detail)
            return None
        return tuple(getattr(msg, f) for f in cls.fieldnames)

    def classify(self, frame: bytes | bytearray | memoryview) -> tuple[Any, str, str]:
        """(message, "", "") or (None, reason, detail); reason is an `RxStats` counter name."""
        try:
            buf = bytearray(frame)
        except TypeError:
            return None, "malformed", "not bytes"
        n = len(buf)
        if n < 12:
            return None, "malformed", f"truncated ({n} bytes)"
        if buf[0] != dialect.PROTOCOL_MARKER_V2:
            return None, "malformed", f"not a MAVLink 2 frame (magic 0x{buf[0]:02x})"
        incompat = buf[2]
        if incompat & ~dialect.MAVLINK_IFLAG_SIGNED:
            return None, "malformed", f"unknown incompat flags 0x{incompat:02x}"
        signed = bool(incompat & dialect.MAVLINK_IFLAG_SIGNED)
        expect = 12 + buf[1] + (13 if signed else 0)
        if n != expect:
            return None, "malformed", f"length {n} != {expect}"
        msg_id = buf[7] | (buf[8] << 8) | (buf[9] << 16)
        if msg_id not in MSG_IDS:
            return None, "unknown_id", f"id {msg_id}"
        if not signed and self._fast:
            msg = _fast(msg_id)[0](buf, n, buf[1], buf[4], buf[5], buf[6])
            if msg is not None:  # else a CRC mismatch: pymavlink below words the error
                if self.validate:
                    why = check_values(msg)
                    if why is not None:
                        return None, "invalid", why
                return msg, "", ""
        with self._lock:
            s = self._mav.signing
            snap = None
            if self.signing and signed:
                stream = (buf[-13], buf[5], buf[6])
                snap = (stream, s.stream_timestamps.get(stream), s.timestamp)
            self._frame_signed = signed
            badsig0 = s.badsig_count
            try:
                msg = self._mav.decode(buf)
            except dialect.MAVError as exc:
                text = str(exc)
                if snap is not None:  # undo pymavlink's stream-timestamp update on a failed frame
                    stream, prev, _ = snap
                    if prev is None:
                        s.stream_timestamps.pop(stream, None)
                    else:
                        s.stream_timestamps[stream] = prev
                if "CRC" in text:
                    return None, "bad_crc", text
                if "signature" in text.lower():
                    if not signed:
                        return None, "unsigned", MSG_IDS[msg_id].msgname
                    if s.badsig_count > badsig0 and snap is not None:
                        lo, hi = _TS.unpack(bytes(buf[-12:-6]))
                        ts = lo + (hi << 32)
                        _, prev, now = snap
                        if (prev is not None and ts <= prev) or (prev is None and ts + _REPLAY_WINDOW < now):
                            return None, "replayed", MSG_IDS[msg_id].msgname
                    return None, "bad_signature", MSG_IDS[msg_id].msgname
                return None, "malformed", text
            except Exception as exc:  # anything else pymavlink raises on hostile input
                return None, "malformed", f"{type(exc).__name__}: {exc}"
        if msg.get_type() in ("BAD_DATA", "UNKNOWN"):
            return None, "malformed", msg.get_type()
        if self.validate:
            why = check_values(msg)
            if why is not None:
                return None, "invalid", why
        return msg, "", ""


# ---- conversions for logs and dashboards ----------------------------------------------------
_CHARS = {name: frozenset(f for f, t in zip(c.fieldnames, c.fieldtypes) if t == "char")
          for name, c in MSG_CLASSES.items()}


def to_fields(msg: Any) -> dict[str, Any]:
    """Decoded message -> plain dict of its fields (char arrays as str), JSON-serialisable
    except for NaN (MCAP JSON channels write NaN as null)."""
    chars = _CHARS.get(msg.msgname, ())
    out = {f: getattr(msg, f) for f in msg.fieldnames}
    for f in chars:
        v = out[f]
        out[f] = v.decode("utf-8", "replace") if isinstance(v, (bytes, bytearray)) else str(v)
    return out


def json_schema(name: str) -> dict[str, Any]:
    """JSON Schema (draft 2020-12) of a message's decoded fields, for MCAP json channels."""
    cls = MSG_CLASSES[name]
    props: dict[str, Any] = {}
    units = getattr(cls, "fieldunits_by_name", {}) or {}
    for fname, ftype, n in field_specs(cls):
        if ftype == "char":
            p: dict[str, Any] = {"type": "string"}
        else:
            base = {"type": ["number", "null"]} if ftype in ("float", "double") else {"type": "integer"}
            p = {"type": "array", "items": base, "minItems": n, "maxItems": n} if n else base
        if fname in units:
            p["description"] = f"units: {units[fname]}"
        props[fname] = p
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": f"mavlink.{name}",
        "type": "object",
        "properties": props,
        "required": list(cls.fieldnames),
    }
