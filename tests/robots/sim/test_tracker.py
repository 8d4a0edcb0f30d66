import math

import numpy as np
import pytest

from stimnav.registration.frames import exp_so3, make_pose

from stimnav.robots.rigid import log_so3
from stimnav.robots.sim.tracker_sim import Dropout, FacingAway, LatencySpike, SimulatedTracker, TrackerConfig
from stimnav.robots.control.tracking import HEAD, POINTER, TOOL


def facing_camera(p, tilt_deg=0.0, flip=False):
    """A marker at p whose +z normal points back at the camera (origin), tilted about an axis
    perpendicular to the line of sight by tilt_deg; flip: -z points at the camera instead
    (a tool frame whose z points into the head, its marker on the back)."""
    p = np.asarray(p, float)
    z = -p / np.linalg.norm(p)
    x = np.cross([0.0, 1.0, 0.0], z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.column_stack([x, y, z])
    T = make_pose(R @ exp_so3(np.radians(tilt_deg) * np.array([1.0, 0.0, 0.0])), p)
    if flip:
        T[:3, :3] = T[:3, :3] @ np.diag([1.0, -1.0, -1.0])
    return T


TRUTH = {
    HEAD: facing_camera([30.0, -20.0, 1200.0]),
    TOOL: facing_camera([-40.0, 50.0, 1150.0], tilt_deg=20.0, flip=True),
    POINTER: facing_camera([0.0, 80.0, 1100.0]),
}


def errors(meas, truth):
    dp = meas.pose[:3, 3] - truth[:3, 3]
    w = log_so3(meas.pose[:3, :3] @ truth[:3, :3].T)
    return dp, w


def test_noise_has_the_configured_rms_and_no_bias():
    trk = SimulatedTracker(TrackerConfig(drift_mm_per_30min=0.0), seed=1)
    dps, ws = [], []
    for _ in range(4000):
        for m in trk.measure(0.0, TRUTH):
            dp, w = errors(m, TRUTH[m.name])
            dps.append(dp)
            ws.append(w)
    dps, ws = np.array(dps), np.array(ws)
    rms = math.sqrt(np.mean(np.sum(dps**2, axis=1)))
    assert rms == pytest.approx(0.25, rel=0.03)
    assert np.all(np.abs(dps.mean(axis=0)) < 0.01)
    rot_rms_deg = math.degrees(math.sqrt(np.mean(np.sum(ws**2, axis=1))))
    assert rot_rms_deg == pytest.approx(math.degrees(0.25 / 50.0), rel=0.03)  # 0.29 deg


def test_rotation_noise_follows_marker_size_and_override():
    small = TrackerConfig(marker_size_mm=25.0)
    assert small.rotation_sigma_rad == pytest.approx(2 * TrackerConfig().rotation_sigma_rad)
    fixed = TrackerConfig(rotation_rms_deg=0.1)
    assert math.degrees(fixed.rotation_sigma_rad) * math.sqrt(3) == pytest.approx(0.1)


def test_drift_is_0p3_mm_in_30_min_and_common_to_all_markers():
    trk = SimulatedTracker(seed=2)
    t = 1800.0
    off = {n: [] for n in TRUTH}
    rel = []
    for _ in range(3000):
        ms = {m.name: m for m in trk.measure(t, TRUTH)}
        for n, m in ms.items():
            off[n].append(m.pose[:3, 3] - TRUTH[n][:3, 3])
        rel.append((ms[TOOL].pose[:3, 3] - ms[HEAD].pose[:3, 3]) - (TRUTH[TOOL][:3, 3] - TRUTH[HEAD][:3, 3]))
    for n in TRUTH:
        mean = np.mean(off[n], axis=0)
        assert np.linalg.norm(mean) == pytest.approx(0.3, abs=0.02)
        assert np.allclose(mean, trk.drift_mm(t), atol=0.02)
    assert np.linalg.norm(np.mean(rel, axis=0)) < 0.02  # relative positions do not drift
    assert np.linalg.norm(trk.drift_mm(900.0)) == pytest.approx(0.15)


def run(trk, seconds, dt=0.001, truth=TRUTH, t0=0.0):
    out = []
    for k in range(int(round(seconds / dt)) + 1):
        now = t0 + k * dt
        out += trk.step(now, truth)
    return out


def test_rate_and_latency():
    trk = SimulatedTracker(TrackerConfig(rate_hz=60.0, latency_s=0.020), seed=3)
    ms = [m for m in run(trk, 2.0) if m.name == HEAD]
    ts = np.array([m.timestamp for m in ms])
    # frames sampled at 60 Hz (on a 1 ms control grid), delivered 20 ms later
    assert len(ms) in (119, 120, 121)
    assert np.all(np.abs(np.diff(ts) - 1 / 60) <= 0.0011)
    lat = np.array([m.received - m.timestamp for m in ms])
    assert np.all(lat >= 0.020 - 1e-9) and np.all(lat <= 0.021 + 1e-9)
    assert ts[0] == 0.0  # the first frame is sampled at the first step


def test_30_hz_and_callable_truth_only_called_per_frame():
    calls = []

    def truth():
        calls.append(1)
        return TRUTH

    trk = SimulatedTracker(TrackerConfig(rate_hz=30.0, latency_s=0.0), seed=3)
    ms = run(trk, 1.0, truth=truth)
    assert len(calls) in (30, 31)
    assert len(ms) == 3 * len(calls)


def test_latency_spike_delays_frames_in_order():
    cfg = TrackerConfig(latency_s=0.02, latency_spikes=(LatencySpike(0.5, 0.6, 0.3),))
    trk = SimulatedTracker(cfg, seed=4)
    ms = [m for m in run(trk, 2.0) if m.name == HEAD]
    ts = np.array([m.timestamp for m in ms])
    rec = np.array([m.received for m in ms])
    assert np.all(np.diff(ts) > 0) and np.all(np.diff(rec) >= 0)  # delivered in order
    lat = rec - ts
    spiked = (ts >= 0.5) & (ts < 0.6)
    assert np.all(lat[spiked] >= 0.32 - 1e-9)
    # frames sampled just after the spike queue behind the delayed ones
    assert lat[np.argmax(ts >= 0.6)] > 0.2
    assert np.all(lat[ts > 1.2] <= 0.021 + 1e-9)


def test_occlusion_by_facing_angle():
    rule = FacingAway(60.0)
    p = [0.0, 0.0, 1000.0]
    assert rule.angle_deg(facing_camera(p)) == pytest.approx(0.0, abs=1e-9)
    assert rule.angle_deg(facing_camera(p, 45.0)) == pytest.approx(45.0)
    assert not rule(facing_camera(p, 59.0))
    assert rule(facing_camera(p, 61.0))
    assert rule(facing_camera(p, 180.0))
    far = FacingAway(60.0, max_distance_mm=1500.0)
    assert far(facing_camera([0.0, 0.0, 2000.0]))

    trk = SimulatedTracker(seed=5)  # default: the tool (marker facing its -z) hidden beyond 60 deg
    p2 = [0.0, 0.0, 1000.0]
    truth = {TOOL: facing_camera(p2, 70.0, flip=True), HEAD: facing_camera(p, 70.0)}
    ms = {m.name: m for m in trk.measure(0.0, truth)}
    assert not ms[TOOL].valid and ms[TOOL].pose is None
    assert ms[HEAD].valid  # the default rule only hides the tool marker
    ms = {m.name: m for m in trk.measure(0.0, {TOOL: facing_camera(p2, 50.0, flip=True)})}
    assert ms[TOOL].valid
    ms = {m.name: m for m in trk.measure(0.0, {TOOL: facing_camera(p2, 0.0)})}  # tool z at the camera
    assert not ms[TOOL].valid


def test_scheduled_dropouts():
    cfg = TrackerConfig(dropouts=(Dropout(0.2, 0.4, (TOOL,)), Dropout(1.0, 1.1)))
    trk = SimulatedTracker(cfg, seed=6)
    ms = run(trk, 1.5)
    for m in ms:
        hidden = (0.2 <= m.timestamp < 0.4 and m.name == TOOL) or (1.0 <= m.timestamp < 1.1)
        assert m.valid == (not hidden), (m.name, m.timestamp)
    assert trk.latest(TOOL).valid


def test_seeded():
    a = run(SimulatedTracker(seed=7), 0.2)
    b = run(SimulatedTracker(seed=7), 0.2)
    c = run(SimulatedTracker(seed=8), 0.2)
    assert all(np.array_equal(x.pose, y.pose) for x, y in zip(a, b))
    assert not np.array_equal(a[0].pose, c[0].pose)


@pytest.mark.parametrize(
    "kw, word",
    [({"rate_hz": 0.0}, "rate_hz"), ({"latency_s": -1.0}, "latency_s"), ({"position_rms_mm": float("nan")}, "position_rms_mm"),
     ({"dropouts": (Dropout(2.0, 1.0),)}, "dropout")],
)
def test_bad_config(kw, word):
    with pytest.raises(ValueError, match=word):
        TrackerConfig(**kw)


def test_bad_truth():
    trk = SimulatedTracker(seed=0)
    with pytest.raises(ValueError, match="HeadMarker"):
        trk.measure(0.0, {HEAD: np.full((4, 4), np.nan)})


def test_next_event_lets_a_loop_skip_ticks():
    import numpy as np

    from stimnav.robots.sim.tracker_sim import SimulatedTracker, TrackerConfig

    tr = SimulatedTracker(TrackerConfig(rate_hz=50.0, latency_s=0.03), seed=0)
    assert tr.next_event_s() is None
    truth = {"HeadMarker": np.eye(4)}
    assert tr.step(0.0, truth) == []
    assert abs(tr.next_event_s() - 0.02) < 1e-12  # the next sample comes before the first delivery
    tr.step(0.02, truth)
    assert abs(tr.next_event_s() - 0.03) < 1e-12  # now the first frame's delivery
    got = tr.step(0.03, truth)
    assert [m.timestamp for m in got] == [0.0]
