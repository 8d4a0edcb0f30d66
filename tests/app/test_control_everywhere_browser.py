"""Control on every action that changes the session, with two real browsers: while one holds
control, the other sees the Subject, plan and navigator controls disabled, and what it forces
anyway (the messages a hostile page can send for a disabled widget, dispatched the way viser
dispatches them) is refused with a notification: upload and build, *Open this subject*, plan
upload, navigator import, landmark edit. The holder's own do the same things and succeed."""

from __future__ import annotations

import uuid
import zipfile
import io

import numpy as np
import pytest

from tests.app_harness import browser, open_page, running_app, upload, wait_notification  # noqa: F401
from tests.conftest import reference

pytestmark = pytest.mark.browser
DICOM = ("real_heads", "trio_mprage_dicom")
LOCALITE = ("nnav", "localite", "Session_20120925103137328", "InstrumentMarkers", "RAS_InstrumentMarker20170316160859032.xml")


@pytest.fixture(scope="module")
def app(tmp_path_factory):
    yield from running_app(tmp_path_factory, "control", tool="coil")  # navigators' files hold coil poses


def two_series_zip() -> bytes:
    """Eight slices of the real Siemens series and the same eight as a second series: an upload
    the build asks the operator about (which series?), so it is accepted without a long build."""
    import pydicom

    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_STORED) as z:
        for k, p in enumerate(sorted(reference(*DICOM).iterdir())[:8]):
            z.write(p, f"a/{p.name}")
            ds = pydicom.dcmread(str(p))
            ds.SeriesInstanceUID = ds.SeriesInstanceUID + ".2"
            ds.SeriesNumber = 77
            out = io.BytesIO()
            ds.save_as(out)
            z.writestr(f"b/{k}.dcm", out.getvalue())
    return buf.getvalue()


def handle_of(ui, panel_cls: str, attr: str):
    panel = next(s for s in ui.sections if type(s).__name__ == panel_cls)
    return panel, getattr(panel, attr)


def force_click(ui, handle) -> None:
    """What viser does when this page's click (or value) message arrives, disabled or not."""
    import viser

    for cb in list(handle._impl.update_cb):
        cb(viser.GuiEvent(ui.client, ui.client_id, handle))


def force_upload(ui, handle, name: str, content: bytes) -> None:
    """What viser does with an upload this page sends: its start message, then its parts."""
    from viser import _messages

    iface, tid = ui.client.gui._websock_interface, uuid.uuid4().hex
    start = _messages.FileTransferStartUpload(source_component_uuid=handle._impl.uuid, transfer_uuid=tid, filename=name,
                                              mime_type="", part_count=1, size_bytes=len(content))
    part = _messages.FileTransferPart(source_component_uuid=handle._impl.uuid, transfer_uuid=tid, part_index=0, content=content)
    for msg in (start, part):
        for cb in list(iface._incoming_handlers[type(msg)]):
            cb(ui.client_id, msg)


def button_disabled(page, label: str) -> bool:
    return page.evaluate("l => { const b = [...document.querySelectorAll('button')].find(b => b.textContent.trim() === l); return !!b && b.disabled; }", label)


def wait_enabled(page, label: str, enabled: bool = True) -> None:
    page.wait_for_function("([l, e]) => { const b = [...document.querySelectorAll('button')].find(b => b.textContent.trim() === l); return !!b && b.disabled !== e; }",
                           arg=[label, enabled])


def test_a_viewer_is_refused_every_change_and_the_holder_makes_them(app, browser):
    holder, h_ui, _ = open_page(browser, app, 1)
    holder.get_by_role("button", name="Take control").click()
    holder.get_by_text("hold control").first.wait_for()
    viewer, v_ui, _ = open_page(browser, app, 2)
    viewer.get_by_text(f"browser {h_ui.client_id} holds control").first.wait_for()
    for page in (holder, viewer):
        for folder in ("Subject", "Export", "Import / Export: other navigators"):
            page.get_by_text(folder, exact=True).first.click()

    # The viewer sees them disabled; the holder does not.
    labels = ("Open this subject", "Upload a DICOM .zip or a T1 (NIfTI) and build", "Upload a plan (JSON)",
              "Import a navigator file", "Set this landmark: click the skin")
    for label in labels:
        wait_enabled(viewer, label, enabled=False)
        assert not button_disabled(holder, label), label
    assert not button_disabled(viewer, "STOP") and not button_disabled(viewer, "Reset window")  # STOP and own view stay

    # Forced from the viewer: each refused, the session unchanged.
    src = reference(*LOCALITE)
    records_before = len(app.session.records())
    _, up = handle_of(v_ui, "SubjectPanel", "upload")
    force_upload(v_ui, up, "scan.zip", two_series_zip())
    wait_notification(viewer, "so it cannot upload")
    _, plan_up = handle_of(v_ui, "ExportPanel", "upload")
    force_upload(v_ui, plan_up, "plan.json", b'{"format": "stimnav-plan"}')
    _, nav_up = handle_of(v_ui, "FormatsPanel", "upload")
    force_upload(v_ui, nav_up, src.name, src.read_bytes())
    subj, open_button = handle_of(v_ui, "SubjectPanel", "open")
    subj.choice.value = "fsaverage"
    force_click(v_ui, open_button)
    _, pick = handle_of(v_ui, "SubjectPanel", "pick")
    force_click(v_ui, pick)
    subj._pick = "nasion"  # armed before control changed hands: the click on the skin is refused too
    nasion = np.asarray(app.subject.landmarks["nasion"], float)
    v_ui.on_scene_click(nasion + [0.0, 200.0, 0.0], np.array([0.0, -1.0, 0.0]))
    refusals = [b for t, b in v_ui.notices if "does not hold control" in b]
    assert len(refusals) == 6, v_ui.notices
    assert app.subject.name == "colin27" and app.subjects.status is None and app.plan.plan is None
    assert np.allclose(app.subject.landmarks["nasion"], nasion) and app.session.state.targets == []
    kinds = [e["kind"] for e in app.session.records()[records_before:]]
    assert not any(k in kinds for k in ("upload_accepted", "plan_uploaded", "navigator_imported", "landmark_moved", "subject_switched")), kinds
    assert not (app.session.folder / "imports").exists()

    # The holder: the same actions, through its page, succeed.
    upload(holder, "Import a navigator file", src.name, src.read_bytes())
    wait_notification(holder, "Navigator file imported")
    assert [t.name for t in app.session.state.targets] == ["M0", "M+45", "M-45", "P0", "P-45", "P+45"]
    plan = app.plan.plan.model_dump_json().encode()
    upload(holder, "Upload a plan (JSON)", "again.plan.json", plan)
    _wait(lambda: any(e["kind"] == "plan_uploaded" and e.get("name") == "again.plan.json" for e in app.session.records()))
    upload(holder, "Upload a DICOM .zip or a T1 (NIfTI) and build", "scan.zip", two_series_zip())
    holder.get_by_text("2 image series in the upload: choose one").first.wait_for(timeout=120000)
    holder.get_by_role("button", name="Cancel this upload").click()
    _wait(lambda: app.subjects.status is None)
    h_subj, _ = handle_of(h_ui, "SubjectPanel", "pick")
    h_subj.landmark.value = "nasion"
    holder.get_by_role("button", name="Set this landmark: click the skin").click()
    holder.get_by_role("button", name="Click the skin for nasion…").wait_for()
    # the click on the skin, as the page sends it (a ray from the camera): from above the head's top
    top = app.meshes["skin"].vertices[np.argmax(app.meshes["skin"].vertices[:, 2])]
    h_ui.on_scene_click(top + [0.0, 0.0, 100.0], np.array([0.0, 0.0, -1.0]))
    assert np.linalg.norm(np.asarray(app.subject.landmarks["nasion"]) - top) < 2.0
    holder.get_by_label("Subject", exact=True).first.wait_for()
    h_subj.choice.value = "fsaverage"
    holder.get_by_role("button", name="Open this subject").click()
    _wait(lambda: app.subject.name == "fsaverage", timeout=60)
    viewer.get_by_text("fsaverage").first.wait_for()
    assert app.internal_errors == []
    holder.close()
    viewer.close()


def _wait(cond, timeout: float = 30.0) -> None:
    """Server-side state the page's action changes, polled (the page has no event for it)."""
    import time

    t0 = time.monotonic()
    while not cond():
        if time.monotonic() - t0 > timeout:
            raise TimeoutError("the change never came")
        time.sleep(0.02)


def test_an_upload_over_its_bound_is_refused_at_its_start_and_none_of_it_is_kept(app, browser):
    from viser import _messages

    page, ui, _ = open_page(browser, app, 1)
    _, up = handle_of(ui, "SubjectPanel", "upload")
    gui, iface = ui.client.gui, ui.client.gui._websock_interface
    fired = []
    up.on_upload(lambda e: fired.append(e))
    # announced at 500 MB (the bound is 400 MB): refused at the start message, its parts dropped as they come
    tid = uuid.uuid4().hex
    msgs = [_messages.FileTransferStartUpload(source_component_uuid=up._impl.uuid, transfer_uuid=tid, filename="big.nii.gz",
                                              mime_type="", part_count=1000, size_bytes=500_000_000)]
    msgs += [_messages.FileTransferPart(source_component_uuid=up._impl.uuid, transfer_uuid=tid, part_index=i, content=b"\0" * 1024)
             for i in range(3)]
    for m in msgs:
        for cb in list(iface._incoming_handlers[type(m)]):
            cb(ui.client_id, m)
    wait_notification(page, "over the 400 MB limit")
    assert tid not in gui._current_file_upload_states and fired == []
    # a page that announces 10 bytes and sends a megabyte: dropped at that part
    tid = uuid.uuid4().hex
    for m in (_messages.FileTransferStartUpload(source_component_uuid=up._impl.uuid, transfer_uuid=tid, filename="t1.nii",
                                                mime_type="", part_count=2, size_bytes=10),
              _messages.FileTransferPart(source_component_uuid=up._impl.uuid, transfer_uuid=tid, part_index=0, content=b"\0" * (1 << 20))):
        for cb in list(iface._incoming_handlers[type(m)]):
            cb(ui.client_id, m)
    wait_notification(page, "sent more bytes than it announced")
    assert tid not in gui._current_file_upload_states and fired == [] and app.subjects.status is None
    page.close()
