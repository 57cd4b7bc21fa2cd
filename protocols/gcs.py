"""GCS bridge: a standard ground station (MAVProxy, QGroundControl, any pymavlink client) over UDP.

``--gcs udp:127.0.0.1:14550`` sends to a GCS listening on that address (as PX4's ``udpout``);
``--gcs udpin:0.0.0.0:14550`` listens and answers whoever spoke last. A host that does not resolve,
or a ``udpin`` address that cannot be bound, is a ValueError at construction (`check_target`, which
`geol1 sil` calls before anything starts). Forwarded to the GCS, as the bus carries them (MAVLink 2
frames, common.xml ids): HEARTBEAT, ATTITUDE, ATTITUDE_QUATERNION, LOCAL_POSITION_NED, SYS_STATUS,
STATUSTEXT (`FORWARD`).

What the GCS sees is one coherent stream per sender (system, component):

* every frame the bridge sends is re-sequenced per sender at the bridge (`reframe`: header
  sequence and CRC), so the GCS's sequence counts what the bridge sent it: a gap is a datagram
  lost between bridge and GCS. The bus frames' own sequences count every message of the sender
  (the plant's 1 kHz HIL_SENSOR included) and arrive from several zenoh threads, so forwarded as
  they were they showed gaps and reordering for almost every frame. With a signing `key` every
  frame sent is signed by the bridge (its link id, one strictly increasing timestamp): a GCS
  with signing set up drops unsigned frames (pymavlink does by default), and bus telemetry is
  unsigned. Without a key a signed frame passes unchanged (its signature covers the sequence);
* HEARTBEAT: a process's start-up heartbeats (published at a negative time, before its loop
  runs; 50 Hz) at most one per sender every `HB_MIN_INTERVAL_S` unless its content changed; the
  loop's own 1 Hz (of its clock: faster in a lockstep run above real time) all;
* the vehicle's HEARTBEAT is its autopilot's, the onboard process's (system 1, component 1): in
  relay mode the bridge sends none of its own (`heartbeat_hz` = 0), so a GCS never gets two
  contradicting heartbeats from one (system, component).

From the GCS it accepts COMMAND_LONG addressed to our system (target_system 0 or `system_id`).
Two ways to act on it:

* local: the process gives `on_arm(arm, force) -> (accepted, text)`; the bridge answers
  MAV_CMD_COMPONENT_ARM_DISARM (param2 = 21196 forces: kill) with COMMAND_ACK ACCEPTED / DENIED
  and every other command UNSUPPORTED itself;
* relay (no `on_arm`, `attach(bus)`; what `geol1 sil --gcs` runs): the bridge is the bus process
  ``gcs``; every COMMAND_LONG is published unchanged on ``geol1/<vehicle>/gcs/COMMAND_LONG`` (so a
  GCS's signature is checked by the onboard process itself, which decides: arm, disarm, kill,
  land, unsupported) and the vehicle's COMMAND_ACK for it goes back to the GCS. The bridge is a
  router, not the command's target, so per the MAVLink command protocol
  (https://mavlink.io/en/services/command.html) it adds no answer of its own while the onboard
  decides: no MAV_RESULT_IN_PROGRESS (that is the target's report of a long-running command and
  binds it to a final result; the onboard acks within one tick), and the GCS's own timeout and
  resend (confirmation + 1) stay the protocol's delivery guarantee (a resend is relayed too).
  Only two cases the bridge answers itself, as the vehicle (from `system_id`/`component_id`, the
  ids a GCS matches an ack against), each with a STATUSTEXT saying why:
  - before the onboard's loop runs (no HEARTBEAT of `system_id`/`component_id` published at a
    time >= 0 yet; start-up heartbeats carry a negative time), MAV_RESULT_TEMPORARILY_REJECTED
    ("should be fixed just by waiting ... retrying later should work"): the command is not
    relayed, so it cannot act later, at the first tick, on a GCS that has stopped waiting;
  - when the onboard's ack has not come `ack_timeout_s` after the first relay of that command,
    MAV_RESULT_FAILED (there is no timeout result; FAILED is "any ... unexpected problem"). An
    ack that arrives after that is not forwarded (counted `acks_unmatched`); the HEARTBEAT and
    STATUSTEXT show what the vehicle did.
  The onboard's acks carry target 0/0 and also answer the ground process's commands, so an ack
  is forwarded only while a GCS command with its command id is pending (and the ack's target is
  0 or that GCS's system).

With a signing `key`, commands must be signed (codec.SIGNED_MSGS; relayed with the GCS's own
signature, which the onboard checks) and every frame to the GCS is signed (above). Bad
datagrams are counted in `stats` and the first one is said on stderr; send errors are counted
(`send_errors`) and the first is said on stderr; `summary()` has every count.

When no process on the bus publishes HEARTBEAT, `GcsBridge(heartbeat_hz=1)` sends its own so a
GCS lists the vehicle (type quadrotor, armed flag from `armed()`).
"""

from __future__ import annotations

import hashlib
import socket
import sys
import threading
import time
from collections.abc import Callable
from typing import Any

from geol1.protocols import keys
from geol1.protocols.codec import (
    _EXTRA,
    MSG_IDS,
    SIGNED_MSGS,
    Codec,
    RxStats,
    SigningKey,
    _crc16,
    dialect,
    frame_intact,
    signing_timestamp,
)

FORWARD = ("HEARTBEAT", "ATTITUDE", "ATTITUDE_QUATERNION", "LOCAL_POSITION_NED", "SYS_STATUS", "STATUSTEXT")
MAV_CMD_COMPONENT_ARM_DISARM = dialect.MAV_CMD_COMPONENT_ARM_DISARM  # 400
BRIDGE_MSGS = frozenset({"HEARTBEAT", "COMMAND_ACK", "STATUSTEXT"})
FORCE_MAGIC = 21196  # param2 of ARM_DISARM: force (arm without checks / disarm in flight = kill)
ACK_TIMEOUT_S = 2.0  # s (wall): relay mode, the onboard's ack for a relayed command is this late: FAILED
HB_MIN_INTERVAL_S = 0.9  # s (wall): forwarded start-up HEARTBEATs of one sender, unless their content changed
_SIGNED = dialect.MAVLINK_IFLAG_SIGNED


def parse_target(url: str) -> tuple[str, str, int]:
    """``udp:HOST:PORT`` / ``udpout:HOST:PORT`` (send to) or ``udpin:HOST:PORT`` (listen)."""
    try:
        kind, host, port = url.split(":")
        p = int(port)
    except ValueError:
        raise ValueError(f"--gcs: expected udp:HOST:PORT or udpin:HOST:PORT, got {url!r}") from None
    if kind not in ("udp", "udpout", "udpin") or not 0 < p < 65536:
        raise ValueError(f"--gcs: expected udp:HOST:PORT or udpin:HOST:PORT, got {url!r}")
    return ("in" if kind == "udpin" else "out"), host, p


def resolve_target(url: str) -> tuple[str, str, int]:
    """`parse_target` with the host resolved to an IPv4 address (ValueError if it does not)."""
    mode, host, port = parse_target(url)
    try:
        return mode, socket.gethostbyname(host), port
    except OSError as exc:
        raise ValueError(f"--gcs {url}: cannot resolve host {host!r} ({exc.strerror or exc})") from None


def check_target(url: str) -> tuple[str, str, int]:
    """Everything `GcsBridge(url)` would reject, with nothing left open: the URL's form, the host
    (resolved), and for ``udpin`` that the address can be bound now."""
    mode, ip, port = resolve_target(url)
    if mode == "in":
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            try:
                s.bind((ip, port))
            except OSError as exc:
                raise ValueError(f"--gcs {url}: cannot listen on {ip}:{port} ({exc.strerror or exc})") from None
    return mode, ip, port


def reframe(frame: bytes, seq: int, sign: tuple[bytes, int, int] | None = None) -> bytes | None:
    """`frame` with header sequence `seq` and its CRC recomputed; with `sign` = (secret, link id,
    timestamp), signed anew with them (an unsigned frame gains the signature, a signed one's is
    replaced; MAVLink 2 signature = the first 6 bytes of SHA-256(secret + header + payload + CRC +
    link id + timestamp)). None when `frame` is not one intact MAVLink 2 frame of the dialect, or
    is signed and `sign` is None (its signature covers the old sequence)."""
    if not frame_intact(frame):
        return None
    end = 12 + frame[1]
    if frame[2] & _SIGNED and sign is None:
        return None
    b = bytearray(frame[:end])
    b[4] = seq & 0xFF
    b[2] = _SIGNED if sign is not None else 0
    cls = MSG_IDS[b[7] | (b[8] << 8) | (b[9] << 16)]
    b[end - 2:end] = _crc16(_EXTRA[cls.crc_extra], _crc16(bytes(b[1:end - 2]))).to_bytes(2, "little")
    if sign is not None:
        secret, link_id, ts = sign
        b += bytes((link_id,)) + ts.to_bytes(6, "little")
        b += hashlib.sha256(secret + bytes(b)).digest()[:6]
    return bytes(b)


class GcsBridge:
    def __init__(self, target: str = "udp:127.0.0.1:14550", *, key: SigningKey | None = None,
                 codec: Codec | None = None,
                 on_arm: Callable[[bool, bool], tuple[bool, str]] | None = None,
                 armed: Callable[[], bool] | None = None, heartbeat_hz: float = 0.0,
                 system_id: int = 1, component_id: int = 1, ack_timeout_s: float = ACK_TIMEOUT_S) -> None:
        self.target = target
        self.mode, host, port = resolve_target(target)
        if codec is None:
            # with a key, the bridge signs what it originates (HEARTBEAT, COMMAND_ACK, STATUSTEXT)
            # and requires signed commands; bus telemetry is forwarded as it is
            codec = Codec(system_id, component_id, key=key, signed_msgs=SIGNED_MSGS | BRIDGE_MSGS)
        self.codec = codec
        self._bus_codec = Codec(system_id, component_id)  # reads the bus's (unsigned) COMMAND_ACKs
        self._key = key
        self._sign_ts = 0  # the last signing timestamp used (one counter: strictly increasing per stream)
        self.system_id = system_id
        self.component_id = component_id
        self.on_arm = on_arm
        self.armed = armed
        self.heartbeat_hz = heartbeat_hz
        self.ack_timeout_s = ack_timeout_s
        self.stats = RxStats()
        self.commands: list[tuple[int, float, float, int | None]] = []  # (command, param1, param2, result)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            if self.mode == "in":
                self.sock.bind((host, port))
                self.peer: tuple[str, int] | None = None
            else:
                self.sock.bind(("127.0.0.1" if host.startswith("127.") else "0.0.0.0", 0))
                self.peer = (host, port)
        except OSError as exc:
            self.sock.close()
            raise ValueError(f"--gcs {target}: cannot bind {host}:{port} ({exc.strerror or exc})") from None
        self.sock.setblocking(False)
        self._lock = threading.Lock()  # codecs, pending commands, heartbeat filter
        self._send_lock = threading.Lock()  # per-sender sequence and the socket's send order
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._subs: list[Any] = []
        self._relay: tuple[Any, str] | None = None
        self._seq: dict[tuple[int, int], int] = {}
        self._hb_last: dict[tuple[int, int], tuple[float, bytes]] = {}
        # relay: command id -> (deadline (monotonic s), GCS system, GCS component, index in `commands`)
        self._pending: dict[int, tuple[float, int, int, int]] = {}
        self.vehicle_live = False  # relay: the onboard's loop runs (its HEARTBEAT at a time >= 0)
        self.sent = 0
        self.send_errors = 0
        self.last_send_error = ""
        self.unsequenced = 0  # sent with their own sequence (signed without the key, or not intact)
        self.heartbeats_dropped = 0  # start-up HEARTBEATs within HB_MIN_INTERVAL_S of the sender's previous
        self.relayed = 0
        self.acks_relayed = 0
        self.acks_unmatched = 0  # the vehicle's acks for no pending GCS command (the ground's; late)
        self.acks_timed_out = 0
        self.rejected_not_ready = 0

    # ---- to the GCS ----
    def forward(self, frame: bytes) -> None:
        """Send one MAVLink frame to the GCS, re-sequenced for its sender (`reframe`); dropped
        until a udpin peer is known. A send error is counted; the first is said on stderr."""
        peer = self.peer
        if peer is None:
            return
        with self._send_lock:
            sender = (frame[5], frame[6]) if len(frame) >= 12 else (0, 0)
            seq = self._seq.get(sender, 0)
            sign = None
            if self._key is not None:
                self._sign_ts = max(self._sign_ts + 1, signing_timestamp())
                sign = (self._key.secret, self._key.link_id, self._sign_ts)
            out = reframe(frame, seq, sign)
            if out is None:
                self.unsequenced += 1
            else:
                self._seq[sender] = (seq + 1) & 0xFF
                frame = out
            try:
                self.sock.sendto(frame, peer)
                self.sent += 1
            except OSError as exc:
                self.send_errors += 1
                self.last_send_error = f"{type(exc).__name__}: {exc}"
                if self.send_errors == 1:
                    print(f"gcs: cannot send to {peer[0]}:{peer[1]} ({self.target}): {self.last_send_error}; "
                          "further send errors are only counted (summary: gcs.send_errors)", file=sys.stderr, flush=True)

    def attach(self, bus: Any, vehicle: str | None = None) -> None:
        """Forward `FORWARD` messages of `vehicle` (default: the bus's) from any process; without
        `on_arm`, also relay GCS commands onto the bus and the vehicle's COMMAND_ACKs back."""
        v = vehicle or bus.vehicle
        for name in FORWARD:
            cb = self._on_heartbeat if name == "HEARTBEAT" else (lambda s: self.forward(s.frame))
            self._subs.append(bus.subscribe(keys.any_process(v, name), callback=cb))
        if self.on_arm is None:
            self._subs.append(bus.subscribe(keys.any_process(v, "COMMAND_ACK"), callback=self._on_ack))
            self._relay = (bus, keys.key(v, keys.GCS, "COMMAND_LONG"))

    def _on_heartbeat(self, s: Any) -> None:
        f = s.frame
        if len(f) < 12:
            return
        sender = (f[5], f[6])
        if sender == (self.system_id, self.component_id) and s.t_pub >= 0:
            self.vehicle_live = True
        now = time.monotonic()
        body = f[10:12 + f[1] - 2]
        with self._lock:
            last = self._hb_last.get(sender)
            if (s.t_pub < 0 and last is not None and last[1] == body
                    and now - last[0] < HB_MIN_INTERVAL_S):
                self.heartbeats_dropped += 1
                return
            self._hb_last[sender] = (now, body)
        self.forward(f)

    def _on_ack(self, s: Any) -> None:
        with self._lock:
            msg = self._bus_codec.decode(s.frame)
            if msg is None:
                return
            p = self._pending.get(int(msg.command))
            if p is None or msg.target_system not in (0, p[1]):
                self.acks_unmatched += 1
                return
            if msg.result == dialect.MAV_RESULT_IN_PROGRESS:  # the target's own: it will end it
                self._pending[int(msg.command)] = (time.monotonic() + self.ack_timeout_s, *p[1:])
            else:
                del self._pending[int(msg.command)]
                c = self.commands[p[3]]
                self.commands[p[3]] = (c[0], c[1], c[2], int(msg.result))
            self.acks_relayed += 1
        self.forward(s.frame)

    def send_heartbeat(self) -> None:
        armed = bool(self.armed()) if self.armed is not None else False
        base = dialect.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (dialect.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
        with self._lock:
            f = self.codec.pack("HEARTBEAT", type=dialect.MAV_TYPE_QUADROTOR,
                                autopilot=dialect.MAV_AUTOPILOT_GENERIC, base_mode=base,
                                system_status=dialect.MAV_STATE_ACTIVE if armed else dialect.MAV_STATE_STANDBY,
                                mavlink_version=3)
        self.forward(f)

    def _answer(self, command: int, result: int, gcs_sys: int, gcs_comp: int, text: str = "",
                severity: int = dialect.MAV_SEVERITY_INFO) -> None:
        """The bridge's own COMMAND_ACK (+ STATUSTEXT `text`), from `system_id`/`component_id`."""
        with self._lock:
            ack = self.codec.pack("COMMAND_ACK", command=command, result=result,
                                  target_system=gcs_sys, target_component=gcs_comp)
            st = self.codec.pack("STATUSTEXT", severity=severity, text=text[:50]) if text else None
        self.forward(ack)
        if st is not None:
            self.forward(st)

    # ---- from the GCS ----
    def poll(self) -> int:
        """Handle every datagram waiting on the socket; returns how many were valid messages."""
        n = 0
        while True:
            try:
                data, addr = self.sock.recvfrom(4096)
            except (BlockingIOError, InterruptedError):
                return n
            except OSError:
                return n
            if self.mode == "in":
                self.peer = addr
            # a datagram may carry several frames (MAVProxy sends one per datagram; be lenient)
            for frame in _split_frames(data):
                bad = self.stats.malformed_total + self.stats.rejected + self.stats.invalid
                with self._lock:
                    msg = self.codec.decode(frame, self.stats)
                if msg is None:
                    if bad == 0:
                        print(f"gcs: a bad datagram from {addr[0]}:{addr[1]} ({self.stats.last_error}); "
                              "further ones are only counted (summary: gcs.rx)", file=sys.stderr, flush=True)
                    continue
                self.stats.delivered += 1
                n += 1
                if msg.msgname == "COMMAND_LONG":
                    self._command(msg, frame)

    def _command(self, msg: Any, frame: bytes) -> None:
        if msg.target_system not in (0, self.system_id):
            return
        cmd, src = int(msg.command), (msg.get_srcSystem(), msg.get_srcComponent())
        if self._relay is not None:
            if not self.vehicle_live:
                self.rejected_not_ready += 1
                self.commands.append((cmd, msg.param1, msg.param2, dialect.MAV_RESULT_TEMPORARILY_REJECTED))
                self._answer(cmd, dialect.MAV_RESULT_TEMPORARILY_REJECTED, *src, "vehicle starting: retry later",
                             dialect.MAV_SEVERITY_WARNING)
                return
            bus, key = self._relay
            with self._lock:
                if cmd not in self._pending:  # (a resend keeps the first relay's deadline)
                    self.commands.append((cmd, msg.param1, msg.param2, None))
                    self._pending[cmd] = (time.monotonic() + self.ack_timeout_s, *src, len(self.commands) - 1)
            bus.publish(key, frame)
            self.relayed += 1
            return
        result = dialect.MAV_RESULT_UNSUPPORTED
        text = ""
        if msg.command == MAV_CMD_COMPONENT_ARM_DISARM:
            arm = msg.param1 >= 0.5
            force = int(round(msg.param2)) == FORCE_MAGIC
            if self.on_arm is None:
                ok, text = False, "no arming handler"
            else:
                try:
                    ok, text = self.on_arm(arm, force)
                except Exception as exc:  # the process's handler must not kill the bridge
                    ok, text = False, f"handler error: {type(exc).__name__}"
            result = dialect.MAV_RESULT_ACCEPTED if ok else dialect.MAV_RESULT_DENIED
        self.commands.append((cmd, msg.param1, msg.param2, result))
        self._answer(cmd, result, *src, text)

    def expire(self, now: float | None = None) -> int:
        """Relay: answer FAILED for every command whose ack is overdue; returns how many."""
        now = time.monotonic() if now is None else now
        with self._lock:
            due = [(c, p) for c, p in self._pending.items() if p[0] <= now]
            for c, p in due:
                del self._pending[c]
                old = self.commands[p[3]]
                self.commands[p[3]] = (old[0], old[1], old[2], dialect.MAV_RESULT_FAILED)
        for c, p in due:
            self.acks_timed_out += 1
            self._answer(c, dialect.MAV_RESULT_FAILED, p[1], p[2], f"no ack from the vehicle in {self.ack_timeout_s:g} s",
                         dialect.MAV_SEVERITY_WARNING)
        return len(due)

    def summary(self) -> dict[str, Any]:
        """Counts since start, JSON-ready (`geol1 sil` writes them to summary.json as ``gcs``)."""
        results: dict[str, int] = {}
        for c in self.commands:
            name = "pending" if c[3] is None else dialect.enums["MAV_RESULT"][c[3]].name.removeprefix("MAV_RESULT_")
            results[name] = results.get(name, 0) + 1
        return {"target": self.target, "peer": f"{self.peer[0]}:{self.peer[1]}" if self.peer else None,
                "sent": self.sent, "send_errors": self.send_errors, "last_send_error": self.last_send_error,
                "unsequenced": self.unsequenced, "heartbeats_dropped": self.heartbeats_dropped,
                "rx": self.stats.as_dict(), "commands": len(self.commands), "command_results": results,
                "relayed": self.relayed, "acks_relayed": self.acks_relayed, "acks_unmatched": self.acks_unmatched,
                "acks_timed_out": self.acks_timed_out, "rejected_not_ready": self.rejected_not_ready}

    # ---- background thread ----
    def start(self) -> GcsBridge:
        self._thread = threading.Thread(target=self._loop, name="gcs-bridge", daemon=True)
        self._thread.start()
        return self

    def _loop(self) -> None:
        import select

        next_hb = time.monotonic()
        while not self._stop.is_set():
            timeout = 0.05
            if self.heartbeat_hz > 0:
                now = time.monotonic()
                if now >= next_hb:
                    self.send_heartbeat()
                    next_hb = now + 1.0 / self.heartbeat_hz
                timeout = max(0.0, min(timeout, next_hb - now))
            try:
                r, _, _ = select.select([self.sock], [], [], timeout)
            except (OSError, ValueError):
                return
            if r:
                self.poll()
            if self._pending:
                self.expire()

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        for s in self._subs:
            s.close()
        self.sock.close()

    def __enter__(self) -> GcsBridge:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def summary_line(d: dict[str, Any]) -> str:
    """One line of `GcsBridge.summary()` for a run's printed summary."""
    rx = d.get("rx", {})
    bad = sum(int(rx.get(k, 0)) for k in ("malformed", "bad_crc", "unknown_id", "unsigned", "bad_signature",
                                          "replayed", "invalid"))
    res = ", ".join(f"{v} {k}" for k, v in sorted(d.get("command_results", {}).items()))
    return (f"gcs {d.get('target')}: {d.get('sent', 0)} frames sent ({d.get('send_errors', 0)} send errors), "
            f"{rx.get('delivered', 0)} received, {bad} bad; {d.get('commands', 0)} commands"
            + (f" ({res})" if res else ""))


def _split_frames(data: bytes) -> list[bytes]:
    """Split a datagram into MAVLink 2 frames by their length bytes (no parsing beyond that;
    the codec checks each). Anything that does not look like a v2 frame is passed whole."""
    out = []
    i = 0
    n = len(data)
    while i < n:
        if data[i] != dialect.PROTOCOL_MARKER_V2 or i + 3 > n:
            out.append(data[i:])
            break
        ln = 12 + data[i + 1] + (13 if data[i + 2] & dialect.MAVLINK_IFLAG_SIGNED else 0)
        out.append(data[i:i + ln])
        i += ln
    return out
