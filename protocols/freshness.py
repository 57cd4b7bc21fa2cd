"""`NewestGate`: keep a stream's newest frame by its source timestamp, without being locked out.

A receiver that keeps only frames newer than the last one it took (setpoints at the onboard,
mocap at the ground and the onboard) drops WiFi's reordered and duplicated frames — but one
frame stamped far in the future (a source whose clock jumped, a mocap system restarted, a bad
or injected frame) would make every later, good frame "stale" for the rest of the flight. The
gate therefore accepts a frame again after `resync_after` stale frames *in a row*: reordering
leaves isolated stale frames, a stream that has run behind the gate that long means the gate's
reference is wrong. Counts what it dropped (`n_stale`) and how often it resynchronised
(`n_resync`); the caller reports them. Pure bookkeeping (no clock, no I/O).
"""

from __future__ import annotations

import math

STALE = 0  # an older or duplicate frame: drop it
NEWER = 1  # newer than the last accepted: take it
RESYNC = 2  # stale, but the stream has been behind for `resync_after` frames: take it and restart


class NewestGate:
    """admit(t) -> STALE | NEWER | RESYNC for a frame with source time t (any unit, monotone)."""

    def __init__(self, resync_after: int = 25) -> None:
        if resync_after < 1:
            raise ValueError(f"resync_after must be >= 1 frames, got {resync_after}")
        self.resync_after = int(resync_after)
        self.t_last = -math.inf
        self.stale_run = 0
        self.n_stale = 0
        self.n_resync = 0

    def admit(self, t: float) -> int:
        if t > self.t_last:
            self.t_last, self.stale_run = t, 0
            return NEWER
        self.stale_run += 1
        if self.stale_run >= self.resync_after:
            self.t_last, self.stale_run = t, 0
            self.n_resync += 1
            return RESYNC
        self.n_stale += 1
        return STALE
