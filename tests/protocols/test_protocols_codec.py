"""Codec: signing (signed/unsigned/wrong key/replayed), value checks, and error classification."""

from __future__ import annotations

import math

import pytest

from geol1.protocols.codec import SIGNED_MSGS, Codec, SigningKey, check_values, json_schema, signing_timestamp

KEY = SigningKey(bytes(range(32)))
OTHER = SigningKey(bytes(range(1, 33)))


def _cmd(c: Codec) -> bytes:
    return c.pack("COMMAND_LONG", target_system=1, target_component=1, command=400, param1=1.0)


def test_signed_command_accepted_and_others_rejected_by_reason():
    gcs = Codec(255, 190, key=KEY)
    veh = Codec(1, 1, key=KEY)
    f = _cmd(gcs)
    assert f[2] & 0x01  # signed flag
    m = veh.decode(f)
    assert m is not None and m.command == 400
    assert veh.decode(f) is None and veh.stats.replayed == 1  # same timestamp again: replay
    assert veh.decode(_cmd(Codec(255, 190))) is None and veh.stats.unsigned == 1
    assert veh.decode(_cmd(Codec(255, 190, key=OTHER))) is None and veh.stats.bad_signature == 1
    assert veh.stats.rejected == 3
    assert veh.decode(_cmd(gcs)) is not None  # a fresh signed frame still gets through


def test_replay_of_old_timestamp_on_a_new_stream_rejected():
    old = Codec(42, 1, key=KEY)
    old._mav.signing.timestamp = signing_timestamp() - 120 * 100_000  # two minutes ago
    veh = Codec(1, 1, key=KEY)
    assert veh.decode(_cmd(old)) is None
    assert veh.stats.replayed == 1


def test_forged_future_timestamp_does_not_lock_out_the_real_sender():
    # pymavlink records a stream's timestamp before checking the signature; the codec undoes that
    gcs = Codec(255, 190, key=KEY)
    forged = bytearray(_cmd(gcs))
    forged[-12:-6] = (2**47).to_bytes(6, "little")  # far-future timestamp, signature now wrong
    veh = Codec(1, 1, key=KEY)
    assert veh.decode(bytes(forged)) is None and veh.stats.bad_signature == 1
    assert veh.decode(_cmd(gcs)) is not None


def test_unsigned_telemetry_allowed_but_wrongly_signed_telemetry_rejected():
    veh = Codec(1, 1, key=KEY)
    assert veh.decode(Codec(2, 1).pack("HEARTBEAT", type=2)) is not None
    bad = Codec(2, 1, key=OTHER, signed_msgs=frozenset({"HEARTBEAT"}))
    assert veh.decode(bad.pack("HEARTBEAT", type=2)) is None and veh.stats.bad_signature == 1


def test_setpoints_are_signed_and_telemetry_is_not():
    c = Codec(key=KEY)
    assert "GEOL1_THRUST_SETPOINT" in SIGNED_MSGS and "SET_ATTITUDE_TARGET" in SIGNED_MSGS
    sp = c.pack("GEOL1_THRUST_SETPOINT", q_d=[1, 0, 0, 0], F=[0, 0, -11.0])
    tel = c.pack("HEARTBEAT")
    assert sp[2] & 1 and not tel[2] & 1


def test_key_never_in_repr_or_errors():
    secret_hex = KEY.secret.hex()
    c = Codec(key=KEY)
    assert secret_hex not in repr(KEY) and secret_hex not in repr(c)
    assert "secret" not in repr(KEY).replace("<secret hidden>", "")
    c.decode(_cmd(Codec(key=OTHER)))
    assert secret_hex not in c.stats.last_error and KEY.secret.decode("latin-1") not in c.stats.last_error


def test_key_file_formats(tmp_path):
    p = tmp_path / "k.hex"
    p.write_text(KEY.secret.hex() + "\n")
    assert SigningKey.from_file(p).secret == KEY.secret
    p.write_text("correct horse battery staple\n")
    assert len(SigningKey.from_file(p).secret) == 32
    with pytest.raises(ValueError, match="32 bytes"):
        SigningKey(b"short")


@pytest.mark.parametrize("name,fields,why", [
    ("HIL_SENSOR", {"xacc": math.nan}, "non-finite"),
    ("HIL_SENSOR", {"zgyro": math.inf}, "non-finite"),
    ("HIL_SENSOR", {"xgyro": 1e6}, "outside"),
    ("HIL_ACTUATOR_CONTROLS", {"controls": [1.5] + [0.0] * 15}, "outside"),
    ("GEOL1_THRUST_SETPOINT", {"q_d": [0, 0, 0, 0]}, "quaternion"),
    ("GEOL1_THRUST_SETPOINT", {"q_d": [1.15, 0, 0, 0]}, "quaternion"),  # (bound 1 +- 0.1)
    ("GEOL1_THRUST_SETPOINT", {"q_d": [1, 0, 0, 0], "F": [0, 0, -5e3]}, "outside"),
    ("ATTITUDE_QUATERNION", {"q1": 2.0}, "quaternion"),
    ("ATTITUDE_QUATERNION", {"q1": 1.15}, "quaternion"),  # the bound is 1 +- 0.1, not a loose one
    ("ATTITUDE_QUATERNION", {"q1": 0.85}, "quaternion"),
    ("GEOL1_L1_TELEMETRY", {"q_hat": [1, 0, 0, 0], "q_d": [1, 0, 0, 0], "theta_hat": [math.nan, 0, 0]}, "non-finite"),
])
def test_bad_values_are_counted_invalid_not_raised(name, fields, why):
    rx = Codec()
    assert rx.decode(Codec().pack(name, **fields)) is None
    assert rx.stats.invalid == 1 and why in rx.stats.last_error


def test_nan_command_params_are_allowed():
    # MAVLink uses NaN for "unused" COMMAND_LONG params
    m = Codec().decode(Codec().pack("COMMAND_LONG", command=400, param1=1.0, param3=math.nan))
    assert m is not None and check_values(m) is None


def test_classification_of_framing_errors():
    rx = Codec()
    good = Codec().pack("HEARTBEAT", type=2)
    assert rx.decode(good[:-1]) is None and rx.stats.malformed == 1  # truncated
    bad = bytearray(good)
    bad[-1] ^= 0xFF
    assert rx.decode(bytes(bad)) is None and rx.stats.bad_crc == 1
    unk = bytearray(good)
    unk[7:10] = (9_999_999).to_bytes(3, "little")
    assert rx.decode(bytes(unk)) is None and rx.stats.unknown_id == 1
    v1 = bytes([0xFE, 9, 0, 1, 1, 0]) + bytes(11)
    assert rx.decode(v1) is None and rx.stats.malformed == 2  # MAVLink 1 is not accepted
    assert rx.decode(b"") is None and rx.decode(None) is None  # type: ignore[arg-type]


def test_wrong_dialect_frame_is_rejected():
    # ardupilotmega's RPM (id 226) is not in geol1; a geol1 id carrying another message's payload
    # and CRC extra fails the CRC
    from pymavlink.dialects.v20 import ardupilotmega as apm

    f = apm.MAVLink_rpm_message(1.0, 2.0).pack(apm.MAVLink(None, 1, 1))
    rx = Codec()
    assert rx.decode(bytes(f)) is None and rx.stats.unknown_id == 1
    hb = bytearray(Codec().pack("HEARTBEAT", type=2, autopilot=3, custom_mode=7))
    hb[7:10] = (53100).to_bytes(3, "little")  # claims to be our setpoint: CRC extra differs
    assert rx.decode(bytes(hb)) is None and rx.stats.bad_crc + rx.stats.malformed == 1


def test_json_schema_describes_fields():
    s = json_schema("GEOL1_THRUST_SETPOINT")
    assert s["properties"]["F"]["maxItems"] == 3 and s["properties"]["seq"]["type"] == "integer"
    assert s["properties"]["F"]["description"] == "units: N"


def test_decode_values_refuses_a_good_frame_of_another_message_with_the_same_crc_extra():
    """A key carries one message: a good frame of another one is `invalid` and gives None, even
    when the two messages share their CRC extra byte, so the CRC cannot tell them apart (QA: the
    fast path's id check could be dropped and an ALTITUDE frame read as actuator values)."""
    from geol1.protocols.codec import MSG_CLASSES

    cls = MSG_CLASSES["HIL_ACTUATOR_CONTROLS"]
    twins = [c for c in MSG_CLASSES.values() if c is not cls and c.crc_extra == cls.crc_extra]
    assert twins, "no message shares HIL_ACTUATOR_CONTROLS's CRC extra in this dialect"
    c = Codec()
    for other in twins:
        frame = Codec(validate=False).pack(other.msgname)  # (all fields zero)
        before = c.stats.invalid
        assert c.decode_values(frame, cls) is None and c.stats.invalid == before + 1, other.msgname
