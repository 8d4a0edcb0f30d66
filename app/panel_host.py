"""What a panel needs from one browser, apart from the app: its GUI and scene, `on` (the
app's rules for callbacks) and `notify`. Kept apart from `app.ui` (which imports every panel)
so that a panel can use it without an import cycle.

Control is the default: a callback bound with `ui.on(handle, fn)` changes the shared session
(every browser sees it), so it is refused while another browser holds control, and its
widget is disabled in that browser. Only what changes this browser's own view is bound with
`read_only=True` (camera, slices, visibility, which panel is open). Moving the robot needs
more than that: the callback itself calls `app.control.require` (hold control, not only
"nobody else holds it"). With nobody holding control every browser may change the session,
as a single operator does without pressing 'Take control'.
"""

from __future__ import annotations

import traceback
from typing import Callable

import viser

from stimnav.app.controllers.control import Control, ControlError
from stimnav.app.uploads import UploadError


def from_user(fn: Callable, needs_control: bool = False) -> Callable:
    """Wrap a GUI callback: ignore programmatic updates (a value set from Python carries
    `event.client = None`, so a refresh never loops back); refuse it from a viewer when it
    `needs_control`; turn bad input and refusals (`ValueError`, `PermissionError`, e.g.
    `ControlError`) into a notification; record a bug in the host's `errors` and say so in
    the page, keeping the server up."""

    def cb(event) -> None:
        if event.client is None:
            return
        ui = cb.ui  # type: ignore[attr-defined]
        try:
            if needs_control:
                ui.require_control()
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

    def __init__(self, client: viser.ClientHandle, errors: list[str], control: Control | None = None) -> None:
        self.client = client
        self.gui = client.gui
        self.errors = errors
        self.control = control
        self.notices: list[tuple[str, str]] = []  # (title, body) of every notification sent, newest last
        self.guarded: list = []  # handles whose callback needs control
        self._forced: list = []  # those this host disabled because another browser holds control
        self.upload_rules: dict[str, tuple[str, float | None, bool]] = {}  # upload uuid -> (label, MB bound, needs control)

    def on(self, handle, fn: Callable, read_only: bool = False, max_upload_mb: float | None = None):
        """Bind a user-triggered callback to a GUI handle (click for buttons, upload for
        upload buttons, update else: sliders, dropdowns, transform controls). Unless
        `read_only`, it changes the shared session and needs control (module docstring).
        An upload button's `max_upload_mb` is checked against the size the browser announces,
        before any byte is kept (app.upload_gate)."""
        cb = from_user(fn, needs_control=not read_only and self.control is not None)
        cb.ui = self  # type: ignore[attr-defined]
        if not read_only:
            self.guarded.append(handle)
        if isinstance(handle, viser.GuiUploadButtonHandle):
            self.upload_rules[handle._impl.uuid] = (handle.label, max_upload_mb, not read_only)
        if isinstance(handle, viser.GuiButtonHandle):
            handle.on_click(cb)
        elif isinstance(handle, viser.GuiUploadButtonHandle):
            handle.on_upload(cb)
        else:
            handle.on_update(cb)
        return handle

    def upload_refusal(self, uuid: str, size_bytes: int) -> str | None:
        """Why an upload announced at `size_bytes` is refused before its transfer, or None."""
        rule = self.upload_rules.get(uuid)
        if rule is None:
            return None
        label, limit_mb, needs_control = rule
        if needs_control and self.viewing():
            return (f"this browser does not hold control of the robot and the session (browser {self.control.holder} does), "
                    "so it cannot upload; ask them to press 'Release control', then press 'Take control'")
        if limit_mb is not None and size_bytes > limit_mb * 1e6:
            return (f"the file is {size_bytes / 1e6:.1f} MB, over the {limit_mb:g} MB limit for "
                    f"'{label}'; send a smaller file (it was refused before its transfer)")
        return None

    def viewing(self) -> bool:
        """Another browser holds control: this one watches."""
        c = self.control
        return c is not None and c.holder is not None and c.holder != self.client_id

    def require_control(self) -> None:
        if self.viewing():
            raise ControlError(
                f"this browser does not hold control of the robot and the session (browser {self.control.holder} does), "
                "so it only views; ask them to press 'Release control', then press 'Take control'"
            )

    def apply_control_view(self) -> bool:
        """Disable the guarded widgets while another browser holds control; enable again those
        disabled here when it no longer does. True when some were enabled again (the panels
        then redraw their own disabled states)."""
        if self.viewing():
            for h in self.guarded:
                if not getattr(h, "disabled", True) and not getattr(getattr(h, "_impl", None), "removed", False):
                    h.disabled = True
                    self._forced.append(h)
            return False
        if not self._forced:
            return False
        for h in self._forced:
            if not getattr(getattr(h, "_impl", None), "removed", False):
                h.disabled = False
        self._forced = []
        return True

    def notify(self, title: str, body: str, color: str = "blue", seconds: float | None = 8.0) -> None:
        self.notices.append((title, body))
        self.client.add_notification(title, body, color=color, auto_close_seconds=seconds)

    @property
    def client_id(self) -> int:
        return self.client.client_id
