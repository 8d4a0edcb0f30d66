"""What the 3D view shows: the subject's surfaces, MRI planes, landmarks, targets, the tool.

Everything is drawn in image mm (the scene's world frame is the MRI's RAS frame). Scene
nodes live in `server.scene`, so every connected browser sees the same scene.
"""

from __future__ import annotations

import fast_simplification
import numpy as np
import trimesh
import viser
import viser.transforms as vtf

from stimnav.app.slices import SliceImage
from stimnav.planning.dose.coil_models import figure_of_eight_70

SKIN_RGB = (226, 188, 160)
CORTEX_RGB = (236, 168, 168)
SKULL_RGB = (235, 232, 214)
TARGET_RGB = (230, 30, 30)  # Kim & Lee 2016, Fig. 5c: red target sphere
ENTRY_RGB = (40, 90, 240)  # blue sphere that fixes the line of stimulation
LINE_RGB = (30, 200, 60)  # green line of stimulation
LANDMARK_RGB = (250, 200, 0)
SELECTED_RGB = (255, 120, 0)


def wxyz_of(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) of a rotation matrix (Shepperd's method: the largest of
    the four candidates keeps it well conditioned). ~10x faster than viser's SO3 path, which
    matters on the 60 Hz live loop."""
    m = np.asarray(R, float)[:3, :3]
    t = m[0, 0] + m[1, 1] + m[2, 2]
    if t > 0.0:
        s = 2.0 * np.sqrt(t + 1.0)
        q = (0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s)
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = ((m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s)
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = ((m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s)
    else:
        s = 2.0 * np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = ((m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s)
    q = np.array(q)
    return q / np.linalg.norm(q)


def set_pose(handle, T: np.ndarray) -> None:
    handle.wxyz = wxyz_of(T[:3, :3])
    handle.position = np.asarray(T[:3, 3], float)


def configure_view(server: viser.ViserServer, centre_mm: np.ndarray, environment_map: bool) -> None:
    """Lighting and the initial camera. Without the environment map the first frame comes
    in ~2 s in software WebGL instead of ~7+ s (measured when the app was built); it stays an option."""
    server.gui.configure_theme(show_share_button=False, control_width="large", brand_color=(40, 90, 160))
    if environment_map:
        server.scene.configure_environment_map("studio", environment_intensity=0.6)
    else:
        server.scene.configure_environment_map(None)
    server.scene.configure_default_lights(True, cast_shadow=False)
    server.scene.set_up_direction("+z")
    cam = server.initial_camera
    cam.near = 5.0
    cam.far = 5000.0
    cam.fov = np.deg2rad(45.0)
    c = np.asarray(centre_mm, float)
    cam.position = tuple(c + np.array([-330.0, 380.0, 220.0]))
    cam.look_at = tuple(c)


DISPLAY_MAX_FACES = 16000


def display_mesh(m: trimesh.Trimesh, max_faces: int = DISPLAY_MAX_FACES) -> tuple[np.ndarray, np.ndarray]:
    """Vertices and faces to draw: decimated to `max_faces` (software WebGL draws a 16k-face
    skin markedly faster than 40k; picking always uses the full-resolution mesh)."""
    v, f = m.vertices, m.faces
    if len(f) > max_faces:
        v, f = fast_simplification.simplify(v.astype(np.float32), f.astype(np.int32), target_reduction=1.0 - max_faces / len(f))
    return np.asarray(v, np.float32), np.asarray(f, np.uint32)


class SubjectScene:
    """Surfaces and landmarks of the subject."""

    def __init__(self, server: viser.ViserServer, meshes: dict[str, trimesh.Trimesh], landmarks: dict[str, np.ndarray], skin_opacity: float):
        self.server = server
        self.handles: dict[str, viser.MeshHandle] = {}
        if "cortex" in meshes:
            v, f = display_mesh(meshes["cortex"])
            self.handles["cortex"] = server.scene.add_mesh_simple(
                "/subject/cortex", v, f, color=CORTEX_RGB, cast_shadow=False, receive_shadow=False
            )
        for role in ("inner_skull", "outer_skull"):
            if role in meshes:
                m = meshes[role]
                self.handles[role] = server.scene.add_mesh_simple(
                    f"/subject/{role}", m.vertices.astype(np.float32), m.faces.astype(np.uint32), color=SKULL_RGB,
                    opacity=0.35, visible=False, cast_shadow=False, receive_shadow=False,
                )
        v, f = display_mesh(meshes["skin"])
        self.handles["skin"] = server.scene.add_mesh_simple(
            "/subject/skin", v, f, color=SKIN_RGB,
            opacity=skin_opacity if skin_opacity < 0.999 else None, cast_shadow=False, receive_shadow=False,
        )
        self.landmark_handles = []
        for name, p in landmarks.items():
            self.landmark_handles.append(server.scene.add_icosphere(f"/landmarks/{name}", radius=2.5, color=LANDMARK_RGB, position=p, subdivisions=2))
            self.landmark_handles.append(
                server.scene.add_label(f"/landmarks/{name}/label", name, position=(0.0, 0.0, 6.0), font_screen_scale=0.8)
            )

    def set_opacity(self, role: str, opacity: float) -> None:
        h = self.handles.get(role)
        if h is not None:
            h.opacity = None if opacity >= 0.999 else float(opacity)
            h.visible = opacity > 0.01

    def set_visible(self, role: str, visible: bool) -> None:
        h = self.handles.get(role)
        if h is not None:
            h.visible = bool(visible)


class SliceScene:
    """The three MRI planes as textured quads in 3D, and a small 3D crosshair."""

    def __init__(self, server: viser.ViserServer) -> None:
        self.server = server
        self.handles: dict[str, viser.ImageHandle] = {}
        self.cross = None

    def show(self, slices: list[SliceImage], point_mm: np.ndarray, visible: dict[str, bool]) -> None:
        with self.server.atomic():
            for sl in slices:
                h = self.handles.get(sl.plane)
                if h is None or h.render_width != sl.width_mm or h.render_height != sl.height_mm:
                    if h is not None:
                        h.remove()
                    h = self.server.scene.add_image(
                        f"/slices/{sl.plane}", _rgba(sl.pixels), sl.width_mm, sl.height_mm, format="png",
                        cast_shadow=False, receive_shadow=False,
                    )
                    self.handles[sl.plane] = h
                else:
                    h.image = _rgba(sl.pixels)
                set_pose(h, sl.image_from_plane)
                h.visible = visible.get(sl.plane, True)
            p = np.asarray(point_mm, float)
            L = 12.0
            pts = np.array([[p - L * e, p + L * e] for e in np.eye(3)], dtype=np.float32)
            if self.cross is None:
                self.cross = self.server.scene.add_line_segments("/slices/crosshair", pts, (255, 220, 0), thickness=0.8)
            else:
                self.cross.points = pts


def _rgba(grey: np.ndarray) -> np.ndarray:
    """Grey slice to RGBA with the black background transparent, so the planes do not hide
    the head behind them."""
    a = np.where(grey > 12, 255, 0).astype(np.uint8)
    return np.dstack([grey, grey, grey, a])


class TargetScene:
    """Targets: red sphere, blue entry sphere, green line of stimulation, a label."""

    def __init__(self, server: viser.ViserServer) -> None:
        self.server = server
        self.nodes: dict[str, list] = {}
        self.extras: list = []

    def show_plan_extras(self, plan) -> None:
        """Grid nodes (small green spheres at the coil contacts) and the path (a polyline
        through the path samples' contacts), from the plan (Zorn 2012, Fig. 16)."""
        with self.server.atomic():
            for h in self.extras:
                h.remove()
            self.extras = []
            if plan is None:
                return
            grid = [np.asarray(p.contact_mm, float) for p in plan.poses if p.source == "grid"]
            if grid:
                pts = np.array(grid, dtype=np.float32)
                self.extras.append(self.server.scene.add_point_cloud("/plan/grid", pts, colors=(40, 200, 90), point_size=4.0, point_shape="circle"))
            path = [np.asarray(p.contact_mm, float) for p in plan.poses if p.source == "path"]
            if len(path) > 1:
                pts = np.array(path, dtype=np.float32)
                seg = np.stack([pts[:-1], pts[1:]], axis=1)
                self.extras.append(self.server.scene.add_line_segments("/plan/path", seg, (255, 160, 0), thickness=1.5))

    def sync(self, targets, selected: str | None) -> None:
        with self.server.atomic():
            for name in list(self.nodes):
                for h in self.nodes.pop(name):
                    if "/label" not in h.name:  # children go with their parent
                        h.remove()
            for i, t in enumerate(targets):
                key = f"/targets/t{i}"
                p = np.asarray(t.point_mm, float)
                hs = [
                    self.server.scene.add_icosphere(
                        key, radius=3.0 if t.name == selected else 2.2, color=SELECTED_RGB if t.name == selected else TARGET_RGB,
                        position=p, subdivisions=2,
                    ),
                    self.server.scene.add_label(f"{key}/label", t.name, position=(0.0, 0.0, 7.0)),
                ]
                if t.entry_mm is not None:
                    e = np.asarray(t.entry_mm, float)
                    hs.append(self.server.scene.add_icosphere(f"{key}_entry", radius=2.0, color=ENTRY_RGB, position=e, subdivisions=2))
                    d = (p - e) / max(np.linalg.norm(p - e), 1e-9)
                    seg = np.array([[e - 40.0 * d, p]], dtype=np.float32)
                    hs.append(self.server.scene.add_line_segments(f"{key}_line", seg, LINE_RGB, thickness=1.0))
                self.nodes[t.name] = hs


def coil_mesh(model=None) -> trimesh.Trimesh:
    """A TMS coil in the tool frame from its winding geometry (`planning.dose.coil_models`, default the
    70 mm figure-of-eight): each winding's annulus in a casing whose contact face is z = 0
    (z into the head, windings `winding_depth_mm` above it), and the handle along +x
    (planning.targets.target' angle convention)."""

    model = model or figure_of_eight_70()
    h = 2.0 * model.winding_depth_mm
    parts = []
    for w in model.windings:
        ring = trimesh.creation.annulus(r_min=w.inner_radius_mm, r_max=w.outer_radius_mm + 3.0, height=h)
        ring.apply_translation([w.centre_mm[0], w.centre_mm[1], -h / 2.0])
        parts.append(ring)
    # the handle leaves the casing where the windings cross the +x axis (the junction of a
    # figure-of-eight, the rim of a round coil)
    start = max(w.centre_mm[0] + np.sqrt(max(w.outer_radius_mm**2 - w.centre_mm[1] ** 2, 0.0)) for w in model.windings)
    handle = trimesh.creation.box(extents=[model.handle_length_mm, 16.0, 14.0])
    handle.apply_translation([start + model.handle_length_mm / 2.0, 0.0, -h - 7.0])
    return trimesh.util.concatenate(parts + [handle])


def transducer_meshes(focal_depth_mm: float) -> tuple[trimesh.Trimesh, trimesh.Trimesh, trimesh.Trimesh]:
    """A focused transducer in the tool frame (origin at the focus, z along the beam): its
    housing behind the face at z = -focal_depth, the beam cone converging on the focus and
    an ellipsoidal focal zone (Kim & Lee 2016, Fig. 5c: the red beam cone)."""
    d = float(focal_depth_mm)
    housing = trimesh.creation.cylinder(radius=16.0, height=22.0)
    housing.apply_translation([0.0, 0.0, -d - 11.0])
    beam = trimesh.creation.cone(radius=14.0, height=d)  # apex at +d from its base
    beam.apply_translation([0.0, 0.0, -d])
    focus = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
    focus.apply_scale([2.5, 2.5, 8.0])
    return housing, beam, focus


class ToolScene:
    """The tool at its pose in image mm: where it is (live) and where the plan wants it."""

    def __init__(self, server: viser.ViserServer, tool: str, focal_depth_mm: float = 30.0) -> None:
        self.server = server
        self.tool = tool
        self.live = server.scene.add_frame("/tool", axes_length=15.0, axes_radius=0.8, visible=False)
        self._live_shown: np.ndarray | None = None  # the pose the live tool is shown at (None: hidden)
        self.planned = server.scene.add_frame("/plan_tool", show_axes=False, visible=False)
        if tool == "coil":
            m = coil_mesh()
            server.scene.add_mesh_simple("/tool/coil", m.vertices.astype(np.float32), m.faces.astype(np.uint32), color=(60, 60, 200), cast_shadow=False, receive_shadow=False)
            server.scene.add_mesh_simple(
                "/plan_tool/coil", m.vertices.astype(np.float32), m.faces.astype(np.uint32), color=(40, 200, 90), opacity=0.35, cast_shadow=False, receive_shadow=False
            )
        else:
            housing, beam, focus = transducer_meshes(focal_depth_mm)
            for parent, opacity in (("/tool", None), ("/plan_tool", 0.35)):
                server.scene.add_mesh_simple(f"{parent}/housing", housing.vertices.astype(np.float32), housing.faces.astype(np.uint32), color=(70, 70, 90) if opacity is None else (40, 200, 90), opacity=opacity, cast_shadow=False, receive_shadow=False)
            server.scene.add_mesh_simple("/tool/beam", beam.vertices.astype(np.float32), beam.faces.astype(np.uint32), color=(230, 40, 40), opacity=0.3, cast_shadow=False, receive_shadow=False)
            server.scene.add_mesh_simple("/tool/focus", focus.vertices.astype(np.float32), focus.faces.astype(np.uint32), color=(255, 90, 0), opacity=0.8, cast_shadow=False, receive_shadow=False)

    def show_live(self, image_from_tool: np.ndarray | None) -> bool:
        """Put the live tool at its pose; False when it is already shown there. The live loop
        calls this 75 times a second, and a tool lying still was 0.05 of a core of the server's
        time per app with a browser open, for nothing sent."""
        if image_from_tool is None:
            if self._live_shown is None:
                return False
            self._live_shown = None
            self.live.visible = False
            return True
        T = np.asarray(image_from_tool, float)
        if self._live_shown is not None and np.array_equal(T, self._live_shown):
            return False
        set_pose(self.live, T)
        self.live.visible = True
        self._live_shown = T.copy()
        return True

    def show_planned(self, image_from_tool: np.ndarray | None) -> None:
        if image_from_tool is None:
            self.planned.visible = False
            return
        set_pose(self.planned, image_from_tool)
        self.planned.visible = True


class TrackedFrames:
    """The tracker (a camera frustum) and the head marker, where the navigation places them."""

    def __init__(self, server: viser.ViserServer) -> None:
        self.camera = server.scene.add_camera_frustum("/tracked/tracker", fov=0.9, aspect=1.3, scale=60.0, color=(90, 90, 90), visible=False)
        self.head = server.scene.add_frame("/tracked/head_marker", axes_length=25.0, axes_radius=1.0, visible=False)
        server.scene.add_label("/tracked/head_marker/label", "head marker", position=(0.0, 0.0, 10.0))

    def show(self, image_from_tracker: np.ndarray | None, image_from_head: np.ndarray | None) -> None:
        for h, T in ((self.camera, image_from_tracker), (self.head, image_from_head)):
            if T is None:
                h.visible = False
            else:
                set_pose(h, T)
                h.visible = True
