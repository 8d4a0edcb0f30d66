"""The aiming view in a real browser: a real mouse drag of the tool's transform handle
toward the planned pose turns the state to on-target, and the errors shown are those of
the tracker's measured pose."""

from __future__ import annotations

import time

import numpy as np
import pytest

from stimnav.planning.placement.aiming import aiming_errors
from stimnav.registration.frames import exp_so3, invert, make_pose
from tests.app_harness import UNCAPPED_JS, browser, page_xy, shot, start_app, wait_camera, wait_frames  # noqa: F401

pytestmark = pytest.mark.browser

HANDLE_SCALE_MM = 45.0  # app.aiming: the transform handle's arrow length


@pytest.fixture(scope="module")
def aim_app(tmp_path_factory):
    a = start_app(tmp_path_factory.mktemp("aim"))
    a.session.add_target(np.array([-40.0, -20.0, 60.0]), surface="cortex")
    a.targets.changed()
    a.plan.build()
    yield a
    a.stop()


@pytest.fixture(scope="module")
def page_ui(aim_app, browser):
    page = browser.shared_page()
    page.set_viewport_size({"width": 1200, "height": 800})
    page.add_init_script(UNCAPPED_JS)  # the live aiming view, drawn as an operator's browser draws it
    page.goto(aim_app.url)
    ui = aim_app.wait_clients(1)[0]
    page.get_by_role("tab", name="Aiming").click()  # next to the MRI slices, in the left panel
    page.locator("#aiming-state").wait_for()
    page.wait_for_function("n => !!(window.__viserMutable && window.__viserMutable.nodeRefFromName[n])", arg="/aiming/hand")
    wait_camera(ui.client)
    yield page, ui
    page.close()


def _ctl(app):

    return app.aiming


def _wait_state(page, state: str, timeout_ms: float = 15000) -> None:
    page.wait_for_function("s => document.querySelector('#aiming-state')?.dataset.state === s", arg=state, timeout=timeout_ms)


def _look_down_the_tool(page, ui, planned: np.ndarray) -> None:
    """Put the camera 350 mm out along the planned axis, looking at the tool origin, and wait
    until the browser reports it (an event: the camera message), then for two frames."""
    o, z = planned[:3, 3], planned[:3, 2]
    want = o - 350.0 * z + np.array([0.0, 0.0, 1.0])
    ui.client.camera.position = tuple(want)
    ui.client.camera.look_at = tuple(o)
    t0 = time.monotonic()
    while np.linalg.norm(np.asarray(ui.client.camera.position) - want) > 0.5:
        if time.monotonic() - t0 > 15:
            raise TimeoutError("the browser did not take the camera pose")
        time.sleep(0.02)
    wait_frames(page, 3)


def test_mouse_drag_of_the_handle_brings_the_tool_on_target(aim_app, page_ui):
    page, ui = page_ui
    ctl = _ctl(aim_app)
    planned, _ = ctl.planned()
    offset = 12.0  # mm along the planned tool x (tangent to the scalp), orientation as planned
    ctl.move_hand(planned @ make_pose(np.eye(3), np.array([offset, 0.0, 0.0])))
    t0 = time.perf_counter()
    _wait_state(page, "off")
    t1 = time.perf_counter()
    _look_down_the_tool(page, ui, planned)
    t2 = time.perf_counter()
    hand = ctl.hand_pose.copy()
    # Grab the handle's x arrow near its tip and drag it to where that point must go.
    grab = hand[:3, 3] + 0.85 * HANDLE_SCALE_MM * hand[:3, 0]
    dest = grab - offset * hand[:3, 0]
    u0, v0 = page_xy(page, ui.client, grab)
    u1, v1 = page_xy(page, ui.client, dest)
    assert np.hypot(u1 - u0, v1 - v0) > 15, "the drag must be long enough on screen to mean something"
    page.mouse.move(u0, v0)
    page.mouse.down()
    page.mouse.move(u1, v1, steps=4)
    page.mouse.up()
    t3 = time.perf_counter()
    _wait_state(page, "on")
    print(f"\nstate off {t1 - t0:.2f} s, camera {t2 - t1:.2f} s, drag {t3 - t2:.2f} s, on-target shown {time.perf_counter() - t3:.2f} s")
    shot(page, "aiming_on_target")
    # the drag moved the simulated hand (the truth) to within tolerance of the plan
    d = invert(planned) @ ctl.hand_pose
    assert abs(d[0, 3]) < 2.0 and np.linalg.norm(d[:3, 3]) < 2.0, d[:3, 3]
    assert page.locator("#aiming-state").inner_text().startswith("ON TARGET")


def test_errors_shown_match_the_tracker_pose(aim_app, page_ui):
    page, ui = page_ui
    ctl = _ctl(aim_app)
    planned, target = ctl.planned()
    D = make_pose(exp_so3(np.array([0.0, np.radians(6.0), 0.0])), np.array([-4.0, 3.0, -2.5]))
    ctl.move_hand(planned @ D)
    _wait_state(page, "off")
    page.wait_for_function("() => !!document.querySelector('#aiming-readout td[data-k]')")
    shown = page.evaluate(
        """() => { const t = document.querySelector('#aiming-readout');
                   const v = {}; t.querySelectorAll('td[data-k]').forEach(td => v[td.dataset.k] = parseFloat(td.textContent));
                   return {seq: parseInt(t.dataset.seq), v}; }"""
    )
    f = ctl.frame_by_seq(shown["seq"])
    assert f is not None, "the frame shown is no longer in the controller's history"
    # recompute from the tracker's poses of that frame, independently of the view
    live = f.image_from_head @ invert(f.head_pose) @ f.tool_pose
    e = aiming_errors(planned, live, target, ctl.tolerance)
    for k, v in shown["v"].items():
        assert v == pytest.approx(getattr(e, k), abs=0.006), k
    assert set(shown["v"]) >= {"scalp_mm", "depth_mm", "tilt_deg", "twist_deg", "line_mm"}
    # and near the truth (tracker noise ~0.25 mm, ~0.3 deg)
    assert shown["v"]["tilt_deg"] == pytest.approx(6.0, abs=1.5)
    assert shown["v"]["depth_mm"] == pytest.approx(-2.5, abs=1.5)


def test_fig9_bars_show_the_comparison(aim_app, page_ui):
    from stimnav.app.panels.aiming import AimingPanel

    page, ui = page_ui
    panel = next(s for s in ui.sections if isinstance(s, AimingPanel))
    # what the 'Run the comparison' button shows once robots.sim.manual has run (a constructed
    # result here, so the test checks the page, not the simulation: that is tested headless)
    vals = {"manual-60s": (3.2, 2.5), "manual-no-limit": (2.1, 1.9), "open-loop": (6.5, 6.0), "closed-loop": (0.08, 0.04)}
    labels = {"manual-60s": "manual, ~1 min", "manual-no-limit": "manual, no limit", "open-loop": "robot open loop",
              "closed-loop": "robot closed loop"}
    res = {"conditions": [{"condition": k, "label": labels[k], "position_mm": p, "position_sd_mm": 0.1, "angle_deg": a,
                           "angle_sd_deg": 0.1} for k, (p, a) in vals.items()],
           "assumptions": "Manual operator model: stated assumptions."}
    page.get_by_text("Manual vs robot (Kim & Lee 2016, Fig. 9)").click()
    panel.show_comparison(res)
    page.locator(".js-plotly-plot .bars path").nth(7).wait_for(timeout=30000)  # 4 bars x 2 panels
    assert list(panel.chart.figure.data[0].y) == [v[0] for v in vals.values()]
    assert list(panel.chart.figure.data[2].y) == [v[1] for v in vals.values()]
    assert list(panel.chart.figure.data[1].y) == [7.1, 4.3, 6.3, 0.1]  # the paper's Fig. 9 markers
    page.get_by_text("Manual operator model: stated assumptions.").wait_for()
    shot(page, "aiming_fig9")


def test_sound_cue_fires_on_state_change_only_when_enabled(aim_app, page_ui):
    page, ui = page_ui
    ctl = _ctl(aim_app)
    planned, _ = ctl.planned()
    off = planned @ make_pose(np.eye(3), np.array([6.0, 0.0, 0.0]))
    ctl.move_hand(off)
    _wait_state(page, "off")
    ctl.move_hand(planned)
    _wait_state(page, "on")
    assert page.evaluate("() => window.__stimnavBeeps || 0") == 0  # off by default
    page.get_by_label("Sound cue (on/off target)").check()
    from stimnav.app.panels.aiming import AimingPanel

    panel = next(s for s in ui.sections if isinstance(s, AimingPanel))
    t0 = time.monotonic()
    while not panel.sound.value:  # the checkbox's update reaches the server
        assert time.monotonic() - t0 < 10, "the sound checkbox never reached the server"
        time.sleep(0.02)
    ctl.move_hand(off)
    _wait_state(page, "off")
    page.wait_for_function("() => (window.__stimnavBeeps || 0) >= 1")
    ctl.move_hand(planned)
    _wait_state(page, "on")
    page.wait_for_function("() => (window.__stimnavBeeps || 0) >= 2")


def test_trial_buttons_record_time_to_tolerance(aim_app, page_ui):
    page, ui = page_ui
    ctl = _ctl(aim_app)
    planned, _ = ctl.planned()
    n = len(ctl.trials)
    page.get_by_role("button", name="Start trial (tool placed roughly)").click()
    page.get_by_text("Trial started").first.wait_for()
    _wait_state(page, "off")
    ctl.move_hand(planned)  # as a drag of the handle would (the drag itself: first test)
    _wait_state(page, "on")
    page.get_by_role("button", name="Finish trial (record errors)").click()
    page.get_by_text("Trial recorded").first.wait_for()
    assert len(ctl.trials) == n + 1
    s = ctl.trials[-1].summary()
    assert s["time_to_tolerance_s"] is not None and s["true"]["position_mm"] < 1e-9
    page.get_by_text(f"{s['time_to_tolerance_s']:.1f} s", exact=True).first.wait_for()  # the trials table
