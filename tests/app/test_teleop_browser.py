"""The tele-operation panel in a real browser (Debian's chromium via Playwright): dragging
the hand-controller's handle moves the wrist, and the force gauge responds when the probe
touches the scalp. Waits are on events (page functions, server state), never fixed sleeps."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

pytestmark = pytest.mark.browser

from tests.app_harness import browser, page_xy, shot, wait_camera, wait_frames  # noqa: F401  (the shared chromium fixture)


@pytest.fixture(scope="module")
def teleop_page(browser):
    import viser

    from stimnav.app.panels.teleop import add_teleop_panel, look_at_teleop

    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    server.gui.configure_theme(show_share_button=False)
    panel = add_teleop_panel(server, draw_scalp=True)
    connected = []
    server.on_client_connect(lambda c: (look_at_teleop(c, panel), connected.append(c)))
    page = browser.shared_page()
    page.goto(f"http://127.0.0.1:{server.get_port()}")
    for node in ("/teleop/probe", "/teleop/handle", "/teleop/grip"):
        page.wait_for_function("n => !!(window.__viserMutable && window.__viserMutable.nodeRefFromName[n])",
                               arg=node, timeout=30000)
    page.get_by_text("Tele-operation", exact=True).first.wait_for()
    yield page, panel, connected[0]
    page.close()
    panel.close()
    server.stop()


def _probe_tip_in_browser(page) -> np.ndarray:
    wait_frames(page, 1)  # the probe's last pose drawn
    return np.array(page.evaluate("() => window.__viserMutable.nodeRefFromName['/teleop/probe'].position.toArray()"))


def _gauge(page) -> float:
    return float(page.get_attribute("[role=progressbar]", "aria-valuenow"))


def test_dragging_the_handle_moves_the_wrist_and_the_gauge_feels_the_scalp(teleop_page):
    page, panel, client = teleop_page
    wait_camera(client)
    # the probe node exists from the start; its pose arrives with the station's first refresh
    page.wait_for_function("() => window.__viserMutable.nodeRefFromName['/teleop/probe'].position.length() > 1",
                           timeout=30000)
    tip0 = _probe_tip_in_browser(page)
    rcm = panel.scene_from_robot[:3, 3]
    # the probe starts 5 mm clear of the scalp, on the axis through the entry point
    assert np.linalg.norm(tip0 - (rcm + 5.0 * np.array([0, 0, 1.0]))) < 0.5
    assert _gauge(page) < 3.0

    # A real mouse drag on the handle's slide arrow (its z axis points along the grip toward
    # the patient): grab the arrow and pull it 9 mm along the axis. Where on the arrow the
    # gizmo picks depends on its geometry, so try a few points; a grab that misses moves
    # nothing (rotations are disabled on this handle).
    import viser.transforms as vtf

    R = vtf.SO3(np.asarray(panel.handle.wxyz)).as_matrix()
    axis = R[:, 2]
    slide0 = panel.live.state().intent[3]
    dragged = 0.0
    for frac in (0.6, 0.75, 0.45, 0.9):
        p0 = np.asarray(panel.handle.position, float)
        grab = p0 + frac * 40.0 * axis
        u0, v0 = page_xy(page, client, grab)
        u1, v1 = page_xy(page, client, grab + 9.0 * axis)
        wait_frames(page, 2)  # the handle drawn where it is now: the mouse picks what is drawn
        page.mouse.move(u0, v0)
        page.mouse.down()
        for s in np.linspace(0, 1, 12)[1:]:
            page.mouse.move(u0 + s * (u1 - u0), v0 + s * (v1 - v0))
        page.mouse.up()
        t0 = time.monotonic()
        while panel.live.state().intent[3] < slide0 + 3.0 and time.monotonic() - t0 < 2.0:
            time.sleep(0.02)  # the server hears the drag through the handle's pose updates
        moved = np.asarray(panel.handle.position, float) - p0
        dragged = panel.live.state().intent[3] - slide0
        print(f"\ngrab at {frac:.2f} of the arrow: slide +{dragged:.1f} mm")
        if dragged >= 3.0:
            # the drag moved the handle along its slide axis only
            assert np.linalg.norm(moved - np.dot(moved, axis) * axis) < 0.5
            break
    shot(page, "teleop_after_drag")
    assert dragged >= 3.0, f"the mouse drag on the handle's slide arrow did not move it ({dragged:.1f} mm)"
    # the wrist follows (through the loop and the supervisor's 3.2 mm/s limit) into the
    # scalp; the client's probe moves down the same axis and the gauge rises
    page.wait_for_function(
        "z => window.__viserMutable.nodeRefFromName['/teleop/probe'].position.z < z", arg=float(rcm[2] - 1.0),
        timeout=20000)
    page.wait_for_function(
        "() => parseFloat(document.querySelector('[role=progressbar]').getAttribute('aria-valuenow')) > 4", timeout=20000)
    tip1 = _probe_tip_in_browser(page)
    d = tip1 - rcm
    assert np.linalg.norm(d - np.dot(d, [0, 0, -1.0]) * np.array([0, 0, -1.0])) < 0.5  # still through the entry point
    st = panel.live.state()
    assert st.force_n > 0.2 and st.force_display_n > 0.2
    # the panel's text shows the force the operator feels
    page.wait_for_function(
        "() => { const m = document.body.innerText.match(/Contact force: ([0-9.]+) N/); return m && parseFloat(m[1]) > 0.2; }",
        timeout=10000)
    shot(page, "teleop_in_contact")
    print(f"\nhandle dragged {dragged:.1f} mm by the mouse; "
          f"contact force {st.force_n:.2f} N, gauge {_gauge(page):.0f} %")


def test_tilting_the_handle_tilts_the_probe_about_the_entry_point(teleop_page):
    page, panel, client = teleop_page
    panel.set_handle(np.array([math.radians(10.0), 0.0, 0.0, 11.0]))  # from Python: yaw 10 deg
    # the client receives the wrist's tilted probe (yaw speed-limited to 5 deg/s)
    page.wait_for_function(
        "() => { const q = window.__viserMutable.nodeRefFromName['/teleop/probe'].quaternion;"
        " return 2 * Math.acos(Math.min(1, Math.abs(q.w))) > 0.15; }", timeout=20000)
    tip = _probe_tip_in_browser(page)
    q = page.evaluate("() => window.__viserMutable.nodeRefFromName['/teleop/probe'].quaternion.toArray()")  # x y z w
    import viser.transforms as vtf

    z = vtf.SO3(np.array([q[3], q[0], q[1], q[2]])).as_matrix()[:, 2]
    d = tip - panel.scene_from_robot[:3, 3]
    # the probe axis still passes through the entry point (the RCM) while tilted
    assert np.linalg.norm(d - np.dot(d, z) * z) < 0.5
