"""The README's separate-machines deployments, on two network namespaces joined by a veth pair
(root: `ip netns`): vehicle 10.77.0.2, ground laptop 10.77.0.1. Each recipe flies 5 s with the
real `geol1 plant|onboard|ground` (and `geol1 router`) processes and all of them end 0.

Before `zenoh_bus.default_listen` every process listened on 127.0.0.1 whatever it connected to,
and zenoh's gossip told the other machine those unreachable locators: a zenoh peer talks only
over direct links (neither peers nor, in peer_to_peer routing, routers forward between two peers:
eclipse-zenoh/zenoh#372), so the ground and the onboard never heard each other (QA)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time

import pytest

VEH, GND = "10.77.0.2", "10.77.0.1"


def _ip(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], capture_output=True, text=True, timeout=30)


@pytest.fixture(scope="module")
def machines():
    """(vehicle namespace, ground namespace); skipped where `ip netns` is not permitted."""
    if shutil.which("ip") is None:
        pytest.skip("needs iproute2's `ip` to make network namespaces")
    if os.geteuid() != 0:
        pytest.skip("needs root for `ip netns` (two emulated machines)")
    tag = f"g1t{os.getpid() % 100000}"
    v, g = f"{tag}v", f"{tag}g"
    made = []
    try:
        for ns in (v, g):
            r = _ip("netns", "add", ns)
            if r.returncode != 0:
                pytest.skip(f"`ip netns add` not permitted here: {r.stderr.strip()}")
            made.append(ns)
        steps = [("link", "add", f"{v}e", "type", "veth", "peer", "name", f"{g}e"),
                 ("link", "set", f"{v}e", "netns", v), ("link", "set", f"{g}e", "netns", g),
                 ("-n", v, "addr", "add", f"{VEH}/24", "dev", f"{v}e"),
                 ("-n", g, "addr", "add", f"{GND}/24", "dev", f"{g}e"),
                 ("-n", v, "link", "set", "lo", "up"), ("-n", g, "link", "set", "lo", "up"),
                 ("-n", v, "link", "set", f"{v}e", "up"), ("-n", g, "link", "set", f"{g}e", "up")]
        for st in steps:
            r = _ip(*st)
            if r.returncode != 0:
                pytest.skip(f"`ip {' '.join(st)}` failed: {r.stderr.strip()}")
        yield v, g
    finally:
        for ns in made:  # (deleting a namespace deletes its end of the veth pair, and so both)
            _ip("netns", "del", ns)


def _start(ns: str, args: list[str], log) -> subprocess.Popen:
    return subprocess.Popen(["ip", "netns", "exec", ns, sys.executable, "-m", "geol1.tools.cli", *args],
                            stdout=log, stderr=subprocess.STDOUT, text=True)


# (machine, command line) per process; "router" first when the recipe has one
RECIPES = {
    # README, Protocols: peer mode, the plant listens on the vehicle's address
    "peer": [("v", ["plant", "--listen", f"tcp/{VEH}:7447"]),
             ("v", ["onboard", "--connect", f"tcp/{VEH}:7447"]),
             ("g", ["ground", "--connect", f"tcp/{VEH}:7447"])],
    # a router on the vehicle, every process connects to it
    "router-on-vehicle": [("v", ["router", "--listen", f"tcp/{VEH}:7447"]),
                          ("v", ["plant", "--connect", f"tcp/{VEH}:7447"]),
                          ("v", ["onboard", "--connect", f"tcp/{VEH}:7447"]),
                          ("g", ["ground", "--connect", f"tcp/{VEH}:7447"])],
    # README, Hardware, "Fly": router and ground on the laptop (the plant stands in for the Pi's IMU)
    "fly": [("g", ["router", "--listen", "tcp/0.0.0.0:7447"]),
            ("g", ["ground", "--connect", "tcp/127.0.0.1:7447"]),
            ("v", ["plant", "--connect", f"tcp/{GND}:7447"]),
            ("v", ["onboard", "--connect", f"tcp/{GND}:7447"])],
}


@pytest.mark.parametrize("recipe", sorted(RECIPES))
def test_recipe_flies_across_two_machines(machines, recipe, tmp_path):
    ns = dict(zip("vg", machines))
    procs: dict[str, subprocess.Popen] = {}
    router = None
    logs = []
    try:
        for where, args in RECIPES[recipe]:
            name = args[0]
            log = open(tmp_path / f"{name}.out", "w")
            logs.append(log)
            if name == "router":
                router = _start(ns[where], args, log)
                deadline = time.monotonic() + 60
                while "listening on" not in (tmp_path / "router.out").read_text():
                    assert router.poll() is None and time.monotonic() < deadline, (tmp_path / "router.out").read_text()
                    time.sleep(0.1)
                continue
            procs[name] = _start(ns[where], [*args, "--duration", "5", "--out", str(tmp_path / name)], log)
        for name, p in procs.items():
            try:
                p.wait(timeout=120)  # generous: they used to wait for each other for ever
            except subprocess.TimeoutExpired:
                pass
        out = {n: (tmp_path / f"{n}.out").read_text() for n in procs}
        assert {n: p.returncode for n, p in procs.items()} == dict.fromkeys(procs, 0), out
        for n in procs:
            assert json.loads((tmp_path / n / f"{n}.json").read_text()), n
    finally:
        for p in [*procs.values(), router]:
            if p is not None and p.poll() is None:
                p.terminate()
                try:
                    p.wait(timeout=20)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()
        for log in logs:
            log.close()
