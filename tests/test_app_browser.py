"""The app in a real browser: open it, see the head, click on the scalp to add a target."""

from __future__ import annotations

import time

import numpy as np
import pytest

from tests.app_harness import (  # noqa: F401
    app, browser, canvas_rect, open_page, project, select_option, shot, visible_skin_point, wait_camera, wait_frames,
)

pytestmark = pytest.mark.browser


def test_open_shows_head_slices_and_panels(app, browser):
    t0 = time.perf_counter()
    page, ui, _ = open_page(browser, app, 1)
    wait_frames(page, 2)
    first_frame_s = time.perf_counter() - t0
    print(f"\nfirst frame (fresh context, goto -> skin node drawn): {first_frame_s:.2f} s")
    shot(page, "01_open")
    # The three MRI planes are in the scene, and the 2D views are in the panel.
    for plane in ("axial", "coronal", "sagittal"):
        assert page.evaluate("n => !!window.__viserMutable.nodeRefFromName[n]", f"/slices/{plane}")
    assert page.get_by_text("MRI slices", exact=True).count() >= 1
    assert page.get_by_role("img").count() >= 3  # the axial, coronal and sagittal 2D views
    assert page.get_by_text("Share").count() == 0
    page.context.close()


def test_click_on_scalp_adds_target(app, browser):
    page, ui, _ = open_page(browser, app, 1)
    wait_camera(ui.client)
    select_option(page, "Click places", "target on skin")
    page.wait_for_function("() => true")
    cam = ui.client.camera
    truth = visible_skin_point(app, ui.client, toward_mm=np.array([-45.0, 10.0, 80.0]))
    u, v = project(ui.client, truth)
    left, top, w, h = canvas_rect(page)
    assert abs(w - cam.image_width) < 2 and abs(h - cam.image_height) < 2, (w, h, cam.image_width, cam.image_height)
    n_before = len(app.session.state.targets)
    page.mouse.click(left + u, top + v)
    page.get_by_text("T1", exact=True).first.wait_for()
    shot(page, "02_target_added")
    assert len(app.session.state.targets) == n_before + 1
    t = app.session.state.targets[-1]
    err = np.linalg.norm(np.asarray(t.position_mm) - truth)
    print(f"\nclicked target {t.name} lands {err:.2f} mm from the projected scalp point")
    assert t.surface == "skin"
    assert err < 2.0
    page.context.close()
