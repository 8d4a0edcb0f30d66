"""The Robot panel's run with a fast tracker: the event-driven loop's latency shown, the
head followed with prediction while it moves as people move, and a jump that stops it."""

from __future__ import annotations


import pytest

from stimnav.app.server import AppConfig, StimnavApp
from tests.conftest import wait_until


@pytest.mark.slow
def test_following_a_fast_head_with_a_335_hz_tracker(tmp_path):
    a = StimnavApp(AppConfig(port=0, session_dir=tmp_path / "s", sim_speed=10.0))
    try:
        a.session.add_target([-40.0, -20.0, 60.0], "cortex")
        a.plan.build()
        for name in a.subject.landmarks:
            a.registration.acquire(name)
        a.registration.fit()
        with pytest.raises(ValueError, match="choose one of"):
            a.run.set_tracker("a 1 kHz tracker", True)
        a.run.set_tracker("Atracsys-like, 335 Hz / 5 ms", True)
        a.run.start("closed_loop", "T1")
        wait_until(lambda: a.run.done)
        assert a.run.summary[-1]["ok"] and a.run.room.tracker.config.rate_hz == 335.0
        a.run.start("follow_head", "T1")
        a.run.set_head_motion("fast")
        t0 = a.run.room.t
        wait_until(lambda: a.run.room.t > t0 + 3.0)
        lat = a.run.latency_ms()
        assert lat["mean"] <= 10.0 and lat["commands_hz"] > 300  # a command per frame, at 5 ms latency
        st = a.run.state()
        assert st["state"] != "stopped" and a.run.last["positioning_mm"] < 1.0  # the worn kim2016 follows
        a.run.set_head_motion("jump")  # 12 mm in 50 ms, 1 s from now
        wait_until(lambda: a.run.state()["state"] == "stopped")
        assert a.run.state()["stop_reason"] in ("head_unpredictable", "head_jump", "head_speed")
        assert a.internal_errors == [], a.internal_errors
    finally:
        a.stop()
