"""`geol1 dashboard --log` served for real: viser's websocket protocol (scene nodes, plot data,
scrub/play/step round trips) and a real headless Chromium (render, play, scrub, screenshot,
console clean). Set GEOL1_DOCS_SCREENSHOT=1 to refresh docs/dashboard.png from this test."""

from __future__ import annotations

import asyncio
import os
import shutil
import time
from pathlib import Path

import numpy as np
import pytest
from geol1.tools.dashboard import source
from geol1.tools.dashboard.data import ViewerTrack
from geol1.tools.dashboard.testing import (
    CHROMIUM_ARGS,
    KEEP_UPLOT_TESTPOINTS,
    PLAYHEAD_JS,
    Served,
    ViserClient,
    chromium_path,
    damaged_run,
    image_stats,
    playhead_of,
    sil_log,
    truncated_run,
)

REPO = Path(__file__).resolve().parents[2]
NODES = (
    "/ground",
    "/quad",
    "/quad/arm0",
    "/quad/arm1",
    "/quad/body",
    "/quad/rotor1",
    "/quad/rotor2",
    "/quad/rotor3",
    "/quad/rotor4",
    "/quad/thrust",
    "/ghost",
    "/ghost/rotor1",
    "/desired",
    "/trail/desired",
)


@pytest.fixture(scope="module")
def flight_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return sil_log(tmp_path_factory.getbasetemp() / "dashboard_sil")


@pytest.fixture(scope="module")
def flight(flight_log):
    return source.load_log(flight_log)


@pytest.fixture(scope="module")
def served(flight_log):
    srv = Served(flight_log)
    srv.t_ready = srv.wait_ready()
    yield srv
    srv.stop()


def _decoded(state) -> bool:
    """The whole log is in (the page fills in while a big log decodes)."""
    return any(
        str(g["props"].get("_markdown", "")).startswith("decoded ") for g in state.gui.values()
    )


def _plots(state):
    return {g["props"]["title"]: g for g in state.gui_of("GuiUplotMessage").values()}


def _playheads(state):
    return [playhead_of(g["props"]) for g in state.gui_of("GuiUplotMessage").values()]


async def _ws_session(url: str, fd) -> None:
    async with ViserClient(url) as c:
        assert await c.until(
            lambda s: (
                "ReplayDoneMessage" in s.types
                and len(s.gui_of("GuiUplotMessage")) >= 5
                and _decoded(s)
            )
        )
        await c.pump(0.5)
        s = c.state
        for name in NODES:
            assert name in s.scene, f"scene node {name} missing (have {sorted(s.scene)})"
        seg = s.scene["/trail/desired"]["props"]["points"]
        assert seg.size >= 6 and np.all(np.isfinite(seg))

        plots = _plots(s)
        titles = " | ".join(plots)
        for want in ("‖x − x_d‖", "Ψ", "θ vs θ̂ vs C(s)θ̂, x", "rotor commands"):
            assert want in titles, f"no plot {want!r} in {titles}"
        for title, g in plots.items():
            data = g["props"]["data"]
            assert len(data) == len(g["props"]["series"]) >= 2, title
            n = len(data[0])
            assert 100 < n <= 5000, title  # decimated: a few thousand points at most
            for a in data:
                assert len(a) == n and np.all(np.isfinite(a)), f"{title}: non-finite or ragged data"
            assert np.all(np.diff(data[0]) >= 0)
            assert data[0][-1] == pytest.approx(fd.duration, abs=0.02)

        md = " ".join(str(g["props"].get("_markdown", "")) for g in s.gui.values())
        assert "figure (whole log)" in md and "run summary" in md  # sil's summary.json shown too
        assert f"{fd.summary()['pos_err_mean']:.4f}" in md

        # scrub: the slider is what a browser sends on drag
        slider = s.find_gui("GuiSliderMessage", "t [s]")
        track = ViewerTrack.of(fd)
        for frac in (0.5, 0.2):
            t_rel = round(frac * fd.duration, 2)
            want = track.at(fd.t_start + t_rel)
            await c.set_value(slider, t_rel)
            ok = await c.until(
                lambda s: (
                    np.allclose(
                        s.scene["/quad"].get("position", np.full(3, np.nan)), want["p"], atol=1e-5
                    )
                    and np.allclose(
                        np.abs(s.scene["/quad"].get("wxyz", np.zeros(4)) @ want["q"]),
                        1.0,
                        atol=1e-5,
                    )
                    and all(abs(p - t_rel) < 1e-6 for p in _playheads(s))
                ),
                timeout=10,
            )
            assert ok, (
                f"scrub to {t_rel}: quad at {s.scene['/quad'].get('position')} vs {want['p']}, "
                f"playheads {_playheads(s)}"
            )
            np.testing.assert_allclose(s.scene["/desired"]["position"], want["p_d"], atol=1e-5)
            np.testing.assert_allclose(
                np.abs(s.scene["/ghost"]["wxyz"] @ want["q_hat"]), 1.0, atol=1e-5
            )

        # step +1 s, then one sample back
        steps = s.find_gui("GuiButtonGroupMessage", "step")
        await c.set_value(steps, "+1 s")
        assert await c.until(
            lambda s: all(abs(p - (t_rel + 1.0)) < 1e-6 for p in _playheads(s)), timeout=10
        )
        await c.set_value(steps, "−1")
        ts = fd.sample_times() - fd.t_start
        prev = float(ts[np.searchsorted(ts, t_rel + 1.0 - 1e-12) - 1])
        assert await c.until(lambda s: all(abs(p - prev) < 1e-6 for p in _playheads(s)), timeout=10)

        # play at 2x for a moment: the slider value (sent back to clients) moves forward
        speed = s.find_gui("GuiDropdownMessage", "speed")
        await c.set_value(speed, "2×")
        play = s.find_gui("GuiButtonMessage", "Play")
        await c.set_value(play, True)
        assert await c.until(lambda s: (s.gui[slider].get("value") or 0) > prev + 0.3, timeout=10)
        await c.set_value(play, True)  # pause
        await c.pump(0.3)
        v = s.gui[slider]["value"]
        await c.pump(0.5)
        assert s.gui[slider]["value"] == v, "still playing after pause"


def test_websocket_protocol_scene_plots_and_transport(served, flight):
    asyncio.run(_ws_session(served.url, flight))


def test_the_scrub_slider_carries_the_event_marks(served, flight):
    """QA: `slider.marks = ...` set a plain attribute in viser 1.1 and no mark reached the
    browser; the client's slider props now hold one mark per flight event."""
    want = [{"value": round(e.t - flight.t_start, 2), "label": e.kind[0].upper()} for e in flight.events[:24]]
    assert [m["label"] for m in want][:2] == ["S", "S"]  # armed, flying (the onboard's events)

    async def check() -> list:
        async with ViserClient(served.url) as c:
            def marked(s) -> bool:
                try:
                    return bool(s.gui[s.find_gui("GuiSliderMessage", "t [s]")]["props"].get("_marks"))
                except KeyError:
                    return False

            assert await c.until(  # the whole flight's marks: once decoding is done
                lambda st: marked(st) and any(
                    str(g["props"].get("_markdown", "")).startswith("decoded ") for g in st.gui.values()
                ),
                timeout=60,
            )
            await c.pump(0.3)
            slider = c.state.find_gui("GuiSliderMessage", "t [s]")
            return list(c.state.gui[slider]["props"]["_marks"])

    marks = asyncio.run(check())
    assert [{"value": round(float(m["value"]), 2), "label": m["label"]} for m in marks] == want


def test_truncated_log_is_served_with_a_recover_offer(flight_log, tmp_path):
    run, cut_name = truncated_run(flight_log, tmp_path / "run", 0.6)
    srv = Served(run)
    try:
        srv.wait_ready()

        async def check() -> None:
            async with ViserClient(srv.url) as c:
                assert await c.until(
                    lambda s: len(s.gui_of("GuiUplotMessage")) >= 3 and _decoded(s)
                )
                await c.pump(0.3)
                md = " ".join(str(g["props"].get("_markdown", "")) for g in c.state.gui.values())
                assert "no index" in md
                button = c.state.find_gui("GuiButtonMessage", "Recover log (rewrite with index)")
                await c.set_value(button, True)
                assert await c.until(
                    lambda s: any(
                        "recovered" in str(g["props"].get("_markdown", "")) for g in s.gui.values()
                    ),
                    timeout=20,
                )

        asyncio.run(check())
    finally:
        out = srv.stop()
    assert "replaying" in out
    recovered = run / cut_name.replace(".mcap", ".recovered.mcap")
    assert recovered.exists() and not source.load_log(recovered, siblings=False).truncated


def test_a_damaged_chunk_is_named_on_the_page(flight_log, tmp_path):
    """QA: a corrupted chunk of an indexed log was silently dropped (or read as garbage); the
    page now says which chunk of which file and how many messages it lost."""
    run, name, lost = damaged_run(flight_log, tmp_path / "run")
    srv = Served(run)
    try:
        srv.wait_ready()

        async def check() -> str:
            async with ViserClient(srv.url) as c:
                assert await c.until(
                    lambda s: any(
                        "damaged log:" in str(g["props"].get("_markdown", "")) for g in s.gui.values()
                    ),
                    timeout=30,
                )
                return " ".join(str(g["props"].get("_markdown", "")) for g in c.state.gui.values())

        md = asyncio.run(check())
    finally:
        srv.stop()
    assert f"damaged log: {name}: chunk " in md and f"{lost} messages lost" in md, md


def test_summary_shows_a_small_psi_and_deadline_misses_per_process(flight_log, tmp_path):
    """QA: Ψ printed as 0.0000 (fixed .4f) and "deadline misses" was plant + onboard summed,
    unlabeled. A real run's log merged with GEOL1_LOOP_TIMING of two processes, served."""
    from geol1.protocols.codec import Codec
    from geol1.protocols.mcap_log import McapLogger, merge

    c = Codec()
    timing = tmp_path / "timing.mcap"
    lg = McapLogger(timing, timer=False, poses=False)
    for i in range(3):
        t = (i + 1) * 500_000_000
        for proc, misses in (("plant", 7 * i), ("onboard", i)):
            lg.record(f"geol1/quad0/{proc}/GEOL1_LOOP_TIMING",
                      c.pack("GEOL1_LOOP_TIMING", time_usec=t // 1000, process=proc.encode(), rate_hz=1000,
                             ticks=1000 * i, deadline_misses=misses, period_p50_us=1000, period_p99_us=1100),
                      t, t)
    lg.close()
    (tmp_path / "m").mkdir()
    merged = tmp_path / "m" / "flight.mcap"
    merge([*sorted(flight_log.glob("*.mcap")), timing], merged)
    fd = source.load_log(merged)
    s = fd.summary()
    assert s["deadline_misses_plant"] == 14 and s["deadline_misses_onboard"] == 2
    assert s["psi_mean"] < 0.05  # an L1 flight: "0.0000"-small at .4f
    srv = Served(merged)
    try:
        srv.wait_ready()

        async def check() -> str:
            async with ViserClient(srv.url) as c:
                # the summary of the whole flight: once decoding is done (partial flights are
                # shown while a log decodes)
                assert await c.until(
                    lambda st: any(str(g["props"].get("_markdown", "")).startswith("decoded ")
                                   for g in st.gui.values()),
                    timeout=60,
                )
                await c.pump(0.5)
                return next(str(g["props"]["_markdown"]) for g in c.state.gui.values()
                            if "figure (whole log)" in str(g["props"].get("_markdown", "")))

        md = asyncio.run(check())
    finally:
        srv.stop()
    psi_row = next(line for line in md.splitlines() if line.startswith("| Ψ |"))
    assert psi_row == f"| Ψ | {s['psi_mean']:.3g} | {s['psi_std']:.3g} | {s['psi_max']:.3g} |"
    assert "deadline misses (count) onboard 2, plant 14" in md, md


@pytest.mark.skipif(
    chromium_path() is None, reason="no chromium (apt-get install -y chromium; .ci/run does)"
)
def test_headless_chromium_renders_plays_and_scrubs(served, flight, tmp_path):
    from playwright.sync_api import sync_playwright

    srv = served
    with sync_playwright() as p:
        browser = p.chromium.launch(
            executable_path=chromium_path(), headless=True, args=list(CHROMIUM_ARGS)
        )
        page = browser.new_page(viewport={"width": 1280, "height": 800})
        page.add_init_script(KEEP_UPLOT_TESTPOINTS)
        errors: list[str] = []
        page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
        page.on("pageerror", lambda e: errors.append(f"pageerror: {e}"))
        t_goto = time.perf_counter()
        page.goto(srv.url)
        page.get_by_text("decoded ").wait_for(timeout=60_000)
        page.wait_for_function(
            "() => Object.keys(window.__viserTestpoints?.uplots ?? {}).length >= 5"
            " && window.__viserMutable?.nodeRefFromName?.['/quad'] !== undefined",
            timeout=60_000,
        )
        t_page = time.perf_counter() - t_goto
        print(
            f"\nbench: page interactive {t_page:.2f} s after loading it "
            f"(server up {srv.t_ready:.2f} s after start; {flight.duration:.1f} s log)"
        )

        # scrub by clicking the slider track at 70 %: charts and the 3-D quad follow
        box = page.get_by_role("slider").evaluate(
            "e => { const r = e.parentElement.getBoundingClientRect(); return [r.x, r.y, r.width, r.height]; }"
        )
        t0 = time.perf_counter()
        page.mouse.click(box[0] + 0.7 * box[2], box[1] + box[3] / 2)
        page.wait_for_function(
            f"() => {{ const v = ({PLAYHEAD_JS})(); return v.length && v.every(t => Math.abs(t - v[0]) < 1e-9)"
            f" && Math.abs(v[0] - {0.7 * flight.duration}) < {0.05 * flight.duration}; }}",
            timeout=20_000,
            polling="raf",
        )
        dt_scrub = time.perf_counter() - t0
        t_rel = page.evaluate(PLAYHEAD_JS)[0]
        track = ViewerTrack.of(flight)
        # the logged pose held at t (zero-order hold); the playhead's float time may sit on a sample
        # boundary, so the sample either side of it counts too (seen once under load)
        wants = [[float(v) for v in track.at(flight.t_start + t_rel + d)["p"]] for d in (0.0, -0.004, 0.004)]
        want = wants[0]
        quad_js = (
            "() => { const m = window.__viserMutable, o = m.nodeRefFromName['/quad'].position;"
            " return [m.nodePoseData['/quad']?.position, [o.x, o.y, o.z]]; }"
        )
        try:  # the pose the client received, and the three.js object it moved
            page.wait_for_function(
                f"(ws) => ws.some(w => ({quad_js})().every(p => p && p.every((v, i) => Math.abs(v - w[i]) < 1e-4)))",
                arg=wants,
                timeout=10_000,
            )
        except Exception:
            raise AssertionError(
                f"quad at {page.evaluate(quad_js)}, want {want} (t = {t_rel})"
            ) from None
        print(
            f"bench: scrub -> every chart updated in {1e3 * dt_scrub:.0f} ms (browser, incl. polling)"
        )

        # play from there: the playhead of every chart moves forward
        page.get_by_role("button", name="Play", exact=True).click()
        pause = page.get_by_role("button", name="Pause", exact=True)
        pause.wait_for(timeout=10_000)  # the label follows the state
        page.wait_for_function(
            f"() => ({PLAYHEAD_JS})().every(t => t > {t_rel + 0.2})", timeout=20_000
        )
        try:  # (a short log may have played to its end already)
            pause.click(timeout=2_000)
        except Exception:  # noqa: BLE001
            pass
        page.wait_for_timeout(700)  # let the software renderer settle before the picture
        shot = tmp_path / "dashboard.png"
        page.screenshot(path=str(shot))
        browser.close()
    colours, top = image_stats(shot)
    assert colours >= 50 and top < 0.9, f"screenshot looks blank: {colours} colours, top {top:.2f}"
    assert not errors, f"browser console errors: {errors}"
    if os.environ.get("GEOL1_DOCS_SCREENSHOT"):
        (REPO / "docs").mkdir(exist_ok=True)
        shutil.copy(shot, REPO / "docs" / "dashboard.png")
