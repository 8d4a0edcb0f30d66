"""Each row of the coil-axis conventions table, tested on the real files where there are
real files (Localite, Brainsight) and on the documented definitions (NaviNIBS, SimNIBS)."""

from __future__ import annotations

import re

import numpy as np
import pytest

from stimnav.planning.plan.formats import check_against_skin, read_file
from stimnav.planning.plan.formats.conventions import CONVENTIONS, from_tool, to_tool
from stimnav.planning.placement.scalp import surface_of
from stimnav.planning.subject.model import load_subject
from tests.conftest import reference

LOC = ("nnav", "localite", "Session_20120925103137328")


def deg(a, b):
    return float(np.degrees(np.arctan2(np.linalg.norm(np.cross(a, b)), np.dot(a, b))))


@pytest.fixture(scope="module")
def colin():
    return surface_of(load_subject("colin27").skin)


def test_table_rotations_are_proper():
    for c in CONVENTIONS.values():
        R = c.tool_from_vendor
        assert np.allclose(R.T @ R, np.eye(3)) and np.isclose(np.linalg.det(R), 1.0)
    T = np.eye(4)
    T[:3, 3] = [1, 2, 3]
    for name in CONVENTIONS:
        assert np.allclose(to_tool(from_tool(T, name), name), T)


def test_localite_first_column_runs_entry_to_target():
    """The session's EntryTarget 'premot' (entry on the scalp, target in the cortex) and its
    InstrumentMarker 'premot': the marker's first column is within 20 deg of entry->target,
    i.e. the coil normal pointing INTO the head (out would be ~180 deg)."""
    text = reference(*LOC, "InstrumentMarkers", "LPS_InstrumentMarker20120925123537421.xml").read_text()
    block = re.search(r'description="premot".*?/>', text, re.S).group(0)
    v = {k: float(x) for k, x in re.findall(r'data(\d\d)="([^"]+)"', block)}
    col0 = np.array([v["00"], v["10"], v["20"]])  # LPS, like the EntryTarget files
    for name in ("EntryTarget20120925115848265.xml", "EntryTarget20120925115855953.xml",
                 "EntryTarget20120925115920968.xml"):
        et = reference(*LOC, "EntryTarget", name).read_text()
        pts = [np.array([float(x) for x in re.findall(r'data\d="([^"]+)"', b)])
               for b in re.findall(r"<ColVec3D.*?/>", et, re.S)]
        entry, target = pts
        assert deg(col0, target - entry) < 20.0
        assert deg(-col0, target - entry) > 160.0


@pytest.mark.parametrize("name", ["LPS_InstrumentMarker20120925123537421.xml", "RAS_InstrumentMarker20170316160859032.xml"])
def test_localite_normal_points_into_a_real_head(name, colin):
    """On the built-in head (colin27): 30 mm along the imported z (Localite column 0) is
    inside the skin, 30 mm against it outside; the markers sit on colin27's left
    precentral scalp (the files' subjects are other people: within 10 mm)."""
    res = read_file(reference(*LOC, "InstrumentMarkers", name))
    T = np.array([p.image_from_tool for p in res.poses])
    o, z = T[:, :3, 3], T[:, :3, 2]
    assert colin.contains(o + 30 * z).all()
    assert not colin.contains(o - 30 * z).any()
    gap = np.array([c["scalp_gap_mm"] for c in check_against_skin(load_subject("colin27"), T)])
    assert np.all(np.abs(gap) < 10.0), gap
    assert np.all(o[:, 0] < -20)  # left hemisphere after LPS -> RAS


def test_localite_second_column_is_the_handle():
    """'PA' (handle straight back: posterior-anterior current) has column 1 posterior;
    'hotspot' (the usual 45 deg posterolateral handle on left M1) posterior and left."""
    res = read_file(reference(*LOC, "InstrumentMarkers", "LPS_InstrumentMarker20120925123537421.xml"))
    x = {p.name: p.image_from_tool[:3, 0] for p in res.poses}  # stimnav x = Localite column 1, in RAS
    assert x["PA"][1] < -0.99
    assert x["hotspot"][0] < -0.4 and x["hotspot"][1] < -0.6


def _landmark_centre(path):
    rows = [ln.split("\t") for ln in path.read_text().splitlines()]
    out, inside = {}, False
    for r in rows:
        if r[0].startswith("#"):
            inside = r[0] == "# Planned Landmark Name"
            continue
        if inside:
            out[r[0]] = np.array([float(v) for v in r[1:4]])
    return (out["LPA"] + out["RPA"]) / 2


@pytest.mark.parametrize("name", ["dcmimage_niftialignedcoord.txt", "niiImage_niftialignedcoord.txt",
                                  "niiImage_nifticoord_gridfolder.txt", "niiImage_nifticoord_largefile.txt"])
def test_brainsight_z_points_out_of_the_head(name):
    """m2 (Brainsight z) points away from the head centre (between the file's own planned
    LPA and RPA) for every target and sample: stimnav z = -m2 points in."""
    path = reference("nnav", "brainsight", name)
    c = _landmark_centre(path)
    res = read_file(path)
    T = np.array([p.image_from_tool for p in res.poses] + [s.image_from_tool for s in res.tracked_samples()])
    out = T[:, :3, 3] - c
    cos = -np.einsum("ij,ij->i", T[:, :3, 2], out) / np.linalg.norm(out, axis=1)
    assert len(cos) >= 19 and cos.min() > 0.7


def test_brainsight_minus_y_is_the_handle():
    """The 1389 TTL-triggered pulses of the large motor session: the handle (-m1) points
    posterior, the usual placement, in most pulses."""
    res = read_file(reference("nnav", "brainsight", "niiImage_nifticoord_largefile.txt"))
    x = np.array([s.image_from_tool[:3, 0] for s in res.tracked_samples()])
    assert np.median(x[:, 1]) < -0.6


def _frame(origin, x, z):
    x, z = np.asarray(x, float), np.asarray(z, float)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, np.cross(z, x), z, origin
    return T


def test_navinibs_row_matches_its_documented_definition():
    """NaviNIBS: -y along the handle, -z into the head, origin on the coil face."""
    handle, into = np.array([0.0, -1.0, 0.0]), np.array([0.0, 0.0, -1.0])
    coil = np.eye(4)
    coil[:3, 1], coil[:3, 2] = -handle, -into
    coil[:3, 0] = np.cross(coil[:3, 1], coil[:3, 2])
    coil[:3, 3] = [5, 6, 90]
    assert np.allclose(to_tool(coil, "navinibs"), _frame([5, 6, 90], handle, into))


def test_simnibs_row_matches_its_documented_definition():
    """SimNIBS matsimnibs: y a prolongation of the handle, z into the head."""
    handle, into = np.array([0.6, -0.8, 0.0]), np.array([0.0, 0.0, -1.0])
    m = np.eye(4)
    m[:3, 1], m[:3, 2] = handle, into
    m[:3, 0] = np.cross(handle, into)
    assert np.allclose(to_tool(m, "simnibs"), _frame([0, 0, 0], handle, into))
