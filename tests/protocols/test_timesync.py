"""TimeSync (protocols.timesync): the remote clock's offset from TIMESYNC round trips.

Properties: with any offset and any leg delays the estimate is wrong by at most half the legs'
asymmetry of the sample it comes from; the least-delayed sample of the window wins; a stepped
remote clock is followed within the window; replies to no request, with negative, too long or
non-finite round trips are counted and dropped."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from geol1.protocols.timesync import TimeSync

offsets = st.floats(-1e5, 1e5, allow_nan=False)
legs = st.lists(st.tuples(st.floats(1e-4, 0.05), st.floats(1e-4, 0.05)), min_size=1, max_size=40)


def _exchange(ts: TimeSync, t_send: float, offset: float, d_up: float, d_down: float) -> bool:
    ts1 = ts.request(t_send)
    tc1 = int(round((t_send + d_up + offset) * 1e9))  # the remote's clock when it answers
    return ts.reply(tc1, ts1, t_send + d_up + d_down)


@settings(max_examples=200, deadline=None)
@given(offset=offsets, delays=legs)
def test_offset_error_is_bounded_by_half_the_asymmetry_of_the_best_sample(offset, delays):
    ts = TimeSync(window=len(delays))
    for i, (up, down) in enumerate(delays):
        assert _exchange(ts, 10.0 + 0.1 * i, offset, up, down)
    best_up, best_down = min(delays, key=lambda d: d[0] + d[1])
    tol = 0.5 * abs(best_up - best_down) + 2e-9 * (1 + abs(offset))  # + ns rounding of the fields
    assert abs(ts.offset - offset) <= tol + 1e-6
    assert ts.rtt == pytest.approx(min(u + d for u, d in delays), abs=1e-6)
    assert ts.to_local(123.0 + offset) == pytest.approx(123.0, abs=tol + 1e-6)


def test_one_slow_reply_does_not_move_the_estimate_and_a_step_is_followed():
    ts = TimeSync(window=4)
    assert not ts.synced and ts.to_local(5.0) is None
    for i in range(4):
        _exchange(ts, 1.0 + 0.1 * i, 37.2, 0.002, 0.002)
    assert ts.offset == pytest.approx(37.2, abs=1e-6)
    _exchange(ts, 1.5, 37.2, 0.080, 0.002)  # queued on the way up: 39 ms of asymmetry
    assert ts.offset == pytest.approx(37.2, abs=1e-6)
    for i in range(4):  # the remote clock stepped by +1 s (a restarted mocap system)
        _exchange(ts, 2.0 + 0.1 * i, 38.2, 0.003, 0.003)
    assert ts.offset == pytest.approx(38.2, abs=1e-6)


def test_bad_replies_are_counted_and_dropped():
    ts = TimeSync(max_rtt=0.25)
    assert not ts.reply(1, 999, 1.0)  # answers no request
    ts1 = ts.request(1.0)
    assert not ts.reply(5_000_000_000, ts1, 0.9)  # received before it was sent
    ts1 = ts.request(2.0)
    assert not ts.reply(5_000_000_000, ts1, 2.3)  # longer than max_rtt
    ts1 = ts.request(3.0)
    assert not ts.reply(5_000_000_000, ts1, math.nan)
    assert (ts.n_rejected, ts.n_accepted, ts.synced) == (4, 0, False)
    assert ts.reply(int(13.005e9), ts1, 3.01)  # (the request is still open)
    assert not ts.reply(int(13.005e9), ts1, 3.02)  # the same request answered twice: the first used it
    assert ts.offset == pytest.approx(10.0, abs=1e-9)
    assert ts.summary() == {"offset_s": ts.offset, "rtt_s": ts.rtt, "requests": 3, "accepted": 1, "rejected": 5}


def test_only_the_newest_requests_are_remembered():
    ts = TimeSync(pending=2)
    old = ts.request(1.0)
    ts.request(1.1)
    ts.request(1.2)
    assert not ts.reply(int(1.0e9), old, 1.25)


@pytest.mark.parametrize("kw", [{"window": 0}, {"max_rtt": 0.0}, {"max_rtt": math.inf}, {"pending": 0}])
def test_bad_settings_name_the_field(kw):
    with pytest.raises(ValueError, match=next(iter(kw))):
        TimeSync(**kw)
