"""GCS bridge in relay mode (what `geol1 sil --gcs` runs), with a real pymavlink `mavutil` UDP
client on loopback: the onboard decides every command and its COMMAND_ACK reaches the GCS; the
bridge's own answers (not running yet, no ack in time); one coherent stream per sender
(re-sequenced, start-up heartbeats throttled); a bad target is an error at start, send errors and
junk are counted and said once."""

from __future__ import annotations

import itertools
import os
import socket
import threading
import time

import pytest

os.environ.setdefault("MAVLINK20", "1")  # mavutil speaks MAVLink 2 (set before importing it)
from pymavlink import mavutil  # noqa: E402

from geol1.onboard.node import command_name  # noqa: E402
from geol1.protocols.bus import InProcNetwork, Node, SimClock  # noqa: E402
from geol1.protocols.codec import Codec, SigningKey, signing_timestamp  # noqa: E402
from geol1.protocols.gcs import GcsBridge, check_target, reframe, summary_line  # noqa: E402
from proto_util import free_port, wait_for  # noqa: E402

R = mavutil.mavlink
ONBOARD_HB = {"type": 2, "base_mode": 128, "custom_mode": 77, "system_status": 4, "mavlink_version": 3}


def _client(port):
    return mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255, source_component=190)


class Rig:
    """A pymavlink GCS, an in-process bus with an onboard (1, 1) and a plant (1, 200), and the
    bridge as the bus process ``gcs``."""

    def __init__(self, **kw) -> None:
        self.port = free_port()
        self.gcs = _client(self.port)
        self.net = InProcNetwork(SimClock())
        self.onboard = Node(self.net.bus("quad0", "onboard"), Codec(1, 1))
        self.plant = Node(self.net.bus("quad0", "plant"), Codec(1, 200))
        self.cmds = self.onboard.subscribe("COMMAND_LONG", "gcs", latest=False)
        self.bridge = GcsBridge(f"udp:127.0.0.1:{self.port}", **kw)
        self.bridge.attach(self.net.bus("quad0", "gcs"))
        self.bridge.start()

    def take_commands(self, n: int = 1, timeout: float = 10.0) -> list:
        got: list = []
        t0 = time.monotonic()
        while len(got) < n and time.monotonic() - t0 < timeout:  # the onboard process's loop
            got += self.cmds.drain()
            time.sleep(0.005)
        return got

    def close(self) -> None:
        self.bridge.close()
        self.gcs.close()


@pytest.fixture
def rig():
    made = []

    def make(**kw):
        made.append(Rig(**kw))
        return made[-1]

    yield make
    for r in made:
        r.close()


def test_before_the_onboards_loop_runs_a_command_is_temporarily_rejected_and_not_relayed(rig):
    r = rig()
    bus = r.onboard.bus  # a start-up heartbeat: published at a negative time (before the run)
    bus.publish(bus.key("HEARTBEAT"), r.onboard.codec.pack("HEARTBEAT", **ONBOARD_HB), -1.0)
    assert r.gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=10) is not None
    r.gcs.mav.command_long_send(1, 1, R.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    ack = r.gcs.recv_match(type="COMMAND_ACK", blocking=True, timeout=10)
    assert ack.result == R.MAV_RESULT_TEMPORARILY_REJECTED and (ack.target_system, ack.target_component) == (255, 190)
    assert (ack.get_srcSystem(), ack.get_srcComponent()) == (1, 1)  # as the vehicle: a GCS matches it
    assert "retry" in r.gcs.recv_match(type="STATUSTEXT", blocking=True, timeout=10).text
    assert r.cmds.drain() == [] and r.bridge.relayed == 0  # it cannot arm later, at the first tick
    assert r.bridge.summary()["command_results"] == {"TEMPORARILY_REJECTED": 1}


def test_the_onboard_decides_and_its_ack_is_the_only_answer(rig):
    r = rig()
    r.onboard.send("HEARTBEAT", t_pub=0.0, **ONBOARD_HB)  # the onboard's loop runs
    assert r.gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=10) is not None
    # an ack of the ground's own command (no GCS command pending): not the GCS's business
    r.onboard.send("COMMAND_ACK", command=400, result=0)
    results = {"arm": R.MAV_RESULT_DENIED, "land": R.MAV_RESULT_ACCEPTED, "kill": R.MAV_RESULT_ACCEPTED}
    sent = [(R.MAV_CMD_COMPONENT_ARM_DISARM, 1, 0), (R.MAV_CMD_NAV_LAND, 0, 0), (R.MAV_CMD_NAV_TAKEOFF, 0, 0),
            (R.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196)]
    for cmd, p1, p2 in sent:
        r.gcs.mav.command_long_send(1, 1, cmd, 0, p1, p2, 0, 0, 0, 0, 0)
        (m,) = r.take_commands()
        assert (m.command, m.param1, m.param2, m.get_srcSystem()) == (cmd, p1, p2, 255)  # unchanged
        # nothing from the bridge while the onboard decides (no IN_PROGRESS, no ACCEPTED of its own)
        assert r.gcs.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.3) is None
        name = command_name(m)
        r.onboard.send("COMMAND_ACK", command=m.command,
                       result=R.MAV_RESULT_UNSUPPORTED if name is None else results[name])
        ack = r.gcs.recv_match(type="COMMAND_ACK", blocking=True, timeout=10)
        assert ack.command == cmd and (ack.get_srcSystem(), ack.get_srcComponent()) == (1, 1)
        assert ack.result == (R.MAV_RESULT_UNSUPPORTED if name is None else results[name])
    s = r.bridge.summary()
    assert s["relayed"] == 4 and s["acks_relayed"] == 4 and s["acks_unmatched"] == 1
    assert s["command_results"] == {"ACCEPTED": 2, "DENIED": 1, "UNSUPPORTED": 1}
    assert s["acks_timed_out"] == 0 and s["send_errors"] == 0


def test_no_ack_from_the_onboard_is_answered_failed_and_a_late_ack_is_not_forwarded(rig):
    r = rig(ack_timeout_s=0.3)
    r.onboard.send("HEARTBEAT", t_pub=0.0, **ONBOARD_HB)
    assert r.gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=10) is not None  # (udpin: its peer)
    r.gcs.mav.command_long_send(1, 1, R.MAV_CMD_NAV_LAND, 0, 0, 0, 0, 0, 0, 0, 0)
    assert len(r.take_commands()) == 1
    t0 = time.monotonic()
    ack = r.gcs.recv_match(type="COMMAND_ACK", blocking=True, timeout=10)
    assert ack.command == R.MAV_CMD_NAV_LAND and ack.result == R.MAV_RESULT_FAILED
    assert 0.2 < time.monotonic() - t0 < 5.0
    assert "no ack" in r.gcs.recv_match(type="STATUSTEXT", blocking=True, timeout=10).text
    r.onboard.send("COMMAND_ACK", command=R.MAV_CMD_NAV_LAND, result=0)  # too late
    assert r.gcs.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.5) is None
    s = r.bridge.summary()
    assert s["acks_timed_out"] == 1 and s["acks_unmatched"] == 1 and s["command_results"] == {"FAILED": 1}


def test_the_gcs_sees_one_heartbeat_stream_and_consecutive_sequence_per_sender(rig):
    r = rig()
    ob, pl = r.onboard, r.plant

    def onboard_start_up():  # 50 Hz start-up heartbeats (negative time), then telemetry
        for _ in range(40):
            ob.bus.publish(ob.bus.key("HEARTBEAT"), ob.codec.pack("HEARTBEAT", **ONBOARD_HB), -1.0)
            ob.send("GEOL1_L1_TELEMETRY", q_hat=[1, 0, 0, 0], q_d=[1, 0, 0, 0])  # not forwarded: a gap
            ob.send("ATTITUDE_QUATERNION", q1=1.0)
            time.sleep(0.005)

    def plant_ticks():  # the plant's 1 kHz HIL_SENSOR is not forwarded: gaps in its bus sequence
        for k in range(200):
            pl.send("HIL_SENSOR", time_usec=k)
            pl.send("HIL_SENSOR", time_usec=k)
            pl.send("LOCAL_POSITION_NED", time_boot_ms=k, x=float(k))

    th = [threading.Thread(target=onboard_start_up), threading.Thread(target=plant_ticks)]
    for t in th:
        t.start()
    for t in th:
        t.join()
    n_expected = r.bridge.sent
    seqs: dict = {}
    hbs = []
    while (m := r.gcs.recv_match(blocking=True, timeout=1.0)) is not None:
        k = (m.get_srcSystem(), m.get_srcComponent())
        seqs.setdefault(k, []).append(m.get_seq())
        if m.get_type() == "HEARTBEAT":
            hbs.append((k, m.custom_mode))
    assert sum(len(v) for v in seqs.values()) == n_expected  # every frame parsed (CRCs good)
    assert set(seqs) == {(1, 1), (1, 200)}
    for k, s in seqs.items():
        assert all((b - a) % 256 == 1 for a, b in itertools.pairwise(s)), k
        assert s[0] == 0
    assert len(seqs[(1, 200)]) == 200
    # the onboard's heartbeats only (the bridge sends none of its own), the 50 Hz start-up flood
    # cut to ~1 per HB_MIN_INTERVAL_S (40 of them over >= 0.2 s)
    assert hbs and all(h == ((1, 1), 77) for h in hbs) and len(hbs) <= 2
    assert r.bridge.heartbeats_dropped == 40 - len(hbs)


def test_loop_heartbeats_pass_unthrottled_and_a_changed_one_at_once(rig):
    r = rig()
    for i in range(3):
        r.onboard.send("HEARTBEAT", t_pub=float(i), **ONBOARD_HB)  # the loop's own (lockstep: fast)
    r.onboard.bus.publish(r.onboard.bus.key("HEARTBEAT"),
                          r.onboard.codec.pack("HEARTBEAT", **{**ONBOARD_HB, "base_mode": 0}), -1.0)
    got = [r.gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=10) for _ in range(4)]
    assert [h.base_mode for h in got] == [128, 128, 128, 0]


def test_reframe_resequences_and_signs():
    key = SigningKey(bytes(range(32)), link_id=3)
    ts = signing_timestamp()
    f = Codec(255, 190, key=key).pack("COMMAND_LONG", target_system=1, command=400, param1=1.0)
    g = reframe(f, 77, (key.secret, 3, ts + 10))
    assert g is not None and g[4] == 77 and g[:4] == f[:4] and g[5:-15] == f[5:-15]  # header, payload
    assert g[-13] == 3 and int.from_bytes(g[-12:-6], "little") == ts + 10
    m = Codec(1, 1, key=key).decode(g)  # CRC and signature verify with the shared key
    assert m is not None and m.get_seq() == 77 and m.command == 400
    assert reframe(f, 77) is None  # signed, no key: its signature covers the old sequence
    bad = Codec(1, 1, key=key)
    assert bad.decode(reframe(f, 78, (bytes(32), 3, ts + 11))) is None and bad.stats.bad_signature == 1
    u = Codec(1, 200).pack("LOCAL_POSITION_NED", x=1.5)
    m = Codec(1, 1).decode(reframe(u, 200))
    assert m.get_seq() == 200 and m.x == 1.5
    m = Codec(1, 1, key=key).decode(reframe(u, 5, (key.secret, 3, ts + 12)))  # unsigned -> signed
    assert m is not None and m.get_seq() == 5 and m.x == 1.5 and m.get_signed()
    assert reframe(b"\xfd\x05\x00junk", 1) is None


def test_with_a_key_every_frame_reaches_a_signing_gcs(rig):
    """pymavlink with signing set up drops unsigned frames: the bridge signs the bus's telemetry
    and the onboard's ack, and relays the GCS's signed command with its own signature."""
    key = SigningKey(bytes(range(32)))
    r = rig(key=key)
    r.gcs.setup_signing(key.secret, sign_outgoing=True)
    r.onboard.send("HEARTBEAT", t_pub=0.0, **ONBOARD_HB)  # unsigned on the bus
    r.plant.send("LOCAL_POSITION_NED", x=2.5)
    hb = r.gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=10)
    assert hb is not None and hb.get_signed() and hb.custom_mode == 77
    p = r.gcs.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=10)
    assert p is not None and p.get_signed() and p.x == 2.5
    r.gcs.mav.command_long_send(1, 1, R.MAV_CMD_NAV_LAND, 0, 0, 0, 0, 0, 0, 0, 0)
    (m,) = r.take_commands()
    assert m.get_header().incompat_flags & 1  # the GCS's own signed frame, for the onboard to check
    r.onboard.send("COMMAND_ACK", command=R.MAV_CMD_NAV_LAND, result=0)
    ack = r.gcs.recv_match(type="COMMAND_ACK", blocking=True, timeout=10)
    assert ack is not None and ack.get_signed() and ack.result == R.MAV_RESULT_ACCEPTED


def test_a_bad_target_is_an_error_at_start():
    with pytest.raises(ValueError, match="--gcs .*cannot resolve host 'nosuchhost.invalid'"):
        check_target("udp:nosuchhost.invalid:14550")
    with pytest.raises(ValueError, match="cannot resolve"):
        GcsBridge("udp:nosuchhost.invalid:14550")
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as busy:
        busy.bind(("127.0.0.1", 0))
        port = busy.getsockname()[1]
        with pytest.raises(ValueError, match=f"--gcs udpin:127.0.0.1:{port}: cannot listen"):
            check_target(f"udpin:127.0.0.1:{port}")
    assert check_target("udp:localhost:14550") == ("out", "127.0.0.1", 14550)


def test_send_errors_are_counted_and_said_once(capsys):
    # a broadcast address without SO_BROADCAST: every sendto fails (EACCES), a real socket error
    b = GcsBridge("udp:255.255.255.255:14550")
    try:
        for _ in range(3):
            b.send_heartbeat()
        s = b.summary()
        assert s["send_errors"] == 3 and s["sent"] == 0 and "PermissionError" in s["last_send_error"]
        err = capsys.readouterr().err
        assert err.count("gcs: cannot send to 255.255.255.255:14550") == 1
        assert "3 frames" not in summary_line(s) and "(3 send errors)" in summary_line(s)
    finally:
        b.close()


def test_junk_from_the_gcs_is_counted_in_the_summary_and_said_once(rig, capsys):
    r = rig()
    r.onboard.send("HEARTBEAT", t_pub=0.0, **ONBOARD_HB)
    assert r.gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=10) is not None  # (udpin: its peer)
    dst = ("127.0.0.1", r.bridge.sock.getsockname()[1])
    for junk in (b"\xfd\x05garbage", b"\x00" * 30, b"\xfe\x09" + b"\x01" * 15):
        r.gcs.port.sendto(junk, dst)
    r.gcs.mav.heartbeat_send(6, 8, 0, 0, 0)
    assert wait_for(lambda: r.bridge.stats.delivered == 1, 10)
    s = r.bridge.summary()
    assert s["rx"]["malformed"] + s["rx"]["bad_crc"] + s["rx"]["unknown_id"] == 3 and s["rx"]["delivered"] == 1
    assert "1 received, 3 bad" in summary_line(s)
    assert capsys.readouterr().err.count("gcs: a bad datagram from 127.0.0.1") == 1
