"""Browser: a new participant, the scanner's DICOM zip (the Trio MPRAGE), uploaded and built,
becomes the live subject for two browsers; the progress is seen in both, no DICOM identifier
reaches the page or the files, and a landmark moved by a click is used by the registration."""

from __future__ import annotations

import io
import re
import time
import zipfile

import numpy as np
import pytest

from tests.app_harness import browser, open_page, page_xy, select_option, shot, start_app, upload, visible_skin_point, wait_frames  # noqa: F401
from stimnav.app.panels.subject import SubjectPanel
from stimnav.app.panels.targets import TargetsPanel
from tests.conftest import reference

pytestmark = pytest.mark.browser
UPLOAD = "Upload a DICOM .zip or a T1 (NIfTI) and build"
# The bounding box of the mesh the page draws for a scene node: [min x, y, z, max x, y, z] mm.
BBOX_JS = """n => { const o = window.__viserMutable.nodeRefFromName[n]; if (!o) return null; let b = null;
  o.traverse(c => { if (b === null && c.geometry && c.geometry.attributes && c.geometry.attributes.position) {
    const a = c.geometry.attributes.position.array; b = [1e9, 1e9, 1e9, -1e9, -1e9, -1e9];
    for (let i = 0; i < a.length; i += 3) for (let j = 0; j < 3; j++) { b[j] = Math.min(b[j], a[i + j]); b[3 + j] = Math.max(b[3 + j], a[i + j]); } } });
  return b; }"""


@pytest.fixture(scope="module")
def app(tmp_path_factory):
    a = start_app(tmp_path_factory.mktemp("subject_app"))
    yield a
    a.stop()
    assert a.internal_errors == [], a.internal_errors


def _until(cond, timeout=240.0, what="condition"):
    t0 = time.monotonic()
    while not cond():
        if time.monotonic() - t0 > timeout:
            raise TimeoutError(what)
        time.sleep(0.05)


def _open_subject_folder(page):
    if not page.get_by_role("button", name=UPLOAD).is_visible():
        page.get_by_text("Subject", exact=True).first.click()
    page.get_by_role("button", name=UPLOAD).wait_for()


def _build_for_two_browsers(app, browser, filename, content, name, timeout_s=400.0):
    from stimnav.app.scene import display_mesh

    pa, ua, _ = open_page(browser, app, 1)
    pb, ub, _ = open_page(browser, app, 2)
    for p in (pa, pb):
        _open_subject_folder(p)
    ua.find(SubjectPanel).new_name.value = name  # the name the operator gives (set for this browser's panel)
    before = np.asarray(pb.evaluate(BBOX_JS, "/subject/skin"))
    h0 = len(app.subjects.history)  # this build's progress, not an earlier build's in this app
    t0 = time.monotonic()
    upload(pa, UPLOAD, filename, content)
    pb.get_by_text(f"Building {name}").first.wait_for(timeout=120000)  # the other browser sees the progress
    print(f"\nupload sent and progress seen: {time.monotonic() - t0:.1f} s")
    shot(pb, f"20_{name}_progress_second_browser")
    for p in (pa, pb):
        p.get_by_text("now the live subject").first.wait_for(timeout=timeout_s * 1000)
    print(f"live in both pages: {time.monotonic() - t0:.1f} s ({app.subjects.status.message})")
    assert app.subject.name == name
    v = display_mesh(app.meshes["skin"])[0]
    want = np.concatenate([v.min(0), v.max(0)])
    for p in (pa, pb):  # the new head is drawn in both browsers
        p.wait_for_function(f"([n, w]) => {{ const b = ({BBOX_JS})(n); return !!b && b.every((x, i) => Math.abs(x - w[i]) < 0.5); }}",
                            arg=["/subject/skin", want.tolist()], timeout=30000)
    assert np.abs(want - before).max() > 5.0  # not the built-in head's
    fr = [f for _, f in app.subjects.history[h0:]]
    assert len(fr) >= 2 and fr == sorted(fr) and fr[-1] > fr[0]
    return (pa, app.clients[ua.client_id]), (pb, app.clients[ub.client_id])


@pytest.mark.slow
def test_dicom_zip_upload_builds_a_live_subject_for_two_browsers_and_a_clicked_landmark_registers(app, browser):
    # the scanner's zip, as an operator uploads it; the NIfTI upload is built through the app in
    # tests/app/test_subject_live.py (one full build in a browser is enough to show the page side)
    folder = reference("real_heads", "trio_mprage_dicom")
    b = io.BytesIO()
    with zipfile.ZipFile(b, "w", zipfile.ZIP_STORED) as z:
        for p in sorted(folder.glob("*.dcm"), reverse=True):  # any file order
            z.write(p, f"Rorden_scan/{p.name}")
    (pa, ua), (pb, ub) = _build_for_two_browsers(app, browser, "Upgrade_Test_Rorden.zip", b.getvalue(), "p02", timeout_s=400.0)
    assert "cortex" in app.meshes  # the subject's own brain surface
    for p in (pa, pb):
        p.wait_for_function("n => !!(window.__viserMutable && window.__viserMutable.nodeRefFromName[n])", arg="/subject/cortex", timeout=30000)
    shot(pa, "23_p02_dicom_live")
    ids = ("Rorden", "Upgrade Test", "Upgrade^Test", "19701112", "GSU/GT CABI")
    for p in (pa, pb):
        text = p.content()
        assert not any(s in text for s in ids)
    home = app.subjects.home
    for f in home.rglob("*"):
        if f.is_file():
            data = f.read_bytes()
            assert not any(s.encode() in data for s in ids), f
    assert ("target on cortex" in ua.find(TargetsPanel).modes) == ("cortex" in app.meshes)  # offered only with a brain surface
    shot(pa, "21_p02_live")
    # Set the nasion by clicking the skin where the camera (re-aimed at the new head) sees it.
    client = ua.client
    centre = app.meshes["skin"].bounding_box.centroid
    _until(lambda: np.linalg.norm(np.asarray(client.camera.look_at) - centre) < 1.0, 20, "the camera aimed at the new head")
    _open_subject_folder(pa)
    select_option(pa, "Landmark to set", "nasion")
    pa.get_by_role("button", name="Set this landmark: click the skin").click()
    _until(lambda: ua.find(SubjectPanel)._pick == "nasion", 10, "landmark pick armed")
    truth = visible_skin_point(app, client, toward_mm=centre + np.array([-40.0, 60.0, 40.0]))
    wait_frames(pa, 3)  # the page has drawn with the re-aimed camera
    cam = client.camera
    x, y = page_xy(pa, client, truth)
    print(f"\ncamera {np.round(cam.position, 1)} -> {np.round(cam.look_at, 1)}, image {cam.image_width}x{cam.image_height}; click {x:.0f},{y:.0f}")
    pa.mouse.click(x, y)
    pa.get_by_text("the registration uses it").first.wait_for(timeout=20000)
    got = app.subject.landmarks["nasion"]
    print(f"\nclicked landmark lands {np.linalg.norm(got - truth):.2f} mm from the projected skin point")
    assert np.linalg.norm(got - truth) < 2.0
    skin = app.meshes["skin"]
    for k, d in (("vertex", [0, 0, 1]), ("lpa", [-1, 0, 0]), ("rpa", [1, 0, 0])):
        app.subjects.set_landmark(k, skin.vertices[np.argmax(skin.vertices @ np.array(d, float))])
    # The registration, from the page, uses the clicked nasion.
    pa.get_by_text("Registration", exact=True).first.click()
    pa.get_by_role("button", name="Acquire all landmarks").click()
    n = len(app.subject.landmarks)  # the found ones (inion too) with the four set here
    assert n >= 4
    _until(lambda: len(app.session.state.registration.acquired_head_mm) == n, 20, "every landmark acquired")
    pa.get_by_role("button", name="Register").click()
    _until(lambda: app.registration.result is not None, 20, "registered")
    pa.get_by_text(re.compile(r"FRE \d")).first.wait_for(timeout=20000)
    res = app.registration.result
    M = res.a_from_b
    h = np.asarray(app.session.state.registration.acquired_head_mm["nasion"])
    err = np.linalg.norm(M[:3, :3] @ h + M[:3, 3] - got)
    print(f"registered: FRE {res.fre_mm:.2f} mm; the clicked nasion's touch maps {err:.2f} mm from it")
    assert err < 4.0 and res.fre_mm < 4.0
    shot(pa, "22_p02_registered_with_clicked_landmark")
    # Both browsers can switch back to the built-in head.
    _open_subject_folder(pb)
    select_option(pb, "Subject", "colin27")
    pb.get_by_role("button", name="Open this subject").click()
    _until(lambda: app.subject.name == "colin27", 60, "switched back to colin27")
    pa.close()
    pb.close()


def test_the_page_asks_for_the_token_and_opens_with_it(browser, tmp_path):
    from tests.app_harness import VIEWPORT, wait_scene_node

    gated = start_app(tmp_path, access_token="open-sesame-42")
    try:
        ctx = browser.new_context(viewport=VIEWPORT)
        page = ctx.new_page()
        page.goto(gated.url)
        page.locator("#token").wait_for()
        assert gated.clients == {}  # no GUI, no scene for a page without the token
        page.fill("#token", "wrong")
        page.click("#token-submit")
        page.locator("#token-error").wait_for()
        assert gated.clients == {}
        shot(page, "24_token_asked")
        page.fill("#token", "open-sesame-42")
        page.click("#token-submit")
        gated.wait_clients(1)
        wait_scene_node(page, "/subject/skin")
        ctx.close()
    finally:
        gated.stop()
    assert gated.internal_errors == []
