"""SIL flights: short lockstep runs per controller and scenario, determinism, inproc = zenoh,
failsafes by fault injection through the link emulator, supervisor behaviour."""

import contextlib
import json
import math
import os
import signal
import subprocess
import sys
import time
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest

from geol1.protocols.link import LinkProfile
from geol1.protocols.mcap_log import is_indexed, iter_records
from geol1.scenario import SCENARIO_DIR
from geol1.tools.sil import (cpu_plan, ground_rt_priority, metrics, run_inproc, run_zenoh, summarize,
                             zenoh_cpu_plan)

BLACKOUT = LinkProfile(name="blackout", loss_good=1.0)


def payloads(d: Path) -> dict:
    """Every logged bus frame of a run: {topic: [(log_time, data), ...]} in publish order.

    Only the bus keys (geol1/...): the Foxglove pose channels (/tf, /pose/...) are derived by the
    logger from whichever truth frame arrived last, so they depend on arrival interleaving."""
    per = defaultdict(list)
    for r in iter_records(d / "flight.mcap"):
        if r.topic.startswith("geol1/"):
            per[r.topic].append((r.log_time, r.data))
    return dict(per)


def fly(tmp_path, scenario, name="run", **kw):
    out = tmp_path / name
    res = run_inproc(scenario, out=out, **kw)
    return res, summarize(res, out, True)


@pytest.mark.parametrize(
    "scenario,controller,bound",
    [
        ("hover", "l1", 0.15),  # whole flight from t = 0: the start transient (position L1 learning
        ("hover", "pd", 0.15),  # the unknown 0.2 kg) dominates; the steady hover is ~1 cm (README)
        ("hover", "pid", 0.15),
        ("circle-exp", "l1", 0.15),
        ("circle-exp", "pd", 0.15),
        ("circle", "l1", 0.4),
        ("circle", "pd", 0.4),
        ("step", "pd", 0.15),  # before the step (t_step = 2 s)
    ],
)
def test_short_lockstep_flight_bounded(tmp_path, scenario, controller, bound):
    res, s = fly(tmp_path, scenario, controller=controller, duration=1.2, link="wifi", seed=3)
    # whole flight (metrics_start would skip it): recompute from t = 0
    m = metrics(tmp_path / "run", 0.0)
    assert m["pos_err_samples"] > 100
    assert np.isfinite(m["pos_err_mean"]) and m["pos_err_max"] < bound
    assert m["psi_mean"] < 0.1  # PD under the circle's constant moment keeps a steady e_R = theta/k_R
    assert s["final_state"] == "FLYING" and s["failsafe_events"] == 0
    assert res["plant"]["ticks"] == 1200 and res["onboard"]["ticks"] == 1201
    assert res["plant"]["bad_actuator_frames"] == 0


def test_lockstep_rerun_is_identical_and_seed_matters(tmp_path):
    kw = dict(controller="l1", duration=0.6, link="wifi-congested")
    fly(tmp_path, "hover", "a", seed=7, **kw)
    fly(tmp_path, "hover", "b", seed=7, **kw)
    fly(tmp_path, "hover", "c", seed=8, **kw)
    a, b, c = (payloads(tmp_path / n) for n in "abc")
    assert a == b
    assert a["geol1/quad0/plant/HIL_SENSOR"] != c["geol1/quad0/plant/HIL_SENSOR"]


def test_inproc_equals_zenoh_lockstep_with_the_wifi_link_and_its_lookahead(tmp_path):
    """With a link whose fixed delay is 1 ms the onboard waits only for the ground frames that
    could be due (OnboardNode._ground_ready's lookahead): the frames are still the in-process
    run's, loss, jitter and all."""
    run_inproc("hover", out=tmp_path / "inproc", duration=1.0, link="wifi", seed=6)
    res = run_zenoh("hover", out=tmp_path / "zenoh", duration=1.0, link="wifi", seed=6, lockstep=True, timeout=240)
    a, b = payloads(tmp_path / "inproc"), payloads(tmp_path / "zenoh")
    assert set(a) == set(b)
    for topic in a:
        assert a[topic] == b[topic], f"{topic} differs"
    assert len(a["geol1/quad0/ground/GEOL1_THRUST_SETPOINT"]) >= 100
    assert 0 <= res["onboard"]["ground_held_ticks"] <= 1000


def test_lookahead_is_the_links_fixed_delay_in_ticks():
    from geol1.onboard.node import OnboardNode, config_from_dict, link_factory
    from geol1.protocols.bus import InProcNetwork
    from geol1.scenario import load_scenario

    sc = load_scenario("hover")
    for name, ticks in (("ideal", 0.0), ("wifi", 1.0), ("wifi-congested", 3.0)):
        node = OnboardNode(InProcNetwork().bus("quad0", "onboard"), config_from_dict(sc.section("onboard")),
                           sc.vehicle, lockstep=True, link=link_factory(name, sc, 0)[1])
        assert node.lookahead_ticks == pytest.approx(ticks)
        # the ground ticks (every 8) a tick k needs: ideal k - 1/2, wifi k - 3/2, congested k - 7/2
        node.tracker.complete_t = 7.99e-3  # every ground frame up to tick 7 has arrived, tick 8's not
        need8 = [k for k in range(9, 20) if not node._ground_ready(k)]
        assert need8 == list(range(9 + int(ticks), 20))


def test_inproc_equals_zenoh_lockstep_with_ideal_link(tmp_path):
    run_inproc("hover", out=tmp_path / "inproc", duration=0.5, link="ideal", seed=5)
    res = run_zenoh("hover", out=tmp_path / "zenoh", duration=0.5, link="ideal", seed=5, lockstep=True, timeout=240)
    mine = sorted(os.sched_getaffinity(0))
    if len(mine) == 2:  # the processes ran where the plans put them (and the payloads are the same below)
        cpu, zc = cpu_plan(mine), zenoh_cpu_plan(mine)
        for n in ("plant", "onboard", "ground"):
            assert res[n]["cpus"] == sorted(cpu[n])
            assert res[n]["zenoh_cpus"] == sorted(zc.get(n, ()))
    a, b = payloads(tmp_path / "inproc"), payloads(tmp_path / "zenoh")
    assert set(a) == set(b)
    for topic in a:
        assert a[topic] == b[topic], f"{topic} differs"
    assert len(a["geol1/quad0/onboard/HIL_ACTUATOR_CONTROLS"]) == 501
    # the launcher placed the two 1 kHz loops on different CPUs (cpu_plan) when it had 2-3
    cpus = {n: json.loads((tmp_path / "zenoh" / f"{n}.json").read_text())["cpus"] for n in ("plant", "onboard")}
    if 2 <= len(os.sched_getaffinity(0)) <= 3:
        assert len(cpus["plant"]) == len(cpus["onboard"]) == 1 and cpus["plant"] != cpus["onboard"]


@pytest.mark.parametrize("n", range(1, 9))
def test_cpu_plan_separates_the_two_1khz_loops_and_stays_within_the_cpus(n):
    cpus = list(range(3, 3 + n))  # any CPU numbers, not only 0..n-1
    plan = cpu_plan(cpus)
    if not 2 <= n <= 3:
        assert plan == {}  # one CPU: no choice; four or more: room for every thread
        return
    assert set(plan) == {"plant", "onboard", "ground"}
    assert all(s and s <= set(cpus) for s in plan.values())
    assert not plan["plant"] & plan["onboard"]
    assert not plan["onboard"] & plan["ground"]  # the onboard (the chain's longer leg) owns its CPU
    if n == 3:
        assert len(set().union(*plan.values())) == 3  # each on its own


@pytest.mark.parametrize("n", [1, 2, 3, 4])
def test_zenoh_cpu_plan_moves_the_plant_and_ground_transport_to_the_onboards_cpu(n):
    cpus = list(range(5, 5 + n))
    zc, plan = zenoh_cpu_plan(cpus), cpu_plan(cpus)
    if n != 2:
        assert zc == {}  # every thread keeps its process's CPUs
        return
    assert set(zc) == {"plant", "ground"}
    for name in zc:
        assert zc[name] == plan["onboard"] and not zc[name] & plan[name]


def test_zenoh_threads_start_on_the_given_cpus_and_the_main_thread_keeps_its_own():
    mine = sorted(os.sched_getaffinity(0))
    if len(mine) < 2:
        pytest.skip("one CPU: nothing to separate")
    # a fresh process: zenoh's runtime threads are created once per process, as its first session opens
    code = f"""
import json, os
from geol1.protocols.shell import open_bus
from geol1.protocols.zenoh_bus import zenoh_config
os.sched_setaffinity(0, {{{mine[0]}}})
before = set(os.listdir("/proc/self/task"))
bus = open_bus("quad0", "plant", zenoh_config(), {{{mine[-1]}}})
new = set(os.listdir("/proc/self/task")) - before
print(json.dumps([sorted(os.sched_getaffinity(0)), len(new),
                  sorted(set().union(*(os.sched_getaffinity(int(t)) for t in new))), bus.zenoh_cpus]))
bus.close()
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    main, n_new, zcpus, recorded = json.loads(out.stdout.strip().splitlines()[-1])
    assert main == [mine[0]]  # the main thread: back on its own CPU
    assert n_new >= 2  # zenoh started its threads ...
    assert zcpus == [mine[-1]] and recorded == [mine[-1]]  # ... all on the given CPU


def test_zenoh_cpus_flag_rejects_a_bad_list():
    from geol1.protocols.shell import parse_cpus

    assert parse_cpus("0,1", "--zenoh-cpus") == {0, 1} and parse_cpus(None, "--zenoh-cpus") is None
    for bad in ("a", "1,-2", ","):
        with pytest.raises(ValueError, match="--zenoh-cpus"):
            parse_cpus(bad, "--zenoh-cpus")


def test_real_time_run_asks_for_sched_fifo_for_the_1khz_loops_and_the_ground_below_them(tmp_path):
    res = run_zenoh("hover", out=tmp_path / "rt", duration=1.5, lockstep=False, seed=3, timeout=120)
    assert res["sim_time_s"] >= 1.5
    # the ground's 125 Hz in real time: every second mocap frame (it once ran at 250 Hz)
    assert 0.5 * 125 * 1.5 < res["ground"]["setpoints"] < 1.15 * 125 * 1.5
    # one clock in a real-time log (the logger's): the senders' stamps mixed sim and wall time
    from geol1.protocols.mcap_log import read_log

    lg = read_log(tmp_path / "rt" / "flight.mcap")
    assert all(np.array_equal(tp.t, tp.t_pub) for tp in lg.topics.values())  # publish time = log time
    probe = "import sys; from geol1.protocols.rt import try_realtime; sys.exit(0 if try_realtime(20) else 1)"
    granted = subprocess.run([sys.executable, "-c", probe]).returncode == 0  # does this OS permit it?
    for n in ("plant", "onboard"):
        log = (tmp_path / "rt" / f"{n}.log").read_text()
        assert f"{n}: SCHED_FIFO 20" in log  # granted, or "... refused ...": said either way
        if granted:
            assert res[n]["scheduling"] == "SCHED_FIFO:20"
        assert res[n]["scheduling"] in ("SCHED_FIFO:20", "SCHED_OTHER")
    # the ground below the 1 kHz loops (a local browser showing the dashboard starved it)
    glog = (tmp_path / "rt" / "ground.log").read_text()
    assert f"ground: SCHED_FIFO {ground_rt_priority(20)}" in glog
    assert res["ground"]["scheduling"] == (f"SCHED_FIFO:{ground_rt_priority(20)}" if granted else "SCHED_OTHER")
    assert ground_rt_priority(20) == 10 and ground_rt_priority(11) == 1 and ground_rt_priority(5) == 1
    assert all(ground_rt_priority(n) < n for n in range(1, 100))  # strictly below: 0 (normal) for 1
    assert len(res["plant"]["cpus"]) == len(os.sched_getaffinity(0))  # real time: not pinned
    off = run_zenoh("hover", out=tmp_path / "off", duration=0.5, lockstep=False, seed=3, timeout=120, rt_priority=0)
    assert off["plant"]["scheduling"] == off["ground"]["scheduling"] == "SCHED_OTHER"


def _failsafe_scenario(tmp_path, **fs) -> Path:
    text = (SCENARIO_DIR / "hover.toml").read_text()
    text += "\n[onboard.failsafe]\n" + "\n".join(f"{k} = {v}" for k, v in fs.items()) + "\n"
    p = tmp_path / "hover-failsafe.toml"
    p.write_text(text)
    return p


def test_setpoint_loss_holds_then_descends_then_disarms(tmp_path):
    sc = _failsafe_scenario(tmp_path, setpoint_timeout=0.3, hold_time=0.3, land_timeout=0.5)

    def blackout(t, nodes):  # fault injected in the ground -> onboard link emulators
        if abs(t - 0.4) < 1e-9:
            for lk in nodes["onboard"].links:
                lk.emu.profile = BLACKOUT

    res, s = fly(tmp_path, str(sc), duration=2.0, link="ideal", faults=blackout)
    ev = res["onboard"]["events"]
    kinds = [e.split(" ", 1)[1] for e in ev]
    assert any("FLYING -> FAILSAFE_HOLD" in k for k in kinds), ev
    assert any("FAILSAFE_HOLD -> LANDING" in k for k in kinds), ev
    assert any("LANDING -> DISARMED" in k for k in kinds), ev
    t_hold = next(float(e.split()[0]) for e in ev if "-> FAILSAFE_HOLD" in e)
    assert 0.4 + 0.3 - 0.01 < t_hold < 0.4 + 0.3 + 0.02  # the last setpoint came just before 0.4 s
    assert res["onboard"]["state"] == "DISARMED" and s["failsafe_events"] >= 2
    assert s["link_dropped"] > 100
    # the statustexts reached the log, and the motors really went off
    onboard = payloads(tmp_path / "run")
    texts = [json.loads(d)["text"] for _, d in onboard["geol1/quad0/onboard/STATUSTEXT"]]
    assert any("FAILSAFE_HOLD" in t for t in texts)
    # the whole reason reached the ground (MAVLink 2 chunks, joined; it was cut at 50 bytes)
    assert any("FLYING -> FAILSAFE_HOLD (setpoint stream lost > 0.3 s: holding level at hover thrust)" in m
               for m in res["ground"]["onboard_statustext"]), res["ground"]["onboard_statustext"]
    last = json.loads(onboard["geol1/quad0/onboard/HIL_ACTUATOR_CONTROLS"][-1][1])
    assert last["controls"][:4] == [0.0, 0.0, 0.0, 0.0] and last["mode"] == 0


def _truth_heights(run: Path) -> list[tuple[float, float, float]]:
    """(t s, height m (up), vertical speed m/s (NED: + down)) of the plant's truth frames."""
    return [(d["time_boot_ms"] / 1000, -d["z"], d["vz"])
            for d in (json.loads(x) for _, x in payloads(run)["geol1/quad0/plant/LOCAL_POSITION_NED"])]


def _land(tmp_path, duration, onboard_extra="", plant_extra=""):
    """Hover, a land command at 1 s: (result, t_land, t_touchdown, truth heights, t_contact)."""
    text = (SCENARIO_DIR / "hover.toml").read_text().replace("[ground]\n", "[ground]\nland_at = 1.0\n", 1)
    text = text.replace("[onboard]\n", "[onboard]\n" + onboard_extra, 1) + plant_extra
    assert "land_at = 1.0" in text and onboard_extra in text
    sc = tmp_path / "hover-land.toml"
    sc.write_text(text)
    res, _ = fly(tmp_path, str(sc), duration=duration, link="ideal")
    ev = res["onboard"]["events"]
    t_land = next(float(e.split()[0]) for e in ev if "FLYING -> LANDING" in e)
    t_down = next(float(e.split()[0]) for e in ev if "LANDING -> DISARMED (touchdown)" in e)
    h = _truth_heights(tmp_path / "run")
    t_contact = next(t for t, z, _ in h if t > t_land and z <= 1e-9)
    return res, t_land, t_down, h, t_contact


def test_land_command_touches_down_and_stays_down(tmp_path):
    """The land detector (onboard.node, LANDING): the impact's jolt zeroes the accelerometer's
    velocity, the thrust ramps down and the vehicle disarms on touchdown, long before the landing
    timeout; it stays on the ground (without the detector it climbed off again, the velocity
    integral still reading the 0.5 m/s descent)."""
    res, t_land, t_down, h, t_contact = _land(tmp_path, 6.0)
    assert t_contact < t_down < t_contact + 0.5 + 0.05  # the 0.5 s thrust ramp after the jolt
    assert max(v for t, _, v in h if t > t_land) < 0.8  # gentle: 0.5 m/s commanded (0.71 at land_at 1 s)
    assert all(z <= 1e-9 for t, z, _ in h if t >= t_contact)  # never lifts off again
    assert res["onboard"]["state"] == "DISARMED"


def test_soft_touchdown_without_a_jolt_is_detected_by_stillness(tmp_path):
    """The land detector's second sign (onboard.node, OnboardConfig): with the jolt sign off
    (touchdown_jolt beyond any reading) and an accelerometer that does not saturate at the
    impact (so its integral stops at ~0 m/s, as on a soft landing gear), the vehicle is still
    while the descent is commanded: touchdown after touchdown_still (1 s) plus the 0.5 s ramp,
    not the 15 s landing timeout; never before contact (in the air it is never still for 1 s)."""
    res, t_land, t_down, h, t_contact = _land(tmp_path, 7.0, "touchdown_jolt = 1e6\n",
                                              "\n[plant.imu.accel]\nrange = 1e4\n")
    assert t_contact + 1.0 + 0.5 - 0.01 < t_down < t_contact + 1.0 + 0.5 + 0.1
    assert all(z <= 1e-9 for t, z, _ in h if t >= t_contact)  # never lifts off again
    assert res["onboard"]["state"] == "DISARMED"


def test_future_stamped_mocap_does_not_freeze_the_ground(tmp_path):
    """One ATT_POS_MOCAP stamped 1e7 s ahead (a mocap clock jump or a bad frame) on the plant's
    key: the ground's gate takes it, drops the good frames after it as stale for 25 frames
    (0.1 s), then follows the stream again; the hover holds (without the gate the ground's
    position froze and the vehicle drifted away)."""
    def inject(t, nodes):
        if abs(t - 1.0) < 1e-9:
            p = nodes["plant"]
            p._pub_fields("ATT_POS_MOCAP", p.M.MAVLink_att_pos_mocap_message, t, 10**13,
                          [1.0, 0.0, 0.0, 0.0], 0.0, -1.0, -1.0, [0.0] * 21)

    res, s = fly(tmp_path, "hover", duration=4.0, link="ideal", faults=inject)
    g = res["ground"]
    assert g["mocap_resyncs"] == 1 and g["mocap_stale"] >= 24  # (+ the plant's repeated frames, if any)
    assert any("mocap times went back" in e for e in g["events"])
    # the velocity filter restarts at the resync: a transient (0.19 m measured), then the hover
    assert metrics(tmp_path / "run", 1.0)["pos_err_max"] < 0.3
    assert metrics(tmp_path / "run", 3.0)["pos_err_max"] < 0.05 and res["onboard"]["state"] == "FLYING"


def test_nonfinite_imu_frame_in_lockstep_turns_motors_off_without_a_stall(tmp_path):
    """One HIL_SENSOR with a NaN accelerometer value (CRC-correct: the codec drops it as invalid)
    in place of the plant's sample of a tick: the onboard runs that tick on a non-finite sample
    (motors off + critical STATUSTEXT, the issue's IMU failsafe) and the lockstep goes on (it used
    to wait for ever for the dropped sample)."""
    state = {}

    def corrupt(t, nodes):
        p = nodes["plant"]
        if abs(t - 0.5) < 1e-9 and "pub" not in state:
            state["pub"] = orig = p.bus.publish

            def publish(key, frame, t_pub=None):
                if key.endswith("/HIL_SENSOR") and "done" not in state:
                    state["done"] = True
                    us = int(round(t_pub * 1e6))
                    frame = p.node.codec.encode_fields(p.M.MAVLink_hil_sensor_message, us, math.nan, 0.0, -9.8,
                                                       0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 20.0, 0x3F, 0)
                return orig(key, frame, t_pub)

            p.bus.publish = publish

    res, s = fly(tmp_path, "hover", duration=1.0, link="ideal", faults=corrupt)
    assert res["sim_time_s"] == 1.0 and res["onboard"]["ticks"] >= 1000  # no stall
    assert res["onboard"]["imu_rx"]["invalid"] == 1 and s["rx_errors"]["onboard_imu"] == 1
    assert any("IMU sample non-finite: motors off" in e for e in res["onboard"]["failsafe_events"])
    assert res["onboard"]["state"] == "DISARMED"
    last = json.loads(payloads(tmp_path / "run")["geol1/quad0/onboard/HIL_ACTUATOR_CONTROLS"][-1][1])
    assert last["controls"][:4] == [0.0, 0.0, 0.0, 0.0] and last["mode"] == 0


@pytest.mark.parametrize("period", [4, 16])
def test_lockstep_follows_the_scenarios_ground_period(tmp_path, period):
    """The onboard's lockstep waits for the ground's frames of each ground tick: at the
    scenario's `[ground] period`, not a fixed 8 ticks (QA: period 16 stalled every run)."""
    text = (SCENARIO_DIR / "hover.toml").read_text().replace("[ground]\n", f"[ground]\nperiod = {period}\n", 1)
    sc = tmp_path / "hover-period.toml"
    sc.write_text(text)
    res, s = fly(tmp_path, str(sc), duration=1.5, link="wifi", seed=1)
    assert res["sim_time_s"] == 1.5 and res["onboard"]["state"] == "FLYING"
    assert abs(res["ground"]["setpoints"] - 1.5 / (period * 1e-3)) <= 2


def test_garbage_on_the_setpoint_key_is_counted_and_the_lockstep_goes_on(tmp_path):
    """Junk frames on the ground -> onboard setpoint key whose "sequence byte" (frame[4]) is one
    the onboard's arrival bookkeeping expects: counted as malformed and dropped; the lockstep
    (which waits for every ground frame by that sequence) goes on. QA: one such frame wedged it
    for good (ArrivalTracker took the junk's byte as the ground's sequence number)."""
    sent = []

    def inject(t, nodes):  # one frame per tick (the setpoint subscription keeps the newest only)
        k = int(round(t * 1000)) - 500
        if 0 <= k < 6:
            g = nodes["ground"]
            seq = (nodes["onboard"].tracker.next_seq, (nodes["onboard"].tracker.next_seq + 2) % 256, 200)[k // 2]
            if k % 2 == 0:
                frame = bytes([0x11, 0x22, 0x33, 0x44, seq, 1, 2, 3, 4, 5, 6, 7])
            else:  # a real frame of the ground's, its last byte cut off
                good = g.node.codec.encode(g.M.MAVLink_heartbeat_message(6, 8, 0, 0, 3, 3))
                frame = good[:4] + bytes([seq]) + good[5:-1]
            g.bus.publish(g.keys["GEOL1_THRUST_SETPOINT"], frame, t)
            sent.append(frame)

    res, s = fly(tmp_path, "hover", duration=2.0, link="ideal", faults=inject)
    assert len(sent) == 6 and res["sim_time_s"] == 2.0 and res["onboard"]["state"] == "FLYING"
    rx = res["onboard"]["setpoint_rx"]
    assert rx["malformed"] == 6 and s["rx_errors"]["onboard_setpoints"] == 6, rx


def test_setpoint_stream_back_recovers(tmp_path):
    sc = _failsafe_scenario(tmp_path, setpoint_timeout=0.2, hold_time=2.0)

    def outage(t, nodes):
        for lk in nodes["onboard"].links:
            if abs(t - 0.3) < 1e-9:
                lk.emu._saved = lk.emu.profile
                lk.emu.profile = BLACKOUT
            if abs(t - 0.8) < 1e-9:
                lk.emu.profile = lk.emu._saved

    res, s = fly(tmp_path, str(sc), duration=1.3, link="ideal", faults=outage)
    ev = " | ".join(res["onboard"]["events"])
    assert "FLYING -> FAILSAFE_HOLD" in ev and "FAILSAFE_HOLD -> FLYING" in ev
    assert res["onboard"]["state"] == "FLYING"
    m = metrics(tmp_path / "run", 0.0)
    assert m["pos_err_max"] < 0.3  # held level near the hover point during the outage


def test_ground_sees_onboard_lost_and_stops(tmp_path):
    import threading

    stop = threading.Event()

    def kill_onboard(t, nodes):
        if abs(t - 0.3) < 1e-9:
            nodes["onboard"].bus.close()  # its liveliness token disappears
            stop.set()

    res = run_inproc("hover", out=tmp_path / "run", duration=1.0, faults=kill_onboard, stop=stop)
    assert any("onboard liveliness lost" in e for e in res["ground"]["events"])
    sp_before = res["ground"]["setpoints"]
    assert 0 < sp_before <= 0.3 / 0.008 + 2


@pytest.mark.parametrize("sig,code", [(signal.SIGKILL, -9), (signal.SIGTERM, 130)])
def test_supervisor_stops_the_run_when_a_process_dies(tmp_path, sig, code):
    """A process killed, or terminated mid-flight (QA: a SIGTERMed onboard exited 0, the run flew
    on without a controller and ended 'successfully'), stops the run naming *it*, not a peer
    that exited 3 because it went away."""
    with pytest.raises(RuntimeError, match=f"onboard exited with code {code}"):
        run_zenoh("hover", out=tmp_path / "run", duration=120.0, lockstep=True, kill_after=("onboard", 6.0, sig),
                  timeout=240)
    # the others were stopped and the flight log was closed
    assert is_indexed(tmp_path / "run" / "flight.mcap")
    assert json.loads((tmp_path / "run" / "plant.json").read_text())["ticks"] > 0


def test_ctrl_c_stops_all_and_finishes_logs(tmp_path):
    out = tmp_path / "run"
    p = subprocess.Popen([sys.executable, "-m", "geol1.tools.cli", "sil", "--lockstep", "--headless", "--duration",
                          "300", "--out", str(out), "--quiet"], start_new_session=True,
                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        log = out / "plant.log"
        if log.exists() and "starting" in log.read_text():
            break
        time.sleep(0.2)
    time.sleep(1.0)
    os.killpg(p.pid, signal.SIGINT)  # what a terminal's Ctrl-C does: the whole process group
    rc = p.wait(timeout=30)
    text = p.stdout.read().decode()
    assert rc == 130, text[-2000:]
    # each process's log finished; the merge (which grows with the log) is left to `geol1 log merge`
    for n in ("plant", "onboard", "ground"):
        assert (out / f"{n}.json").exists() and is_indexed(out / f"{n}.mcap"), n
    assert "geol1 log merge" in text and not (out / "flight.mcap").exists()
    m = subprocess.run([sys.executable, "-m", "geol1.tools.cli", "log", "merge",
                        *(str(out / f"{n}.mcap") for n in ("plant", "onboard", "ground")), "-o", str(out / "flight.mcap")],
                       capture_output=True, text=True, timeout=300)
    assert m.returncode == 0 and is_indexed(out / "flight.mcap"), m.stderr


def test_inproc_cpu_breakdown_accounts_for_each_node_and_the_logger(tmp_path):
    res = run_inproc("hover", out=tmp_path / "cpu", duration=0.3, seed=2, cpu_breakdown=True)
    cpu = res["cpu_us_per_tick"]
    assert set(cpu) == {"plant", "ground", "onboard", "logger"}
    assert all(v > 0 and math.isfinite(v) for v in cpu.values())
    # the logger records inside the publishing nodes' pumps: its share is part of theirs
    assert cpu["logger"] < cpu["plant"] + cpu["ground"] + cpu["onboard"]
    assert "cpu_us_per_tick" not in run_inproc("hover", out=None, duration=0.05, seed=2)


def test_supervisor_stops_a_stalled_lockstep(tmp_path):
    """A process that stops answering without exiting (SIGSTOP) would hold the lockstep clock
    for ever: the watchdog stops the run with a clear message and the logs closed."""
    with pytest.raises(RuntimeError, match="lockstep stalled.*onboard is stopped"):  # (named: QA)
        run_zenoh("hover", out=tmp_path / "run", duration=120.0, lockstep=True, pause_after=("onboard", 8.0),
                  stall_s=6.0, timeout=240)
    assert is_indexed(tmp_path / "run" / "flight.mcap")


def test_real_time_stopped_onboard_is_reported_and_does_not_hang_the_launcher(tmp_path):
    """Real time, the onboard SIGSTOPped at 5 s of sim time: its session threads stop too, so
    zenoh's liveliness token outlives it by the lease (10 s); the ground reports the silence of
    its 1 Hz HEARTBEAT after 3 s instead; the plant and the ground finish at 12 s and the
    launcher, instead of waiting for ever for the stopped onboard, stops the run naming it."""
    with pytest.raises(RuntimeError, match="onboard did not finish within 3 s after the (plant|ground) ended"):
        run_zenoh("hover", out=tmp_path / "run", duration=12.0, lockstep=False, pause_after=("onboard", 5.0),
                  finish_grace_s=3.0, timeout=120)
    ground = json.loads((tmp_path / "run" / "ground.json").read_text())
    silent = [e for e in ground["events"] if "onboard silent" in e]
    assert len(silent) == 1, ground["events"]
    assert 5.0 + 3.0 <= float(silent[0].split()[0]) <= 5.0 + 1.0 + 3.0 + 1.0  # (last beat <= 1 s before the stop)
    assert not any("liveliness lost" in e for e in ground["events"])  # (the lease had not expired)
    assert is_indexed(tmp_path / "run" / "flight.mcap")


def test_stall_watch_lets_a_healthy_lockstep_finish(tmp_path):
    """A short `stall_s` (3 s) must not stop a run that is ticking: the plant reports its sim
    time every wall second (not only every 5 s of sim time), and the start-up handshake has its
    own allowance (QA: `--stall-timeout 3` stopped healthy runs before their first tick)."""
    res = run_zenoh("hover", out=tmp_path / "run", duration=5.0, lockstep=True, stall_s=3.0, timeout=240)
    assert res["sim_time_s"] >= 5.0
    lines = [ln for ln in (tmp_path / "run" / "plant.log").read_text().splitlines() if ln.startswith("plant: t = ")]
    assert lines and float(lines[-1].split("=")[1].split()[0]) <= 5.0


def _children(pid: int) -> list[int]:
    out = []
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                st = open(f"/proc/{d}/stat").read()
            except OSError:
                continue
            if int(st[st.rindex(")") + 2:].split()[1]) == pid:
                out.append(int(d))
    return out


def _running(pid: int) -> bool:
    from geol1.tools.sil import _proc_state

    return _proc_state(pid) not in ("", "Z", "X")  # (a zombie has exited)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="/proc and PR_SET_PDEATHSIG")
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL])
def test_killed_launcher_leaves_no_process_flying(tmp_path, sig):
    """SIGTERM stops the run like Ctrl-C (exit 130, logs closed); even SIGKILL, which the
    launcher cannot catch, takes its three processes down (PR_SET_PDEATHSIG): they once flew on."""
    out = tmp_path / "run"
    p = subprocess.Popen([sys.executable, "-m", "geol1.tools.cli", "sil", "--headless", "--duration", "60",
                          "--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        t0 = time.monotonic()
        while time.monotonic() - t0 < 120:
            log = out / "plant.log"
            if log.exists() and "peers ready" in log.read_text():
                break
            time.sleep(0.2)
        kids = _children(p.pid)
        assert len(kids) == 3
        p.send_signal(sig)
        p.wait(timeout=30)
        t1 = time.monotonic()
        while any(_running(k) for k in kids) and time.monotonic() - t1 < 10:
            time.sleep(0.1)
        assert not any(_running(k) for k in kids)
        if sig == signal.SIGTERM:
            assert p.returncode == 130 and "interrupted" in p.stdout.read()
            assert is_indexed(out / "flight.mcap")
    finally:
        if p.poll() is None:
            p.kill()
        for k in _children(p.pid):
            os.kill(k, signal.SIGKILL)


def test_bench_sil_writes_the_keys_the_acceptance_reads(tmp_path):
    """`geol1 bench sil --json` (tiny: 0.5 s runs, 2 repeats, no real-time part): the figures are
    there, finite and consistent (medians of the runs it lists); no speed is asserted."""
    out = tmp_path / "b.json"
    p = subprocess.run([sys.executable, "-m", "geol1.tools.cli", "bench", "sil", "--duration", "0.5", "--pings", "50",
                        "--repeat", "2", "--skip", "realtime", "--json", str(out)],
                       capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-2000:]
    d = json.loads(out.read_text())
    for k in ("transport_rtt_us_p50", "rtf_bound", "rtf_zenoh_lockstep", "rtf_inproc", "rtf_inproc_no_log"):
        assert math.isfinite(d[k]) and d[k] > 0, k
    assert len(d["rtf_zenoh_lockstep_runs"]) == len(d["rtf_inproc_runs"]) == len(d["transport_rtt_us_p50_runs"]) == 2
    assert d["rtf_inproc"] == pytest.approx(sum(d["rtf_inproc_runs"]) / 2)  # the median of two
    assert d["rtf_bound"] == pytest.approx(1000.0 / d["transport_rtt_us_p50"])
    assert d["rtf_zenoh_share_of_bound"] == pytest.approx(d["rtf_zenoh_lockstep"] / d["rtf_bound"])
    assert set(d["inproc_cpu_us_per_tick"]) == {"plant", "ground", "onboard", "logger"}


def test_start_up_waits_until_every_control_frame_has_a_routed_subscriber():
    """The plant's tick 0 waits for heartbeats *and* matched publishers both ways: a process
    sets the heartbeat bit of a peer it sends control frames to only once they are routed."""
    from geol1.ground.node import GroundNode
    from geol1.ground.node import config_from_dict as ground_cfg
    from geol1.onboard.node import OnboardNode, config_from_dict, link_factory
    from geol1.protocols.bus import InProcNetwork
    from geol1.protocols.codec import Codec
    from geol1.protocols import mavlink_geol1 as dialect
    from geol1.scenario import load_scenario
    from geol1.sim_plant.node import PEER_BITS, PlantNode, plant_from_scenario

    sc = load_scenario("hover")
    net = InProcNetwork()
    links = link_factory("ideal", sc, 0)[1]
    plant = PlantNode(net.bus("quad0", "plant"), plant_from_scenario(sc, 0), sc.vehicle, lockstep=True, duration=0.1)
    ground = GroundNode(net.bus("quad0", "ground"), ground_cfg(sc.section("ground")), sc.vehicle, lockstep=True,
                        duration=0.1, link=links)

    def rounds(*nodes, n=3):
        for _ in range(n):
            for nd in nodes:
                nd.startup_heartbeat()

    rounds(plant, ground)
    missing = plant.waiting_for(True)
    assert "the onboard's heartbeat" in missing and "a HIL_SENSOR subscriber (the onboard)" in missing
    assert not any("ATT_POS_MOCAP" in m for m in missing)  # the ground subscribes to it already
    assert not ground.peers & PEER_BITS["onboard"]  # nothing from the onboard yet
    # a bare "onboard" that heartbeats but subscribes to nothing: the ground must not mark it
    fake = net.bus("quad0", "onboard")
    fake.publish(fake.key("HEARTBEAT"), Codec().encode(dialect.MAVLink_heartbeat_message(2, 0, 0, 7, 3, 3)), -1.0)
    rounds(ground)
    assert not ground.peers & PEER_BITS["onboard"], "marked before its setpoints had a subscriber"
    onboard = OnboardNode(net.bus("quad0", "onboard"), config_from_dict(sc.section("onboard")), sc.vehicle,
                          lockstep=True, link=links)
    rounds(plant, ground, onboard)
    assert ground.peers & PEER_BITS["onboard"] and onboard.peers & PEER_BITS["plant"]
    assert plant.waiting_for(True) == [] and plant.peers_ready(True)
    # the onboard likewise: a plant that heartbeats but takes no actuator frames is not marked
    net2 = InProcNetwork()
    bare = net2.bus("quad0", "plant")
    ob2 = OnboardNode(net2.bus("quad0", "onboard"), config_from_dict(sc.section("onboard")), sc.vehicle,
                      lockstep=True, link=link_factory("ideal", sc, 0)[1])
    hb = Codec().encode(dialect.MAVLink_heartbeat_message(0, 8, 0, 0, 3, 3))
    bare.publish(bare.key("HEARTBEAT"), hb, -1.0)
    ob2.startup_heartbeat()
    assert not ob2.peers & PEER_BITS["plant"]
    bare.subscribe("geol1/quad0/onboard/HIL_ACTUATOR_CONTROLS", latest=False)
    bare.publish(bare.key("HEARTBEAT"), hb, -1.0)
    ob2.startup_heartbeat()
    assert ob2.peers & PEER_BITS["plant"]


def test_progress_lines_give_the_rate_since_the_previous_line(tmp_path):
    """The progress RTF is the rate between two lines (it was sim time over all wall time, which
    counts the start-up handshake); the first line says it includes the start-up."""
    import re

    p = subprocess.run([sys.executable, "-m", "geol1.tools.cli", "sil", "--bus", "inproc", "--headless",
                        "--duration", "10.5", "--out", str(tmp_path / "run")],
                       capture_output=True, text=True, timeout=300, check=False)
    assert p.returncode == 0, p.stderr[-2000:]
    lines = [m.groups() for m in re.finditer(r"sil: t = +([\d.]+) / \d+ s +\(([\d.]+) s wall, ([^)]*)\)", p.stdout)]
    assert len(lines) == 2, p.stdout
    assert lines[0][2] == "with start-up"
    (t0, w0, _), (t1, w1, rate) = lines
    m = re.fullmatch(r"RTF ([\d.]+) since the last line", rate)
    assert m, rate
    dt, dw = float(t1) - float(t0), float(w1) - float(w0)  # (wall times printed to 0.1 s: dw +- 0.1)
    assert dt / (dw + 0.1) - 0.01 <= float(m.group(1)) <= dt / max(dw - 0.1, 1e-3) + 0.01


@contextlib.contextmanager
def _by_hand(tmp_path, common, plant=("--progress",), out=True):
    """plant (listening), onboard and ground started by hand, as on three machines (stdout and
    stderr merged, own sessions); whatever still runs is killed on exit."""
    from geol1.tools.sil import free_port

    ep = f"tcp/127.0.0.1:{free_port()}"
    procs = {}
    try:
        for n, where in (("plant", ["--listen", ep, *plant]), ("onboard", ["--connect", ep]),
                         ("ground", ["--connect", ep])):
            logs = ["--out", str(tmp_path / n)] if out else []
            procs[n] = subprocess.Popen([sys.executable, "-m", "geol1.tools.cli", n, *common, *where, *logs],
                                        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                        start_new_session=True)
        yield procs
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
                p.wait()


def _until_line(proc, text, limit=90.0):
    """Read `proc`'s output up to the first line holding `text` (or `limit` s)."""
    t0 = time.monotonic()
    for line in proc.stdout:
        if text in line or time.monotonic() - t0 > limit:
            return


def test_hand_started_lockstep_plant_ends_when_the_onboard_dies(tmp_path):
    """Three processes started by hand (as on three machines): a SIGKILLed onboard ended the
    plant's lockstep nowhere (it waited for the actuator frame for ever at full CPU, silently);
    now the plant sees the onboard's liveliness token go, says so and exits 3, and the ground
    then sees the plant go and exits 3 too."""
    with _by_hand(tmp_path, ["--scenario", "hover", "--lockstep", "--duration", "120", "--seed", "1"]) as procs:
        _until_line(procs["plant"], "t = 1")  # ticking: the onboard answers
        procs["onboard"].kill()
        rc = {n: procs[n].wait(timeout=60) for n in ("plant", "ground")}
        out = procs["plant"].stdout.read()
        assert rc["plant"] == 3 and "the onboard went away" in out, out[-2000:]
        assert rc["ground"] == 3
        assert "onboard liveliness lost" in procs["ground"].stdout.read()  # said as it happened (QA: silent)
        assert (tmp_path / "plant" / "plant.json").exists()  # its log and summary were finished


def test_hand_started_lockstep_flies_on_when_the_ground_dies(tmp_path):
    """Three processes by hand in lockstep, the ground SIGKILLed: the plant and the onboard spun
    for ever at full CPU, silently (QA: the onboard waited for the ground's frames, it watched the
    ground's liveliness only in real time). Now the onboard says the ground went away, ticks on
    without it (1 s of grace for frames still on the way), the setpoint failsafe holds, and both
    finish the run."""
    with _by_hand(tmp_path, ["--scenario", "hover", "--lockstep", "--duration", "15", "--seed", "1"]) as procs:
        _until_line(procs["plant"], "plant: t = ")  # ticking (its first progress line, by sim or wall time)
        procs["ground"].kill()
        rc = {n: procs[n].wait(timeout=90) for n in ("plant", "onboard")}
        out = procs["onboard"].stdout.read()
        assert rc == {"plant": 0, "onboard": 0}, out[-2000:]
        assert "the ground went away" in out
        ob = json.loads((tmp_path / "onboard" / "onboard.json").read_text())
        assert any("FLYING -> FAILSAFE_HOLD" in e for e in ob["events"])


def test_hand_started_processes_in_different_time_modes_are_named(tmp_path):
    """A --lockstep plant with real-time peers stopped at tick 3, silently, for ever (QA). Every
    HEARTBEAT now carries the sender's time mode: each process names the clash and exits 2."""
    common = ["--scenario", "hover", "--duration", "4", "--seed", "1", "--no-log"]
    with _by_hand(tmp_path, common, plant=("--lockstep",), out=False) as procs:
        outs = {n: p.communicate(timeout=60)[0] for n, p in procs.items()}
        assert {n: p.returncode for n, p in procs.items()} == {"plant": 2, "onboard": 2, "ground": 2}, outs
        assert "plant: error: the onboard runs in real time, this process --lockstep" in outs["plant"] or \
            "plant: error: the ground runs in real time, this process --lockstep" in outs["plant"]
        assert "onboard: error: the plant runs --lockstep (sim time), this process in real time" in outs["onboard"]


def test_run_directories_are_fresh_and_a_reused_out_holds_only_the_new_run(tmp_path):
    """Two runs started in the same second got one default directory and corrupted each other's
    log (QA); a re-used --out kept a previous run's logs, which the dashboard then replayed with
    the new one. Now: -2, -3 ... suffixes, and the previous run's files are removed (said)."""
    from geol1.tools.sil import _fresh_run_dir

    a, b = _fresh_run_dir(tmp_path / "runs", "hover-l1"), _fresh_run_dir(tmp_path / "runs", "hover-l1")
    assert a != b and a.is_dir() and b.is_dir() and b.name.startswith(a.name)
    out = tmp_path / "out"
    out.mkdir()
    (out / "plant.mcap").write_bytes(b"stale")  # an interrupted Zenoh lockstep run's leftovers
    (out / "notes.txt").write_text("mine")
    p = subprocess.run([sys.executable, "-m", "geol1.tools.cli", "sil", "--bus", "inproc", "--headless", "--quiet",
                        "--duration", "0.5", "--out", str(out)], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    assert "replacing the previous run's files" in p.stderr and "plant.mcap" in p.stderr
    assert not (out / "plant.mcap").exists() and (out / "notes.txt").read_text() == "mine"
    assert is_indexed(out / "flight.mcap") and (out / "summary.json").exists()


def test_at_a_terminal_the_dashboard_outlives_the_flight_until_ctrl_c(tmp_path):
    """`geol1 sil` at a terminal: the summary, then the dashboard keeps serving the finished flight
    at the printed URL until Ctrl-C (QA: it was closed with the flight, the URL went dead)."""
    import pty
    import re
    import urllib.request

    pid, fd = pty.fork()
    if pid == 0:  # the child: geol1 sil on the pty (stdin and stdout are a terminal)
        os.execv(sys.executable, [sys.executable, "-m", "geol1.tools.cli", "sil", "--bus", "inproc", "--quiet",
                                  "--duration", "0.5", "--out", str(tmp_path / "run")])
    buf = b""
    t0 = time.monotonic()
    try:
        while b"Ctrl-C closes it" not in buf and time.monotonic() - t0 < 120:
            try:
                buf += os.read(fd, 4096)
            except OSError:
                break
        text = buf.decode(errors="replace")
        assert "|x - x_d| mean" in text and "Ctrl-C closes it" in text, text[-2000:]
        url = re.search(r"stays at (http://\S+)", text).group(1)
        status = None
        while status is None and time.monotonic() - t0 < 120:  # (it may still be starting)
            try:
                with urllib.request.urlopen(url, timeout=30) as r:  # served after the flight
                    status = r.status
            except OSError:
                time.sleep(0.5)
        assert status == 200
        os.kill(pid, signal.SIGINT)
        _, status = os.waitpid(pid, 0)
        assert os.waitstatus_to_exitcode(status) == 0
    finally:
        try:
            os.kill(pid, signal.SIGKILL)
            os.waitpid(pid, 0)
        except (ProcessLookupError, ChildProcessError):
            pass
        os.close(fd)
