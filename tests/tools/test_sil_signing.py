"""`geol1 sil --key FILE`: the flight is signed end to end — in one process and as three OS
processes over Zenoh (the key file handed to each): the ground signs its commands and
setpoints, the onboard requires them signed and flies; a bad key file is named before anything
starts."""

from __future__ import annotations

import json
import subprocess
import sys

from geol1.protocols.codec import SigningKey
from geol1.tools.sil import run_inproc, run_zenoh


def test_inproc_flight_with_a_key_is_signed_and_flies(tmp_path):
    from geol1.protocols import mavlink_geol1 as dialect
    from geol1.protocols.codec import Codec

    kill = Codec(255, 190).encode(dialect.MAVLink_command_long_message(1, 1, 400, 0, 0.0, 21196, 0, 0, 0, 0, 0))

    def unsigned_kill(t, nodes):
        if abs(t - 0.5) < 1e-9:
            b = nodes["onboard"].bus.net.bus("quad0", "gcs")
            b.publish(b.key("COMMAND_LONG"), kill, t)

    res = run_inproc("hover", out=tmp_path / "run", duration=1.0, key=SigningKey(b"k" * 32), faults=unsigned_kill)
    ob = res["onboard"]
    assert ob["state"] == "FLYING" and ob["signing"] and res["ground"]["signing"]
    assert ob["gcs_command_rx"]["unsigned"] == 1  # the injected kill, refused
    assert ob["setpoint_rx"]["delivered"] > 100 and ob["setpoint_rx"]["rejected"] == 0
    assert ob["command_rx"]["delivered"] == 1 and ob["command_rx"]["rejected"] == 0  # the arm command


def test_zenoh_processes_get_the_key(tmp_path):
    key = tmp_path / "key.txt"
    key.write_text("correct horse battery staple\n")  # a passphrase (SHA-256, as MAVProxy)
    run_zenoh("hover", out=tmp_path / "run", duration=1.0, lockstep=True, key_file=str(key), timeout=240)
    ob = json.loads((tmp_path / "run" / "onboard.json").read_text())
    assert ob["state"] == "FLYING" and ob["setpoint_rx"]["rejected"] == 0 and ob["setpoint_rx"]["delivered"] > 100
    assert ob["signing"] and json.loads((tmp_path / "run" / "ground.json").read_text())["signing"]


def test_a_missing_key_file_is_named_before_anything_starts(tmp_path):
    p = subprocess.run([sys.executable, "-m", "geol1.tools.cli", "sil", "--bus", "inproc", "--headless",
                        "--duration", "0.5", "--key", str(tmp_path / "nope"), "--out", str(tmp_path / "run")],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode != 0 and "--key" in p.stderr and "nope" in p.stderr and "Traceback" not in p.stderr
    assert not (tmp_path / "run").exists()
