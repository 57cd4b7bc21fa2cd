"""Onboard failsafes at the tick level: a non-finite or missing IMU sample turns the motors off
and reports; the estimator and the law never see the bad sample; kill always works."""

import math

import numpy as np

from geol1.frames import G
from geol1.onboard.backend import ImuSample
from geol1.onboard.node import OnboardConfig, OnboardCore, Setpoint, command_name
from geol1.onboard.state_machine import Mode, State
from geol1.scenario import load_vehicle

V = load_vehicle("paper-exp")


def flying_core(controller="l1"):
    core = OnboardCore(OnboardConfig(controller=controller), V)
    hover = Setpoint.make(0.0, [0.0, 0.0, -V.m * V.g], 0.0, np.zeros(3), np.zeros(3))
    assert core.on_setpoint(hover)
    imu = ImuSample(0.0, np.zeros(3), np.array([0.0, 0.0, -G]), 0)
    core.tick(imu, 0.0, [("arm", 400)], True)
    out = core.tick(ImuSample(0.001, np.zeros(3), np.array([0.0, 0.0, -G]), 1), 0.001, [], False)
    assert core.sm.state == State.FLYING and out.T is not None
    return core


def test_hover_setpoint_gives_hover_thrust_and_no_moment():
    for c in ("l1", "pd", "pid"):
        core = flying_core(c)
        for k in range(2, 50):
            out = core.tick(ImuSample(k * 1e-3, np.zeros(3), np.array([0.0, 0.0, -G]), k), k * 1e-3, [], False)
        np.testing.assert_allclose(sum(out.T), V.m * V.g, rtol=1e-6)
        np.testing.assert_allclose(out.T, [V.m * V.g / 4] * 4, atol=1e-4)


def test_nonfinite_imu_motors_off_and_reports():
    core = flying_core()
    bad = ImuSample(0.002, np.array([math.nan, 0.0, 0.0]), np.array([0.0, 0.0, -G]), 2)
    out = core.tick(bad, 0.002, [], False)
    assert out.T is None and out.mode == Mode.OFF
    assert any(e.kind == "failsafe" and e.severity == 2 and "non-finite" in e.reason for e in out.events)
    assert np.all(np.isfinite(core.est.R_est))  # the estimator never took the sample


def test_missing_imu_goes_stale_then_motors_off():
    core = flying_core()
    out = core.tick(None, 0.010, [], False)
    assert core.sm.state == State.FLYING  # 9 ms gap < 20 ms
    out = core.tick(None, 0.030, [], False)
    assert out.T is None and core.sm.state == State.DISARMED
    assert any("stale" in e.reason for e in out.events)


def test_nonfinite_setpoint_is_rejected_and_kill_works():
    core = flying_core()
    bad = Setpoint.make(0.01, [math.nan, 0.0, -11.0], 0.0, np.zeros(3), np.zeros(3))
    assert not core.on_setpoint(bad) and core.n_rejected_setpoints == 1
    out = core.tick(ImuSample(0.002, np.zeros(3), np.array([0.0, 0.0, -G]), 2), 0.002, [("kill", 400)], False)
    assert out.T is None and core.sm.state == State.DISARMED and out.acks == [(400, "kill")]


def test_command_long_mapping():
    from geol1.protocols import mavlink_geol1 as d

    def M(command, p1=0.0, p2=0.0):
        return d.MAVLink_command_long_message(1, 1, command, 0, p1, p2, 0, 0, 0, 0, 0)

    assert command_name(M(400, 1.0)) == "arm"
    assert command_name(M(400, 0.0)) == "disarm"
    assert command_name(M(400, 0.0, 21196)) == "kill"
    assert command_name(M(185, 1.0)) == "kill"
    assert command_name(M(21)) == "land"
    assert command_name(M(12345)) is None


def _tick(core, k):
    return core.tick(ImuSample(k * 1e-3, np.zeros(3), np.array([0.0, 0.0, -G]), k), k * 1e-3, [], False)


def test_future_stamped_setpoint_does_not_lock_out_the_stream():
    """One setpoint stamped far ahead (a source clock jump, a bad frame) is taken; the good
    stream's next frames are stale against it, until 25 in a row resynchronise the gate and it is
    followed again, with a warning; a held-back stream never reaches the 0.5 s failsafe."""
    core = flying_core()
    hover = [0.0, 0.0, -V.m * V.g]
    assert core.on_setpoint(Setpoint.make(1e7, hover, 0.0, np.zeros(3), np.zeros(3)))
    events = []
    for k in range(2, 400):
        fresh = False
        if k % 8 == 0:
            fresh = core.on_setpoint(Setpoint.make(k * 1e-3, hover, 0.0, np.zeros(3), np.zeros(3)))
        events += core.tick(ImuSample(k * 1e-3, np.zeros(3), np.array([0.0, 0.0, -G]), k), k * 1e-3, [],
                            fresh).events
    assert core.sm.state == State.FLYING and core.sp.t < 1.0
    assert core.sp_gate.n_resync == 1 and core.sp_gate.n_stale == 24
    assert [e.reason for e in events] == ["setpoint times went back: following the stream again"]


def test_future_stamped_mocap_is_not_fresh_forever():
    core = flying_core()
    q = (1.0, 0.0, 0.0, 0.0)
    core.on_mocap(1e7, q)
    _tick(core, 2)
    assert core.mocap_R is not None and core.mocap_t == 1e7
    # its age is negative: the estimator gets no mocap from it (it would have counted as fresh)
    for k in range(3, 3 + 30):
        core.on_mocap(k * 1e-3, q)
    assert core.mocap_gate.n_resync == 1 and core.mocap_t == 32e-3


def test_nonfinite_law_output_holds_previous_command_and_reports_once():
    """Fault injected into the law (a NaN moment for 3 ticks): the previous motor command is held,
    the law restarts, one critical event for the streak; then control resumes."""
    core = flying_core()
    T_prev = _tick(core, 2).T
    good = core.ctl.step
    core.ctl.step = lambda *a: (math.nan, 0.0, 0.0)
    outs = [_tick(core, k) for k in (3, 4, 5)]
    core.ctl.step = good
    assert all(o.T == T_prev for o in outs) and core.n_bad_outputs == 3
    faults = [e for o in outs for e in o.events if e.kind == "fault"]
    assert len(faults) == 1 and faults[0].severity == 2 and "previous motor command held" in faults[0].reason
    out = _tick(core, 6)
    assert out.T is not None and all(math.isfinite(x) for x in out.T) and not out.events
    assert core.sm.state == State.FLYING
