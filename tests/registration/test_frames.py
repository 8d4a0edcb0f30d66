"""Frame helpers and robot-to-tracker (AX = YB) calibration against a constructed truth."""

from __future__ import annotations

import numpy as np
import pytest

from stimnav.registration import frames
from stimnav.registration.errors import HandEyeError


def rnd(rng, scale=300.0):
    return frames.make_pose(frames.axis_angle(rng.normal(size=3), rng.uniform(0.1, 3.0)),
                       rng.normal(scale=scale, size=3))


def test_invert_compose_apply():
    rng = np.random.default_rng(0)
    a_from_b, b_from_c = rnd(rng), rnd(rng)
    assert np.allclose(frames.invert(a_from_b) @ a_from_b, np.eye(4), atol=1e-12)
    assert np.allclose(frames.invert(a_from_b), np.linalg.inv(a_from_b), atol=1e-12)
    a_from_c = frames.compose(a_from_b, b_from_c)
    p = rng.normal(size=(5, 3))
    assert np.allclose(frames.apply(a_from_c, p), frames.apply(a_from_b, frames.apply(b_from_c, p)))
    assert frames.is_rigid(a_from_c)
    assert not frames.is_rigid(np.diag([1.0, 1.0, -1.0, 1.0]))  # a reflection
    assert not frames.is_rigid(np.diag([2.0, 1.0, 1.0, 1.0]))  # a scale
    assert not frames.is_rigid(np.eye(3))


def test_rotation_and_translation_between():
    base = frames.make_pose(frames.axis_angle([0, 0, 1], 0.3), [1, 2, 3])
    for ang in (1e-7, 0.1, 1.0, np.pi - 1e-6):
        moved = base @ frames.make_pose(frames.axis_angle([1, 1, 0], ang), [3, 4, 0])
        assert frames.rotation_between(base, moved) == pytest.approx(ang, rel=1e-6)
    t2 = frames.make_pose(base[:3, :3], [4, 6, 3])
    assert frames.translation_between(base, t2) == pytest.approx(5.0)
    assert np.allclose(frames.displacement_at(base, t2, [[0, 0, 0], [9, 9, 9]]), 5.0)


@pytest.mark.parametrize("seed", range(5))
def test_hand_eye_recovers_truth_exactly(seed):
    rng = np.random.default_rng(seed)
    tracker_from_robot, flange_from_marker = rnd(rng, 1000), rnd(rng, 80)
    robot_from_flange = np.array([rnd(rng, 400) for _ in range(6)])
    tracker_from_marker = tracker_from_robot @ robot_from_flange @ flange_from_marker
    r = frames.calibrate_robot_tracker(robot_from_flange, tracker_from_marker)
    assert np.abs(r.tracker_from_robot - tracker_from_robot).max() < 1e-9
    assert np.abs(r.flange_from_marker - flange_from_marker).max() < 1e-9
    assert r.translation_rms_mm < 1e-9


def test_hand_eye_with_tracker_noise():
    rng = np.random.default_rng(9)
    tracker_from_robot, flange_from_marker = rnd(rng, 1000), rnd(rng, 80)
    robot_from_flange = np.array([rnd(rng, 400) for _ in range(20)])
    noisy = []
    for a in robot_from_flange:
        b = tracker_from_robot @ a @ flange_from_marker
        jitter = frames.make_pose(frames.axis_angle(rng.normal(size=3), np.radians(0.1)),
                             rng.normal(scale=0.25, size=3))
        noisy.append(b @ jitter)
    r = frames.calibrate_robot_tracker(robot_from_flange, np.array(noisy))
    # 20 poses with 0.25 mm / 0.1 deg tracker noise: the calibration is a few times better
    assert np.degrees(frames.rotation_between(r.tracker_from_robot, tracker_from_robot)) < 0.1
    assert frames.translation_between(r.tracker_from_robot, tracker_from_robot) < 0.5
    assert frames.translation_between(r.flange_from_marker, flange_from_marker) < 0.5
    # the residuals are the tracker noise itself (0.43 mm 3-D RMS, 0.1 deg)
    assert 0.2 < r.translation_rms_mm < 0.8 and 0.05 < r.rotation_rms_deg < 0.2


def test_hand_eye_rejects_degenerate_motion():
    rng = np.random.default_rng(1)
    y, x = rnd(rng), rnd(rng)
    one_axis = np.array([frames.make_pose(frames.axis_angle([0, 0, 1], k * 0.4), rng.normal(size=3) * 100)
                         for k in range(5)])
    with pytest.raises(HandEyeError, match="two distinct axes"):
        frames.calibrate_robot_tracker(one_axis, y @ one_axis @ x)
    a = np.array([rnd(rng) for _ in range(2)])
    with pytest.raises(HandEyeError, match="at least 3"):
        frames.calibrate_robot_tracker(a, y @ a @ x)
    a = np.array([rnd(rng) for _ in range(4)])
    with pytest.raises(HandEyeError, match="matching"):
        frames.calibrate_robot_tracker(a, (y @ a @ x)[:3])
    b = y @ a @ x
    b[1, 0, 0] = np.nan
    with pytest.raises(HandEyeError, match="NaN"):
        frames.calibrate_robot_tracker(a, b)
    b = y @ a @ x
    b[2, :3, :3] *= 1.1
    with pytest.raises(HandEyeError, match="not rigid"):
        frames.calibrate_robot_tracker(a, b)


def test_frame_set_composes_the_session_chain():
    rng = np.random.default_rng(3)
    image_from_head, tracker_from_head, tracker_from_robot, flange_from_tool = (rnd(rng) for _ in range(4))
    robot_from_flange = rnd(rng)
    fs = frames.FrameSet({"image_from_head": image_from_head, "tracker_from_head": tracker_from_head,
                          "tracker_from_robot": tracker_from_robot})
    fs.set("robot_from_flange", robot_from_flange)
    fs.set("flange_from_tool", flange_from_tool)
    expect = image_from_head @ frames.invert(tracker_from_head) @ tracker_from_robot
    assert np.allclose(fs.get("image_from_robot"), expect, atol=1e-9)
    tool_in_image = expect @ robot_from_flange @ flange_from_tool
    assert np.allclose(fs.get("image_from_tool"), tool_in_image, atol=1e-9)
    assert np.allclose(fs.get("tool_from_image"), frames.invert(tool_in_image), atol=1e-9)
    assert fs.frames == ["flange", "head", "image", "robot", "tool", "tracker"]


def test_frame_set_rejects_bad_names_and_gaps():
    fs = frames.FrameSet({"image_from_head": np.eye(4)})
    fs.set("tracker_from_robot", np.eye(4))
    with pytest.raises(ValueError, match="no chain"):
        fs.get("image_from_robot")
    with pytest.raises(ValueError, match="no transform involves frame 'pointer'"):
        fs.get("image_from_pointer")
    for bad in ("imageFromHead", "image_from_image", "image_to_head"):
        with pytest.raises(ValueError, match="a_from_b"):
            fs.set(bad, np.eye(4))
    with pytest.raises(ValueError, match="not a rigid"):
        fs.set("head_from_pointer", np.diag([1.0, 1.0, -1.0, 1.0]))
