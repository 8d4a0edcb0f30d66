"""Browser: the operator types the path of a DICOM folder on this computer (the real Trio MPRAGE
series), builds, and both browsers watch the progress bar move and get the new head; a browser
that does not hold control cannot start a build, and the path never reaches the other page."""

from __future__ import annotations

import numpy as np
import pytest

from tests.app_harness import browser, open_page, shot, start_app  # noqa: F401
from tests.conftest import reference

pytestmark = pytest.mark.browser
FIELD = "DICOM folder on this computer"
BUILD = "Build from folder"
BBOX_JS = """n => { const o = window.__viserMutable.nodeRefFromName[n]; if (!o) return null; let b = null;
  o.traverse(c => { if (b === null && c.geometry && c.geometry.attributes && c.geometry.attributes.position) {
    const a = c.geometry.attributes.position.array; b = [1e9, 1e9, 1e9, -1e9, -1e9, -1e9];
    for (let i = 0; i < a.length; i += 3) for (let j = 0; j < 3; j++) { b[j] = Math.min(b[j], a[i + j]); b[3 + j] = Math.max(b[3 + j], a[i + j]); } } });
  return b; }"""
# The progress bar's value in the page (Mantine's progressbar role), or -1 while none is shown.
BAR_JS = "() => { const e = document.querySelector('[role=progressbar]'); return e ? Number(e.getAttribute('aria-valuenow')) : -1; }"


@pytest.fixture(scope="module")
def app(tmp_path_factory):
    a = start_app(tmp_path_factory.mktemp("folder_app"))
    yield a
    a.stop()
    assert a.internal_errors == [], a.internal_errors


def _text_field(page, label: str):
    """A viser text input by its label (its <label> does not point at the Mantine input)."""
    return page.locator(f"xpath=//label[normalize-space()='{label}']/ancestor::div[.//input][1]//input").first


def _shown(page) -> str:
    """What the page shows: its text and the values of its inputs."""
    return page.evaluate("() => document.body.innerText + ' ' + [...document.querySelectorAll('input')].map(e => e.value).join(' ')")


def _subject_folder(page):
    if not page.get_by_role("button", name=BUILD).is_visible():
        page.get_by_text("Subject", exact=True).first.click()
    page.get_by_role("button", name=BUILD).wait_for()


@pytest.mark.slow
def test_a_typed_dicom_folder_builds_for_two_browsers_only_from_the_control_holder(app, browser):
    from app.scene import display_mesh

    folder = str(reference("real_heads", "trio_mprage_dicom"))
    pa, ua, _ = open_page(browser, app, 1)
    pb, ub, _ = open_page(browser, app, 2)
    for p in (pa, pb):
        _subject_folder(p)
    before = np.asarray(pb.evaluate(BBOX_JS, "/subject/skin"))
    # Page b holds no control: its build is refused in that page, nothing starts.
    _text_field(pb, FIELD).fill(folder)
    pb.get_by_role("button", name=BUILD).click()
    pb.get_by_text("only the browser holding control may build").first.wait_for(timeout=20000)
    assert app.subjects.status is None and app.control.holder is None
    shot(pb, "30_folder_refused_without_control")
    _text_field(pb, FIELD).fill("")  # from here on, page b could only learn the path from the server
    # Page a takes control, names the subject, types the folder and builds.
    pa.get_by_role("button", name="Take control").click()
    pa.get_by_text("you hold control").first.wait_for(timeout=20000)
    _text_field(pa, "New subject name").fill("f02")
    _text_field(pa, FIELD).fill(folder)
    pa.get_by_role("button", name=BUILD).click()
    pb.get_by_text("Building f02").first.wait_for(timeout=60000)  # the other browser sees the build
    assert "trio_mprage_dicom" not in _shown(pb) and "trio_mprage_dicom" in _shown(pa)
    # The bar moves in the other browser: a first value, then a larger one.
    v1 = pb.wait_for_function(f"() => {{ const v = ({BAR_JS})(); return v > 0 ? v : null; }}", timeout=120000, polling=200).json_value()
    v2 = pb.wait_for_function(f"() => {{ const v = ({BAR_JS})(); return v > {v1} + 5 ? v : null; }}", timeout=300000, polling=200).json_value()
    print(f"\nprogress bar in the second browser: {v1:.1f} % then {v2:.1f} %")
    shot(pb, "31_folder_progress_second_browser")
    for p in (pa, pb):
        p.get_by_text("now the live subject").first.wait_for(timeout=400000)
    print(f"build: {app.subjects.status.message}")
    assert app.subject.name == "f02" and "cortex" in app.meshes
    v = display_mesh(app.meshes["skin"])[0]
    want = np.concatenate([v.min(0), v.max(0)])
    for p in (pa, pb):  # the new head, and its brain, drawn in both browsers
        p.wait_for_function(f"([n, w]) => {{ const b = ({BBOX_JS})(n); return !!b && b.every((x, i) => Math.abs(x - w[i]) < 0.5); }}",
                            arg=["/subject/skin", want.tolist()], timeout=30000)
        p.wait_for_function("n => !!window.__viserMutable.nodeRefFromName[n]", arg="/subject/cortex", timeout=30000)
    assert np.abs(want - before).max() > 5.0  # not the built-in head's
    shot(pa, "32_folder_subject_live")
    # The path was typed in page a only: page b never shows it (nor does page a once rebuilt).
    for p in (pa, pb):
        assert "trio_mprage_dicom" not in _shown(p) and "trio_mprage_dicom" not in p.content()
    for f in app.subjects.home.rglob("*"):
        if f.is_file():
            assert folder.encode() not in f.read_bytes(), f
    pa.context.close()
    pb.context.close()
