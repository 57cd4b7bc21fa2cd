"""`TimeSync`: the ground's clock seen from the onboard, from MAVLink TIMESYNC round trips.

On a real vehicle the onboard's time is its own (CLOCK_MONOTONIC since start, `onboard.hw`),
while the ground stamps setpoints and forwarded mocap in *its* time (the mocap stream's). The
onboard compares those stamps with its own: the mocap frame's age (used or not, and the
estimator's latency compensation) and the setpoint's age (the feed-forward's extrapolation).
Without a common time base a mocap frame is always "too old" or "from the future" and is never
used. In SIL every process runs on the plant's clock, so nothing is converted there.

The exchange (https://mavlink.io/en/services/timesync.html): the onboard sends TIMESYNC(tc1 = 0,
ts1 = its time in ns); the ground answers TIMESYNC(tc1 = its time in ns, ts1 = the request's ts1).
With the reply received at local time t_r, the round trip is rtt = t_r - ts1 and, taking the two
legs as equal, the ground's clock minus the onboard's is

    offset = tc1 - (ts1 + t_r) / 2,

wrong by half the legs' asymmetry plus half the ground's time to answer. The estimate is the
offset of the sample with the smallest round trip among the last `window` accepted ones (the
sample least delayed by queueing, as NTP's clock filter does), so one slow reply does not move
it and a stepped ground clock is followed within `window` samples. Replies to no outstanding
request, with a negative or too long round trip, or non-finite, are counted and dropped.

Pure bookkeeping (the caller passes its times; no clock, no I/O), like `protocols.freshness`.
"""

from __future__ import annotations

import math
from collections import deque


class TimeSync:
    """request(t) -> ts1 ns to send; reply(tc1, ts1, t) -> accepted?; to_local(t_remote) -> s.

    `window` accepted samples are kept (>= 1); `max_rtt` s bounds an acceptable round trip;
    `pending` outstanding requests are remembered (older ones are forgotten). Times in s, the
    message fields in ns. `offset` (s, remote minus local) and `rtt` (s, of the sample the
    estimate comes from) are None until the first accepted reply.
    """

    def __init__(self, window: int = 16, max_rtt: float = 0.25, pending: int = 8) -> None:
        if window < 1:
            raise ValueError(f"window must be >= 1 samples, got {window}")
        if not (math.isfinite(max_rtt) and max_rtt > 0):
            raise ValueError(f"max_rtt must be a finite time > 0 s, got {max_rtt}")
        if pending < 1:
            raise ValueError(f"pending must be >= 1 requests, got {pending}")
        self.max_rtt = float(max_rtt)
        self._samples: deque[tuple[float, float]] = deque(maxlen=int(window))  # (rtt, offset)
        self._pending: deque[int] = deque(maxlen=int(pending))
        self.offset: float | None = None
        self.rtt: float | None = None
        self.n_requests = 0
        self.n_accepted = 0
        self.n_rejected = 0  # unmatched, negative / too long round trip, non-finite

    @property
    def synced(self) -> bool:
        return self.offset is not None

    def request(self, t_local: float) -> int:
        """The ts1 (ns) of a request sent at local time t_local s."""
        ts1 = int(round(t_local * 1e9))
        self._pending.append(ts1)
        self.n_requests += 1
        return ts1

    def reply(self, tc1: int, ts1: int, t_local: float) -> bool:
        """A TIMESYNC reply (tc1 != 0: the remote's time; ts1: our request's) received at t_local s."""
        if ts1 not in self._pending or not math.isfinite(t_local):
            self.n_rejected += 1
            return False
        self._pending.remove(ts1)
        t_s = ts1 * 1e-9
        rtt = t_local - t_s
        if not (0.0 <= rtt <= self.max_rtt):
            self.n_rejected += 1
            return False
        self._samples.append((rtt, tc1 * 1e-9 - 0.5 * (t_s + t_local)))
        self.rtt, self.offset = min(self._samples)
        self.n_accepted += 1
        return True

    def to_local(self, t_remote: float) -> float | None:
        """A remote time (s) on the local clock, None before the first accepted reply."""
        return None if self.offset is None else t_remote - self.offset

    def summary(self) -> dict:
        return {"offset_s": self.offset, "rtt_s": self.rtt, "requests": self.n_requests,
                "accepted": self.n_accepted, "rejected": self.n_rejected}
