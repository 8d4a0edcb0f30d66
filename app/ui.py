"""One browser's GUI: the panels of `app.panels.PANELS`, in the order a session runs, bound
to the shared session through the app's controllers.

Callbacks from the browser carry `event.client`; programmatic refreshes (value set from
Python) carry `client=None` and are ignored, so a refresh never loops back into the session
(`app.panel_host.from_user`).
"""

from __future__ import annotations

import traceback
from typing import TypeVar

import numpy as np
import viser

from stimnav.app.panel_host import PanelHost
from stimnav.app.panels import PANELS
from stimnav.app.panels.subject import SubjectPanel
from stimnav.app.panels.targets import TargetsPanel
from stimnav.app.upload_gate import install_upload_gate

P = TypeVar("P")


class ClientUI(PanelHost):
    def __init__(self, app, client: viser.ClientHandle) -> None:  # app: the StimnavApp that serves this browser
        super().__init__(client, app.internal_errors, control=app.control)
        self.app = app
        self.sections: list = []
        with client.atomic():
            for build in PANELS:
                panel = build(self)
                if panel is not None:  # a panel's factory returns None when this app has no use for it
                    self.sections.append(panel)
        install_upload_gate(self)
        self.refresh({"all"})

    def find(self, cls: type[P]) -> P | None:
        """This browser's panel of that class (built before the caller), or None."""
        return next((s for s in self.sections if isinstance(s, cls)), None)

    def refresh(self, topics: set[str]) -> None:
        self._refresh_panels(topics)
        # After the panels: a viewer's widgets that change the session stay disabled whatever
        # a panel set; when control is released they are enabled and the panels redraw theirs.
        if self.apply_control_view():
            self._refresh_panels({"all"})

    def _refresh_panels(self, topics: set[str]) -> None:
        for s in self.sections:
            try:
                s.refresh(topics)
            except Exception as e:  # a bug in a panel must not take the others down
                if self.client.client_id not in self.app.server.get_clients():
                    # the browser left mid-refresh: viser dropped it and removed its widgets
                    # before our disconnect callback runs, so a refresh already under way
                    # finds them gone; nothing of it is left to draw
                    return
                traceback.print_exc()
                self.app.internal_errors.append(f"{type(s).__name__}.refresh: {type(e).__name__}: {e}")

    def on_scene_click(self, origin: np.ndarray, direction: np.ndarray) -> None:
        targets = self.find(TargetsPanel)
        if targets is None:
            return
        try:
            subject = self.find(SubjectPanel)
            if subject is not None and subject.on_click(origin, direction):  # placing a landmark takes the click
                return
            targets.on_click(origin, direction)
        except (ValueError, PermissionError) as e:
            self.notify("Cannot place that", str(e), color="red")


__all__ = ["ClientUI"]
