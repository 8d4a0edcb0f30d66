"""Time series of a robot run (position and angle error, contact force) kept for the plots."""

from __future__ import annotations

import threading

import numpy as np


class RunSeries:
    """Append-only samples of one run, thread-safe; `arrays()` for uPlot (x first)."""

    FIELDS = ("t", "position_mm", "angle_deg", "force_n")

    def __init__(self, max_samples: int = 20000) -> None:
        self.lock = threading.Lock()
        self.max_samples = max_samples
        self.clear()

    def clear(self) -> None:
        with self.lock:
            self._data = {k: [] for k in self.FIELDS}

    def add(self, t: float, position_mm: float, angle_deg: float, force_n: float | None) -> None:
        with self.lock:
            for k, v in zip(self.FIELDS, (t, position_mm, angle_deg, np.nan if force_n is None else force_n)):
                self._data[k].append(float(v))
            if len(self._data["t"]) > self.max_samples:  # keep the plot light: drop every other old sample
                for k in self.FIELDS:
                    self._data[k] = self._data[k][::2]

    def __len__(self) -> int:
        return len(self._data["t"])

    def arrays(self, last: int = 1500) -> dict[str, np.ndarray]:
        """The newest `last` samples (2.5 min at 10 Hz): what the page plots."""
        with self.lock:
            return {k: np.asarray(v[-last:], float) for k, v in self._data.items()}
