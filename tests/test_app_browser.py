"""The app in a real browser: open it, see the head, click on the scalp to add a target."""

from __future__ import annotations

import time

import numpy as np
import pytest

from tests.app_harness import app, browser, open_page, project, shot, wait_camera, wait_frames  # noqa: F401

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
