"""Robots fitted to a subject's head (planning.placement.mounting): the built-in mount reproduced on
Colin 27, the mount following a known rigid motion of the head, zorn2012's J4 at mid-stroke."""

from __future__ import annotations

import math

import numpy as np
import pytest

from stimnav.planning.subject.meshio import save_mesh
from stimnav.planning.placement.mounting import mount_for, subject_from_builtin
from stimnav.planning.subject.model import SubjectManifest, load_subject, write_manifest
from stimnav.robots.models.registry import get_robot

COLIN_TARGETS = {  # left motor hand knob, left DLPFC, vertex-near SMA (image mm on Colin 27)
    "M1": (-37.0, -21.0, 58.0),
    "DLPFC": (-42.0, 36.0, 30.0),
    "SMA": (-4.0, -8.0, 62.0),
}


def _rot(axis, deg):
    from stimnav.registration.frames import exp_so3

    a = np.asarray(axis, float)
    return exp_so3(a / np.linalg.norm(a) * math.radians(deg))


@pytest.fixture(scope="module")
def colin():
    return load_subject("colin27")


@pytest.fixture(scope="module")
def moved(colin, tmp_path_factory):
    """Colin 27 moved by a known rigid transform: skin, cortex and landmarks (no volume)."""
    T = np.eye(4)
    T[:3, :3] = _rot([0.2, -0.4, 1.0], 23.0)
    T[:3, 3] = [31.0, -12.0, 47.0]
    out = tmp_path_factory.mktemp("moved_colin")
    files = {}
    for role in ("skin", "cortex"):
        m = colin.mesh(role).copy()
        m.apply_transform(T)
        save_mesh(m, out / f"{role}.ply")
        files[role] = f"{role}.ply"
    lm = {k: [float(x) for x in T[:3, :3] @ v + T[:3, 3]] for k, v in colin.landmarks.items()}
    write_manifest(out, SubjectManifest(name="moved", meshes=files, landmarks=lm))
    return load_subject(out), T


def _coil_poses(subject, targets_mm):
    from stimnav.planning.plan.planner import build_plan
    from stimnav.planning.targets.target import Target

    plan = build_plan(subject, [Target(k, np.asarray(p, float)) for k, p in targets_mm.items()], "coil")
    return np.array([p.image_from_tool for p in plan.poses], float)


def test_colin_reproduces_the_built_in_mounts(colin):
    for name, tol_mm in (("kim2016", 0.01), ("zorn2012", 0.01), ("najafi2009", 1.5)):
        m = mount_for(name, colin)
        design = get_robot(name).head_from_robot
        assert np.linalg.norm(m.image_from_robot[:3, 3] - design[:3, 3]) < tol_mm, (name, m.rule)
        assert np.abs(m.image_from_robot[:3, :3] - design[:3, :3]).max() < 1e-6, name


def test_the_mount_follows_a_moved_head(colin, moved):
    subject, T = moved
    A = subject_from_builtin(subject, colin)
    assert np.abs(A - T).max() < 1e-6
    for name in ("kim2016", "zorn2012", "najafi2009"):
        want = T @ mount_for(name, colin).image_from_robot
        got = mount_for(name, subject, builtin=colin).image_from_robot
        # kim2016's P0 is found again on the moved cortex (design points re-picked there)
        assert np.linalg.norm(got[:3, 3] - want[:3, 3]) < 1.0, name
        assert np.abs(got[:3, :3] - want[:3, :3]).max() < 1e-6, name


def test_zorn_j4_mid_stroke_for_the_planned_targets(colin, moved):
    subject, T = moved
    moved_targets = {k: T[:3, :3] @ np.asarray(p) + T[:3, 3] for k, p in COLIN_TARGETS.items()}
    for subj, targets in ((colin, COLIN_TARGETS), (subject, moved_targets)):
        poses = _coil_poses(subj, targets)
        m = mount_for("zorn2012", subj, image_from_tool=poses, builtin=colin)
        robot = get_robot("zorn2012")
        robot.head_from_robot = m.image_from_robot
        j4 = []
        for P in poses:
            res = robot.ik(np.linalg.inv(m.image_from_robot) @ P)
            assert res.ok, res.message
            j4.append(robot.to_user(res.q)[3])
        j4 = np.array(j4)
        # IK's J4 agrees with the mount's own figure, within the middle 40 % of the 80 mm stroke
        assert np.allclose(j4, m.j4_mm, atol=1e-6)
        assert np.all(np.abs(j4 - 40.0) < 16.0), j4
        assert abs(j4.mean() - 40.0) < 6.0, j4


def test_najafi_remote_centre_on_the_entry(colin):
    entry = np.array([-45.0, -20.0, 80.0])
    m = mount_for("najafi2009", colin, entry_mm=entry)
    assert np.allclose(m.image_from_robot[:3, 3], entry)


def test_unknown_robot_is_refused(colin):
    with pytest.raises(ValueError, match="no mounting rule"):
        mount_for("abc", colin)


# --- a plan's mount: the one path of the app and of headless runs (issue 29) ----------------
def _plan(subject, targets_mm, tool="coil", entries=None):
    from stimnav.planning.plan.planner import build_plan
    from stimnav.planning.targets.target import Target

    ts = [Target(name=k, point_mm=np.asarray(p, float), tool=tool,
                 entry_mm=None if entries is None or k not in entries else np.asarray(entries[k], float))
          for k, p in targets_mm.items()]
    return build_plan(subject, ts, tool)


def test_a_plans_mount_takes_its_poses_its_entry_and_its_subject(colin, moved):
    from stimnav.planning.placement.mounting import mount_for_plan, plan_inputs

    subject, T = moved
    on_moved = {k: T[:3, :3] @ np.asarray(p, float) + T[:3, 3] for k, p in COLIN_TARGETS.items()}
    plan = _plan(subject, on_moved)
    poses = np.array([p.image_from_tool for p in plan.poses], float)
    # zorn2012's rule takes every coil pose of the plan: the same mount as given them by hand
    want = mount_for("zorn2012", subject, image_from_tool=poses, builtin=colin)
    got = mount_for_plan("zorn2012", plan, subject, builtin=colin)
    assert np.allclose(got.image_from_robot, want.image_from_robot) and got.j4_mm == pytest.approx([40.0] * 3, abs=3.0)  # mid-stroke, least squares over three
    # and differs from the mount without them (the built-in head centre carried over)
    assert np.linalg.norm(got.image_from_robot[:3, 3] - mount_for("zorn2012", subject, builtin=colin).image_from_robot[:3, 3]) > 5
    # najafi2009's takes the first target's entry (a planned coil target has its contact instead)
    inputs = plan_inputs("najafi2009", plan)
    assert set(inputs) == {"entry_mm"} and np.allclose(inputs["entry_mm"], plan.poses[0].contact_mm)
    entry = np.array(plan.poses[1].contact_mm) + 1.0
    with_entry = _plan(subject, on_moved, entries={"M1": entry})
    assert np.allclose(plan_inputs("najafi2009", with_entry)["entry_mm"], entry)
    assert np.allclose(plan_inputs("najafi2009", with_entry, target="SMA")["entry_mm"], with_entry.poses[2].contact_mm)
    # kim2016's rule reads the head only
    assert plan_inputs("kim2016", plan) == {}


def test_a_plans_subject_is_read_from_the_plan(colin, moved):
    from stimnav.planning.placement.mounting import mount_for_plan, plan_subject

    subject, _ = moved
    plan = _plan(subject, {"M1": subject.cortex.vertices[0]})
    assert plan.subject.folder is not None and plan_subject(plan).folder == subject.folder
    a = mount_for_plan("zorn2012", plan, builtin=colin).image_from_robot
    assert np.allclose(a, mount_for_plan("zorn2012", plan, subject, builtin=colin).image_from_robot)
    gone = plan.model_copy(update={"subject": plan.subject.model_copy(update={"folder": str(subject.folder) + "-gone"})})
    with pytest.raises(ValueError, match="cannot be loaded"):
        mount_for_plan("zorn2012", gone)
