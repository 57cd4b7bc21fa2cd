"""`geol1 onboard`: the vehicle's 1 kHz attitude process (paper Sec. VI: "on-board attitude control
at 1 kHz", attitude and rates estimated from the IMU).

Per IMU sample (one tick, T = 1 ms):

    IMU --estimator--> (R_est, Omega_est)           complementary filter on SO(3), onboard.estimator
    ground setpoint (F, psi, Omega_d, dOmega_d) --> R_d = R_d_from_thrust(F, b1d(psi)) (eq:b3d),
                                                    propagated between 125 Hz setpoints by
                                                    R_d exp(Omega_d tau) (the feed-forward it carries)
    attitude law l1 (default) | pd | pid, discrete step  -> M       (onboard.attitude)
    f = -F . R e3 (eq:f)  ->  mixer (geol1.vehicle.mix_fast) -> rotor thrusts -> backend

and the arming state machine (onboard.state_machine) decides what the motors do. Telemetry
(GEOL1_L1_TELEMETRY, ATTITUDE_QUATERNION) every `telemetry_every` ticks (100 Hz), HEARTBEAT at
1 Hz, STATUSTEXT for every state-machine event, COMMAND_ACK for every command.

The pieces: `OnboardConfig` (scenario `[onboard]`), `OnboardCore` (one tick, no I/O: a class
holding frozen law/estimator/state-machine states), `SilBackend` (the `Backend` over the bus:
HIL_SENSOR in, HIL_ACTUATOR_CONTROLS out), `OnboardNode` (the shell: bus, link emulation, lockstep
bookkeeping, logging) and the CLI. See tools/sil.py for the lockstep protocol.

Speed (the lockstep SIL runs this tick as fast as the CPU allows): the tick works in plain Python
floats, rotations as 9 entries row-major (geol1.so3's *_entries twins), the estimator as an
`estimator.FastState`, the laws through their float ticks (l1_fast, pd.step_fast, pid_fast); the
estimator's and l1_fast's arithmetic kernels are numba-compiled when numba is installed
(`enable_jit`; GEOL1_JIT=0 keeps the Python kernels, which give the same floats bit for bit).
Every fast form is tested equal to its readable numpy form (tests/onboard/test_onboard_fast.py).
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from geol1.protocols.freshness import RESYNC, STALE, NewestGate
from geol1.protocols.keys import HB_BOUND, LOCKSTEP_BIT, PEER_BITS, mode_clash
from geol1.protocols.statustext import chunks
from geol1.protocols.timesync import TimeSync

from geol1.config import ConfigError, from_dict, positive, require
from geol1.desired import R_d_from_thrust_fast
from geol1.frames import G
from geol1.so3 import (
    Psi_entries,
    e_Omega_entries,
    e_R_entries,
    exp_entries,
    matmul_entries,
    quat_from_entries,
    quat_to_R_entries,
)
from geol1.vehicle import Vehicle, mix_fast

from . import estimator as est
from . import state_machine as sm
from .backend import ImuSample

GROUND_GONE_GRACE_S = 1.0  # lockstep: wall time after the ground's token went before ticking without it
_tnew = tuple.__new__  # _tnew(NamedTupleClass, fields): its generated __new__'s half cost, per tick

DT = 1e-3  # s, the onboard tick
CONTROLLERS = ("l1", "pd", "pid")
CONTROLLER_ID = {"pd": 0, "pid": 1, "l1": 2}  # GEOL1_CONTROLLER

# MAVLink constants used here
MAV_CMD_COMPONENT_ARM_DISARM = 400
MAV_CMD_NAV_LAND = 21
MAV_CMD_DO_FLIGHTTERMINATION = 185
FORCE_MAGIC = 21196  # param2 of ARM_DISARM: forced (kill)
MAV_RESULT_ACCEPTED, MAV_RESULT_DENIED, MAV_RESULT_UNSUPPORTED = 0, 2, 3
MAV_MODE_FLAG_SAFETY_ARMED = 128
MAV_STATE = {sm.State.DISARMED: 3, sm.State.ARMED: 3, sm.State.FLYING: 4, sm.State.LANDING: 4,
             sm.State.FAILSAFE_HOLD: 5}  # STANDBY, ACTIVE, CRITICAL


# --- config ------------------------------------------------------------------------------------


@dataclass(frozen=True)
class OnboardConfig:
    """The `[onboard]` section.

    controller: l1 | pd | pid. telemetry_every: ticks between telemetry frames (10 = 100 Hz).
    setpoint_hold_max s: longest R_d propagation by the setpoint's Omega_d. mocap_timeout s:
    forwarded mocap older than this no longer corrects yaw. idle_thrust: rotor thrust fraction
    of T_max when armed on the ground. Failsafe descent (no position available): vertical
    velocity from the integrated accelerometer, descent_rate m/s, PI gains k_vz 1/s, k_vz_i 1/s^2.
    Land detector (LANDING; `# not in paper`), two signs of ground contact: (1) an upward jolt
    above touchdown_jolt m/s^2 (NED vertical acceleration below -touchdown_jolt; the descent
    itself commands ~1 m/s^2), a hard touchdown; (2) for a soft one (landing gear, grass: no
    jolt), the vehicle *still* while the descent is commanded: velocity estimate within
    touchdown_still_vz m/s of 0 and vertical acceleration within touchdown_fall m/s^2 for
    touchdown_still s (in the air the velocity loop's thrust deficit accelerates the vehicle
    down within a fraction of a second, so it cannot stay still that long; PX4's land detector
    uses the same sign). On contact the velocity estimate is zeroed (the accelerometer integral
    cannot tell resting from a steady descent) and the thrust ramps to 0 over touchdown_spool s;
    the ramp ends in touchdown (DISARMED) unless the vehicle falls meanwhile (vertical
    acceleration above touchdown_fall m/s^2: it was not on the ground), which resumes the descent.
    acc_trust_accel m/s^2: commanded acceleration at which the estimator stops trusting the
    accelerometer's gravity direction (see onboard.estimator).
    `l1`, `pd`, `pid`: gain tables for the controller modules (their dataclass fields).
    """

    controller: str = "l1"
    telemetry_every: int = 10
    setpoint_hold_max: float = 0.05
    mocap_timeout: float = 0.1
    idle_thrust: float = 0.05
    descent_rate: float = 0.5
    k_vz: float = 2.0
    k_vz_i: float = 1.0
    touchdown_jolt: float = 15.0
    touchdown_spool: float = 0.5
    touchdown_fall: float = 3.0
    touchdown_still: float = 1.0
    touchdown_still_vz: float = 0.1
    acc_trust_accel: float = 1.0
    estimator: est.EstimatorGains = field(default_factory=est.EstimatorGains)
    failsafe: sm.FailsafeConfig = field(default_factory=sm.FailsafeConfig)
    l1: dict = field(default_factory=dict)
    pd: dict = field(default_factory=dict)
    pid: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        require(self.controller in CONTROLLERS, "controller",
                f"must be one of {', '.join(CONTROLLERS)}, got {self.controller!r}")
        require(isinstance(self.telemetry_every, int) and self.telemetry_every >= 1,
                "telemetry_every", f"must be an integer >= 1, got {self.telemetry_every!r}")
        positive(self.setpoint_hold_max, "setpoint_hold_max", allow_zero=True)
        positive(self.mocap_timeout, "mocap_timeout")
        require(0.0 <= self.idle_thrust < 0.5, "idle_thrust", f"must be in [0, 0.5), got {self.idle_thrust}")
        positive(self.descent_rate, "descent_rate")
        positive(self.k_vz, "k_vz")
        positive(self.k_vz_i, "k_vz_i", allow_zero=True)
        positive(self.touchdown_jolt, "touchdown_jolt")
        positive(self.touchdown_spool, "touchdown_spool")
        positive(self.touchdown_fall, "touchdown_fall")
        positive(self.touchdown_still, "touchdown_still")
        positive(self.touchdown_still_vz, "touchdown_still_vz")
        require(self.touchdown_still_vz < self.descent_rate, "touchdown_still_vz",
                f"must be below descent_rate ({self.descent_rate} m/s): a descent at that rate would "
                f"read as still, got {self.touchdown_still_vz}")


def config_from_dict(d: dict | None, where: str = "onboard") -> OnboardConfig:
    return from_dict(OnboardConfig, dict(d or {}), where)


# --- controllers -------------------------------------------------------------------------------


class Controller:
    """The selected attitude law in its discrete form, behind one call (state kept here).

    Uses the float-unrolled ticks where the attitude package has them (`l1_fast` for L1's
    implicit scheme, `pd.step_fast`, `pid_fast`), which equal the readable `step`s (their tests);
    the readable form otherwise (other L1 schemes). Telemetry (the paper's signals) is computed from the
    law's state only when asked for (telemetry ticks).

    `step(R, Omega, R_d, Omega_d, dOmega_d) -> M`: M (N m, body) for one tick of DT as 3 floats
    (nan when the law flags bad input); R, R_d 9 entries row-major, vectors 3 floats. It is
    bound per instance in __init__ to the selected law's tick (no dispatch per call)."""

    def __init__(self, name: str, raw_gains: dict, vehicle: Vehicle) -> None:
        from geol1.onboard.attitude import l1, l1_fast, pd, pid

        self.name = name
        self.mod = {"l1": l1, "pd": pd, "pid": pid}[name]
        cls = {"l1": l1.L1Gains, "pd": pd.PDGains, "pid": pid.PIDGains}[name]
        if not isinstance(raw_gains, dict):  # (`l1 = 3` was a TypeError traceback)
            raise ConfigError(f"onboard.{name}: must be a [onboard.{name}] table of gains, got {raw_gains!r}")
        self.gains = from_dict(cls, dict(raw_gains), f"onboard.{name}")
        self.J = np.asarray(vehicle.J)
        self.J_inv = vehicle.J_inv
        self.J9 = tuple(float(a) for a in self.J.reshape(-1))
        self.state: Any = None
        self._l1, self._l1f, self._pd = l1, l1_fast, pd
        self.fast = (name == "l1" and self.gains.scheme == "implicit") or name in ("pd", "pid")
        self.compiled = l1_fast.compile_gains(self.gains, self.J, DT) if name == "l1" and self.fast else None
        self._AttitudeMeas = l1.AttitudeMeas
        self._AttitudeRef = l1.AttitudeRef
        if self.fast and name == "l1":
            c, step = self.compiled, l1_fast.step

            def fast_step(R, Omega, R_d, Omega_d, dOmega_d):
                self.state, M, ok = step(self.state, R, Omega, R_d, Omega_d, dOmega_d, c)
                return M if ok else _NAN3
        elif self.fast and name == "pid":
            from geol1.onboard.attitude import pid_fast

            g, J9, step = self.gains, self.J9, pid_fast.step

            def fast_step(R, Omega, R_d, Omega_d, dOmega_d):
                self.state, M, ok = step(self.state, R, Omega, R_d, Omega_d, dOmega_d, g, J9, DT)
                return M if ok else _NAN3
        elif self.fast:
            k_R, k_Om, J9, step = self.gains.k_R, self.gains.k_Omega, self.J9, pd.step_fast

            def fast_step(R, Omega, R_d, Omega_d, dOmega_d):
                M, ok = step(R, Omega, R_d, Omega_d, dOmega_d, k_R, k_Om, J9)
                return M if ok else _NAN3
        else:
            fast_step = self._readable_step
        self.step = fast_step

    def reset(self, R: tuple, Omega: tuple) -> None:
        """Start the law: L1's reference model at the current (estimated) attitude and rate."""
        if self.name == "l1":
            s = self._l1.init(np.array(R, dtype=float).reshape(3, 3), np.array(Omega, dtype=float))
            self.state = self._l1f.state_from(s) if self.fast else s
        elif self.name == "pid" and self.fast:
            self.state = (0.0, 0.0, 0.0)  # e_I (pid.init)
        else:
            self.state = self.mod.init()

    def _readable_step(self, R, Omega, R_d, Omega_d, dOmega_d) -> tuple:
        meas = self._AttitudeMeas(np.array(R, dtype=float).reshape(3, 3), np.array(Omega, dtype=float))
        ref = self._AttitudeRef(np.array(R_d, dtype=float).reshape(3, 3), np.array(Omega_d, dtype=float),
                                np.array(dOmega_d, dtype=float))
        if self.name == "l1":
            self.state, M, _ = self.mod.step(self.state, meas, ref, self.gains, self.J, DT, self.J_inv)
        else:
            self.state, M, _ = self.mod.step(self.state, meas, ref, self.gains, self.J, DT)
        M = np.asarray(M, dtype=float)
        return float(M[0]), float(M[1]), float(M[2])

    def reference_model(self) -> tuple[tuple, tuple, tuple, tuple] | None:
        """L1: (R_hat 9 entries, Omega_hat, theta_hat, theta_f) of the current state; None for PD/PID."""
        if self.name != "l1" or self.state is None:
            return None
        if self.fast:
            x = self.state
            return tuple(x[:9]), tuple(x[9:12]), tuple(x[12:15]), tuple(x[15:18])
        st = self.state
        f = lambda a: tuple(float(v) for v in np.asarray(a, dtype=float).reshape(-1))
        return f(st.R_hat), f(st.Omega_hat), f(st.theta_hat), f(st.theta_f)


_NAN3 = (math.nan, math.nan, math.nan)
_Z12 = [0.0] * 12  # the unused HIL_ACTUATOR_CONTROLS channels
_Z3 = (0.0, 0.0, 0.0)
_LEVEL_F = (0.0, 0.0, -1.0)  # a thrust direction for level attitude (failsafe)


# --- one tick ----------------------------------------------------------------------------------


def _f3(v) -> tuple[float, float, float]:
    return float(v[0]), float(v[1]), float(v[2])


@dataclass(frozen=True)
class Setpoint:
    """A decoded thrust-vector setpoint: t s (sender's time), F N (inertial), psi rad, Omega_d
    rad/s, dOmega_d rad/s^2 (body of R_d), each vector 3 floats; R_d (recomputed onboard from F
    and psi) 9 entries row-major."""

    t: float
    F: tuple[float, float, float]
    psi: float
    Omega_d: tuple[float, float, float]
    dOmega_d: tuple[float, float, float]
    R_d: tuple

    @staticmethod
    def make(t: float, F, psi: float, Omega_d, dOmega_d) -> "Setpoint":
        F = _f3(F)
        psi = float(psi)
        return Setpoint(float(t), F, psi, _f3(Omega_d), _f3(dOmega_d), R_d_from_thrust_fast(F, psi))

    def is_finite(self) -> bool:
        return math.isfinite(self.t + self.psi) and all(
            math.isfinite(v) for v in (*self.F, *self.Omega_d, *self.dOmega_d))


@dataclass
class TickOut:
    """What one tick decided: rotor thrusts T (N, 4) or None (motors safe), the mode, the
    state-machine events, the telemetry fields (None when the controller did not run)."""

    T: tuple[float, float, float, float] | None
    mode: sm.Mode
    events: list
    tel: dict | None
    acks: list


_OFF, _IDLE, _TRACK, _DESCEND = sm.Mode.OFF, sm.Mode.IDLE, sm.Mode.TRACK, sm.Mode.DESCEND
_MODE_OF, _FLYING = sm.MODE_OF, sm.State.FLYING


class OnboardCore:
    """The onboard tick without I/O: estimator, setpoint handling, state machine, law, mixer.

    The hot state is kept in plain floats: the estimator as an `estimator.FastState` (`est` gives
    the `EstimatorState` view), rotations as 9 entries row-major."""

    def __init__(self, cfg: OnboardConfig, vehicle: Vehicle, truth_attitude: bool = False) -> None:
        self.cfg = cfg
        self.vehicle = vehicle
        self.truth_attitude = truth_attitude
        self.ctl = Controller(cfg.controller, getattr(cfg, cfg.controller), vehicle)
        self.jit = est.enable_jit()  # numba-compiled float kernels when available (same results)
        if self.ctl.compiled is not None:
            self.jit = self.ctl._l1f.enable_jit() and self.jit
        self.x_est: est.FastState | None = None
        self.sm = sm.SmState()
        self.sp: Setpoint | None = None
        self.mocap_R: tuple | None = None  # 9 entries row-major
        self.mocap_t = -math.inf
        self.f_hover = vehicle.m * vehicle.g  # N, learned from flight (vertical thrust in TRACK)
        self.vz = 0.0  # m/s, failsafe vertical velocity (integrated accelerometer, NED: + down)
        self.vz_int = 0.0
        self.spool_t: float | None = None  # land detector: when the thrust ramp-down began (s)
        self.still_t: float | None = None  # land detector: since when the descending vehicle is still (s)
        self.touchdown = False  # the land detector's verdict, for the next tick's state machine
        self.prev_mode = sm.Mode.OFF
        self.n_rejected_setpoints = 0
        self.sp_gate = NewestGate()  # newest setpoint by its time (protocols.freshness)
        self.mocap_gate = NewestGate()
        self.pending_events: list[sm.Event] = []  # from inputs between ticks, reported by the next tick
        self.n_bad_outputs = 0  # ticks whose law output was non-finite
        self._bad_streak = False
        self._last_T: tuple | None = None
        self._sp_trust = 1.0
        self._idle_T = vehicle.T_min + cfg.idle_thrust * (vehicle.T_max - vehicle.T_min)
        self._f_max = 4.0 * vehicle.T_max

    @property
    def est(self) -> est.EstimatorState | None:
        """The estimator state (numpy view of the float state the tick keeps)."""
        return None if self.x_est is None else est.from_fast(self.x_est)

    def _acc_trust(self) -> float:
        """How much the accelerometer may correct tilt: 1 when the commanded acceleration
        a = g e3 + F/m is ~0, falling to 0 at `acc_trust_accel` m/s^2 (accelerating, the
        accelerometer sees the thrust axis, not gravity); 1 without a setpoint (on the ground)."""
        if self.sp is None or self.sm.state is not _FLYING:  # mode TRACK
            return 1.0
        return self._sp_trust

    def _trust_of(self, F) -> float:
        v = self.vehicle
        ax, ay, az = F[0] / v.m, F[1] / v.m, F[2] / v.m + v.g
        a = math.sqrt(ax * ax + ay * ay + az * az)
        return max(0.0, 1.0 - a / self.cfg.acc_trust_accel)

    # inputs between ticks
    def on_setpoint(self, sp: Setpoint) -> bool:
        if not sp.is_finite():
            self.n_rejected_setpoints += 1
            return False
        verdict = self.sp_gate.admit(sp.t)
        if verdict == STALE:
            return False  # older or duplicate (WiFi reorders)
        if verdict == RESYNC:  # the stream ran behind a future-stamped setpoint: follow the stream again
            self._note(sp.t, "setpoint times went back: following the stream again", sm.SEV_WARNING)
        self.sp = sp
        self._sp_trust = self._trust_of(sp.F)  # _acc_trust of this setpoint, once
        return True

    def on_mocap(self, t: float, q) -> None:
        """A mocap attitude quaternion (w, x, y, z) captured at t s."""
        if len(q) == 4 and math.isfinite(t + q[0] + q[1] + q[2] + q[3]):
            verdict = self.mocap_gate.admit(t)
            if verdict == STALE:
                return
            if verdict == RESYNC:
                self._note(t, "mocap times went back: following the stream again", sm.SEV_WARNING)
            self.mocap_R = quat_to_R_entries(q)
            self.mocap_t = t

    def _note(self, t: float, text: str, severity: int) -> None:
        st = self.sm.state
        self.pending_events.append(sm.Event(t, "input", st, st, text, severity))

    def tick(self, imu: ImuSample | None, t: float, cmds: list[tuple[str, int]], new_setpoint: bool,
             truth: tuple | None = None, want_tel: bool = True) -> TickOut:
        """One 1 kHz tick at time t (s). cmds: (command, MAV_CMD id) pairs received this tick;
        truth: (R (9 entries or 3x3), Omega) for `truth_attitude`; want_tel: build the telemetry
        dict (only on telemetry ticks: it costs as much as the law)."""
        cfg, v = self.cfg, self.vehicle
        imu_ok, imu_nonfinite = False, False
        if imu is not None:
            if not imu.is_finite():
                imu_nonfinite = True
            else:
                if self.x_est is None:
                    psi0 = 0.0
                    if self.mocap_R is not None:
                        psi0 = math.atan2(self.mocap_R[3], self.mocap_R[0])
                    try:
                        s0 = est.init_from_accel(np.asarray(imu.accel, dtype=float), psi0)
                    except ConfigError:
                        s0 = est.init()
                    self.x_est = est.to_fast(s0)
                age = t - self.mocap_t  # (a mocap frame from the future is no fresher than an old one)
                mocap_R = self.mocap_R if -cfg.mocap_timeout <= age <= cfg.mocap_timeout else None
                trust = self._sp_trust if (self.sp is not None and self.sm.state is _FLYING) else 1.0  # _acc_trust
                self.x_est, imu_ok, _, _, _ = est.step_fast(self.x_est, imu.t, imu.gyro, imu.accel, cfg.estimator,
                                                            mocap_R, trust, self.mocap_t)
        acks = []
        cmd = None
        for name, cmd_id in cmds:
            if cmd is None:
                cmd = name
                acks.append((cmd_id, name))
            else:
                acks.append((cmd_id, None))  # one command per tick; the rest are denied
        fresh = new_setpoint and self.sp is not None
        self.sm, events = sm.step_args(self.sm, t, cmd, fresh, imu_ok, imu_nonfinite, self.touchdown, cfg.failsafe)
        self.touchdown = False
        if self.pending_events:
            events = self.pending_events + events
            self.pending_events = []
        mode = _MODE_OF[self.sm.state]
        x = self.x_est
        if x is None or mode == _OFF:
            self.prev_mode = mode
            self._last_T = None
            return TickOut(None, mode, events, None, acks)
        if truth is not None and self.truth_attitude:
            R, Omega = truth
            if len(R) == 3:
                R = tuple(float(a) for a in np.asarray(R, dtype=float).reshape(-1))
            Omega = _f3(Omega)
        else:
            R, Omega = x.R, x.Omega
        if mode == _IDLE:
            T = self._idle_T
            self.prev_mode = mode
            self._last_T = None
            return TickOut((T, T, T, T), mode, events, None, acks)
        if mode != self.prev_mode and self.prev_mode in (_OFF, _IDLE):
            self.ctl.reset(R, Omega)
        sp = self.sp
        if mode == _TRACK and sp is not None:
            tau = min(max(t - sp.t, 0.0), cfg.setpoint_hold_max)
            o0, o1, o2 = sp.Omega_d
            dOmega_d = a0, a1, a2 = sp.dOmega_d
            Omega_d = (o0 + tau * a0, o1 + tau * a1, o2 + tau * a2)
            if tau > 0:  # R_d exp(int Omega_d) over tau, the setpoint's feed-forward
                h = 0.5 * tau * tau
                R_d = matmul_entries(sp.R_d, exp_entries(o0 * tau + h * a0, o1 * tau + h * a1, o2 * tau + h * a2))
            else:
                R_d = sp.R_d
            F0, F1, F2 = sp.F
            f = -(F0 * R[2] + F1 * R[5] + F2 * R[8])  # eq:f, f = -F . R e3
            # learn the hover thrust (vertical thrust, low-passed over ~1 s) for the failsafe
            self.f_hover += 1e-3 * (f * R[8] - self.f_hover)
            self.vz, self.vz_int = 0.0, 0.0
        else:  # HOLD or DESCEND: level attitude at the current heading, vertical-velocity loop
            if mode != self.prev_mode:
                self.vz, self.vz_int, self.spool_t, self.still_t = 0.0, 0.0, None, None
            psi = math.atan2(R[3], R[0])
            R_d = R_d_from_thrust_fast(_LEVEL_F, psi)
            Omega_d = dOmega_d = _Z3
            a_z = 0.0
            if imu_ok:
                ac = imu.accel
                a_z = (R[6] * ac[0] + R[7] * ac[1] + R[8] * ac[2]) + G  # NED vertical acceleration
                self.vz += a_z * DT
            v_des = cfg.descent_rate if mode == _DESCEND else 0.0
            err = v_des - self.vz
            self.vz_int += err * DT
            a_cmd = cfg.k_vz * err + cfg.k_vz_i * self.vz_int  # m/s^2, down positive
            f = (self.f_hover - v.m * a_cmd) / max(R[8], 0.5)
            if mode == _DESCEND:  # the land detector (OnboardConfig)
                still = imu_ok and abs(self.vz) < cfg.touchdown_still_vz and abs(a_z) < cfg.touchdown_fall
                if not still:
                    self.still_t = None
                elif self.still_t is None:
                    self.still_t = t
                if a_z < -cfg.touchdown_jolt or (  # contact: the descent's velocity was arrested
                        self.spool_t is None and self.still_t is not None and t - self.still_t >= cfg.touchdown_still):
                    if self.spool_t is None:
                        self.spool_t = t
                    self.vz, self.vz_int = 0.0, 0.0
                elif self.spool_t is not None and a_z > cfg.touchdown_fall:  # falling: not on the ground
                    self.spool_t, self.still_t, self.vz, self.vz_int = None, None, 0.0, 0.0
                if self.spool_t is not None:
                    ramp = 1.0 - (t - self.spool_t) / cfg.touchdown_spool
                    f = min(f, self.f_hover * max(ramp, 0.0))
                    self.touchdown = ramp <= 0.0
        f = min(max(f, 0.0), self._f_max)
        M = self.ctl.step(R, Omega, R_d, Omega_d, dOmega_d)
        M0, M1, M2 = M
        if not (math.isfinite(f) and math.isfinite(M0) and math.isfinite(M1) and math.isfinite(M2)):
            # `# not in paper`: hold the previous tick's motor command (none yet: motors safe) and
            # restart the law from the current estimate; reported once per streak of such ticks
            self.n_bad_outputs += 1
            if not self._bad_streak:
                events.append(sm.Event(t, "fault", self.sm.state, self.sm.state,
                                       "non-finite control output: previous motor command held, law restarted",
                                       sm.SEV_CRITICAL))
            self._bad_streak = True
            self.ctl.reset(R, Omega)
            self.prev_mode = mode
            return TickOut(self._last_T, mode, events, None, acks)
        self._bad_streak = False
        T = self._last_T = mix_fast(f, M0, M1, M2, v)
        self.prev_mode = mode
        tel_d = _telemetry(self.ctl, R, Omega, R_d, Omega_d, M, f) if want_tel else None
        return TickOut(T, mode, events, tel_d, acks)


def _norm3(a) -> float:
    return math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])


def _telemetry(ctl: Controller, R, Omega, R_d, Omega_d, M, f: float) -> dict:
    """GEOL1_L1_TELEMETRY fields: errors true vs desired (eq:eRdef, eq:eOmdef, eq:att_config_error)
    and, for L1, reference vs desired (hat) and true vs reference (tilde), theta_hat, theta_f.
    Rotations 9 entries row-major (geol1.so3's *_entries twins)."""
    z3 = [0.0, 0.0, 0.0]
    e_Om = e_Omega_entries(R, Omega, R_d, Omega_d)
    q_d = list(quat_from_entries(*R_d))
    d = dict(Psi=Psi_entries(R, R_d), e_R=list(e_R_entries(R, R_d)), e_Omega=list(e_Om),
             e_Omega_norm=_norm3(e_Om), theta_hat=z3, theta_f=z3, Psi_hat=0.0, Psi_tilde=0.0,
             e_R_tilde=z3, e_Omega_tilde=z3, e_Omega_hat_norm=0.0, e_Omega_tilde_norm=0.0,
             q_hat=q_d, Omega_hat=z3)
    ref = ctl.reference_model()
    if ref is not None:
        R_hat, Om_hat, th, tf = ref
        e_Om_t = e_Omega_entries(R, Omega, R_hat, Om_hat)
        e_Om_h = e_Omega_entries(R_hat, Om_hat, R_d, Omega_d)
        d.update(theta_hat=list(th), theta_f=list(tf), Psi_hat=Psi_entries(R_hat, R_d), Psi_tilde=Psi_entries(R, R_hat),
                 e_R_tilde=list(e_R_entries(R, R_hat)), e_Omega_tilde=list(e_Om_t),
                 e_Omega_hat_norm=_norm3(e_Om_h), e_Omega_tilde_norm=_norm3(e_Om_t),
                 q_hat=list(quat_from_entries(*R_hat)), Omega_hat=list(Om_hat))
    d.update(q_d=q_d, M=[float(a) for a in M], f=float(f), controller=CONTROLLER_ID[ctl.name])
    return d


def command_name(msg: Any) -> str | None:
    """COMMAND_LONG -> 'arm' | 'disarm' | 'kill' | 'land' | None (unsupported)."""
    c = int(msg.command)
    if c == MAV_CMD_COMPONENT_ARM_DISARM:
        if float(msg.param1) >= 0.5:
            return "arm"
        return "kill" if int(round(float(msg.param2))) == FORCE_MAGIC else "disarm"
    if c == MAV_CMD_DO_FLIGHTTERMINATION and float(msg.param1) >= 0.5:
        return "kill"
    if c == MAV_CMD_NAV_LAND:
        return "land"
    return None


# --- lockstep bookkeeping ------------------------------------------------------------------------


class ArrivalTracker:
    """Which of one peer's control frames have *reached* this process (before link emulation).

    The peer (ground) stamps its onboard-bound frames with consecutive MAVLink header sequence
    numbers (its own codec, starting at 0) and sends its GEOL1_THRUST_SETPOINT last in each of its
    ticks. `complete_t` is the publish time of the newest setpoint such that every frame up to it
    has arrived, on any key: then nothing the peer sent at or before that time is still in
    flight, whatever the transport reordered across keys. Thread-safe (zenoh may deliver from
    its own threads).
    """

    def __init__(self, marker_msgid: int) -> None:
        from geol1.protocols.codec import frame_intact

        self._intact = frame_intact
        self.marker = marker_msgid
        self.next_seq = 0
        self.early: dict[int, tuple[float, bool]] = {}
        self.complete_t = -math.inf
        self.arrived = 0
        self._lock = threading.Lock()

    def note(self, frame: bytes, t_pub: float) -> None:
        # only intact frames (their decoder counts the rest as malformed and drops them): a
        # garbage frame's "sequence number" taken as the peer's wedged the lockstep for good
        if not self._intact(frame):
            return
        seq = frame[4]
        is_marker = (frame[7] | (frame[8] << 8) | (frame[9] << 16)) == self.marker
        with self._lock:
            self.arrived += 1
            self.early[seq] = (t_pub, is_marker)
            while self.next_seq in self.early:
                tp, mk = self.early.pop(self.next_seq)
                if mk and tp > self.complete_t:
                    self.complete_t = tp
                self.next_seq = (self.next_seq + 1) % 256


class TrackedLink:
    """A `LinkEmulator` that first tells an `ArrivalTracker` about every frame offered to it."""

    def __init__(self, emu: Any, tracker: ArrivalTracker) -> None:
        self.emu = emu
        self.tracker = tracker

    def send(self, item: tuple[str, bytes, float], t_send: float) -> bool:
        self.tracker.note(item[1], item[2])
        return self.emu.send(item, t_send)

    def pending(self) -> int:
        return self.emu.pending()

    def next_due(self) -> float | None:
        return self.emu.next_due()

    def pop_due(self, t_now: float) -> list:
        return self.emu.pop_due(t_now)

    def __getattr__(self, name: str) -> Any:
        return getattr(self.emu, name)


class NodeClock:
    """A settable clock for one node's subscriptions (sim time in lockstep; any direction)."""

    def __init__(self, t: float = 0.0, wall: bool = False) -> None:
        self.t = t
        self.wall = wall

    def __call__(self) -> float:
        return time.time() if self.wall else self.t


# --- the SIL backend ------------------------------------------------------------------------------


def _frac(x: float, T_max: float) -> float:
    """A rotor thrust as the command fraction of T_max in [0, 1] (non-finite: 0)."""
    if x != x or x in (math.inf, -math.inf):
        return 0.0
    u = x / T_max
    return 0.0 if u < 0.0 else (1.0 if u > 1.0 else u)


class SilBackend:
    """`Backend` over the bus: HIL_SENSOR in (FIFO: every sample), HIL_ACTUATOR_CONTROLS out."""

    def __init__(self, node: Any, vehicle: Vehicle, recorder: Any = None, lockstep: bool = True) -> None:
        from geol1.protocols import mavlink_geol1 as dialect

        self.node = node
        self.vehicle = vehicle
        self.rec = recorder
        self.imu_sub = node.subscribe("HIL_SENSOR", "plant", latest=not lockstep)
        self._Act = dialect.MAVLink_hil_actuator_controls_message
        self._Sensor = dialect.MAVLink_hil_sensor_message
        self.key = node.bus.key("HIL_ACTUATOR_CONTROLS")
        self.t = 0.0
        self.sim_time = lockstep
        self.wall_clock = False  # its time is the plant's (sim) time, even in real-time runs
        self.shared_clock = True  # ... which the ground's stamps (mocap time) are in too: no TIMESYNC

    def clock(self) -> float:
        return self.t

    def read_imu(self, timeout: float) -> ImuSample | None:
        # HIL_SENSOR's leading fields: time_usec, xacc, yacc, zacc, xgyro, ygyro, zgyro
        if timeout <= 0:  # (the nodes' path: the frame's values, no message object)
            n_bad = self.imu_sub.stats.invalid
            v = self.imu_sub.poll_values(self._Sensor)
            if v is None and self.imu_sub.stats.invalid > n_bad:
                # the plant's next sample arrived non-finite (dropped by the codec as invalid):
                # the tick runs on a NaN sample -> motors safe + STATUSTEXT (the IMU
                # failsafe); in lockstep the run goes on instead of waiting for ever, in real time
                # the failsafe fires instead of the sample vanishing without a word (QA)
                us = int(round(self.t * 1e6)) + 1000
                self.t = us * 1e-6
                return _tnew(ImuSample, (self.t, _NAN3, _NAN3, round(us / 1000.0)))
        else:
            m = self.imu_sub.recv(timeout)
            v = None if m is None else (m.time_usec, m.xacc, m.yacc, m.zacc, m.xgyro, m.ygyro, m.zgyro)
        if v is None:
            return None
        us = int(v[0])
        self.t = us * 1e-6
        return _tnew(ImuSample, (us * 1e-6, (v[4], v[5], v[6]), (v[1], v[2], v[3]), round(us / 1000.0)))

    def _send(self, u: list[float], tick: int, armed: bool) -> None:
        us = max(tick, 0) * 1000
        frame = self.node.codec.encode_fields(self._Act, us, u + _Z12, MAV_MODE_FLAG_SAFETY_ARMED if armed else 0, 0)
        t_pub = us * 1e-6
        self.node.bus.publish(self.key, frame, t_pub)
        if self.rec is not None:
            self.rec.record(self.key, frame, int(round(t_pub * 1e9)) if self.sim_time else None, int(round(t_pub * 1e9)))

    def write_thrusts(self, T: tuple[float, float, float, float], tick: int = -1) -> None:
        Tm = self.vehicle.T_max
        T0, T1, T2, T3 = T
        self._send([_frac(T0, Tm), _frac(T1, Tm), _frac(T2, Tm), _frac(T3, Tm)], tick, True)

    def motors_safe(self, tick: int = -1) -> None:
        self._send([0.0, 0.0, 0.0, 0.0], tick, False)

    def close(self) -> None:
        pass


# --- the process shell ----------------------------------------------------------------------------


class OnboardNode:
    """The onboard process around `OnboardCore`: subscriptions, link emulation, lockstep, logging.

    `pump()` does at most one tick and returns whether it did; it never blocks, so the same node
    runs in its own OS process (a loop around pump) or beside the others in one process over the
    in-process bus (tools/sil.py's scheduler).

    Lockstep (sim time): the tick k of an IMU sample waits until the ground's frames of every
    ground tick before k have reached this process (ArrivalTracker), then lets the link emulator
    (seeded, sim time) deliver what is due by (k - 1/2) ms. Hence the same inputs, the same
    outputs, whatever the transport's timing.
    """

    GROUND_PERIOD = 8  # ticks between ground setpoints (125 Hz): the default of `ground_period`

    def __init__(self, bus: Any, cfg: OnboardConfig, vehicle: Vehicle, *, lockstep: bool,
                 link: Any = None, recorder: Any = None, truth_attitude: bool = False,
                 codec: Any = None, ground_period: int = GROUND_PERIOD, key: Any = None) -> None:
        # the scenario's [ground] period (ticks): the lockstep waits for the ground's frames of
        # each of its ticks (QA: a ground at period 12 or 16 stalled every lockstep run)
        self.ground_period = int(ground_period)
        from geol1.protocols import mavlink_geol1 as dialect
        from geol1.protocols.bus import Node
        from geol1.protocols.codec import MSG_CLASSES, Codec

        self.bus = bus
        self._text_id = 0  # STATUSTEXT id of the last chunked text (1..65535)
        self._heard: set[str] = set()  # start-up: processes whose HEARTBEAT arrived
        self.node = Node(bus, codec or Codec(system_id=1, component_id=1))
        # with a signing key (`--key`, codec.SigningKey): the ground's and the GCS's commands and
        # setpoints are received through signing codecs, which require them signed (codec.SIGNED_MSGS).
        # One codec per key: MAVLink's replay check wants each sender's timestamps in order, which
        # holds per key (an ordered stream) but not across keys (a command signed before a setpoint
        # of the same tick was read after it: "replayed"). They only decode (this process's frames
        # keep one sequence); the plant's IMU keeps the fast unsigned path.
        self.signing = key is not None

        def rx_node():
            return self.node if key is None else Node(bus, Codec(system_id=1, component_id=1, key=key))
        self.cfg = cfg
        self.vehicle = vehicle
        self.lockstep = lockstep
        self.rec = recorder
        self.core = OnboardCore(cfg, vehicle, truth_attitude)
        self.clock = NodeClock(0.0, wall=not lockstep)
        self.backend = SilBackend(self.node, vehicle, recorder, lockstep)
        self.tracker = ArrivalTracker(MSG_CLASSES["GEOL1_THRUST_SETPOINT"].id)
        self.links: list[Any] = []

        def emulated(name: str, latest: bool):
            lk = link(f"ground->onboard/{name}") if link is not None else None
            if lk is not None and lockstep:
                lk = TrackedLink(lk, self.tracker)
            elif lk is None and lockstep:
                raise ValueError("lockstep needs a link emulator (the ideal profile at least)")
            if lk is not None:
                self.links.append(lk)
            s = rx_node().subscribe(name, "ground", latest=latest, link=lk)
            s.sub.clock = self.clock
            return s

        self.sp_sub = emulated("GEOL1_THRUST_SETPOINT", True)
        self.mocap_sub = emulated("ATT_POS_MOCAP", True)
        self.cmd_sub = emulated("COMMAND_LONG", False)
        # the links' fixed delay in ticks: no ground frame is due sooner after it was sent
        self.lookahead_ticks = min((lk.profile.delay_ms for lk in self.links), default=0.0) * 1e-3 / DT
        self.ground_held_ticks = 0  # lockstep ticks that had to wait for the ground's frames
        self._held_tick = -1
        self.gcs_cmd_sub = rx_node().subscribe("COMMAND_LONG", "gcs", latest=False)
        self.truth_sub = self.node.subscribe("HIL_STATE_QUATERNION", "plant", latest=False) if truth_attitude else None
        self.hb_sub = self.node.subscribe("HEARTBEAT", "*", latest=False, bound=HB_BOUND)
        self._truth: dict[int, tuple] = {}
        self._keys: dict[str, str] = {}  # message name -> this process's key
        self._M = dialect
        self.pending: ImuSample | None = None
        self.ground_alive = True
        self.ticks = 0
        self.k = -1
        self.events: list = []
        self.peers = 0
        self.clash: str | None = None  # a peer runs the other time mode (keys.mode_clash)
        self._mode_bit = LOCKSTEP_BIT if lockstep else 0
        self.n_stale = 0
        self.stats = LoopStats()
        self.done = False
        # the ground's clock (TIMESYNC, protocols.timesync) when the backend has its own clock (a
        # real vehicle); decided at the first tick, the backend being swappable until then
        self.sync: TimeSync | None = None
        self._sync_decided = False
        self._sync_said = False
        self._hw_events: Any = None  # the backend's take_events() (onboard.hw), if it has one
        self.mocap_unsynced = 0  # mocap frames not used: no clock offset to the ground yet
        self.ts_sub = self.node.subscribe("TIMESYNC", "ground", latest=False, bound=HB_BOUND)
        self._ground_lost_wall: float | None = None  # time.monotonic() when its token went
        self._ground_gone_said = False
        bus.watch_alive(f"geol1/{bus.vehicle}/ground/alive", self._on_alive)

    def _on_alive(self, key: str, alive: bool) -> None:
        self.ground_alive = alive
        self._ground_lost_wall = None if alive else time.monotonic()

    # --- publishing with logging ---
    def publish(self, msg: Any, t_pub: float | None) -> None:
        self._publish_frame(msg.msgname, self.node.codec.encode(msg), t_pub)

    def publish_fields(self, cls: type, t_pub: float | None, *values: Any) -> None:
        """`publish(cls(*values), t_pub)` without the message object (Codec.encode_fields)."""
        self._publish_frame(cls.msgname, self.node.codec.encode_fields(cls, *values), t_pub)

    def _publish_frame(self, name: str, frame: bytes, t_pub: float | None) -> None:
        key = self._keys.get(name)
        if key is None:
            key = self._keys[name] = self.bus.key(name)
        self.bus.publish(key, frame, t_pub)
        if t_pub is None:
            t_pub = self.core.sm.last_imu
        if self.rec is not None:
            self.rec.record(key, frame, int(round(t_pub * 1e9)) if self.lockstep else None, int(round(t_pub * 1e9)))

    def statustext(self, severity: int, text: str, t: float | None) -> None:
        """An event's text as STATUSTEXT, in MAVLink 2 chunks when longer than 50 bytes
        (protocols.statustext; it was cut at 50, losing the reason)."""
        self._text_id = self._text_id % 0xFFFF + 1
        for part, msg_id, seq in chunks(text, self._text_id):
            self.publish(self._M.MAVLink_statustext_message(severity, part, msg_id, seq), t)

    def heartbeat(self, t: float) -> None:
        while self.hb_sub.poll() is not None:  # the peers' (in flight: read only to keep the queue short)
            pass
        st = self.core.sm.state
        base = MAV_MODE_FLAG_SAFETY_ARMED if self.core.sm.armed else 0
        self.publish(self._M.MAVLink_heartbeat_message(2, 0, base, self.peers | self._mode_bit, MAV_STATE[st], 3), t)

    def heard(self) -> set[str]:
        """The processes whose HEARTBEAT reached this one during start-up."""
        return set(self._heard)

    def startup_heartbeat(self) -> None:
        """Before the first tick (wall clock): who this process has heard from (custom_mode bits)."""
        while (m := self.hb_sub.poll()) is not None:
            who = self.hb_sub.last.key.split("/")[2]
            if who != self.bus.process:
                self._heard.add(who)
                self.clash = self.clash or mode_clash(who, int(m.custom_mode), self.lockstep)
            bit = PEER_BITS.get(who, 0)
            # the plant's bit only once zenoh routes this process's actuator frames to a
            # subscriber (sim_plant.node.PlantNode.peers_ready: no frame lost at tick 0)
            if bit != PEER_BITS["plant"] or self.bus.matched(self.bus.key("HIL_ACTUATOR_CONTROLS")):
                self.peers |= bit
        frame = self.node.codec.encode(self._M.MAVLink_heartbeat_message(2, 0, 0, self.peers | self._mode_bit, 3, 3))
        self.bus.publish(self.bus.key("HEARTBEAT"), frame, -1.0)  # negative: before the run (not flight data)

    def _ground_ready(self, k: int) -> bool:
        """Lockstep: may tick k run, as far as the ground's frames go? At tick k the emulators
        deliver what is due by (k - 1/2) ms, and no frame is delivered sooner than the links'
        fixed delay after it was sent (`lookahead_ticks`: LinkProfile.delay_ms, a floor of the
        model), so every frame the ground published up to (k - 1/2) ms - lookahead must have
        reached this process; later ones cannot be due yet (conservative parallel simulation's
        lookahead, Chandy & Misra). With the ideal link that is the ground's last tick before k;
        with `wifi` (1 ms) the one before that, so the onboard no longer waits for a setpoint
        the ground is still computing. The same frames are due at every tick either way."""
        if not self.lockstep:
            return True
        if not self.ground_alive:  # (QA: a killed ground left a hand-run lockstep waiting for ever)
            if time.monotonic() - self._ground_lost_wall < GROUND_GONE_GRACE_S:
                return self._ground_frames_ready(k)  # its last frames may still be on the way
            if not self._ground_gone_said:
                self._ground_gone_said = True
                print(f"onboard: the ground went away at t = {k * DT:.3f} s: the lockstep goes on without "
                      f"its frames (the setpoint failsafe holds, then lands)", file=sys.stderr, flush=True)
            return True
        return self._ground_frames_ready(k)

    def _ground_frames_ready(self, k: int) -> bool:
        j_last = math.floor((k - 0.5 - self.lookahead_ticks) / self.ground_period + 1e-9) * self.ground_period
        if j_last < 0:
            return True
        return self.tracker.complete_t >= j_last * DT - 1e-7

    def pump(self) -> bool:
        if self.pending is None:
            self.pending = self.backend.read_imu(0.0)
            if self.pending is None:
                if not self.lockstep:
                    self._watch_imu()
                return False
            self._last_imu_wall = time.monotonic()
        imu = self.pending
        k = imu.tick
        if not self._ground_ready(k):
            for s in (self.sp_sub, self.mocap_sub, self.cmd_sub):
                s.sub._service()  # pull what the transport holds into the emulators (tracker sees it)
            if not self._ground_ready(k):
                if self._held_tick != k:  # lockstep diagnostics: ticks that waited for the ground
                    self._held_tick = k
                    self.ground_held_ticks += 1
                return False
        truth = None
        if self.truth_sub is not None:
            while k not in self._truth:
                m = self.truth_sub.poll()
                if m is None:
                    return False
                self._truth[int(round(m.time_usec / 1000))] = (
                    quat_to_R_entries(m.attitude_quaternion), (m.rollspeed, m.pitchspeed, m.yawspeed))
            truth = self._truth.pop(k)
            for kk in [kk for kk in self._truth if kk < k]:
                del self._truth[kk]
        self.pending = None
        t0 = time.perf_counter()
        t = k * DT
        if self.lockstep:
            self.clock.t = t - 0.5 * DT
        self._tick(imu, k, t, truth)
        self.stats.exec(time.perf_counter() - t0)
        return True

    def _watch_imu(self) -> None:
        """Real time: no IMU sample for longer than the failsafe's imu_timeout (wall clock) -> run
        the state machine without a sample (it turns the motors off and reports)."""
        last = getattr(self, "_last_imu_wall", None)
        if last is None or not self.core.sm.armed or not getattr(self.backend, "wall_clock", True):
            return  # SIL: the plant is the clock; a stalled plant stalls the physics too
        gap = time.monotonic() - last
        if gap > self.cfg.failsafe.imu_timeout:
            t = self.core.sm.last_imu + gap
            out = self.core.tick(None, t, [], False, None, want_tel=False)
            if out.T is None:
                self.backend.motors_safe(self.k)
            for e in out.events:
                self.events.append(e)
                if e.severity is not None:
                    self.statustext(e.severity, e.text(), None)

    def _timesync(self, k: int, t: float) -> None:
        """A real vehicle: the onboard's time is its own, the ground stamps in the mocap stream's.
        TIMESYNC requests at 10 Hz, replies into `self.sync` (protocols.timesync); said once when
        first synchronised, warned once when 3 s pass without."""
        sync = self.sync
        while (m := self.ts_sub.poll()) is not None:
            if m.tc1 != 0:
                sync.reply(int(m.tc1), int(m.ts1), t)
        if k % 100 == 0:
            self.publish(self._M.MAVLink_timesync_message(0, sync.request(t)), t)
        if sync.synced and self._sync_said is not True:
            self._sync_said = True
            self.statustext(6, f"onboard: clock synchronised with the ground (offset {sync.offset:.6f} s, "
                               f"round trip {sync.rtt * 1e3:.1f} ms)", t)
        elif not sync.synced and self._sync_said is False and self.ticks >= 3000:
            self._sync_said = None
            self.statustext(4, "onboard: no TIMESYNC reply from the ground in 3 s: its mocap is not used and "
                               "setpoints are taken as fresh (no extrapolation) until one arrives", t)

    def _tick(self, imu: ImuSample, k: int, t: float, truth) -> None:
        core = self.core
        new_sp = False
        if not self._sync_decided:  # (the backend is swappable until the first tick)
            self._sync_decided = True
            if not getattr(self.backend, "shared_clock", False):
                self.sync = TimeSync()
            self._hw_events = getattr(self.backend, "take_events", None)
        sync = self.sync
        if sync is not None:
            self._timesync(k, t)
        while (m := self.mocap_sub.poll()) is not None:  # (poll, not drain: no list per tick)
            t_m = m.time_usec * 1e-6 if sync is None else sync.to_local(m.time_usec * 1e-6)
            if t_m is None:
                self.mocap_unsynced += 1
            else:
                core.on_mocap(t_m, m.q)
        while (m := self.sp_sub.poll()) is not None:
            t_sp = m.time_usec * 1e-6 if sync is None else sync.to_local(m.time_usec * 1e-6)
            sp = Setpoint.make(t if t_sp is None else t_sp, m.F, m.psi, m.Omega_d, m.dOmega_d)
            new_sp = core.on_setpoint(sp) or new_sp
        cmds = []
        senders = []  # (sysid, compid) of each command: its COMMAND_ACK is addressed to it
        if self._hw_events is not None and self.backend.killed and core.sm.armed:
            cmds.append(("kill", -1))  # the RC kill switch cut the motors: the state machine follows
            senders.append((0, 0))
        for sub in (self.cmd_sub, self.gcs_cmd_sub):
            first = sub.poll()
            if first is None:
                continue
            for m in [first, *sub.drain()]:  # all of this tick's commands first, then the acks
                name = command_name(m)
                to = (m.get_srcSystem(), m.get_srcComponent())
                if name is None:
                    self._ack(int(m.command), MAV_RESULT_UNSUPPORTED, t, to)
                else:
                    cmds.append((name, int(m.command)))
                    senders.append(to)
        tel_tick = k % self.cfg.telemetry_every == 0
        out = core.tick(imu, t, cmds, new_sp, truth, want_tel=tel_tick)
        if out.T is None:
            self.backend.motors_safe(k)
        else:
            self.backend.write_thrusts(out.T, k)
        for (cmd_id, name), to in zip(out.acks, senders):
            if cmd_id < 0:
                continue  # the backend's own (RC kill): nobody to acknowledge
            ok = name is not None and not any(e.kind == "refused" for e in out.events)
            self._ack(cmd_id, MAV_RESULT_ACCEPTED if ok else MAV_RESULT_DENIED, t, to)
        if self._hw_events is not None:  # the hardware's own news (IMU fallback, RC kill, ...): logged, said
            st = core.sm.state
            for sev, text in self._hw_events():
                out.events.append(sm.Event(t, "fault" if sev <= sm.SEV_ERROR else "hardware", st, st, text, sev))
        for e in out.events:
            self.events.append(e)
            if e.severity is not None:
                self.statustext(e.severity, e.text(), t)
        if tel_tick and out.tel is not None:
            d = out.tel
            self.publish_fields(
                self._M.MAVLink_geol1_l1_telemetry_message, t,
                k * 1000, d["theta_hat"], d["theta_f"], d["Psi"], d["Psi_hat"], d["Psi_tilde"], d["e_R"],
                d["e_Omega"], d["e_R_tilde"], d["e_Omega_tilde"], d["e_Omega_norm"], d["e_Omega_hat_norm"],
                d["e_Omega_tilde_norm"], d["q_hat"], d["Omega_hat"], d["q_d"], d["M"], d["f"],
                d["controller"])
        if tel_tick and core.x_est is not None:
            q = quat_from_entries(*core.x_est.R)
            Om = core.x_est.Omega
            self.publish_fields(self._M.MAVLink_attitude_quaternion_message, t,
                                int(k), q[0], q[1], q[2], q[3], float(Om[0]), float(Om[1]), float(Om[2]),
                                [0.0, 0.0, 0.0, 0.0])
        if k % 1000 == 0:
            self.heartbeat(t)
            if k > 0:
                if not self.lockstep:  # wall-clock figures would make a lockstep log irreproducible
                    self.publish(self.stats.timing_msg(self._M, k, "onboard"), t)
                self.publish(self.sp_sub.link_stats(k * 1000), t)
        self.k = k
        self.ticks += 1

    def _ack(self, cmd_id: int, result: int, t: float, to: tuple[int, int] = (0, 0)) -> None:
        """COMMAND_ACK addressed to the command's sender (target_system, target_component)."""
        self.publish(self._M.MAVLink_command_ack_message(cmd_id, result, 0, 0, to[0], to[1]), t)

    def link_dropped(self) -> int:
        return int(sum(getattr(lk, "counters").dropped for lk in self.links))

    def summary(self) -> dict:
        return {
            "ticks": self.ticks,
            "failsafe_events": [e.text() for e in self.events if e.kind in ("failsafe", "kill", "fault")],
            "events": [f"{e.t:.3f} {e.text()}" for e in self.events],
            "state": self.core.sm.state.name,
            "link_dropped_ground_to_onboard": self.link_dropped(),
            "estimator_rejected": 0 if self.core.x_est is None else self.core.x_est.n_rejected,
            "setpoints_rejected_nonfinite": self.core.n_rejected_setpoints,
            "setpoints_stale": self.core.sp_gate.n_stale, "setpoint_resyncs": self.core.sp_gate.n_resync,
            "mocap_stale": self.core.mocap_gate.n_stale, "mocap_resyncs": self.core.mocap_gate.n_resync,
            "nonfinite_outputs": self.core.n_bad_outputs,
            "imu_rx": _rx(self.backend, "imu_sub"), "command_rx": _rx(self, "cmd_sub"),
            "setpoint_rx": _rx(self, "sp_sub"), "mocap_rx": _rx(self, "mocap_sub"),
            "gcs_command_rx": _rx(self, "gcs_cmd_sub"),
            "ground_held_ticks": self.ground_held_ticks,
            "signing": self.signing,  # commands and setpoints required signed (--key)
            **({} if self.sync is None else {"timesync": self.sync.summary(), "mocap_unsynced": self.mocap_unsynced}),
            **self.stats.summary(),
        }


def _rx(owner: Any, name: str) -> dict:
    """A subscription's receive counts (RxStats.as_dict: malformed, invalid, ... frames), or {}."""
    stats = getattr(getattr(owner, name, None), "stats", None)  # (MsgSubscription: decode verdicts)
    return stats.as_dict() if stats is not None else {}


class LoopStats:
    """Execution-time and period statistics of a loop (s in, us out)."""

    def __init__(self, period: float = DT) -> None:
        self.period = period
        self.exec_s: list[float] = []
        self.periods: list[float] = []
        self.misses = 0
        self._last: float | None = None

    def exec(self, dt: float) -> None:
        self.exec_s.append(dt)

    def tick_start(self, now: float) -> None:
        if self._last is not None:
            p = now - self._last
            self.periods.append(p)
            if p > 2.0 * self.period:
                self.misses += 1
        self._last = now

    def timing_msg(self, M: Any, k: int, process: str, window: int = 1000) -> Any:
        """GEOL1_LOOP_TIMING over the last `window` ticks (us); deadline misses since start."""
        e = np.asarray(self.exec_s[-window:] or [0.0]) * 1e6
        p = np.asarray(self.periods[-window:] or [self.period]) * 1e6
        return M.MAVLink_geol1_loop_timing_message(
            k * 1000, process.encode(), 1.0 / self.period, k, self.misses, float(np.percentile(p, 50)),
            float(np.percentile(p, 99)), float(np.percentile(e, 50)), float(np.percentile(e, 99)), float(e.max()))

    def summary(self) -> dict:
        e = np.asarray(self.exec_s) * 1e6
        p = np.asarray(self.periods) * 1e6
        out = {"exec_p50_us": float(np.percentile(e, 50)) if e.size else 0.0,
               "exec_p99_us": float(np.percentile(e, 99)) if e.size else 0.0}
        if p.size:
            out.update(period_p50_us=float(np.percentile(p, 50)), period_p99_us=float(np.percentile(p, 99)),
                       jitter_p99_us=float(np.percentile(np.abs(p - self.period * 1e6), 99)),
                       deadline_misses=self.misses, deadline_miss_ratio=self.misses / max(1, p.size))
        return out


# --- CLI -----------------------------------------------------------------------------------------


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_node_arguments(p)
    p.add_argument("--controller", choices=CONTROLLERS, default=None, help="attitude law (default: scenario's, l1)")
    p.add_argument("--truth-attitude", action="store_true",
                   help="debug: feed the plant's true attitude to the law instead of the estimate")
    p.add_argument("--hw", choices=("sil", "navio2"), default="sil",
                   help="sensors/motors: sil (MAVLink HIL over the bus, default) or navio2 (a real "
                        "Raspberry Pi + Navio2; same as `geol1 navio2`)")
    from geol1.onboard.hw.cli import add_navio2_arguments

    add_navio2_arguments(p.add_argument_group("navio2 (with --hw navio2)"))


def add_node_arguments(p: argparse.ArgumentParser) -> None:
    """Flags every process shares (defined once in geol1.protocols.shell)."""
    from geol1.protocols.shell import add_process_arguments

    add_process_arguments(p)


def link_factory(profile_name: str | None, scenario: Any, seed: int):
    """geol1.protocols.shell.link_factory (kept here for the onboard's callers)."""
    from geol1.protocols.shell import link_factory as _factory

    return _factory(profile_name, scenario, seed)


def run(args: argparse.Namespace) -> int:

    from geol1.protocols.codec import SigningKey
    from geol1.protocols.shell import close_process, open_process, signing_key

    from geol1.scenario import load_scenario

    if getattr(args, "hw", "sil") == "navio2":
        from geol1.onboard.hw.cli import run as run_navio2

        return run_navio2(args)
    sc = load_scenario(args.scenario)
    raw = sc.section("onboard")
    if args.controller:
        raw["controller"] = args.controller
    cfg = config_from_dict(raw)
    _, links = link_factory(args.link, sc, args.seed)
    duration = sc.duration if args.duration is None else args.duration
    secret = signing_key(args)
    bus, rec, stop, out = open_process(args, "onboard", sc.name)
    node = OnboardNode(bus, cfg, sc.vehicle, lockstep=args.lockstep, link=links, recorder=rec,
                       truth_attitude=args.truth_attitude,
                       ground_period=int(sc.section("ground").get("period", OnboardNode.GROUND_PERIOD)),
                       key=None if secret is None else SigningKey(secret))
    rc = 0
    try:
        rc = run_loop(node, duration, stop)
    finally:
        close_process(bus, rec, out, "onboard", node.summary())
    return rc


def run_loop(node: OnboardNode, duration: float, stop: threading.Event) -> int:
    """The process loop: start-up heartbeats until the plant ticks, then pump (busy-poll) to the end."""
    from geol1.protocols.shell import refuse_time_mode_clash

    last_hb = 0.0
    t_wait0 = next_note = time.monotonic()
    while not stop.is_set() and node.pending is None and node.ticks == 0:
        now = time.monotonic()
        if now - last_hb > 0.02:
            node.startup_heartbeat()
            last_hb = now
            if node.clash:  # a peer in the other time mode
                return refuse_time_mode_clash("onboard", node)
        if now - next_note >= 5.0:  # a peer on another machine may not be reachable: say so
            next_note = now
            print(f"onboard: waiting {now - t_wait0:.0f} s for the plant's first IMU frame "
                  f"(heard from: {', '.join(sorted(node.heard())) or 'nobody'})", flush=True)
        if not node.pump():
            time.sleep(2e-4)
    from geol1.protocols.shell import end_code, watch_peer

    n_end = int(round(duration / DT))
    idle = 0
    plant_alive = watch_peer(node.bus, "plant")  # the run ends when the plant (the clock) is gone
    while not stop.is_set() and node.k < n_end and plant_alive():
        if node.pump():
            idle = 0
            node.stats.tick_start(time.perf_counter()) if not node.lockstep else None
        elif node.lockstep:
            # the plant's next IMU sample (or the ground's setpoint) is a transport hop away:
            # poll, yielding the core at every miss to whatever delivers it (sim_plant/node.py)
            os.sched_yield()
        else:
            idle += 1
            # real time: nap at once (the next IMU sample is ~1 ms away, and a spinning
            # process steals the core the plant needs on a 2-core machine)
            if idle > 2:
                time.sleep(5e-5)
    return end_code("onboard", stop.is_set(), node.k >= n_end, node.k * DT, duration)
