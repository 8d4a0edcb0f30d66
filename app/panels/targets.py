"""Targets: click on the cortex or skin to place a target, click again for the entry point;
set the coil angle; rename, delete. Hits are computed in Python from the click ray."""

from __future__ import annotations

import numpy as np

from stimnav.planning.plan.planner import GridRequest, PathRequest

MODES = ("target on cortex", "target on skin", "entry on skin", "off")


class TargetsPanel:
    def __init__(self, ui) -> None:
        self.ui = ui
        app = self.app = ui.app
        self.ctl = app.targets
        self.plan = app.plan
        gui = ui.gui
        with gui.add_folder("Targets", expand_by_default=True):
            # Without a brain surface there is no cortex to put a target on: only entries.
            self.modes = MODES if "cortex" in app.meshes else ("entry on skin", "off")
            self.mode = gui.add_dropdown("Click places", self.modes, initial_value=self.modes[0])
            self.table = gui.add_markdown("")
            self.select = ui.on(gui.add_dropdown("Selected", ("(none)",), initial_value="(none)"), self._select)
            self.name = gui.add_text("Name", "")
            self.rename = ui.on(gui.add_button("Rename"), self._rename)
            self.angle = ui.on(gui.add_slider("Coil angle (deg)", -180.0, 180.0, 1.0, 0.0), self._angle)
            self.delete = ui.on(gui.add_button("Delete target", color="red"), self._delete)
            self.plan_button = ui.on(gui.add_button("Plan tool poses", color="green"), self._plan)
            self.plan_info = gui.add_markdown("")
        with gui.add_folder("Grid and path", expand_by_default=False):
            self.grid_rows = gui.add_number("Grid rows", 3, min=1, max=15, step=1)
            self.grid_cols = gui.add_number("Grid columns", 3, min=1, max=15, step=1)
            self.grid_spacing = gui.add_number("Grid spacing (mm)", 10.0, min=1.0, max=40.0, step=0.5)
            self.grid_button = ui.on(gui.add_button("Plan a grid around the selected target"), self._grid)
            self.path_spacing = gui.add_number("Path spacing (mm)", 5.0, min=0.5, max=40.0, step=0.5)
            self.path_freq = gui.add_number("Pulse frequency (Hz)", 1.0, min=0.01, max=100.0, step=0.1)
            self.path_pulses = gui.add_number("Pulses per point", 1, min=1, max=1000, step=1)
            self.path_button = ui.on(gui.add_button("Plan a path through the targets (coil)", disabled=app.tool != "coil"), self._path)

    # --- clicks -------------------------------------------------------------------------
    def on_click(self, origin: np.ndarray, direction: np.ndarray) -> None:
        ctl = self.ctl
        mode = self.mode.value
        if mode == "off":
            return
        self.ui.require_control()  # a click that places or moves a target changes the session
        role = "cortex" if mode == "target on cortex" else "skin"
        p = ctl.hit(role, origin, direction)
        if p is None:
            self.ui.notify("Missed", f"the click did not hit the {role}; click on the {role} surface", color="yellow", seconds=4)
            return
        if mode == "entry on skin":
            sel = ctl.selected
            if sel is None:
                raise ValueError("no target selected: place a target first, then click the entry point")
            ctl.set_entry(sel, p)
            nxt = "target on cortex" if ctl.target(sel).surface == "cortex" else "target on skin"
            self.mode.value = nxt if nxt in self.modes else "off"
            self.ui.notify("Entry set", f"{sel}: entry at ({p[0]:.1f}, {p[1]:.1f}, {p[2]:.1f}) mm", seconds=4)
        elif role == "skin":
            # A click on the scalp means "stimulate under here": the target is the nearest
            # cortex below the scalp point, and the scalp point is its entry.
            q = ctl.under_scalp(p)
            t = ctl.add(q, surface="skin", entry_mm=p)
            self.ui.notify("Target added", f"{t.name}: cortex at ({q[0]:.1f}, {q[1]:.1f}, {q[2]:.1f}) mm under the scalp point ({p[0]:.1f}, {p[1]:.1f}, {p[2]:.1f}) mm", seconds=4)
        else:
            t = ctl.add(p, surface=role)
            self.mode.value = "entry on skin"
            self.ui.notify("Target added", f"{t.name} on the {role} at ({p[0]:.1f}, {p[1]:.1f}, {p[2]:.1f}) mm; click the skin for its entry point (optional)", seconds=4)

    # --- editing ------------------------------------------------------------------------
    def _select(self, event) -> None:
        v = self.select.value
        self.ctl.select(None if v == "(none)" else v)

    def _rename(self, event) -> None:
        self.ctl.rename(self.ctl.require_selected(), self.name.value)

    def _angle(self, event) -> None:
        self.ctl.set_angle(self.ctl.require_selected(), float(self.angle.value))

    def _plan(self, event) -> None:
        plan = self.plan.build()
        bad = [p.target for p in plan.poses if p.reach is not None and not p.reach.reachable]
        msg = f"{len(plan.poses)} tool poses planned" + (f"; unreachable for {self.app.robot.name}: {', '.join(bad)}" if bad else "")
        self.ui.notify("Plan ready", msg, color="yellow" if bad else "green")

    def _grid(self, event) -> None:
        sel = self.ctl.require_selected()
        g = GridRequest(int(self.grid_rows.value), int(self.grid_cols.value), float(self.grid_spacing.value), seed=sel)
        plan = self.plan.build(grid=g)
        n = sum(1 for p in plan.poses if p.source == "grid")
        self.ui.notify("Grid planned", f"{n} grid poses around {sel}", color="green")

    def _path(self, event) -> None:
        p = PathRequest(float(self.path_spacing.value), float(self.path_freq.value), int(self.path_pulses.value))
        spec = self.plan.build(path=p).path
        self.ui.notify("Path planned", f"{spec.length_mm:.0f} mm at {spec.speed_mm_s:.2f} mm/s, {spec.duration_s:.0f} s", color="green")

    def _delete(self, event) -> None:
        self.ctl.delete(self.ctl.require_selected())

    def refresh(self, topics: set[str]) -> None:
        if not topics & {"all", "targets", "registration", "plan"}:
            return
        targets, selected = self.ctl.targets, self.ctl.selected
        rows = ["| | name | placed | x, y, z (mm) | entry | depth (mm) | angle | TRE (mm) |", "|---|---|---|---|---|---|---|---|"]
        tre = self.app.registration.predicted_tre()
        for t in targets:
            p = t.point_mm
            mark = "▶" if t.name == selected else ""
            e = "yes" if t.entry_mm else "—"
            depth = f"{np.linalg.norm(np.subtract(t.entry_mm, p)):.1f}" if t.entry_mm else "—"  # scalp entry to target
            tr = f"{tre[t.name]:.2f}" if t.name in tre else "—"
            placed = {"skin": "under scalp", "cortex": "on cortex"}.get(t.surface, "from file")
            rows.append(f"| {mark} | {t.name} | {placed} | {p[0]:.1f}, {p[1]:.1f}, {p[2]:.1f} | {e} | {depth} | {t.angle_deg:.0f}° | {tr} |")
        if not targets:
            rows.append("| | *no targets yet: click on the head* | | | | | | |")
        self.table.content = "\n".join(rows)
        names = tuple(t.name for t in targets) or ("(none)",)
        self.select.options = names
        self.select.value = selected if selected in names else names[0]
        if selected:
            t = self.ctl.target(selected)
            self.name.value = t.name
            self.angle.value = float(np.clip(t.angle_deg, -180, 180))
        self.rename.disabled = self.delete.disabled = self.angle.disabled = selected is None
        self.plan_button.disabled = not targets
        self.plan_info.content = self._plan_text(selected)

    def _plan_text(self, sel: str | None) -> str:
        if self.plan.plan is None:
            return "No plan yet: place targets, then *Plan tool poses*."
        pose = self.plan.pose_for(sel) if sel else None
        if pose is None:
            return f"The plan has no pose for {sel}: plan again." if sel else ""
        r = pose.residuals
        T = np.asarray(pose.image_from_tool)
        bits = [f"**{sel}**: tool at ({T[0, 3]:.1f}, {T[1, 3]:.1f}, {T[2, 3]:.1f}) mm, axis ({T[0, 2]:.2f}, {T[1, 2]:.2f}, {T[2, 2]:.2f})"]
        for label, v in (("depth", r.depth_mm), ("scalp gap", r.scalp_gap_mm), ("normal angle", r.normal_angle_deg), ("standoff", r.standoff_mm),
                         ("focus to target", r.focus_to_target_mm), ("skin incidence", r.incidence_skin_deg)):
            if v is not None:
                bits.append(f"{label} {v:.1f}{'°' if 'angle' in label or 'incidence' in label else ' mm'}")
        if pose.reach is not None:
            bits.append(f"{pose.reach.robot}: {'reachable' if pose.reach.reachable else pose.reach.status.replace('_', ' ') + ' — ' + pose.reach.message}")
        bits += [f"⚠ {w}" for w in pose.warnings]
        return "; ".join(bits)
