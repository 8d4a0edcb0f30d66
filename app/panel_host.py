"""What a panel needs from one browser, apart from the app: its GUI and scene, `on` (the
app's rules for callbacks) and `notify`. Kept apart from `app.ui` (which imports every panel)
so that a panel can use it without an import cycle."""

from __future__ import annotations

import traceback
from typing import Callable

import viser

from stimnav.app.uploads import UploadError


def from_user(fn: Callable) -> Callable:
    """Wrap a GUI callback: ignore programmatic updates (a value set from Python carries
    `event.client = None`, so a refresh never loops back); turn bad input and refusals
    (`ValueError`, `PermissionError`, e.g. `ControlError`) into a notification; record a bug
    in the host's `errors` and say so in the page, keeping the server up."""

    def cb(event) -> None:
        if event.client is None:
            return
        ui = cb.ui  # type: ignore[attr-defined]
        try:
            fn(event)
        except (ValueError, PermissionError) as e:
            ui.notify("Upload refused" if isinstance(e, UploadError) else "Cannot do that", str(e), color="red")
        except Exception as e:  # a bug: say so in the page, keep the server alive
            traceback.print_exc()
            ui.errors.append(f"{type(e).__name__}: {e}")
            ui.notify("Internal error", f"{type(e).__name__}: {e}", color="red")

    return cb


class PanelHost:
    """One browser as its panels see it."""

    def __init__(self, client: viser.ClientHandle, errors: list[str]) -> None:
        self.client = client
        self.gui = client.gui
        self.errors = errors
        self.notices: list[tuple[str, str]] = []  # (title, body) of every notification sent, newest last

    def on(self, handle, fn: Callable):
        """Bind a user-triggered callback to a GUI handle (click for buttons, upload for
        upload buttons, update else: sliders, dropdowns, transform controls)."""
        cb = from_user(fn)
        cb.ui = self  # type: ignore[attr-defined]
        if isinstance(handle, viser.GuiButtonHandle):
            handle.on_click(cb)
        elif isinstance(handle, viser.GuiUploadButtonHandle):
            handle.on_upload(cb)
        else:
            handle.on_update(cb)
        return handle

    def notify(self, title: str, body: str, color: str = "blue", seconds: float | None = 8.0) -> None:
        self.notices.append((title, body))
        self.client.add_notification(title, body, color=color, auto_close_seconds=seconds)

    @property
    def client_id(self) -> int:
        return self.client.client_id
