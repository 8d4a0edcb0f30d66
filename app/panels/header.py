"""Top of the panel: who controls the robot, take/release, and the always-visible STOP."""

from __future__ import annotations


class HeaderPanel:
    def __init__(self, ui) -> None:
        self.ui = ui
        gui = ui.gui
        app = ui.app
        self.stop = ui.on(gui.add_button("STOP", color="red", icon=None, hint="Stop the robot now (any browser may stop it)"), self._stop, read_only=True)
        self.status = gui.add_markdown("")
        self.take = ui.on(gui.add_button("Take control", color="green"), self._take, read_only=True)
        self.release = ui.on(gui.add_button("Release control", color="gray"), self._release, read_only=True)
        self.app = app
        self.control = app.control

    def _stop(self, event) -> None:
        self.app.stop_robot(reason=f"STOP pressed in browser {self.ui.client_id}")

    def _take(self, event) -> None:
        if not self.control.take(self.ui.client_id):
            raise PermissionError(f"browser {self.control.holder} holds control; ask them to release it")
        self.app.session.record("control_taken", client_id=self.ui.client_id)
        self.app.refresh("control")

    def _release(self, event) -> None:
        if self.control.release(self.ui.client_id):
            self.app.session.record("control_released", client_id=self.ui.client_id)
        self.app.refresh("control")

    def refresh(self, topics: set[str]) -> None:
        if not topics & {"all", "control", "robot", "run"}:
            return
        app = self.app
        holder = self.control.holder
        me = self.ui.client_id
        if holder == me:
            who = "**you** hold control"
        elif holder is None:
            who = "nobody holds control"
        else:
            who = f"browser {holder} holds control (you view)"
        self.status.content = f"**{app.subject.name}** · robot **{app.robot.name}** ({app.tool}) · {who} · {app.robot.status_text()}"
        self.take.visible = holder != me
        self.take.disabled = holder is not None and holder != me
        self.release.visible = holder == me
