"""The Registration panel in a real browser (issue 19): mark points "on hair", refine, read the
lift; a moved ear landmark is named and the nasion-only registration is one click away."""

from __future__ import annotations

import re

import numpy as np
import pytest

from tests.app_harness import app, browser, open_page, shot, wait_scene_node  # noqa: F401

pytestmark = pytest.mark.browser


def click(page, name: str) -> None:
    page.wait_for_function(
        "n => { const b = [...document.querySelectorAll('button')].find(b => b.textContent.trim() === n); return b && !b.disabled; }",
        arg=name)
    page.get_by_role("button", name=name, exact=True).click()


def test_hair_marks_lift_and_diagnosis_in_the_panel(app, browser):
    page, ui, _ = open_page(browser, app, 1)
    page.get_by_text("Registration", exact=True).first.click()
    click(page, "Acquire all landmarks")
    click(page, "Register")
    page.get_by_text(re.compile(r"FRE \d+\.\d\d mm")).first.wait_for()
    click(page, "Collect 40 scalp points")
    page.get_by_text(re.compile(r"40 scalp points collected \(0 marked on hair\)")).first.wait_for()
    page.get_by_text("Points are on hair").first.click()  # the checkbox's label toggles it
    page.wait_for_function("() => [...document.querySelectorAll('input[type=checkbox]')].some(c => c.checked)")
    click(page, "Collect 40 scalp points")
    page.get_by_text(re.compile(r"80 scalp points collected \(40 marked on hair\)")).first.wait_for()
    st = app.session.state.registration
    assert st.head_points_on_hair == [False] * 40 + [True] * 40
    wait_scene_node(page, "/registration/head_points")
    click(page, "Refine on the scalp")
    page.get_by_text(re.compile(r"Estimated hair lift \d+\.\d mm")).first.wait_for()
    assert st.refined and st.lift_mm is not None and st.diagnosis == []
    shot(page, "19_hair_refined")

    # the right ear touched 20 mm off
    st.acquired_head_mm["rpa"] = list(np.asarray(st.acquired_head_mm["rpa"]) + [0.0, 0.0, 20.0])
    click(page, "Register")
    click(page, "Refine on the scalp")
    page.get_by_text(re.compile(r"the right ear landmark \(rpa\) is \d+ mm from where the head shape puts it")).first.wait_for()
    click(page, "Register on the head shape with the nasion only")
    page.get_by_text("landmarks in the fit: nasion.").first.wait_for()
    assert st.landmarks_used == ["nasion"]
    assert app.registration.true_tre() == {} or max(app.registration.true_tre().values()) < 3.0
    shot(page, "19_nasion_only")
    page.close()
