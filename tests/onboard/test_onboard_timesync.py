"""A real vehicle's clocks: the onboard runs on its own time, the ground stamps in the mocap
stream's. The onboard learns the offset by TIMESYNC from the real GroundNode (protocols.timesync)
and reads the ground's mocap and setpoint stamps on its own clock; without it (QA: three clocks
mixed on the Pi) no forwarded mocap frame was ever fresh. In SIL (the plant's clock everywhere)
nothing is exchanged.

The test plays the sensors: HIL_SENSOR stamped in the onboard's time, ATT_POS_MOCAP 37.2 s
ahead (the ground machine's clock), both over the in-process bus, one frame per simulated ms."""

from __future__ import annotations

import pytest

from geol1.ground.node import GroundNode
from geol1.ground.node import config_from_dict as ground_cfg
from geol1.onboard.node import OnboardNode
from geol1.onboard.node import config_from_dict as onboard_cfg
from geol1.protocols.bus import InProcNetwork, SimClock
from geol1.protocols.codec import Codec
from geol1.scenario import load_scenario

OFFSET = 37.2  # s: the ground's clock minus the onboard's
LATENCY = 0.004  # s: mocap capture to publish


def _fly(still, shared_clock: bool, n: int = 1500):
    sc = load_scenario("hover")
    net = InProcNetwork(SimClock())
    onboard = OnboardNode(net.bus("quad0", "onboard"), onboard_cfg(sc.section("onboard")), sc.vehicle,
                          lockstep=False)
    onboard.backend.shared_clock = shared_clock
    ground = GroundNode(net.bus("quad0", "ground"), ground_cfg(sc.section("ground")), sc.vehicle,
                        lockstep=False, duration=60.0)
    sensors = net.bus("quad0", "plant")
    texts: list[str] = []
    net.tap("geol1/quad0/onboard/STATUSTEXT", lambda k, f, t: texts.append(Codec(9, 9).decode(f).text))
    x_up = sc.section("plant").get("initial", {}).get("position", [0.0, 0.0, 1.0])
    x = (float(x_up[0]), float(x_up[1]), -float(x_up[2]))
    for i in range(1, n):
        t = i * 1e-3  # the onboard's clock
        still.imu(sensors, i)
        if i % 4 == 0:
            t_g = t + OFFSET
            still.mocap(sensors, x, t_g - LATENCY, t_g)
        ground.pump()
        onboard.pump()
    return onboard, ground, texts, n * 1e-3


def test_onboard_reads_the_grounds_stamps_on_its_own_clock(still):
    onboard, ground, texts, t_end = _fly(still, shared_clock=False)
    sync, core = onboard.sync, onboard.core
    assert sync is not None and sync.synced and ground.timesync_replies >= 10
    # the in-process exchange has no transit delay: the ms tick is the round trip's resolution
    assert sync.offset == pytest.approx(OFFSET, abs=1.5e-3)
    age = t_end - core.mocap_t
    assert 0.0 <= age <= core.cfg.mocap_timeout  # the forwarded mocap is fresh: the estimator uses it
    assert age == pytest.approx(LATENCY, abs=0.012)  # its capture time, on our clock
    assert 0.0 <= t_end - core.sp.t <= 0.02  # the setpoint's age: what the feed-forward extrapolates over
    assert any("clock synchronised with the ground" in s for s in texts)
    assert onboard.summary()["timesync"]["accepted"] == sync.n_accepted


def test_sil_shares_the_plants_clock_and_exchanges_nothing(still):
    onboard, ground, texts, t_end = _fly(still, shared_clock=True, n=600)
    assert onboard.sync is None and ground.timesync_replies == 0
    assert onboard.core.mocap_t - t_end == pytest.approx(OFFSET - LATENCY, abs=0.01)  # taken as stamped
    assert "timesync" not in onboard.summary()


def test_no_reply_is_warned_and_mocap_is_not_used(still):
    sc = load_scenario("hover")
    net = InProcNetwork(SimClock())
    onboard = OnboardNode(net.bus("quad0", "onboard"), onboard_cfg(sc.section("onboard")), sc.vehicle,
                          lockstep=False)
    onboard.backend.shared_clock = False
    texts: list[str] = []
    net.tap("geol1/quad0/onboard/STATUSTEXT", lambda k, f, t: texts.append(Codec(9, 9).decode(f).text))
    sensors, ground = net.bus("quad0", "plant"), net.bus("quad0", "ground")  # a ground that never answers
    for i in range(1, 3200):
        t = i * 1e-3
        still.imu(sensors, i)
        if i % 8 == 0:
            still.mocap(ground, (0.0, 0.0, -1.0), t + OFFSET, t + OFFSET)
        onboard.pump()
    assert not onboard.sync.synced and onboard.mocap_unsynced == 399
    assert onboard.core.mocap_R is None
    assert sum("no TIMESYNC reply from the ground in 3 s" in s for s in texts) == 1
