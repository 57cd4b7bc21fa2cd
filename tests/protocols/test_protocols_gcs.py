"""GCS bridge with a real pymavlink `mavutil` UDP client: HEARTBEAT in, arm/disarm COMMAND_LONG
answered with COMMAND_ACK; forwarded bus telemetry; signed commands."""

from __future__ import annotations

import os

import pytest

os.environ.setdefault("MAVLINK20", "1")  # mavutil speaks MAVLink 2 (set before importing it)
from pymavlink import mavutil  # noqa: E402

from geol1.protocols.bus import InProcNetwork, Node, SimClock  # noqa: E402
from geol1.protocols.codec import Codec, SigningKey  # noqa: E402
from geol1.protocols.gcs import FORCE_MAGIC, GcsBridge, parse_target  # noqa: E402
from proto_util import free_port  # noqa: E402


class Vehicle:
    """What an onboard process provides: arming state and a handler."""

    def __init__(self) -> None:
        self.armed = False
        self.calls = []

    def on_arm(self, arm: bool, force: bool):
        self.calls.append((arm, force))
        if arm and not force and self.calls.count((True, False)) == 1 and getattr(self, "deny_first", False):
            return False, "pre-arm check failed"
        self.armed = arm
        return True, "armed" if arm else "disarmed"


def _client(port):
    return mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255, source_component=190)


def test_mavutil_client_sees_heartbeat_and_gets_ack_for_arm_and_disarm():
    port = free_port()
    gcs = _client(port)
    veh = Vehicle()
    with GcsBridge(f"udp:127.0.0.1:{port}", on_arm=veh.on_arm, armed=lambda: veh.armed, heartbeat_hz=20).start():
        hb = gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=10)
        assert hb is not None and hb.get_srcSystem() == 1 and hb.type == mavutil.mavlink.MAV_TYPE_QUADROTOR
        assert not hb.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        gcs.target_system, gcs.target_component = 1, 1
        gcs.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        ack = gcs.recv_match(type="COMMAND_ACK", blocking=True, timeout=10)
        assert ack is not None and ack.command == mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM
        assert ack.result == mavutil.mavlink.MAV_RESULT_ACCEPTED and veh.armed
        # the next heartbeats report armed
        for _ in range(50):
            hb = gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=10)
            if hb.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED:
                break
        assert hb.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        # kill: forced disarm
        gcs.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, FORCE_MAGIC, 0, 0, 0, 0, 0)
        ack = gcs.recv_match(type="COMMAND_ACK", blocking=True, timeout=10)
        assert ack.result == mavutil.mavlink.MAV_RESULT_ACCEPTED and not veh.armed
        assert veh.calls[-1] == (False, True)
        # an unsupported command is answered, not ignored
        gcs.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 0, 5)
        ack = gcs.recv_match(type="COMMAND_ACK", blocking=True, timeout=10)
        assert ack.result == mavutil.mavlink.MAV_RESULT_UNSUPPORTED
    gcs.close()


def test_denied_arm_is_acked_denied_with_statustext():
    port = free_port()
    gcs = _client(port)
    veh = Vehicle()
    veh.deny_first = True
    with GcsBridge(f"udp:127.0.0.1:{port}", on_arm=veh.on_arm, heartbeat_hz=20).start():
        assert gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=10) is not None
        gcs.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        ack = gcs.recv_match(type="COMMAND_ACK", blocking=True, timeout=10)
        assert ack.result == mavutil.mavlink.MAV_RESULT_DENIED and not veh.armed
        st = gcs.recv_match(type="STATUSTEXT", blocking=True, timeout=10)
        assert "pre-arm" in st.text
    gcs.close()


def test_bus_telemetry_is_forwarded_and_garbage_counted():
    port = free_port()
    gcs = _client(port)
    net = InProcNetwork(SimClock())
    onboard = Node(net.bus("quad0", "onboard"))
    bridge = GcsBridge(f"udp:127.0.0.1:{port}")
    bridge.attach(net.bus("quad0", "gcs"))
    onboard.send("ATTITUDE_QUATERNION", q1=1.0, rollspeed=0.25)
    onboard.send("LOCAL_POSITION_NED", x=1.0, y=2.0, z=-1.5)
    onboard.send("GEOL1_L1_TELEMETRY", q_hat=[1, 0, 0, 0], q_d=[1, 0, 0, 0])  # not forwarded
    a = gcs.recv_match(type="ATTITUDE_QUATERNION", blocking=True, timeout=10)
    p = gcs.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=10)
    assert a.rollspeed == 0.25 and (p.x, p.y, p.z) == (1.0, 2.0, -1.5)
    assert bridge.sent == 2
    # garbage from the GCS side: counted, the bridge keeps working
    gcs.port.sendto(b"\xfd\x05\x00junk", ("127.0.0.1", bridge.sock.getsockname()[1]))
    gcs.mav.heartbeat_send(6, 8, 0, 0, 0)
    import time

    t0 = time.monotonic()
    while bridge.stats.delivered < 1 and time.monotonic() - t0 < 10:
        bridge.poll()
        time.sleep(0.01)
    assert bridge.stats.malformed_total == 1 and bridge.stats.delivered == 1
    bridge.close()
    gcs.close()


def test_signed_bridge_rejects_unsigned_commands():
    port = free_port()
    key = SigningKey(bytes(range(32)))
    gcs = _client(port)
    veh = Vehicle()
    bridge = GcsBridge(f"udp:127.0.0.1:{port}", key=key, on_arm=veh.on_arm, heartbeat_hz=20).start()
    try:
        hb = gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=10)
        assert hb is not None and hb.get_header().incompat_flags & 1  # the bridge signs its own
        gcs.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        assert gcs.recv_match(type="COMMAND_ACK", blocking=True, timeout=1.0) is None
        assert bridge.stats.unsigned == 1 and veh.calls == []
        gcs.setup_signing(key.secret, sign_outgoing=True)  # pymavlink's own signing on the GCS
        gcs.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        ack = gcs.recv_match(type="COMMAND_ACK", blocking=True, timeout=10)
        assert ack is not None and ack.result == mavutil.mavlink.MAV_RESULT_ACCEPTED and veh.armed
        assert ack.get_signed()  # verified by the GCS with the shared key
    finally:
        bridge.close()
        gcs.close()


def test_parse_target():
    assert parse_target("udp:127.0.0.1:14550") == ("out", "127.0.0.1", 14550)
    assert parse_target("udpin:0.0.0.0:14551") == ("in", "0.0.0.0", 14551)
    with pytest.raises(ValueError, match="--gcs"):
        parse_target("tcp:1.2.3.4:5")


def test_relay_mode_puts_gcs_commands_on_the_bus_and_returns_the_vehicles_ack():
    import time

    port = free_port()
    gcs = _client(port)
    net = InProcNetwork(SimClock())
    onboard = Node(net.bus("quad0", "onboard"), Codec(1, 1))
    cmds = onboard.subscribe("COMMAND_LONG", "gcs", latest=False)
    bridge = GcsBridge(f"udp:127.0.0.1:{port}")
    bridge.attach(net.bus("quad0", "gcs"))
    bridge.start()
    try:
        onboard.send("HEARTBEAT", type=2, system_status=3, mavlink_version=3)  # the vehicle's loop runs
        assert gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=10) is not None
        gcs.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        t0 = time.monotonic()
        got = []
        while not got and time.monotonic() - t0 < 10:  # the onboard process's loop
            got = cmds.drain()
            time.sleep(0.005)
        assert len(got) == 1 and got[0].command == 400 and got[0].get_srcSystem() == 255
        onboard.send("COMMAND_ACK", command=400, result=0, target_system=255, target_component=190)
        ack = gcs.recv_match(type="COMMAND_ACK", blocking=True, timeout=10)
        assert ack is not None and ack.result == mavutil.mavlink.MAV_RESULT_ACCEPTED
        assert bridge.relayed == 1
    finally:
        bridge.close()
        gcs.close()
