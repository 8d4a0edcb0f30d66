"""Robot: choose the robot, see which planned poses it reaches and in what posture; move it
(open loop, closed loop with the tracker, follow the head, contact) when you hold control."""

from __future__ import annotations


class RobotPanel:
    def __init__(self, ui) -> None:
        self.ui = ui
        app = self.app = ui.app
        gui = ui.gui
        from robots.registry import ROBOTS, list_robots

        names = tuple(n for n in list_robots() if ROBOTS[n].tool == app.tool) or (app.robot_name,)
        with gui.add_folder("Robot", expand_by_default=False):
            self.choice = ui.on(gui.add_dropdown("Robot", names, initial_value=app.robot_name), self._choose)
            self.title = gui.add_markdown("")
            self.reach = gui.add_markdown("")
            self.posture = ui.on(gui.add_button("Show posture for the selected target"), self._posture)
            self.posture_text = gui.add_markdown("")

    def _choose(self, event) -> None:
        self.app.set_robot(self.choice.value)

    def _posture(self, event) -> None:
        sel = self.app.session.state.selected
        if sel is None:
            raise ValueError("no target selected")
        self.posture_text.content = self.app.robot.preview(sel)

    def refresh(self, topics: set[str]) -> None:
        if not topics & {"all", "robot", "plan", "targets", "registration"}:
            return
        app = self.app
        self.choice.value = app.robot_name
        r = app.robot_model()
        self.title.content = f"**{r.title}** — {r.dof} joints ({', '.join(f'{j.name} [{j.unit}]' for j in r.joints)}), task: {r.task.replace('_', ' + ')}"
        plan = app.plan.plan
        if plan is None:
            self.reach.content = "Reachability: plan the tool poses first."
            return
        rows = ["| pose | reachable | why |", "|---|---|---|"]
        for p in plan.poses:
            if p.reach is None:
                rows.append(f"| {p.target} | — | not checked |")
            else:
                why = "" if p.reach.reachable else f"{p.reach.status.replace('_', ' ')}: {p.reach.message}"
                rows.append(f"| {p.target} | {'yes' if p.reach.reachable else '**no**'} ({p.reach.robot}) | {why} |")
        self.reach.content = "\n".join(rows)
