"""The aiming view headless: the errors come from the tracker's measurement, trials record the
time to tolerance, the reslice samples the plane through the live tool axis."""

from __future__ import annotations

import math

import numpy as np
import pytest

from stimnav.app.aiming_draw import bullseye, reslice_along_axis
from stimnav.app.slices import Window
from stimnav.planning.placement.aiming import AimingTolerance, aiming_errors
from stimnav.planning.subject.volume import Volume
from stimnav.registration.frames import exp_so3, invert, make_pose


@pytest.fixture(scope="module")
def app(tmp_path_factory):
    from stimnav.app.server import AppConfig, StimnavApp

    a = StimnavApp(AppConfig(port=0, session_dir=tmp_path_factory.mktemp("aim") / "session"))
    yield a
    a.stop()


@pytest.fixture
def ctl(app):

    c = app.aiming
    P = make_pose(exp_so3(np.array([2.6, 0.3, 0.2])), np.array([-40.0, -20.0, 60.0]))
    c.set_plan(P, P[:3, 3])
    yield c
    c.set_plan(None, None)


def test_errors_are_those_of_the_tracker_measurement(app, ctl):
    P, target = ctl.planned()
    D = make_pose(exp_so3(np.array([math.radians(4.0), 0.0, 0.0])), np.array([5.0, -3.0, 1.5]))
    ctl.move_hand(P @ D)
    f = ctl.measure()
    assert f.errors is not None and f.head_pose is not None and f.tool_pose is not None
    # what the view computed is exactly the navigator's errors of the measured pose
    live = f.image_from_head @ invert(f.head_pose) @ f.tool_pose
    want = aiming_errors(P, live, target, ctl.tolerance)
    assert f.errors == want
    # and the measurement is the true hand pose up to the tracker's noise (0.25 mm RMS)
    truth = aiming_errors(P, P @ D, target, ctl.tolerance)
    assert truth.scalp_x_mm == pytest.approx(5.0) and truth.tilt_deg == pytest.approx(4.0)
    assert abs(f.errors.scalp_x_mm - 5.0) < 1.5 and abs(f.errors.depth_mm - 1.5) < 1.5
    assert abs(f.errors.tilt_deg - 4.0) < 1.5
    assert not f.errors.on_target
    assert ctl.frame_by_seq(f.seq) is f


def test_trial_records_time_to_tolerance_and_final_errors(app, ctl):
    P, _ = ctl.planned()
    tr = ctl.start_trial()
    assert not ctl.measure().errors.on_target  # starts roughly placed, off target
    assert tr.time_to_tolerance_s is None
    ctl.move_hand(P)
    f = ctl.measure()
    assert f.errors.on_target
    assert tr.time_to_tolerance_s is not None and 0.0 <= tr.time_to_tolerance_s <= f.t - tr.started_s + 1e-9
    done = ctl.finish_trial()
    s = done.summary()
    assert s["true"]["position_mm"] == pytest.approx(0.0, abs=1e-9)
    assert s["measured"]["on_target"] is True and s["duration_s"] >= s["time_to_tolerance_s"]
    rec = [r for r in app.session.records() if r.get("kind") == "aiming_trial"]
    assert rec and rec[-1]["time_to_tolerance_s"] == pytest.approx(s["time_to_tolerance_s"])
    with pytest.raises(ValueError, match="no trial running"):
        ctl.finish_trial()


def test_reslice_samples_the_plane_through_the_tool_axis():
    # A volume whose intensity is the image x coordinate (mm), 1 mm voxels centred on 0.
    n = 121
    ax = np.arange(n) - 60.0
    data = np.broadcast_to(ax[:, None, None], (n, n, n)).astype(np.float32) + 100.0
    vol = Volume(np.ascontiguousarray(data), make_pose(np.eye(3), np.array([-60.0, -60.0, -60.0])))
    T = make_pose(exp_so3(np.array([0.0, 0.0, 0.0])), np.array([5.0, 0.0, 0.0]))  # tool x = image x
    win = Window(level=100.0, width=200.0)
    img = reslice_along_axis(vol, T, win, axis=0, half_width_mm=20, above_mm=10, below_mm=10)
    assert img.shape == (21, 41, 3)
    # column c is image x = 5 + (c - 20) mm; grey = (x + 100 - 0) / 200 * 255
    row = img[2, :, 0].astype(float)  # away from the drawn tool-tip tick
    xs = 5.0 + np.arange(41) - 20.0
    expect = np.round((xs + 100.0) / 200.0 * 255.0)
    ok = np.ones(41, bool)
    ok[19:22] = False  # the orange axis line
    assert np.abs(row[ok] - expect[ok]).max() <= 1.0
    # the y-z plane through the same axis is constant (x = 5 everywhere but the axis line)
    img_y = reslice_along_axis(vol, T, win, axis=1, half_width_mm=20, above_mm=10, below_mm=10)
    assert np.ptp(img_y[2, ok, 0]) <= 1
    with pytest.raises(ValueError, match="reslice axis"):
        reslice_along_axis(vol, T, win, axis=2)


def test_bullseye_colour_follows_on_target():
    P = make_pose(exp_so3(np.array([0.3, -0.2, 0.1])), np.array([1.0, 2.0, 3.0]))
    tol = AimingTolerance()
    on = bullseye(P, P, aiming_errors(P, P, tolerance=tol), tol)
    L = P @ make_pose(np.eye(3), np.array([8.0, 0.0, 0.0]))
    off = bullseye(P, L, aiming_errors(P, L, tolerance=tol), tol)
    assert on.shape == off.shape and on.dtype == np.uint8
    assert tuple(on[1, on.shape[1] // 2]) == (40, 170, 60)  # green frame
    assert tuple(off[1, off.shape[1] // 2]) == (210, 40, 40)  # red frame
    # the live centre (blue dot) sits 8 mm to the right (+x) of the bullseye centre
    s = (260 / 2.0 - 8) / 20.0
    c = 130
    # (4 px below the centre row: the black self-rotation tick runs along +x from the dot)
    assert tuple(off[c + 4, int(round(c + 8 * s))]) == (40, 90, 240)
    assert tuple(on[c + 4, c]) == (40, 90, 240)
    assert tuple(off[c + 4, c]) != (40, 90, 240)


def test_openigtlink_source_drives_the_errors(app, ctl):
    """A PLUS-like server publishes ToolToTracker and HeadMarkerToTracker: the view measures
    those poses (not the simulated hand)."""
    import time as _time

    from stimnav.robots.io.igtl import TrackerClient, TrackerPublisher
    from stimnav.robots.control.tracking import HEAD, TOOL, Measurement

    P, target = ctl.planned()
    i_from_h, _ = ctl.image_from_head()
    tracker_from_head = make_pose(exp_so3(np.array([3.0, 0.1, 0.0])), np.array([20.0, -50.0, 1200.0]))
    live = P @ make_pose(exp_so3(np.array([0.0, math.radians(5.0), 0.0])), np.array([2.0, -1.0, 0.5]))
    tracker_from_tool = tracker_from_head @ invert(i_from_h) @ live
    with TrackerPublisher(port=0) as pub:
        client = TrackerClient(port=pub.port)
        try:
            ctl.use_tracker_client(client, max_age_s=5.0)
            assert pub.wait_for_clients(1, 5.0)
            ctl.move_hand(P)  # the simulated hand is on target, but it is not what is measured now
            pub.publish([Measurement(1.0, HEAD, tracker_from_head, True), Measurement(1.0, TOOL, tracker_from_tool, True)])
            assert client.wait_for("ToolToTracker", 5.0) is not None and client.wait_for("HeadMarkerToTracker", 5.0) is not None
            f = ctl.measure()
            want = aiming_errors(P, live, target, ctl.tolerance)
            assert f.errors is not None
            assert f.errors.tilt_deg == pytest.approx(want.tilt_deg, abs=1e-4)
            assert f.errors.scalp_x_mm == pytest.approx(2.0, abs=1e-3) and f.errors.depth_mm == pytest.approx(0.5, abs=1e-3)
            # the tool marker goes away: not measured, no errors shown
            pub.publish([Measurement(2.0, TOOL, None, False)])
            t0 = _time.monotonic()
            while ctl.measure().errors is not None:
                assert _time.monotonic() - t0 < 5.0, "an invalid tool pose still shows errors"
                _time.sleep(0.01)
        finally:
            ctl.use_tracker_client(None)
    assert ctl.client is None


def test_host_port_parsing():
    from stimnav.app.panels.aiming import parse_host_port

    assert parse_host_port("10.0.0.2:18944") == ("10.0.0.2", 18944)
    assert parse_host_port("18945") == ("127.0.0.1", 18945)
    with pytest.raises(ValueError, match="host:port"):
        parse_host_port("plus-server")
    with pytest.raises(ValueError, match="TCP port"):
        parse_host_port("localhost:70000")
