"""Reachability against the robots.models.base face, with a small Cartesian toy robot."""

from __future__ import annotations

import math

import numpy as np
import pytest

from stimnav.planning.placement.coil import place_coils
from stimnav.planning.placement.reachability import check_reachability, robot_from_image
from stimnav.planning.placement.scalp import surface_of
from stimnav.planning.subject.model import load_subject
from stimnav.robots.models.base import IKResult, IKStatus, Joint, Robot
from stimnav.robots.models.zorn2012 import COLIN27_HEAD_CENTRE_MM, Zorn2012


def _rot(yaw, pitch, roll):
    cz, sz, cy, sy, cx, sx = math.cos(yaw), math.sin(yaw), math.cos(pitch), math.sin(pitch), math.cos(roll), math.sin(roll)
    Rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    Ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    Rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    return Rz @ Ry @ Rx


class CartesianToy(Robot):
    """x, y, z slides (+-100 mm) and a yaw-pitch-roll wrist (pitch +-80 deg). Nothing
    beyond 250 mm from the base can be reached at all; pitch near +-90 deg is singular."""

    name = "toy"
    title = "Cartesian toy"
    task = "pose"
    tool = "coil"
    joints = [
        Joint("x", "prismatic", -100, 100, 10),
        Joint("y", "prismatic", -100, 100, 10),
        Joint("z", "prismatic", -100, 100, 10),
        Joint("yaw", "revolute", -180, 180, 30),
        Joint("pitch", "revolute", -80, 80, 30),
        Joint("roll", "revolute", -180, 180, 30),
    ]

    @property
    def params(self):
        return {"travel_mm": 100.0}

    def urdf(self):
        return "<robot name='toy'/>"

    def fk(self, q):
        T = np.eye(4)
        T[:3, :3] = _rot(*q[3:])
        T[:3, 3] = q[:3]
        return T

    def fk_links(self, q):
        return {"tool": self.fk(q)}

    def jacobian(self, q):
        J = np.zeros((6, 6))
        eps = 1e-6
        T0 = self.fk(q)
        for i in range(6):
            dq = np.array(q, float)
            dq[i] += eps
            T1 = self.fk(dq)
            J[:3, i] = (T1[:3, 3] - T0[:3, 3]) / eps
            W = (T1[:3, :3] @ T0[:3, :3].T - np.eye(3)) / eps
            J[3:, i] = [W[2, 1], W[0, 2], W[1, 0]]
        return J

    def ik(self, robot_from_tool, near=None):
        p, R = robot_from_tool[:3, 3], robot_from_tool[:3, :3]
        if np.linalg.norm(p) > 250:
            return IKResult(IKStatus.OUT_OF_REACH, message=f"{np.linalg.norm(p):.0f} mm from the base (max 250)")
        pitch = math.asin(-np.clip(R[2, 0], -1, 1))
        if abs(math.cos(pitch)) < 1e-3:
            return IKResult(IKStatus.SINGULAR, message="wrist pitch at 90 deg (gimbal lock)")
        yaw = math.atan2(R[1, 0], R[0, 0])
        roll = math.atan2(R[2, 1], R[2, 2])
        q = np.r_[p, yaw, pitch, roll]
        if not self.within_limits(q):
            bad = [j.name for j, v, lo, hi in zip(self.joints, q, self.lower, self.upper) if not lo <= v <= hi]
            return IKResult(IKStatus.JOINT_LIMIT, message=f"joint {bad[0]} out of its limits")
        return IKResult(IKStatus.OK, q=q, solutions=[q])


class FocusToy(CartesianToy):
    name = "focus-toy"
    task = "focus_beam"
    tool = "transducer"

    def __init__(self, *a, **k):
        super().__init__(*a, **k)
        self.calls = []

    def ik_focus(self, focus_mm, direction, near=None):
        self.calls.append((np.array(focus_mm), np.array(direction)))
        return super().ik_focus(focus_mm, direction, near)


@pytest.fixture(scope="module")
def poses():
    s = load_subject("colin27")
    t = np.array([[-38.0, -20, 58], [-30, -5, 65], [0, 15, 70], [20, 5, 66]])
    return place_coils(surface_of(s.skin), t, [-45, 0, 10, 45]).image_from_tool


def _head_from_robot(z=-80.0):
    T = np.eye(4)
    T[:3, :3] = _rot(0.3, 0.0, 0.0)  # the robot base turned 17 deg about z
    T[:3, 3] = [0.0, 0.0, z]
    return T


def test_reachable_poses_solve_to_the_planned_pose(poses):
    robot = CartesianToy(head_from_robot=_head_from_robot(40.0))
    image_from_head = np.eye(4)
    image_from_head[:3, 3] = [2.0, -3.0, 1.0]
    reach = check_reachability(robot, poses, image_from_head)
    assert all(r.reachable and r.status == "ok" for r in reach)
    r_from_i = np.linalg.inv(robot.head_from_robot) @ np.linalg.inv(image_from_head)
    np.testing.assert_allclose(robot_from_image(robot, image_from_head), r_from_i)
    for r, T in zip(reach, poses):
        np.testing.assert_allclose(robot.fk(r.q), r_from_i @ T, atol=1e-9)
        assert r.min_singular_value > 0


def test_each_failure_says_why(poses):
    far = CartesianToy(head_from_robot=_head_from_robot(-400.0))
    assert all(r.status == "out_of_reach" and not r.reachable and "max 250" in r.message
               for r in check_reachability(far, poses))
    near_limit = CartesianToy(head_from_robot=_head_from_robot(-130.0))  # z beyond its 100 mm travel
    rs = check_reachability(near_limit, poses)
    assert all(r.status == "joint_limit" and "joint z" in r.message for r in rs)
    # a tool pose with its x axis along the robot's z: pitch -90, gimbal lock
    T = np.eye(4)
    T[:3, :3] = _rot(0.0, -math.pi / 2, 0.0)
    T[:3, 3] = [10.0, 0, 0]
    r = check_reachability(CartesianToy(), T[None])[0]
    assert r.status == "singular" and not r.reachable
    # a margin turns near-singular solutions into failures, with the figure in the message
    T[:3, :3] = _rot(0.0, math.radians(-75), 0.0)
    ok = check_reachability(CartesianToy(), T[None])[0]
    assert ok.reachable
    strict = check_reachability(CartesianToy(), T[None], min_singular_value=ok.min_singular_value + 1e-3)[0]
    assert strict.status == "singular" and "singularity" in strict.message


def test_focus_beam_robots_get_the_5dof_task(poses):
    robot = FocusToy(head_from_robot=_head_from_robot(40.0))
    reach = check_reachability(robot, poses)
    assert len(robot.calls) == len(poses)
    r_from_i = np.linalg.inv(robot.head_from_robot)
    for (focus, direction), T in zip(robot.calls, poses):
        np.testing.assert_allclose(focus, (r_from_i @ T)[:3, 3], atol=1e-9)
        np.testing.assert_allclose(direction, r_from_i[:3, :3] @ T[:3, 2], atol=1e-9)
    assert all(r.reachable for r in reach)


def test_non_finite_poses_rejected():
    T = np.eye(4)
    T[0, 3] = np.nan
    with pytest.raises(ValueError, match="finite"):
        check_reachability(CartesianToy(), T[None])


@pytest.mark.slow
def test_plan_gets_reachability_and_keeps_it_on_disk(tmp_path):
    from stimnav.planning.plan.schema import load_plan, save_plan
    from stimnav.planning.plan.planner import add_reachability, build_plan
    from stimnav.planning.targets.target import Target

    s = load_subject("colin27")
    plan = build_plan(s, [Target("a", [-38.0, -20, 58]), Target("b", [20.0, 5, 66])], "coil")
    robot = CartesianToy(head_from_robot=_head_from_robot(40.0))
    marked = add_reachability(plan, robot)
    assert plan.poses[0].reach is None  # the input plan is left alone
    assert all(p.reach.reachable and p.reach.robot == "toy" for p in marked.poses)
    far = add_reachability(plan, CartesianToy(head_from_robot=_head_from_robot(-400.0)))
    assert all(p.reach.status == "out_of_reach" and "max 250" in p.reach.message for p in far.poses)
    assert load_plan(save_plan(far, tmp_path / "p.json")) == far


@pytest.mark.slow
def test_zorn2012_robot_marks_poses_and_says_why():
    # The real TMS robot model (robots/zorn2012.py) at its default place, centred on the head.
    from stimnav.planning.plan.planner import build_plan
    from stimnav.planning.targets.target import Target

    s = load_subject("colin27")
    plan = build_plan(
        s,
        [Target("M1", [-38.0, -20, 58], angle_deg=-45), Target("t3", [20.0, 5, 66], angle_deg=45),
         Target("occ", [0.0, -95, 10])],
        "coil",
    )
    robot = Zorn2012()
    reach = check_reachability(robot, plan.pose_matrices())
    assert [r.status for r in reach[:2]] == ["ok", "ok"]
    r_from_i = robot_from_image(robot)
    for r, T in zip(reach[:2], plan.pose_matrices()[:2]):
        np.testing.assert_allclose(robot.fk(r.q), r_from_i @ T, atol=1e-6)
    # the occipital pole needs the J4 line far out of the coronal plane: J3 is held at 20 deg
    assert reach[2].status == "joint_limit" and "J3" in reach[2].message
    # the arm centre 120 mm above the head centre: the coil cannot get there along J4
    up = np.eye(4)
    up[:3, 3] = np.asarray(COLIN27_HEAD_CENTRE_MM) + [0.0, 0.0, 120.0]
    moved = check_reachability(Zorn2012(head_from_robot=up), plan.pose_matrices())
    assert not any(r.reachable for r in moved)
    assert any(r.status == "out_of_reach" and "stroke" in r.message for r in moved)


@pytest.mark.slow
def test_plan_cli_marks_reachability_with_a_real_robot(tmp_path):
    from tests.conftest import assert_one_line_error, run_cli

    csv = tmp_path / "t.csv"
    # Left M1 lies in the strip kim2016 was designed for; the frontal pole does not.
    csv.write_text("name,x,y,z\nM1,-37,-21,58\nFront,0,60,40\n")
    r = run_cli("plan", "--subject", "colin27", "--targets", csv, "--tool", "transducer", "--robot", "kim2016", "--json")
    assert r.returncode == 0, r.stderr
    reach = {p["target"]: p["reach"] for p in r.json()["poses"]}
    assert reach["M1"]["robot"] == "kim2016" and reach["M1"]["reachable"] is True
    assert reach["Front"]["reachable"] is False and reach["Front"]["status"] != "ok" and reach["Front"]["message"]
    assert_one_line_error(
        run_cli("plan", "--subject", "colin27", "--targets", csv, "--tool", "coil", "--robot", "nope"), "unknown robot"
    )
