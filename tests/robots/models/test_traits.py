"""Adding a robot is one module plus one registry line: a robot defined only here (a 6-DOF
gantry: three prismatic axes, then a Z-Y-X wrist) is registered and run through FK/IK, the
simulated room in open and closed loop, and the CLI code paths that take a robot name."""

from __future__ import annotations

import json
import math

import numpy as np
import pinocchio as pin
import pytest

from stimnav.registration.frames import make_pose, rx, ry, rz
from stimnav.robots.control import controllers as C
from stimnav.robots.experiments import papers as X
from stimnav.robots.models import registry
from stimnav.robots.models.base import IKResult, IKStatus, Joint, Robot
from stimnav.robots.sim.hardware import ErrorModel, SimulatedRobot, default_errors

NAME = "gantry6test"
STROKE_MM = 200.0
CENTRE_MM = np.array([0.0, -18.0, 18.0])  # the gantry's home sits at Colin27's head centre


def _urdf() -> str:
    links = ["base", "carriage_x", "carriage_y", "carriage_z", "wrist_z", "wrist_y", "tool"]
    joints = [("px", "prismatic", "1 0 0"), ("py", "prismatic", "0 1 0"), ("pz", "prismatic", "0 0 1"),
              ("rz", "revolute", "0 0 1"), ("ry", "revolute", "0 1 0"), ("rx", "revolute", "1 0 0")]
    body = "".join(f'<link name="{n}"/>' for n in links)
    for (name, kind, axis), parent, child in zip(joints, links, links[1:]):
        body += (f'<joint name="{name}" type="{kind}"><parent link="{parent}"/><child link="{child}"/>'
                 f'<origin xyz="0 0 0" rpy="0 0 0"/><axis xyz="{axis}"/>'
                 f'<limit lower="-1000" upper="1000" effort="1" velocity="1"/></joint>')
    return f'<?xml version="1.0"?><robot name="{NAME}">{body}</robot>'


class Gantry(Robot):
    """p = (x, y, z), R = Rz(a) Ry(b) Rx(c); the tool frame at the wrist centre."""

    name = NAME
    title = "test gantry (XYZ + ZYX wrist)"
    task = "pose"
    tool = "coil"
    hardware_errors = {"link_angle_deg": 0.3, "link_length_mm": 0.5, "base_mm": 2.0, "base_deg": 1.0}

    def __init__(self, head_from_robot=None) -> None:
        super().__init__(make_pose(p=CENTRE_MM) if head_from_robot is None else head_from_robot)
        s = STROKE_MM
        self.joints = [Joint("px", "prismatic", -s, s, 40.0), Joint("py", "prismatic", -s, s, 40.0),
                       Joint("pz", "prismatic", -s, s, 40.0), Joint("rz", "revolute", -180.0, 180.0, 40.0),
                       Joint("ry", "revolute", -80.0, 80.0, 40.0), Joint("rx", "revolute", -180.0, 180.0, 40.0)]
        self._urdf = _urdf()
        self.model = pin.buildModelFromXML(self._urdf)
        self.data = self.model.createData()
        self._tool = self.model.getFrameId("tool")

    @property
    def params(self):
        return {"stroke_mm": STROKE_MM}

    def urdf(self) -> str:
        return self._urdf

    def fk(self, q):
        pin.framesForwardKinematics(self.model, self.data, np.asarray(q, float))
        return self.data.oMf[self._tool].homogeneous.copy()

    def fk_links(self, q):
        pin.framesForwardKinematics(self.model, self.data, np.asarray(q, float))
        return {f.name: self.data.oMf[i].homogeneous.copy() for i, f in enumerate(self.model.frames)
                if f.type == pin.FrameType.BODY}

    def jacobian(self, q):
        q = np.asarray(q, float)
        pin.computeJointJacobians(self.model, self.data, q)
        pin.updateFramePlacements(self.model, self.data)
        return pin.getFrameJacobian(self.model, self.data, self._tool, pin.LOCAL_WORLD_ALIGNED)

    def ik(self, robot_from_tool, near=None) -> IKResult:
        T = np.asarray(robot_from_tool, float)
        R = T[:3, :3]
        if abs(R[2, 0]) > 1.0 - 1e-9:
            return IKResult(IKStatus.SINGULAR, message="the wrist's Y axis is at +-90 deg")
        b = math.asin(-R[2, 0])
        a = math.atan2(R[1, 0], R[0, 0])
        c = math.atan2(R[2, 1], R[2, 2])
        q = np.array([*T[:3, 3], a, b, c])
        if not self.within_limits(q):
            return IKResult(IKStatus.JOINT_LIMIT, message="outside the gantry's stroke or the wrist's range")
        return IKResult(IKStatus.OK, q, [q])


@pytest.fixture
def gantry():
    registry.register(NAME, Gantry)  # the one line a new robot adds (here at run time)
    try:
        yield registry.get_robot(NAME)
    finally:
        registry._ENTRIES.pop(NAME)


def _targets(robot: Robot) -> list[np.ndarray]:
    """Coil poses (image frame) 100 mm above the head centre, tilted, z toward the head."""
    down = rx(math.pi)
    out = []
    for k, (dx, tilt) in enumerate([(-30.0, 10.0), (0.0, -15.0), (25.0, 20.0)]):
        R = down @ ry(math.radians(tilt)) @ rz(0.3 * k)
        out.append(robot.head_from_robot @ make_pose(R, [dx, 10.0 * k, 100.0]))
    return out


def test_registered_by_one_line(gantry):
    assert NAME in registry.list_robots() and registry.ROBOTS[NAME] is Gantry
    with pytest.raises(ValueError, match="already registered"):
        registry.register(NAME, Gantry)
    assert registry.robot_for_tool("coil") == "zorn2012"  # the first registered coil robot stays the default


def test_fk_ik_and_jacobian(gantry):
    rng = np.random.default_rng(3)
    for _ in range(20):
        q = gantry.lower + rng.uniform(0.05, 0.95, gantry.dof) * (gantry.upper - gantry.lower)
        T = gantry.fk(q)
        # ground truth by construction: translation, then Rz Ry Rx
        np.testing.assert_allclose(T, make_pose(rz(q[3]) @ ry(q[4]) @ rx(q[5]), q[:3]), atol=1e-9)
        res = gantry.ik(T)
        assert res.ok
        np.testing.assert_allclose(gantry.fk(res.q), T, atol=1e-9)
        h = 1e-6
        J = gantry.jacobian(q)
        for i in range(gantry.dof):
            dq = np.zeros(gantry.dof)
            dq[i] = h
            T1 = gantry.fk(q + dq)
            np.testing.assert_allclose(J[:3, i], (T1[:3, 3] - T[:3, 3]) / h, atol=1e-4)
            W = (T1[:3, :3] @ T[:3, :3].T - np.eye(3)) / h
            np.testing.assert_allclose(J[3:, i], [W[2, 1], W[0, 2], W[1, 0]], atol=1e-4)


def test_the_hardware_reads_the_traits(gantry):
    assert default_errors(gantry).base_mm == 2.0 and default_errors(NAME).link_length_mm == 0.5
    hw = SimulatedRobot(gantry, seed=1)
    assert hw.errors == default_errors(gantry)
    q = gantry.home()
    # the true robot: the Pinocchio joint placements perturbed (Robot.perturbed's default)
    off = np.linalg.norm(hw.true.fk(q)[:3, 3] - gantry.fk(q)[:3, 3])
    assert 0.05 < off < 10.0
    perfect = SimulatedRobot(gantry, ErrorModel().scaled(0.0), seed=1)
    np.testing.assert_allclose(perfect.true.fk(q), gantry.fk(q), atol=1e-9)
    space = C.task_space(gantry, contact=True)  # no force axis: contact changes nothing
    assert space.kind == "pose" and space.columns == tuple(range(6))


@pytest.mark.slow
def test_open_and_closed_loop_in_the_room(gantry):
    scene = X.Scene(gantry, _targets(gantry), None, seed=2)
    errs = {}
    for strategy in ("open-loop", "closed-loop"):
        rows, room = X.run_targets(scene, strategy)
        assert all(r["ok"] for r in rows), rows
        errs[strategy] = np.mean([r["position_error_mm"] for r in rows])
        assert room.mount == "floor"
    assert errs["open-loop"] > 0.5  # the hardware's errors show open loop
    assert errs["closed-loop"] < 0.3 < errs["open-loop"]


def test_cli_paths_that_take_a_robot_name(gantry, tmp_path, capsys):
    from stimnav.app.cli import main
    from stimnav.app.server import resolve_robot_tool

    assert resolve_robot_tool(NAME, None) == (NAME, "coil")
    assert main(["robot", "fk", NAME, "--joints", "10,0,-20,30,0,0", "--json"]) == 0
    fk = json.loads(capsys.readouterr().out)
    assert np.allclose(np.array(fk["robot_from_tool"])[:3, 3], [10.0, 0.0, -20.0])
    t = tmp_path / "targets.csv"
    t.write_text("name,x,y,z,angle_deg\nM1,-38,-20,58,-45\n")
    plan = tmp_path / "plan.json"
    assert main(["plan", "--subject", "colin27", "--targets", str(t), "--tool", "coil", "--robot", NAME,
                 "--out", str(plan)]) == 0
    capsys.readouterr()
    assert main(["simulate", "--robot", NAME, "--plan", str(plan), "--strategy", "closed-loop", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    s = out["summary"]["closed-loop"]
    assert out["robot"] == NAME and s["failed"] == 0 and s["position_error_mm"]["mean"] < 0.5
