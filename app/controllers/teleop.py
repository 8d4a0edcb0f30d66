"""The tele-operation station, shared by every browser: the najafi2009 wrist's loop
(`robots.teleop.live.LiveTeleop`, in a background thread), its scene (the wrist's probe, the
entry point, the hand-controller and its grip) and the operator's hand, which only the browser
holding control may move (`app.controllers.control.Control`). Its GUI is
`app.panels.teleop.TeleopPanel`, one per browser."""

from __future__ import annotations

import threading
import traceback
from typing import Any, Protocol

import numpy as np
import trimesh
import viser
import viser.transforms as vtf

from stimnav.app.controllers.control import Control
from stimnav.robots.models.najafi2009 import Najafi2009
from stimnav.robots.teleop.live import LiveTeleop
from stimnav.robots.teleop.loop import TeleopConfig
from stimnav.robots.teleop.master import HandController

GRIP_LENGTH_MM = 60.0
REFLECTIONS = ("model-mediated", "direct (thesis)")


def _wxyz(R: np.ndarray) -> np.ndarray:
    return vtf.SO3.from_matrix(R).wxyz


def _cylinder(radius: float, length: float, z0: float) -> trimesh.Trimesh:
    """A cylinder along z from z0 to z0 + length."""
    m = trimesh.creation.cylinder(radius=radius, height=abs(length), sections=24)
    m.apply_translation([0, 0, z0 + length / 2.0])
    return m


class StationView(Protocol):
    """What the station needs of a browser's panel (app.panels.teleop.TeleopPanel)."""

    ui: Any  # the browser's PanelHost: its client_id
    handle: viser.TransformControlsHandle | None

    def show_hand(self) -> None: ...


class TeleopStation:
    """The tele-operation shared by every browser: loop, scene, the operator's hand."""

    def __init__(self, server: viser.ViserServer, control: Control, *, wrist=None, config: TeleopConfig | None = None,
                 scene_from_robot: np.ndarray | None = None, master_offset_mm=(160.0, 0.0, 40.0), root: str = "/teleop",
                 draw_scalp: bool = False, errors: list[str] | None = None) -> None:
        """`wrist`: a najafi2009 model placed with its RCM on the scalp entry point and its
        home axis along the inward normal (`robots.teleop.live.wrist_at_entry(entry_mm,
        inward)`; default: Najafi2009() at Colin27's vertex, pointing down);
        `scene_from_robot`: where its robot frame is in the scene (default the wrist's
        `head_from_robot`, for a scene drawn in head/image mm); the hand-controller sits
        `master_offset_mm` from the entry point, with its axes parallel to the wrist's (same
        motion, same direction, Sec. 4.2). `draw_scalp` draws the contact model's scalp
        sphere (for a scene without a head)."""
        self.server = server
        self.control = control
        self.errors = [] if errors is None else errors
        self.wrist = wrist = Najafi2009() if wrist is None else wrist
        self.root = root
        T_sr = np.asarray(wrist.head_from_robot if scene_from_robot is None else scene_from_robot, float)
        T_sm = T_sr.copy()
        T_sm[:3, 3] = T_sr[:3, 3] + np.asarray(master_offset_mm, float)
        self.scene_from_robot, self.scene_from_master = T_sr, T_sm
        self.live = LiveTeleop(wrist, config)
        self.limit_n = self.live.slave.supervisor.limits.max_force_n
        self.lock = threading.RLock()
        self.panels: list[StationView] = []
        self.roll_deg = 0.0
        self.tip_mm = np.zeros(3)  # the hand (the grip's tip) in the scene: what drives the wrist
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._draw(server.scene, draw_scalp)
        self.set_handle(self.live.state().master)

    def _draw(self, scene, draw_scalp: bool) -> None:
        root, T_sr, T_sm = self.root, self.scene_from_robot, self.scene_from_master
        scene.add_icosphere(f"{root}/rcm", radius=2.0, color=(255, 200, 0), position=T_sr[:3, 3])
        if draw_scalp:
            sc = self.live.slave.scalp
            scene.add_icosphere(f"{root}/scalp", radius=sc.radius_mm, color=(230, 190, 170), subdivisions=4, opacity=0.5,
                                position=(T_sr @ np.append(sc.centre_mm, 1.0))[:3])
        probe = _cylinder(6.0, -90.0, 0.0)  # from the tip (tool origin) back up the probe axis
        self.probe_node = scene.add_mesh_simple(f"{root}/probe", probe.vertices, probe.faces, color=(120, 180, 255))
        scene.add_frame(f"{root}/master", axes_length=15.0, axes_radius=0.8, position=T_sm[:3, 3], wxyz=_wxyz(T_sm[:3, :3]))
        # the device's workspace cone (70 deg vertex), drawn as rays from its centre of motion
        angles = np.linspace(0, 2 * np.pi, 17)[:-1]
        t = self.device.max_tilt
        tips = [GRIP_LENGTH_MM * np.array([np.sin(t) * np.cos(a), np.sin(t) * np.sin(a), np.cos(t)]) for a in angles]
        segs = np.array([[np.zeros(3), p] for p in tips] + [[tips[i], tips[(i + 1) % len(tips)]] for i in range(len(tips))])
        scene.add_line_segments(f"{root}/master/cone", segs, (150, 150, 150), thickness=0.6)
        grip = _cylinder(5.0, -(GRIP_LENGTH_MM - 10.0), 0.0)
        self.grip_node = scene.add_mesh_simple(f"{root}/grip", grip.vertices, grip.faces, color=(255, 140, 80))

    @property
    def device(self) -> HandController:
        return self.live.master.device

    @property
    def handle(self) -> viser.TransformControlsHandle | None:
        """The handle of the browser holding control (None if nobody holds it)."""
        with self.lock:
            for p in self.panels:
                if self.control.holds(p.ui.client_id):
                    return p.handle
        return None

    def master_pose(self, q: np.ndarray) -> np.ndarray:
        """scene_from_grip for hand-controller joints q."""
        return self.scene_from_master @ self.device.centre_from_grip(q, GRIP_LENGTH_MM)

    # --- the operator's hand -----------------------------------------------------------------
    def set_handle(self, q: np.ndarray) -> None:
        """Put the handle (the operator's hand) at hand-controller joints q, from Python."""
        q = self.device.clamp(q)
        with self.lock:
            self.roll_deg = float(np.degrees(q[2]))
            self.tip_mm = self.master_pose(q)[:3, 3].copy()
            panels = list(self.panels)
        for p in panels:
            p.show_hand()

    def move_hand(self, client_id: int | None, tip_mm) -> None:
        """A browser dragged the handle to `tip_mm` (scene mm); refused unless it holds control."""
        self.control.require(client_id)
        with self.lock:
            self.tip_mm = np.asarray(tip_mm, float).copy()

    def set_roll(self, client_id: int | None, roll_deg: float) -> None:
        self.control.require(client_id)
        with self.lock:
            self.roll_deg = float(roll_deg)

    def stop(self, reason: str) -> bool:
        """STOP (any browser, like the app's STOP): the wrist's supervisor holds it until an
        operator holding control resets it. True if it was not stopped already."""
        sup = self.live.slave.supervisor
        was = not sup.stopped
        sup.operator_stop(self.live.state().t, reason)
        return was

    def intent_from_handle(self) -> np.ndarray:
        with self.lock:
            tip, roll = self.tip_mm.copy(), self.roll_deg
        tip = (np.linalg.inv(self.scene_from_master) @ np.append(tip, 1.0))[:3]
        return self.device.from_tip(tip, np.radians(roll), GRIP_LENGTH_MM)

    # --- browsers ----------------------------------------------------------------------------
    def attach(self, panel: StationView) -> None:
        with self.lock:
            self.panels.append(panel)

    def detach(self, client_id: int) -> None:
        with self.lock:
            self.panels = [p for p in self.panels if p.ui.client_id != client_id]

    # --- the loop ----------------------------------------------------------------------------
    def start(self) -> None:
        self.live.start()
        self._thread = threading.Thread(target=self._refresh, name="teleop-panel", daemon=True)
        self._thread.start()

    def _refresh(self) -> None:
        k = 0
        while not self._stop.wait(0.05):
            try:
                self.live.set_intent(self.intent_from_handle())
                st = self.live.state()
                T = self.scene_from_robot @ self.wrist.fk(st.wrist_q)
                self.probe_node.wxyz, self.probe_node.position = _wxyz(T[:3, :3]), T[:3, 3]
                G = self.master_pose(st.master)
                self.grip_node.wxyz, self.grip_node.position = _wxyz(G[:3, :3]), G[:3, 3]
                k += 1
                history = np.array(self.live.history) if k % 4 == 0 and len(self.live.history) > 1 else None
                with self.lock:
                    panels = list(self.panels)
                for p in panels:
                    p.show_state(st, history)
            except Exception as e:  # a bug: recorded (tests check the list stays empty), the loop goes on
                traceback.print_exc()
                self.errors.append(f"teleop refresh: {type(e).__name__}: {e}")

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        self.live.stop()
