import socket
import threading

import numpy as np
import pyigtl
import pytest

from stimnav.robots.io.igtl import TrackerClient, TrackerPublisher, transform_message
from stimnav.registration.frames import exp_so3, make_pose
from stimnav.robots.sim.tracker_sim import FacingAway, SimulatedTracker, TrackerConfig
from stimnav.robots.control.tracking import HEAD, POINTER, TOOL, device_name

WAIT = 10.0  # every wait is bounded; on a loaded machine messages still arrive in ms


def pose(seed):
    rng = np.random.default_rng(seed)
    return make_pose(exp_so3(rng.normal(0, 0.5, 3)), rng.uniform([-200, -200, 900], [200, 200, 1500]))


def test_simulated_tracker_over_loopback_reads_back_equal():
    # the tool turns away from the camera now and then: occluded frames go out as INVALID
    trk = SimulatedTracker(TrackerConfig(occlusion={TOOL: FacingAway(50.0)}), seed=1)
    with TrackerPublisher(port=0) as pub, TrackerClient(port=pub.port) as cli:
        assert pub.port > 0
        assert cli.wait_connected(WAIT) and pub.wait_for_clients(1, WAIT)
        seen_invalid = 0
        for k in range(40):
            t = k / 60.0
            truth = {HEAD: pose(3), TOOL: pose(100 + k), POINTER: pose(7)}
            frame = trk.measure(t, truth)
            pub.publish(frame)
            for m in frame:
                got = cli.wait_for(device_name(m.name), WAIT, where=lambda g, t=t: g.timestamp >= t - 1e-9)
                assert got is not None, (k, m.name)
                assert got.timestamp == pytest.approx(t, abs=1e-9)
                assert got.valid == m.valid
                if m.valid:
                    # float32 on the wire: relative 6e-8 of ~1000 mm positions
                    assert np.allclose(got.pose, m.pose, rtol=0, atol=2e-4)
                    assert np.allclose(got.pose[:3, :3], m.pose[:3, :3], atol=1e-6)
                else:
                    assert got.pose is None
                    seen_invalid += 1
                assert got.received is not None
        assert seen_invalid > 0
        assert set(cli.devices()) == {"HeadMarkerToTracker", "ToolToTracker", "PointerToTracker"}
        assert cli.crc_errors == 0 and cli.protocol_errors == 0


def test_publisher_serves_several_clients():
    with TrackerPublisher() as pub, TrackerClient(port=pub.port) as a, TrackerClient(port=pub.port) as b:
        assert pub.wait_for_clients(2, WAIT)
        pub.publish_pose("ToolToTracker", pose(1), 12.5)
        for c in (a, b):
            m = c.wait_for("ToolToTracker", WAIT)
            assert m is not None and np.allclose(m.pose, pose(1), atol=2e-4) and m.timestamp == 12.5


def test_client_reads_a_plus_like_pyigtl_server():
    server = pyigtl.OpenIGTLinkServer(port=0, local_server=True)
    port = server.server_address[1]
    try:
        with TrackerClient(port=port) as cli:
            assert cli.wait_connected(WAIT)
            # PLUS 2.x: header v2, TransformStatus metadata, 20-byte names (full one in metadata)
            ok = pyigtl.TransformMessage(pose(1), timestamp=1700000000.25, device_name="StylusToTracker")
            ok.header_version = 2
            ok.metadata = {"TransformStatus": "OK", "TransformValid": "1"}
            hidden = pyigtl.TransformMessage(np.eye(4), timestamp=1700000000.25, device_name="ToolToTracker")
            hidden.header_version = 2
            hidden.metadata = {"TransformStatus": "INVALID", "TransformValid": "0"}
            long = pyigtl.TransformMessage(pose(2), timestamp=1700000000.5, device_name="HeadMarkerToReferenc")
            long.header_version = 2
            long.metadata = {"TransformStatus": "OK", "IGTL_DEVICE_NAME": "HeadMarkerToReferenceFrame"}
            legacy = pyigtl.TransformMessage(pose(3), timestamp=1700000001.0, device_name="PointerToTracker")  # v1
            text = pyigtl.StringMessage("hello", device_name="Status")  # other types are skipped
            for msg in (text, ok, hidden, long, legacy):
                assert server.send_message(msg, wait=False)
            m = cli.wait_for("PointerToTracker", WAIT)
            assert m is not None and m.valid and np.allclose(m.pose, pose(3), atol=2e-4)
            assert m.timestamp == pytest.approx(1700000001.0, abs=1e-6)
            s = cli.latest("StylusToTracker")
            assert s.valid and np.allclose(s.pose, pose(1), atol=2e-4)
            h = cli.latest("ToolToTracker")
            assert not h.valid and h.pose is None
            assert cli.latest("HeadMarkerToReferenceFrame").valid
            assert cli.latest("Status") is None
            assert cli.age_s("ToolToTracker") == float("inf")  # never valid
            assert cli.protocol_errors == 0 and cli.crc_errors == 0
    finally:
        server.stop()


def test_client_reconnects_after_the_server_goes_away():
    server = pyigtl.OpenIGTLinkServer(port=0, local_server=True)
    port = server.server_address[1]
    with TrackerClient(port=port, reconnect_interval_s=0.05) as cli:
        try:
            assert cli.wait_connected(WAIT)
            server.send_message(pyigtl.TransformMessage(pose(1), timestamp=1.0, device_name="ToolToTracker"), wait=False)
            assert cli.wait_for("ToolToTracker", WAIT) is not None
        finally:
            server.stop()
        assert cli.wait_disconnected(WAIT)
        # the same port comes back (PLUS restarted): the client finds it on its own
        server = pyigtl.OpenIGTLinkServer(port=port, local_server=True)
        try:
            assert cli.wait_connected(WAIT, connections=2)
            server.send_message(pyigtl.TransformMessage(pose(2), timestamp=2.0, device_name="ToolToTracker"), wait=False)
            m = cli.wait_for("ToolToTracker", WAIT, where=lambda m: m.timestamp == 2.0)
            assert m is not None and np.allclose(m.pose, pose(2), atol=2e-4)
        finally:
            server.stop()


def test_client_reconnects_to_a_restarted_publisher():
    pub = TrackerPublisher()
    port = pub.port
    with TrackerClient(port=port, reconnect_interval_s=0.05) as cli:
        assert cli.wait_connected(WAIT)
        pub.close()
        assert cli.wait_disconnected(WAIT)
        with TrackerPublisher(port=port) as pub2:
            assert cli.wait_connected(WAIT, connections=2) and pub2.wait_for_clients(1, WAIT)
            pub2.publish_pose("HeadMarkerToTracker", pose(4), 3.0)
            assert cli.wait_for("HeadMarkerToTracker", WAIT) is not None


def test_watchdog_ages_on_the_clients_clock():
    now = [100.0]
    with TrackerPublisher() as pub, TrackerClient(port=pub.port, clock=lambda: now[0]) as cli:
        assert pub.wait_for_clients(1, WAIT)
        assert cli.is_stale("ToolToTracker", 1.0)  # nothing yet
        pub.publish_pose("ToolToTracker", pose(1), 1.0)
        assert cli.wait_for("ToolToTracker", WAIT) is not None
        now[0] = 100.15
        assert cli.age_s("ToolToTracker") == pytest.approx(0.15)
        assert not cli.is_stale("ToolToTracker", 0.2) and cli.is_stale("ToolToTracker", 0.1)
        pub.publish_pose("ToolToTracker", None, 2.0, valid=False)  # occluded: does not refresh
        assert cli.wait_for("ToolToTracker", WAIT, where=lambda m: not m.valid) is not None
        now[0] = 100.5
        assert cli.age_s("ToolToTracker") == pytest.approx(0.5)


def raw_server(payload_chunks):
    """A bare socket server that sends the given byte chunks to its first client."""
    srv = socket.create_server(("127.0.0.1", 0))
    go = threading.Event()

    def serve():
        conn, _ = srv.accept()
        for chunk in payload_chunks:
            conn.sendall(chunk)
            go.wait(0.005)  # split across TCP segments; never set: a bounded pause
        done.wait(WAIT)
        conn.close()
        srv.close()

    done = threading.Event()
    threading.Thread(target=serve, daemon=True).start()
    return srv.getsockname()[1], done


def test_bad_crc_is_skipped_and_framing_survives_split_messages():
    good = transform_message("ToolToTracker", pose(5), 4.0).pack()
    bad = bytearray(transform_message("PointerToTracker", pose(6), 4.0).pack())
    bad[-1] ^= 0xFF  # corrupt the body: CRC mismatch
    stream = bytes(bad) + good
    chunks = [stream[i:i + 7] for i in range(0, len(stream), 7)]
    port, done = raw_server(chunks)
    try:
        with TrackerClient(port=port) as cli:
            m = cli.wait_for("ToolToTracker", WAIT)
            assert m is not None and np.allclose(m.pose, pose(5), atol=2e-4)
            assert cli.crc_errors == 1 and cli.latest("PointerToTracker") is None
    finally:
        done.set()


def test_bad_arguments():
    with pytest.raises(ValueError, match="port"):
        TrackerClient(port=0, start=False)
    with pytest.raises(ValueError, match="20 bytes"):
        transform_message("AVeryLongMarkerNameToTracker", np.eye(4), 0.0)
    with pytest.raises(ValueError, match="timestamps"):
        transform_message("ToolToTracker", np.eye(4), -1.0)


def test_device_names():
    from stimnav.robots.control.tracking import marker_name

    assert device_name(HEAD) == "HeadMarkerToTracker" and device_name("ToolToTracker") == "ToolToTracker"
    assert marker_name("PointerToTracker") == POINTER and marker_name("StylusToReference") == "StylusToReference"
