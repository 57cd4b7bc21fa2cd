"""`geol1 sil`'s hook: ``live.start(out=DIR, args=...)`` opens the dashboard beside a flight.

It starts ``geol1 dashboard --follow DIR`` as its own process (so the 1 kHz loop never shares a
process or a GIL with it) on a free loopback port, prints the URL, and returns a handle whose
``close()`` stops it. ``--follow`` watches the run directory's logs as they grow (each process
flushes its MCAP every 0.5 s, so this works for ``--bus inproc`` as well as Zenoh runs) and
keeps the views on the newest sample. For a vehicle on a network, ``geol1 dashboard --live
--connect ENDPOINT`` subscribes to the Zenoh bus itself instead (≥ 20 view updates per second).
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path
from typing import Any


def free_port() -> int:
    """A free TCP port on loopback (bound and released)."""
    import socket

    with socket.socket() as sk:
        sk.bind(("127.0.0.1", 0))
        return int(sk.getsockname()[1])


def geol1_cmd() -> list[str]:
    """How to run `geol1` from this interpreter's environment."""
    exe = Path(sys.executable).with_name("geol1")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "geol1.tools.cli"]


class LiveDashboard:
    """A running `geol1 dashboard --follow` process."""

    def __init__(self, proc: subprocess.Popen, url: str) -> None:
        self.proc = proc
        self.url = url

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()


def start(out: Path, args: Any = None, port: int | None = None) -> LiveDashboard:
    """Start the dashboard on a run directory that is being written; returns its handle."""
    from geol1.tools.sil import die_with_parent

    port = port or int(getattr(args, "dashboard_port", 0) or 0) or free_port()
    out = Path(out)
    log = open(out / "dashboard.log", "w")
    proc = subprocess.Popen(
        [*geol1_cmd(), "dashboard", "--follow", str(out), "--port", str(port)],
        stdout=log,
        stderr=subprocess.STDOUT,
        env=dict(os.environ, PYTHONUNBUFFERED="1"),
        start_new_session=True,
        preexec_fn=die_with_parent,  # (it outlived a SIGKILLed launcher)
    )
    url = f"http://127.0.0.1:{port}/"
    print(f"sil: dashboard at {url} (log {out / 'dashboard.log'})", file=sys.stderr, flush=True)
    return LiveDashboard(proc, url)
