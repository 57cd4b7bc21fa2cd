"""Onboard arming state machine and failsafes (pure: frozen state in, state + events out).

    DISARMED --arm--> ARMED --first setpoint--> FLYING --land--> LANDING --touchdown/timeout--> DISARMED
                                                  |                  ^
                     setpoint lost > setpoint_timeout                |
                                                  v                  |
                                           FAILSAFE_HOLD --hold_time-+   (a fresh setpoint recovers to FLYING)

    kill: any state -> DISARMED, motors off at once.
    IMU stale (no sample for imu_timeout) or non-finite: any armed state -> DISARMED, motors off,
    a critical STATUSTEXT. (On hardware that is the only safe answer to a dead attitude sensor.)

The motors turn only in ARMED, FLYING, FAILSAFE_HOLD and LANDING, and the only way out of DISARMED is
an accepted `arm` command (a test fuzzes command sequences to check it). What each state asks of
the motors is `Mode`: OFF (motors safe), IDLE (armed on the ground: minimum thrust), TRACK (the
setpoint), HOLD (level attitude, hover thrust) or DESCEND (level attitude, gentle descent). The
process shell owns time and the bus: it feeds `Inputs` every tick, logs every returned `Event` and
sends the STATUSTEXT those with a `severity` ask for.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import NamedTuple

from geol1.config import positive


_tnew = tuple.__new__  # _tnew(NamedTupleClass, fields): its generated __new__'s half cost, per tick


class State(enum.IntEnum):
    DISARMED = 0
    ARMED = 1
    FLYING = 2
    LANDING = 3
    FAILSAFE_HOLD = 4


class Mode(enum.IntEnum):
    OFF = 0
    IDLE = 1
    TRACK = 2
    HOLD = 3
    DESCEND = 4


MODE_OF = {
    State.DISARMED: Mode.OFF,
    State.ARMED: Mode.IDLE,
    State.FLYING: Mode.TRACK,
    State.LANDING: Mode.DESCEND,
    State.FAILSAFE_HOLD: Mode.HOLD,
}

COMMANDS = ("arm", "disarm", "kill", "land")

# MAVLink MAV_SEVERITY values used in the STATUSTEXT of events
SEV_CRITICAL = 2
SEV_ERROR = 3
SEV_WARNING = 4
SEV_NOTICE = 5
SEV_INFO = 6


@dataclass(frozen=True)
class FailsafeConfig:
    """Timeouts (s). setpoint_timeout: setpoint stream lost -> FAILSAFE_HOLD (paper-free, issue: 0.5 s);
    hold_time: level hover before descending; land_timeout: disarm after this long in LANDING
    even without touchdown; imu_timeout: no IMU sample for this long -> motors off; arm_timeout:
    ARMED without any setpoint for this long -> DISARMED (0 disables)."""

    setpoint_timeout: float = 0.5
    hold_time: float = 1.0
    land_timeout: float = 15.0
    imu_timeout: float = 0.02
    arm_timeout: float = 0.0

    def __post_init__(self) -> None:
        positive(self.setpoint_timeout, "setpoint_timeout")
        positive(self.hold_time, "hold_time", allow_zero=True)
        positive(self.land_timeout, "land_timeout")
        positive(self.imu_timeout, "imu_timeout")
        positive(self.arm_timeout, "arm_timeout", allow_zero=True)


@dataclass(frozen=True)
class Inputs:
    """One tick's inputs. t: s (backend clock). cmd: one of COMMANDS or None. setpoint: a fresh,
    valid setpoint arrived this tick. imu_ok: this tick's IMU sample was finite and accepted (False
    when missing or rejected); imu_nonfinite: a sample with NaN/Inf arrived (a fault at once, not
    after imu_timeout). touchdown: the descent logic detected ground contact."""

    t: float
    cmd: str | None = None
    setpoint: bool = False
    imu_ok: bool = True
    imu_nonfinite: bool = False
    touchdown: bool = False


@dataclass(frozen=True)
class Event:
    """A transition or a refused command, for the log; severity (MAV_SEVERITY) -> STATUSTEXT."""

    t: float
    kind: str
    src: State
    dst: State
    reason: str
    severity: int | None = None

    def text(self) -> str:
        return f"{self.kind}: {self.src.name} -> {self.dst.name} ({self.reason})"


class SmState(NamedTuple):
    """The machine's state: immutable like the frozen dataclasses (a NamedTuple: one is made
    every 1 kHz tick, at a third of a frozen dataclass's construction cost)."""

    state: State = State.DISARMED
    since: float = 0.0  # s, time of the last transition
    last_setpoint: float = -math.inf  # s
    last_imu: float = -math.inf  # s
    n_failsafes: int = 0

    @property
    def mode(self) -> Mode:
        return MODE_OF[self.state]

    @property
    def armed(self) -> bool:
        return self.state != State.DISARMED


def _go(s: SmState, i: Inputs, dst: State, kind: str, reason: str, sev: int | None, ev: list):
    ev.append(Event(i.t, kind, s.state, dst, reason, sev))
    fs = s.n_failsafes + (1 if kind == "failsafe" else 0)
    return SmState(dst, i.t, s.last_setpoint, s.last_imu, fs)


def step(s: SmState, i: Inputs, c: FailsafeConfig) -> tuple[SmState, list[Event]]:
    """Advance the state machine by one tick; returns the new state and the events it produced."""
    return step_args(s, i.t, i.cmd, i.setpoint, i.imu_ok, i.imu_nonfinite, i.touchdown, c)


_FLYING = State.FLYING


def step_args(s: SmState, t: float, cmd: str | None, setpoint: bool, imu_ok: bool, imu_nonfinite: bool,
              touchdown: bool, c: FailsafeConfig) -> tuple[SmState, list[Event]]:
    """`step` with the `Inputs` fields as arguments (the 1 kHz loop: no Inputs built per tick)."""
    ev: list[Event] = []
    if setpoint or imu_ok:  # the state's clocks (frozen: a new state, not dataclasses.replace)
        s = _tnew(SmState, (s.state, s.since, t if setpoint else s.last_setpoint, t if imu_ok else s.last_imu,
                            s.n_failsafes))
    st = s.state
    if st is _FLYING and cmd is None and imu_ok and not imu_nonfinite:
        # the steady flight tick: only the setpoint timeout can fire (same test as below)
        if t - s.last_setpoint > c.setpoint_timeout:
            i = Inputs(t, cmd, setpoint, imu_ok, imu_nonfinite, touchdown)
            reason = f"setpoint stream lost > {c.setpoint_timeout:g} s: holding level at hover thrust"
            return _go(s, i, State.FAILSAFE_HOLD, "failsafe", reason, SEV_CRITICAL, ev), ev
        return s, ev
    i = Inputs(t, cmd, setpoint, imu_ok, imu_nonfinite, touchdown)

    # kill: from any state, first
    if i.cmd == "kill":
        if st != State.DISARMED:
            return _go(s, i, State.DISARMED, "kill", "kill command", SEV_CRITICAL, ev), ev
        ev.append(Event(i.t, "kill", st, st, "kill command (already disarmed)", SEV_NOTICE))
        return s, ev

    # IMU fault: motors to safe state
    imu_stale = (i.t - s.last_imu) > c.imu_timeout if math.isfinite(s.last_imu) else True
    if st != State.DISARMED and (i.imu_nonfinite or (not i.imu_ok and imu_stale)):
        why = "IMU sample non-finite" if i.imu_nonfinite else f"IMU stale > {c.imu_timeout:g} s"
        return _go(s, i, State.DISARMED, "failsafe", f"{why}: motors off", SEV_CRITICAL, ev), ev

    if st == State.DISARMED:
        if i.cmd == "arm":
            if i.imu_ok and not i.imu_nonfinite:
                return _go(s, i, State.ARMED, "arm", "arm command", SEV_INFO, ev), ev
            ev.append(Event(i.t, "refused", st, st, "arm refused: IMU not healthy", SEV_WARNING))
        elif i.cmd is not None:
            ev.append(Event(i.t, "refused", st, st, f"{i.cmd} ignored: disarmed", None))
        return s, ev

    if st == State.ARMED:
        if i.cmd == "disarm":
            return _go(s, i, State.DISARMED, "disarm", "disarm command", SEV_INFO, ev), ev
        if i.cmd == "land":
            return _go(s, i, State.DISARMED, "disarm", "land command while on the ground", SEV_INFO, ev), ev
        if i.t - s.last_setpoint <= c.setpoint_timeout:  # a fresh setpoint is held
            return _go(s, i, State.FLYING, "takeoff", "setpoint received", SEV_INFO, ev), ev
        if c.arm_timeout > 0.0 and i.t - s.since > c.arm_timeout:
            return _go(s, i, State.DISARMED, "disarm", "no setpoint after arming", SEV_NOTICE, ev), ev
        return s, ev

    if st == State.FLYING:
        if i.cmd == "land":
            return _go(s, i, State.LANDING, "land", "land command", SEV_INFO, ev), ev
        if i.cmd in ("disarm", "arm"):
            ev.append(Event(i.t, "refused", st, st, f"{i.cmd} refused in flight (use kill)", SEV_WARNING))
        if i.t - s.last_setpoint > c.setpoint_timeout:
            reason = f"setpoint stream lost > {c.setpoint_timeout:g} s: holding level at hover thrust"
            return _go(s, i, State.FAILSAFE_HOLD, "failsafe", reason, SEV_CRITICAL, ev), ev
        return s, ev

    if st == State.FAILSAFE_HOLD:
        if i.cmd == "land":
            return _go(s, i, State.LANDING, "land", "land command", SEV_INFO, ev), ev
        if i.setpoint:
            return _go(s, i, State.FLYING, "recovered", "setpoint stream back", SEV_NOTICE, ev), ev
        if i.t - s.since >= c.hold_time:
            return _go(s, i, State.LANDING, "failsafe", "setpoint still lost: descending", SEV_CRITICAL, ev), ev
        return s, ev

    # LANDING
    if i.cmd == "disarm" or i.touchdown:
        reason = "touchdown" if i.touchdown else "disarm command"
        return _go(s, i, State.DISARMED, "disarm", reason, SEV_INFO, ev), ev
    if i.t - s.since >= c.land_timeout:
        return _go(s, i, State.DISARMED, "failsafe", "landing timeout: motors off", SEV_WARNING, ev), ev
    return s, ev
