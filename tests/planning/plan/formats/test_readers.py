"""Every reference file imports (or is refused with its reason), and its poses match an
independent reading of the raw numbers: regular expressions / plain line splitting here,
with the axis conventions written out in words, never the readers' code."""

from __future__ import annotations

import re
from pathlib import Path
from types import SimpleNamespace

import nibabel as nib
import numpy as np
import pytest

from stimnav.planning.plan.formats import FormatError, brainsight, detect, read_file
from tests.conftest import reference

LOC = ("nnav", "localite", "Session_20120925103137328")
BS = ("nnav", "brainsight")
INSTRUMENT = ["LPS_InstrumentMarker20120925123537421.xml", "LPS_InstrumentMarker20120925124022687.xml",
              "LPS_InstrumentMarker20120925130011296.xml", "RAS_InstrumentMarker20170316160859032.xml"]
ENTRY = ["EntryTarget20120925115848265.xml", "EntryTarget20120925115855953.xml", "EntryTarget20120925115920968.xml"]
TRIGGERS = ["TriggerMarkers_Coil0_20210409152823690.xml", "TriggerMarkers_Coil0_20210409170557579.xml",
            "TriggerMarkers_Coil0_20210409170640075.xml", "TriggerMarkers_Coil0_20210409170817799.xml",
            "TriggerMarkers_Coil1_20210409152823690.xml", "TriggerMarkers_Coil1_20210409170557579.xml",
            "TriggerMarkers_Coil1_20210409170640075.xml", "no_pos_data_TriggerMarkers_Coil0_20200220155529299.xml"]
BRAINSIGHT_OK = ["dcmimage_niftialignedcoord.txt", "dcmimage_worldcoord.txt", "niiImage_niftialignedcoord.txt",
                 "niiImage_niftialignedcoord_empty.txt", "niiImage_niftialignedcoord_no_samples.txt",
                 "niiImage_niftialignedcoord_no_targets.txt", "niiImage_nifticoord.txt",
                 "niiImage_nifticoord_gridfolder.txt", "niiImage_nifticoord_largefile.txt"]
BRAINSIGHT_REFUSED = ["dcmimage_brainsightcoord.txt", "niiImage_brainsightcoord.txt"]


def angle_deg(a, b) -> float:
    """Angle between two vectors, accurate near 0 (atan2 of |a x b| and a . b)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    return float(np.degrees(np.arctan2(np.linalg.norm(np.cross(a, b)), a @ b)))


def assert_pose(T, origin, x, y, z):
    T = np.asarray(T)
    assert np.abs(T[:3, 3] - origin).max() < 1e-6
    for got, want in zip((T[:3, 0], T[:3, 1], T[:3, 2]), (x, y, z)):
        assert angle_deg(got, want) < 1e-6


def raw_localite_matrices(text: str, element: str) -> list[tuple[str, np.ndarray, str]]:
    """(description or '', 4x4, the element's opening tag) per <element>, by regex."""
    out = []
    for m in re.finditer(rf"<{element}\b(.*?)</{element}>", text, re.S):
        block = m.group(0)
        desc = re.search(r'description="([^"]*)"', block)
        vals = {f"{r}{c}": float(v) for r, c, v in re.findall(r'data(\d)(\d)="([^"]+)"', block)}
        M = np.array([[vals[f"{r}{c}"] for c in range(4)] for r in range(4)])
        out.append((desc.group(1) if desc else "", M, block.split(">", 1)[0]))
    return out


def localite_space(text: str) -> str:
    return re.search(r'coordinateSpace="(\w+)"', text).group(1)


FLIP = np.array([-1.0, -1.0, 1.0])  # LPS <-> RAS, for points and for axis vectors alike


@pytest.mark.parametrize("name", INSTRUMENT)
def test_instrument_markers_match_raw_numbers(name):
    path = reference(*LOC, "InstrumentMarkers", name)
    text = path.read_text()
    flip = FLIP if localite_space(text) == "LPS" else np.ones(3)
    raw = raw_localite_matrices(text, "InstrumentMarker")
    res = read_file(path)
    assert res.kind == "localite-instrument-markers" and len(res.poses) == len(raw) >= 4
    for pose, (desc, M, _) in zip(res.poses, raw):
        assert pose.name == desc
        # Localite: column 0 = coil normal into the head (stimnav z), column 1 = handle (stimnav x)
        z, x, y = flip * M[:3, 0], flip * M[:3, 1], flip * M[:3, 2]
        assert_pose(pose.image_from_tool, flip * M[:3, 3], x, y, z)


@pytest.mark.parametrize("name", ENTRY)
def test_entry_target_pairs_match_raw_numbers(name):
    path = reference(*LOC, "EntryTarget", name)
    text = path.read_text()
    flip = FLIP if localite_space(text) == "LPS" else np.ones(3)

    def point(tag):
        block = re.search(rf"<{tag}\b.*?</{tag}>", text, re.S).group(0)
        return flip * np.array([float(v) for v in re.findall(r'data\d="([^"]+)"', block)])

    entry, target = point("Entry"), point("Target")
    res = read_file(path)
    assert res.kind == "localite-entry-target" and len(res.poses) == 1
    p = res.poses[0]
    assert np.abs(p.entry_mm - entry).max() < 1e-6 and np.abs(p.target_mm - target).max() < 1e-6
    T = p.image_from_tool
    assert np.abs(T[:3, 3] - entry).max() < 1e-6
    assert angle_deg(T[:3, 2], target - entry) < 1e-6  # the normal runs entry -> target
    assert not p.handle_known


@pytest.mark.parametrize("name", TRIGGERS)
def test_trigger_markers_match_raw_numbers(name):
    path = reference(*LOC, "TMSTrigger", name)
    text = path.read_text()
    raw = raw_localite_matrices(text, "TriggerMarker")
    res = read_file(path)
    assert res.kind == "localite-trigger-markers"
    assert len(res.samples) == len(raw)
    untracked = [np.array_equal(M, np.eye(4)) for _, M, _ in raw]
    skipped = sum(s.get("count", 1) for s in res.skipped)
    assert skipped == sum(untracked)
    for s, (_, M, head), idle, block in zip(res.samples, raw, untracked,
                                            re.findall(r"<TriggerMarker\b.*?</TriggerMarker>", text, re.S)):
        assert s.time_s == pytest.approx(int(re.search(r'recordingTime="(\d+)"', head).group(1)) / 1000.0, abs=1e-12)
        vals = dict(re.findall(r'<Value key="(\w+)" response="([^"]+)"', block))
        assert s.intensity_pct_mso == (None if vals["amplitudeA"] == "NaN" else float(vals["amplitudeA"]))
        assert s.didt_a_per_us == (None if vals["valueA"] == "NaN" else float(vals["valueA"]))
        if idle:
            assert s.image_from_tool is None
        else:
            assert_pose(s.image_from_tool, M[:3, 3], M[:3, 1], M[:3, 2], M[:3, 0])


def test_trigger_marker_counts_as_the_readme_says():
    """Coil0 of the 17:05 session and all but one pulse of no_pos_data are untracked."""
    r = read_file(reference(*LOC, "TMSTrigger", "no_pos_data_TriggerMarkers_Coil0_20200220155529299.xml"))
    assert (len(r.samples), len(r.tracked_samples())) == (960, 1)
    assert r.skipped[0]["count"] == 959
    r0 = read_file(reference(*LOC, "TMSTrigger", "TriggerMarkers_Coil0_20210409170557579.xml"))
    r1 = read_file(reference(*LOC, "TMSTrigger", "TriggerMarkers_Coil1_20210409170557579.xml"))
    assert (len(r0.tracked_samples()), len(r1.tracked_samples())) == (0, 1052)
    # the two coils' files describe the same pulses
    assert [s.time_s for s in r0.samples] == [s.time_s for s in r1.samples]


def raw_brainsight(path: Path, first: str) -> list[list[str]]:
    """Rows of the section whose header line starts with '# <first>', by line splitting."""
    rows, inside = [], False
    for line in path.read_text().splitlines():
        if line.startswith("#"):
            inside = line.startswith(f"# {first}\t")
            continue
        if inside and line.strip():
            rows.append(line.split("\t"))
    return rows


def brainsight_expected(cells: list[str], offset: int):
    """Brainsight: Loc. X/Y/Z, then m0n0..m2n2 where m<i> is the coil's axis i; z points out
    of the head and y away from the handle, so stimnav z = -m2, x = -m1, y = -m0."""
    v = [float(c) for c in cells[offset:offset + 12]]
    m0, m1, m2 = np.array(v[3:6]), np.array(v[6:9]), np.array(v[9:12])
    return np.array(v[:3]), -m1, -m0, -m2


@pytest.mark.parametrize("name", BRAINSIGHT_OK)
def test_brainsight_exports_match_raw_numbers(name):
    path = reference(*BS, name)
    res = read_file(path)
    assert res.kind == "brainsight"
    targets = raw_brainsight(path, "Target Name")
    samples = raw_brainsight(path, "Sample Name")
    assert [p.name for p in res.poses] == [r[0] for r in targets]
    assert [s.name for s in res.samples] == [r[0] for r in samples]
    for p, cells in zip(res.poses, targets):
        assert_pose(p.image_from_tool, *brainsight_expected(cells, 1))
    for s, cells in zip(res.samples, samples):
        assert_pose(s.image_from_tool, *brainsight_expected(cells, 4))
        assert s.target == (None if cells[3] == "(null)" else cells[3])


def test_brainsight_reference_file_sizes():
    n = {name: (len(read_file(reference(*BS, name)).poses), len(read_file(reference(*BS, name)).samples))
         for name in ("niiImage_niftialignedcoord_empty.txt", "niiImage_niftialignedcoord_no_samples.txt",
                      "niiImage_niftialignedcoord_no_targets.txt", "niiImage_nifticoord_largefile.txt")}
    assert n == {"niiImage_niftialignedcoord_empty.txt": (0, 0), "niiImage_niftialignedcoord_no_samples.txt": (7, 0),
                 "niiImage_niftialignedcoord_no_targets.txt": (0, 101), "niiImage_nifticoord_largefile.txt": (5, 1389)}


@pytest.mark.parametrize("name", BRAINSIGHT_REFUSED)
def test_brainsight_internal_coordinates_refused_with_reason(name):
    with pytest.raises(FormatError, match="Brainsight's own volume coordinates.*NIfTI:Scanner"):
        read_file(reference(*BS, name))


def test_world_equals_nifti_aligned_for_the_dicom_session():
    a = read_file(reference(*BS, "dcmimage_niftialignedcoord.txt"))
    w = read_file(reference(*BS, "dcmimage_worldcoord.txt"))
    assert a.coordinate_system == "NIfTI:Aligned" and w.coordinate_system == "World"
    for p, q in zip(a.poses + a.tracked_samples(), w.poses + w.tracked_samples()):
        assert np.array_equal(p.image_from_tool, q.image_from_tool)


def test_nifti_worlds_map_through_the_subject_header(tmp_path):
    """A NIfTI whose sform (aligned, code 2) and qform (scanner, code 1) differ: a pose given
    in NIfTI:Scanner lands at affine @ inv(qform) in stimnav's image frame."""
    from stimnav.planning.plan.formats.records import ImportedPose

    sform = np.diag([1.0, 1.0, 1.0, 1.0])
    sform[:3, 3] = [-90.0, -126.0, -72.0]
    qform = np.eye(4)
    c, s = np.cos(0.2), np.sin(0.2)
    qform[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    qform[:3, 3] = [-80.0, -120.0, -60.0]
    img = nib.Nifti1Image(np.zeros((8, 8, 8), np.float32), sform)
    img.set_sform(sform, code=2)
    img.set_qform(qform, code=1)
    nii = tmp_path / "t1.nii.gz"
    nib.save(img, nii)
    subject = SimpleNamespace(volume=SimpleNamespace(path=nii))
    T = np.eye(4)
    T[:3, 3] = [10.0, 20.0, 30.0]
    f = tmp_path / "scanner.txt"
    brainsight.write([ImportedPose("t", T)], [], f, coordinate_system="NIfTI:Scanner")
    got = read_file(f, subject).poses[0].image_from_tool
    stored = nib.load(nii)  # the qform as the header stores it (a float32 quaternion)
    scanner_world = stored.header.get_qform()
    assert np.abs(scanner_world - qform).max() < 1e-5
    assert np.abs(got - stored.affine @ np.linalg.inv(scanner_world) @ T).max() < 1e-9
    assert np.abs(got[:3, 3] - T[:3, 3]).max() > 5.0  # the two worlds really differ
    brainsight.write([ImportedPose("t", T)], [], f, coordinate_system="NIfTI:Aligned")
    assert np.abs(read_file(f, subject).poses[0].image_from_tool - T).max() < 1e-9  # aligned = the affine itself
    brainsight.write([ImportedPose("t", T)], [], f, coordinate_system="NIfTI:Q:Aligned")
    with pytest.raises(FormatError, match="no qform with code 2"):
        read_file(f, subject)


@pytest.mark.parametrize("parts,kind", [
    ((*LOC, "InstrumentMarkers", INSTRUMENT[0]), "localite-instrument-markers"),
    ((*LOC, "EntryTarget", ENTRY[0]), "localite-entry-target"),
    ((*LOC, "TMSTrigger", TRIGGERS[1]), "localite-trigger-markers"),
    ((*BS, BRAINSIGHT_OK[0]), "brainsight"),
])
def test_detect_by_content(parts, kind, tmp_path):
    src = reference(*parts)
    renamed = tmp_path / "no_extension"
    renamed.write_bytes(src.read_bytes())
    assert detect(src) == kind and detect(renamed) == kind


@pytest.mark.parametrize("parts,words", [
    ((*LOC, "Session.xml"), "not a Localite"),
    ((*LOC, "TMSTrigger", "TriggerData20210409152823690.xml"), "not a Localite"),
    ((*LOC, "UsedVolumes", "Volumes20120925103137328.xml"), "not a Localite"),
])
def test_other_session_files_are_the_wrong_kind(parts, words):
    with pytest.raises(FormatError, match=words):
        read_file(reference(*parts))
