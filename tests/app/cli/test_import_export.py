"""`stimnav import` and `stimnav export --format ...` end to end (CLI contract of #16)."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

from stimnav.planning.plan.schema import load_plan
from tests.conftest import assert_one_line_error, reference, run_cli

LOC = ("nnav", "localite", "Session_20120925103137328")


def test_import_json_contract():
    r = run_cli("import", reference(*LOC, "TMSTrigger", "no_pos_data_TriggerMarkers_Coil0_20200220155529299.xml"), "--json")
    assert r.returncode == 0, r.stderr
    out = r.json()
    assert out["kind"] == "localite-trigger-markers"
    assert len(out["poses"]) == 1 and out["poses"][0]["role"] == "sample"
    T = np.array(out["poses"][0]["image_from_tool"])
    assert T.shape == (4, 4) and np.allclose(T[3], [0, 0, 0, 1])
    assert out["skipped"] == [{"name": "untracked pulses", "count": 959,
                               "reason": 'the tracker did not see the coil (identity placeholder, set="false")'}]


def test_import_to_plan_keeps_orientation_angle_and_flags_far_poses(tmp_path):
    """A real InstrumentMarker file plus one marker moved 40 mm out along its normal: the
    plan holds every marker as a target with its orientation; the moved one is flagged."""
    text = reference(*LOC, "InstrumentMarkers", "RAS_InstrumentMarker20170316160859032.xml").read_text()
    first = re.search(r"<InstrumentMarker\b.*?</InstrumentMarker>", text, re.S).group(0)
    vals = {k: float(v) for k, v in re.findall(r'data(\d\d)="([^"]+)"', first)}
    normal_in = np.array([vals["00"], vals["10"], vals["20"]])
    moved = first.replace('description="M0"', 'description="far"')
    for i, k in enumerate(("03", "13", "23")):
        moved = moved.replace(f'data{k}="{_raw(first, k)}"', f'data{k}="{float(vals[k] - 40.0 * normal_in[i])!r}"')
    f = tmp_path / "markers.xml"
    f.write_text(text.replace("</InstrumentMarkerList>", moved + "\n</InstrumentMarkerList>"))
    r = run_cli("import", f, "--subject", "colin27", "--json", "--out", tmp_path / "plan.json")
    assert r.returncode == 0, r.stderr
    out = r.json()
    assert [p["name"] for p in out["poses"]] == ["M0", "M+45", "M-45", "P0", "P-45", "P+45", "far"]
    flagged = {p["name"] for p in out["poses"] if p["warnings"]}
    assert flagged == {"far"}
    far = next(p for p in out["poses"] if p["name"] == "far")
    assert far["scalp_gap_mm"] == pytest.approx(40.0 + out["poses"][0]["scalp_gap_mm"], abs=0.5)
    plan = load_plan(tmp_path / "plan.json")
    assert [t.name for t in plan.targets] == [p["name"] for p in out["poses"]]
    assert [bool(p.warnings) for p in plan.poses] == [False] * 6 + [True]
    for p, imp in zip(plan.poses, out["poses"]):
        A, B = np.array(p.image_from_tool), np.array(imp["image_from_tool"])
        assert np.abs(A[:3, 3] - B[:3, 3]).max() < 1e-9
        assert np.abs(A[:3, :3] - B[:3, :3]).max() < 1e-4  # only re-orthonormalised (file: ~1e-5 off)
    # the coil angle kept: the plan's angle differences are the rotations between the
    # markers' raw handle axes (Localite column 1), measured here from the file's numbers
    ang = {t.name: t.angle_deg for t in plan.targets}
    blocks = {re.search(r'description="([^"]+)"', b).group(1): b
              for b in re.findall(r"<InstrumentMarker\b.*?</InstrumentMarker>", text, re.S)}

    def handle(name):
        return np.array([float(_raw(blocks[name], k)) for k in ("01", "11", "21")])

    for other in ("M+45", "M-45"):
        raw = np.degrees(np.arccos(np.clip(handle("M0") @ handle(other), -1, 1)))
        assert abs((ang[other] - ang["M0"] + 180) % 360 - 180) == pytest.approx(raw, abs=1.5)
        assert raw > 30


def _raw(block: str, key: str) -> str:
    return re.search(rf'data{key}="([^"]+)"', block).group(1)


@pytest.fixture(scope="module")
def session_with_plan(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("session")
    plan_file = tmp / "plan.json"
    r = run_cli("import", reference(*LOC, "InstrumentMarkers", "LPS_InstrumentMarker20120925123537421.xml"),
                "--subject", "colin27", "--out", plan_file)
    assert r.returncode == 0, r.stderr
    session = tmp / "session"
    session.mkdir()
    (session / "session.json").write_text(json.dumps(
        {"format": "stimnav-session", "subject": "colin27", "robot": "x", "tool": "coil",
         "plan": json.loads(plan_file.read_text())}))
    return session, load_plan(plan_file).pose_matrices()


@pytest.mark.parametrize("fmt", ["localite", "localite-triggers", "brainsight", "navinibs", "slicer", "csv"])
def test_export_every_format_from_a_session_and_import_back(fmt, session_with_plan, tmp_path):
    session, poses = session_with_plan
    out = tmp_path / f"out.{fmt}"
    r = run_cli("export", session, "--format", fmt, "--out", out, "--json")
    assert r.returncode == 0, r.stderr
    assert r.json()["poses"] == 4
    back = run_cli("import", out, "--json").json()
    got = np.array([p["image_from_tool"] for p in back["poses"]])
    assert np.abs(got - poses).max() < 1e-9


@pytest.mark.slow  # over a second in the quick loop
def test_wrong_kind_truncated_and_unknown_coordinates_are_one_line(tmp_path):
    assert_one_line_error(run_cli("import", reference(*LOC, "Session.xml")), "not a Localite")
    cut = tmp_path / "cut.xml"
    cut.write_bytes(reference(*LOC, "TMSTrigger", "TriggerMarkers_Coil1_20210409170557579.xml").read_bytes()[:50000])
    assert_one_line_error(run_cli("import", cut), "truncated")
    bs = reference("nnav", "brainsight", "niiImage_nifticoord.txt").read_text()
    cut = tmp_path / "cut.txt"
    cut.write_text(bs[: len(bs) // 2])
    assert_one_line_error(run_cli("import", cut), "truncated")
    assert_one_line_error(run_cli("import", reference("nnav", "brainsight", "niiImage_brainsightcoord.txt")),
                          "Brainsight's own volume coordinates", "NIfTI:Scanner")
    weird = tmp_path / "weird.txt"
    weird.write_text(bs.replace("# Coordinate system: NIfTI:Scanner", "# Coordinate system: Talairach"))
    assert_one_line_error(run_cli("import", weird), "unknown")
    xyz = tmp_path / "xyz.xml"
    xyz.write_text(reference(*LOC, "InstrumentMarkers", "RAS_InstrumentMarker20170316160859032.xml").read_text()
                   .replace('coordinateSpace="RAS"', 'coordinateSpace="XYZ"'))
    assert_one_line_error(run_cli("import", xyz), "coordinateSpace", "unknown")
    assert_one_line_error(run_cli("import", reference(*LOC, "InstrumentMarkers", "RAS_InstrumentMarker20170316160859032.xml"),
                                  "--out", tmp_path / "p.json"), "--subject")
