"""The live loop: steps the room (simulated or real) at a fixed rate and streams what it
sees to the browsers (tool pose, robot posture, tracked frames), and slower things (plots,
readouts) at a lower rate. One thread; callbacks register with `every`."""

from __future__ import annotations

import threading
import time
import traceback
from dataclasses import dataclass
from typing import Callable


@dataclass
class _Task:
    fn: Callable[[float], None]
    period_s: float
    next_t: float = 0.0


class LiveLoop:
    def __init__(self, rate_hz: float = 60.0, errors: list | None = None) -> None:
        if not rate_hz > 0:
            raise ValueError(f"live loop rate must be positive (got {rate_hz} Hz)")
        self.period_s = 1.0 / rate_hz
        self._tasks: list[_Task] = []
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.ticks = 0
        self.errors = errors if errors is not None else []  # bugs caught in tasks, for tests
        self.t0 = time.perf_counter()

    def every(self, period_s: float, fn: Callable[[float], None]) -> _Task:
        """Call fn(t) about every period_s seconds (t: seconds since the loop started); the
        returned task ends with `cancel`."""
        task = _Task(fn, max(period_s, self.period_s))
        self._tasks = [*self._tasks, task]  # a new list: the loop's thread iterates the old one
        return task

    def cancel(self, task: _Task) -> None:
        self._tasks = [t for t in self._tasks if t is not task]

    def start(self) -> None:
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name="stimnav-live", daemon=True)
            self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)

    def _run(self) -> None:
        # Deadline scheduling (not sleep(period)) so the rate does not sag by the work time.
        next_tick = time.perf_counter()
        while not self._stop.is_set():
            now = time.perf_counter()
            t = now - self.t0
            for task in self._tasks:
                # due within half a tick: a task at the loop's own rate runs every tick (with
                # `next_t = t + period` and a tick that came a hair early, it skipped every
                # third tick: the 60 Hz pose stream went out at 40 Hz)
                if t >= task.next_t - 0.5 * self.period_s:
                    task.next_t = max(task.next_t + task.period_s, t + 0.5 * task.period_s)
                    try:
                        task.fn(t)
                    except Exception as e:
                        traceback.print_exc()
                        self.errors.append(f"{getattr(task.fn, '__name__', 'task')}: {type(e).__name__}: {e}")
            self.ticks += 1
            next_tick += self.period_s
            delay = next_tick - time.perf_counter()
            if delay < -0.25:  # fell far behind (machine busy): skip, don't burst
                next_tick = time.perf_counter()
                delay = 0.0
            self._stop.wait(max(delay, 0.0))
