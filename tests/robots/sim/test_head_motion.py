import math

import numpy as np
import pytest

from stimnav.robots.sim.head_motion import (
    HeadMotion,
    Jump,
    Oscillation,
    SeatedDrift,
    Shift,
    Still,
    minimum_jerk,
    standard_motion,
)
from stimnav.registration.frames import exp_so3, make_pose, pose_difference

T0 = make_pose(exp_so3([0.2, -0.1, 0.3]), [20.0, -35.0, 1100.0])


def origin(T):
    return T[:3, 3]


def test_still_is_constant():
    hm = HeadMotion(T0, Still())
    for t in (0.0, 10.0, 1e4):
        assert np.array_equal(hm.tracker_from_head(t), T0)
    assert np.allclose(standard_motion("none", T0)(123.0), T0)


def test_drift_is_centimetres_over_30_min_slow_and_smooth():
    disp, rot = [], []
    for seed in range(40):
        hm = HeadMotion(T0, SeatedDrift(seed))
        assert np.allclose(hm(0.0), T0)
        d, a = pose_difference(hm(1800.0), T0)
        disp.append(d)
        rot.append(math.degrees(a))
    rms = math.sqrt(np.mean(np.square(disp)))
    assert 8.0 < rms < 17.0  # sqrt(6) * 5 mm = 12 mm expected: "order 1-2 cm over 30 min"
    assert max(rot) < 6.0
    hm = HeadMotion(T0, SeatedDrift(3))
    ts = np.arange(0.0, 1800.0, 0.5)
    p = np.array([origin(hm(t)) for t in ts])
    v = np.linalg.norm(np.diff(p, axis=0), axis=1) / 0.5
    assert v.max() < 1.0  # mm/s: far below the supervisor's 20 mm/s
    acc = np.linalg.norm(np.diff(p, 2, axis=0), axis=1) / 0.25
    assert acc.max() < 0.2  # smooth, not a jittery random walk


def test_drift_is_seeded():
    a = HeadMotion(T0, SeatedDrift(5))(600.0)
    assert np.array_equal(a, HeadMotion(T0, SeatedDrift(5))(600.0))
    assert not np.allclose(a, HeadMotion(T0, SeatedDrift(6))(600.0))


def test_shift_reaches_15_mm_at_a_few_mm_per_s():
    u = np.array([0.0, 0.6, 0.8])
    hm = HeadMotion(T0, Shift(start_s=2.0, distance_mm=15.0, direction=u, speed_mm_s=3.0))
    assert np.allclose(hm(1.9), T0)
    end = 2.0 + 15.0 / 3.0
    assert np.allclose(origin(hm(end + 1.0)) - origin(T0), 15.0 * u)
    assert np.allclose(hm(end + 1.0)[:3, :3], T0[:3, :3])
    speeds = [hm.speed_mm_s(t) for t in np.linspace(2.0, end, 200)]
    assert max(speeds) == pytest.approx(1.875 * 3.0, rel=0.01)


def test_jump_is_12_mm_within_50_ms():
    hm = HeadMotion(T0, Jump(start_s=1.0, distance_mm=12.0, duration_s=0.05))
    assert np.allclose(hm(1.0), T0)
    d, _ = pose_difference(hm(1.05), T0)
    assert d == pytest.approx(12.0)
    assert hm.speed_mm_s(1.025) == pytest.approx(1.875 * 12.0 / 0.05, rel=0.01)


def test_rotation_about_pivot_keeps_the_pivot_fixed():
    pivot = np.array([0.0, -80.0, -60.0])  # e.g. the head centre, in the head frame
    hm = HeadMotion(T0, Jump(1.0, 0.0, rotation_deg=8.0, rotation_axis=(0, 1, 0)), pivot_head_mm=pivot)
    T = hm(2.0)
    p = np.append(pivot, 1.0)
    assert np.allclose(T @ p, T0 @ p)
    assert math.degrees(pose_difference(T, T0)[1]) == pytest.approx(8.0)


def test_oscillation_for_compensation():
    hm = HeadMotion(T0, Oscillation(amplitude_mm=10.0, period_s=20.0, direction=(0, 0, 1), start_s=1.0, cycles=2))
    z = lambda t: origin(hm(t))[2] - origin(T0)[2]
    assert z(1.0) == pytest.approx(0.0)
    assert z(11.0) == pytest.approx(10.0)
    assert z(21.0) == pytest.approx(0.0, abs=1e-9)
    assert z(31.0) == pytest.approx(10.0)
    assert z(50.0) == 0.0  # stopped after two cycles
    assert hm.speed_mm_s(6.0) == pytest.approx(10.0 * math.pi / 20.0, rel=1e-3)


def test_components_add():
    hm = HeadMotion(T0, Shift(0.0, 15.0, (1, 0, 0), 3.0), Jump(10.0, 12.0, (0, 1, 0)))
    assert np.allclose(origin(hm(20.0)) - origin(T0), [15.0, 12.0, 0.0])


def test_minimum_jerk():
    assert minimum_jerk(0.0) == 0.0 and minimum_jerk(1.0) == 1.0 and minimum_jerk(0.5) == 0.5
    assert minimum_jerk(-1.0) == 0.0 and minimum_jerk(2.0) == 1.0


def test_bad_input():
    with pytest.raises(ValueError, match="rigid"):
        HeadMotion(np.ones((4, 4)))
    with pytest.raises(ValueError, match="direction"):
        Shift(direction=(0, 0, 0))
    with pytest.raises(ValueError, match="unknown head motion"):
        standard_motion("wobble", T0)
    with pytest.raises(ValueError, match="speed"):
        Shift(speed_mm_s=0.0)


def test_many_times_at_once_equal_one_by_one():
    """The vectorised evaluation the room prepares its true poses with, for every component
    kind (and one that only has `at`), with rotations about a pivot."""

    class OnlyAt:
        def at(self, t):
            return np.array([0.01 * t, 0.0, 0.0]), np.array([0.0, 0.001 * t, 0.0])

    hm = HeadMotion(T0, Still(), SeatedDrift(3), Shift(5.0, 15.0, (0, 1, 0), 3.0, rotation_deg=2.0), Jump(20.0, 12.0),
                    Oscillation(10.0, 20.0, start_s=3.0, cycles=2), OnlyAt(), pivot_head_mm=(0.0, -80.0, -60.0))
    ts = np.arange(0.0, 60.0, 0.0137)
    many = hm.tracker_from_head_many(ts)
    np.testing.assert_allclose(many, [hm.tracker_from_head(t) for t in ts], atol=1e-9)
    assert np.array_equal(HeadMotion(T0, Still()).tracker_from_head_many([0.0, 5.0])[1], T0)
