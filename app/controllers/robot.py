"""The robot as the app shows and commands it: the chosen model (robots.models.registry), where it
stands in the image (its mounting on the head through the registration), its posture for
each planned pose (IK), drawn live from its URDF."""

from __future__ import annotations

import threading

import numpy as np

from stimnav.app.robot_view import RobotView
from stimnav.robots.models.registry import ROBOTS, get_robot, list_robots


class RobotController:
    def __init__(self, app) -> None:
        self.app = app
        self.lock = threading.RLock()
        self.view: RobotView | None = None
        self.q: np.ndarray | None = None  # what is drawn (internal units)
        self.status = "idle"
        self.last_stop: str | None = None
        self._model = None
        self._mount_key = None

    @property
    def name(self) -> str:
        return self.app.robot_name

    def choices(self) -> tuple[str, ...]:
        """The robots that carry this session's tool."""
        return tuple(n for n in list_robots() if ROBOTS[n].tool == self.app.tool) or (self.name,)

    @property
    def model(self):
        """The nominal kinematic model of the chosen robot, placed for this head."""
        key = self.app.subjects.mount_key(self.name)
        if self._model is None or self._mount_key != key:
            robot = self._model if self._model is not None else get_robot(self.name)
            # The mounting is fitted to this subject's head in its image frame
            # (planning.placement.mounting); in the simulated room the robot stands there relative to
            # the real head, so its mounting on the head marker is head_from_image (truth) @ that.
            robot.head_from_robot = self.app.subjects.image_from_robot(self.name)
            if self.app.room is not None:
                robot.head_from_robot = np.linalg.inv(self.app.room.image_from_head_true) @ robot.head_from_robot
            self._model, self._mount_key = robot, key
        return self._model

    def choose(self, name: str) -> None:
        """Switch to another robot for the same tool; the plan's reachability is redone."""
        app = self.app
        if name == self.name:
            return
        if name not in ROBOTS:
            raise ValueError(f"unknown robot {name!r}")
        if ROBOTS[name].tool != app.tool:
            raise ValueError(f"{name} carries a {ROBOTS[name].tool}, this session a {app.tool}; restart with --tool {ROBOTS[name].tool}")
        app.stop_robot(reason=f"robot changed to {name}")
        self.forget()
        app.robot_name = name
        self._model = None
        with app.session.lock:
            app.session.state.robot = name
            app.session.update("robot_chosen", robot=name)
        self.draw()
        if app.session.state.plan is not None and app.session.state.targets:
            app.plan.rebuild()
        app.refresh("robot")

    def image_from_robot(self) -> np.ndarray:
        """Where the software believes the robot base is in the image: the registration
        (image_from_head) times the robot's mounting on the head marker. Before registration
        the design placement (in the built-in head's image frame) is drawn."""
        r = self.model
        m = self.app.registration.image_from_head()
        if m is None:
            m = self.app.room.image_from_head_true if self.app.room is not None else np.eye(4)
        return m @ r.head_from_robot

    def robot_from_image(self) -> np.ndarray:
        return np.linalg.inv(self.image_from_robot())

    def draw(self, q: np.ndarray | None = None) -> None:
        r = self.model
        with self.lock:
            if self.view is None:
                self.view = RobotView(self.app.server, r, self.image_from_robot())
            else:
                self.view.place(self.image_from_robot())
            self.q = np.asarray(r.home() if q is None else q, float)
            self.view.show(self.q)

    def ik_for(self, image_from_tool: np.ndarray, near: np.ndarray | None = None):
        r = self.model
        T = self.robot_from_image() @ np.asarray(image_from_tool, float)
        if r.task == "focus_beam":
            return r.ik_focus(T[:3, 3], T[:3, 2], near)
        return r.ik(T, near)

    def preview(self, target: str) -> str:
        """Draw the robot in its IK posture for the target's planned pose; return a status."""
        pose = self.app.plan.pose_for(target)
        if pose is None:
            raise ValueError(f"no planned pose for {target!r}: press 'Plan tool poses' first")
        res = self.ik_for(np.asarray(pose.image_from_tool), self.q)
        if not res.ok:
            return f"{self.model.name} cannot reach {target}: {res.status.value.replace('_', ' ')} — {res.message}"
        self.draw(res.q)
        qu = self.model.to_user(res.q)
        joints = ", ".join(f"{j.name} {v:.1f} {j.unit}" for j, v in zip(self.model.joints, qu))
        return f"{target}: {joints}"

    def show_live(self, q: np.ndarray, image_from_robot: np.ndarray) -> None:
        """The robot as its encoders report it, where the navigation places its base."""
        with self.lock:
            if self.view is None:
                self.view = RobotView(self.app.server, self.model, image_from_robot)
            else:
                self.view.place(image_from_robot)
            self.q = np.asarray(q, float)
            self.view.show(self.q)

    def stop(self, reason: str) -> bool:
        """Stop any motion now (the supervisor holds the joints); True if something moved."""
        moving = self.app.run.stop(reason)
        with self.lock:
            if self.app.run.room is not None:
                self.last_stop = reason
        return moving

    def status_text(self) -> str:
        st = self.app.run.state()
        if st is None:
            return "robot idle (simulated room not started)"
        if st["state"] == "stopped":
            why = self.last_stop or st["stop_reason"]
            return f"robot **STOPPED** ({st['stop_reason']}): {why}"
        if st["busy"]:
            return f"robot {st['state']}: {st['move']} to {st['target']}"
        return f"robot {st['state']}"

    def reset_model(self) -> None:
        """Drop the placed model (a new subject or mount): the next `model` places it again."""
        self._model = None
        self._mount_key = None

    def forget(self) -> None:
        with self.lock:
            if self.view is not None:
                self.view.remove()
                self.view = None
