"""The MRI planes and the 3D view as the app runs them: the crosshair point, window/level,
which planes show, the 2D views with their crosshair and markers, surface visibility and
opacity, the reslice along the tool. One per app, shared by every browser; the view settings
are saved in the session.

State lives on the app (`app.sampler`, `app.slices`, `app.default_window`, `app.meshes`) and is
read from there on every call, so a new subject (a new sampler) needs no second copy here.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from stimnav.app.slices import PLANES, Window, oblique, with_axis_marks, with_crosshair


@dataclass
class SliceViewState:
    point_mm: np.ndarray
    window: Window
    visible: dict[str, bool] = field(default_factory=lambda: {p: True for p in PLANES})
    images: dict[str, np.ndarray] = field(default_factory=dict)  # 2D views with crosshair


class ViewController:
    def __init__(self, app) -> None:
        self.app = app

    @property
    def settings(self):
        """The saved view settings (session.state.view): opacity, follow mode, window, point."""
        return self.app.session.state.view

    def _save(self, **values) -> None:
        s = self.app.session
        with s.lock:
            for k, v in values.items():
                setattr(s.state.view, k, v)
            s.save()

    # --- surfaces -----------------------------------------------------------------------------
    def set_skin_opacity(self, opacity: float) -> None:
        self.app.subject_scene.set_opacity("skin", float(opacity))
        self._save(skin_opacity=float(opacity))
        self.app.refresh("view")

    def set_surface_visible(self, role: str, visible: bool) -> None:
        self.app.subject_scene.set_visible(role, bool(visible))

    def set_follow(self, mode: str) -> None:
        """What the crosshair follows: "target", "tool" or "none"."""
        self._save(follow=mode)
        self.app.refresh("view")

    # --- slices -------------------------------------------------------------------------------
    def set_slice_point(self, point_mm, save: bool = True) -> None:
        app = self.app
        with app.lock:
            app.slices.point_mm = np.clip(np.asarray(point_mm, float), app.sampler.lo, app.sampler.hi)
        self.update_slices()
        if save:
            self._save(slice_point_mm=[float(x) for x in app.slices.point_mm])
        app.refresh("slices")

    def set_window(self, level: float, width: float) -> None:
        app = self.app
        with app.lock:
            app.slices.window = Window(float(level), max(float(width), 1e-6))
        self.update_slices()
        self._save(window_level=app.slices.window.level, window_width=app.slices.window.width)
        app.refresh("slices")

    def reset_window(self) -> None:
        w = self.app.default_window
        self.set_window(w.level, w.width)

    def set_plane_visible(self, plane: str, visible: bool) -> None:
        app = self.app
        app.slices.visible[plane] = bool(visible)
        h = app.slice_scene.handles.get(plane)
        if h is not None:
            h.visible = bool(visible)
        app.refresh("slices")

    def update_slices(self) -> None:
        """Redraw the three planes in 3D and their 2D views (crosshair, target and entry marks)."""
        app = self.app
        with app.lock:
            p = app.slices.point_mm.copy()
            win = app.slices.window
            sls = [app.sampler.plane(name, p, win) for name in PLANES]
            app.slice_scene.show(sls, p, app.slices.visible)
            targets = app.session.state.targets
            markers = [(np.asarray(t.point_mm), (230, 30, 30)) for t in targets]
            markers += [(np.asarray(t.entry_mm), (40, 90, 240)) for t in targets if t.entry_mm]
            app.slices.images = {sl.plane: with_crosshair(sl, app.sampler, p, markers) for sl in sls}

    def along_tool_image(self) -> np.ndarray | None:
        """Reslice along the tool axis (Kim & Lee 2016 Fig. 5c's fourth view): through the live
        tool if tracked, else the selected target's planned pose; the axis runs down the middle."""
        app = self.app
        T = app.live_tool
        if T is None:
            sel = app.session.state.selected
            pose = app.plan.pose_for(sel) if sel else None
            if pose is None:
                return None
            T = np.asarray(pose.image_from_tool, float)
        return with_axis_marks(oblique(app.sampler, T[:3, 3], T[:3, 0], -T[:3, 2], app.slices.window), app.sampler.spacing_mm)

    def follow_tool(self, t: float) -> None:
        """Crosshair on the tool's focus (or coil centre) when the operator chose to follow it."""
        T = self.app.live_tool
        if T is None or self.settings.follow != "tool":
            return
        if np.linalg.norm(T[:3, 3] - self.app.slices.point_mm) > 0.5:
            self.set_slice_point(T[:3, 3], save=False)
