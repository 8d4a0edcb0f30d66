"""Robot: choose the robot, see which planned poses it reaches and in what posture; move it
(open loop, closed loop with the tracker, follow the head, contact) when you hold control."""

from __future__ import annotations

import numpy as np

from stimnav.app.controllers.control import Control
from stimnav.app.controllers.run import HEAD_MOTIONS, TRACKERS


class RobotPanel:
    def __init__(self, ui) -> None:
        self.ui = ui
        app = self.app = ui.app
        self.robot, self.run, self.plan = app.robot, app.run, app.plan
        self.control: Control = app.control
        gui = ui.gui
        names = self.robot.choices()
        with gui.add_folder("Robot", expand_by_default=False):
            self.choice = ui.on(gui.add_dropdown("Robot", names, initial_value=self.robot.name), self._choose)
            self.title = gui.add_markdown("")
            self.reach = gui.add_markdown("")
            self.posture = ui.on(gui.add_button("Show posture for the selected target"), self._posture)
            self.posture_text = gui.add_markdown("")
            self.open_loop = ui.on(gui.add_button("Move open loop", color="blue"), self._move("open_loop"))
            self.closed_loop = ui.on(gui.add_button("Correct closed loop", color="green"), self._move("closed_loop"))
            self.follow = ui.on(gui.add_button("Follow the head"), self._move("follow_head"))
            self.contact = ui.on(gui.add_button("Make contact (force control)", visible=app.tool == "coil"), self._move("contact"))
            self.release_contact = ui.on(gui.add_button("Release contact", visible=app.tool == "coil"), self._move("release"))
            self.head_motion = gui.add_dropdown("Simulated head motion", HEAD_MOTIONS, initial_value="none")
            self.apply_motion = ui.on(gui.add_button("Start this head motion"), self._head_motion)
            self.tracker = ui.on(gui.add_dropdown("Simulated tracker", tuple(TRACKERS), initial_value=self.run.tracker_name),
                                 self._tracker)
            self.predict = ui.on(gui.add_checkbox("Predict the head over the latency", initial_value=self.run.predict),
                                 self._tracker)
            self.reset = ui.on(gui.add_button("Reset stop", color="orange"), self._reset)
            self.live = gui.add_markdown("")
            self.plot = gui.add_uplot(
                data=(np.zeros(1), np.zeros(1), np.zeros(1)),
                series=(
                    {"label": "t (s)"},
                    {"label": "position error (mm)", "stroke": "#d62728", "width": 2, "scale": "mm"},
                    {"label": "angle error (deg)", "stroke": "#1f77b4", "width": 2, "scale": "deg"},
                ),
                scales={"x": {"time": False}, "mm": {"auto": True}, "deg": {"auto": True}},
                axes=({}, {"scale": "mm", "label": "mm"}, {"scale": "deg", "side": 1, "label": "deg", "grid": {"show": False}}),
                title="Positioning error",
                aspect=1.6,
            )
            self.force_plot = gui.add_uplot(
                data=(np.zeros(1), np.zeros(1)),
                series=({"label": "t (s)"}, {"label": "force (N)", "stroke": "#2ca02c", "width": 2}),
                scales={"x": {"time": False}},
                title="Contact force",
                aspect=2.5,
                visible=False,
            )
            self.compare = gui.add_markdown("")

    def _move(self, kind: str):
        def cb(event) -> None:
            self.control.require(self.ui.client_id)
            self.run.start(kind, self.app.targets.require_selected())
            self.app.refresh("run", "robot")

        return cb

    def _head_motion(self, event) -> None:
        self.control.require(self.ui.client_id)
        self.run.set_head_motion(self.head_motion.value)

    def _tracker(self, event) -> None:
        self.control.require(self.ui.client_id)
        self.run.set_tracker(self.tracker.value, self.predict.value)

    def _reset(self, event) -> None:
        self.control.require(self.ui.client_id)
        self.run.reset(f"browser {self.ui.client_id}")
        self.app.refresh("run", "robot")

    def _choose(self, event) -> None:
        self.robot.choose(self.choice.value)

    def _posture(self, event) -> None:
        self.posture_text.content = self.robot.preview(self.app.targets.require_selected())

    def _refresh_run(self) -> None:
        run = self.run
        holds = self.control.holds(self.ui.client_id)
        st = run.state()
        busy = st is not None and st["busy"]
        for b in (self.open_loop, self.closed_loop, self.follow, self.contact, self.release_contact, self.apply_motion, self.reset,
                  self.tracker, self.predict):
            b.disabled = not holds
        for b in (self.open_loop, self.closed_loop, self.follow, self.contact, self.release_contact):
            b.disabled = (not holds) or busy
        if not holds:
            self.live.content = "*View only: take control (top of the panel) to move the robot.*"
        if st is None:
            if holds:
                self.live.content = "Ready: select a planned target and move."
            return
        e = run.last
        lines = [f"t = {st['t']:.1f} s · supervisor **{st['state']}**" + (f" ({st['stop_reason']})" if st["stop_reason"] else "")]
        if st["busy"]:
            lines.append(f"{st['move']} → {st['target']}")
        lat = run.latency_ms()
        if lat is not None:
            lines.append(f"tracker frame → command: {lat['mean']:.1f} ms mean, {lat['max']:.1f} ms max "
                         f"({lat['commands_hz']:.0f} commands/s; {run.tracker_name}, prediction {'on' if run.predict else 'off'})")
        if e:
            lines.append(f"**positioning error {e['positioning_mm']:.2f} mm**, {e['positioning_deg']:.2f}° (true tool vs target through the registration)")
            if e.get("measured_mm") is not None:
                lines.append(f"measured by the tracker (30-frame mean): {e['measured_mm']:.2f} mm, {e['measured_deg']:.2f}°")
            lines.append(f"true error incl. registration: {e['true_mm']:.2f} mm · force {e['force_n']:.2f} N")
        self.live.content = "\n\n".join(lines) if holds else self.live.content + "\n\n" + "\n\n".join(lines)
        a = run.series.arrays()
        if len(a["t"]) > 1:
            self.plot.data = (a["t"], a["position_mm"], a["angle_deg"])
            has_force = np.isfinite(a["force_n"]).any()
            self.force_plot.visible = bool(has_force)
            if has_force:
                self.force_plot.data = (a["t"], np.nan_to_num(a["force_n"]))
        rows = run.summary
        if rows:
            out = ["| move | target | positioning (mm) | angle (°) | measured (mm) | true (mm) |", "|---|---|---|---|---|---|"]
            for r in rows[-8:]:
                m = r.get("measured_mm")
                out.append(
                    f"| {r['move']}{'' if r['ok'] else ' (failed)'} | {r['target']} | {r.get('positioning_mm', float('nan')):.2f} | "
                    f"{r.get('positioning_deg', float('nan')):.2f} | {'—' if m is None else f'{m:.2f}'} | {r.get('true_mm', float('nan')):.2f} |"
                )
            self.compare.content = "**Open vs closed loop** (final errors of each move)\n\n" + "\n".join(out)

    def refresh(self, topics: set[str]) -> None:
        if topics & {"all", "run", "control", "robot"}:
            self._refresh_run()
        if not topics & {"all", "robot", "plan", "targets", "registration"}:
            return
        self.choice.value = self.robot.name
        r = self.robot.model
        self.title.content = f"**{r.title}** — {r.dof} joints ({', '.join(f'{j.name} [{j.unit}]' for j in r.joints)}), task: {r.task.replace('_', ' + ')}"
        plan = self.plan.plan
        if plan is None:
            self.reach.content = "Reachability: plan the tool poses first."
            return
        rows = ["| pose | reachable | why |", "|---|---|---|"]
        for p in plan.poses:
            if p.reach is None:
                rows.append(f"| {p.target} | — | register the head first |")
            else:
                why = "" if p.reach.reachable else f"{p.reach.status.replace('_', ' ')}: {p.reach.message}"
                rows.append(f"| {p.target} | {'yes' if p.reach.reachable else '**no**'} ({p.reach.robot}) | {why} |")
        self.reach.content = "\n".join(rows)
