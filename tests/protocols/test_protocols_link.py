"""WiFi link emulation against its own model statistics (100k messages), seeding, order, stalls,
outages, profiles from TOML."""

from __future__ import annotations

import math

import numpy as np
import pytest

from geol1.config import ConfigError
from geol1.protocols.link import (PROFILES, LinkEmulator, LinkProfile, get_profile, load_profiles,
                                  profile_from_dict)

N = 100_000


def _run(profile: LinkProfile, seed: int = 1, direction: str = "ground->onboard", rate: float = 1000.0,
         n: int = N):
    L = LinkEmulator(profile, seed, direction)
    kept = np.zeros(n, dtype=bool)
    for i in range(n):
        kept[i] = L.send(i, i / rate)
    out = L.pop_due(math.inf)
    return L, kept, out


def test_gilbert_elliott_loss_rate_and_burst_length_match_the_model():
    p = LinkProfile(p_good_bad=0.01, p_bad_good=0.25, loss_good=0.0, loss_bad=1.0)
    L, kept, _ = _run(p)
    loss = 1.0 - kept.mean()
    assert p.expected_ge_loss == pytest.approx(0.01 / 0.26)
    # binomial-ish tolerance inflated for burst correlation (bursts of ~4 frames)
    assert abs(loss - p.expected_ge_loss) < 4 * math.sqrt(p.expected_ge_loss * 4 / N)
    bursts = np.array(L.loss_bursts)
    assert abs(bursts.mean() - 1.0 / p.p_bad_good) < 0.15  # mean burst 4 frames
    # geometric burst lengths: P(len = 1) = p_bad_good
    assert abs(np.mean(bursts == 1) - p.p_bad_good) < 0.03
    assert L.counters.lost_ge == N - kept.sum() and L.counters.delivered == kept.sum()


@pytest.mark.parametrize("name", ["wifi", "wifi-congested"])
def test_named_profiles_loss_within_tolerance(name):
    p = PROFILES[name]
    L, kept, _ = _run(p)  # 100k messages
    loss = 1.0 - kept.mean()
    assert abs(loss - p.expected_ge_loss) < 0.25 * p.expected_ge_loss + 5e-4


def test_wifi_delay_is_one_to_three_ms_typical():
    L, _, out = _run(PROFILES["wifi"], n=20_000)
    p50, p99 = L.delays.p50, L.delays.p99
    assert 1e-3 <= p50 <= 3e-3 and p99 < 10e-3
    # FIFO: never delivered out of order, delivery times non-decreasing
    items = [i for _, i in out]
    assert items == sorted(items) and L.counters.reordered == 0


def test_ideal_profile_delivers_everything_immediately_in_order():
    L, kept, out = _run(PROFILES["ideal"], n=10_000)
    assert kept.all() and [i for _, i in out] == list(range(10_000))
    assert L.delays.max == 0.0 and PROFILES["ideal"].is_ideal


def test_exponential_jitter_mean_matches():
    p = LinkProfile(delay_ms=2.0, jitter_ms=1.5, jitter_dist="exponential", reorder=True)
    L = LinkEmulator(p, 3, "x")
    for i in range(30_000):
        L.send(i, i * 1e-3)
    out = L.pop_due(math.inf)
    d = np.array([t for t, _ in out]) - np.array([i * 1e-3 for _, i in out])
    assert abs(d.mean() * 1e3 - p.expected_mean_delay_ms) < 0.03
    assert d.min() >= 2e-3 - 1e-12
    assert L.counters.reordered > 0  # reordering allowed and happens at 1 kHz with 1.5 ms jitter


def test_seeded_reproducible_and_directions_independent():
    p = PROFILES["wifi-congested"]
    _, k1, o1 = _run(p, 7, "ground->onboard", n=30_000)
    _, k2, o2 = _run(p, 7, "ground->onboard", n=30_000)
    _, k3, _ = _run(p, 7, "onboard->ground", n=30_000)
    assert (k1 == k2).all() and o1 == o2
    assert not (k1 == k3).all()
    # the two directions' losses are uncorrelated
    c = np.corrcoef(~k1, ~k3)[0, 1]
    assert abs(c) < 0.04


def test_stalls_hold_frames_until_the_window_ends():
    p = LinkProfile(delay_ms=1.0, stall_period_s=0.1, stall_ms=30.0)
    L = LinkEmulator(p, 0, "x")
    for i in range(10_000):
        L.send(i, i * 1e-3)
    out = L.pop_due(math.inf)
    d = np.array([t - i * 1e-3 for t, i in out])
    assert d.max() == pytest.approx(0.031, abs=1.5e-3)  # a frame sent at a window start waits it out
    assert abs(np.mean(d > 2e-3) - 0.3) < 0.02  # 30 % of the time is inside a window
    assert L.counters.stalled > 0


def test_outages_drop_everything_for_their_duration():
    p = LinkProfile(outage_rate_hz=0.5, outage_min_ms=100.0, outage_max_ms=300.0)
    L, kept, _ = _run(p)
    lost = ~kept
    # runs of losses have outage lengths (100..300 frames at 1 kHz); expected fraction ~ 0.5*0.2/(1+0.1)
    runs = np.array(L.loss_bursts)
    assert runs.min() >= 99 and runs.max() <= 301
    frac = lost.mean()
    expect = 0.5 * 0.2 / (1 + 0.5 * 0.2)
    assert abs(frac - expect) < 0.05
    assert L.counters.lost_outage == lost.sum()


def test_lockstep_sim_time_and_pending_queue():
    L = LinkEmulator(LinkProfile(delay_ms=5.0), 0, "x")
    assert L.send("a", 0.0) and L.next_due() == pytest.approx(0.005)
    assert L.pop_due(0.004) == [] and L.pending() == 1
    assert L.pop_due(0.005) == [(pytest.approx(0.005), "a")]


def test_custom_profiles_from_toml_and_errors_name_the_field(tmp_path):
    f = tmp_path / "links.toml"
    f.write_text('[profile.lab]\nbase = "wifi"\ndelay_ms = 4.0\n\n[profile.bad]\nloss_bad = 1.5\n')
    with pytest.raises(ConfigError, match=r"profile\.bad\.loss_bad"):
        load_profiles(f)
    f.write_text('[profile.lab]\nbase = "wifi"\ndelay_ms = 4.0\n')
    lab = get_profile(f"{f}:lab")
    assert lab.delay_ms == 4.0 and lab.p_good_bad == PROFILES["wifi"].p_good_bad
    with pytest.raises(ConfigError, match="link.jitter_dist"):
        profile_from_dict({"jitter_dist": "pareto"})
    with pytest.raises(ConfigError, match="unknown link profile"):
        get_profile("5g")
    with pytest.raises(ConfigError, match="link.delay_ms"):
        profile_from_dict({"base": "wifi", "delay_ms": -1.0})


def test_profile_file_errors_name_the_table(tmp_path):
    """FILE.toml:NAME without a [profile.NAME] table says which tables the file has; a profile
    that is not a table is named (it was a TypeError traceback); a [link] override of a base
    profile is not labelled as the base itself."""
    from geol1.config import ConfigError
    from geol1.protocols.link import get_profile, profile_from_dict

    f = tmp_path / "links.toml"
    f.write_text("[link.lab]\ndelay_ms = 3.0\n[profile.office]\nbase = \"wifi\"\ndelay_ms = 2.0\n")
    with pytest.raises(ConfigError, match=r"no \[profile.lab\] table \(it has: \[profile.office\]\)"):
        get_profile(f"{f}:lab")
    assert get_profile(f"{f}:office").delay_ms == 2.0
    g = tmp_path / "bad.toml"
    g.write_text("[profile]\nx = 3\n")
    with pytest.raises(ConfigError, match=r"profile.x must be a \[profile.x\] table"):
        get_profile(f"{g}:x")
    assert profile_from_dict({"base": "wifi"}).name == "wifi"
    assert profile_from_dict({"base": "wifi", "delay_ms": 30.0}).name == "wifi+custom"
