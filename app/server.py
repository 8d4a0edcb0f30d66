"""The stimnav web app: one viser server, one shared session, a GUI per browser.

The scene (surfaces, MRI planes, targets, tool) lives in `server.scene` and is the same for
every browser. The GUI is built per client (`client.gui`, `app.ui.ClientUI`) so that each
browser shows its own control state (only the browser holding control may move the robot)
while showing the same session; when the session changes, every client's panels are
refreshed (`refresh(topics)`).

`StimnavApp` holds the shared state (subject, meshes, MRI sampler, session, scenes) and the
controllers the panels talk to, one job each: `view` (MRI planes, surfaces), `targets`,
`plan`, `registration` (with `pointer`), `robot` (model, drawing), `run` (the simulated
room's moves), `control` (who may move the robot), `calibration` (the pointer's pivot),
`teleop` (the najafi2009 hand-controller).
Controllers read the subject and the meshes from the app on every call, never a copy.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import viser

from stimnav.app.access import install_gate
from stimnav.app.controllers.aiming import AimingController
from stimnav.app.controllers.calibration import CalibrationController
from stimnav.app.controllers.control import Control
from stimnav.app.controllers.efield import EfieldView
from stimnav.app.controllers.stimulation import StimulationController
from stimnav.robots.devices import device_file, lab
from stimnav.app.live import LiveLoop
from stimnav.app.live_subject import LiveSubject
from stimnav.app.controllers.teleop import TeleopStation
from stimnav.app.controllers.plan import PlanController
from stimnav.app.controllers.registration import RegistrationController
from stimnav.app.controllers.robot import RobotController
from stimnav.app.controllers.run import RobotRun
from stimnav.app.scene import SliceScene, SubjectScene, TargetScene, ToolScene, TrackedFrames, configure_view
from stimnav.app.session import Session
from stimnav.app.controllers.subjects import SubjectController, apply_landmark_overrides
from stimnav.app.slices import SliceSampler
from stimnav.app.controllers.targets import TargetsController
from stimnav.app.ui import ClientUI
from stimnav.app.controllers.view import SliceViewState, ViewController
from stimnav.planning.subject.model import load_subject
from stimnav.robots.models.registry import ROBOTS, list_robots, robot_for_tool

TOOLS = ("coil", "transducer")


# The live loop's rate, which is the pose stream's: above a 60 Hz display's refresh, so that a
# page drawing at 60 Hz always has a pose newer than its last frame (at 60 Hz the deadline
# schedule delivered 59.7-59.8 Hz, a stale pose every few seconds).
POSE_STREAM_HZ = 75.0


@dataclass
class AppConfig:
    subject: str = "colin27"
    robot: str | None = None
    tool: str | None = None
    host: str = "127.0.0.1"
    port: int = 8080
    session_dir: str | Path | None = None
    environment_map: bool = False
    verbose: bool = False
    max_nifti_mb: float = 400.0
    max_plan_mb: float = 5.0
    sim_speed: float = 1.0  # simulated seconds per wall second for robot runs
    sim_seed: int = 0
    access_token: str | None = None  # required by every browser when set (app/access.py)
    devices: str | Path | None = None  # the lab's device file (robots/devices): a real stimulator, tracker


def resolve_robot_tool(robot: str | None, tool: str | None) -> tuple[str, str]:
    if tool is not None and tool not in TOOLS:
        raise ValueError(f"--tool {tool!r}: choose coil or transducer")
    if robot is None:
        tool = tool or "transducer"
        return robot_for_tool(tool), tool
    if robot not in ROBOTS:
        raise ValueError(f"--robot {robot!r}: choose one of {', '.join(list_robots())}")
    return robot, tool or ROBOTS[robot].tool


class StimnavApp:
    def __init__(self, config: AppConfig | None = None, **kw) -> None:
        self.config = config = config or AppConfig(**kw)
        self.robot_name, self.tool = resolve_robot_tool(config.robot, config.tool)
        self.sim_seed = config.sim_seed
        # the lab's real parts, opened once for the server's life (a port is not reopened per subject)
        self.devices = None if config.devices is None else device_file.load(config.devices)
        self.stimulator_device = None if self.devices is None else lab.open_stimulator(self.devices.stimulator)
        if self.stimulator_device is not None:
            from stimnav.robots.stimulation.driver import StimulatorFault  # a device file's part only

            try:  # a stimulator that does not answer: refused at start, not at the first pulse
                self.stimulator_device.connect()
            except StimulatorFault as e:
                self.stimulator_device.close()
                raise ValueError(f"--devices: {e}") from None
        self.emg = None if self.devices is None else lab.open_emg(self.devices)  # measured MEPs (LSL)
        tracker = None if self.devices is None else lab.open_tracker(self.devices)
        subject = load_subject(config.subject)
        session_dir = config.session_dir or Path("sessions") / subject.name
        session = Session.open(session_dir, subject.name, self.robot_name, self.tool)
        apply_landmark_overrides(subject, session.folder)
        self.internal_errors: list[str] = []  # bugs caught to keep the server up (tests check it stays empty)
        self.lock = threading.RLock()
        self._ready = threading.Condition(self.lock)
        self.control = Control()
        self.calibration = CalibrationController(self)  # the pointer's pivot: the room's, not the subject's
        self.clients: dict[int, ClientUI] = {}
        self._listeners: list[Callable[[set[str]], None]] = []
        self._aiming: AimingController | None = None

        self.server = viser.ViserServer(host=config.host, port=config.port, verbose=config.verbose)
        if config.access_token:
            install_gate(self.server, config.access_token)
        self.server.gui.set_panel_label("stimnav")
        self.slice_scene = SliceScene(self.server)
        self.target_scene = TargetScene(self.server)
        self.tool_scene = ToolScene(self.server, self.tool)
        self.tracked = TrackedFrames(self.server)

        # The live stream: whatever drives the tool (the simulated room, a real tracker, a
        # replay) is a function of time returning image_from_tool, or None when unknown.
        self.pose_source: Callable[[float], np.ndarray | None] | None = None
        self.live_tool: np.ndarray | None = None  # the tool's latest image_from_tool
        self.live = LiveLoop(rate_hz=POSE_STREAM_HZ, errors=self.internal_errors)

        # the subject in use and what belongs to it, swapped whole by `subjects.switch`
        self.current = LiveSubject(self, subject, session, sim_speed=config.sim_speed)
        configure_view(self.server, self.meshes["skin"].bounding_box.centroid, config.environment_map)
        self.subjects = SubjectController(self)  # builds, switches and edits the live subject
        self.view = ViewController(self)
        self.view.update_slices()
        self.target_scene.sync(self.session.state.targets, self.session.state.selected)
        self.targets = TargetsController(self)
        self.robot = RobotController(self)
        self.robot.draw()
        self._last_draw = 0.0
        self.live.every(0.0, self._stream_pose)
        self.live.every(0.25, self.view.follow_tool)
        self.live.every(0.25, self._publish_run)

        # najafi2009 is the tele-operated ultrasound wrist (Najafi 2009): its hand-controller
        # and loop (app/controllers/teleop.py, robots.teleop) are shared by every browser; only
        # the browser holding control drives it.
        self.teleop: TeleopStation | None = None
        if ROBOTS[self.robot_name].teleoperated:
            self.teleop = TeleopStation(self.server, self.control, errors=self.internal_errors)
            self.teleop.start()
        if tracker is not None:  # the aiming view measures the tool and head markers from it
            self.aiming.use_tracker_client(tracker)
        self.live.start()
        self.server.on_client_connect(self._on_connect)
        self.server.on_client_disconnect(self._on_disconnect)
        self.server.scene.on_click()(self._on_click)

    # --- the live subject (app.live_subject.LiveSubject), read through the app ------------------
    @property
    def subject(self):
        return self.current.subject

    @property
    def session(self) -> Session:
        return self.current.session

    @property
    def meshes(self) -> dict:
        return self.current.meshes

    @property
    def sampler(self) -> SliceSampler:
        return self.current.sampler

    @property
    def slices(self) -> SliceViewState:
        return self.current.slices

    @property
    def default_window(self):
        return self.current.default_window

    @property
    def subject_scene(self) -> SubjectScene:
        return self.current.subject_scene

    @property
    def room(self):
        return self.current.room

    @property
    def pointer(self):
        return self.current.pointer

    @property
    def registration(self) -> RegistrationController:
        return self.current.registration

    @property
    def plan(self) -> PlanController:
        return self.current.plan

    @property
    def run(self) -> RobotRun:
        return self.current.run

    @property
    def stimulation(self) -> StimulationController:
        return self.current.stimulation

    @property
    def efield(self) -> EfieldView:
        return self.current.efield

    @property
    def tus(self):
        """The focused-ultrasound field job of the live subject (app.controllers.tus)."""
        return self.current.tus

    @property
    def aiming(self) -> AimingController:
        """The hand-held tool's aiming view, shared by every browser (built on first use)."""
        with self.lock:
            if self._aiming is None:
                self._aiming = AimingController(self)
            return self._aiming

    # --- lifecycle ----------------------------------------------------------------------
    @property
    def port(self) -> int:
        return self.server.get_port()

    @property
    def url(self) -> str:
        host = self.server.get_host()
        return f"http://{'127.0.0.1' if host in ('localhost', '') else host}:{self.port}/"

    def stop(self) -> None:
        self.subjects.close()
        self.calibration.close()
        if self.stimulator_device is not None:
            self.current.stimulation.disarm("the server stopped", wait_s=10.0)
        if self.teleop is not None:
            self.teleop.close()
        self.live.stop()
        self.server.stop()
        self.current.close()
        if self.stimulator_device is not None:
            self.stimulator_device.close()

    def _stream_pose(self, t: float) -> None:
        if self.run.step():
            st = self.run.state()
            T = st["tool"]
            self.live_tool = T
            with self.server.atomic():
                self.tool_scene.show_live(T)
                if t - self._last_draw > 1.0 / 15.0:  # the robot's links at 15 Hz: the tool pose gets the bandwidth
                    self._last_draw = t
                    self.robot.show_live(st["q"], st["image_from_robot"])
            self.server.flush()
            return
        src = self.pose_source
        if src is not None:
            T = src(t)
            self.live_tool = T
            with self.server.atomic():  # orientation and position in one websocket frame
                moved = self.tool_scene.show_live(T)
            if moved:
                # Send now: viser otherwise windows messages at 60 Hz out of phase with this
                # loop, which merges ticks and roughly halves the delivered pose rate.
                self.server.flush()

    def _publish_run(self, t: float) -> None:
        st = self.run.state()
        if st is not None:
            self.tracked.show(st["image_from_tracker"], st["image_from_head"])
            self.refresh("run", "tool")

    # --- clients ------------------------------------------------------------------------
    def _on_connect(self, client: viser.ClientHandle) -> None:
        ui = ClientUI(self, client)
        self._start_camera(client)
        with self.lock:
            self.clients[client.client_id] = ui
            self._ready.notify_all()
        self.session.record("client_connected", client_id=client.client_id)

    def _start_camera(self, client: viser.ClientHandle) -> None:
        """The initial view for this browser, once it reports its camera. viser's client drops the
        initial camera's position when it loads fast (a reload, a second tab: its script compiled
        already), and the view then starts 5 mm from the origin, inside the head; or it keeps the
        position and drops the point looked at (seen once: 542 mm off, the head out of view)."""
        state = {"done": False}

        async def first(cam: viser.CameraHandle) -> None:  # async: on viser's loop, before later reports
            if state["done"]:
                return
            state["done"] = True
            init = self.server.initial_camera
            off = max(np.linalg.norm(np.asarray(cam.position) - init.position),
                      np.linalg.norm(np.asarray(cam.look_at) - init.look_at))
            if off > 1.0:
                with client.atomic():
                    cam.position = tuple(init.position)
                    cam.look_at = tuple(init.look_at)

        client.camera.on_update(first)

    def wait_clients(self, n: int, timeout: float = 30.0) -> list[ClientUI]:
        """Block until at least n browsers have their panels built (for scripts and tests)."""
        with self.lock:
            if not self._ready.wait_for(lambda: len(self.clients) >= n, timeout):
                raise TimeoutError(f"{len(self.clients)} of {n} browsers connected within {timeout} s")
            return list(self.clients.values())

    def _on_disconnect(self, client: viser.ClientHandle) -> None:
        with self.lock:
            self.clients.pop(client.client_id, None)
        if self.teleop is not None:
            self.teleop.detach(client.client_id)
        if self.control.release(client.client_id):
            self.on_controller_lost(client.client_id)
            self.refresh("control")
        self.session.record("client_disconnected", client_id=client.client_id)

    def rebuild_guis(self) -> None:
        """The panels are built for one subject (landmark lists, slice ranges, click modes):
        after a switch every browser gets them anew."""
        with self.lock:
            uis = list(self.clients.values())
        for ui in uis:
            client = ui.client
            if client.client_id not in self.server.get_clients():
                continue
            if self._aiming is not None:  # its panels of this browser go with the old GUI
                self._aiming._drop_client(client)
            client.gui.reset()
            new = ClientUI(self, client)
            with self.lock:
                if client.client_id in self.clients:
                    self.clients[client.client_id] = new
        self.refresh("all")

    def on_controller_lost(self, client_id: int) -> None:
        """The browser holding control went away (closed, reloaded): nothing may keep
        moving on its behalf: the robot is stopped and every page says why."""
        self.session.record("control_lost", client_id=client_id)
        self.stop_robot(reason=f"the browser holding control ({client_id}) disconnected or reloaded")

    def refresh(self, *topics: str) -> None:
        """Tell every browser's panels that part of the session changed."""
        t = set(topics)
        with self.lock:
            uis = list(self.clients.values())
        for ui in uis:
            ui.refresh(t)
        for cb in list(self._listeners):
            cb(t)

    def notify_all(self, title: str, body: str, color: str = "blue") -> None:
        for c in self.server.get_clients().values():
            c.add_notification(title, body, color=color, auto_close_seconds=6.0)

    def _on_click(self, event) -> None:
        ui = self.clients.get(event.client_id)
        if ui is not None:
            ui.on_scene_click(np.asarray(event.ray_origin, float), np.asarray(event.ray_direction, float))

    # --- safety -------------------------------------------------------------------------
    def stop_robot(self, reason: str) -> None:
        """STOP: any browser may stop the robot, whoever holds control (the one entry point:
        the header's button, a lost controller, a robot or subject change)."""
        was_moving = self.robot.stop(reason)
        self.current.stimulation.disarm(f"STOP: {reason}")  # a real stimulator is disarmed by any STOP
        if self.teleop is not None:  # the tele-operated wrist stops too
            was_moving = self.teleop.stop(reason) or was_moving
        self.session.record("stop", reason=reason, was_moving=was_moving)
        if was_moving:
            self.notify_all("Robot stopped", reason, color="red")
        self.refresh("robot")
