"""Tracker rate, latency, jitter and lost frames as configuration; the event-driven loop's
frame-to-command latency; the real path's time stamps (OpenIGTLink)."""

from __future__ import annotations

import numpy as np
import pytest

from stimnav.registration.frames import make_pose
from stimnav.robots.control.tracking import HEAD
from stimnav.robots.experiments import papers as X
from stimnav.robots.io.frame_timing import FrameTiming
from stimnav.robots.io.igtl import TrackerClient, TrackerPublisher
from stimnav.robots.models.registry import get_robot
from stimnav.robots.sim.tracker_sim import SimulatedTracker, TrackerConfig

WAIT = 10.0


def _deliveries(cfg: TrackerConfig, seconds: float, seed: int = 1):
    trk = SimulatedTracker(cfg, seed=seed)
    T = make_pose(p=[0.0, 0.0, 1000.0])
    out = []
    for k in range(int(seconds * 1000)):
        out += [(m.timestamp, m.received) for m in trk.step(k * 1e-3, {HEAD: T})]
    return np.array(out), trk


@pytest.mark.parametrize("hz", [60.0, 250.0, 335.0])
def test_rate_latency_jitter_and_lost_frames_are_what_was_configured(hz):
    cfg = TrackerConfig(rate_hz=hz, latency_s=0.005, jitter_s=0.002, drop_fraction=0.1)
    D, trk = _deliveries(cfg, 4.0)
    sampled = len(D) + trk.dropped
    # sampled on the 1 kHz loop's ticks at the configured rate (a tick late at most)
    assert abs(sampled - hz * 4.0) <= 2
    # lost at the configured fraction (binomial: within 4 sd)
    assert abs(trk.dropped - 0.1 * sampled) <= 4 * np.sqrt(sampled * 0.1 * 0.9) + 1
    lat = D[:, 1] - D[:, 0]
    # never earlier than the latency; the half-normal jitter's mean is sd * sqrt(2 / pi),
    # plus up to one 1 ms tick of the loop that delivers them
    assert lat.min() >= 0.005 - 1e-9
    assert 0.005 + 0.002 * 0.8 - 0.0005 < lat.mean() < 0.005 + 0.002 * 0.8 + 0.0015
    assert np.all(np.diff(D[:, 0]) > 0) and np.all(np.diff(D[:, 1]) >= 0)  # in order


def test_jitter_and_loss_leave_the_noise_of_each_frame_unchanged():
    T = make_pose(p=[0.0, 0.0, 1000.0])
    a = SimulatedTracker(TrackerConfig(rate_hz=250.0), seed=4)
    b = SimulatedTracker(TrackerConfig(rate_hz=250.0, jitter_s=0.003, drop_fraction=0.2), seed=4)
    ma, mb = {}, {}
    for k in range(1000):
        for trk, got in ((a, ma), (b, mb)):
            for m in trk.step(k * 1e-3, {HEAD: T}):
                got[round(m.timestamp, 6)] = m.pose
    both = set(ma) & set(mb)
    assert len(both) > 150 and all(np.array_equal(ma[t], mb[t]) for t in both)


def _latency(hz: float, latency_s: float, control_hz: float, event_driven: bool) -> np.ndarray:
    robot = get_robot("kim2016")
    scene = X.Scene(robot, X.kim_targets(robot)[:1], None, seed=0, tracker=TrackerConfig(rate_hz=hz, latency_s=latency_s),
                    control_period_s=round(1000 / control_hz) * 1e-3, event_driven=event_driven)
    room = scene.room()
    room.latency_log = []
    room.run(None, 1.0)
    return np.array(room.latency_log)


def test_event_driven_commands_follow_each_frame_within_the_interface_rate():
    L = _latency(335.0, 0.005, 500.0, True)
    # a command for (nearly) every frame: 335 frames in 1 s
    assert len(L) >= 330
    wait = L[:, 0] - L[:, 2]
    # computed in the arrival tick, or at the next tick the 500 Hz interface allows
    assert wait.min() == pytest.approx(0.0, abs=1e-9) and wait.max() <= 0.001 + 1e-9
    total = L[:, 0] - L[:, 1]
    assert total.mean() <= 0.010


def test_a_periodic_loop_waits_for_its_cycle():
    L = _latency(60.0, 0.020, 50.0, False)
    wait = L[:, 0] - L[:, 2]
    # up to one 20 ms control cycle (60 Hz frames against 50 Hz cycles: 0, 3, 6, 10, 13 ms
    # for the newest frame): the 26 ms mean the issue measured
    assert wait.max() >= 0.010 and wait.max() <= 0.020 + 1e-9
    assert 0.024 < (L[:, 0] - L[:, 1]).mean() < 0.033


def test_frame_timing_from_time_stamps():
    ft = FrameTiming(clock_offset_s=0.5)
    k = np.arange(100)
    for i in k[k % 10 != 9]:  # every tenth frame lost
        ft.add(0.5 + i / 250.0, i / 250.0 + 0.008)  # the sender's clock runs 0.5 s ahead of ours
    s = ft.summary()
    assert s["rate_hz"] == pytest.approx(250.0)
    assert s["lost"] == 9 and s["lost_fraction"] == pytest.approx(9 / 99)  # (the trailing loss is not seen)
    assert s["latency_ms"]["mean"] == pytest.approx(8.0) and s["latency_ms"]["jitter_sd"] == pytest.approx(0.0, abs=1e-6)


def test_openigtlink_client_measures_rate_latency_and_lost_frames():
    now = [0.0]
    with TrackerPublisher() as pub, TrackerClient(port=pub.port, clock=lambda: now[0]) as cli:
        assert pub.wait_for_clients(1, WAIT)
        for i in range(60):
            if i % 10 == 4:
                continue  # lost on the way
            t = 10.0 + i / 335.0
            now[0] = t + 0.005  # arrives 5 ms after it was sampled, on the client's clock
            pub.publish_pose("HeadMarkerToTracker", make_pose(p=[0.0, 0.0, 1000.0]), t)
            assert cli.wait_for("HeadMarkerToTracker", WAIT, where=lambda m, t=t: m.timestamp >= t - 1e-9) is not None
        s = cli.timing["HeadMarkerToTracker"].summary()
    assert s["rate_hz"] == pytest.approx(335.0, rel=1e-3)
    assert s["lost"] == 6
    assert s["latency_ms"]["mean"] == pytest.approx(5.0, abs=1e-3)
