"""The app's workflow without a browser: registration with the simulated pointer, planning,
exports, plan upload checks, robot posture. Ground truth is the simulated room's."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest

from stimnav.app.server import AppConfig, StimnavApp
from tests.conftest import wait_until
from stimnav.app.uploads import UploadError
from tests.app_harness import running_app


@pytest.fixture(scope="module")
def app(tmp_path_factory):
    yield from running_app(tmp_path_factory, "wf")


def test_registration_recovers_the_true_head_pose(app):
    ctl = app.registration
    ctl.clear()
    with pytest.raises(ValueError, match="at least 3"):
        for name in list(app.subject.landmarks)[:2]:
            ctl.acquire(name)
        ctl.fit()
    for name in app.subject.landmarks:
        ctl.acquire(name)
    res = ctl.fit()
    # 1 mm RMS pointer placement + 0.25 mm tracker noise over 5 landmarks: FRE of that order.
    assert 0.1 < res.fre_mm < 2.5
    true = app.room.image_from_head_true
    est = ctl.image_from_head()
    assert np.linalg.norm(est[:3, 3] - true[:3, 3]) < 5.0
    app.session.state.targets = []
    app.session.add_target([-40.0, -20.0, 60.0], "cortex")
    pred, real = app.registration.predicted_tre(), app.registration.true_tre()
    assert set(pred) == set(real) == {"T1"}
    assert 0.2 < pred["T1"] < 3.0 and real["T1"] < 3.0
    assert app.session.state.registration.fre_mm == pytest.approx(res.fre_mm)
    kinds = [e["kind"] for e in app.session.records()]
    assert kinds.count("landmark_acquired") >= 5 and "registered" in kinds


def test_scalp_refinement_changes_the_registration_by_a_bounded_amount(app):
    ctl = app.registration
    with pytest.raises(ValueError, match="at least 10"):
        ctl.refine()
    ctl.collect_head_points(40)
    before = ctl.image_from_head()
    ref = ctl.refine()
    after = ctl.image_from_head()
    assert app.session.state.registration.refined
    assert ref.rms_after_mm <= ref.rms_before_mm + 1e-9
    assert np.linalg.norm(after[:3, 3] - before[:3, 3]) < 10.0


def test_plan_exports_and_robot_posture(app, tmp_path):
    from stimnav.planning.plan.schema import plan_from_dict

    app.plan.build()
    plan = app.plan.plan
    pose = plan.poses[0]
    T = np.asarray(pose.image_from_tool)
    assert np.linalg.norm(T[:3, 3] - [-40.0, -20.0, 60.0]) < 1.0  # transducer focus on target
    assert pose.reach is not None and pose.reach.robot == app.robot_name
    name, data = app.plan.file("json")
    assert name.endswith("plan.json") and plan_from_dict(json.loads(data)).poses[0].target == "T1"
    assert (app.session.folder / "exports" / name).read_bytes() == data
    assert app.plan.file("csv")[1].decode().count("\n") >= 2
    assert json.loads(app.plan.file("slicer")[1])["markups"]
    if pose.reach.reachable:
        text = app.robot.preview("T1")
        assert "theta1" in text
        # The drawn posture puts the model's tool on the planned pose (through the registration).
        r = app.robot.model
        Tr = app.robot.image_from_robot() @ r.fk(app.robot.q)
        assert np.linalg.norm(Tr[:3, 3] - T[:3, 3]) < 1e-3
        assert np.degrees(np.arccos(np.clip(Tr[:3, 2] @ T[:3, 2], -1, 1))) < 1e-3


@pytest.mark.parametrize(
    "content,words",
    [
        (b"\xff\xfe\x00garbage", "not a text"),
        (b"{not json", "not valid JSON"),
        (b'{"format": "something-else"}', "not a stimnav plan"),
        (b'{"x": NaN}', "NaN"),
        (b"[1, 2]", "JSON object"),
    ],
)
def test_bad_plan_uploads_are_refused_and_change_nothing(app, content, words):
    state = app.session.state.model_dump_json()
    with pytest.raises(UploadError, match=words):
        app.plan.load_upload("p.json", content)
    assert app.session.state.model_dump_json() == state


def test_plan_for_another_subject_or_too_big_is_refused(app):
    app.plan.build()
    raw = json.loads(app.plan.file("json")[1])
    raw["subject"]["name"] = "fsaverage"
    with pytest.raises(UploadError, match="subject 'fsaverage'"):
        app.plan.load_upload("p.json", json.dumps(raw).encode())
    with pytest.raises(UploadError, match="limit"):
        app.plan.load_upload("p.json", b" " * int(app.config.max_plan_mb * 1e6 + 10))


def _registered_with_a_plan(a) -> None:
    """Every landmark touched, the registration fitted, one cortex target planned."""
    for name in a.subject.landmarks:
        a.registration.acquire(name)
    a.registration.fit()
    a.session.add_target([-40.0, -20.0, 60.0], "cortex")
    a.plan.build()


@pytest.mark.slow
def test_restart_resumes_targets_registration_and_plan(tmp_path):
    from stimnav.app.session import SessionError

    a = StimnavApp(AppConfig(port=0, session_dir=tmp_path / "s"))
    try:
        _registered_with_a_plan(a)
        st = a.session.state.model_copy(deep=True)
        with pytest.raises(SessionError, match="another stimnav"):
            StimnavApp(AppConfig(port=0, session_dir=tmp_path / "s"))
    finally:
        a.stop()
    b = StimnavApp(AppConfig(port=0, session_dir=tmp_path / "s"))
    try:
        assert b.session.resumed
        assert b.session.state.targets == st.targets
        assert b.session.state.registration.image_from_head == st.registration.image_from_head
        assert b.plan.plan.poses[0].target == "T1"
        assert b.registration.predicted_tre().keys() == {"T1"}
    finally:
        b.stop()


def test_landmarks_from_a_live_openigtlink_tracker(app):
    """A tracker streaming over OpenIGTLink (robots.io.igtl publisher on loopback) drives the
    same registration: the pointer held on each landmark, the fit recovers the truth."""
    from stimnav.robots.io.igtl import TrackerPublisher
    from stimnav.registration.frames import invert, make_pose
    from stimnav.robots.control.tracking import HEAD, POINTER, device_name

    tracker_from_head = make_pose(np.eye(3), np.array([10.0, 20.0, 1200.0]))
    head_from_image = invert(app.room.image_from_head_true)
    with TrackerPublisher(port=0) as pub:
        app.registration.use_pointer("openigtlink", f"127.0.0.1:{pub.port}")
        try:
            assert "OpenIGTLink" in app.registration.pointer_text
            app.registration.clear()
            for name, p in app.subject.landmarks.items():
                tip = tracker_from_head @ head_from_image @ np.append(p, 1.0)
                t = time.time()
                pub.publish_pose(device_name(HEAD), tracker_from_head, t)
                pub.publish_pose(device_name(POINTER), make_pose(np.eye(3), tip[:3]), t)
                app.pointer.client.wait_for(device_name(POINTER), 5.0, where=lambda m: m.timestamp >= t - 1e-6)
                app.registration.acquire(name)
            res = app.registration.fit()
            assert res.fre_mm < 1e-3  # noise-free poses: exact
            assert np.allclose(app.registration.image_from_head(), app.room.image_from_head_true, atol=1e-3)
            # A marker that stops streaming is refused, not silently reused.
            pub.publish_pose(device_name(POINTER), None, time.time(), valid=False)
            app.pointer.client.wait_for(device_name(POINTER), 5.0, where=lambda m: not m.valid)
            with pytest.raises(ValueError, match="no fresh PointerToTracker"):
                app.registration.acquire("nasion")
        finally:
            app.registration.use_pointer("simulated")
    assert app.session.state.registration.source == "simulated"


@pytest.mark.slow
def test_robot_runs_open_then_closed_loop_and_stops_on_request(tmp_path):
    a = StimnavApp(AppConfig(port=0, session_dir=tmp_path / "s", sim_speed=20.0))
    try:
        with pytest.raises(ValueError, match="Plan tool poses"):
            a.run.start("open_loop", "T1")
        a.session.add_target([-40.0, -20.0, 60.0], "cortex")
        a.plan.build()
        with pytest.raises(ValueError, match="register the head"):
            a.run.start("open_loop", "T1")
        for name in a.subject.landmarks:
            a.registration.acquire(name)
        a.registration.fit()
        a.run.start("open_loop", "T1")
        wait_until(lambda: a.run.done)
        opened = a.run.summary[-1]
        a.run.start("closed_loop", "T1")
        wait_until(lambda: a.run.done)
        closed = a.run.summary[-1]
        # Kim & Lee 2016 Fig. 9 in kind: millimetres open loop, the tracker's noise floor closed loop.
        assert opened["ok"] and opened["positioning_mm"] > 1.0
        assert closed["ok"] and closed["positioning_mm"] < 0.2 and closed["positioning_deg"] < 0.5
        # The true error adds the registration's own error at the target (the TRE), no more.
        assert abs(closed["true_mm"] - a.registration.true_tre()["T1"]) < 0.3
        # The drawn tool (tracked) and robot follow the run.
        st = a.run.state()
        assert st["tool"] is not None and np.linalg.norm(st["tool"][:3, 3] - [-40.0, -20.0, 60.0]) < 1.5
        # STOP from anyone: the supervisor holds; nothing moves until reset.
        a.run.start("follow_head", "T1")
        with pytest.raises(ValueError, match="busy"):  # following never ends by itself
            a.run.start("closed_loop", "T1")
        wait_until(lambda: a.run.room.t > closed["t"] + 0.5)
        a.stop_robot("test stop")
        assert a.run.state()["state"] == "stopped" and a.run.done
        with pytest.raises(ValueError, match="Reset stop"):
            a.run.start("open_loop", "T1")
        a.run.reset("test")
        assert a.run.state()["state"] != "stopped"
        runs = list((a.session.folder / "runs").glob("run-*.jsonl"))
        assert len(runs) == 1
        kinds = [e["kind"] for e in a.session.records()]
        assert kinds.count("move_finished") == 2 and "stop" in kinds and "stop_reset" in kinds
        assert a.internal_errors == [], a.internal_errors
    finally:
        a.stop()
    from stimnav.robots.io.record import read_record

    rec = read_record(runs[0])
    assert {"command", "supervisor"} <= set(rec.kinds())


@pytest.mark.slow
def test_switching_robot_keeps_the_tool_and_redoes_reach(tmp_path):
    a = StimnavApp(AppConfig(port=0, session_dir=tmp_path / "s"))
    try:
        _registered_with_a_plan(a)
        assert a.plan.plan.poses[0].reach.robot == "kim2016"
        with pytest.raises(ValueError, match="carries a coil"):
            a.robot.choose("zorn2012")
        a.robot.choose("najafi2009")
        assert a.robot_name == "najafi2009" and a.session.state.robot == "najafi2009"
        assert a.plan.plan.poses[0].reach.robot == "najafi2009"
        assert a.internal_errors == []
    finally:
        a.stop()


def test_the_robot_is_mounted_for_the_plan_as_a_headless_run_mounts_it(tmp_path):
    """With a plan for the session's targets, the app mounts the robot through
    planning.placement.mounting.mount_for_plan, the code `stimnav simulate --plan` runs: a plan
    adopted with an 8 mm coil gap moves zorn2012's arm centre with its poses; once a target
    moves (the plan is stale) the mount follows the targets again, as before a plan."""
    from stimnav.planning.placement.coil import CoilGeometry
    from stimnav.planning.placement.mounting import mount_for, mount_for_plan
    from stimnav.planning.plan.planner import build_plan

    a = StimnavApp(AppConfig(port=0, session_dir=tmp_path / "s", robot="zorn2012"))
    try:
        _registered_with_a_plan(a)
        plan = a.plan.plan
        want = mount_for_plan("zorn2012", plan, a.subject).image_from_robot
        assert np.allclose(a.subjects.image_from_robot("zorn2012"), want)
        assert plan.poses[0].reach is not None and plan.poses[0].reach.robot == "zorn2012"
        gap = build_plan(a.subject, a.plan.planning_targets(), "coil", coil=CoilGeometry(gap_mm=8.0))
        a.plan.adopt(gap, "plan_uploaded", name="gap.json")
        got = a.subjects.image_from_robot("zorn2012")
        assert np.allclose(got, mount_for_plan("zorn2012", gap, a.subject).image_from_robot)
        assert np.linalg.norm(got[:3, 3] - want[:3, 3]) > 5.0  # the poses 8 mm off the scalp, the arm centre with them
        a.session.state.targets[0] = a.session.state.targets[0].model_copy(update={"point_mm": np.array([-42.0, -18.0, 58.0])})
        poses = np.array([p.image_from_tool for p in build_plan(a.subject, a.plan.planning_targets(), "coil").poses])
        moved = mount_for("zorn2012", a.subject, image_from_tool=poses).image_from_robot
        assert np.allclose(a.subjects.image_from_robot("zorn2012"), moved)
        assert a.internal_errors == []
    finally:
        a.stop()
