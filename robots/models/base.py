"""The one face every robot model shows: joints, forward/inverse kinematics, Jacobian, URDF.

Conventions (see DESIGN.md): lengths in mm everywhere; angles in radians inside the code and
in degrees at every boundary (CLI, files, UI), converted by `Robot.to_user` / `to_internal`.
Poses are 4x4 float64 `a_from_b`. `q` is always the vector of *actuated* joints, in the
order of `Robot.joints`, in internal units (rad for revolute, mm for prismatic).
"""

from __future__ import annotations

import copy
import math
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from enum import Enum
from typing import Literal, Mapping

import numpy as np
import pinocchio as pin

from stimnav.registration.frames import exp_so3


@dataclass(frozen=True)
class Joint:
    """An actuated joint. Limits and speed in user units: deg, deg/s or mm, mm/s."""

    name: str
    kind: Literal["revolute", "prismatic"]
    lower: float
    upper: float
    max_speed: float

    @property
    def unit(self) -> str:
        return "deg" if self.kind == "revolute" else "mm"

    @property
    def scale(self) -> float:
        """Internal units per user unit."""
        return math.pi / 180.0 if self.kind == "revolute" else 1.0


class IKStatus(str, Enum):
    OK = "ok"
    OUT_OF_REACH = "out_of_reach"  # no joint values put the tool there, limits or not
    JOINT_LIMIT = "joint_limit"  # solutions exist but every one breaks a joint limit
    SINGULAR = "singular"  # the pose sits on (or too near) a singularity
    NO_CONVERGENCE = "no_convergence"  # numeric IK did not converge from any seed


@dataclass
class IKResult:
    status: IKStatus
    q: np.ndarray | None = None  # the chosen solution (nearest the seed), internal units
    solutions: list[np.ndarray] = field(default_factory=list)  # all within limits
    message: str = ""

    @property
    def ok(self) -> bool:
        return self.status is IKStatus.OK


@dataclass(frozen=True)
class ServoGains:
    """Joint servo gains and plant, per joint (internal units) of the one servo model,
    `robots.sim.hardware.JointServos`: kp [1/s^2], kd [1/s], a_max [unit/s^2] (the drive's
    limit), v_max [unit/s]; `coulomb` [unit/s^2] the Coulomb friction as a deceleration and
    `accel_per_load` [unit/s^2 per N or N mm] how an external load accelerates the joint
    (1 / inertia); None: no friction, no load."""

    kp: np.ndarray
    kd: np.ndarray
    a_max: np.ndarray
    v_max: np.ndarray
    coulomb: np.ndarray | None = None
    accel_per_load: np.ndarray | None = None


class Robot(ABC):
    """A kinematic model. Subclasses set `name`, `joints`, `task`, `tool`, `params`, and the
    traits below where they differ from the defaults: everything that makes a robot special
    is read from it (the room, the controllers, the experiments and the app never ask for a
    robot by name), so adding a robot is its module plus one line in `registry._ENTRIES`."""

    name: str
    title: str  # e.g. "Kim & Lee 2016 wearable 5-DOF TUS robot"
    joints: list[Joint]
    # "pose": the tool's full 6-DOF pose is the task (TMS coil).
    # "focus_beam": focus point + beam direction, rotation about the beam free (5-DOF TUS).
    task: Literal["pose", "focus_beam"]
    tool: Literal["coil", "transducer"]

    # --- traits ---------------------------------------------------------------------------
    # "floor": stands in the room, calibrated to the tracker (tracker_from_robot);
    # "head": worn, strapped to the head and calibrated on the head marker (head_from_robot).
    mount: Literal["floor", "head"] = "floor"
    force_axis: int | None = None  # the force-controlled approach joint (index into q), if any
    held_joints: tuple[int, ...] = ()  # joints set by hand and held: the closed loop leaves them
    self_rotation_joint: int | None = None  # turns the tool about its axis: targets use its mid-range
    closed_loop_unavailable: str = ""  # why the tracker closed loop cannot run ("": it can)
    teleoperated: bool = False  # driven from a hand-controller (robots.teleop)
    # the fastest its joint interface takes commands (Hz); the papers do not give one: 500 Hz
    # is assumed, a common rate for a position-controlled joint interface
    command_rate_hz: float = 500.0
    # the sizes of `robots.sim.hardware.ErrorModel` for a built prototype of this robot
    # (fields not given keep the model's defaults)
    hardware_errors: Mapping[str, float] = {}
    # How its base is placed on a subject's head: the rule's name (the rules, which read the
    # subject, live in planning.placement.mounting) and what the rule needs from the session
    # besides the head: "coil_poses" (the planned coil poses), "entry_mm" (the selected
    # target's entry point). "" : no rule; the design `head_from_robot` is carried to the head.
    mount_rule: str = ""
    mount_needs: tuple[str, ...] = ()

    def __init__(self, head_from_robot: np.ndarray | None = None) -> None:
        self.head_from_robot = np.eye(4) if head_from_robot is None else np.asarray(head_from_robot, float)

    # --- description -------------------------------------------------------------------
    @property
    def dof(self) -> int:
        return len(self.joints)

    @property
    @abstractmethod
    def params(self) -> dict[str, float]:
        """Every geometric parameter by the paper's symbol, with its unit in the key
        (`alpha_deg`, `d1_mm`)."""

    @abstractmethod
    def urdf(self) -> str:
        """A URDF (string) whose actuated joints carry `joints`' names, for drawing."""

    def urdf_configuration(self, q: np.ndarray) -> dict[str, float]:
        """Joint values for every movable URDF joint (passive ones included) at `q`."""
        return {j.name: float(v) for j, v in zip(self.joints, q)}

    # --- kinematics (internal units) ----------------------------------------------------
    @abstractmethod
    def fk(self, q: np.ndarray) -> np.ndarray:
        """robot_from_tool (4x4) for actuated joints q."""

    @abstractmethod
    def fk_links(self, q: np.ndarray) -> dict[str, np.ndarray]:
        """robot_from_link for every named link (for drawing and checks)."""

    @abstractmethod
    def jacobian(self, q: np.ndarray) -> np.ndarray:
        """6xN: rows (v_x, v_y, v_z [mm/unit], w_x, w_y, w_z [rad/unit]) of the tool
        frame's origin, expressed in the robot base frame."""

    def fk_jacobian(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(`fk(q)`, `jacobian(q)`); models override it with one kinematics pass for both
        (a per-cycle controller needs the two at the same q)."""
        return self.fk(q), self.jacobian(q)

    @abstractmethod
    def ik(self, robot_from_tool: np.ndarray, near: np.ndarray | None = None) -> IKResult:
        """Joints putting the tool at `robot_from_tool`. For `focus_beam` robots only the
        origin and the z axis of the pose are the task."""

    def ik_focus(self, focus_mm: np.ndarray, direction: np.ndarray, near: np.ndarray | None = None) -> IKResult:
        """5-DOF task: tool origin at `focus_mm`, tool z along `direction` (robot frame)."""
        return self.ik(pose_from_point_axis(focus_mm, direction), near)

    # --- limits and units ---------------------------------------------------------------
    @property
    def lower(self) -> np.ndarray:
        return np.array([j.lower * j.scale for j in self.joints])

    @property
    def upper(self) -> np.ndarray:
        return np.array([j.upper * j.scale for j in self.joints])

    @property
    def max_speed(self) -> np.ndarray:
        return np.array([j.max_speed * j.scale for j in self.joints])

    def within_limits(self, q: np.ndarray, tol: float = 1e-9) -> bool:
        q = np.asarray(q, float)
        return bool(np.all(q >= self.lower - tol) and np.all(q <= self.upper + tol))

    def to_internal(self, q_user) -> np.ndarray:
        q_user = np.asarray(q_user, float)
        if q_user.shape != (self.dof,):
            raise ValueError(
                f"{self.name} has {self.dof} joints ({', '.join(j.name for j in self.joints)}); "
                f"got {q_user.size} values"
            )
        if not np.all(np.isfinite(q_user)):
            raise ValueError("joint values must be finite numbers (got NaN or inf)")
        return q_user * np.array([j.scale for j in self.joints])

    def to_user(self, q: np.ndarray) -> np.ndarray:
        return np.asarray(q, float) / np.array([j.scale for j in self.joints])

    def home(self) -> np.ndarray:
        """A safe joint configuration inside the limits (internal units)."""
        return 0.5 * (self.lower + self.upper)

    # --- hooks for the simulated hardware and the runs -------------------------------------
    def servo_gains(self) -> ServoGains | None:
        """The servos this robot was built with, or None: the simulated hardware's default loop."""
        return None

    def perturbed(self, rng: np.random.Generator, link_angle_deg: float, link_length_mm: float) -> "Robot":
        """A robot of this kind whose geometry carries seeded errors (per-parameter sd), the
        'true' robot of the simulated hardware. By default every joint placement of the
        Pinocchio model (parent-to-joint) is off by a small rotation and shift: arcs not
        exactly 90 deg, axes that do not exactly meet, lengths off. Models whose geometry is
        not an open chain (a closed SPM) override it to perturb their parameters."""
        return perturb_placements(copy.deepcopy(self), rng, link_angle_deg, link_length_mm)

    def prepare_for(self, robot_from_targets: list[np.ndarray]) -> None:
        """Before a set of targets is visited: set what is set by hand for them (nothing by
        default; Zorn's J3)."""

    def aim_at_plan(self, image_from_tools: list[np.ndarray], contacts: list[tuple[np.ndarray, np.ndarray]]
                    ) -> list[np.ndarray]:
        """The tool poses to send for a plan's poses (image frame) and their skin contacts
        (point, inward beam), with the robot placed for them: the plan's poses by default."""
        return image_from_tools


def perturb_placements(robot: Robot, rng: np.random.Generator, link_angle_deg: float,
                       link_length_mm: float) -> Robot:
    """Every joint placement of `robot`'s Pinocchio model (in place) composed with a seeded
    rigid error: rotation vector N(0, link_angle_deg) per axis, shift N(0, link_length_mm)."""
    m = getattr(robot, "model", None)
    if m is None:
        m = getattr(robot, "_model", None)
    if m is None:
        raise ValueError(f"robot {robot.name!r} exposes no Pinocchio model to perturb: override Robot.perturbed")
    for i in range(1, m.njoints):
        R = exp_so3(rng.normal(0.0, math.radians(link_angle_deg), 3))
        p = rng.normal(0.0, link_length_mm, 3)
        m.jointPlacements[i] = m.jointPlacements[i] * pin.SE3(R, p)
    return robot


def pose_from_point_axis(origin: np.ndarray, z_axis: np.ndarray) -> np.ndarray:
    """A 4x4 with the given origin and z axis; x, y completed deterministically."""
    z = np.asarray(z_axis, float)
    n = np.linalg.norm(z)
    if not np.isfinite(n) or n < 1e-12:
        raise ValueError("beam direction must be a non-zero finite vector")
    z = z / n
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, z, np.asarray(origin, float)
    return T
