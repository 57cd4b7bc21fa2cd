"""The forked log writer (`protocols.log_writer`): the same records as `McapLogger`, a finished
file when the parent is SIGKILLed, and a loud error when the writer dies."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from geol1.protocols import log_writer
from geol1.protocols.codec import Codec
from geol1.protocols.log_writer import LogWriterError, McapWriterProcess
from geol1.protocols.mcap_log import McapLogger, is_indexed, iter_records
from geol1.so3 import R_to_quat, euler_zyx_to_R

pytestmark = pytest.mark.skipif(not log_writer.available(), reason="needs os.fork")


def _frames(n: int, seed: int = 0):
    """(key, frame, log_ns, pub_ns): truth, telemetry (both derive poses), IMU and bad frames."""
    rng = np.random.default_rng(seed)
    plant, onboard = Codec(1, 25), Codec(1, 1)
    out = []
    for i in range(n):
        t_ns = i * 1_000_000
        q = R_to_quat(euler_zyx_to_R(*rng.uniform(-1, 1, 3)))
        out.append(("geol1/quad0/plant/LOCAL_POSITION_NED",
                    plant.pack("LOCAL_POSITION_NED", time_boot_ms=i, x=float(rng.normal()), z=-1.5), t_ns, t_ns))
        out.append(("geol1/quad0/plant/HIL_STATE_QUATERNION",
                    plant.pack("HIL_STATE_QUATERNION", time_usec=i * 1000, attitude_quaternion=q.tolist()), t_ns, t_ns))
        out.append(("geol1/quad0/onboard/GEOL1_L1_TELEMETRY",
                    onboard.pack("GEOL1_L1_TELEMETRY", time_usec=i * 1000, q_hat=q.tolist(), q_d=[1, 0, 0, 0],
                                 Psi=float(rng.uniform())), t_ns + 1, t_ns))
        if i % 17 == 0:
            out.append(("geol1/quad0/plant/HIL_SENSOR", bytes(rng.integers(0, 256, int(rng.integers(0, 40)))),
                        t_ns + 2, t_ns))
    return out


def _records(path):
    return [(r.topic, r.schema, r.log_time, r.publish_time, r.data) for r in iter_records(path)]


@pytest.mark.parametrize("batch", [1, 97, 1 << 16])
def test_writer_process_writes_the_records_mcaplogger_writes(tmp_path, batch):
    frames = _frames(300)
    ref = McapLogger(tmp_path / "ref.mcap", timer=False, metadata={"seed": "1"})
    for f in frames:
        ref.record(*f)
    ref.close()
    w = McapWriterProcess(tmp_path / "child.mcap", metadata={"seed": "1"}, batch_bytes=batch)
    for f in frames:
        w.record(*f)
    w.close()
    assert w.count == len(frames) and w.cpu_s > 0
    assert is_indexed(tmp_path / "child.mcap")
    assert _records(tmp_path / "child.mcap") == _records(tmp_path / "ref.mcap")


def test_a_sigkilled_parent_leaves_a_finished_log_of_what_it_handed_over(tmp_path):
    path = tmp_path / "k.mcap"
    code = f"""
import os, signal, sys
sys.path.insert(0, {os.path.dirname(__file__)!r})
from test_protocols_log_writer import _frames
from geol1.protocols.log_writer import McapWriterProcess
w = McapWriterProcess({str(path)!r}, batch_bytes=1)
for f in _frames(50):
    w.record(*f)
print(w.count, flush=True)
os.kill(os.getpid(), signal.SIGKILL)
"""
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert p.returncode == -signal.SIGKILL
    n = int(p.stdout.split()[0])
    deadline = time.monotonic() + 30
    while not is_indexed(path) and time.monotonic() < deadline:  # the orphaned child finishes it
        time.sleep(0.05)
    assert is_indexed(path)
    bus = [r for r in _records(path) if r[0].startswith("geol1/")]
    assert len(bus) == n


def test_a_dead_writer_is_an_error_not_a_silent_loss(tmp_path):
    w = McapWriterProcess(tmp_path / "d.mcap", batch_bytes=1)
    os.kill(w._pid, signal.SIGKILL)
    time.sleep(0.2)
    with pytest.raises(LogWriterError, match="log writer"):
        for f in _frames(2000):  # the pipe breaks (or close finds the writer gone)
            w.record(*f)
        w.close()


def test_a_group_sigterm_does_not_cut_the_log_short(tmp_path):
    """SIGTERM to the whole process group (timeout(1), kill -- -PGID, a service manager) reaches
    the writer too: it ignores it and finishes the file when the parent closes (QA: it died
    mid-file, the run's log unindexed)."""
    w = McapWriterProcess(tmp_path / "t.mcap", batch_bytes=1)
    frames = _frames(200)
    for f in frames[:100]:
        w.record(*f)
    os.kill(w._pid, signal.SIGTERM)
    time.sleep(0.2)
    for f in frames[100:]:
        w.record(*f)
    w.close()
    assert is_indexed(tmp_path / "t.mcap") and w.count == len(frames)


def test_a_writer_that_takes_no_data_ends_the_wait(tmp_path, monkeypatch):
    """A writer that stops taking data (SIGSTOPped here) must not block the run for ever, deaf
    to Ctrl-C: `abort` (the run's stop flag) ends the wait at once, and without it the wait ends
    after STALL_S."""
    import geol1.protocols.log_writer as lw

    monkeypatch.setattr(lw, "STALL_S", 1.0)
    for abort in (lambda: True, None):
        w = McapWriterProcess(tmp_path / f"s{abort is None}.mcap", batch_bytes=1 << 16)
        w.abort = abort
        os.kill(w._pid, signal.SIGSTOP)
        try:
            f = _frames(1)[0]
            with pytest.raises(LogWriterError, match="took no data"):
                for _ in range(2_000_000):  # far more than the pipe holds
                    w.record(*f)
        finally:
            os.kill(w._pid, signal.SIGKILL)
            w._reap()
