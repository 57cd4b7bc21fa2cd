"""The process shells' shared pieces (protocols.shell): --key and its loader, the signal stop flag,
one process per vehicle and role."""

import argparse
import hashlib
import json
import os
import signal
import subprocess
import sys
import threading
import time

import pytest

from geol1.protocols.shell import StopFlag, add_process_arguments, signing_key
from geol1.protocols.zenoh_bus import ZenohBus, zenoh_config
from proto_util import free_port


def _args(*argv):
    p = argparse.ArgumentParser()
    add_process_arguments(p)
    return p.parse_args(list(argv))


def test_no_key_is_none():
    args = _args()
    assert args.key is None and signing_key(args) is None


@pytest.mark.parametrize("content,secret", [
    (("ab" * 32 + "\n").encode(), bytes.fromhex("ab" * 32)),          # 64 hex characters
    (bytes(range(32)), bytes(range(32))),                              # 32 raw bytes
    (b"correct horse battery staple\n", hashlib.sha256(b"correct horse battery staple").digest()),
])
def test_key_file_forms(tmp_path, content, secret):
    f = tmp_path / "k"
    f.write_bytes(content)
    args = _args("--key", str(f))
    assert args.key == str(f) and signing_key(args) == secret


@pytest.mark.parametrize("make", ["missing", "empty", "directory"])
def test_bad_key_file_names_the_flag(tmp_path, make):
    f = tmp_path / "k"
    if make == "empty":
        f.write_bytes(b"  \n")
    elif make == "directory":
        f.mkdir()
    with pytest.raises(ValueError) as e:
        signing_key(_args("--key", str(f)))
    assert str(e.value).startswith(f"--key {f}: ")


# ---- signals: a process hammered with SIGINT/SIGTERM stops, its log closed ------------------
MCAP_MAGIC = b"\x89MCAP0\r\n"


@pytest.mark.parametrize("sigs", [(signal.SIGINT,), (signal.SIGINT, signal.SIGTERM)])
def test_signal_storm_stops_the_process(tmp_path, sigs):
    """Many signals in a burst (two quick Ctrl-Cs, a supervisor's repeated SIGTERMs): the onboard
    process ends (130) with its MCAP finished and its summary written. With a threading.Event
    set in the handler, a signal arriving inside the first handler's Event.set re-entered its
    Condition's lock and the process hung for ever (QA: 2 of 6 runs)."""
    port = free_port()
    seen = threading.Event()
    bus = ZenohBus("sigq", "probe", zenoh_config(listen=[f"tcp/127.0.0.1:{port}"]))
    try:
        bus.watch_alive("geol1/sigq/onboard/alive", lambda k, alive: alive and seen.set())
        p = subprocess.Popen([sys.executable, "-m", "geol1.tools.cli", "onboard", "--vehicle-id", "sigq",
                              "--connect", f"tcp/127.0.0.1:{port}", "--duration", "5", "--out", str(tmp_path)],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            assert seen.wait(60), "the onboard never declared its liveliness token"
            time.sleep(0.5)  # (its handlers are installed just after the token)
            for i in range(300):
                if p.poll() is not None:
                    break
                os.kill(p.pid, sigs[i % len(sigs)])
            _, err = p.communicate(timeout=60)  # generous: a deadlock never ends
        finally:
            if p.poll() is None:
                p.kill()
                p.wait()
    finally:
        bus.close()
    assert p.returncode == 130, err
    assert "Traceback" not in err, err
    assert (tmp_path / "onboard.mcap").read_bytes().endswith(MCAP_MAGIC)  # the log was closed
    assert json.loads((tmp_path / "onboard.json").read_text())


def test_stop_flag_reads_like_an_event():
    s = StopFlag()
    assert not s.is_set() and s.wait(0.0) is False and s.wait(0.05) is False
    s.set()
    assert s.is_set() and s.wait() is True and s.wait(0.0) is True


# ---- one process per vehicle and role ------------------------------------------------------
def test_a_second_process_of_a_vehicle_and_role_is_refused(tmp_path):
    """A hub (plant) listens, an onboard of vehicle `dupq` connects to it; a second `geol1 onboard`
    of `dupq` through the same hub is refused on one line naming the vehicle and role (QA: it
    joined silently and its disarmed actuator frames mixed with the real one's), before its log
    is opened; an exclusive bus of another vehicle, or after the first has gone, opens. (The
    processes listen, as by default: a peer does not forward another peer's token, so the check
    sees the first onboard over the direct link gossip makes, protocols.zenoh_bus.default_listen.)"""
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    hub = ZenohBus("dupq", "plant", zenoh_config(listen=[ep]))
    first = ZenohBus("dupq", "onboard", zenoh_config(connect=[ep]), exclusive=True)
    try:
        p = subprocess.run([sys.executable, "-m", "geol1.tools.cli", "onboard", "--vehicle-id", "dupq",
                            "--connect", ep, "--duration", "5", "--out", str(tmp_path / "second")],
                           capture_output=True, text=True, timeout=120)
        assert p.returncode == 1 and "Traceback" not in p.stderr, p.stderr
        last = p.stderr.strip().splitlines()[-1]
        assert last.startswith("geol1 onboard: error: another onboard of vehicle 'dupq' is already running"), last
        assert not (tmp_path / "second").exists()  # no log opened (it would have truncated the first
        # one's in a shared --out), not even an empty directory (QA)
        with pytest.raises(ValueError, match="another onboard of vehicle 'dupq'"):
            ZenohBus("dupq", "onboard", zenoh_config(connect=[ep]), exclusive=True)
        ZenohBus("dupq2", "onboard", zenoh_config(connect=[ep]), exclusive=True).close()
        ZenohBus("dupq", "ground", zenoh_config(connect=[ep]), exclusive=True).close()
        first.close()
        first = None
        again = None
        deadline = time.monotonic() + 30  # (the token goes with the session, within ms)
        while again is None:
            try:
                again = ZenohBus("dupq", "onboard", zenoh_config(connect=[ep]), exclusive=True)
            except ValueError:
                assert time.monotonic() < deadline, "the closed onboard's token never went"
                time.sleep(0.1)
        again.close()
    finally:
        if first is not None:
            first.close()
        hub.close()
