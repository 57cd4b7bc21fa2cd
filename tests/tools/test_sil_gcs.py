"""`geol1 sil --gcs`: a pymavlink GCS on loopback during a short lockstep flight over Zenoh sees one
vehicle (the onboard's HEARTBEAT, consecutive sequence per sender) and the onboard's own results
for its commands; a bad --gcs target stops the run before anything starts."""

from __future__ import annotations

import itertools
import json
import os
import subprocess
import sys
import threading
import time

os.environ.setdefault("MAVLINK20", "1")  # mavutil speaks MAVLink 2 (set before importing it)
from pymavlink import mavutil  # noqa: E402

from geol1.tools.sil import free_port, run_zenoh, summarize  # noqa: E402

R = mavutil.mavlink


def test_gcs_commands_get_the_onboards_results_and_one_coherent_vehicle(tmp_path):
    port = free_port()
    gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255, source_component=190)
    seen: dict = {"seq": {}, "hb": [], "acks": [], "texts": []}
    done = threading.Event()

    def client():
        sent = []
        while not done.is_set():
            m = gcs.recv_match(blocking=True, timeout=0.1)
            if m is None:
                continue
            k = (m.get_srcSystem(), m.get_srcComponent())
            seen["seq"].setdefault(k, []).append(m.get_seq())
            t = m.get_type()
            if t == "HEARTBEAT":
                seen["hb"].append((k, m.type, m.autopilot, m.base_mode))
                if k == (1, 1) and m.base_mode & R.MAV_MODE_FLAG_SAFETY_ARMED and not sent:
                    sent.append(time.monotonic())  # in flight: LAND, then an unsupported TAKEOFF
                    gcs.mav.command_long_send(1, 1, R.MAV_CMD_NAV_LAND, 0, 0, 0, 0, 0, 0, 0, 0)
                    gcs.mav.command_long_send(1, 1, R.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 0, 0)
            elif t == "COMMAND_ACK":
                seen["acks"].append((m.command, m.result, k))
            elif t == "STATUSTEXT":
                seen["texts"].append(m.text)

    th = threading.Thread(target=client, daemon=True)
    th.start()
    try:
        res = run_zenoh("hover", out=tmp_path / "run", duration=4.0, lockstep=True, seed=1,
                        gcs=f"udp:127.0.0.1:{port}", timeout=240)
    finally:
        time.sleep(0.3)
        done.set()
        th.join(timeout=5)
        gcs.close()
    assert (R.MAV_CMD_NAV_LAND, R.MAV_RESULT_ACCEPTED, (1, 1)) in seen["acks"], seen["acks"]  # was UNSUPPORTED
    assert (R.MAV_CMD_NAV_TAKEOFF, R.MAV_RESULT_UNSUPPORTED, (1, 1)) in seen["acks"]
    assert len(seen["acks"]) == 2  # the onboard's acks of the ground's commands are not forwarded
    assert any("land" in t for t in seen["texts"])
    # one autopilot at (1, 1): the onboard's (quadrotor, generic); no second stream of the bridge's
    assert {h[1:3] for h in seen["hb"] if h[0] == (1, 1)} == {(R.MAV_TYPE_QUADROTOR, R.MAV_AUTOPILOT_GENERIC)}
    n_hb = sum(1 for h in seen["hb"] if h[0] == (1, 1))
    assert n_hb <= 4 + 6  # the loop's 1 Hz (5 over 4 s of sim time) and a few start-up ones, no 50 Hz
    assert len(seen["seq"][(1, 200)]) > 100
    s = summarize(res, tmp_path / "run", True)["gcs"]
    assert s == json.loads((tmp_path / "run" / "summary.json").read_text())["gcs"]
    assert s["command_results"] == {"ACCEPTED": 1, "UNSUPPORTED": 1} and s["send_errors"] == 0
    assert s["acks_relayed"] == 2 and s["acks_unmatched"] >= 1
    # consecutive per sender as the GCS sees it: a gap only where a datagram did not reach the
    # client (on loopback: none, unless its socket buffer overflowed on a loaded machine)
    lost = s["sent"] - sum(map(len, seen["seq"].values()))
    gaps = {k: sum(1 for a, b in itertools.pairwise(q) if (b - a) % 256 != 1) for k, q in seen["seq"].items()}
    assert 0 <= lost <= 20 and sum(gaps.values()) <= lost, (gaps, lost)


def test_an_unresolvable_gcs_host_stops_the_run_before_it_starts(tmp_path):
    p = subprocess.run([sys.executable, "-m", "geol1.tools.cli", "sil", "--headless", "--lockstep", "--duration",
                        "1", "--out", str(tmp_path / "run"), "--gcs", "udp:nosuchhost.invalid:14550"],
                       capture_output=True, text=True, timeout=120, check=False)
    assert p.returncode == 1 and "Traceback" not in p.stderr, p.stderr
    assert "--gcs udp:nosuchhost.invalid:14550: cannot resolve host" in p.stderr.strip().splitlines()[-1]
    assert not (tmp_path / "run").exists()
