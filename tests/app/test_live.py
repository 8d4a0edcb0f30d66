"""The live loop runs a task at its own rate on every tick, and slower tasks at theirs
(counted against the loop's ticks, not the clock)."""

from __future__ import annotations

import time

from stimnav.app.live import LiveLoop


def test_a_task_at_the_loops_rate_runs_every_tick_and_a_slower_one_at_its_own():
    loop = LiveLoop(rate_hz=100.0)
    calls = {"every": 0, "quarter": 0}
    loop.every(0.0, lambda t: calls.__setitem__("every", calls["every"] + 1))
    loop.every(0.04, lambda t: calls.__setitem__("quarter", calls["quarter"] + 1))
    loop.start()
    while loop.ticks < 40:
        time.sleep(0.01)
    loop.stop()
    ticks = loop.ticks
    assert abs(calls["every"] - ticks) <= 1  # (it skipped every third tick before)
    assert abs(calls["quarter"] - ticks / 4) <= 3
    assert loop.errors == []
