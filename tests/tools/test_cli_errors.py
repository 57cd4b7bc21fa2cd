"""Bad input on the command line ends with one clear line naming the field or flag, exit 1,
no traceback, nothing started or left running; and the processes' end codes."""

import subprocess
import sys

import pytest

from geol1.protocols.shell import end_code
from geol1.scenario import SCENARIO_DIR


def geol1(*args, timeout=120):
    return subprocess.run([sys.executable, "-m", "geol1.tools.cli", *args], capture_output=True, text=True,
                          timeout=timeout)


def _scenario(tmp_path, old, new):
    text = (SCENARIO_DIR / "hover.toml").read_text()
    assert old in text
    p = tmp_path / "bad.toml"
    p.write_text(text.replace(old, new, 1))
    return str(p)


@pytest.mark.parametrize("flags,field", [
    (["--duration", "-3"], "--duration"),
    (["--duration", "nan"], "--duration"),
    (["--seed", "-1"], "--seed"),
    (["--gcs", "foo"], "--gcs"),  # (it used to hang with the hub session open)
    (["--gcs", "udp:127.0.0.1:14550", "--bus", "inproc"], "--gcs needs --bus zenoh"),  # (it was ignored)
    (["--link", "nosuch"], "link.profile"),
    (["--controller", "pd", "--scenario", "/nonexistent/x.toml"], "no such config file"),
])
def test_sil_bad_flags(tmp_path, flags, field):
    p = geol1("sil", "--headless", "--out", str(tmp_path / "run"), *flags)
    assert p.returncode == 1 and "Traceback" not in p.stderr, p.stderr
    assert p.stderr.strip().splitlines()[-1].startswith("geol1 sil: error: ") and field in p.stderr
    assert not (tmp_path / "run").exists()  # checked before anything was made or started


def test_sil_bad_role_section_is_named_before_any_process_starts(tmp_path):
    """A bad [onboard] value over Zenoh: found by the launcher (it once surfaced as 'plant exited
    with code 1' and a child's traceback)."""
    sc = _scenario(tmp_path, "[onboard]\n", "[onboard]\ndescent_rate = -1.0\n")
    p = geol1("sil", "--headless", "--lockstep", "--scenario", sc, "--out", str(tmp_path / "run"))
    assert p.returncode == 1 and "Traceback" not in p.stderr
    assert "onboard.descent_rate" in p.stderr and "exited with code" not in p.stderr


def test_log_missing_file_is_one_line(tmp_path):
    p = geol1("log", "info", str(tmp_path / "none.mcap"))
    assert p.returncode == 1 and "Traceback" not in p.stderr and "geol1 log: error:" in p.stderr


def test_end_codes():
    assert end_code("onboard", False, True, 3.0, 10.0) == 0  # done
    assert end_code("onboard", False, False, 9.95, 10.0) == 0  # the last frame missed in real time
    assert end_code("onboard", True, False, 3.0, 10.0) == 130  # stopped by a signal
    assert end_code("onboard", False, False, 3.0, 10.0) == 3  # the plant went away mid-flight


def test_summary_json_is_strict_json_when_a_figure_is_missing(tmp_path):
    """A run shorter than the scenario's metrics_start has no error samples: the figures are
    null in summary.json (they were bare NaN, which JSON parsers reject)."""
    import json

    out = tmp_path / "run"
    p = geol1("sil", "--bus", "inproc", "--headless", "--duration", "0.5", "--out", str(out))
    assert p.returncode == 0, p.stderr
    d = json.loads((out / "summary.json").read_text(), parse_constant=lambda c: pytest.fail(f"bare {c}"))
    assert d["pos_err_mean"] is None and d["sim_time_s"] == 0.5


def test_dashboard_bad_port_is_one_line(tmp_path):
    p = geol1("dashboard", "--demo", "--port", "99999", timeout=60)
    assert p.returncode == 1 and "--port must be in 0..65535" in p.stderr and "Traceback" not in p.stderr


@pytest.mark.parametrize("section,line,field", [
    # `land_at = 0` went out with the arm command, was denied by the still disarmed onboard and
    # the vehicle flew on without a word; now the field is refused
    ("ground", "land_at = 0.0", "ground.land_at"),
    ("ground", "onboard_silent_after = 0.0", "ground.onboard_silent_after"),
    ("onboard", "touchdown_still_vz = 0.6", "onboard.touchdown_still_vz"),  # >= descent_rate
    # QA: accepted, then every lockstep run stalled (the onboard waits for ground ticks every 8
    # ms, and for one IMU sample per ms)
    ("ground", "period = 10", "ground.period"),
    ("plant", "imu_rate = 500.0", "plant.imu_rate"),
    ("onboard", "l1 = 3", "onboard.l1: must be a [onboard.l1] table"),  # (a TypeError traceback)
])
def test_bad_role_field_is_named(tmp_path, section, line, field):
    sc = _scenario(tmp_path, f"[{section}]\n", f"[{section}]\n{line}\n")
    p = geol1("sil", "--bus", "inproc", "--headless", "--scenario", sc, "--out", str(tmp_path / "run"))
    assert p.returncode == 1 and field in p.stderr and "Traceback" not in p.stderr, p.stderr


@pytest.mark.parametrize("args,flag", [
    (["plant", "--duration", "inf"], "--duration"),  # (an OverflowError traceback)
    (["ground", "--duration", "nan"], "--duration"),  # ("cannot convert float NaN to integer")
    (["onboard", "--duration", "-1"], "--duration"),  # (accepted: waited for peers)
    (["plant", "--truth-every", "0"], "--truth-every"),
    (["hil", "--fake-navio2", "--duration", "-1"], "--duration"),  # (a summary of a 0 s flight)
    (["log", "record", "x.mcap", "--seconds", "nan"], "--seconds"),  # (recorded for ever)
    (["dashboard", "--serve-for", "-1"], "--serve-for"),  # (stopped at once, exit 0)
    (["reproduce", "case1", "--workers", "0"], "--workers"),  # (clamped to 1 silently)
])
def test_process_and_tool_flags_refuse_bad_numbers(args, flag, tmp_path):
    p = subprocess.run([sys.executable, "-m", "geol1.tools.cli", *args], capture_output=True, text=True,
                       timeout=120, cwd=tmp_path)
    assert p.returncode == 2 and "Traceback" not in p.stderr, p.stderr
    last = p.stderr.strip().splitlines()[-1]
    assert f"argument {flag}: must be" in last, p.stderr


def test_a_missing_vehicle_file_is_named_as_the_vehicle_field(tmp_path):
    sc = _scenario(tmp_path, 'vehicle = "paper-exp"', 'vehicle = "nosuch.toml"')
    p = geol1("sil", "--bus", "inproc", "--headless", "--scenario", sc, "--out", str(tmp_path / "run"))
    assert p.returncode == 1 and "vehicle: nosuch.toml: no such config file" in p.stderr, p.stderr


# ---- Zenoh setup: one line naming the flag or file (zenoh.ZError tracebacks before) -------------
def _port_in_use():
    import socket

    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    s.listen()
    return s, f"tcp/127.0.0.1:{s.getsockname()[1]}"


def _closed_port():
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.parametrize("cmd,flags,named", [
    (["onboard"], ["--zenoh-config", "{tmp}/none.json5"], "--zenoh-config {tmp}/none.json5: no such file"),
    (["onboard"], ["--zenoh-config", "{tmp}/syntax.json5"], "--zenoh-config {tmp}/syntax.json5: invalid JSON5 at line 1"),
    (["plant"], ["--zenoh-config", "{tmp}/field.json5"], "--zenoh-config {tmp}/field.json5: unknown field `endpointz`"),
    (["ground"], ["--zenoh-config", "{tmp}/proto.json5"], "--zenoh-config {tmp}/proto.json5: cannot open the zenoh session: "
                                                          "Unicast not supported for tcpx"),
    (["onboard"], ["--zenoh-config", "{tmp}/client.json5"], "--zenoh-config {tmp}/client.json5: cannot open the zenoh "
                                                            "session: Unable to connect"),
    (["onboard"], ["--listen", "foo"], "--listen 'foo': an endpoint is <protocol>/<address>"),
    (["onboard"], ["--listen", "tcpx/127.0.0.1:7447"], "--listen 'tcpx/127.0.0.1:7447': unknown protocol 'tcpx'"),
    (["onboard"], ["--connect", "tcp/127.0.0.1:"], "--connect 'tcp/127.0.0.1:': the address must be host:port"),
    (["onboard"], ["--listen", "{busy}"], "--listen {busy}: cannot open the zenoh session: "),
    (["onboard"], ["--zenoh-config", "{tmp}/peer.json5", "--listen", "{busy}"], "--listen {busy}: cannot open"),
    (["router", "--seconds", "1"], ["--listen", "{busy}"], "--listen {busy}: cannot open the zenoh session: "),
    (["router", "--seconds", "1"], ["--zenoh-config", "{tmp}/field.json5"], "--zenoh-config {tmp}/field.json5: unknown"),
    (["dashboard", "--live"], ["--connect", "notanendpoint"], "--connect 'notanendpoint': an endpoint is"),
    (["log", "record", "x.mcap"], ["--connect", "notanendpoint"], "--connect 'notanendpoint': an endpoint is"),
])
def test_zenoh_setup_errors_are_one_line(tmp_path, cmd, flags, named):
    (tmp_path / "syntax.json5").write_text('{ mode: "peer", listen: { endpoints: ["tcp/127.0.0.1:7612"] \n')
    (tmp_path / "field.json5").write_text('{ mode: "peer", listen: { endpointz: ["tcp/127.0.0.1:7612"] } }\n')
    (tmp_path / "proto.json5").write_text('{ mode: "peer", listen: { endpoints: ["tcpx/127.0.0.1:7612"] } }\n')
    (tmp_path / "client.json5").write_text(
        f'{{ mode: "client", connect: {{ endpoints: ["tcp/127.0.0.1:{_closed_port()}"] }} }}\n')
    (tmp_path / "peer.json5").write_text('{ mode: "peer", scouting: { multicast: { enabled: false } } }\n')
    sock, busy = _port_in_use()
    try:
        fill = {"tmp": str(tmp_path), "busy": busy}
        argv = [*cmd, *(f.format(**fill) for f in flags)]
        if cmd[0] in ("plant", "onboard", "ground"):
            argv += ["--duration", "1", "--out", str(tmp_path / "run")]
        p = subprocess.run([sys.executable, "-m", "geol1.tools.cli", *argv], capture_output=True, text=True,
                           timeout=120, cwd=tmp_path)
    finally:
        sock.close()
    assert p.returncode == 1 and "Traceback" not in p.stderr, p.stderr
    last = p.stderr.strip().splitlines()[-1]
    assert last.startswith(f"geol1 {cmd[0]}: error: {named.format(**fill)}"), p.stderr
    assert not (tmp_path / "run" / f"{cmd[0]}.mcap").exists()  # refused before its log was opened


def test_log_merge_and_recover_do_not_overwrite_another_log(tmp_path):
    """QA: `geol1 log merge ... -o` replaced an unrelated run's complete flight.mcap silently."""
    from geol1.protocols.mcap_log import McapLogger

    src, other = tmp_path / "a.mcap", tmp_path / "other.mcap"
    for p in (src, other):
        log = McapLogger(p)
        log.close()
    before = other.read_bytes()
    for verb, args in (("merge", [str(src)]), ("recover", [str(src)])):
        r = geol1("log", verb, *args, "-o", str(other))
        assert r.returncode == 1 and "exists" in r.stderr and "--force" in r.stderr and "Traceback" not in r.stderr
        assert other.read_bytes() == before
    assert geol1("log", "merge", str(src), "-o", str(other), "--force").returncode == 0
