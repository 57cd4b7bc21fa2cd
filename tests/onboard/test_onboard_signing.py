"""MAVLink 2 signing between the processes (`--key FILE`): the ground signs its commands and
setpoints, the onboard requires them signed (codec.SIGNED_MSGS). QA: signing existed only in the
library; every process accepted an unsigned kill from any Zenoh peer. Real nodes over the
in-process bus; the test plays the sensors (IMU, mocap) at 1 kHz / 250 Hz."""

from __future__ import annotations

from geol1.ground.node import GroundNode
from geol1.ground.node import config_from_dict as ground_cfg
from geol1.onboard.node import OnboardNode
from geol1.onboard.node import config_from_dict as onboard_cfg
from geol1.protocols import mavlink_geol1 as dialect
from geol1.protocols.bus import InProcNetwork, SimClock
from geol1.protocols.codec import Codec, SigningKey
from geol1.scenario import load_scenario

KEY = SigningKey(bytes(range(32)))
OTHER = SigningKey(bytes(range(1, 33)))
HOVER = (1.0, 0.0, -1.5)  # m NED: the hover scenario's point
KILL = dialect.MAVLink_command_long_message(1, 1, 400, 0, 0.0, 21196, 0, 0, 0, 0, 0)


def _fly(still, onboard_key, ground_key, n=600, gcs_frames=()):
    sc = load_scenario("hover")
    net = InProcNetwork(SimClock())
    onboard = OnboardNode(net.bus("quad0", "onboard"), onboard_cfg(sc.section("onboard")), sc.vehicle,
                          lockstep=False, key=onboard_key)
    ground = GroundNode(net.bus("quad0", "ground"), ground_cfg(sc.section("ground")), sc.vehicle,
                        lockstep=False, duration=60.0, key=ground_key)
    sensors, gcs = net.bus("quad0", "plant"), net.bus("quad0", "gcs")
    for i in range(1, n):
        t = i * 1e-3
        still.imu(sensors, i)
        if i % 4 == 0:
            still.mocap(sensors, HOVER, t, t)
        for at, frame in gcs_frames:
            if at == i:
                gcs.publish(gcs.key("COMMAND_LONG"), frame, t)
        ground.pump()
        onboard.pump()
    return onboard


def test_signed_ground_flies_and_an_unsigned_kill_is_rejected(still):
    unsigned = Codec(255, 190).encode(KILL)
    wrong_key = Codec(255, 190, key=OTHER).encode(KILL)
    ob = _fly(still, KEY, KEY, gcs_frames=[(300, unsigned), (320, wrong_key)])
    assert ob.core.sm.state.name == "FLYING"  # armed and took off on the signed command and setpoints
    rx = ob.summary()["gcs_command_rx"]
    assert rx["unsigned"] == 1 and rx["bad_signature"] == 1 and rx["delivered"] == 0
    ob = _fly(still, KEY, KEY, gcs_frames=[(300, Codec(255, 190, key=KEY).encode(KILL))])
    assert ob.core.sm.state.name == "DISARMED"  # the same kill, signed, is obeyed


def test_an_unsigned_ground_is_not_obeyed_by_a_signing_onboard(still):
    ob = _fly(still, KEY, None)
    assert ob.core.sm.state.name == "DISARMED"  # its arm command was refused
    s = ob.summary()
    assert s["command_rx"]["unsigned"] >= 1 and s["setpoint_rx"]["unsigned"] > 0
    assert s["setpoint_rx"]["delivered"] == 0


def test_without_a_key_nothing_is_required(still):
    ob = _fly(still, None, None, gcs_frames=[(300, Codec(255, 190).encode(KILL))])
    assert ob.core.sm.state.name == "DISARMED"  # the kill (unsigned, no key configured) is obeyed


def test_command_acks_are_addressed_to_the_commands_sender(still):
    """COMMAND_ACK carries the commanding system/component as its target (QA: 0/0, so a GCS
    bridge could not tell an ack to the ground's command from one to its own)."""
    acks = []
    sc = load_scenario("hover")
    net = InProcNetwork(SimClock())
    net.tap("geol1/quad0/onboard/COMMAND_ACK", lambda k, f, t: acks.append(Codec(9, 9).decode(f)))
    onboard = OnboardNode(net.bus("quad0", "onboard"), onboard_cfg(sc.section("onboard")), sc.vehicle, lockstep=False)
    ground = GroundNode(net.bus("quad0", "ground"), ground_cfg(sc.section("ground")), sc.vehicle, lockstep=False,
                        duration=60.0)
    sensors, gcs = net.bus("quad0", "plant"), net.bus("quad0", "gcs")
    for i in range(1, 400):
        t = i * 1e-3
        still.imu(sensors, i)
        if i % 4 == 0:
            still.mocap(sensors, HOVER, t, t)
        if i == 300:
            gcs.publish(gcs.key("COMMAND_LONG"), Codec(250, 7).encode(dialect.MAVLink_command_long_message(
                1, 1, 21, 0, 0, 0, 0, 0, 0, 0, 0)), t)  # LAND from a GCS at 250/7
        ground.pump()
        onboard.pump()
    by_cmd = {a.command: (a.target_system, a.target_component, a.result) for a in acks}
    assert by_cmd[400] == (255, 190, 0)  # the ground's arm, accepted
    assert by_cmd[21] == (250, 7, 0)  # the GCS's land, accepted
