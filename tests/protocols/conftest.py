"""Shared fixtures for the protocols tests: free loopback TCP ports, pairs of real Zenoh buses."""

from __future__ import annotations

import pytest

from proto_util import free_port, wait_for


@pytest.fixture
def zenoh_pair():
    """Two real Zenoh sessions (peer mode, TCP loopback, a fresh port): (listener, connector)."""
    from geol1.protocols.zenoh_bus import ZenohBus, zenoh_config

    port = free_port()
    a = ZenohBus("quad0", "plant", zenoh_config(listen=[f"tcp/127.0.0.1:{port}"]))
    b = ZenohBus("quad0", "onboard", zenoh_config(listen=[], connect=[f"tcp/127.0.0.1:{port}"]))
    assert wait_for(lambda: "geol1/quad0/plant/alive" in _alive_probe(b), 10.0)
    yield a, b
    b.close()
    a.close()


def _alive_probe(bus) -> set[str]:
    # the watch is kept on the bus itself: a cache keyed by id(bus) handed a new bus that reused a
    # closed one's id the old watch, so its peers never showed and the fixture timed out (flaky)
    if getattr(bus, "_test_alive_probe", None) is None:
        bus._test_alive_probe = bus.watch_alive()
    return bus.alive()
