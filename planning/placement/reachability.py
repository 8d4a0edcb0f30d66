"""Can this robot, where it stands relative to the head, reach each planned pose?

Poses are planned in the image frame. With the registration `image_from_head` and the
robot's mounting `robot.head_from_robot`:

    robot_from_tool = inv(head_from_robot) @ inv(image_from_head) @ image_from_tool

Each pose goes to the robot's own IK (`robots.models.base.Robot.ik`, or `ik_focus` for 5-DOF
focus + beam robots), which says why it fails (out of reach, joint limit, singular, no
convergence). A solution that exists but sits close to a singularity is reported as
`singular` too when the smallest singular value of the 6xN Jacobian there falls below
`min_singular_value` (mm or rad per joint unit; rows mix units, so choose it per robot).
Consecutive poses are seeded with the previous solution so a path stays on one branch.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stimnav.robots.models.base import IKResult, IKStatus, Robot


@dataclass
class Reach:
    reachable: bool
    status: str  # an IKStatus value
    message: str
    q: np.ndarray | None = None  # joints (internal units) when reachable
    min_singular_value: float | None = None


def robot_from_image(robot: Robot, image_from_head: np.ndarray | None = None) -> np.ndarray:
    image_from_head = np.eye(4) if image_from_head is None else np.asarray(image_from_head, float)
    return np.linalg.inv(np.asarray(robot.head_from_robot, float)) @ np.linalg.inv(image_from_head)


def check_reachability(
    robot: Robot,
    image_from_tool: np.ndarray,
    image_from_head: np.ndarray | None = None,
    *,
    min_singular_value: float = 0.0,
    chain: bool = True,
) -> list[Reach]:
    """One `Reach` per pose in `image_from_tool` (N, 4, 4)."""
    poses = np.reshape(np.asarray(image_from_tool, float), (-1, 4, 4))
    if not np.all(np.isfinite(poses)):
        raise ValueError("poses must be finite 4x4 matrices (got NaN or inf)")
    r_from_i = robot_from_image(robot, image_from_head)
    out: list[Reach] = []
    near = None
    for T in poses:
        rT = r_from_i @ T
        try:
            if robot.task == "focus_beam":
                res: IKResult = robot.ik_focus(rT[:3, 3], rT[:3, 2], near)
            else:
                res = robot.ik(rT, near)
        except ValueError as e:  # the model refuses the pose outright
            out.append(Reach(False, IKStatus.OUT_OF_REACH.value, str(e)))
            continue
        if not res.ok or res.q is None:
            msg = res.message or _DEFAULT_MESSAGE[res.status]
            out.append(Reach(False, res.status.value, msg))
            continue
        sigma = float(np.linalg.svd(robot.jacobian(res.q), compute_uv=False).min())
        if sigma < min_singular_value:
            out.append(
                Reach(
                    False,
                    IKStatus.SINGULAR.value,
                    f"within {sigma:.3g} of a singularity (margin {min_singular_value:.3g})",
                    res.q,
                    sigma,
                )
            )
            continue
        out.append(Reach(True, IKStatus.OK.value, res.message or "reachable", res.q, sigma))
        if chain:
            near = res.q
    return out


_DEFAULT_MESSAGE = {
    IKStatus.OK: "reachable",
    IKStatus.OUT_OF_REACH: "outside the robot's workspace",
    IKStatus.JOINT_LIMIT: "every solution breaks a joint limit",
    IKStatus.SINGULAR: "at a singularity",
    IKStatus.NO_CONVERGENCE: "inverse kinematics did not converge",
}


__all__ = ["Reach", "check_reachability", "robot_from_image"]
