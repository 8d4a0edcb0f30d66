"""In the browser: the lab picks its landmark convention (issue 29, point 2). Choosing `spm`
in the Subject panel moves the ear points to where SPM's template puts them (16 mm lower than
the pre-auricular points of the 10-20 default), the registration table says what to touch,
an acquisition of a moved landmark is dropped, the 10-10 positions follow, a viewer cannot
change it, and the choice is kept in the subject's session for the next start."""

from __future__ import annotations

import json

import numpy as np
import pytest

from tests.app_harness import browser, open_page, select_option, start_app, wait_notification  # noqa: F401

pytestmark = pytest.mark.browser


def test_pick_spm_landmarks_in_the_browser_and_everything_follows(browser, tmp_path):
    import viser

    from stimnav.app.controllers.subjects import LANDMARKS_FILE
    from stimnav.app.panels.subject import SubjectPanel
    from stimnav.planning.subject.landmark_conventions import with_convention
    from stimnav.planning.subject.model import load_subject
    from stimnav.planning.targets.named import eeg_target

    # the truth, built here without the app: Colin 27 under each convention
    spm = with_convention(load_subject("colin27"), "spm")
    default = load_subject("colin27")
    assert default.manifest.landmark_convention == "jurcak2007"

    app = start_app(tmp_path)
    try:
        holder, hu, _ = open_page(browser, app, 1)
        viewer, vu, _ = open_page(browser, app, 2)
        holder.get_by_role("button", name="Take control").click()
        app_control = app.control
        for _ in range(200):
            if app_control.holder == hu.client_id:
                break
            holder.wait_for_timeout(50)
        assert app_control.holder == hu.client_id
        f3_before = eeg_target(app.subject, "F3").entry_mm

        app.registration.acquire("lpa")
        app.registration.acquire("nasion")
        # a viewer's change (forced past its disabled widget) is refused and changes nothing
        panel = vu.find(SubjectPanel)
        panel.convention._impl.value = "spm"
        for cb in list(panel.convention._impl.update_cb):
            cb(viser.GuiEvent(vu.client, vu.client_id, panel.convention))
        wait_notification(viewer, "does not hold control")
        assert app.subject.manifest.landmark_convention == "jurcak2007"
        assert np.allclose(app.subject.landmarks["lpa"], default.landmarks["lpa"])

        for p in (holder, viewer):
            p.get_by_text("Subject", exact=True).first.click()
        select_option(holder, "Landmark convention", "spm")
        wait_notification(holder, "placed by the spm convention")
        lm = app.subject.landmarks
        for k in ("nasion", "inion", "lpa", "rpa"):
            assert np.allclose(lm[k], spm.landmarks[k], atol=1e-6), k
        # SPM's ear points sit 16 mm lower in MNI than the 10-20 pre-auricular points
        assert default.landmarks["lpa"][2] - lm["lpa"][2] > 10.0
        # a moved landmark must be touched again
        acquired = app.session.state.registration.acquired_head_mm
        assert "lpa" not in acquired
        # the 10-10 positions are made on the new landmarks
        f3 = eeg_target(app.subject, "F3").entry_mm
        assert np.allclose(f3, eeg_target(spm, "F3").entry_mm, atol=1e-6)
        assert np.linalg.norm(np.asarray(f3) - f3_before) > 0.5
        # both pages say what to touch now and show the convention in force
        holder.get_by_text("Registration", exact=True).first.click()
        holder.get_by_text("as SPM's template places it").first.wait_for()
        assert vu.find(SubjectPanel).convention.value == "spm"
        saved = json.loads((app.session.folder / LANDMARKS_FILE).read_text())
        assert saved["convention"]["name"] == "spm"
        lpa = np.asarray(lm["lpa"])
        for p in (holder, viewer):
            p.close()
    finally:
        app.stop()
    assert app.internal_errors == [], app.internal_errors

    again = start_app(tmp_path)  # the same session folder: the lab's choice is still in force
    try:
        assert again.subject.manifest.landmark_convention == "spm"
        assert np.allclose(again.subject.landmarks["lpa"], lpa)
    finally:
        again.stop()
