"""The TUS panel in a real browser (issue 27): pick the ITRUSST bowl, simulate the field of the
selected target through Colin 27's template skull, watch the job finish, read the figures the
CLI gives for the same target, and see the -6 dB focal region in the scene and the pressure on
the MRI slice along the beam."""

from __future__ import annotations

import numpy as np
import pytest

from tests.app_harness import browser, open_page, running_app, select_option, shot, wait_notification, wait_scene_node  # noqa: F401

pytestmark = pytest.mark.browser


@pytest.fixture(scope="module")
def app(tmp_path_factory):
    from stimnav.planning.dose.tus import run

    mp = pytest.MonkeyPatch()  # the field cache in a private folder, not the built-in subject's
    d = tmp_path_factory.mktemp("tus-cache")
    mp.setattr(run, "subject_cache_dir", lambda subject, kind: d)
    yield from running_app(tmp_path_factory, "tus", tool="transducer")
    mp.undo()


def _number_field(page, label: str):
    """A viser number input by its label (its <label> does not point at the Mantine input)."""
    return page.locator(f"xpath=//label[normalize-space()='{label}']/ancestor::div[.//input][1]//input").first


def test_simulate_the_selected_target(app, browser):
    from stimnav.planning.dose.tus.run import run_tus
    from stimnav.planning.dose.tus.transducers import get_transducer

    m1 = app.subject.mni_to_image(np.array([[-37.0, -21.0, 58.0]]))[0]
    t = app.targets.add(m1, "brain", name="M1")
    app.targets.select(t.name)
    page, ui, _ = open_page(browser, app, 1)
    page.get_by_text("Focused ultrasound (TUS)", exact=True).first.click()
    select_option(page, "Transducer", "itrusst-bowl")
    # a protocol: 10 % duty cycle for 20 s, for ISPTA and the thermal estimate
    for label, value in (("Duty cycle (0: none)", "0.1"), ("Sonication, s (thermal estimate; 0: none)", "20")):
        box = _number_field(page, label)
        box.fill(value)
        box.press("Tab")
    for _ in range(50):
        if app.tus.duration_s == 20.0:
            break
        page.wait_for_timeout(100)
    assert (app.tus.duty_cycle, app.tus.duration_s) == (0.1, 20.0)
    page.get_by_role("button", name="Simulate the pressure field").click()
    wait_notification(page, "TUS field ready", timeout_ms=180000)
    wait_scene_node(page, "/tus/focus")
    o = app.tus.out
    assert o["skull_source"] == "template" and o["transducer"] == "itrusst-bowl"
    page.get_by_text(f"{o['focal_shift_mm']:.1f} mm (axial {o['focal_shift_axial_mm']:+.1f})").first.wait_for()
    page.get_by_text(f"{o['p_peak_kpa']:.0f} kPa").first.wait_for()
    # the panel's figures are the command line's for the same target
    ref = run_tus(app.subject, np.asarray(app.session.target("M1").point_mm), get_transducer("itrusst-bowl")).out
    assert o["focus_mm"] == pytest.approx(ref["focus_mm"], abs=0.05)
    # the slice along the beam carries the pressure: warm pixels near the image centre (the focus)
    rgb = app.tus.slice_rgb
    h, w, _ = rgb.shape
    c = rgb[h // 2 - 1:h // 2 + 2, w // 2 - 1:w // 2 + 2].astype(int)  # the focus, 2 mm wide laterally
    assert np.all(c[..., 0] > c[..., 2] + 60)
    assert app.tus.iso_handle is not None
    th = o["thermal"]
    assert th["duration_s"] == 20.0 and th["duty_cycle"] == 0.1 and th["label"].startswith("ESTIMATE")
    page.get_by_text("Heating (ESTIMATE, 20 s at 10 %)").first.wait_for()
    shot(page, "tus_panel")
    page.close()


def test_the_field_is_recorded_in_the_plan_and_found_again_when_the_plan_is_loaded(app, browser):
    """After the simulation above: plan the poses, record the field in the plan from the panel,
    save the plan (JSON), load it back: the panel shows the recorded field, found in the cache."""
    import json

    assert app.tus.origin == "simulated"
    app.plan.build()
    page, ui, _ = open_page(browser, app, 1)
    page.get_by_text("Focused ultrasound (TUS)", exact=True).first.click()
    page.get_by_role("button", name="Record the field in the plan").click()
    wait_notification(page, "TUS field recorded in the plan")
    (r,) = app.plan.plan.tus
    assert r.target == "M1" and r.focus_mm == pytest.approx(app.tus.out["focus_mm"]) and r.skull_source == "template"
    name, data = app.plan.file("json")  # what "Download plan (JSON)" hands out
    raw = json.loads(data)
    assert raw["version"] == 3 and raw["tus"][0]["field"]["key"] == app.tus.out["field_key"]
    app.tus.out, app.tus.origin = {}, ""
    app.plan.load_upload(name, data)
    app.tus.wait(60)
    assert app.tus.origin == "ok", app.tus.origin_reason
    assert app.tus.out["focus_mm"] == pytest.approx(r.focus_mm)
    page.get_by_text("From the plan: the cached field (not recomputed)").first.wait_for()
    assert app.tus.iso_handle is not None and not app.internal_errors
    page.close()


def test_a_reopened_session_shows_its_plans_field(app, tmp_path):
    """The session's plan (autosaved with the recorded field, above) reopened in a new app: the
    field is found in the cache when the TUS panel first draws (here called as it would)."""
    import shutil

    from tests.app_harness import start_app

    assert app.plan.plan is not None and app.plan.plan.tus
    app.session.save()
    # the session's files copied (the running app holds its folder's lock), as after a restart
    shutil.copytree(app.config.session_dir, tmp_path / "session", ignore=shutil.ignore_patterns(".lock"))
    again = start_app(tmp_path, tool="transducer")
    try:
        assert again.plan.plan is not None and again.plan.plan.tus
        again.tus.restore_from_session()
        again.tus.wait(60)
        assert again.tus.origin == "ok", again.tus.origin_reason
        assert again.tus.out["focus_mm"] == pytest.approx(app.plan.plan.tus[0].focus_mm)
        assert again.internal_errors == []
    finally:
        again.stop()
