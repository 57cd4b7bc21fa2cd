"""MCAP logging: channels per key with JSON schemas, foxglove poses that validate against
foxglove-sdk's schemas, a SIGKILLed writer recovered by `geol1 log recover`, the reader, the CLI."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys

import numpy as np
import pytest
from mcap.reader import make_reader

from geol1.protocols.bus import InProcNetwork, Node, SimClock
from geol1.protocols.codec import Codec, json_schema
from geol1.protocols.mcap_log import McapLogger, _pb_class, foxglove_schema, is_indexed, read_log, recover
from geol1.so3 import R_to_quat, euler_zyx_to_R
from geol1.tools.cli import main as geol1_main


def _flight(path, n=200):
    """A small in-process 'flight': plant truth + onboard telemetry + a bad frame, all logged."""
    net = InProcNetwork(SimClock())
    plant, onboard = Node(net.bus("quad0", "plant"), Codec(1, 25)), Node(net.bus("quad0", "onboard"), Codec(1, 1))
    log = McapLogger(path, timer=False)
    log.attach(net.bus("quad0", "logger"))
    for i in range(n):
        t = i * 1e-2
        net.clock.set(t)
        R = euler_zyx_to_R(0.1 * np.sin(t), 0.2, 0.3 * t)
        q = R_to_quat(R)
        plant.send("LOCAL_POSITION_NED", time_boot_ms=i * 10, x=np.cos(t), y=np.sin(t), z=-1.5)
        plant.send("HIL_STATE_QUATERNION", time_usec=int(t * 1e6), attitude_quaternion=q.tolist())
        onboard.send("GEOL1_L1_TELEMETRY", time_usec=int(t * 1e6), q_hat=q.tolist(), q_d=[1, 0, 0, 0],
                     theta_hat=[0.95, 0.25, -0.5], Psi=0.01 * i)
    plant.bus.publish("geol1/quad0/plant/HIL_SENSOR", b"\xfd\x01garbage")
    log.close()
    return n


def test_channels_per_key_with_json_schemas_and_times(tmp_path):
    p = tmp_path / "f.mcap"
    n = _flight(p)
    with open(p, "rb") as fh:
        r = make_reader(fh)
        summ = r.get_summary()
        topics = {c.topic: c for c in summ.channels.values()}
        assert "geol1/quad0/onboard/GEOL1_L1_TELEMETRY" in topics
        ch = topics["geol1/quad0/onboard/GEOL1_L1_TELEMETRY"]
        sch = summ.schemas[ch.schema_id]
        assert ch.message_encoding == "json" and sch.encoding == "jsonschema"
        assert sch.name == "mavlink.GEOL1_L1_TELEMETRY"
        assert json.loads(sch.data) == json_schema("GEOL1_L1_TELEMETRY")
        counts = summ.statistics.channel_message_counts
        assert counts[ch.id] == n
        schema = json_schema("GEOL1_L1_TELEMETRY")
        k = 0
        for _, c, m in r.iter_messages(topics=[ch.topic]):
            d = json.loads(m.data)
            _validate(d, schema)
            assert abs(m.publish_time - k * 10_000_000) <= 1  # the publisher's (sim) time, ns
            k += 1
        bad = topics["geol1/quad0/plant/HIL_SENSOR"]
        assert summ.schemas[bad.schema_id].name == "geol1.bad_frame"


def _ok(v, p) -> bool:
    t = p["type"]
    ts = t if isinstance(t, list) else [t]
    if "array" in ts:
        return (isinstance(v, list) and p["minItems"] <= len(v) <= p["maxItems"]
                and all(_ok(x, p["items"]) for x in v))
    return any({"number": isinstance(v, (int, float)) and not isinstance(v, bool),
                "integer": isinstance(v, int) and not isinstance(v, bool),
                "string": isinstance(v, str), "null": v is None}[x] for x in ts)


def _validate(d: dict, schema: dict) -> None:
    """The subset of JSON Schema our generated schemas use: types, array lengths, required."""
    assert schema["type"] == "object"
    for f in schema["required"]:
        assert f in d, f
    for f, p in schema["properties"].items():
        assert _ok(d[f], p), (f, d[f], p)


def test_every_json_record_validates_against_its_channel_schema(tmp_path):
    p = tmp_path / "f.mcap"
    _flight(p)
    n = 0
    with open(p, "rb") as fh:
        for s, ch, m in make_reader(fh).iter_messages():
            if ch.message_encoding == "json" and s.name.startswith("mavlink."):
                _validate(json.loads(m.data), json.loads(s.data))
                n += 1
    assert n == 3 * 200


def test_foxglove_pose_channels_validate_against_foxglove_sdk_schemas(tmp_path):
    p = tmp_path / "f.mcap"
    n = _flight(p)
    with open(p, "rb") as fh:
        r = make_reader(fh)
        summ = r.get_summary()
        by_topic = {c.topic: c for c in summ.channels.values()}
        for topic, kind in [("/tf", "FrameTransform"), ("/pose/quad0/true", "PoseInFrame"),
                            ("/pose/quad0/reference", "PoseInFrame"), ("/pose/quad0/desired", "PoseInFrame")]:
            ch = by_topic[topic]
            s = summ.schemas[ch.schema_id]
            name, enc, data = foxglove_schema(kind)
            assert (s.name, s.encoding, bytes(s.data)) == (name, enc, data)  # the package's schema, verbatim
            assert ch.message_encoding == "protobuf"
        cls = {k: _pb_class(f"foxglove.{k}") for k in ("FrameTransform", "PoseInFrame")}
        seen = {"true": 0, "reference": 0, "desired": 0}
        for s, ch, m in r.iter_messages():
            if ch.topic == "/tf":
                msg = cls["FrameTransform"]()
                msg.ParseFromString(m.data)
                assert msg.parent_frame_id in ("ned", "world")
            elif ch.topic.startswith("/pose/"):
                msg = cls["PoseInFrame"]()
                msg.ParseFromString(m.data)
                assert msg.frame_id == "ned"
                q = msg.pose.orientation
                assert abs(q.x**2 + q.y**2 + q.z**2 + q.w**2 - 1.0) < 1e-9
                # the message re-serialises to the same bytes: nothing unknown in it
                assert msg.SerializeToString() == m.data
                seen[ch.topic.rsplit("/", 1)[-1]] += 1
        assert seen == {"true": n, "reference": n, "desired": n}


def test_read_log_gives_per_topic_arrays(tmp_path):
    p = tmp_path / "f.mcap"
    n = _flight(p)
    log = read_log(p)
    assert log.indexed
    tel = log.find("onboard/GEOL1_L1_TELEMETRY")
    assert len(tel) == n and tel["theta_hat"].shape == (n, 3)
    np.testing.assert_allclose(tel["Psi"], 0.01 * np.arange(n), rtol=1e-6)
    np.testing.assert_allclose(tel.t_pub, np.arange(n) * 1e-2, atol=1e-9)
    true = log["/pose/quad0/true"]
    assert true["q"].shape == (n, 4) and true["x"].shape == (n, 3)
    np.testing.assert_allclose(true["x"][:, 2], -1.5)


WRITER = r"""
import sys, time
from geol1.protocols.codec import Codec
from geol1.protocols.mcap_log import McapLogger
log = McapLogger(sys.argv[1], flush_interval_s=0.2)
c = Codec()
t0 = time.monotonic()
i = 0
while True:
    log.record("geol1/quad0/plant/HIL_SENSOR", c.pack("HIL_SENSOR", time_usec=i, xacc=1.0), time.time_ns())
    if i % 50 == 0:
        print(f"{time.monotonic() - t0:.4f} {i}", flush=True)
    i += 1
    time.sleep(0.001)
"""


def test_sigkilled_writer_is_recovered_with_flushed_messages_intact(tmp_path):
    src, out = tmp_path / "killed.mcap", tmp_path / "recovered.mcap"
    p = subprocess.Popen([sys.executable, "-c", WRITER, str(src)], stdout=subprocess.PIPE, text=True)
    progress = []
    try:
        while True:
            line = p.stdout.readline()
            t, i = line.split()
            progress.append((float(t), int(i)))
            if float(t) > 2.0:
                break
    finally:
        os.kill(p.pid, signal.SIGKILL)
        p.wait()
    assert not is_indexed(src)  # no summary: mcap's seeking reader cannot open it
    with pytest.raises(Exception):
        with open(src, "rb") as fh:
            list(make_reader(fh).iter_messages())
    assert geol1_main(["log", "recover", str(src), "-o", str(out)]) == 0
    with open(out, "rb") as fh:
        r = make_reader(fh)
        assert r.get_summary() is not None
        seqs = [json.loads(m.data)["time_usec"] for _, _, m in r.iter_messages()]
    assert seqs == list(range(len(seqs)))  # intact and in order
    t_last = progress[-1][0]
    must_have = max(i for t, i in progress if t <= t_last - 1.0)  # everything older than 1 s
    assert len(seqs) > must_have
    # the reader helper reads the truncated original linearly (NonSeekingReader) just as well
    raw = read_log(src)
    assert not raw.indexed and len(raw["geol1/quad0/plant/HIL_SENSOR"]) == len(seqs)


def test_log_cli_info_and_export(tmp_path, capsys):
    p = tmp_path / "f.mcap"
    n = _flight(p)
    assert geol1_main(["log", "info", str(p), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    rows = {r["topic"]: r for r in info["topics"]}
    assert info["indexed"] and rows["geol1/quad0/plant/HIL_STATE_QUATERNION"]["count"] == n
    assert rows["geol1/quad0/plant/HIL_STATE_QUATERNION"]["rate_hz"] == pytest.approx(100.0, rel=1e-3)
    csv_path = tmp_path / "tel.csv"
    assert geol1_main(["log", "export", str(p), "--topic", "onboard/GEOL1_L1_TELEMETRY", "--csv",
                       "-o", str(csv_path)]) == 0
    lines = csv_path.read_text().splitlines()
    assert len(lines) == n + 1 and "theta_hat[2]" in lines[0].split(",")
    # a --topic that matches nothing is an error even when another one matches (nothing written)
    assert geol1_main(["log", "export", str(p), "--topic", "onboard/GEOL1_L1_TELEMETRY", "--topic", "nope",
                       "--csv", "-o", str(tmp_path / "none")]) == 1
    assert "['nope']" in capsys.readouterr().err and not (tmp_path / "none").exists()
    assert geol1_main(["log", "info", str(p)]) == 0
    assert "GEOL1_L1_TELEMETRY" in capsys.readouterr().out


def test_log_info_reports_gaps(tmp_path, capsys):
    p = tmp_path / "g.mcap"
    log = McapLogger(p, timer=False, poses=False)
    c = Codec()
    t = 0
    for i in range(300):
        t += 10_000_000 if i != 150 else 500_000_000  # one 0.5 s gap in a 100 Hz stream
        log.record("geol1/q/plant/HEARTBEAT", c.pack("HEARTBEAT"), t, t)
    log.close()
    assert geol1_main(["log", "info", str(p), "--json"]) == 0
    row = json.loads(capsys.readouterr().out)["topics"][0]
    assert len(row["gaps"]) == 1 and row["gaps"][0][1] == pytest.approx(0.5)


def test_log_info_rate_of_bursty_arrivals_is_the_mean_rate(tmp_path, capsys):
    """A real-time log stamps arrival at the logger, which comes in bursts: a 1 kHz stream arriving
    20 frames at a time (20 us apart, every 20 ms) is ~1000 Hz, not 1 / median interval (50 kHz);
    gaps are counted in mean periods (a burst's 20 ms hole is ~20 of them, a 0.5 s outage ~500)."""
    p = tmp_path / "b.mcap"
    log = McapLogger(p, timer=False, poses=False)
    c = Codec()
    for burst in range(100):
        for j in range(20):
            t = burst * 20_000_000 + j * 20_000 + (500_000_000 if burst >= 50 else 0)  # outage after 1 s
            log.record("geol1/q/plant/HIL_SENSOR", c.pack("HIL_SENSOR", time_usec=burst * 20 + j), t, t)
    log.close()
    assert geol1_main(["log", "info", str(p), "--json", "--gap-factor", "100"]) == 0
    row = json.loads(capsys.readouterr().out)["topics"][0]
    span = 99 * 0.020 + 19 * 20e-6 + 0.5
    assert row["count"] == 2000 and row["rate_hz"] == pytest.approx(1999 / span, rel=1e-6)
    assert len(row["gaps"]) == 1 and row["gaps"][0][1] == pytest.approx(0.5 + 0.020 - 19 * 20e-6)


def test_many_records_across_chunks_round_trip(tmp_path):
    # throughput is measured by `geol1 bench transport`; here: many chunks, nothing lost
    p = tmp_path / "many.mcap"
    log = McapLogger(p, timer=False, chunk_size=4096)
    c = Codec()
    for i in range(5000):
        log.record("geol1/q/plant/HIL_SENSOR", c.pack("HIL_SENSOR", time_usec=i), i, i)
    log.close()
    with open(p, "rb") as fh:
        assert make_reader(fh).get_summary().statistics.chunk_count > 10
    np.testing.assert_array_equal(read_log(p)["geol1/q/plant/HIL_SENSOR"]["time_usec"], np.arange(5000))


def test_merged_process_logs_equal_one_logger_of_every_frame(tmp_path):
    """Per-process logs (each process records what it publishes, no poses), merged, hold the same
    records as one logger that saw every frame, the pose channels derived over the merged stream
    included (`geol1 sil --lockstep` over Zenoh writes its flight.mcap this way)."""
    from geol1.protocols.mcap_log import iter_records, merge

    net = InProcNetwork(SimClock())
    plant, onboard = Node(net.bus("quad0", "plant"), Codec(1, 25)), Node(net.bus("quad0", "onboard"), Codec(1, 1))
    one = McapLogger(tmp_path / "one.mcap", timer=False)
    one.attach(net.bus("quad0", "logger"))
    per = {n: McapLogger(tmp_path / f"{n}.mcap", timer=False, poses=False) for n in ("plant", "onboard")}
    for n, lg in per.items():
        lg.attach(net.bus("quad0", f"logger-{n}"), f"geol1/quad0/{n}/**")
    for i in range(150):
        t = i * 1e-2
        net.clock.set(t)
        q = R_to_quat(euler_zyx_to_R(0.1 * np.sin(t), 0.2, 0.3 * t)).tolist()
        plant.send("LOCAL_POSITION_NED", time_boot_ms=i * 10, x=np.cos(t), y=np.sin(t), z=-1.5)
        plant.send("HIL_STATE_QUATERNION", time_usec=int(t * 1e6), attitude_quaternion=q)
        if i % 3 == 0:
            onboard.send("GEOL1_L1_TELEMETRY", time_usec=int(t * 1e6), q_hat=q, q_d=[1, 0, 0, 0], Psi=0.01 * i)
    for lg in (one, *per.values()):
        lg.close()
    n = merge([tmp_path / "plant.mcap", tmp_path / "onboard.mcap"], tmp_path / "merged.mcap")

    def records(p):
        by_topic: dict = {}
        for r in iter_records(p):
            by_topic.setdefault(r.topic, []).append((r.log_time, r.publish_time, r.schema, r.data))
        return by_topic

    a, b = records(tmp_path / "one.mcap"), records(tmp_path / "merged.mcap")
    assert not any(t.startswith("/pose/") for t in records(tmp_path / "plant.mcap"))
    assert any(t.startswith("/pose/") for t in b) and "/tf" in b
    assert a == b
    assert n == sum(len(v) for k, v in b.items() if k.startswith("geol1/"))
    times = [r.log_time for r in iter_records(tmp_path / "merged.mcap")]
    assert times == sorted(times)


def test_a_bad_frame_first_does_not_type_the_topic(tmp_path):
    """Garbage on a key before its first good frame: the good frames keep their message's schema
    (channel mavlink.<MSG>), the bad one has its own channel, and read_log keeps them apart (a
    garbage frame first once typed the whole topic as bad frames; the SIL metrics then crashed)."""
    p = tmp_path / "f.mcap"
    net = InProcNetwork(SimClock())
    plant = Node(net.bus("quad0", "plant"), Codec(1, 25))
    log = McapLogger(p, timer=False)
    log.attach(net.bus("quad0", "logger"))
    key = "geol1/quad0/plant/LOCAL_POSITION_NED"
    plant.bus.publish(key, b"\xfd\x01garbage")
    for i in range(5):
        net.clock.set(i * 1e-2)
        plant.send("LOCAL_POSITION_NED", time_boot_ms=i * 10, x=1.0, y=2.0, z=-1.5)
    plant.bus.publish(key, b"more garbage")
    log.close()
    with open(p, "rb") as fh:
        summ = make_reader(fh).get_summary()
    kinds = sorted(summ.schemas[c.schema_id].name for c in summ.channels.values() if c.topic == key)
    assert kinds == ["geol1.bad_frame", "mavlink.LOCAL_POSITION_NED"]
    lg = read_log(p)
    assert list(lg[key]["time_boot_ms"]) == [0, 10, 20, 30, 40] and np.all(lg[key]["x"] == 1.0)
    assert len(lg[key + ":bad_frame"]["hex"]) == 2


def test_poses_of_a_real_time_log_sit_on_its_log_time(tmp_path):
    """Real time: frames are logged at their (wall-clock) arrival, stamped with the sender's
    (sim) time; the derived poses must be logged at the frame's log time too (they were logged
    at sim time: a 57-year log), keeping the sim time as their timestamp."""
    p = tmp_path / "f.mcap"
    codec = Codec(1, 25)
    from geol1.protocols import mavlink_geol1 as d

    frame = codec.encode(d.MAVLink_hil_state_quaternion_message(2_000_000, [1.0, 0.0, 0.0, 0.0],
                                                                  0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0))
    log = McapLogger(p, timer=False)
    wall = 1_797_000_000 * 10**9
    log.record("geol1/quad0/plant/HIL_STATE_QUATERNION", frame, wall, 2 * 10**9)
    log.close()
    with open(p, "rb") as fh:
        recs = [(ch.topic, m.log_time, m.publish_time) for _, ch, m in make_reader(fh).iter_messages()]
    poses = [r for r in recs if r[0] == "/pose/quad0/true"]
    assert poses and all(lt == wall and pt == 2 * 10**9 for _, lt, pt in poses)
    assert {lt for _, lt, _ in recs} == {wall}


def test_log_info_lists_a_keys_bad_frames_on_their_own_row(tmp_path, capsys):
    """Bad frames of a key are logged on their own channel (schema geol1.bad_frame): `log info`
    shows them as their own row and counts channels as the file has them (QA: they were merged
    into the good row, labelled with whichever schema came last)."""
    p = tmp_path / "bad.mcap"
    log = McapLogger(p, timer=False, poses=False)
    c = Codec()
    key = "geol1/q/plant/ATT_POS_MOCAP"
    for i in range(50):
        t = (i + 1) * 4_000_000
        log.record(key, c.pack("ATT_POS_MOCAP", time_usec=i, q=[1, 0, 0, 0]), t, t)
        if i % 10 == 0:
            log.record(key, b"\xfd\x01junk", t + 1, t + 1)
    log.close()
    assert geol1_main(["log", "info", str(p), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    rows = {(r["topic"], r["schema"]): r["count"] for r in info["topics"]}
    bad = [s for (k, s) in rows if k == key and s != "mavlink.ATT_POS_MOCAP"]
    assert rows[key, "mavlink.ATT_POS_MOCAP"] == 50 and len(bad) == 1 and rows[key, bad[0]] == 5, rows
    assert info["channels"] == len(rows) == 2 and info["messages"] == 55


def test_a_corrupt_chunk_in_an_indexed_log_is_reported_and_the_rest_recovered(tmp_path, capsys):
    """Bytes overwritten inside an indexed log: mcap's seeking reader failed at once, and the log
    read as empty with exit 0 (QA). Now every other chunk reads, `log info` names the damage and
    exits 1, and `log recover` keeps what reads (test_protocols_mcap_damage.py: the chunk, its
    span and the messages lost)."""
    p = tmp_path / "c.mcap"
    log = McapLogger(p, timer=False, poses=False, chunk_size=4096)
    c = Codec()
    for i in range(3000):
        t = (i + 1) * 1_000_000
        log.record("geol1/q/plant/HIL_SENSOR", c.pack("HIL_SENSOR", time_usec=i, zacc=-9.8), t, t)
    log.close()
    data = bytearray(p.read_bytes())
    mid = len(data) // 2
    data[mid:mid + 8] = b"\xff" * 8
    p.write_bytes(bytes(data))
    assert is_indexed(p)  # the summary is intact: only a chunk is damaged
    assert geol1_main(["log", "info", str(p), "--json"]) == 1
    captured = capsys.readouterr()
    info = json.loads(captured.out)
    assert 2500 < info["messages"] < 3000 and len(info["damage"]) == 1
    assert info["messages_lost"] == 3000 - info["messages"] and info["damage"][0].startswith("chunk ")
    assert "log recover" in captured.err
    n = recover(p, tmp_path / "r.mcap")
    assert n == info["messages"] and is_indexed(tmp_path / "r.mcap")
