"""Targets as the app edits them: place (on the cortex, under a scalp point, or from a file),
set the entry point and coil angle, rename, select, delete; every change is saved in the
session, redrawn in the shared scene and announced to every browser (`changed`)."""

from __future__ import annotations

import numpy as np

from stimnav.app.picking import first_hit
from stimnav.planning.targets.named import subject_eeg


class TargetsController:
    def __init__(self, app) -> None:
        self.app = app
        self._eeg_nodes: list = []  # the 10-20 / 10-10 overlay, shared by every browser

    def show_eeg(self, system: str | None) -> None:
        """Draw the subject's 10-20 or 10-10 positions on the skin (None: hide them)."""
        scene = self.app.server.scene
        for h in self._eeg_nodes:
            h.remove()
        self._eeg_nodes = []
        if system is None:
            return
        pos = subject_eeg(self.app.subject).subset(system)
        pts = np.array(list(pos.values()), dtype=np.float32)
        nodes = [scene.add_point_cloud("/eeg/points", pts, colors=(250, 200, 40), point_size=4.0, point_shape="circle")]
        for name, p in pos.items():
            nodes.append(scene.add_label(f"/eeg/{name}", text=name, position=tuple(float(v) for v in p)))
        self._eeg_nodes = nodes

    # --- reading ------------------------------------------------------------------------------
    @property
    def targets(self) -> list:
        return self.app.session.state.targets

    @property
    def selected(self) -> str | None:
        return self.app.session.state.selected

    def require_selected(self) -> str:
        sel = self.selected
        if sel is None:
            raise ValueError("no target selected")
        return sel

    def target(self, name: str):
        return self.app.session.target(name)

    # --- placing ------------------------------------------------------------------------------
    def hit(self, role: str, origin, direction) -> np.ndarray | None:
        """Where a click ray first meets the subject's `role` surface (None: a miss or no surface)."""
        mesh = self.app.meshes.get(role)
        return None if mesh is None else first_hit(mesh, origin, direction)

    def under_scalp(self, scalp_mm: np.ndarray) -> np.ndarray:
        """The cortex point nearest the scalp point (what a coil over that point reaches first;
        the scalp-to-cortex distance of TMS dosimetry). A ray along the scalp normal is no good
        here: on the midline it runs down the interhemispheric fissure."""
        cortex = self.app.meshes.get("cortex")
        if cortex is None:
            raise ValueError(f"subject {self.app.subject.name!r} has no cortex surface; place targets with 'target on cortex' off, by coordinates")
        q, _, _ = cortex.nearest.on_surface(np.asarray(scalp_mm, float)[None])
        return np.asarray(q[0], float)

    def add(self, position_mm, surface: str, entry_mm=None, name: str | None = None):
        t = self.app.session.add_target(position_mm, surface=surface, name=name, entry_mm=entry_mm)
        self.changed()
        return t

    def set_entry(self, name: str, entry_mm) -> None:
        self.app.session.set_entry(name, entry_mm)
        self.changed()

    # --- editing ------------------------------------------------------------------------------
    def select(self, name: str | None) -> None:
        self.app.session.select(name)
        self.changed()

    def rename(self, old: str, new: str) -> None:
        self.app.session.rename_target(old, new)
        self.changed(follow=False)

    def set_angle(self, name: str, angle_deg: float) -> None:
        self.app.session.set_angle(name, float(angle_deg))
        self.changed(follow=False)

    def delete(self, name: str) -> None:
        self.app.session.delete_target(name)
        self.changed()

    def changed(self, follow: bool = True) -> None:
        """The targets changed (here or by a script): redraw them, move the crosshair onto the
        selected one when it follows targets, redraw the plan's tool and tell every browser."""
        app = self.app
        st = app.session.state
        app.target_scene.sync(st.targets, st.selected)
        if follow and st.view.follow == "target" and st.selected:
            app.view.set_slice_point(app.session.target(st.selected).point_mm)
        else:
            app.view.update_slices()
            app.refresh("slices")
        app.plan.changed()
        app.refresh("targets")
