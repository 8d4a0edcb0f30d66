"""A tracker stream's timing as received: frame rate, latency (arrival less the sender's
sample time stamp), jitter and lost frames, per device. OpenIGTLink frames carry the time
their pose was sampled (PLUS stamps each with its acquisition time); with the sender's clock
known relative to ours (`clock_offset_s`: the sender's clock minus ours; 0 when both read the
same clock), arrival - (stamp - offset) is the latency the head prediction must bridge.

Lost frames are counted from the gaps between stamps: a gap of k periods (the median
period) lost k - 1 frames.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np


class FrameTiming:
    def __init__(self, clock_offset_s: float = 0.0, window: int = 2000) -> None:
        if not math.isfinite(clock_offset_s):
            raise ValueError("clock_offset_s must be a finite number of seconds")
        self.clock_offset_s = float(clock_offset_s)
        self._stamps: deque[float] = deque(maxlen=window)
        self._latency: deque[float] = deque(maxlen=window)
        self.frames = 0
        self.repeated = 0  # frames whose stamp is not after the last one

    def add(self, timestamp: float, received: float) -> None:
        if self._stamps and timestamp <= self._stamps[-1]:
            self.repeated += 1
            return
        self._stamps.append(float(timestamp))
        self._latency.append(float(received) - (float(timestamp) - self.clock_offset_s))  # stamp on our clock
        self.frames += 1

    @property
    def period_s(self) -> float | None:
        if len(self._stamps) < 3:
            return None
        return float(np.median(np.diff(np.asarray(self._stamps))))

    @property
    def rate_hz(self) -> float | None:
        p = self.period_s
        return None if not p else 1.0 / p

    @property
    def lost(self) -> int:
        """Frames lost within the window, from the gaps between stamps."""
        p = self.period_s
        if not p:
            return 0
        k = np.rint(np.diff(np.asarray(self._stamps)) / p)
        return int(np.sum(np.maximum(k - 1, 0)))

    def summary(self) -> dict:
        L = np.asarray(self._latency) * 1e3
        n = len(self._stamps)
        lost = self.lost
        return {"frames": self.frames, "rate_hz": self.rate_hz,
                "latency_ms": None if not n else {"mean": float(L.mean()), "p95": float(np.percentile(L, 95)),
                                                  "max": float(L.max()), "jitter_sd": float(L.std())},
                "lost": lost, "lost_fraction": lost / (n + lost) if n else 0.0, "repeated": self.repeated}
