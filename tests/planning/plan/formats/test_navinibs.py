"""NaviNIBS sessions as NaviNIBS writes them (format from its public code: a zip made with
shutil.make_archive(base_dir='.'), SessionConfig.json naming per-part JSON files, items
with their attrs fields minus the leading underscore). No real NaviNIBS session is among
the reference files, so these sessions are built here from that description."""

from __future__ import annotations

import json
import shutil
import zipfile

import numpy as np
import pytest

from stimnav.planning.plan.formats import FormatError, detect, read_file


def coil_transform(origin, handle, into):
    """NaviNIBS coilToMRITransf from words: -y along the handle, -z into the head."""
    y, z = -np.asarray(handle, float), -np.asarray(into, float)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = np.cross(y, z), y, z, origin
    return T


HANDLE, INTO = np.array([0.0, -0.6, -0.8]), np.array([0.0, 0.8, -0.6])
T1 = coil_transform([-40.0, -20.0, 70.0], HANDLE, INTO)


def write_session(folder):
    folder.mkdir()
    targets = [
        {"key": "M1", "targetCoord": [-38.0, -5.0, 55.0], "entryCoord": [-40.0, -20.0, 70.0], "coilToMRITransf": T1.tolist()},
        {"key": "dlpfc", "targetCoord": [-40.0, 40.0, 30.0], "entryCoord": [-50.0, 50.0, 40.0], "angle": 45.0,
         "depthOffset": 5.0},
        {"key": "M1 pre 240101", "coilToMRITransf": T1.tolist(), "isHistorical": True},
    ]
    samples = [
        {"key": "Sample 24.01.01 10:00:00.000", "timestamp": "2024-01-01T10:00:00.000000", "coilToMRITransf": T1.tolist(),
         "targetKey": "M1", "coilKey": "Coil1", "metadata": {"intensity_pct_mso": 55.0}},
        {"key": "Sample 24.01.01 10:00:02.500", "timestamp": "2024-01-01T10:00:02.500000", "targetKey": "M1"},
    ]
    (folder / "SessionConfig.json").write_text(json.dumps(
        {"formatVersion": "0.0.2", "softwareVersion": "0.1", "filepath": "x.navinibs", "subjectID": "s01",
         "sessionID": "a", "targets": "SessionConfig_Targets.json", "samples": "SessionConfig_Samples.json"}))
    (folder / "SessionConfig_Targets.json").write_text(json.dumps(targets))
    (folder / "SessionConfig_Samples.json").write_text(json.dumps(samples))
    return folder


@pytest.fixture
def session(tmp_path):
    return write_session(tmp_path / "unpacked")


def check(res):
    assert res.kind == "navinibs"
    assert [p.name for p in res.poses] == ["M1", "dlpfc"]
    assert res.skipped[0] == {"name": "M1 pre 240101", "reason": "historical copy of an edited target"}
    m1 = res.poses[0].image_from_tool
    assert np.allclose(m1[:3, 3], [-40, -20, 70])
    assert np.allclose(m1[:3, 0], HANDLE) and np.allclose(m1[:3, 2], INTO)  # stimnav: x handle, z into the head
    d = res.poses[1]
    z = np.array([-40.0, 40.0, 30.0]) - np.array([-50.0, 50.0, 40.0])
    assert np.allclose(d.image_from_tool[:3, 2], z / np.linalg.norm(z)) and not d.handle_known
    assert np.allclose(d.image_from_tool[:3, 3], np.array([-50.0, 50.0, 40.0]) - 5.0 * z / np.linalg.norm(z))
    a, b = res.samples
    assert np.allclose(a.image_from_tool, m1) and b.image_from_tool is None
    assert (a.time_s, b.time_s, a.intensity_pct_mso, a.target) == (0.0, 2.5, 55.0, "M1")


def test_unpacked_folder_and_its_config(session):
    assert detect(session) == "navinibs"
    check(read_file(session))
    check(read_file(session / "SessionConfig.json"))


def test_navinibs_zip_as_make_archive_writes_it(session, tmp_path):
    base = shutil.make_archive(str(tmp_path / "s"), "zip", root_dir=session, base_dir=".")
    f = tmp_path / "s.navinibs"
    shutil.move(base, f)
    assert detect(f) == "navinibs"
    check(read_file(f))
    g = tmp_path / "dot.navinibs"  # older Pythons store the members as ./name
    with zipfile.ZipFile(g, "w") as z:
        for p in session.iterdir():
            z.write(p, f"./{p.name}")
    check(read_file(g))


def test_targets_json_navinibs_merges(session, tmp_path):
    items = json.loads((session / "SessionConfig_Targets.json").read_text())
    for raw in (items, {"targets": items}):
        f = tmp_path / "targets.json"
        f.write_text(json.dumps(raw))
        res = read_file(f)
        assert [p.name for p in res.poses] == ["M1", "dlpfc"]


def test_broken_sessions_are_named(session, tmp_path):
    (session / "SessionConfig_Samples.json").unlink()
    with pytest.raises(FormatError, match="missing"):
        read_file(session)
    cut = tmp_path / "cut.navinibs"
    base = shutil.make_archive(str(tmp_path / "c"), "zip", root_dir=session, base_dir=".")
    cut.write_bytes(open(base, "rb").read()[:200])
    with pytest.raises(FormatError, match="truncated"):
        read_file(cut)
