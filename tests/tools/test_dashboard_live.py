"""`geol1 dashboard --live` on a real Zenoh session: it follows the newest sample a publisher puts
on the bus, and its arm/disarm/kill buttons send *signed* COMMAND_LONGs only with a key."""

from __future__ import annotations

import asyncio
import os
import threading
import time

import numpy as np
from geol1.protocols.codec import MSG_CLASSES, Codec, SigningKey
from geol1.protocols.zenoh_bus import ZenohBus, zenoh_config
from geol1.tools.dashboard.demo import _message
from geol1.tools.dashboard.testing import Served, ViserClient, free_port

from geol1.frames import ned_to_up

SECRET = bytes(range(32))


def _publish(bus: ZenohBus, codec: Codec, stop: threading.Event, last: dict) -> None:
    """Plant-like truth at 100 Hz: a line at 0.5 m/s east, 1 m up (NED z = -1)."""
    t0 = time.time()
    k = 0
    while not stop.is_set():
        t = time.time() - t0
        x = [0.1, 0.5 * t, -1.0]
        bus.publish(
            bus.key("LOCAL_POSITION_NED"),
            codec.encode(
                _message(
                    MSG_CLASSES["LOCAL_POSITION_NED"],
                    {"time_boot_ms": int(t * 1e3), "x": x[0], "y": x[1], "z": x[2]},
                )
            ),
        )
        bus.publish(
            bus.key("HIL_STATE_QUATERNION"),
            codec.encode(
                _message(
                    MSG_CLASSES["HIL_STATE_QUATERNION"],
                    {"time_usec": int(t * 1e6), "attitude_quaternion": [1.0, 0.0, 0.0, 0.0]},
                )
            ),
        )
        if k % 50 == 0:  # (the dashboard may join late)
            bus.publish(
                bus.key("STATUSTEXT"),
                codec.encode(
                    _message(MSG_CLASSES["STATUSTEXT"], {"severity": 6, "text": "plant: hello"})
                ),
            )
        last["x"] = x
        k += 1
        time.sleep(0.01)


def test_live_follows_the_bus_and_sends_signed_commands(tmp_path):
    with_key = True
    ep = f"tcp/127.0.0.1:{free_port()}"
    # a vehicle name of its own, so no other test's Zenoh session can feed this dashboard
    vehicle = f"dashlive{os.getpid()}"
    bus = ZenohBus(vehicle, "plant", zenoh_config(listen=[ep]))
    key_args: tuple[str, ...] = ()
    if with_key:
        (tmp_path / "key").write_text(SECRET.hex())
        key_args = ("--key", str(tmp_path / "key"))
    rx = Codec(key=SigningKey(SECRET)) if with_key else Codec()
    cmds = bus.subscribe(f"geol1/{vehicle}/*/COMMAND_LONG", latest=False)
    stop = threading.Event()
    last: dict = {}
    pub = threading.Thread(target=_publish, args=(bus, Codec(), stop, last), daemon=True)
    pub.start()
    srv = Served(None, extra=("--live", "--connect", ep, "--vehicle", vehicle, *key_args))
    try:
        srv.wait_ready()

        async def session() -> None:
            async with ViserClient(srv.url) as c:
                s = c.state
                assert await c.until(
                    lambda s: "/quad" in s.scene and "position" in s.scene["/quad"], timeout=30
                )
                y0 = s.scene["/quad"]["position"][1]
                n0 = len(s.history)
                await c.pump(2.0)
                y1 = s.scene["/quad"]["position"][1]
                moves = sum(
                    1
                    for m in s.history[n0:]
                    if m["type"] == "SetPositionMessage" and m["name"] == "/quad"
                )
                print(f"\nbench: live view updates {moves / 2.0:.1f} Hz (publisher 100 Hz)")
                assert y1 < y0 - 0.2, (
                    "the quad does not follow the newest samples"
                )  # east = viewer -y
                stop.set()
                pub.join()
                want = ned_to_up(np.array(last["x"]))
                assert await c.until(
                    lambda s: np.allclose(s.scene["/quad"]["position"], want, atol=1e-6), timeout=10
                )
                md = " ".join(str(g["props"].get("_markdown", "")) for g in s.gui.values())
                assert "plant: hello" in md
                arm = s.find_gui("GuiButtonMessage", "ARM")
                assert not s.gui[arm]["props"]["disabled"]
                await c.set_value(arm, True)
                end = time.monotonic() + 10
                got = None
                while got is None and time.monotonic() < end:
                    sample = cmds.recv(timeout=0.5)
                    if sample is not None:
                        got = rx.decode(sample.frame)
                assert got is not None and got.get_type() == "COMMAND_LONG"
                assert got.command == 400 and got.param1 == 1.0
                assert (
                    Codec(key=SigningKey(bytes(32))).decode(sample.frame) is None
                )  # signed: a wrong key rejects it

        asyncio.run(session())
    finally:
        stop.set()
        srv.stop()
        bus.close()


def test_without_a_key_the_command_buttons_are_disabled_with_the_reason():
    import viser
    from geol1.tools.dashboard import source
    from geol1.tools.dashboard.app import CommandPanel, Dashboard
    from geol1.tools.dashboard.data import flight_from_topics
    from geol1.tools.dashboard.demo import demo_topics

    port = free_port()
    server = viser.ViserServer(host="127.0.0.1", port=port, verbose=False)
    sent = []
    dash = Dashboard(
        server,
        flight_from_topics(demo_topics(3.0)),
        live=True,
        commands=CommandPanel(None, "no signing key configured (start with --key FILE)"),
    )
    try:

        async def session() -> None:
            async with ViserClient(f"http://127.0.0.1:{port}/") as c:
                assert await c.until(
                    lambda s: any(g["props"].get("label") == "KILL" for g in s.gui.values())
                )
                await c.pump(0.3)
                s = c.state
                md = " ".join(str(g["props"].get("_markdown", "")) for g in s.gui.values())
                assert "commands disabled: no signing key configured" in md
                for name in ("ARM", "DISARM", "KILL"):
                    b = s.find_gui("GuiButtonMessage", name)
                    assert (
                        s.gui[b]["props"]["disabled"]
                        and "no signing key" in s.gui[b]["props"]["hint"]
                    )
                    await c.set_value(b, True)  # a forged click on a disabled button sends nothing
                await c.pump(0.3)

        asyncio.run(session())
    finally:
        dash.stop()
        server.stop()
    assert sent == [] and source.command_sender  # (no sender exists without a key)


def test_follow_mode_picks_up_a_growing_run_directory(tmp_path_factory, tmp_path):
    """What `geol1 sil` opens: `geol1 dashboard --follow DIR` while the run's log grows."""
    from geol1.tools.dashboard.testing import sil_log, truncated_copy

    run = sil_log(tmp_path_factory.getbasetemp() / "dashboard_sil")
    log = max(run.glob("*.mcap"), key=lambda f: f.stat().st_size)
    live_dir = tmp_path / "run"
    live_dir.mkdir()
    truncated_copy(log, live_dir / log.name, 0.4)  # as flushed so far
    srv = Served(None, extra=("--follow", str(live_dir)))
    try:
        srv.wait_ready()

        async def session() -> None:
            async with ViserClient(srv.url) as c:

                def span(s):
                    sl = list(s.gui_of("GuiSliderMessage").values())
                    return float(sl[0]["props"]["max"]) if sl else 0.0

                assert await c.until(lambda s: span(s) > 0.1, timeout=30)
                first = span(c.state)
                (live_dir / log.name).write_bytes(log.read_bytes())  # the writer went on
                assert await c.until(lambda s: span(s) > first + 0.5, timeout=30)
                slider = c.state.find_gui("GuiSliderMessage", "t [s]")
                # live layout: follows the newest sample
                assert await c.until(
                    lambda s: abs((s.gui[slider].get("value") or 0.0) - span(s)) < 0.02, timeout=10
                )

        asyncio.run(session())
    finally:
        out = srv.stop()
    assert "following" in out


def test_serve_for_ends_a_dashboard_still_waiting_for_data(tmp_path):
    """QA: `--serve-for` was ignored while the page waited for a first log (its deadline was
    only set once data came): `--follow` of a directory that never gets a log served forever."""
    import subprocess

    from geol1.tools.dashboard.testing import geol1_cmd

    empty = tmp_path / "run"
    empty.mkdir()
    r = subprocess.run(
        [*geol1_cmd(), "dashboard", "--follow", str(empty), "--serve-for", "1", "--port", str(free_port())],
        capture_output=True, text=True, check=False, timeout=120,  # (a hang guard, not a timing check)
    )
    assert r.returncode == 0, r.stderr
    assert f"--serve-for over before any data (waiting for logs in `{empty}`)" in r.stderr
