"""NewestGate: newest-first by source time, reordering dropped, never locked out by one future frame."""

from hypothesis import given
from hypothesis import strategies as st

from geol1.protocols.freshness import NEWER, RESYNC, STALE, NewestGate


@given(st.lists(st.floats(-1e9, 1e9, allow_nan=False), min_size=1, max_size=200), st.integers(1, 30))
def test_counts_add_up_and_only_newer_or_resync_move_the_reference(ts, n):
    g = NewestGate(n)
    taken = 0
    for t in ts:
        before = g.t_last
        v = g.admit(t)
        if v == NEWER:
            assert t > before and g.t_last == t
        elif v == RESYNC:
            assert t <= before and g.t_last == t
        else:
            assert v == STALE and g.t_last == before
        taken += v != STALE
    assert taken + g.n_stale == len(ts)


@given(st.integers(2, 500), st.integers(0, 400))
def test_adjacent_swaps_are_dropped_never_resync(n, seed):
    ts = list(range(n))
    for i in range(seed % 3, n - 1, 3):  # WiFi reordering: isolated late frames
        ts[i], ts[i + 1] = ts[i + 1], ts[i]
    g = NewestGate(25)
    verdicts = [g.admit(float(t)) for t in ts]
    assert RESYNC not in verdicts and g.n_resync == 0
    assert verdicts.count(STALE) == sum(1 for i in range(1, n) if ts[i] < max(ts[:i]))


@given(st.integers(1, 40), st.integers(1, 100))
def test_one_future_frame_locks_out_for_exactly_resync_after_frames(n, extra):
    g = NewestGate(n)
    assert g.admit(0.0) == NEWER and g.admit(1e13) == NEWER  # a frame from far in the future
    v = [g.admit(1.0 + k) for k in range(n + extra)]
    assert v[: n - 1] == [STALE] * (n - 1) and v[n - 1] == RESYNC
    assert v[n:] == [NEWER] * extra  # the good stream is followed again
    assert g.n_resync == 1 and g.n_stale == n - 1
