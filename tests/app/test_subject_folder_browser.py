"""Browser: the operator types the path of a DICOM folder on this computer (the real Trio MPRAGE
series), builds, and the other browser sees the build and its progress bar; a browser that does not hold
control cannot start a build, and the path never reaches the other page or the session files."""

from __future__ import annotations

import pytest

from tests.app_harness import browser, open_page, running_app, shot  # noqa: F401
from tests.conftest import reference

pytestmark = pytest.mark.browser
FIELD = "DICOM folder on this computer"
BUILD = "Build from folder"
# The progress bar's value in the page (Mantine's progressbar role), or -1 while none is shown.
BAR_JS = "() => { const e = document.querySelector('[role=progressbar]'); return e ? Number(e.getAttribute('aria-valuenow')) : -1; }"


@pytest.fixture(scope="module")
def app(tmp_path_factory):
    yield from running_app(tmp_path_factory, "folder_app")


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
    folder = str(reference("real_heads", "trio_mprage_dicom"))
    pa, ua, _ = open_page(browser, app, 1)
    pb, ub, _ = open_page(browser, app, 2)
    for p in (pa, pb):
        _subject_folder(p)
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
    # The bar shows the build's progress in the other browser (that it then moves on to the end
    # is the upload test's: the same progress path).
    v1 = pb.wait_for_function(f"() => {{ const v = ({BAR_JS})(); return v > 0 ? v : null; }}", timeout=120000, polling=200).json_value()
    print(f"\nprogress bar in the second browser: {v1:.1f} %")
    shot(pb, "31_folder_progress_second_browser")
    # The rest of the build (the new head drawn in both browsers) is the upload's path, which
    # tests/app/test_subject_browser.py follows to the end; the folder's build to a live subject
    # is tests/app/test_subject_folder.py's. The app's teardown ends this build.
    # The path was typed in page a only: page b never shows it.
    assert "trio_mprage_dicom" not in _shown(pb) and "trio_mprage_dicom" not in pb.content()
    for f in app.subjects.home.rglob("*"):
        if f.is_file():
            assert folder.encode() not in f.read_bytes(), f
    pa.close()
    pb.close()
