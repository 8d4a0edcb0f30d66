"""Named targets: a 10-10 position picked from a list, MNI coordinates typed or pasted, the
presets (Beam F3, the M1 hand knob) and "N cm anterior of the selected target". Each becomes
an ordinary session target (cortex point + scalp entry, as a click on the skin makes), so it
plans like a clicked one. The computations are `planning.targets.named`; this only wires them."""

from __future__ import annotations

import numpy as np

from stimnav.planning.targets.eeg import SUBSET_10_20, position_names
from stimnav.planning.targets.named import anterior_of, eeg_target, mni_target, parse_mni, preset_target, target_at_scalp

SHOW = ("off", "10-20", "10-10")
PRESETS = {"Beam F3 (Beam 2009)": "beam-f3", "M1 hand knob (MNI -37, -21, 58)": "m1-hand"}


class NamedTargetsPanel:
    def __init__(self, ui) -> None:
        self.ui = ui
        self.app = ui.app
        self.ctl = ui.app.targets
        gui = ui.gui
        with gui.add_folder("Named targets", expand_by_default=True):
            names = position_names()
            self.position = gui.add_dropdown("10-10 position", names, initial_value="F3")
            self.add_position = ui.on(gui.add_button("Add position"), self._add_position)
            self.mni = gui.add_text("MNI x, y, z (mm)", "-38, 44, 26", hint="one point, or several separated by ';'")
            self.add_mni = ui.on(gui.add_button("Add MNI target(s)"), self._add_mni)
            self.preset = gui.add_dropdown("Preset", tuple(PRESETS), initial_value=tuple(PRESETS)[0])
            self.add_preset = ui.on(gui.add_button("Add preset"), self._add_preset)
            self.anterior_cm = gui.add_number("Anterior (cm)", 5.0, min=0.5, max=15.0, step=0.5)
            self.add_anterior = ui.on(gui.add_button("Add anterior of the selected target"), self._add_anterior)
            self.show = ui.on(gui.add_dropdown("Show positions on the head", SHOW, initial_value="off"), self._show, read_only=True)
            self.info = gui.add_markdown("")

    # --- actions ------------------------------------------------------------------------
    def _add(self, t) -> None:
        """A named target into the session: its cortex point, with the scalp point as entry."""
        app = self.app
        if t.cortex_mm is None:
            raise ValueError(f"subject {app.subject.name!r} has no cortex surface: a named target needs one to aim at")
        name = self._free_name(t.name)
        self.ctl.add(t.cortex_mm, surface="skin", name=name, entry_mm=t.entry_mm)
        axis = "—" if t.axis_depth_mm is None else f"{t.axis_depth_mm:.1f} mm"
        text = f"**{name}** ({t.source}): scalp to cortex {t.depth_mm:.1f} mm nearest, {axis} along the coil axis"
        m = t.extra.get("measurements")
        if m:
            text += (f"; Beam 2009 from NI {m['nasion_inion_mm']:.0f}, TT {m['tragus_tragus_mm']:.0f}, HC {m['circumference_mm']:.0f} mm"
                     f" (X {m['x_mm']:.0f}, Y {m['y_mm']:.0f} mm), {t.extra['to_eeg_f3_mm']:.1f} mm from the 10-10 F3")
        self.info.content = text
        self.ui.notify("Target added", f"{name}: depth {t.depth_mm:.1f} mm", seconds=4)

    def _free_name(self, base: str) -> str:
        names = {t.name for t in self.ctl.targets}
        if base not in names:
            return base
        k = 2
        while f"{base}-{k}" in names:
            k += 1
        return f"{base}-{k}"

    def _add_position(self, event) -> None:
        self._add(eeg_target(self.app.subject, self.position.value))

    def _add_mni(self, event) -> None:
        points = parse_mni(self.mni.value)
        if not points:
            raise ValueError("type an MNI point as x, y, z in mm (several separated by ';')")
        targets = [mni_target(self.app.subject, xyz, f"MNI {' '.join(f'{v:g}' for v in xyz)}") for _, xyz in points]
        for t in targets:  # all checked before any is added
            self._add(t)

    def _add_preset(self, event) -> None:
        self._add(preset_target(self.app.subject, PRESETS[self.preset.value]))

    def _add_anterior(self, event) -> None:
        app = self.app
        sel = self.ctl.selected
        if sel is None:
            raise ValueError("no target selected: select the target to measure from (e.g. the motor hotspot)")
        t = self.ctl.target(sel)
        scalp = np.asarray(t.entry_mm if t.entry_mm else t.point_mm, float)
        if not t.entry_mm:  # a target on the cortex: start from the scalp point nearest it
            q, _, _ = app.subject.skin.nearest.on_surface(scalp[None])
            scalp = q[0]
        base = target_at_scalp(app.subject, sel, scalp, "session")
        self._add(anterior_of(app.subject, base, 10.0 * float(self.anterior_cm.value)))

    def _show(self, event) -> None:
        self.ctl.show_eeg(None if self.show.value == "off" else self.show.value)

    def refresh(self, topics: set[str]) -> None:
        if not topics & {"all", "targets"}:
            return
        self.add_anterior.disabled = self.ctl.selected is None


__all__ = ["NamedTargetsPanel", "SUBSET_10_20"]
