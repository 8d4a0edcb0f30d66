"""The robot drawn live from its URDF (robots/ models), placed in image mm."""

from __future__ import annotations

import io

import numpy as np
import viser
import yourdfpy
from viser.extras import ViserUrdf

from stimnav.app.scene import set_pose


class RobotView:
    def __init__(self, server: viser.ViserServer, robot, image_from_robot: np.ndarray) -> None:
        self.robot = robot
        self.root = server.scene.add_frame("/robot", show_axes=False)
        set_pose(self.root, image_from_robot)
        self.urdf = yourdfpy.URDF.load(io.StringIO(robot.urdf()), build_scene_graph=True, load_meshes=False)
        self.view = ViserUrdf(server, self.urdf, root_node_name="/robot")
        self._names = list(self.urdf.actuated_joint_names)

    def place(self, image_from_robot: np.ndarray) -> None:
        set_pose(self.root, image_from_robot)

    def show(self, q: np.ndarray) -> None:
        cfg = self.robot.urdf_configuration(np.asarray(q, float))
        self.view.update_cfg(np.array([cfg.get(n, 0.0) for n in self._names]))

    def remove(self) -> None:
        self.root.remove()  # takes every link node under /robot with it
