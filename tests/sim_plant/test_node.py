"""The plant process shell over the real in-process bus: its schedule (IMU every tick, mocap and
truth every 4), lockstep actuator application, bad-actuator rejection, and the float sample
interface giving the same frames as the `Plant` protocol alone (another simulator's path)."""

import math

import numpy as np

from geol1.protocols import mavlink_geol1 as dialect
from geol1.protocols.bus import InProcNetwork, Node
from geol1.protocols.codec import Codec
from geol1.scenario import load_scenario
from geol1.sim_plant import rotor as rot
from geol1.sim_plant.node import PlantNode, plant_from_scenario
from geol1.vehicle import thrust_to_command


class ProtocolOnly:
    """A `Plant` with nothing but the protocol's methods (as another simulator would be)."""

    def __init__(self, p):
        self.p = p

    t = property(lambda self: self.p.t)

    def reset(self, seed):
        self.p.reset(seed)

    def apply(self, cmd):
        self.p.apply(cmd)

    def advance(self, dt):
        self.p.advance(dt)

    def imu(self):
        return self.p.imu()

    def mocap(self):
        return self.p.mocap()

    def truth(self):
        return self.p.truth()


def fly(wrap, ticks=60, bad_at=(17,)):
    sc = load_scenario("circle-exp")
    plant = plant_from_scenario(sc, 4)
    net = InProcNetwork()
    frames = []
    net.bus("quad0", "logger").subscribe("geol1/quad0/plant/**", callback=lambda s: frames.append((s.key, s.frame)))
    node = PlantNode(net.bus("quad0", "plant"), wrap(plant), sc.vehicle, lockstep=True, duration=ticks * 1e-3)
    ob = Node(net.bus("quad0", "onboard"), Codec(system_id=1, component_id=1))
    imu = ob.subscribe("HIL_SENSOR", "plant", latest=False)
    u = float(thrust_to_command(rot.hover_thrusts(plant.model.params.m_true * sc.vehicle.g), sc.vehicle)[0])
    while not node.done:
        if node.pump():
            continue
        m = imu.poll()  # the onboard's side: one actuator frame per IMU sample
        assert m is not None
        k = m.time_usec // 1000
        c = [u + 0.01 * math.sin(k), u, u, u] + [0.0] * 12
        if k in bad_at:
            c[2] = math.nan
            ob.send_msg(dialect.MAVLink_hil_actuator_controls_message(m.time_usec, c, 0, 0), k * 1e-3)
            c[2] = u  # and the good frame right after, so the lockstep goes on
        ob.send_msg(dialect.MAVLink_hil_actuator_controls_message(m.time_usec, c, 0, 0), k * 1e-3)
    return node, frames, plant


def test_schedule_actuators_and_bad_frames():
    node, frames, plant = fly(lambda p: p)
    names = [k.rsplit("/", 1)[1] for k, _ in frames]
    n = node.n_end + 1  # ticks 0..n_end are published
    assert names.count("HIL_SENSOR") == n
    assert names.count("ATT_POS_MOCAP") == len(range(0, n, 4))
    assert names.count("HIL_STATE_QUATERNION") == names.count("LOCAL_POSITION_NED") == len(range(0, n, 4))
    # the NaN frame never reaches the rotors (the codec rejects it, the plant would too)
    assert node.bad_actuators + node.act_sub.stats.invalid == 1
    assert node.n_act == node.n_end - 1  # d = 1: tick k applies the command of k - 1
    assert plant.t == node.n_end * 1e-3
    assert np.isfinite(plant.truth().x).all()


def test_float_interface_equals_the_plant_protocol():
    a = fly(lambda p: p)[1]
    b = fly(ProtocolOnly)[1]
    assert len(a) == len(b) and a == b  # byte-identical frames
