"""Hypothesis fuzzing of the decoder (>= 10,000 cases) and of a live Zenoh subscriber path.

Whatever arrives, `Codec.decode` returns a valid message or None, never raises, counts exactly one
reason per rejected frame, and what it returns has passed the value checks.
"""

from __future__ import annotations

import math

from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st

from geol1.protocols.codec import Codec, SigningKey, check_values, frame_intact

FAST = settings(deadline=None, derandomize=True, database=None, phases=[Phase.generate, Phase.shrink],
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])

_src = Codec(5, 5, validate=False)
VALID = [
    _src.pack("HEARTBEAT", type=2, autopilot=8, base_mode=81, custom_mode=1, system_status=4),
    _src.pack("HIL_SENSOR", time_usec=123, xacc=0.1, yacc=0.2, zacc=-9.8, xgyro=0.01, fields_updated=7),
    _src.pack("GEOL1_THRUST_SETPOINT", seq=3, F=[0.1, 0.2, -11.0], q_d=[1, 0, 0, 0], Omega_d=[0.1, 0, 0]),
    _src.pack("HIL_ACTUATOR_CONTROLS", time_usec=5, controls=[0.5] * 16, mode=1),
    _src.pack("COMMAND_LONG", command=400, param1=1.0),
    _src.pack("GEOL1_L1_TELEMETRY", q_hat=[1, 0, 0, 0], q_d=[0, 1, 0, 0], Psi=0.2),
]
N_CASES = {"random": 5000, "mutated": 4500, "values": 500, "live": 150}
TOTAL_REASONS = ("malformed", "bad_crc", "unknown_id", "unsigned", "bad_signature", "replayed", "invalid")


def _rejections(c: Codec) -> int:
    return sum(getattr(c.stats, r) for r in TOTAL_REASONS)


def _check(c: Codec, frame: bytes) -> None:
    before = _rejections(c)
    m = c.decode(frame)
    after = _rejections(c)
    if m is None:
        assert after == before + 1
    else:
        assert after == before and check_values(m) is None
    # the raw-frame screen (onboard.node.ArrivalTracker) passes every frame the codec takes and
    # none it counts as structurally broken
    if m is not None:
        assert frame_intact(frame)
    elif not frame_intact(frame):
        assert RX.classify(frame)[1] in ("malformed", "bad_crc", "unknown_id")


RX = Codec(1, 1)
RX_SIGNED = Codec(1, 1, key=SigningKey(b"k" * 32))


@settings(FAST, max_examples=N_CASES["random"])
@given(st.binary(max_size=300))
def test_random_bytes(data):
    _check(RX, data)
    _check(RX_SIGNED, data)


OPS = ("truncate", "flip", "append", "msgid", "length", "byte", "splice")


def _mutate(args) -> bytes:
    base, op, a, b, extra = args
    f = bytearray(base)
    i = a % len(f)
    if op == "truncate":
        f = f[:i]
    elif op == "flip":
        f[i] ^= 1 << (b % 8)
    elif op == "append":
        f += extra or b"\x00"
    elif op == "msgid":
        f[7:10] = (b % 2**24).to_bytes(3, "little")
    elif op == "length":
        f[1] = b % 256
    elif op == "byte":
        f[i] = b % 256
    else:
        f += VALID[b % len(VALID)]
    return bytes(f)


# one flat tuple strategy: hypothesis' per-draw overhead dominates these cheap decodes
mutated = st.tuples(st.sampled_from(VALID), st.sampled_from(OPS), st.integers(0, 2**16),
                    st.integers(0, 2**24), st.binary(max_size=20)).map(_mutate)


@settings(FAST, max_examples=N_CASES["mutated"])
@given(mutated)
def test_mutated_valid_frames(frame):
    _check(RX, frame)
    _check(RX_SIGNED, frame)


floats = st.floats(allow_nan=True, allow_infinity=True, width=32)


@settings(FAST, max_examples=N_CASES["values"])
@given(st.tuples(*[floats] * 10))
def test_nan_inf_and_out_of_range_fields(v):
    imu, q = v[:6], v[6:]
    tx = Codec(validate=False)
    f1 = tx.pack("HIL_SENSOR", xacc=imu[0], yacc=imu[1], zacc=imu[2], xgyro=imu[3], ygyro=imu[4], zgyro=imu[5])
    f2 = tx.pack("GEOL1_THRUST_SETPOINT", q_d=q, F=imu[:3], Omega_d=imu[3:])
    for f in (f1, f2):
        _check(RX, f)
    m = RX.decode(f1)
    if m is not None:
        assert all(math.isfinite(v) for v in (m.xacc, m.yacc, m.zacc, m.xgyro, m.ygyro, m.zgyro))
        assert abs(m.xgyro) <= 100 and abs(m.xacc) <= 1e3


def test_case_count_is_at_least_10000():
    # decoder-only cases (each decodes with an unsigned and a signing codec): the settings the
    # fuzz tests above really run with, read off them, not the constants they were built from
    ran = sum(t._hypothesis_internal_use_settings.max_examples  # (hypothesis keeps them on the test)
              for t in (test_random_bytes, test_mutated_valid_frames, test_nan_inf_and_out_of_range_fields))
    assert ran >= 10_000


# ---- the subscriber path through a live Zenoh session -------------------------------------
_live = {}


def _live_pair():
    if not _live:
        from proto_util import free_port, wait_for

        from geol1.protocols.bus import Node
        from geol1.protocols.zenoh_bus import ZenohBus, zenoh_config

        port = free_port()
        a = ZenohBus("fuzz", "tx", zenoh_config(listen=[f"tcp/127.0.0.1:{port}"]))
        b = ZenohBus("fuzz", "rx", zenoh_config(listen=[], connect=[f"tcp/127.0.0.1:{port}"]))
        sub = Node(b).subscribe("HIL_SENSOR", "tx", latest=False)
        b.watch_alive()
        assert wait_for(lambda: "geol1/fuzz/tx/alive" in b.alive(), 10.0)
        # the route is up when a good frame gets through
        good = VALID[1]

        def through() -> bool:
            a.publish("geol1/fuzz/tx/HIL_SENSOR", good)
            return sub.poll() is not None

        assert wait_for(through, 10.0, 0.02)
        _live.update(a=a, b=b, sub=sub)
    return _live


@settings(FAST, max_examples=N_CASES["live"])
@given(st.one_of(st.binary(max_size=200), mutated))
def test_live_zenoh_subscriber_counts_and_survives(frame):
    from proto_util import wait_for

    live = _live_pair()
    sub, a = live["sub"], live["a"]
    st_ = sub.stats
    n0 = st_.delivered + _reasons(st_)
    a.publish("geol1/fuzz/tx/HIL_SENSOR", frame)
    got = []

    def arrived() -> bool:
        m = sub.poll()
        if m is not None:
            got.append(m)
        return st_.delivered + _reasons(st_) > n0

    assert wait_for(arrived, 5.0, 0.001)
    for m in got:
        assert check_values(m) is None


def _reasons(s) -> int:
    return sum(getattr(s, r) for r in TOTAL_REASONS)


def teardown_module(_):
    for k in ("b", "a"):
        if k in _live:
            _live[k].close()
    _live.clear()


def test_struct_sanity():  # the fuzz inputs above really are MAVLink 2 frames when unmutated
    for f in VALID:
        assert f[0] == 0xFD and len(f) == 12 + f[1] and frame_intact(f)  # (the CRC too)
        assert RX.decode(f) is not None
