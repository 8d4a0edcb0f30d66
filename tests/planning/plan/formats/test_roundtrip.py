"""Round trips stimnav -> each format -> stimnav, the LPS <-> RAS conversion on a
constructed pair, and the exported Localite XML / Brainsight text checked field by field
against the structure of the real files."""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from stimnav.planning.plan.formats import EXPORT_FORMATS, export_plan, plan_from_import, read_file
from stimnav.planning.plan.formats import brainsight, localite
from stimnav.planning.plan.formats.records import SampleRecord
from stimnav.planning.plan.planner import GridRequest, PathRequest, build_plan
from stimnav.planning.subject.model import load_subject
from stimnav.planning.targets.target import Target
from tests.conftest import reference

LOC = ("nnav", "localite", "Session_20120925103137328")
EXT = {"localite": "xml", "localite-triggers": "xml", "brainsight": "txt", "navinibs": "navinibs", "slicer": "mrk.json",
       "csv": "csv"}


@pytest.fixture(scope="module")
def subject():
    return load_subject("colin27")


@pytest.fixture(scope="module")
def plan(subject):
    targets = [Target("M1", [-38.0, -20.0, 58.0], angle_deg=-45.0), Target("t2", [-30.0, -5.0, 65.0], angle_deg=30.0),
               Target("t3", [-15.0, 10.0, 68.0])]
    return build_plan(subject, targets, "coil", grid=GridRequest(1, 2, 6.0), path=PathRequest(5.0, 1.0, 10))


def deg(a, b):
    return float(np.degrees(np.arctan2(np.linalg.norm(np.cross(a, b)), np.dot(a, b))))


def assert_same_poses(A, B):
    assert len(A) == len(B)
    for a, b in zip(A, B):
        assert np.abs(a[:3, 3] - b[:3, 3]).max() < 1e-6
        for i in range(3):
            assert deg(a[:3, i], b[:3, i]) < 1e-6


@pytest.mark.parametrize("fmt", EXPORT_FORMATS)
def test_round_trip_stimnav_format_stimnav(plan, fmt, tmp_path):
    out = export_plan(plan, fmt, tmp_path / f"plan.{EXT[fmt]}")
    res = read_file(out)
    got = [p.image_from_tool for p in res.poses] + [s.image_from_tool for s in res.tracked_samples()]
    assert_same_poses(plan.pose_matrices(), got)
    names = [p.name for p in res.poses] + [s.name for s in res.tracked_samples()]
    if fmt != "localite-triggers":  # pulses carry no names in Localite
        assert names == [p.target for p in plan.poses]
    if fmt == "localite-triggers":  # path samples keep their times
        times = [s.time_s for s in res.samples if s.time_s]
        assert times == pytest.approx([round(p.time_s, 3) for p in plan.poses if p.time_s], abs=1e-9)


@pytest.mark.parametrize("fmt", ["localite", "brainsight", "navinibs", "slicer", "csv"])
def test_round_trip_through_a_plan_keeps_orientation_and_angle(plan, subject, fmt, tmp_path):
    """stimnav plan -> file -> imported plan: same poses, and each target's angle_deg is the
    planned coil angle."""
    out = export_plan(plan, fmt, tmp_path / f"plan.{EXT[fmt]}")
    back = plan_from_import(read_file(out), subject, str(out))
    assert_same_poses(plan.pose_matrices(), back.pose_matrices())
    for a, b in zip(plan.poses, back.poses):
        assert b.angle_deg == pytest.approx(a.angle_deg, abs=1e-6)
        assert b.residuals.scalp_gap_mm == pytest.approx(0.0, abs=0.05)  # the planner put them on the skin
        assert not [w for w in b.warnings if "off" in w or "skin" in w]


def test_samples_writers_for_per_pulse_records(tmp_path):
    """The plain writers #18 uses: tracked and untracked pulses with intensity, dI/dt and
    response survive Localite TriggerMarkers; Brainsight keeps poses, power, target, time."""
    T = np.eye(4)
    T[:3, :3] = [[0, 1, 0], [0, 0, 1], [1, 0, 0]]
    T[:3, 3] = [-40.0, -20.0, 70.0]
    samples = [SampleRecord("pulse 1", T, time_s=1.25, intensity_pct_mso=60.0, didt_a_per_us=84.0, response_uv=512.5,
                            target="M1", timestamp="2026-01-02T10:00:01.250"),
               SampleRecord("pulse 2", None, time_s=2.5, intensity_pct_mso=61.0, didt_a_per_us=None)]
    r = read_file(localite.write_trigger_markers(samples, tmp_path / "t.xml"))
    assert len(r.samples) == 2 and r.skipped[0]["count"] == 1
    a, b = r.samples
    assert np.allclose(a.image_from_tool, T) and b.image_from_tool is None
    assert (a.time_s, a.intensity_pct_mso, a.didt_a_per_us, a.response_uv) == (1.25, 60.0, 84.0, 512.5)
    assert (b.time_s, b.intensity_pct_mso, b.didt_a_per_us, b.response_uv) == (2.5, 61.0, None, None)
    r = read_file(brainsight.write([], samples, tmp_path / "b.txt"))
    a, b = r.samples
    assert np.allclose(a.image_from_tool, T) and b.image_from_tool is None
    assert (a.intensity_pct_mso, a.target, a.timestamp) == (60.0, "M1", "2026-01-02T10:00:01.250")


def _lps_twin(text: str) -> str:
    """The same markers written in LPS: x and y of every point and axis negated."""
    flip = {"0": -1.0, "1": -1.0, "2": 1.0, "3": 1.0}

    def sub(m):
        r, c, v = m.group(1), m.group(2), float(m.group(3))
        return f'data{r}{c}="{repr(flip[r] * v)}"'

    return re.sub(r'data(\d)(\d)="([^"]+)"', sub, text).replace('coordinateSpace="RAS"', 'coordinateSpace="LPS"')


def test_lps_and_ras_versions_of_the_same_markers_agree(tmp_path):
    """The reference LPS and RAS files come from different sessions (README), so no marker
    appears in both; the conversion is checked on a constructed pair: the real RAS file and
    its LPS twin."""
    ras = reference(*LOC, "InstrumentMarkers", "RAS_InstrumentMarker20170316160859032.xml")
    twin = tmp_path / "LPS_twin.xml"
    twin.write_text(_lps_twin(ras.read_text()))
    a, b = read_file(ras), read_file(twin)
    assert b.coordinate_system == "LPS"
    assert_same_poses([p.image_from_tool for p in a.poses], [p.image_from_tool for p in b.poses])


def _shape(el: ET.Element) -> list:
    """Tag, attribute names and children's shapes (values aside)."""
    return [el.tag, sorted(el.attrib), [_shape(c) for c in el if isinstance(c.tag, str)]]


def test_exported_instrument_markers_have_the_reference_structure(plan, tmp_path):
    ref = ET.parse(reference(*LOC, "InstrumentMarkers", "RAS_InstrumentMarker20170316160859032.xml")).getroot()
    out = ET.parse(export_plan(plan, "localite", tmp_path / "im.xml")).getroot()
    assert (out.tag, out.attrib) == (ref.tag, ref.attrib)
    ref_kids, out_kids = list(ref), list(out)
    assert len(out_kids) == len(plan.poses)
    for o in out_kids:
        assert _shape(o) == _shape(ref_kids[0])
        r0 = ref_kids[0]
        assert o.attrib.keys() == r0.attrib.keys()
        assert list(o.find("Marker").attrib) == list(r0.find("Marker").attrib)
        assert list(o.find("Marker/Matrix4D").attrib) == list(r0.find("Marker/Matrix4D").attrib)
    assert [o.get("index") for o in out_kids] == [str(i) for i in range(len(out_kids))]
    # the RAS reference's explanatory comment, word for word
    ref_text = reference(*LOC, "InstrumentMarkers", "RAS_InstrumentMarker20170316160859032.xml").read_text()
    out_text = (tmp_path / "im.xml").read_text()
    comment = re.search(r"<!--.*?-->", ref_text, re.S).group(0)
    assert comment in out_text
    assert out_text.splitlines()[0] == ref_text.splitlines()[0]


def test_exported_trigger_markers_have_the_reference_structure(plan, tmp_path):
    ref = ET.parse(reference(*LOC, "TMSTrigger", "TriggerMarkers_Coil1_20210409170557579.xml")).getroot()
    out = ET.parse(export_plan(plan, "localite-triggers", tmp_path / "tm.xml")).getroot()
    assert out.tag == ref.tag and list(out.attrib) == list(ref.attrib)
    assert (out.get("coordinateSpace"), out.get("isOnlineReading")) == ("RAS", "false")
    rp, rrp = out.find("ResponseParameters"), ref.find("ResponseParameters")
    assert rp.attrib == rrp.attrib
    assert [d.attrib for d in rp] == [d.attrib for d in rrp]  # names, units, ranges, in order
    rtm = ref.find("TriggerMarker")
    tms = out.findall("TriggerMarker")
    assert len(tms) == len(plan.poses)
    for tm in tms:
        assert _shape(tm) == _shape(rtm) and list(tm.attrib) == list(rtm.attrib)
        assert [v.get("key") for v in tm.find("ResponseValues")] == [v.get("key") for v in rtm.find("ResponseValues")]
        assert list(tm.find("Matrix4D").attrib) == list(rtm.find("Matrix4D").attrib)


def test_exported_brainsight_has_the_reference_structure(plan, tmp_path):
    """Header lines, section header lines and column counts as the version-12 reference
    export (Brainsight 2.4.9), line for line."""
    ref_lines = reference("nnav", "brainsight", "niiImage_nifticoord_largefile.txt").read_text().splitlines()
    pulses = [SampleRecord(p.target, np.asarray(p.image_from_tool), time_s=p.time_s) for p in plan.poses]
    text = brainsight.brainsight_text([], [], coordinate_system="NIfTI:Scanner")
    assert text.splitlines() == ref_lines[:7]  # the empty export: header + target columns
    lines = brainsight.brainsight_text(
        [r for r in read_file(export_plan(plan, "brainsight", tmp_path / "b.txt")).poses], pulses).splitlines()
    assert lines[:7] == ref_lines[:7]
    ref_sample_header = next(ln for ln in ref_lines if ln.startswith("# Sample Name"))
    assert ref_sample_header in lines
    n_target_cols = len(ref_lines[6].split("\t"))
    n_sample_cols = len(ref_sample_header.split("\t"))
    i = lines.index(ref_sample_header)
    assert all(len(ln.split("\t")) == n_target_cols for ln in lines[7:i])
    assert len(lines[7:i]) == len(plan.poses)
    assert all(len(ln.split("\t")) == n_sample_cols for ln in lines[i + 1:])
    # field by field: null markers, session, index and the fixed fields as Brainsight writes them
    ref_row = dict(zip(ref_sample_header[2:].split("\t"), ref_lines[ref_lines.index(ref_sample_header) + 1].split("\t")))
    row = dict(zip(ref_sample_header[2:].split("\t"), lines[i + 1].split("\t")))
    assert row.keys() == ref_row.keys()
    for k in ("Session Name", "Index", "Dist. to Target", "Target Error", "Comment", "EMG Channels"):
        assert row[k] == ref_row[k], k
