"""The app in a real browser: open it, see the head, click on the scalp to add a target."""

from __future__ import annotations

import json
import re
import time

import numpy as np
import pytest

from stimnav.app.server import POSE_STREAM_HZ
from tests.app_harness import (  # noqa: F401
    WS_CLOCK_JS, decode_viser_frame, wait_scene_node,
    app, browser, open_page, page_xy, select_option, shot, upload, visible_skin_point, wait_camera, wait_frames,
    wait_notification,
)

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
    page.close()


def test_a_page_loaded_again_starts_at_the_initial_view(app, browser):
    """A page that loads the client again (a reload, another page of the same browser: its
    script compiled already) starts at the app's initial view, not where viser's client leaves a
    camera whose initial position it dropped: 5 mm from the origin, inside the head. The drop is a
    race (seen on a third plain page of one browser, still there 2 s on, and on every tab this
    harness once used again); StimnavApp._start_camera sets the view when the first report is off it."""
    init = app.server.initial_camera
    for again in range(3):  # pages of one chromium (tests/app_harness.py)
        page, ui, _ = open_page(browser, app, 1)
        if again == 2:
            before = set(app.clients)
            page.reload()
            t0 = time.monotonic()
            while not (new := [u for cid, u in app.clients.items() if cid not in before]):
                assert time.monotonic() - t0 < 30.0, "the reloaded page never connected"
                time.sleep(0.02)
            ui = new[0]
        wait_camera(ui.client, view=init)
        assert np.linalg.norm(np.asarray(ui.client.camera.position) - init.position) < 1.0
        assert np.linalg.norm(np.asarray(ui.client.camera.look_at) - init.look_at) < 1.0
        page.close()


def test_click_on_scalp_adds_target(app, browser):
    page, ui, _ = open_page(browser, app, 1)
    wait_camera(ui.client)
    select_option(page, "Click places", "target on skin")
    page.wait_for_function("() => true")
    truth = visible_skin_point(app, ui.client, toward_mm=np.array([-45.0, 10.0, 80.0]))
    x, y = page_xy(page, ui.client, truth)
    n_before = len(app.session.state.targets)
    wait_frames(page, 2)  # the view drawn from the camera the click was computed from
    page.mouse.click(x, y)
    page.get_by_text("T1", exact=True).first.wait_for()
    shot(page, "02_target_added")
    assert len(app.session.state.targets) == n_before + 1
    t = app.session.state.targets[-1]
    err = np.linalg.norm(np.asarray(t.entry_mm) - truth)
    print(f"\nclicked scalp point of {t.name} lands {err:.2f} mm from the projected scalp point")
    assert t.surface == "skin"
    assert err < 2.0
    # The target is the cortex point nearest that scalp point.
    cortex = app.meshes["cortex"]
    depth = float(np.linalg.norm(np.asarray(t.point_mm) - truth))
    print(f"target {depth:.1f} mm under the scalp")
    assert cortex.nearest.on_surface(np.asarray([t.point_mm]))[1][0] < 1e-6
    assert depth <= np.min(np.linalg.norm(cortex.vertices - truth, axis=1)) + 1e-6
    assert 5.0 < depth < 40.0
    page.close()


def _session_files(app):
    return sorted(str(p.relative_to(app.session.folder)) for p in app.session.folder.rglob("*") if p.is_file())


def test_bad_uploads_are_refused_and_leave_the_session_untouched(app, browser):
    page, ui, _ = open_page(browser, app, 1)
    page.get_by_text("Subject", exact=True).first.click()  # open the folder
    state_before = (app.session.folder / "session.json").read_bytes()
    files_before = _session_files(app)
    outside_before = sorted(p.name for p in app.session.folder.parent.iterdir())

    upload(page, "Upload a DICOM .zip or a T1 (NIfTI) and build", "notes.txt", b"hello, not an image\n")
    try:
        wait_notification(page, "is not a DICOM series (.zip) nor a T1 image")
    finally:
        shot(page, "03_upload_not_nifti")

    upload(page, "Upload a DICOM .zip or a T1 (NIfTI) and build", "fake.nii.gz", b"\x1f\x8b" + b"\0" * 400)
    wait_notification(page, "gzip data is damaged")

    app.config.max_nifti_mb = 1.0  # a "huge" file relative to a 1 MB limit, to keep the test fast
    try:
        upload(page, "Upload a DICOM .zip or a T1 (NIfTI) and build", "huge.nii", b"\0" * 2_000_000)
        wait_notification(page, "over the 1 MB limit")
    finally:
        app.config.max_nifti_mb = 400.0

    assert (app.session.folder / "session.json").read_bytes() == state_before
    assert _session_files(app) == files_before  # nothing stored, not even in uploads/
    assert sorted(p.name for p in app.session.folder.parent.iterdir()) == outside_before
    rejected = [e for e in app.session.records() if e["kind"] == "upload_rejected"]
    assert [e["file_kind"] for e in rejected[-3:]] == ["unknown", "unknown", "unknown"]
    assert ["not a DICOM" in rejected[-3]["reason"], "gzip" in rejected[-2]["reason"], "limit" in rejected[-1]["reason"]] == [True] * 3
    assert not any(n in (app.session.folder / "record.jsonl").read_text() for n in ("notes.txt", "fake.nii.gz", "huge.nii"))  # no file names kept
    page.close()


def test_second_browser_sees_targets_but_needs_control(app, browser):
    p1, ui1, _ = open_page(browser, app, 1)
    if not app.session.state.targets:
        app.session.add_target([-40.0, 10.0, 70.0], "skin")
        app.targets.changed()
    name = app.session.state.targets[0].name
    p1.get_by_role("button", name="Take control").click()
    p1.get_by_text("hold control").first.wait_for()
    assert app.control.holder == ui1.client_id

    p2, ui2, _ = open_page(browser, app, 2)
    p2.get_by_text(name, exact=True).first.wait_for()  # the shared session's target is listed
    p2.get_by_text(f"browser {ui1.client_id} holds control").first.wait_for()
    take2 = p2.get_by_role("button", name="Take control")
    assert take2.is_disabled()
    p2.get_by_text("Robot", exact=True).first.click()
    move2 = p2.get_by_role("button", name="Move open loop")
    move2.wait_for()
    assert move2.is_disabled()
    p2.get_by_text("View only: take control").first.wait_for()
    shot(p2, "04_second_browser_viewing")
    # Forcing it from the viewer is refused server-side too.
    assert not app.control.take(ui2.client_id)
    from stimnav.app.controllers.control import ControlError

    robot_panel = next(x for x in ui2.sections if type(x).__name__ == "RobotPanel")
    with pytest.raises(ControlError):
        robot_panel._move("open_loop")(None)  # what the button would do, called from the viewer

    p1.get_by_role("button", name="Release control").click()
    p2.wait_for_function("() => true")
    p2.get_by_text("nobody holds control").first.wait_for()
    p2.get_by_role("button", name="Take control").click()
    p2.get_by_role("button", name="Release control").wait_for()
    assert app.control.holder == ui2.client_id
    p2.wait_for_function("() => { const b = [...document.querySelectorAll('button')].find(b => b.textContent.trim() === 'Move open loop'); return b && !b.disabled; }")
    p1.get_by_text(f"browser {ui2.client_id} holds control").first.wait_for()
    p2.get_by_role("button", name="Release control").click()
    p1.close()
    p2.close()


def test_download_the_session_record(app, browser):
    page, ui, _ = open_page(browser, app, 1)
    page.get_by_text("Export", exact=True).first.click()
    with page.expect_download() as dl:
        page.get_by_role("button", name="Download session record").click()
    path = dl.value.path()
    lines = [json.loads(ln) for ln in open(path) if ln.strip()]
    on_disk = app.session.records()
    # What the browser saved is the record as it was: same events, in order, append-only.
    assert lines == on_disk[: len(lines)]
    assert lines[0]["kind"] == "session_started"
    assert any(e["kind"] == "target_added" for e in lines)
    page.close()


def test_register_plan_download_and_reject_a_bad_plan(app, browser):
    import jsonschema

    from stimnav.planning.plan.schema import plan_from_dict, plan_json_schema

    page, ui, _ = open_page(browser, app, 1)
    if not app.session.state.targets:
        app.session.add_target([-40.0, -20.0, 60.0], "cortex")
        app.targets.changed()

    # Registration: touch every landmark with the simulated pointer, fit, read the FRE.
    page.get_by_text("Registration", exact=True).first.click()
    page.get_by_role("button", name="Acquire all landmarks").click()
    page.get_by_role("button", name="Register").wait_for()
    page.wait_for_function("() => ![...document.querySelectorAll('button')].find(b => b.textContent.trim() === 'Register').disabled")
    page.get_by_role("button", name="Register").click()
    page.get_by_text(re.compile(r"FRE \d+\.\d\d mm")).first.wait_for()
    st = app.session.state.registration
    assert st.fre_mm is not None and 0.05 < st.fre_mm < 3.0  # 1 mm pointer placement + 0.25 mm tracker noise
    page.get_by_text(f"FRE {st.fre_mm:.2f} mm").first.wait_for()
    page.get_by_text("Predicted TRE").first.wait_for()
    # The fit recovers the simulator's true head-marker pose to within the noise.
    true = app.registration.true_tre()
    assert true and max(true.values()) < 3.0
    shot(page, "05_registered")

    # Plan the tool pose of every target.
    page.get_by_role("button", name="Plan tool poses").click()
    wait_notification(page, "tool poses planned")
    plan = app.plan.plan
    assert plan is not None and len(plan.poses) == len(app.session.state.targets)
    sel = app.session.state.selected
    pose = app.plan.pose_for(sel)
    T = np.asarray(pose.image_from_tool)
    # Transducer: the focus is on the target.
    assert np.linalg.norm(T[:3, 3] - np.asarray(app.session.target(sel).point_mm)) < 1.0
    page.wait_for_function("() => !!window.__viserMutable.nodeRefFromName['/plan_tool']")
    shot(page, "06_planned")

    # Download the plan as JSON and validate it against the plan schema.
    page.get_by_text("Export", exact=True).first.click()
    with page.expect_download() as dl:
        page.get_by_role("button", name="Download plan (JSON)").click()
    raw = json.loads(open(dl.value.path()).read())
    jsonschema.validate(raw, plan_json_schema())
    assert plan_from_dict(raw).poses[0].target == plan.poses[0].target
    with page.expect_download() as dl:
        page.get_by_role("button", name="Download plan (CSV)").click()
    assert open(dl.value.path()).read().count("\n") >= 1 + len(plan.poses)

    # A malformed plan is refused with a notification; the session stays as it was.
    state_before = (app.session.folder / "session.json").read_bytes()
    bad = dict(raw)
    bad["poses"] = [dict(raw["poses"][0], image_from_tool=[[1, 0], [0, 1]])]
    upload(page, "Upload a plan (JSON)", "broken-plan.json", json.dumps(bad).encode())
    wait_notification(page, "broken-plan.json")
    upload(page, "Upload a plan (JSON)", "notes.json", b"{ this is not json")
    wait_notification(page, "is not valid JSON")
    shot(page, "07_bad_plan_refused")
    assert (app.session.folder / "session.json").read_bytes() == state_before
    # A good plan round-trips: upload what was downloaded.
    upload(page, "Upload a plan (JSON)", "good-plan.json", json.dumps(raw).encode())
    wait_notification(page, "Plan loaded")
    assert [t.name for t in app.session.state.targets] == [t.name for t in plan.targets]
    page.close()


def test_live_tool_pose_stream_reaches_the_browser(app, browser):
    """The app streams the tool pose at 75 Hz; the browser receives it (counted at the page)
    and draws the tool where the stream says."""
    page = browser.shared_page()
    page.add_init_script(WS_CLOCK_JS)
    frames: list[tuple[float, bytes]] = []
    page.on("websocket", lambda ws: ws.on("framereceived", lambda p: frames.append((time.perf_counter(), p))))
    page.goto(app.url)
    wait_scene_node(page, "/subject/skin")

    def circle(t: float) -> np.ndarray:
        T = np.eye(4)
        T[:3, 3] = [60.0 * np.cos(t), 60.0 * np.sin(t), 130.0]
        return T

    app.pose_source = circle
    try:
        page.wait_for_function("() => !!window.__viserMutable.nodeRefFromName['/tool']")
        n0 = page.evaluate("() => window.__wsTimes.length")
        k0 = len(frames)
        page.wait_for_function(f"() => window.__wsTimes.length >= {n0 + 120}", timeout=30000)
        times = page.evaluate(f"() => window.__wsTimes.slice({n0})")
        got = frames[k0:]
        app.pose_source = None
        # Where the browser drew the tool is a pose from the stream (on the circle, z = 130).
        wait_frames(page, 1)
        p = page.evaluate("() => window.__viserMutable.nodeRefFromName['/tool'].position.toArray()")
    finally:
        app.pose_source = None
    assert abs(np.hypot(p[0], p[1]) - 60.0) < 1e-3 and abs(p[2] - 130.0) < 1e-3
    with_tool = [ts for ts, pl in got if any(m.get("name") == "/tool" for m in decode_viser_frame(pl))]
    assert len(with_tool) >= 0.8 * len(got)  # the stream is what the page received
    rate = (len(times) - 1) / ((times[-1] - times[0]) / 1000.0)
    print(f"\npose stream: {rate:.1f} messages/s received by the page (streamed at {POSE_STREAM_HZ:g} Hz)")
    shot(page, "08_live_tool")
    page.close()


def _ensure_registered_and_planned(app) -> str:
    if app.session.state.registration.image_from_head is None:
        for name in app.subject.landmarks:
            app.registration.acquire(name)
        app.registration.fit()
    if not app.session.state.targets:
        app.session.add_target([-40.0, -20.0, 60.0], "cortex")
    if app.session.state.plan is None or app.plan.pose_for(app.session.state.selected) is None:
        app.plan.build()
    app.targets.changed()
    return app.session.state.selected


def _notification_number(page, title: str, label: str) -> float:
    import re

    loc = page.get_by_text(title).last
    loc.wait_for(timeout=60000)
    text = page.locator("body").inner_text()
    m = re.findall(rf"{label} ([0-9.]+) mm", text)
    assert m, text[-2000:]
    return float(m[-1])


def test_open_loop_then_closed_loop_brings_the_error_below_0p2_mm(app, browser):
    target = _ensure_registered_and_planned(app)
    page, ui, _ = open_page(browser, app, 1)
    page.get_by_text("Robot", exact=True).first.click()
    page.get_by_role("button", name="Take control").click()
    page.get_by_role("button", name="Release control").wait_for()

    page.get_by_role("button", name="Move open loop").click()
    open_mm = _notification_number(page, "Open loop done", "positioning error")
    shot(page, "09_open_loop")
    page.get_by_role("button", name="Correct closed loop").click()
    closed_mm = _notification_number(page, "Closed loop done", "positioning error")
    page.get_by_text("Open vs closed loop").first.wait_for()
    shot(page, "10_closed_loop")
    print(f"\nopen loop {open_mm:.2f} mm -> closed loop {closed_mm:.2f} mm (shown in the page)")
    # The page shows the simulator's truth for the last moves of this target.
    rows = [r for r in app.run.summary if r["target"] == target]
    assert rows[-2]["move"] == "open loop" and rows[-1]["move"] == "closed loop"
    assert abs(rows[-1]["positioning_mm"] - closed_mm) < 0.006
    assert open_mm > 1.0  # the simulated robot's model and calibration errors, open loop
    assert closed_mm < 0.2
    assert rows[-1]["measured_mm"] < 0.3

    # Reload during a run: the robot is stopped and every page says why; nothing acknowledged is lost.
    n_records = len(app.session.records())
    page.get_by_role("button", name="Follow the head").click()
    page.wait_for_function("() => true")
    assert _wait(lambda: not app.run.done)
    page.reload()
    app.wait_clients(1)
    page.get_by_text("STOPPED").first.wait_for(timeout=30000)
    shot(page, "11_reload_stopped")
    st = app.run.state()
    assert st["state"] == "stopped" and not st["busy"]
    kinds = [e["kind"] for e in app.session.records()[n_records:]]
    assert "control_lost" in kinds and "stop" in kinds
    assert app.control.holder is None
    page.close()


def _wait(pred, timeout: float = 10.0) -> bool:
    t0 = time.monotonic()
    while not pred():
        if time.monotonic() - t0 > timeout:
            return False
        time.sleep(0.02)
    return True
