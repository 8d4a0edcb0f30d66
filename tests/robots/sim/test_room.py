"""The room's head filter and pose means."""

import numpy as np
import pytest

from stimnav.robots.experiments import papers as X
from stimnav.robots.models.registry import get_robot
from stimnav.registration.frames import exp_so3, make_pose, rotation_angle
from stimnav.robots.control.context import mean_pose, nearest_rotation


@pytest.fixture(scope="module")
def ctx():
    r = get_robot("zorn2012")
    poses, skins = X.sphere_targets(1)
    return X.Scene(r, poses, skins).room().ctx


def test_head_filter_is_the_least_squares_line_and_follows_a_ramp(ctx):
    rng = np.random.default_rng(0)
    R0 = exp_so3([0.2, -0.1, 0.3])
    ts, Ts = [], []
    for k in range(3000):  # 50 s at 60 Hz, moving at 2 mm/s along x, with tracker-like noise
        t = k / 60 + 3e-4
        T = make_pose(R0 @ exp_so3(rng.normal(0, 0.003, 3)), np.array([100 + 2 * t, 5, 1200]) + rng.normal(0, 0.15, 3))
        ctx.add_head(t, T)
        ts.append(t)
        Ts.append(T)
    ctx.t = t + 0.02  # evaluated a latency after the last sample: the fit extrapolates
    fit = ctx.head_pose(0.5)
    # reference: numpy's least-squares line through the frames of the last 0.5 s
    sel = [i for i in range(len(ts)) if ts[i] >= ts[-1] - 0.5]
    tt = np.array(ts)[sel]
    P = np.array([Ts[i][:3, 3] for i in sel])
    line = np.array([np.polyval(np.polyfit(tt, P[:, a], 1), ctx.t) for a in range(3)])
    np.testing.assert_allclose(fit[:3, 3], line, atol=1e-8)
    np.testing.assert_allclose(fit[:3, :3], nearest_rotation(np.mean([Ts[i][:3, :3] for i in sel], axis=0)),
                               atol=1e-12)
    assert abs(fit[0, 3] - (100 + 2 * ctx.t)) < 0.3  # no lag behind the ramp
    assert np.degrees(rotation_angle(fit[:3, :3].T @ R0)) < 0.1
    # a longer window uses more frames (up to the buffer): a different, still unbiased fit
    longer = ctx.head_pose(0.9)
    assert not np.allclose(longer, fit) and abs(longer[0, 3] - (100 + 2 * ctx.t)) < 0.3


def test_mean_pose_and_nearest_rotation():
    R = exp_so3([0.3, -0.2, 0.5])
    rng = np.random.default_rng(1)
    Ts = [make_pose(R @ exp_so3(rng.normal(0, 0.005, 3)), [1.0, 2.0, 3.0] + rng.normal(0, 0.1, 3)) for _ in range(200)]
    M = mean_pose(Ts)
    Q = M[:3, :3]
    np.testing.assert_allclose(Q.T @ Q, np.eye(3), atol=1e-12)
    assert np.linalg.det(Q) == pytest.approx(1.0)
    U, _, Vt = np.linalg.svd(np.mean([T[:3, :3] for T in Ts], axis=0))
    assert rotation_angle(Q.T @ (U @ Vt)) < 1e-5  # the polar factor, to second order
    np.testing.assert_allclose(M[:3, 3], np.mean([T[:3, 3] for T in Ts], axis=0))
    np.testing.assert_allclose(nearest_rotation(R), R, atol=1e-12)


@pytest.mark.parametrize("name", ["zorn2012", "kim2016"])
def test_measured_tools_and_targets_equal_the_per_frame_ones(name):
    """The stacked version the compensation uses against the per-frame one, floor and worn."""
    from stimnav.robots.control.context import Frame

    r = get_robot(name)
    poses, skins = X.sphere_targets(1)
    ctx = X.Scene(r, poses, skins).room().ctx
    rng = np.random.default_rng(2)
    frames = [Frame(0.01 * k, make_pose(exp_so3(rng.normal(0, 0.2, 3)), rng.normal(0, 50, 3) + [0, 0, 1200]),
                    make_pose(exp_so3(rng.normal(0, 0.5, 3)), rng.normal(0, 80, 3) + [0, 0, 1100])) for k in range(7)]
    tools, targets = ctx.measured_tools_and_targets(frames, poses[0])
    for f, Tm, Tt in zip(frames, tools, targets):
        a, b = ctx.measured_tool_and_target(f, poses[0])
        np.testing.assert_allclose(Tm, a, atol=1e-9)
        np.testing.assert_allclose(Tt, b, atol=1e-9)


def test_prepared_head_poses_equal_the_motion_and_follow_a_new_component():
    from stimnav.robots.sim.head_motion import Jump, SeatedDrift

    r = get_robot("zorn2012")
    poses, skins = X.sphere_targets(1)
    room = X.Scene(r, poses, skins).room()
    room.head.components.append(SeatedDrift(1))
    seen = []
    room.observers.append(lambda rm: seen.append((rm.t, rm.true_tracker_from_head().copy())))
    room.run(None, duration_s=0.6)
    room.head.components.append(Jump(room.t + 0.1, 12.0, duration_s=0.05))  # no invalidate_head needed
    room.run(None, duration_s=0.6)
    assert len(seen) == 60
    for t, T in seen:
        np.testing.assert_allclose(T, room.head.tracker_from_head(t), atol=1e-9)
    assert np.linalg.norm(seen[-1][1][:3, 3] - seen[29][1][:3, 3]) > 11.0  # the jump is in the truth
