"""Motor watchdog: a separate process that puts every motor on its disarmed pulse when the flight
process dies (SIGKILL, the OOM killer, a crash in C code) or stops making progress (a hung loop,
SIGSTOP) while a motor is above its disarmed pulse. A sysfs PWM channel holds its last duty
cycle: without this, a dead or frozen process leaves the last armed pulse on the ESCs.

Parent side (`Watchdog`, owned by `Navio2Backend`): `start()` runs
`python -m geol1.onboard.hw.watchdog` (a fresh interpreter: none of the parent's threads or Zenoh
session, which a fork would carry; the backend starts it before its RT knobs, so it is neither
SCHED_FIFO nor pinned, which an exec would keep) in its own session, so a Ctrl-C to the
terminal's process group reaches only the parent. The two share

* a pipe whose write end only the parent holds: end-of-file means the parent is gone;
* one memory page (memfd) of 32-bit words: a progress counter the parent bumps on every backend
  call (one store, no system call), an "armed" word (a motor above its disarmed pulse), a stop
  word (a clean close: exit without writing), a ready word and a tripped word set by the child.

Child (`main`): polls every min(timeout / 5, 10 ms). Pipe EOF (the parent exited or was killed)
-> the disarmed pulse to every motor channel, unless the parent set stop first; armed and no
progress for `timeout_s` -> the disarmed pulse, tripped = 1; then it exits either way. SIGTERM ->
the disarmed pulse, exit. It asks to be exempt from the OOM killer (oom_score_adj -1000, root
only). The writes go through the same `sysfs.Attr` code as the flight path, one open/write/close
per channel (a channel whose file fails is reported on stderr; the others are still written).

A trip is final for the run: the child has exited, the backend latches a kill when it sees the
tripped word, reports it, and flies on without a watchdog (README, Hardware).
"""

from __future__ import annotations

import json
import mmap
import os
import select
import signal
import subprocess
import sys
import time
from collections.abc import Sequence

PROGRESS, ARMED, STOP, READY, TRIPPED = range(5)  # word offsets in the shared page
_PAGE = mmap.PAGESIZE
_MASK = 0xFFFFFFFF


def write_disarmed(targets: Sequence[tuple[str, int]], why: str) -> int:
    """Write each (duty_cycle path, ns); returns how many writes failed (reported on stderr)."""
    from geol1.onboard.hw.sysfs import Attr, SysfsError

    failed = 0
    for path, ns in targets:
        try:
            a = Attr(path, "w")
            try:
                a.write(int(ns))
            finally:
                a.close()
        except SysfsError as exc:
            failed += 1
            print(f"geol1 watchdog: {exc}", file=sys.stderr, flush=True)
    print(f"geol1 watchdog: {why}: {len(targets) - failed} of {len(targets)} motors to the "
          "disarmed pulse", file=sys.stderr, flush=True)
    return failed


class Watchdog:
    """The parent's handle. targets: (duty_cycle path, disarmed pulse in ns) per motor channel;
    timeout_s: the longest stall tolerated while armed."""

    def __init__(self, targets: Sequence[tuple[str, int]], timeout_s: float) -> None:
        if not timeout_s > 0:
            raise ValueError(f"watchdog timeout must be > 0 s, got {timeout_s}")
        self.targets = [(str(p), int(ns)) for p, ns in targets]
        self.timeout_s = float(timeout_s)
        self.proc: subprocess.Popen | None = None
        self._w = -1
        self._mm: mmap.mmap | None = None
        self._mv: memoryview | None = None
        self._armed = False
        self._tripped = False

    @property
    def pid(self) -> int:
        return self.proc.pid if self.proc is not None else -1

    def start(self, ready_timeout: float = 10.0) -> None:
        """Spawn the child and wait (up to ready_timeout s) until it watches; RuntimeError if not."""
        shm = os.memfd_create("geol1-watchdog")  # close-on-exec: only the child gets it (pass_fds)
        try:
            os.ftruncate(shm, _PAGE)
            self._mm = mmap.mmap(shm, _PAGE)
            self._mv = memoryview(self._mm).cast("I")
            r, self._w = os.pipe()
            try:
                arg = json.dumps({"pipe": r, "shm": shm, "timeout_s": self.timeout_s,
                                  "targets": self.targets})
                self.proc = subprocess.Popen(
                    [sys.executable, "-m", "geol1.onboard.hw.watchdog", arg],
                    pass_fds=(r, shm), start_new_session=True, stdin=subprocess.DEVNULL)
            finally:
                os.close(r)
        finally:
            os.close(shm)
        t0 = time.monotonic()
        while not self._mv[READY]:
            if self.proc.poll() is not None or time.monotonic() - t0 > ready_timeout:
                self.stop()
                raise RuntimeError(f"the motor watchdog process did not start within {ready_timeout} s")
            time.sleep(0.005)

    def beat(self) -> None:
        """Progress: called on every backend call of the flight loop."""
        mv = self._mv
        if mv is not None:
            mv[PROGRESS] = (mv[PROGRESS] + 1) & _MASK

    def set_armed(self, armed: bool) -> None:
        """A motor is (True) or is not (False) above its disarmed pulse; counts as progress."""
        mv = self._mv
        if mv is not None:
            if armed != self._armed:
                mv[ARMED] = 1 if armed else 0
                self._armed = armed
            mv[PROGRESS] = (mv[PROGRESS] + 1) & _MASK

    @property
    def tripped(self) -> bool:
        return bool(self._mv[TRIPPED]) if self._mv is not None else self._tripped

    @property
    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def stop(self, disarm: bool = False, timeout: float = 2.0) -> None:
        """Release the child: with disarm it writes the disarmed pulses once more (a close whose
        own writes failed), without it exits silently. Waits for it (killed after `timeout` s)."""
        if self._mv is not None and not disarm:
            self._mv[STOP] = 1
        if self._w >= 0:
            os.close(self._w)
            self._w = -1
        if self.proc is not None:
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        if self._mv is not None:
            self._tripped = bool(self._mv[TRIPPED])
            self._mv.release()
            self._mv = None
        if self._mm is not None:
            self._mm.close()
            self._mm = None


def main(argv: Sequence[str]) -> int:
    """The child process (see the module docstring)."""
    cfg = json.loads(argv[0])
    pipe, timeout = int(cfg["pipe"]), float(cfg["timeout_s"])
    targets = [(p, int(ns)) for p, ns in cfg["targets"]]
    mm = mmap.mmap(int(cfg["shm"]), _PAGE)
    mv = memoryview(mm).cast("I")
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:  # the OOM killer should take anything but the process that stops the motors (needs root)
        with open("/proc/self/oom_score_adj", "w") as fh:
            fh.write("-1000")
    except OSError:
        pass

    def on_term(signum, frame):
        write_disarmed(targets, "SIGTERM")
        os._exit(0)

    signal.signal(signal.SIGTERM, on_term)
    poll = min(timeout / 5.0, 0.01)
    last = mv[PROGRESS]
    t_last = time.monotonic()
    mv[READY] = 1
    while True:
        ready, _, _ = select.select([pipe], [], [], poll)
        if ready and not os.read(pipe, 64):  # EOF: the parent closed or died
            if not mv[STOP]:
                write_disarmed(targets, "flight process gone")
            return 0
        now = time.monotonic()
        p = mv[PROGRESS]
        if p != last:
            last, t_last = p, now
        elif mv[ARMED] and now - t_last > timeout:
            write_disarmed(targets, f"no progress for {now - t_last:.3f} s while armed")
            mv[TRIPPED] = 1
            return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
