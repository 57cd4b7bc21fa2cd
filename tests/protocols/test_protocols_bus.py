"""Bus: every message through two real Zenoh sessions; liveliness; QoS on the wire; the
in-process bus (same frames, deterministic order, sim-time link emulation)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest
import zenoh

from geol1.protocols import keys
from geol1.protocols.bus import InProcNetwork, Node, SimClock
from geol1.protocols.codec import MSG_CLASSES, Codec, to_fields
from geol1.protocols.link import PROFILES, LinkEmulator, LinkProfile
from proto_util import free_port, wait_for
from test_protocols_dialect import _fill

MESSAGES = sorted(set(keys.LINK_CLASS) | {n for n in MSG_CLASSES if n.startswith("GEOL1_")})


def _valid_values(name):
    v = _fill(MSG_CLASSES[name])
    # unit quaternions and in-range values where the codec checks them
    for f in ("q", "q_d", "q_hat", "attitude_quaternion"):
        if f in v:
            v[f] = [1.0, 0.0, 0.0, 0.0]
    if name == "ATTITUDE_QUATERNION":
        v.update(q1=1.0, q2=0.0, q3=0.0, q4=0.0)
    if name == "HIL_ACTUATOR_CONTROLS":
        v["controls"] = [0.5] * 16
    if name == "SET_ATTITUDE_TARGET":
        v.update(thrust=0.5, body_roll_rate=0.125, body_pitch_rate=0.125, body_yaw_rate=0.125)
    if name == "HIL_SENSOR":
        v.update(xgyro=0.125, ygyro=0.125, zgyro=0.125)
    return v


def test_every_used_message_round_trips_between_two_zenoh_sessions(zenoh_pair):
    a, b = zenoh_pair
    tx, rx = Node(a, Codec(1, 25)), Node(b, Codec(1, 1))
    sub = rx.subscribe("*", "plant", latest=False)  # geol1/quad0/plant/*: every message
    sent = {}
    for name in MESSAGES:
        sent[name] = _valid_values(name)

    got = {}

    def all_arrived() -> bool:
        for name in MESSAGES:
            if name not in got:
                tx.send(name, **sent[name])
        for m in sub.drain():
            got[m.msgname] = to_fields(m)
        return len(got) == len(MESSAGES)

    assert wait_for(all_arrived, 10.0, 0.05), sorted(set(MESSAGES) - set(got))
    for name in MESSAGES:
        for f, v in sent[name].items():
            assert got[name][f] == v, f"{name}.{f}"
    assert sub.stats.malformed_total == 0 and sub.stats.invalid == 0
    assert sub.last is not None and sub.last.key.startswith("geol1/quad0/plant/")
    d = sub.delays
    assert d.count > 0 and d.p50 >= 0.0


def test_publisher_qos_reaches_the_wire(zenoh_pair):
    a, b = zenoh_pair
    seen = {}
    zs = b.session.declare_subscriber("geol1/quad0/plant/**", lambda s: seen.setdefault(str(s.key_expr), s))
    c = Codec()

    def arrived() -> bool:
        a.publish(a.key("HIL_SENSOR"), c.pack("HIL_SENSOR", xacc=1.0))
        a.publish(a.key("GEOL1_L1_TELEMETRY"), c.pack("GEOL1_L1_TELEMETRY", q_hat=[1, 0, 0, 0], q_d=[1, 0, 0, 0]))
        a.publish(a.key("COMMAND_LONG"), c.pack("COMMAND_LONG", command=400))
        return len(seen) == 3

    assert wait_for(arrived, 10.0, 0.05)
    ctl, tel, cmd = (seen[a.key(n)] for n in ("HIL_SENSOR", "GEOL1_L1_TELEMETRY", "COMMAND_LONG"))
    assert ctl.priority == zenoh.Priority.REAL_TIME and ctl.express
    assert ctl.congestion_control == zenoh.CongestionControl.DROP
    assert tel.priority == zenoh.Priority.DATA and not tel.express
    assert cmd.priority == zenoh.Priority.INTERACTIVE_HIGH and cmd.congestion_control == zenoh.CongestionControl.BLOCK
    zs.undeclare()


def test_latest_value_subscriber_keeps_only_the_newest(zenoh_pair):
    a, b = zenoh_pair
    tx, rx = Node(a), Node(b)
    sub = rx.subscribe("HIL_SENSOR", "plant")  # control link: latest value by default
    assert sub.sub.latest

    def route_up() -> bool:
        tx.send("HIL_SENSOR", time_usec=1)
        return sub.poll() is not None

    assert wait_for(route_up, 10.0, 0.02)
    for i in range(50):
        tx.send("HIL_SENSOR", time_usec=100 + i)
    time.sleep(0.5)  # let the burst land before the first read: a FIFO would then hold all 50
    seen = []

    def newest_arrived() -> bool:
        m = sub.poll()
        if m is not None:
            seen.append(m.time_usec)
        return bool(seen) and seen[-1] == 149

    assert wait_for(newest_arrived, 5.0)
    # 149 was sent last and frames arrive in order: once it is read nothing older may be queued
    assert sub.poll() is None
    assert seen == sorted(seen) and len(seen) < 50  # older values were overwritten, not queued


def test_liveliness_loss_seen_after_a_peer_session_closes():
    port = free_port()
    from geol1.protocols.zenoh_bus import ZenohBus, zenoh_config

    watcher = ZenohBus("quad0", "ground", zenoh_config(listen=[f"tcp/127.0.0.1:{port}"]))
    events = []
    watcher.watch_alive(keys.any_process("quad0", keys.ALIVE), lambda k, alive: events.append((k, alive)))
    peer = ZenohBus("quad0", "onboard", zenoh_config(listen=[], connect=[f"tcp/127.0.0.1:{port}"]))
    k = keys.alive_key("quad0", "onboard")
    assert wait_for(lambda: (k, True) in events, 10.0)
    peer.close()
    # bounded: the token goes with the session, long before zenoh's 10 s lease
    assert wait_for(lambda: (k, False) in events, 3.0)
    assert k not in watcher.alive()
    watcher.close()


def test_liveliness_loss_seen_after_a_peer_process_is_killed():
    from geol1.protocols.zenoh_bus import ZenohBus, zenoh_config

    port = free_port()
    watcher = ZenohBus("quad0", "ground", zenoh_config(listen=[f"tcp/127.0.0.1:{port}"]))
    watcher.watch_alive()
    code = ("import time; from geol1.protocols.zenoh_bus import ZenohBus, zenoh_config;"
            f"b = ZenohBus('quad0', 'plant', zenoh_config(listen=[], connect=['tcp/127.0.0.1:{port}']));"
            "print('up', flush=True); time.sleep(60)")
    p = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        assert p.stdout.readline().strip() == "up"
        k = keys.alive_key("quad0", "plant")
        assert wait_for(lambda: k in watcher.alive(), 10.0)
        os.kill(p.pid, signal.SIGKILL)
        p.wait()
        assert wait_for(lambda: k not in watcher.alive(), 5.0)  # the kernel closes its TCP link
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
        watcher.close()


@pytest.mark.parametrize("expr,key", [
    ("geol1/**", "geol1/quad0/plant/HIL_SENSOR"),
    ("geol1/*/plant/*", "geol1/quad0/plant/HIL_SENSOR"),
    ("geol1/quad0/*/alive", "geol1/quad0/plant/alive"),
    ("geol1/quad1/**", "geol1/quad0/plant/alive"),
    ("geol1/*/*", "geol1/quad0/plant/alive"),
    ("geol1/**/alive", "geol1/quad0/plant/alive"),
    ("geol1/quad0/plant/HIL_SENSOR", "geol1/quad0/plant/HIL_SENSOR"),
    ("geol1/quad0/plant/HIL", "geol1/quad0/plant/HIL_SENSOR"),
])
def test_inproc_key_matching_agrees_with_zenoh(expr, key):
    assert keys.intersects(expr, key) == zenoh.KeyExpr(expr).intersects(zenoh.KeyExpr(key))


def test_keys_layout():
    assert keys.key("quad0", "plant", "HIL_SENSOR") == "geol1/quad0/plant/HIL_SENSOR"
    assert keys.alive_key("quad0", "onboard") == "geol1/quad0/onboard/alive"
    assert keys.parse("geol1/quad0/ground/GEOL1_THRUST_SETPOINT") == ("quad0", "ground", "GEOL1_THRUST_SETPOINT")
    with pytest.raises(ValueError):
        keys.key("quad/0", "plant", "X")
    assert keys.qos_for("geol1/q/plant/HIL_SENSOR") is keys.CONTROL
    assert keys.qos_for("geol1/q/ground/COMMAND_LONG") is keys.COMMAND


# ---- in-process bus -----------------------------------------------------------------------
def _lockstep(seed: int):
    net = InProcNetwork(SimClock())
    ground, onboard = Node(net.bus("quad0", "ground")), Node(net.bus("quad0", "onboard"))
    link = LinkEmulator(PROFILES["wifi-congested"], seed, "ground->onboard")
    sub = onboard.subscribe("GEOL1_THRUST_SETPOINT", "ground", latest=False, link=link)
    got = []
    for i in range(3000):  # 3 s at 1 kHz, setpoints at 125 Hz
        net.clock.set(i * 1e-3)
        if i % 8 == 0:
            ground.send("GEOL1_THRUST_SETPOINT", seq=i // 8, F=[0, 0, -11.0], q_d=[1, 0, 0, 0])
        got += [(round(net.clock(), 6), m.seq) for m in sub.drain()]
    return got, sub.stats, link


def test_poll_values_counts_like_poll_and_rejects_another_message_on_the_key():
    net = InProcNetwork(SimClock())
    a, b = net.bus("quad0", "ground"), Node(net.bus("quad0", "onboard"), Codec(1, 1))
    sub = b.subscribe("GEOL1_THRUST_SETPOINT", "ground", latest=False)
    cls = MSG_CLASSES["GEOL1_THRUST_SETPOINT"]
    enc = Codec(255, 190)
    good = enc.pack("GEOL1_THRUST_SETPOINT", seq=1, F=[0, 0, -11.0], q_d=[1, 0, 0, 0])
    other = enc.pack("HEARTBEAT", type=2)
    k = a.key("GEOL1_THRUST_SETPOINT")
    for f in (b"\x00" * 5, good[:-3], good, Codec().pack("GEOL1_THRUST_SETPOINT", q_d=[0, 0, 0, 0]), other, good):
        a.publish(k, f)
    got = []
    while (v := sub.poll_values(cls)) is not None:
        got.append(v)
    ref = Codec(1, 1).decode(good)
    assert got == [tuple(getattr(ref, n) for n in cls.fieldnames)] * 2
    assert sub.stats.malformed == 2 and sub.stats.invalid == 2 and sub.stats.delivered == 2
    assert "HEARTBEAT where GEOL1_THRUST_SETPOINT" in sub.stats.last_error


def test_inproc_lockstep_with_link_emulation_is_deterministic():
    g1, s1, L1 = _lockstep(3)
    g2, s2, _ = _lockstep(3)
    g3, _, _ = _lockstep(4)
    assert g1 == g2 and g1 != g3
    # every one of the 375 setpoints is delivered, dropped by the link, or still in flight
    assert s1.delivered + s1.dropped + L1.pending() == 375 and s1.dropped == L1.counters.dropped
    seqs = [s for _, s in g1]
    assert seqs == sorted(seqs)  # FIFO profile


def test_inproc_delivers_the_same_frames_in_publish_order_and_liveliness():
    net = InProcNetwork(SimClock())
    a, b = net.bus("quad0", "plant"), net.bus("quad0", "onboard")
    events = []
    b.watch_alive(on_change=lambda k, alive: events.append((k, alive)))
    assert ("geol1/quad0/plant/alive", True) in events
    sub = b.subscribe("geol1/quad0/plant/*", latest=False)
    c = Codec()
    frames = [c.pack("HIL_SENSOR", time_usec=i) for i in range(20)] + [c.pack("HEARTBEAT")]
    for f in frames:
        a.publish(a.key("HIL_SENSOR" if f[7] != 0 else "HEARTBEAT"), f)
    assert [s.frame for s in sub.drain()] == frames
    a.close()
    assert events[-1] == ("geol1/quad0/plant/alive", False)


def test_inproc_latest_value_counts_overwrites():
    net = InProcNetwork(SimClock())
    a, b = Node(net.bus("q", "plant")), Node(net.bus("q", "onboard"))
    sub = b.subscribe("HIL_SENSOR", "plant")
    for i in range(10):
        a.send("HIL_SENSOR", time_usec=i)
    m = sub.poll()
    assert m.time_usec == 9 and sub.poll() is None and sub.stats.dropped == 9


def test_bounded_zenoh_subscription_never_blocks_the_session(tmp_path):
    """A FIFO subscription nobody drains (HEARTBEAT: read at start-up, then once a second) must
    not stall its session when a peer floods it: with `bound` it keeps the newest frames and the
    session goes on delivering other keys. QA: a full FIFO (4096) blocked zenoh's receive, the
    publisher's BLOCK congestion control then froze the sender too; here the capacity is 32 so
    that a few hundred frames fill it."""
    from geol1.protocols.zenoh_bus import ZenohBus, zenoh_config

    port = free_port()
    a = ZenohBus("quad0", "ground", zenoh_config(listen=[f"tcp/127.0.0.1:{port}"]))
    b = ZenohBus("quad0", "onboard", zenoh_config(listen=[], connect=[f"tcp/127.0.0.1:{port}"]), capacity=32)
    try:
        tx, rx = Node(a), Node(b)
        hb = rx.subscribe("HEARTBEAT", "ground", latest=False, bound=8)
        sp = rx.subscribe("COMMAND_LONG", "ground", latest=False)
        assert wait_for(lambda: a.matched(a.key("HEARTBEAT")) and a.matched(a.key("COMMAND_LONG")), 10.0)
        for i in range(400):  # >> 32: a FIFO here would block the session
            tx.send("HEARTBEAT", custom_mode=i)
        tx.send("COMMAND_LONG", command=400, param1=1.0)
        got = []
        assert wait_for(lambda: got.append(m) or True if (m := sp.poll()) is not None else False, 10.0)
        assert got[0].command == 400  # the other key still flows
        time.sleep(0.3)
        beats = [m.custom_mode for m in iter(hb.poll, None)]
        assert beats and len(beats) <= 8  # at most the bound was kept ...
        assert beats[-1] == 399 and beats == sorted(beats)  # ... the newest, in order
    finally:
        b.close()
        a.close()


def test_inproc_bounded_subscription_drops_the_oldest_and_counts_them():
    net = InProcNetwork(SimClock())
    a, b = Node(net.bus("q", "plant")), Node(net.bus("q", "onboard"))
    sub = b.subscribe("HEARTBEAT", "plant", latest=False, bound=4)
    for i in range(10):
        a.send("HEARTBEAT", custom_mode=i)
    assert [m.custom_mode for m in iter(sub.poll, None)] == [6, 7, 8, 9] and sub.stats.dropped == 6


def test_zenoh_subscription_with_wall_clock_link_delay(zenoh_pair):
    a, b = zenoh_pair
    tx, rx = Node(a), Node(b)
    link = LinkEmulator(LinkProfile(delay_ms=30.0), 0, "plant->onboard")
    sub = rx.subscribe("HEARTBEAT", "plant", link=link)
    probe = rx.subscribe("HEARTBEAT", "plant", latest=False)

    def up() -> bool:
        tx.send("HEARTBEAT")
        return probe.poll() is not None

    assert wait_for(up, 10.0, 0.02)
    t0 = time.time()
    tx.send("HEARTBEAT", t_pub=t0, custom_mode=77)
    got = []
    assert wait_for(lambda: any(m.custom_mode == 77 for m in _extend(got, sub.drain())), 5.0, 0.001)
    assert time.time() - t0 >= 0.0299  # delivered no earlier than publish time + 30 ms
    assert sub.sub.delays.max == pytest.approx(0.030, abs=1e-5)


def _extend(acc, items):
    acc.extend(items)
    return acc


def test_bad_frames_on_a_subscription_are_counted_and_reported_in_link_stats():
    net = InProcNetwork(SimClock())
    a, b = net.bus("quad0", "ground"), Node(net.bus("quad0", "onboard"), Codec(1, 1))
    sub = b.subscribe("GEOL1_THRUST_SETPOINT", "ground", latest=False)
    good = Codec(255, 190).pack("GEOL1_THRUST_SETPOINT", seq=1, F=[0, 0, -11.0], q_d=[1, 0, 0, 0])
    k = a.key("GEOL1_THRUST_SETPOINT")
    for f in (b"\x00" * 5, good[:-3], good, Codec().pack("GEOL1_THRUST_SETPOINT", q_d=[0, 0, 0, 0]), good):
        a.publish(k, f)
    got = sub.drain()  # never raises
    assert [m.seq for m in got] == [1, 1]
    assert sub.stats.malformed == 2 and sub.stats.invalid == 1 and sub.stats.delivered == 2
    ls = Codec().decode(Codec().encode(sub.link_stats(time_usec=5)))
    assert (ls.delivered, ls.malformed, ls.invalid, ls.rejected) == (2, 2, 1, 0)
    assert ls.link == "geol1/quad0/ground/GEOL1_THRUST_SETPOINT"


def test_inproc_routes_follow_subscribe_and_close_in_subscription_order():
    """The network caches which subscriptions a key reaches; the cache must follow every
    subscribe and close, and keep subscription order (the logger's callback sees frames first
    when it subscribed first)."""
    net = InProcNetwork(SimClock())
    pub, b1, b2 = net.bus("quad0", "plant"), net.bus("quad0", "onboard"), net.bus("quad0", "logger")
    order = []
    b2.subscribe("geol1/**", callback=lambda s: order.append(("log", s.frame)))
    s1 = b1.subscribe("geol1/quad0/plant/HIL_SENSOR", latest=False)
    k = pub.key("HIL_SENSOR")
    pub.publish(k, b"one")
    pub.publish(pub.key("HEARTBEAT"), b"hb")  # reaches only the logger
    late = b1.subscribe("geol1/quad0/*/HIL_SENSOR", latest=False)  # after the route was cached
    pub.publish(k, b"two")
    assert [s.frame for s in s1.drain()] == [b"one", b"two"]
    assert [s.frame for s in late.drain()] == [b"two"]
    assert order == [("log", b"one"), ("log", b"hb"), ("log", b"two")]
    b2.close()  # the logger's callback is no longer reached
    pub.publish(k, b"three")
    assert order[-1] == ("log", b"two") and [s.frame for s in late.drain()] == [b"three"]
    assert [s.frame for s in s1.drain()] == [b"three"]
    b1.close()
    pub.publish(k, b"four")
    assert s1.drain() == [] and late.drain() == []


def test_zenoh_wait_parks_until_a_frame_and_keeps_it_for_poll(zenoh_pair):
    import threading

    a, b = zenoh_pair
    tx, rx = Node(a), Node(b)
    sub = rx.subscribe("HEARTBEAT", "plant", latest=False)
    assert wait_for(lambda: (tx.send("HEARTBEAT"), sub.poll() is not None)[1], 10.0, 0.02)
    time.sleep(0.3)  # the probes still in flight
    while sub.poll() is not None:
        pass
    done = threading.Event()

    def waiter() -> None:
        sub.sub.wait()
        done.set()

    th = threading.Thread(target=waiter)
    th.start()
    assert not done.wait(0.2)  # nothing sent: still parked
    tx.send("HEARTBEAT", custom_mode=41)
    assert done.wait(5.0)
    th.join()
    m = sub.poll()  # the frame that ended the wait is the next poll's, not lost
    assert m is not None and m.custom_mode == 41
    assert sub.poll() is None


def test_zenoh_wake_ends_a_wait_without_a_frame_and_stays_in_its_session(zenoh_pair):
    import threading

    a, b = zenoh_pair
    rx, other = Node(b), Node(a)
    sub = rx.subscribe("HEARTBEAT", "plant", latest=False)
    beside = rx.subscribe("HEARTBEAT", "plant", latest=False)  # same key, same session
    seen_elsewhere = other.subscribe("HEARTBEAT", "plant", latest=False)  # same key, other process
    th = threading.Thread(target=sub.sub.wait)
    th.start()
    assert wait_for(lambda: sub.sub.waiting, 5.0, 0.001)
    sub.sub.wake()
    th.join(5.0)
    assert not th.is_alive()
    assert sub.poll() is None  # a wake-up is not a frame
    assert sub.stats.malformed_total == 0
    time.sleep(0.2)
    assert beside.poll() is None and beside.stats.malformed_total == 0  # nor for its neighbour
    assert seen_elsewhere.poll() is None  # session-local: no other process saw it
    other.bus.publish("geol1/quad0/plant/HEARTBEAT", b"")  # an empty frame from a peer is not one
    assert wait_for(lambda: (sub.poll(), sub.stats.malformed_total == 1)[1], 5.0, 0.01)


def test_zenoh_waker_returns_a_parked_wait_without_any_frame(zenoh_pair):
    import threading

    _, b = zenoh_pair
    sub = Node(b).subscribe("HEARTBEAT", "plant", latest=False)
    b.waker()
    returns = 0

    def waiter() -> None:
        nonlocal returns
        for _ in range(3):
            sub.sub.wait()  # no frame ever comes: only the waker can end it (signals get their chance)
            returns += 1

    th = threading.Thread(target=waiter, daemon=True)
    th.start()
    th.join(10.0)  # (a liveness bound, generous: the waker fires every WAKE_S = 20 ms)
    assert not th.is_alive() and returns == 3
    assert sub.poll() is None


def test_zenoh_wait_never_parks_on_a_latest_value_channel(zenoh_pair):
    _, b = zenoh_pair
    sub = Node(b).subscribe("HEARTBEAT", "plant", latest=True)
    sub.sub.wait()  # a wake-up would overwrite a RingChannel's one sample: returns at once
    assert not sub.sub.waiting


def test_inproc_tap_sees_every_matching_frame_in_publish_order_before_subscribers():
    net = InProcNetwork(SimClock())
    a, b = net.bus("quad0", "plant"), net.bus("quad0", "onboard")
    seen, order = [], []
    sub = b.subscribe("geol1/quad0/plant/*", latest=False, callback=lambda s: order.append(("sub", s.key)))
    remove = net.tap("geol1/quad0/plant/**", lambda k, f, t: (seen.append((k, f, t)), order.append(("tap", k))))
    frames = [(f"geol1/quad0/{p}/M{i % 3}", bytes([i]), i * 1e-3) for i, p in enumerate(["plant", "onboard"] * 5)]
    for k, f, t in frames:
        (a if "/plant/" in k else b).publish(k, f, t)
    assert seen == [x for x in frames if "/plant/" in x[0]]  # only matching keys, in publish order
    assert order[:2] == [("tap", frames[0][0]), ("sub", frames[0][0])]  # the tap first
    remove()
    a.publish("geol1/quad0/plant/M0", b"x", 1.0)
    assert len(seen) == 5 and sub is not None


def test_zenoh_matched_follows_a_peer_subscription_and_its_frames_then_arrive(zenoh_pair):
    a, b = zenoh_pair
    key = a.key("HIL_SENSOR")
    assert not a.matched(key)  # no subscriber anywhere yet
    sub = b.subscribe(key, latest=False)
    assert wait_for(lambda: a.matched(key), 10.0)
    a.publish(key, b"\x01" * 12, 0.5)  # the first frame after matched: delivered, not lost
    assert wait_for(lambda: (s := sub.poll()) is not None and s.frame == b"\x01" * 12, 5.0)
    assert not a.matched(a.key("HIL_ACTUATOR_CONTROLS"))  # another key stays unmatched
    sub.close()
    assert wait_for(lambda: not a.matched(key), 10.0)


def test_inproc_matched_is_true_exactly_while_a_subscription_intersects_the_key():
    net = InProcNetwork()
    plant, onboard = net.bus("quad0", "plant"), net.bus("quad0", "onboard")
    key = plant.key("HIL_SENSOR")
    assert not plant.matched(key)
    sub = onboard.subscribe("geol1/quad0/*/HIL_SENSOR", latest=False)
    assert plant.matched(key) and not plant.matched(plant.key("ATT_POS_MOCAP"))
    sub.close()
    assert not plant.matched(key)


_RUNTIME_PROBE = r"""
import json, os, sys, time
from geol1.protocols.zenoh_bus import ZenohBus, zenoh_config
ep = sys.argv[1]
a = ZenohBus("rt", "a", zenoh_config(listen=[ep]))
b = ZenohBus("rt", "b", zenoh_config(connect=[ep]))
sub = b.subscribe("geol1/rt/a/HEARTBEAT", latest=False)
t0 = time.monotonic()
while sub.poll() is None and time.monotonic() - t0 < 20:  # a frame crossed the link both ways set up
    a.publish(a.key("HEARTBEAT"), b"x")
    time.sleep(0.01)
names = {open(f"/proc/self/task/{t}/comm").read().strip() for t in os.listdir("/proc/self/task")}
print(json.dumps({"env": os.environ.get("ZENOH_RUNTIME"), "got": time.monotonic() - t0 < 20,
                  "runtimes": sorted({n.rsplit("-", 1)[0] for n in names if "-" in n})}))
b.close(); a.close()
"""


@pytest.mark.skipif(not os.path.isdir("/proc/self/task"), reason="thread names from /proc (Linux)")
def test_zenoh_runtime_default_receives_on_one_runtime_and_a_users_setting_wins():
    """ZenohBus sets zenoh's ZENOH_RUNTIME (acc and net handed over to rx: one thread wake-up per
    received frame instead of two) unless the user set one; checked on a real link by the
    threads zenoh starts (named after their runtime)."""
    import json as _json

    def probe(env_value):
        env = {k: v for k, v in os.environ.items() if k != "ZENOH_RUNTIME"}
        if env_value is not None:
            env["ZENOH_RUNTIME"] = env_value
        out = subprocess.run([sys.executable, "-c", _RUNTIME_PROBE, f"tcp/127.0.0.1:{free_port()}"],
                             capture_output=True, text=True, timeout=60, env=env, check=False)
        assert out.returncode == 0, out.stderr[-2000:]
        return _json.loads(out.stdout.strip().splitlines()[-1])

    from geol1.protocols.zenoh_bus import ZENOH_RUNTIME

    ours = probe(None)
    assert ours["got"] and ours["env"] == ZENOH_RUNTIME
    assert "rx" in ours["runtimes"] and not {"acc", "net"} & set(ours["runtimes"]), ours
    users = probe("()")  # the user's own (here: zenoh's defaults) is kept
    assert users["got"] and users["env"] == "()"
    assert {"acc", "net"} & set(users["runtimes"]), users


@pytest.mark.parametrize("value, want", [
    ("(rx: (bogus: 1))", "is not a zenoh runtime config"),  # zenoh panics parsing it
    ("garbage", "is not a zenoh runtime config"),
    ("(rx: (worker_threads: 0))", "must be >= 1"),  # zenoh accepts it, then hangs
    ("", None),  # emptied (`export ZENOH_RUNTIME=`): geol1's default
])
def test_bad_zenoh_runtime_is_one_line_naming_the_variable(value, want, tmp_path):
    env = dict(os.environ, ZENOH_RUNTIME=value)
    out = subprocess.run([sys.executable, "-m", "geol1.tools.cli", "sil", "--lockstep", "--headless", "--duration",
                          "0.2", "--out", str(tmp_path / "run")],
                         capture_output=True, text=True, timeout=120, env=env, check=False)
    if want is None:
        assert out.returncode == 0, out.stderr[-2000:]
        return
    last = out.stderr.strip().splitlines()[-1]
    assert out.returncode == 1 and last.startswith("geol1 sil: error: ZENOH_RUNTIME=") and want in last, out.stderr
    assert "Traceback" not in out.stderr


def test_explicit_endpoints_override_the_config_file(tmp_path):
    """--zenoh-config FILE with --listen / --connect: the flags' endpoints replace the file's (they
    were ignored), on a real session: a listener and a connector, both from files naming other
    endpoints, talk over the flags' port."""
    from geol1.protocols.zenoh_bus import ZenohBus, zenoh_config

    port, unused = free_port(), free_port()
    f = tmp_path / "peer.json5"
    f.write_text(f'{{ mode: "peer", listen: {{ endpoints: ["tcp/127.0.0.1:{unused}"] }}, '
                 f'connect: {{ endpoints: ["tcp/127.0.0.1:{unused}"] }}, scouting: {{ multicast: {{ enabled: false }} }} }}')
    ep = f"tcp/127.0.0.1:{port}"
    la, co = zenoh_config(file=f, listen=[ep], connect=[]), zenoh_config(file=f, listen=[], connect=[ep])
    assert json.loads(la.get_json("listen/endpoints")) == [ep] and json.loads(la.get_json("connect/endpoints")) == []
    assert json.loads(co.get_json("connect/endpoints")) == [ep]
    assert json.loads(zenoh_config(file=f).get_json("listen/endpoints")) == [f"tcp/127.0.0.1:{unused}"]  # (no flags)
    assert zenoh_config(file=f, mode="client", connect=[ep]).get_json("mode") == '"client"'
    a, b = ZenohBus("ovr", "plant", la), ZenohBus("ovr", "onboard", co)
    try:
        sub = Node(b).subscribe("GEOL1_THRUST_SETPOINT", "plant", latest=False)
        tx = Node(a)

        def through() -> bool:
            tx.send("GEOL1_THRUST_SETPOINT", seq=3, F=[0, 0, -11.0], q_d=[1, 0, 0, 0])
            m = sub.poll()
            return m is not None and m.seq == 3

        assert wait_for(through, 15.0, 0.05)
    finally:
        b.close()
        a.close()
