"""The dashboard's data model (no viser): signals, decimation without NaN, seek, frames, events,
the live buffer, and replay of a log this project writes — whole and truncated."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from geol1.tools.dashboard import source
from geol1.tools.dashboard.app import playhead_axes, plot_arrays
from geol1.tools.dashboard.data import Signal, ViewerTrack, decimate, events_of, flight_from_topics
from geol1.tools.dashboard.testing import damaged_run, playhead_of, sil_log, truncated_copy, truncated_run
from hypothesis import given, settings
from hypothesis import strategies as st

from geol1.frames import R_ned_to_up
from geol1.so3 import R_to_quat, euler_zyx_to_R, quat_to_R

K = "geol1/quad0"


@pytest.fixture(scope="module")
def flight_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A short real `geol1 sil` run directory (cached for the session)."""
    return sil_log(tmp_path_factory.getbasetemp() / "dashboard_sil")


# --- signals and decimation -----------------------------------------------------------------


def test_signal_make_drops_non_finite_rows_and_sorts():
    t = np.array([0.3, 0.1, np.nan, 0.2, 0.4])
    y = np.array([[1.0, 2.0], [3.0, np.inf], [5.0, 6.0], [7.0, 8.0], [np.nan, 0.0]])
    s = Signal.make(t, y)
    np.testing.assert_array_equal(s.t, [0.2, 0.3])
    np.testing.assert_array_equal(s.y, [[7.0, 8.0], [1.0, 2.0]])
    assert Signal.make(np.array([np.nan]), np.array([1.0])) is None


def test_seek_is_zero_order_hold():
    s = Signal.make(np.array([0.0, 1.0, 2.0]), np.array([10.0, 11.0, 12.0]))
    assert s.at(-5.0) == 10.0 and s.at(0.99) == 10.0 and s.at(1.0) == 11.0 and s.at(9.0) == 12.0


@settings(max_examples=150, deadline=None)
@given(
    st.lists(
        st.one_of(st.floats(-1e6, 1e6), st.just(math.nan), st.just(math.inf), st.just(-math.inf)),
        min_size=1,
        max_size=400,
    ),
    st.integers(2, 3000),
    st.booleans(),
)
def test_decimated_plot_data_is_always_finite(values, n, peak):
    """Any mix of NaN/Inf in a logged field never reaches the uPlot payload (a NaN blanks it)."""
    t = np.linspace(0.0, 10.0, len(values))
    topics = {
        f"{K}/onboard/GEOL1_L1_TELEMETRY": {
            "t": t,
            "Psi": np.array(values),
            "theta_hat": np.tile(np.array(values)[:, None], (1, 3)),
        }
    }
    fd = flight_from_topics(topics)
    for spec in fd.plots():
        grid = fd.plot_grid(n)
        data = fd.plot_data(spec, grid)
        assert all(len(a) == n and np.all(np.isfinite(a)) for a in data)
        payload = plot_arrays(data[0], data[1:])  # what is sent: checked finite, sorted
        assert np.all(np.diff(payload[0]) >= 0)


def test_peak_decimation_keeps_a_spike_and_interp_is_exact_for_lines():
    t = np.linspace(0.0, 100.0, 100_001)
    y = np.zeros_like(t)
    y[54_321] = 250.0  # one 1-ms-wide delay spike
    grid = np.linspace(0.0, 100.0, 1000)
    assert decimate(Signal.make(t, y), grid, peak=True).max() == 250.0
    line = Signal.make(t, 3.0 * t + 1.0)
    np.testing.assert_allclose(decimate(line, grid), 3.0 * grid + 1.0, rtol=1e-12)


def test_playhead_is_one_axis_split_and_bad_data_is_refused():
    axes = playhead_axes(1.23)
    assert playhead_of({"axes": axes}) == pytest.approx(1.23)
    assert axes[2]["scale"] == "x" and axes[2]["grid"]["show"]
    grid = np.linspace(0.0, 5.0, 11)
    with pytest.raises(AssertionError):
        plot_arrays(grid, (np.where(grid > 2, np.nan, grid),))
    with pytest.raises(AssertionError):
        plot_arrays(grid[::-1], (grid,))


# --- frames ---------------------------------------------------------------------------------


def test_viewer_track_converts_ned_to_z_up_once():
    R = euler_zyx_to_R(np.array([0.3]), np.array([-0.2]), np.array([0.7]))
    topics = {
        f"{K}/plant/LOCAL_POSITION_NED": {
            "t": np.array([0.0]),
            "x": np.array([1.0]),
            "y": np.array([2.0]),
            "z": np.array([-1.5]),
        },
        f"{K}/plant/HIL_STATE_QUATERNION": {
            "t": np.array([0.0]),
            "attitude_quaternion": R_to_quat(R),
        },
    }
    tr = ViewerTrack.of(flight_from_topics(topics))
    s = tr.at(0.0)
    np.testing.assert_allclose(s["p"], [1.0, -2.0, 1.5])  # north-west-up: height positive
    np.testing.assert_allclose(quat_to_R(s["q"]), R_ned_to_up(R[0]), atol=1e-12)
    # body FRD thrust axis -b3 is the viewer's +z of the body frame
    b3_up = quat_to_R(s["q"]) @ np.array([0.0, 0.0, 1.0])
    np.testing.assert_allclose(b3_up, R_ned_to_up(R[0]) @ [0, 0, 1.0])
    np.testing.assert_allclose(-(R[0] @ [0, 0, 1.0]) * [1, -1, -1], b3_up, atol=1e-12)


# --- events and summary ---------------------------------------------------------------------


def test_events_from_heartbeat_and_statustext():
    topics = {
        f"{K}/onboard/HEARTBEAT": {
            "t": np.array([0.0, 0.5, 1.0, 2.0]),
            "base_mode": np.array([0, 0, 128, 0]),
            "system_status": np.array([3, 3, 4, 3]),
            "custom_mode": np.zeros(4),
        },
        f"{K}/onboard/STATUSTEXT": {
            "t": np.array([1.5, 1.7]),
            "severity": np.array([4, 6]),
            "text": np.array(["failsafe: setpoint stream lost", "hello"], dtype=object),
        },
    }
    markers, status = events_of(topics)
    assert [e.kind for e in markers] == ["state", "state", "failsafe", "state"]
    assert [round(e.t, 2) for e in markers] == [0.0, 1.0, 1.5, 2.0]
    assert "armed" in markers[1].text and "disarmed" in markers[3].text
    assert [e.text.split("] ", 1)[1] for e in status] == ["failsafe: setpoint stream lost", "hello"]


def test_summary_is_the_table3_statistic_of_pos_err():
    rng = np.random.default_rng(1)
    t = np.linspace(0, 10, 500)
    x = rng.normal(size=(500, 3))
    x_d = rng.normal(size=(500, 3))
    topics = {
        f"{K}/plant/LOCAL_POSITION_NED": {"t": t, "x": x[:, 0], "y": x[:, 1], "z": x[:, 2]},
        f"{K}/ground/POSITION_TARGET_LOCAL_NED": {
            "t": t,
            "x": x_d[:, 0],
            "y": x_d[:, 1],
            "z": x_d[:, 2],
        },
    }
    s = flight_from_topics(topics).summary()
    e = np.linalg.norm(x - x_d, axis=1)
    assert s["pos_err_mean"] == pytest.approx(e.mean()) and s["pos_err_std"] == pytest.approx(
        e.std()
    )


# --- live buffer ----------------------------------------------------------------------------


def test_topic_buffer_accumulates_thins_and_windows():
    b = source.TopicBuffer(max_rate=100.0, window=5.0)
    for i in range(2000):  # 1 kHz for 2 s, then a gap, then 1 kHz for 6 s
        b.add(f"{K}/plant/HIL_SENSOR", i * 1e-3, {"xacc": float(i), "q": [1.0, 0.0, 0.0, 0.0]})
    a = b.arrays()[f"{K}/plant/HIL_SENSOR"]
    assert len(a["t"]) == pytest.approx(200, abs=2)  # thinned to 100 Hz
    assert a["q"].shape == (len(a["t"]), 4)
    for i in range(6000):
        b.add(f"{K}/plant/HIL_SENSOR", 10.0 + i * 1e-3, {"xacc": 0.0, "q": [1.0, 0.0, 0.0, 0.0]})
        if i == 3000:
            b.arrays()  # a second chunk
    a = b.arrays()[f"{K}/plant/HIL_SENSOR"]
    assert a["t"][0] >= a["t"][-1] - 5.0 - 1e-9 and np.all(np.diff(a["t"]) > 0)
    for i in range(10):  # STATUSTEXT is never thinned
        b.add(f"{K}/onboard/STATUSTEXT", 20.0, {"severity": 6, "text": f"m{i}"})
    assert len(b.arrays()[f"{K}/onboard/STATUSTEXT"]["t"]) == 10


def test_topic_buffer_never_loses_the_newest_sample_to_thinning():
    """A sample thinned away right after take_new() handed out the row it would replace is kept."""
    b = source.TopicBuffer(max_rate=50.0)
    topic = f"{K}/plant/LOCAL_POSITION_NED"
    b.add(topic, 0.000, {"x": 0.0})
    assert list(b.take_new()[topic]["x"]) == [0.0]
    b.add(topic, 0.005, {"x": 1.0})  # within 1/max_rate of the handed-out row
    assert list(b.take_new()[topic]["x"]) == [1.0]
    b.add(topic, 0.008, {"x": 2.0})
    b.add(topic, 0.009, {"x": 3.0})  # replaces the unread row: only the newest is handed out
    assert list(b.take_new()[topic]["x"]) == [3.0]


# --- replay of real logs ----------------------------------------------------------------------


def test_replay_of_a_sil_log(flight_log):
    fd = source.load_log(flight_log)
    assert not fd.truncated
    assert fd.duration > 1.0
    for name in ("x", "R", "x_d", "Psi", "R_hat", "rotors"):
        assert getattr(fd, name) is not None, f"{name} missing from {fd.source}"
    assert len(fd.plots()) >= 5
    for spec in fd.plots():
        assert all(np.all(np.isfinite(a)) for a in fd.plot_data(spec, fd.plot_grid()))
    snap = fd.seek(fd.t_start + 0.5 * fd.duration)
    assert np.all(np.isfinite(snap.x)) and np.allclose(snap.R.T @ snap.R, np.eye(3), atol=1e-5)
    s = fd.summary()
    assert np.isfinite(s["pos_err_mean"]) and s["pos_err_mean"] < 1.0


def test_a_file_of_a_run_brings_its_siblings_and_only_keeps_it_alone(flight_log):
    files = sorted(flight_log.glob("*.mcap"))
    together = source.load_log(files[0])
    assert [f.name for f in together.files] == [f.name for f in files]
    alone = source.load_log(files[0], siblings=False)
    assert alone.files == [files[0]]


def test_truncated_log_opens_by_linear_read_and_recovers(flight_log, tmp_path):
    full = source.load_log(flight_log)
    # one process killed mid-run: its log has no summary and ends mid-chunk
    run, cut_name = truncated_run(flight_log, tmp_path / "run", 0.6)
    fd = source.load_log(run)
    assert fd.truncated and fd.notes and [f.name for f in fd.truncated_files] == [cut_name]
    assert fd.x is not None and 0 < len(fd.x) < len(full.x)
    assert fd.x.t[-1] < full.x.t[-1]
    assert len(fd.plots()) >= 3
    for spec in fd.plots():
        assert all(np.all(np.isfinite(a)) for a in fd.plot_data(spec, fd.plot_grid()))
    out = source.recover_log(run / cut_name)
    assert out.name == cut_name.replace(".mcap", ".recovered.mcap")
    fixed = source.load_log(run)  # the recovered copy replaces the truncated file
    assert not fixed.truncated
    assert len(fixed.x) == len(fd.x)
    # a lone truncated file (no run directory) opens too
    cut = truncated_copy(flight_log / cut_name, tmp_path / "cut.mcap", 0.5)
    lone = source.load_log(cut)
    assert lone.truncated and lone.x is not None and len(lone.x) < len(fd.x)


def test_a_damaged_chunk_is_a_note_and_the_rest_replays(flight_log, tmp_path, monkeypatch):
    """QA: a corrupted chunk of an indexed log vanished (or turned to garbage) without a word."""
    run, name, lost = damaged_run(flight_log, tmp_path / "run")
    whole = source.LogLoader(flight_log, max_rate=None)
    whole.run()
    loader = source.LogLoader(run, max_rate=None)
    loader.run()
    assert loader.error is None and loader.records == whole.records - lost
    fd = loader.flight()
    assert fd is not None and len(fd.damage) == 1 and fd.damage[0].startswith(f"{name}: chunk ")
    assert [n for n in fd.notes if n.startswith("damaged log:")] == [
        f"damaged log: {fd.damage[0]}. The plots miss what it lost."]
    assert f"{lost} messages lost" in fd.damage[0]
    monkeypatch.setenv("GEOL1_DASHBOARD_CACHE", str(tmp_path / "cache"))
    loader._to_cache()  # not cached: the next open says it again
    assert not source.cache_path(loader.files).exists()


def test_load_log_errors_are_clear(tmp_path):
    with pytest.raises(FileNotFoundError, match="no such log"):
        source.load_log(tmp_path / "nope.mcap")
    with pytest.raises(FileNotFoundError, match="no \\*.mcap"):
        source.load_log(tmp_path)
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap file at all" * 10)
    with pytest.raises(ValueError, match="junk.mcap"):
        source.load_log(junk)


def test_decode_cache_round_trip_is_exact(flight_log, tmp_path, monkeypatch):
    """A second open reads the arrays cached by the first (keyed by path, size, mtime)."""
    monkeypatch.setenv("GEOL1_DASHBOARD_CACHE", str(tmp_path / "cache"))
    first = source.LogLoader(flight_log)
    first.run_in_process()
    assert first.error is None and not first.cached
    assert list((tmp_path / "cache").glob("*.npz"))
    second = source.LogLoader(flight_log)
    second.run_in_process()
    assert second.cached
    a, b = first.flight(), second.flight()
    for name, sig in a.signals().items():
        other = b.signals()[name]
        np.testing.assert_array_equal(sig.t, other.t)
        np.testing.assert_array_equal(sig.y, other.y)
    assert [e.text for e in a.status] == [e.text for e in b.status]
    assert a.summary() == b.summary()
    monkeypatch.setenv("GEOL1_DASHBOARD_CACHE", "0")
    assert source.cache_path(first.files) is None


def test_chunked_statustext_joins_whole_in_the_event_list():
    """MAVLink 2 chunks of a long text (a chunk may end or start with a space: the join must keep
    it, and a full 50-byte chunk whose last byte is a space is not the last chunk)."""
    from geol1.protocols.statustext import chunks

    text = "failsafe: FLYING -> FAILSAFE_HOLD (the reason: it" + " " + "goes on past the 50-byte chunk boundary)"
    assert text.encode()[49:50] == b" "  # the case the dashboard garbled
    parts = chunks(text, 9)
    n = len(parts)
    topics = {"geol1/quad0/onboard/STATUSTEXT": {
        "t": np.arange(n) * 1e-3, "severity": np.full(n, 2), "text": np.array([p.decode() for p, _, _ in parts], dtype=object),
        "id": np.full(n, 9.0), "chunk_seq": np.arange(n, dtype=float)}}
    _, status = events_of(topics)
    assert [e.text for e in status] == [f"[onboard] {text}"] and status[0].severity == 2


def test_a_merged_flight_log_stands_for_its_sources(tmp_path):
    """After `geol1 log merge plant.mcap onboard.mcap ground.mcap -o flight.mcap` (it keeps the
    sources) a run directory holds the flight twice: only flight.mcap is read, whether the
    directory or one of its files is opened (QA: events and failsafes counted twice)."""
    from geol1.protocols.mcap_log import McapLogger
    from geol1.protocols.codec import Codec

    run = tmp_path / "run"
    run.mkdir()
    (run / "summary.json").write_text("{}")
    c = Codec()
    for name in ("plant", "onboard", "ground", "flight", "notes"):
        log = McapLogger(run / f"{name}.mcap", timer=False, poses=False)
        log.record(f"geol1/quad0/{name}/HEARTBEAT", c.pack("HEARTBEAT"), 1, 1)
        log.close()
    want = ["flight.mcap", "notes.mcap"]
    assert [f.name for f in source.run_files(run)] == want
    assert [f.name for f in source.run_files(run / "plant.mcap")] == want
    assert [f.name for f in source.run_files(run / "plant.mcap", siblings=False)] == ["plant.mcap"]
    (run / "flight.mcap").unlink()  # a run still being written (--follow): the per-process logs
    assert [f.name for f in source.run_files(run)] == ["ground.mcap", "notes.mcap", "onboard.mcap", "plant.mcap"]


@pytest.mark.parametrize("t0_ns", [0, 1_765_680_000_123_456_789])
def test_a_250_hz_topic_keeps_every_sample_at_the_default_max_rate(tmp_path, t0_ns):
    """QA: float-second differences of 4 ms samples round below 1/250 s, and the replay thinned
    ~26 % of a 250 Hz topic away (at the default max_rate = 250 Hz); a 1 kHz topic still thins
    to 250 Hz. Sim-time (from 0) and wall-clock (epoch) publish times, from a real MCAP file."""
    from geol1.protocols.codec import Codec
    from geol1.protocols.mcap_log import McapLogger

    p = tmp_path / "f.mcap"
    c = Codec()
    lg = McapLogger(p, timer=False, poses=False)
    for i in range(1000):
        t = t0_ns + i * 1_000_000  # 1 kHz ATT_POS_MOCAP, 250 Hz LOCAL_POSITION_NED
        lg.record(f"{K}/plant/ATT_POS_MOCAP", c.pack("ATT_POS_MOCAP", time_usec=i, q=[1, 0, 0, 0]), t, t)
        if i % 4 == 0:
            lg.record(f"{K}/plant/LOCAL_POSITION_NED",
                      c.pack("LOCAL_POSITION_NED", time_boot_ms=i, x=float(i), y=0.0, z=0.0), t, t)
    lg.close()
    loader = source.LogLoader(p, siblings=False)
    loader.run()
    assert loader.error is None
    topics = loader.buffer.arrays()
    assert list(topics[f"{K}/plant/LOCAL_POSITION_NED"]["x"]) == [float(i) for i in range(0, 1000, 4)]
    assert len(topics[f"{K}/plant/ATT_POS_MOCAP"]["t"]) == 250
    # the live buffer's thinning (float seconds) keeps a 250 Hz stream whole as well
    buf = source.TopicBuffer(max_rate=250.0)
    for i in range(0, 1000, 4):
        buf.add(f"{K}/plant/LOCAL_POSITION_NED", (t0_ns + i * 1_000_000) * 1e-9, {"x": float(i)})
    assert len(buf.arrays()[f"{K}/plant/LOCAL_POSITION_NED"]["t"]) == 250


def test_deadline_misses_are_per_process_and_labeled():
    """QA: plant + onboard deadline misses were summed into one unlabeled figure."""
    t = np.array([0.0, 1.0, 2.0])
    topics = {
        f"{K}/plant/GEOL1_LOOP_TIMING": {"t": t, "process": np.array(["plant"] * 3, dtype=object),
                                         "period_p99_us": np.full(3, 1100.0),
                                         "deadline_misses": np.array([0.0, 5.0, 9.0])},
        f"{K}/onboard/GEOL1_LOOP_TIMING": {"t": t + 0.5, "process": np.array(["onboard"] * 3, dtype=object),
                                           "period_p99_us": np.full(3, 1000.0),
                                           "deadline_misses": np.array([0.0, 0.0, 1.0])},
    }
    fd = flight_from_topics(topics)
    assert sorted(fd.deadline_misses) == ["onboard", "plant"]
    s = fd.summary()
    assert s["deadline_misses_plant"] == 9 and s["deadline_misses_onboard"] == 1
    assert "deadline_misses" not in s
    timing = next(p for p in fd.plots() if p.key == "timing")
    labels = [x.label for x in timing.series]
    assert "deadline misses, plant" in labels and "deadline misses, onboard" in labels


def test_state_changes_come_from_the_onboard_statustext_at_their_own_times():
    """QA: the Events panel dated flight-state changes from the 1 Hz HEARTBEAT (up to 1 s late),
    never showed ARMED -> FLYING, and called custom_mode (the peers bitmask) "mode 7"."""
    from geol1.protocols.statustext import chunks

    long_reason = "failsafe: FLYING -> FAILSAFE_HOLD (setpoint stream lost for 0.5 s while flying the circle)"
    parts = chunks(long_reason, 7)  # (text, id, chunk_seq) as the onboard sends them
    assert len(parts) > 1
    texts = ["arm: DISARMED -> ARMED (arm command)", "takeoff: ARMED -> FLYING (setpoint received)",
             "fault: FLYING -> FLYING (IMU fallback)"]
    t_txt = [0.0123, 0.0125, 0.5] + [3.25] * len(parts)
    topics = {
        f"{K}/onboard/HEARTBEAT": {
            "t": np.array([0.0, 1.0, 2.0, 3.0, 4.0]),
            "base_mode": np.array([0, 128, 128, 128, 128]),
            "system_status": np.array([3, 4, 4, 4, 4]),
            "custom_mode": np.array([7, 7, 5, 7, 7]),  # peers come and go: no state change
        },
        f"{K}/onboard/STATUSTEXT": {
            "t": np.array(t_txt),
            "severity": np.array([6, 6, 4] + [2] * len(parts)),
            "text": np.array(texts + [p[0] for p in parts], dtype=object),
            "id": np.array([0, 0, 0] + [p[1] for p in parts]),
            "chunk_seq": np.array([0, 0, 0] + [p[2] for p in parts]),
        },
    }
    markers, status = events_of(topics)
    assert [(e.kind, e.t) for e in markers] == [("state", 0.0123), ("state", 0.0125), ("failsafe", 3.25)]
    assert markers[0].text == "[onboard] DISARMED → ARMED: arm (arm command)"
    assert markers[1].text == "[onboard] ARMED → FLYING: takeoff (setpoint received)"
    assert "FLYING → FAILSAFE_HOLD" in markers[2].text and "circle)" in markers[2].text
    assert not any("mode" in e.text for e in markers)
    assert len(status) == 4 and status[3].text == f"[onboard] {long_reason}"


def test_a_sil_run_shows_armed_to_flying(flight_log):
    fd = source.load_log(flight_log)
    state = [e for e in fd.events if e.kind == "state"]
    assert [e.text.split("] ", 1)[1].split(":")[0] for e in state[:2]] == ["DISARMED → ARMED", "ARMED → FLYING"]
    texts = {e.text.split("] ", 1)[1]: e.t for e in fd.status}
    assert state[1].t == texts["takeoff: ARMED -> FLYING (setpoint received)"]
