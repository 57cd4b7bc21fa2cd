"""Zenoh key layout and per-message link classes (pure: no zenoh import).

Layout::

    geol1/<vehicle>/<process>/<MSG_NAME>     one MAVLink 2 frame per sample, published by <process>
    geol1/<vehicle>/<process>/alive          liveliness token of a running process

e.g. ``geol1/quad0/plant/HIL_SENSOR``, ``geol1/quad0/ground/GEOL1_THRUST_SETPOINT``,
``geol1/quad0/onboard/alive``. A key names its *publisher*; subscribers select with wildcards
(``geol1/quad0/*/HEARTBEAT``, ``geol1/**``).

Link classes (QoS per message, see `qos_for`):

=========  ==================  =======  ==========  ============================================
class      zenoh priority      express  congestion  subscriber
=========  ==================  =======  ==========  ============================================
control    REAL_TIME           yes      drop        latest value (RingChannel(1) semantics)
command    INTERACTIVE_HIGH    yes      block       FIFO (a command is never overwritten)
telemetry  DATA                no       drop        FIFO
bulk       BACKGROUND          no       drop        FIFO
=========  ==================  =======  ==========  ============================================
"""

from __future__ import annotations

import re
from dataclasses import dataclass

ROOT = "geol1"
ALIVE = "alive"
PLANT, ONBOARD, GROUND, GCS, LOGGER = "plant", "onboard", "ground", "gcs", "logger"
PROCESSES = (PLANT, ONBOARD, GROUND, GCS, LOGGER)
# HEARTBEAT.custom_mode during start-up: the processes a process has heard (and, for the peers
# it sends control frames to, whose subscriptions its publishers match)
PEER_BITS = {PLANT: 1, ONBOARD: 2, GROUND: 4}
# ... and this bit in every HEARTBEAT of plant, onboard and ground: the sender runs on sim time
# (--lockstep). A process started the other way round is named at start-up (QA: a lockstep plant
# with real-time peers stopped at tick 3, silently, for ever)
LOCKSTEP_BIT = 1 << 8


def time_mode(lockstep: bool) -> str:
    return "--lockstep (sim time)" if lockstep else "in real time"


CLASH_LINGER_S = 5.0  # a process that found a clash heartbeats this long before it exits, so its peers (still
# starting: opening a session takes ~1 s) hear it


def mode_clash(who: str, custom_mode: int, lockstep: bool) -> str | None:
    """A peer's HEARTBEAT says it runs the other time mode: the message naming it, else None."""
    if who not in PEER_BITS or bool(custom_mode & LOCKSTEP_BIT) == bool(lockstep):
        return None
    return (f"the {who} runs {time_mode(not lockstep)}, this process {time_mode(lockstep)}: "
            f"start plant, onboard and ground the same way")
# HEARTBEAT subscriptions keep at most this many frames (the oldest dropped): a process reads
# them at start-up and then once a second, and a full queue would stall its transport (QA: a
# flood of heartbeats, or ~34 min of ordinary ones, froze every process)
HB_BOUND = 64
ALL = f"{ROOT}/**"
ALL_ALIVE = f"{ROOT}/*/*/{ALIVE}"

_CHUNK = re.compile(r"^[A-Za-z0-9_\-.]+$")


def _check(chunk: str, what: str) -> str:
    if not isinstance(chunk, str) or not _CHUNK.match(chunk):
        raise ValueError(f"{what}: {chunk!r} is not a valid key chunk (letters, digits, _ - .)")
    return chunk


def key(vehicle: str, process: str, msg_name: str) -> str:
    """``geol1/<vehicle>/<process>/<MSG_NAME>``."""
    return f"{ROOT}/{_check(vehicle, 'vehicle')}/{_check(process, 'process')}/{_check(msg_name, 'msg_name')}"


def alive_key(vehicle: str, process: str) -> str:
    """Liveliness token key ``geol1/<vehicle>/<process>/alive``."""
    return f"{ROOT}/{_check(vehicle, 'vehicle')}/{_check(process, 'process')}/{ALIVE}"


def vehicle_all(vehicle: str) -> str:
    """Every key of one vehicle: ``geol1/<vehicle>/**``."""
    return f"{ROOT}/{_check(vehicle, 'vehicle')}/**"


def any_process(vehicle: str, msg_name: str) -> str:
    """``geol1/<vehicle>/*/<MSG_NAME>``: one message type from any publisher."""
    return f"{ROOT}/{_check(vehicle, 'vehicle')}/*/{_check(msg_name, 'msg_name')}"


def parse(k: str) -> tuple[str, str, str]:
    """Split a concrete key into (vehicle, process, last chunk); ValueError when not ours."""
    parts = str(k).split("/")
    if len(parts) != 4 or parts[0] != ROOT:
        raise ValueError(f"not a geol1 key: {k!r} (expected {ROOT}/<vehicle>/<process>/<name>)")
    return parts[1], parts[2], parts[3]


def intersects(expr: str, k: str) -> bool:
    """Does key expression `expr` (with ``*`` = one chunk, ``**`` = any chunks) match key `k`?

    The subset of Zenoh key-expression semantics the in-process bus needs; verified against
    zenoh's `KeyExpr.intersects` in the tests.
    """
    return _match(expr.split("/"), k.split("/"))


def _match(e: list[str], k: list[str]) -> bool:
    if not e:
        return not k
    if e[0] == "**":
        return any(_match(e[1:], k[i:]) for i in range(len(k) + 1))
    if not k:
        return False
    if e[0] == "*" or e[0] == k[0]:
        return _match(e[1:], k[1:])
    return False


# ---- link classes -------------------------------------------------------------------------
@dataclass(frozen=True)
class QoS:
    """Publisher/subscriber settings of one link class."""

    name: str
    priority: str  # zenoh.Priority member name
    express: bool
    block: bool  # congestion control BLOCK (else DROP)
    latest: bool  # subscribers keep only the newest sample


CONTROL = QoS("control", "REAL_TIME", True, False, True)
COMMAND = QoS("command", "INTERACTIVE_HIGH", True, True, False)
TELEMETRY = QoS("telemetry", "DATA", False, False, False)
BULK = QoS("bulk", "BACKGROUND", False, False, False)

LINK_CLASS: dict[str, QoS] = {
    # the closed loop: sensors -> onboard -> actuators, ground -> onboard setpoints, clock sync
    "HIL_SENSOR": CONTROL,
    "HIL_ACTUATOR_CONTROLS": CONTROL,
    "HIL_STATE_QUATERNION": CONTROL,
    "ATT_POS_MOCAP": CONTROL,
    "SET_ATTITUDE_TARGET": CONTROL,
    "GEOL1_THRUST_SETPOINT": CONTROL,
    "LOCAL_POSITION_NED": CONTROL,
    "TIMESYNC": CONTROL,
    # commands must all arrive, in order
    "COMMAND_LONG": COMMAND,
    "COMMAND_ACK": COMMAND,
    "STATUSTEXT": COMMAND,
    # telemetry
    "HEARTBEAT": TELEMETRY,
    "ATTITUDE_QUATERNION": TELEMETRY,
    "ATTITUDE": TELEMETRY,
    "SYS_STATUS": TELEMETRY,
    "GEOL1_L1_TELEMETRY": TELEMETRY,
    "GEOL1_LOOP_TIMING": TELEMETRY,
    "GEOL1_LINK_STATS": TELEMETRY,
    "GEOL1_PLANT_TRUTH": TELEMETRY,
}


def qos_for(k: str) -> QoS:
    """Link class of a key (by its last chunk); unknown message names are telemetry."""
    return LINK_CLASS.get(k.rsplit("/", 1)[-1], TELEMETRY)
