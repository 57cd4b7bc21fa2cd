"""Damaged and odd MCAP logs through the protocols reader and `geol1 log`: a corrupted chunk is
found by its CRC and named (chunk, bytes, log-time span, messages lost) by every reader, indexed
or linear, and the rest reads intact; `log recover` keeps every intact record on its own (topic,
schema) channel with the metadata; `log export` keeps a key's bad frames apart and refuses an
ambiguous output; `log merge` carries the sources' metadata (QA of the dashboard round)."""

from __future__ import annotations

import json

import pytest
from geol1.protocols.codec import Codec
from geol1.protocols.mcap_log import McapLogger, is_indexed, iter_records, read_metadata, recover
from geol1.tools.cli import main as geol1_main
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader

KEY = "geol1/q/plant/HIL_SENSOR"
N = 3000


def _log(path, n=N, metadata=None):
    """`n` HIL_SENSOR messages (time_usec = i) in small chunks; returns the chunk indexes by offset."""
    log = McapLogger(path, timer=False, poses=False, chunk_size=4096, metadata=metadata)
    c = Codec()
    for i in range(n):
        t = (i + 1) * 1_000_000
        log.record(KEY, c.pack("HIL_SENSOR", time_usec=i, zacc=-9.8), t, t)
    log.close()
    with open(path, "rb") as fh:
        return sorted(make_reader(fh).get_summary().chunk_indexes, key=lambda ci: ci.chunk_start_offset)


def _chunk_usecs(path, ci):
    """time_usec of the messages of chunk `ci` (by its log-time span: one message per ms)."""
    with open(path, "rb") as fh:
        return {json.loads(m.data)["time_usec"]
                for _, _, m in make_reader(fh).iter_messages(starting_at=ci.message_start_time,
                                                            ending_at=ci.message_end_time)}


def _flip(path, offset, n=100):
    data = bytearray(path.read_bytes())
    data[offset:offset + n] = bytes(b ^ 0xFF for b in data[offset:offset + n])
    path.write_bytes(bytes(data))


@pytest.mark.parametrize("which", [1, 7, -2])
def test_a_flipped_chunk_is_named_and_everything_else_reads_intact(tmp_path, capsys, which):
    """QA: 100 bytes flipped at a chunk's offset + 200: mcap's readers (no CRC check) dropped
    messages or gave garbage, and `log info` said the rest was "indexed", exit 0."""
    p = tmp_path / "f.mcap"
    cis = _log(p)
    ci = cis[which]
    k = cis.index(ci) + 1
    lost = _chunk_usecs(p, ci)
    assert 10 < len(lost) < N
    _flip(p, ci.chunk_start_offset + 200)
    damage: list[str] = []
    got = [json.loads(r.data)["time_usec"] for r in iter_records(p, damage)]
    assert sorted(got) == sorted(set(range(N)) - lost)  # every other message, none garbled
    assert len(damage) == 1 and damage[0].lost == len(lost), damage
    d = damage[0]
    assert d.startswith(f"chunk {k} of {len(cis)} (byte {ci.chunk_start_offset},") and " does not read (" in d
    assert f"{len(lost)} messages lost ({KEY} {len(lost)})" in d
    t_first = cis[0].message_start_time
    assert f"{(ci.message_start_time - t_first) / 1e9:+.3f} .. {(ci.message_end_time - t_first) / 1e9:+.3f} s" in d

    assert geol1_main(["log", "info", str(p), "--json"]) == 1
    out = capsys.readouterr()
    info = json.loads(out.out)
    assert info["indexed"] and info["messages"] == N - len(lost) and info["messages_lost"] == len(lost)
    assert info["damage"] == [str(d)] and str(d) in out.err

    r = tmp_path / "r.mcap"
    assert geol1_main(["log", "recover", str(p), "-o", str(r)]) == 0
    out = capsys.readouterr()
    assert f"dropped: {d}" in out.err and f"recovered {N - len(lost)} messages" in out.out
    again: list[str] = []
    assert sorted(json.loads(x.data)["time_usec"] for x in iter_records(r, again)) == sorted(got)
    assert again == [] and is_indexed(r)

    # the same damage in a file without a summary (a killed writer): the linear reader skips
    # the damaged chunk by its record length and reads on (it stopped there before)
    cut = tmp_path / "cut.mcap"
    data = p.read_bytes()
    cut.write_bytes(data[:cis[-1].chunk_start_offset + cis[-1].chunk_length + 100])
    assert not is_indexed(cut)
    damage = []
    got_lin = [json.loads(x.data)["time_usec"] for x in iter_records(cut, damage)]
    assert sorted(got_lin) == sorted(got)
    assert damage[0].startswith(f"chunk {k} (byte {ci.chunk_start_offset},") and damage[0].lost == len(lost)
    assert damage[1].startswith(f"truncated after {len(got)} messages")


def test_a_damaged_message_index_is_named_though_its_messages_read(tmp_path, capsys):
    """QA's corrupt.mcap: bytes zeroed in a chunk's message index (after the chunk): every message
    reads, but indexed readers (Foxglove, time queries) miss them; `log info` says which chunk and
    exits 1, and `log recover` rewrites the index."""
    p = tmp_path / "f.mcap"
    cis = _log(p)
    ci = cis[3]
    off = min(ci.message_index_offsets.values()) + 40
    data = bytearray(p.read_bytes())
    data[off:off + 32] = bytes(32)
    p.write_bytes(bytes(data))
    damage: list[str] = []
    assert sorted(json.loads(r.data)["time_usec"] for r in iter_records(p, damage)) == list(range(N))
    assert len(damage) == 1 and damage[0].startswith(f"the message index of chunk 4 of {len(cis)} ")
    assert damage[0].lost == 0
    assert geol1_main(["log", "info", str(p)]) == 1
    assert "message index of chunk 4" in capsys.readouterr().err
    assert recover(p, tmp_path / "r.mcap") == N
    again: list[str] = []
    assert len(list(iter_records(tmp_path / "r.mcap", again))) == N and again == []


def test_an_intact_log_reports_no_damage_and_a_truncated_one_its_tail(tmp_path):
    p = tmp_path / "f.mcap"
    cis = _log(p)
    damage: list[str] = []
    assert len(list(iter_records(p, damage))) == N and damage == []
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(p.read_bytes()[:cis[5].chunk_start_offset + 50])  # inside chunk 6
    damage = []
    n = len(list(iter_records(cut, damage)))
    assert n == len(set().union(*(_chunk_usecs(p, ci) for ci in cis[:5])))
    assert len(damage) == 1 and damage[0].startswith(f"truncated after {n} messages: the record at "
                                                     f"byte {cis[5].chunk_start_offset} ")


def test_recover_keeps_bad_frames_on_their_own_channel_and_the_metadata(tmp_path, capsys):
    """QA (badrec.py): recover put a key's bad frames (geol1.bad_frame) into its good channel and
    dropped the `geol1` metadata; a truncated source (no summary) is the case it is for."""
    p = tmp_path / "bad.mcap"
    c = Codec()
    key = "geol1/quad0/plant/HEARTBEAT"
    lg = McapLogger(p, metadata={"scenario": "x", "seed": "3"}, timer=False)
    for i in range(5):
        lg.record(key, c.pack("HEARTBEAT", type=13, system_status=4), i * 10**9)
        lg.record(key, b"\xfd\x09garbage" + bytes([i]), i * 10**9 + 5)
    lg.close()
    cut = tmp_path / "cut.mcap"
    data = p.read_bytes()
    with open(p, "rb") as fh:
        end = max(ci.chunk_start_offset + ci.chunk_length for ci in make_reader(fh).get_summary().chunk_indexes)
    cut.write_bytes(data[:end + 10])
    for src in (p, cut):
        out = tmp_path / f"{src.stem}.rec.mcap"
        assert recover(src, out) == 10
        with open(out, "rb") as fh:
            r = make_reader(fh)
            s = r.get_summary()
            per = {(ch.topic, s.schemas[ch.schema_id].name): s.statistics.channel_message_counts[cid]
                   for cid, ch in s.channels.items()}
            md = [(m.name, m.metadata) for m in r.iter_metadata()]
        assert per == {(key, "mavlink.HEARTBEAT"): 5, (key, "geol1.bad_frame"): 5}, src
        assert md == [("geol1", {"scenario": "x", "seed": "3"})], src
        assert read_metadata(out) == {"geol1": {"scenario": "x", "seed": "3"}}


def test_export_keeps_bad_frames_apart_and_refuses_an_ambiguous_output(tmp_path, capsys):
    """QA: bad-frame rows were mixed into the message's CSV; `-o lpn.csv` with a --topic
    matching several topics silently became a directory, and stdout got several CSVs."""
    p = tmp_path / "f.mcap"
    c = Codec()
    lg = McapLogger(p, timer=False, poses=False)
    for i in range(4):
        for proc in ("plant", "onboard"):
            lg.record(f"geol1/q/{proc}/LOCAL_POSITION_NED",
                      c.pack("LOCAL_POSITION_NED", time_boot_ms=i, x=1.0, y=2.0, z=3.0), (i + 1) * 10**6)
    lg.record("geol1/q/plant/LOCAL_POSITION_NED", b"\xfd\x09garbage", 9 * 10**6)
    lg.close()
    out = tmp_path / "lpn.csv"
    assert geol1_main(["log", "export", str(p), "--topic", "LOCAL_POSITION_NED", "-o", str(out)]) == 1
    err = capsys.readouterr().err
    assert "matches 2 topics (geol1/q/plant/LOCAL_POSITION_NED, geol1/q/onboard/LOCAL_POSITION_NED)" in err
    assert not out.exists()
    assert geol1_main(["log", "export", str(p), "--topic", "LOCAL_POSITION_NED"]) == 1
    assert "stdout takes one CSV" in capsys.readouterr().err

    # one topic to a file: its messages only; its bad frames beside it
    assert geol1_main(["log", "export", str(p), "--topic", "plant/LOCAL_POSITION_NED", "-o", str(out)]) == 0
    err = capsys.readouterr().err
    lines = out.read_text().splitlines()
    assert len(lines) == 5 and "hex" not in lines[0] and "time_boot_ms" in lines[0]
    bad = tmp_path / "lpn_bad_frame.csv"
    assert bad.read_text().splitlines()[0].split(",")[2:] == ["hex", "reason"]
    assert len(bad.read_text().splitlines()) == 2 and f"-> {bad}" in err and f"-> {out}" in err
    # to stdout: the messages' CSV; the bad frames are said, not mixed in
    assert geol1_main(["log", "export", str(p), "--topic", "plant/LOCAL_POSITION_NED"]) == 0
    o = capsys.readouterr()
    assert len(o.out.splitlines()) == 5 and "garbage" not in o.out and "1 bad frames" in o.err
    # several topics to a directory: one CSV per (topic, schema)
    d = tmp_path / "dir"
    assert geol1_main(["log", "export", str(p), "--topic", "LOCAL_POSITION_NED", "-o", str(d)]) == 0
    assert sorted(f.name for f in d.iterdir()) == [
        "geol1_q_onboard_LOCAL_POSITION_NED.csv", "geol1_q_plant_LOCAL_POSITION_NED.csv",
        "geol1_q_plant_LOCAL_POSITION_NED_bad_frame.csv"]
    assert len((d / "geol1_q_plant_LOCAL_POSITION_NED.csv").read_text().splitlines()) == 5


def test_merge_carries_the_common_metadata_and_names_disagreements(tmp_path, capsys):
    """QA: `geol1 log merge` dropped the sources' metadata (sil's own merge passes it)."""
    a, b = tmp_path / "plant.mcap", tmp_path / "onboard.mcap"
    _log(a, 20, {"scenario": "hover", "seed": "1", "bus": "zenoh"})
    _log(b, 20, {"scenario": "hover", "seed": "2"})
    m = tmp_path / "m.mcap"
    assert geol1_main(["log", "merge", str(a), str(b), "-o", str(m)]) == 0
    o = capsys.readouterr()
    assert read_metadata(m) == {"geol1": {"scenario": "hover", "bus": "zenoh"}}
    assert "disagree on metadata 'seed' ('1': plant.mcap; '2': onboard.mcap): left out" in o.err
    assert "metadata: scenario=hover, bus=zenoh" in o.out


@pytest.fixture(scope="module")
def small_log(tmp_path_factory):
    p = tmp_path_factory.mktemp("dmg") / "f.mcap"
    cis = _log(p, 600)
    originals = {(r.topic, r.log_time, r.data) for r in iter_records(p)}
    assert len(originals) == 600
    data_end = cis[-1].chunk_start_offset + cis[-1].chunk_length + cis[-1].message_index_length
    return p.read_bytes(), cis[0].chunk_start_offset, data_end, originals


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(where=st.floats(0.0, 1.0, exclude_max=True), n=st.integers(1, 64), seed=st.integers(0, 255))
def test_any_damage_in_the_data_reads_intact_messages_and_accounts_for_the_rest(
        small_log, tmp_path, where, n, seed):
    """Bytes overwritten anywhere in an indexed log's chunks or message indexes: the reader never
    raises, yields only messages exactly as written, and says what it lost — the yielded and the
    lost add up to the whole log whenever the damaged chunks' message indexes still read."""
    data, start, end, originals = small_log
    off = start + int(where * (end - start))
    bad = bytearray(data)
    bad[off:off + n] = bytes((b ^ (seed | 1)) for b in bad[off:off + n])
    p = tmp_path / f"d{off}_{n}_{seed}.mcap"
    p.write_bytes(bytes(bad))
    damage: list[str] = []
    got = [(r.topic, r.log_time, r.data) for r in iter_records(p, damage)]
    assert set(got) <= originals and len(set(got)) == len(got)  # nothing garbled, nothing twice
    if len(got) < len(originals):
        assert damage, "messages went missing without a word"
    if all(d.lost is not None for d in damage):
        assert len(got) + sum(d.lost for d in damage) == len(originals), damage
    # the same file without its summary (a killed writer): read record by record
    cut = tmp_path / f"c{off}_{n}_{seed}.mcap"
    cut.write_bytes(bytes(bad[:end]))
    damage = []
    got = [(r.topic, r.log_time, r.data) for r in iter_records(cut, damage)]
    assert set(got) <= originals and len(set(got)) == len(got)
    assert damage  # its end without a data end record at least
    if len(got) < len(originals):  # then something besides that end is named
        assert any("the file ends at byte" not in d for d in damage), damage
