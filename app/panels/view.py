"""View: surface visibility, the three MRI planes (sliders, window/level) and their 2D views."""

from __future__ import annotations

import numpy as np

from stimnav.app.slices import PLANES

# Which image axis each plane's slider moves: sagittal = x, coronal = y, axial = z.
SLIDER_AXIS = {"sagittal": 0, "coronal": 1, "axial": 2}


class ViewPanel:
    def __init__(self, ui) -> None:
        self.ui = ui
        app = self.app = ui.app
        self.ctl = ctl = app.view
        gui = ui.gui
        st = ctl.settings
        with gui.add_folder("View", expand_by_default=True):
            self.skin = ui.on(gui.add_slider("Skin opacity", 0.0, 1.0, 0.05, st.skin_opacity), self._skin, read_only=True)
            self.cortex = ui.on(gui.add_checkbox("Cortex", True), lambda e: ctl.set_surface_visible("cortex", self.cortex.value), read_only=True)
            self.skull = ui.on(
                gui.add_checkbox("Skull", False, disabled="outer_skull" not in app.meshes),
                lambda e: ctl.set_surface_visible("outer_skull", self.skull.value), read_only=True,
            )
            self.follow = ui.on(gui.add_dropdown("Crosshair follows", ("target", "tool", "none"), initial_value=st.follow), self._follow, read_only=True)
        # The 2D views sit in their own window docked on the left, like the MRI planes of
        # Kim & Lee 2016, Fig. 5c, so the 3D view stays in the middle.
        self.panel = gui.add_panel()
        with self.panel.add_tab("MRI slices"):
            self.readout = gui.add_markdown("")
            lo, hi = app.sampler.lo, app.sampler.hi
            p = app.slices.point_mm
            self.sliders = {}
            for plane, ax in SLIDER_AXIS.items():
                label = f"{plane.capitalize()} {'xyz'[ax]} (mm)"
                s = gui.add_slider(label, float(np.floor(lo[ax])), float(np.ceil(hi[ax])), 1.0, float(np.round(p[ax])))
                self.sliders[plane] = ui.on(s, self._slider(ax), read_only=True)
            w = app.slices.window
            vmax = float(app.sampler.volume.data.max()) or 1.0
            step = vmax / 200.0
            self.level = ui.on(gui.add_slider("Window level", 0.0, vmax, step, float(np.clip(w.level, 0, vmax))), self._window, read_only=True)
            self.width = ui.on(gui.add_slider("Window width", step, 2 * vmax, step, float(np.clip(w.width, step, 2 * vmax))), self._window, read_only=True)
            self.reset = ui.on(gui.add_button("Reset window"), self._reset_window, read_only=True)
            self.images = {pl: gui.add_image(app.slices.images[pl], label=pl, format="jpeg", jpeg_quality=85) for pl in PLANES}
            self.along = gui.add_image(np.zeros((8, 8), np.uint8), label="along the tool axis (planned or live)", format="jpeg", visible=False)
            self.show = {pl: ui.on(gui.add_checkbox(f"Show {pl} plane in 3D", True), self._show(pl), read_only=True) for pl in PLANES}
        self.panel.dock_left()
        gui.main_panel.dock_right()

    def _skin(self, event) -> None:
        self.ctl.set_skin_opacity(float(self.skin.value))

    def _follow(self, event) -> None:
        self.ctl.set_follow(self.follow.value)

    def _slider(self, ax: int):
        def cb(event) -> None:
            p = self.app.slices.point_mm.copy()
            p[ax] = float(event.target.value)
            self.ctl.set_slice_point(p)

        return cb

    def _window(self, event) -> None:
        self.ctl.set_window(self.level.value, self.width.value)

    def _reset_window(self, event) -> None:
        self.ctl.reset_window()

    def _show(self, plane: str):
        return lambda event: self.ctl.set_plane_visible(plane, event.target.value)

    def refresh(self, topics: set[str]) -> None:
        app = self.app
        if topics & {"all", "view"}:
            st = self.ctl.settings
            self.skin.value = st.skin_opacity
            self.follow.value = st.follow
        if topics & {"all", "slices"}:
            p = app.slices.point_mm
            for plane, ax in SLIDER_AXIS.items():
                self.sliders[plane].value = float(np.round(p[ax]))
            self.level.value = float(np.clip(app.slices.window.level, self.level.min, self.level.max))
            self.width.value = float(np.clip(app.slices.window.width, self.width.min, self.width.max))
            for pl, img in self.images.items():
                img.image = app.slices.images[pl]
                self.show[pl].value = app.slices.visible[pl]
            val = float(app.sampler.volume.sample(p[None])[0])
            self.readout.content = f"Crosshair at ({p[0]:.1f}, {p[1]:.1f}, {p[2]:.1f}) mm, intensity {val:.3g}. Axial and coronal: subject's right on the right."
        if topics & {"all", "slices", "plan", "tool"}:
            img = self.ctl.along_tool_image()
            self.along.visible = img is not None
            if img is not None:
                self.along.image = img
