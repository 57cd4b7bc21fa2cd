"""`geol1 log {info,recover,merge,export,record}`: inspect, repair, merge, export and record MCAP logs.

A file that is not MCAP (no magic bytes) is refused with a clear error by every action."""

from __future__ import annotations

import argparse
import csv
import json
import sys
from pathlib import Path

from geol1.config import arg_number


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="log_cmd", metavar="ACTION", required=True)
    p = sub.add_parser("info", help="channels, message counts, duration, gaps")
    p.add_argument("file")
    p.add_argument("--gap-factor", type=float, default=5.0,
                   help="report gaps longer than this many mean periods (default 5)")
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")
    p = sub.add_parser("recover", help="rewrite a truncated log (e.g. a killed writer) into an indexed one")
    p.add_argument("file")
    p.add_argument("-o", "--output", required=True)
    p.add_argument("--force", action="store_true", help="overwrite an existing output file")
    p = sub.add_parser("merge", help="merge logs (e.g. a Zenoh lockstep run's plant/onboard/ground.mcap) into one")
    p.add_argument("files", nargs="+")
    p.add_argument("-o", "--output", required=True)
    p.add_argument("--force", action="store_true", help="overwrite an existing output file")
    p = sub.add_parser("export", help="export topics' decoded fields")
    p.add_argument("file")
    p.add_argument("--topic", action="append", required=True,
                   help="topic name or suffix, e.g. plant/HIL_SENSOR (repeatable)")
    p.add_argument("--csv", action="store_true", help="CSV (default); one file per topic with -o DIR")
    p.add_argument("-o", "--output", help="output file (one topic; its bad frames go to <name>_bad_frame.csv) "
                   "or directory (several topics: an existing one, or a new name without a suffix); "
                   "default stdout (one topic)")
    p = sub.add_parser("record", help="record every bus message (geol1/**) into an MCAP file")
    p.add_argument("output")
    p.add_argument("--key", default="geol1/**", help="key expression to record (default geol1/**)")
    p.add_argument("--seconds", type=arg_number(allow_min=True, what="a number of seconds"), default=0.0,
                   help="stop after this long (0: until Ctrl-C)")
    # the same transport flags as every process (geol1.protocols.zenoh_bus.add_arguments),
    # declared here so `geol1 log --help` does not import zenoh
    p.add_argument("--zenoh-config", metavar="FILE", help="Zenoh JSON5 config (replaces the default)")
    p.add_argument("--listen", action="append", default=None, metavar="ENDPOINT")
    p.add_argument("--connect", action="append", default=None, metavar="ENDPOINT")


MCAP_MAGIC = b"\x89MCAP0\r\n"


def check_mcap(path: str) -> None:
    """ValueError unless `path` is a file that starts like an MCAP file (truncated ones do)."""
    p = Path(path)
    if p.is_dir():
        raise ValueError(f"{path}: a directory, not an MCAP file")
    with open(p, "rb") as fh:  # (a missing file: FileNotFoundError, reported by geol1's CLI)
        head = fh.read(len(MCAP_MAGIC))
    if head != MCAP_MAGIC:
        raise ValueError(f"{path}: not an MCAP file (no MCAP magic bytes)")


def _check_new(args: argparse.Namespace) -> None:
    """An existing -o file is another log: not overwritten without --force (QA: merge replaced an
    unrelated run's flight.mcap silently)."""
    if Path(args.output).exists() and not args.force:
        raise ValueError(f"-o {args.output}: exists (another log?); --force overwrites it")


def _merge(args: argparse.Namespace) -> int:
    from geol1.protocols.mcap_log import merge, read_metadata

    for f in args.files:
        check_mcap(f)
    if any(Path(args.output).resolve() == Path(f).resolve() for f in args.files):
        raise ValueError("geol1 log merge: the output must differ from the inputs")
    _check_new(args)
    # the sources' geol1 metadata (scenario, seed, ...; sil's own merge passes its copy): the keys
    # every source that has them agrees on; a key they disagree on is left out, and said
    vals: dict[str, dict[str, list[str]]] = {}
    for f in args.files:
        for k, v in read_metadata(f).get("geol1", {}).items():
            vals.setdefault(k, {}).setdefault(v, []).append(Path(f).name)
    meta = {k: next(iter(by)) for k, by in vals.items() if len(by) == 1}
    for k, by in sorted(vals.items()):
        if len(by) > 1:
            print(f"geol1 log merge: the sources disagree on metadata {k!r} ("
                  + "; ".join(f"{v!r}: {', '.join(fs)}" for v, fs in by.items()) + "): left out",
                  file=sys.stderr)
    damage: list[str] = []
    n = merge(args.files, args.output, metadata=meta or None, damage=damage)
    for d in damage:
        print(f"geol1 log merge: {d}", file=sys.stderr)
    print(f"merged {n} messages from {len(args.files)} logs -> {args.output} (metadata: "
          f"{', '.join(f'{k}={v}' for k, v in meta.items()) or 'none'})")
    return 0


def _info(args: argparse.Namespace) -> int:
    import math

    import numpy as np

    if not (math.isfinite(args.gap_factor) and args.gap_factor > 0):
        raise ValueError(f"--gap-factor: a number of mean periods > 0, got {args.gap_factor}")

    from geol1.protocols.mcap_log import is_indexed, iter_records

    # one row per (topic, schema): a key's bad frames are logged on their own channel (schema
    # geol1.bad_frame) beside its good ones (QA: merged into one row named after the last seen)
    per: dict[tuple[str, str], list[int]] = {}
    damage: list[str] = []
    for r in iter_records(args.file, damage):
        per.setdefault((r.topic, r.schema), []).append(r.log_time)
    indexed = is_indexed(args.file)
    rows = []
    t_all = [t for ts in per.values() for t in ts]
    for topic, schema in sorted(per):
        t = np.sort(np.array(per[topic, schema], dtype=np.int64)) / 1e9
        d = np.diff(t)
        # the mean period (span / intervals): a real-time log's times are arrivals at the logger,
        # which come in bursts, so the median interval read 4096 Hz for the 1 kHz IMU stream
        per_s = float(t[-1] - t[0]) / len(d) if len(d) else float("nan")
        gaps = []
        if len(d) and per_s > 0:
            idx = np.nonzero(d > args.gap_factor * per_s)[0]
            gaps = [(float(t[i] - t[0]), float(d[i])) for i in idx]
        rows.append({"topic": topic, "schema": schema, "count": len(t),
                     "duration_s": float(t[-1] - t[0]) if len(t) else 0.0,
                     "rate_hz": (1.0 / per_s) if per_s > 0 else None,
                     "max_gap_s": float(d.max()) if len(d) else None, "gaps": gaps})
    summary = {
        "file": args.file, "indexed": indexed, "messages": len(t_all), "channels": len(per),
        "duration_s": (max(t_all) - min(t_all)) / 1e9 if t_all else 0.0, "topics": rows,
        "damage": list(damage),  # what does not read, one line each (empty: none)
        "messages_lost": (sum(d.lost for d in damage) if all(getattr(d, "lost", None) is not None
                                                              for d in damage) else None),
    }
    # a truncated log (a killed writer: no summary) is expected and says "NOT indexed"; damage
    # inside an indexed one is not, and makes the command fail (QA: it read as an empty log, exit 0)
    bad = bool(damage) and indexed
    for d in damage:
        print(f"geol1 log info: {args.file}: {d}", file=sys.stderr)
    if damage:
        print(f"geol1 log info: {args.file}: the counts below are of what reads; `geol1 log recover` "
              "keeps it", file=sys.stderr)
    if args.json:
        print(json.dumps(summary, indent=2))
        return 1 if bad else 0
    print(f"{args.file}: {summary['messages']} messages, {summary['channels']} channels, "
          f"{summary['duration_s']:.3f} s, {'indexed' if indexed else 'NOT indexed (truncated? run geol1 log recover)'}")
    print(f"{'topic':<48} {'schema':<34} {'count':>8} {'rate Hz':>9} {'max gap s':>10} gaps")
    for r in rows:
        rate = f"{r['rate_hz']:.1f}" if r["rate_hz"] else "-"
        mg = f"{r['max_gap_s']:.4f}" if r["max_gap_s"] is not None else "-"
        g = ", ".join(f"{d:.3f}s@{t:.2f}" for t, d in r["gaps"][:3]) + (" ..." if len(r["gaps"]) > 3 else "")
        print(f"{r['topic']:<48} {r['schema']:<34} {r['count']:>8} {rate:>9} {mg:>10} {len(r['gaps'])} {g}")
    return 1 if bad else 0


def _recover(args: argparse.Namespace) -> int:
    from geol1.protocols.mcap_log import is_indexed, recover

    if Path(args.output).resolve() == Path(args.file).resolve():
        print("geol1 log recover: output must differ from input", file=sys.stderr)
        return 2
    _check_new(args)
    damage: list[str] = []
    n = recover(args.file, args.output, damage)
    for d in damage:  # what was not copied (a truncated tail, a damaged chunk: its messages)
        print(f"geol1 log recover: {args.file}: dropped: {d}", file=sys.stderr)
    print(f"recovered {n} messages from {args.file} -> {args.output} (indexed: {is_indexed(args.output)})")
    return 0


def _flat(name: str, v) -> list[tuple[str, object]]:
    if isinstance(v, (list, tuple)):
        return [(f"{name}[{i}]", x) for i, x in enumerate(v)]
    return [(name, v)]


def _export(args: argparse.Namespace) -> int:
    from geol1.protocols.mcap_log import BAD_SUFFIX, is_indexed, iter_records

    wanted = args.topic
    # one table per (topic, schema): a key's bad frames (schema geol1.bad_frame) are a table of
    # their own, `<topic>:bad_frame` (QA: their hex/reason rows were mixed into the message's CSV)
    rows: dict[str, list[dict]] = {}
    damage: list[str] = []
    for r in iter_records(args.file, damage):
        if r.encoding != "json" or not any(r.topic == w or r.topic.endswith(w) for w in wanted):
            continue
        try:
            d = json.loads(r.data)
        except ValueError:
            continue
        row = {"log_time_s": r.log_time / 1e9, "publish_time_s": r.publish_time / 1e9}
        for k, v in d.items():
            row.update(_flat(k, v))
        rows.setdefault(r.topic + BAD_SUFFIX if r.schema == "geol1.bad_frame" else r.topic, []).append(row)
    for d in damage:
        print(f"geol1 log export: {args.file}: {d}", file=sys.stderr)
    if not rows:
        print(f"geol1 log export: no JSON messages on {wanted} in {args.file}", file=sys.stderr)
        return 1
    unmatched = [w for w in wanted if not any(t == w or t.endswith(w) for t in rows)]
    if unmatched:  # (QA: silently ignored when another --topic matched)
        print(f"geol1 log export: no JSON messages on {unmatched} in {args.file} (topics exported: "
              f"{', '.join(rows)}); nothing written", file=sys.stderr)
        return 1
    good = [t for t in rows if not t.endswith(BAD_SUFFIX)]
    out = Path(args.output) if args.output else None
    to_dir = out is not None and (out.is_dir() or (len(good) > 1 and not out.suffix and not out.exists()))
    if len(good) > 1 and not to_dir:  # (QA: `-o lpn.csv` became a directory; stdout got several CSVs)
        where = f"-o {args.output} is not a directory" if out is not None else "stdout takes one CSV"
        print(f"geol1 log export: --topic {' '.join(wanted)} matches {len(good)} topics "
              f"({', '.join(good)}) and {where}: give -o an existing directory (one CSV per topic) "
              "or a --topic matching one; nothing written", file=sys.stderr)
        return 1
    targets: dict[str, Path | None] = {}
    if to_dir:
        assert out is not None
        out.mkdir(parents=True, exist_ok=True)
        targets = {t: out / (t.replace("/", "_").replace(":", "_") + ".csv") for t in rows}
    elif out is not None:  # one topic: its CSV, and its bad frames beside it
        targets = {t: (out.with_name(out.stem + "_bad_frame" + (out.suffix or ".csv"))
                       if t.endswith(BAD_SUFFIX) else out) for t in rows}
    else:
        targets = {t: None for t in good}
        for t, rs in rows.items():
            if t.endswith(BAD_SUFFIX):
                print(f"geol1 log export: {len(rs)} bad frames on {t[:-len(BAD_SUFFIX)]} not "
                      "written (stdout takes the messages' CSV; -o FILE writes them beside it)",
                      file=sys.stderr)
    for topic, dest in targets.items():
        rs = rows[topic]
        cols = list(dict.fromkeys(k for r in rs for k in r))
        fh = sys.stdout if dest is None else open(dest, "w", newline="")
        w = csv.DictWriter(fh, fieldnames=cols)
        w.writeheader()
        w.writerows(rs)
        if fh is not sys.stdout:
            fh.close()
            print(f"{topic}: {len(rs)} rows -> {dest}", file=sys.stderr)
    return 1 if damage and is_indexed(args.file) else 0


def _record(args: argparse.Namespace) -> int:
    from geol1.protocols.mcap_log import McapLogger
    from geol1.protocols.zenoh_bus import ZenohBus, config_from_args

    from geol1.protocols.shell import stop_on_signals

    stop = stop_on_signals()  # (lock-free: an Event's set() in a handler deadlocked on a second signal)
    bus = ZenohBus("all", "logger", config_from_args(args))
    log = McapLogger(args.output)
    log.attach(bus, args.key)
    print(f"recording {args.key} -> {args.output}", flush=True)
    stop.wait(args.seconds if args.seconds > 0 else None)
    bus.close()
    log.close()
    print(f"{log.count} messages", flush=True)
    return 0


def run(args: argparse.Namespace) -> int:
    if args.log_cmd in ("info", "recover", "export"):
        check_mcap(args.file)
    return {"info": _info, "recover": _recover, "merge": _merge, "export": _export,
            "record": _record}[args.log_cmd](args)
