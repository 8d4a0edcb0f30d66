"""The tele-operation panel under the app's control rules, in two real browsers (Debian's
chromium via Playwright, the shared harness): the browser holding control drives the
najafi2009 wrist and resets a stop; a second browser sees the controls disabled and no
handle, and a call it forces anyway is refused with a notification. Waits are on events
(page selectors and functions, server state), never fixed sleeps."""

from __future__ import annotations

import time

import numpy as np
import pytest
from viser import GuiEvent
from viser._scene_handles import TransformControlsEvent

from stimnav.app.panels.teleop import TeleopPanel
from tests.app_harness import browser, open_page, running_app, shot, wait_frames, wait_notification  # noqa: F401

pytestmark = [pytest.mark.browser, pytest.mark.slow]


@pytest.fixture(scope="module")
def app(tmp_path_factory):
    yield from running_app(tmp_path_factory, "teleop-app", robot="najafi2009")


def _panel(ui) -> TeleopPanel:
    return next(s for s in ui.sections if isinstance(s, TeleopPanel))


def _button_disabled(page, label: str) -> bool:
    return page.evaluate(
        "l => { const b = [...document.querySelectorAll('button')].filter(b => b.textContent.trim() === l && b.offsetParent);"
        " return b.length > 0 && b.every(x => x.disabled); }", label)


def _force(ui, handle) -> None:
    """What a tampered page could send (the browser itself never sends a disabled control's
    event): the control's event from that browser, run through the callbacks viser would run."""
    for cb in list(handle._impl.update_cb):
        cb(GuiEvent(ui.client, ui.client_id, handle))


def _wait(cond, timeout: float = 20.0, what: str = "") -> None:
    t0 = time.monotonic()
    while not cond():
        if time.monotonic() - t0 > timeout:
            raise TimeoutError(what)
        time.sleep(0.02)


def _refused(page, ui, n_before: int) -> None:
    """The server told that browser no (one more "Cannot do that"), and its page shows it."""
    _wait(lambda: sum(t == "Cannot do that" and "does not hold control" in b for t, b in ui.notices) > n_before,
          what="no refusal was sent")
    wait_notification(page, "does not hold control of the robot")


def _n_refusals(ui) -> int:
    return sum(t == "Cannot do that" and "does not hold control" in b for t, b in ui.notices)


def _drag_from(panel: TeleopPanel, tip_mm) -> None:
    """What viser does when that browser drags its handle: set the pose, run its callbacks."""
    h = panel.handle
    h._impl.position = np.asarray(tip_mm, float)
    for cb in list(h._impl_aux.update_cb):
        cb(TransformControlsEvent(panel.ui.client, panel.ui.client_id, h, "update"))


def test_second_browser_can_neither_move_the_wrist_nor_reset_a_stop(app, browser):
    station = app.teleop
    assert station is not None
    p1, ui1, _ = open_page(browser, app, 1)
    p1.get_by_role("button", name="Take control").click()
    _wait(lambda: app.control.holder == ui1.client_id, what="browser 1 never took control")
    p2, ui2, _ = open_page(browser, app, 2)
    t1, t2 = _panel(ui1), _panel(ui2)
    p1.get_by_text("You hold control: drag the orange handle").first.wait_for()
    p2.get_by_text("View only: take control to drive the wrist.").first.wait_for()

    # The viewer: every tele-op control disabled, its handle hidden (nothing to drag).
    p2.wait_for_function("() => { const b = [...document.querySelectorAll('button')].find(b => b.textContent.trim() === 'Hand-controller to home');"
                         " return b && b.disabled; }")
    assert _button_disabled(p2, "Reset stop") and _button_disabled(p2, "Hand-controller to home")
    assert all(c.disabled for c in t2.controls) and not any(c.disabled for c in t1.controls)
    assert not t2.handle.visible and t1.handle.visible
    p1.wait_for_function("() => { const h = window.__viserMutable.nodeRefFromName['/teleop/handle']; return h && h.visible; }")
    wait_frames(p2, 1)
    assert p2.evaluate("() => { const h = window.__viserMutable.nodeRefFromName['/teleop/handle']; return !h || !h.visible; }")

    # A drag forced from the viewer is refused: the hand (what drives the wrist) stays put,
    # the viewer's page says why, and its handle goes back.
    tip0 = station.tip_mm.copy()
    intent0 = station.intent_from_handle()
    n = _n_refusals(ui2)
    _drag_from(t2, tip0 + np.array([0.0, 0.0, -12.0]))
    _refused(p2, ui2, n)
    assert np.array_equal(station.tip_mm, tip0)
    assert np.allclose(station.intent_from_handle(), intent0)
    assert np.allclose(t2.handle.position, tip0)
    shot(p2, "teleop_viewer_refused")

    # A stop (STOP is anyone's: here the viewer's) cannot be reset by the viewer.
    p2.get_by_role("button", name="STOP", exact=True).click()
    _wait(lambda: station.live.state().stopped, what="STOP did not stop the wrist")
    assert station.live.state().stop_reason == "operator_stop"
    n = _n_refusals(ui2)
    _force(ui2, t2.reset)
    _refused(p2, ui2, n)
    assert station.live.state().stopped
    # ... nor move the roll, home the hand or change the link: each forced call is refused
    n = _n_refusals(ui2)
    for h in (t2.roll, t2.delay, t2.home):
        _force(ui2, h)
    assert _n_refusals(ui2) == n + 3
    assert station.roll_deg == 0.0 and np.array_equal(station.tip_mm, tip0)
    assert station.live.cfg.delay_ms == 0.0

    # The holder can: its Reset stop clears the stop, its drag moves the hand and the wrist.
    p1.locator("button:visible", has_text="Reset stop").click()
    _wait(lambda: not station.live.state().stopped, what="the holder's Reset stop did not reset")
    slide0 = station.live.state().wrist[3]
    _drag_from(t1, tip0 + 4.0 * station.scene_from_master[:3, 2])  # 4 mm along the grip toward the head
    assert np.allclose(station.tip_mm, tip0 + 4.0 * station.scene_from_master[:3, 2])
    _wait(lambda: station.live.state().wrist[3] > slide0 + 2.0, what="the wrist did not follow the holder's hand")
    p1.get_by_text("following").first.wait_for()
    shot(p1, "teleop_holder_drives")
    p1.close()
    p2.close()
