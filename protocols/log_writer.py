"""`McapWriterProcess`: `McapLogger.record` done by a forked child process, fed through a pipe.

Why: in the in-process lockstep (`geol1 sil --bus inproc`) every frame is logged synchronously,
and turning a frame into its JSON record (+ the derived poses) is about a quarter of the loop's
CPU (`geol1 bench sil`: ~40 of ~160 us per simulated ms). The three nodes are one Python thread,
so a logger thread would only take turns with them under the GIL; a child process runs on the
machine's other core. The simulation's process only appends each frame to a buffer and hands
the buffer to the pipe every `batch_bytes`.

What stays the same: the child runs the very `McapLogger.record` (same records, same bytes,
same crash-safe periodic flushes) on the frames in the order they were recorded; a parent
that dies (even SIGKILL) closes the pipe, and the child then finishes the file with its summary
(readable and indexed, up to the last frame handed over). What it costs: a fork (a few ms; the
child inherits the loaded modules) and ~1 us per frame in the parent. `close()` waits for the
child to write everything, so a run's wall time includes the log's tail. A child that dies
makes the next `record`/`close` raise `LogWriterError` with its exit code: nothing is silently
lost. Times must be given (sim-time stamps: the lockstep's); needs `os.fork` (Linux, macOS).

Pipe records (little-endian): a key definition ``b"K" u16 index, u16 length, utf-8 key`` the
first time a key appears, then ``b"F" u16 index, i64 log_ns, i64 pub_ns, u16 length, frame``.
"""

from __future__ import annotations

import os
import select
import signal
import struct
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

_KEY = struct.Struct("<cHH")
_FRAME = struct.Struct("<cHqqH")
_RESULT = struct.Struct("<qd")  # (records written, child CPU s)
STALL_S = 10.0  # s: a writer that takes no data for this long ends the run (LogWriterError)


class LogWriterError(RuntimeError):
    """The log-writer child process failed; its exit code is in the message."""


def available() -> bool:
    """Whether this OS can fork a writer (else use `McapLogger` in-process)."""
    return hasattr(os, "fork")


class McapWriterProcess:
    """`record(key, frame, log_ns, pub_ns)` / `close()` like `McapLogger`, written by a child."""

    def __init__(self, path: str | Path, *, metadata: dict[str, str] | None = None, poses: bool = True,
                 batch_bytes: int = 1 << 16) -> None:
        if not available():
            raise LogWriterError("McapWriterProcess needs os.fork; use McapLogger")
        self.path = Path(path)
        self.batch_bytes = int(batch_bytes)
        self.count = 0
        self.cpu_s = 0.0  # the child's CPU time, known after close()
        self._buf = bytearray()
        self._keys: dict[str, int] = {}
        self._closed = False
        self.abort: Callable[[], bool] | None = None  # True: stop waiting for a writer that takes no data
        r, w = os.pipe()
        res_r, res_w = os.pipe()
        if sys.platform.startswith("linux"):
            try:
                import fcntl

                fcntl.fcntl(w, getattr(fcntl, "F_SETPIPE_SZ", 1031), 1 << 20)  # 1 MiB in flight (best effort)
            except OSError:
                pass
        pid = os.fork()
        if pid == 0:  # the child: never returns into the caller's code
            code = 1
            try:
                _close_others(r, res_w)  # (an inherited write end of another pipe would hold its EOF)
                code = _child(r, res_w, self.path, metadata, poses)
            except BaseException as exc:  # noqa: BLE001 -- said here: the parent sees only the exit code
                try:
                    sys.stderr.write(f"geol1 log writer: {self.path}: {type(exc).__name__}: {exc}\n")
                    sys.stderr.flush()
                except Exception:  # noqa: BLE001
                    pass
            finally:
                os._exit(code)
        os.close(r)
        os.close(res_w)
        os.set_blocking(w, False)  # `_send` waits for room itself (select), never inside a write
        self._pid = pid
        self._w = w
        self._res = res_r

    # ---- the parent's side ----
    def record(self, key: str, frame: bytes, log_time_ns: int, publish_time_ns: int) -> None:
        if self._closed:
            return
        i = self._keys.get(key)
        buf = self._buf
        if i is None:
            i = self._keys[key] = len(self._keys)
            kb = key.encode()
            buf += _KEY.pack(b"K", i, len(kb))
            buf += kb
        buf += _FRAME.pack(b"F", i, log_time_ns, publish_time_ns, len(frame))
        buf += frame
        self.count += 1
        if len(buf) >= self.batch_bytes:
            self._send()

    def record_at(self, key: str, frame: bytes, t_s: float) -> None:
        """`record` stamped with sim time `t_s` (s) as log and publish time; a negative (or NaN)
        time marks a frame that is not flight data (start-up handshakes): skipped. The shape of
        an in-process network's tap, so a lockstep recorder needs no wrapper per frame."""
        if t_s >= 0.0:
            ns = int(round(t_s * 1e9))
            self.record(key, frame, ns, ns)

    def _send(self) -> None:
        view = memoryview(self._buf)
        try:
            waited = 0.0
            while view:
                # wait for room in the pipe in slices, so that signal handlers run and a writer
                # that stopped taking data (SIGSTOPped, stuck) ends the run instead of blocking
                # it for ever, deaf to Ctrl-C (QA)
                if not select.select([], [self._w], [], 0.5)[1]:
                    waited += 0.5
                    if (self.abort is not None and self.abort()) or waited >= STALL_S:
                        self._closed = True
                        why = "the run was stopped" if waited < STALL_S else f"{STALL_S:.0f} s"
                        raise LogWriterError(f"the log writer for {self.path} took no data for {waited:.1f} s "
                                             f"({why}; stopped or stuck? pid {self._pid}); the file is unfinished")
                    continue
                waited = 0.0
                try:
                    n = os.write(self._w, view)  # (non-blocking: as much as fits)
                except BlockingIOError:
                    continue
                view = view[n:]
        except (BrokenPipeError, OSError) as exc:
            self._closed = True
            code = self._reap()
            raise LogWriterError(f"the log writer for {self.path} stopped (exit code {code}): {exc}") from None
        finally:
            view.release()
        self._buf.clear()

    def _reap(self, timeout: float | None = None) -> int | None:
        t0 = time.monotonic()
        while True:
            pid, status = os.waitpid(self._pid, os.WNOHANG if timeout is not None else 0)
            if pid:
                return os.waitstatus_to_exitcode(status)
            if timeout is not None and time.monotonic() - t0 > timeout:
                return None
            time.sleep(0.001)

    def close(self, timeout: float = 120.0) -> None:
        """Hand over the rest, let the child finish the file, and wait for it (up to `timeout` s)."""
        if self._closed:
            return
        if self._buf:
            self._send()
        self._closed = True
        os.close(self._w)  # EOF: the child writes the summary and exits
        code = self._reap(timeout)
        if code is None:
            os.kill(self._pid, signal.SIGKILL)
            self._reap()
            raise LogWriterError(f"the log writer for {self.path} did not finish within {timeout:.0f} s")
        data = os.read(self._res, _RESULT.size)
        os.close(self._res)
        if code != 0 or len(data) != _RESULT.size:
            raise LogWriterError(f"the log writer for {self.path} failed (exit code {code})")
        n, self.cpu_s = _RESULT.unpack(data)
        if n != self.count:
            raise LogWriterError(f"the log writer for {self.path} wrote {n} of {self.count} frames")

    def __enter__(self) -> McapWriterProcess:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


# ---- the child's side ----
def _close_others(*keep: int) -> None:
    """Close every inherited descriptor but stdio and `keep`."""
    try:
        fds = [int(f) for f in os.listdir("/proc/self/fd")]
    except OSError:
        fds = list(range(3, 1024))
    for f in fds:
        if f > 2 and f not in keep:
            try:
                os.close(f)
            except OSError:
                pass


def _child(fd: int, res_fd: int, path: Path, metadata: dict[str, str] | None, poses: bool) -> int:
    # Ctrl-C, and a SIGTERM to the process group (timeout(1), kill -- -PGID, a service manager),
    # reach this child too: the parent decides when logging ends (EOF; its death closes the pipe
    # as well, so even a SIGKILLed parent leaves a finished file). QA: SIGTERM killed it mid-file.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    from geol1.protocols.mcap_log import McapLogger

    log = McapLogger(path, metadata=metadata, poses=poses)
    keys: list[str] = []
    record = log.record
    rest = b""
    n = 0
    k_size, f_size = _KEY.size, _FRAME.size
    unpack_k, unpack_f = _KEY.unpack_from, _FRAME.unpack_from
    try:
        while True:
            chunk = os.read(fd, 1 << 20)
            if not chunk:
                break
            data = rest + chunk if rest else chunk
            end = len(data)
            i = 0
            while i < end:
                kind = data[i:i + 1]
                if kind == b"F":
                    if i + f_size > end:
                        break
                    _, ki, log_ns, pub_ns, ln = unpack_f(data, i)
                    j = i + f_size + ln
                    if j > end:
                        break
                    record(keys[ki], data[i + f_size:j], log_ns, pub_ns)
                    n += 1
                    i = j
                elif kind == b"K":
                    if i + k_size > end:
                        break
                    _, ki, ln = unpack_k(data, i)
                    j = i + k_size + ln
                    if j > end:
                        break
                    if ki != len(keys):
                        raise ValueError(f"log pipe: key {ki} out of order")
                    keys.append(data[i + k_size:j].decode())
                    i = j
                else:
                    raise ValueError(f"log pipe: bad record kind {kind!r} at {i}")
            rest = data[i:]
    finally:
        log.close()  # (also when the parent died: EOF; the file keeps everything received)
    t = os.times()
    os.write(res_fd, _RESULT.pack(n, t.user + t.system))
    os.close(res_fd)
    return 0 if not rest else 3

