"""In the browser: pick "F3" from the list, the target appears with its depth, and plans like
a target placed by a click on the scalp."""

from __future__ import annotations

import numpy as np
import pytest

from tests.app_harness import app, browser, open_page, select_option, shot, wait_notification, wait_scene_node  # noqa: F401

pytestmark = pytest.mark.browser


def test_pick_f3_from_the_list_and_plan_it(app, browser):
    from stimnav.planning.targets.named import eeg_target

    page, ui, _ = open_page(browser, app, 1)
    page.get_by_text("Named targets", exact=True).first.wait_for()
    select_option(page, "10-10 position", "C3")
    select_option(page, "10-10 position", "F3")
    page.get_by_role("button", name="Add position").click()
    wait_notification(page, "F3: depth")
    t = app.session.target("F3")
    truth = eeg_target(app.subject, "F3")  # the construction, run here independently
    assert np.allclose(t.entry_mm, truth.entry_mm) and np.allclose(t.point_mm, truth.cortex_mm)
    # the row in the targets table shows the depth
    depth = f"{truth.depth_mm:.1f}"
    page.get_by_role("cell", name=depth, exact=True).first.wait_for()
    page.get_by_text(f"scalp to cortex {depth} mm nearest").first.wait_for()
    shot(page, "named_f3_added")

    # the same scalp point placed the way a click on the skin places it
    q = app.targets.under_scalp(np.asarray(t.entry_mm))
    assert np.allclose(q, t.point_mm)
    app.session.add_target(q, surface="skin", name="clicked", entry_mm=t.entry_mm)
    app.targets.changed()
    page.get_by_role("button", name="Plan tool poses").click()
    wait_notification(page, "tool poses planned")
    a, b = app.plan.pose_for("F3"), app.plan.pose_for("clicked")
    assert a is not None and b is not None
    assert np.allclose(a.image_from_tool, b.image_from_tool, atol=1e-9)
    assert a.warnings == b.warnings
    shot(page, "named_f3_planned")
    # the 10-20 positions drawn on the head as labelled points
    select_option(page, "Show positions on the head", "10-20")
    wait_scene_node(page, "/eeg/points")
    # one labelled node per 10-20 position, beside the point cloud
    page.wait_for_function(
        "n => Object.keys(window.__viserMutable.nodeRefFromName).filter(k => k.startsWith('/eeg/')).length >= n", arg=22
    )
    shot(page, "named_10_20_shown")
    page.close()
