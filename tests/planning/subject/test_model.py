"""The built-in subject and subject folders (issue 2)."""

from __future__ import annotations

import json

import nibabel as nib
import numpy as np
import pytest

from stimnav.assets import ASSETS_DIR
from stimnav.planning.subject.model import SubjectError, load_subject
from stimnav.registration.mesh_distance import closest_point
from tests.conftest import assert_one_line_error, run_cli

SPM_SCALP = ASSETS_DIR / "source" / "colin27" / "scalp_2562.surf.gii"


@pytest.fixture(scope="module")
def colin():
    return load_subject("colin27")


@pytest.mark.slow
def test_info_json_reports_watertight_skin_and_landmarks():
    r = run_cli("subject", "info", "colin27", "--json")
    assert r.returncode == 0, r.stderr
    d = r.json()
    skin = d["meshes"]["skin"]
    assert skin["watertight"] is True
    assert skin["faces"] >= 20_000
    assert set(d["meshes"]) >= {"skin", "cortex", "outer_skull", "inner_skull"}
    for role, m in d["meshes"].items():
        assert m["file"].startswith("/") and m["vertices"] > 0
    assert set(d["landmarks"]) >= {"nasion", "lpa", "rpa", "inion", "vertex"}
    v = d["volume"]
    assert v["shape"] == [91, 109, 91] and v["voxel_size_mm"] == [2.0, 2.0, 2.0]
    assert np.allclose(v["affine"][0][:4], [-2, 0, 0, 90])


def test_info_text_output():
    r = run_cli("subject", "info", "colin27")
    assert r.returncode == 0 and "watertight" in r.stdout and "nasion" in r.stdout


def test_skin_matches_spm_scalp_above_z_minus_30(colin):
    # SPM's BEM scalp is an independent surface of the same head: our skin, extracted from the
    # T1 alone, must lie within a median 3 mm of it where both exist (above the face cut).
    spm = nib.load(str(SPM_SCALP)).agg_data("pointset")
    pts = spm[spm[:, 2] > -30]
    _, d, _ = closest_point(colin.skin, pts)
    assert np.median(d) < 3.0, np.median(d)
    assert np.percentile(d, 90) < 6.0


def test_skin_normals_point_out(colin):
    skin = colin.skin
    assert skin.volume > 0
    c = skin.vertices.mean(0)
    out = np.einsum("ij,ij->i", skin.vertex_normals, skin.vertices - c) > 0
    assert out.mean() > 0.95


def test_landmarks_on_skin_and_anatomically_placed(colin):
    lm = colin.landmarks
    _, d, _ = closest_point(colin.skin, np.array(list(lm.values())))
    assert np.all(d < 2.0), dict(zip(lm, d))
    # Anatomy in RAS: nasion front, inion back, lpa left, rpa right, vertex on top.
    assert lm["nasion"][1] > 70 and abs(lm["nasion"][0]) < 3
    assert lm["inion"][1] < -100 and abs(lm["inion"][0]) < 3
    assert lm["lpa"][0] < -70 and lm["rpa"][0] > 70
    assert lm["vertex"][2] > 95
    # SPM's template fiducials (spm_eeg_inv_mesh: nas [1 85 -41]) put the nasion within a few mm.
    assert np.linalg.norm(lm["nasion"] - [1, 85, -41]) < 5


def test_builtin_assets_rebuild_identically(tmp_path):
    from stimnav.assets.build import build_colin27

    out = build_colin27(tmp_path / "colin27")
    rebuilt = load_subject(out)
    shipped = load_subject("colin27")
    assert rebuilt.manifest.landmarks == shipped.manifest.landmarks
    assert len(rebuilt.skin.faces) == len(shipped.skin.faces)
    assert np.allclose(rebuilt.skin.vertices, shipped.skin.vertices, atol=1e-4)


def test_notice_ships_with_the_data(colin):
    notice = colin.folder / colin.manifest.notice
    text = notice.read_text()
    assert "GNU General Public License" in text and "Holmes" in text and "Collins" in text


def test_unknown_subject_and_bad_manifest(tmp_path):
    with pytest.raises(SubjectError, match="no subject"):
        load_subject("no-such-subject")
    (tmp_path / "subject.json").write_text("{not json")
    with pytest.raises(SubjectError, match="not valid JSON"):
        load_subject(tmp_path)
    (tmp_path / "subject.json").write_text(json.dumps({"format": "stimnav-subject", "version": 99, "name": "x"}))
    with pytest.raises(SubjectError, match="upgrade stimnav"):
        load_subject(tmp_path)
    (tmp_path / "subject.json").write_text(json.dumps({"name": "x", "meshes": {"skin": "gone.ply"}}))
    with pytest.raises(SubjectError, match="missing"):
        load_subject(tmp_path)
    r = run_cli("subject", "info", str(tmp_path), "--json")
    assert_one_line_error(r, "missing")


def test_fsaverage_second_subject():
    s = load_subject("fsaverage")
    assert s.skin.is_watertight and s.skin.volume > 0
    lm = s.landmarks
    _, d, _ = closest_point(s.skin, np.array(list(lm.values())))
    assert np.all(d < 2.0)
    # The cortex sits inside the head, and the T1 (MNI152 2009a) overlaps it.
    inside = s.skin.contains(s.cortex.vertices[::50])
    assert inside.mean() > 0.99
    assert s.volume.sample(s.cortex.vertices[::50]).mean() > 0.1 * s.volume.data.max()


@pytest.mark.slow  # 3.4 s: the winding numbers of 20k cortex points
def test_fsaverage_has_a_skull_nested_between_skin_and_cortex():
    """The skull the boundary-element field needs (MNE's inner skull, an outer one grown from it):
    skin, outer skull, inner skull, cortex nested, with the bone and scalp thicknesses the
    builder sets (stimnav.assets.build.fsaverage_skull)."""
    from stimnav.assets.build import FSAVERAGE_SCALP_MM, FSAVERAGE_SKULL_MM
    from stimnav.planning.dose.bem_head import _outward, _winding_number, check_nested

    s = load_subject("fsaverage")
    outer, inner = s.mesh("outer_skull"), s.mesh("inner_skull")
    check_nested([("skin", _outward(s.skin)), ("outer_skull", outer), ("inner_skull", inner)])
    cx = np.asarray(s.cortex.vertices)
    assert np.all(_winding_number(cx, np.asarray(inner.vertices), np.asarray(inner.faces)) > 0.5)
    bone = closest_point(outer, inner.vertices)[1]
    scalp = closest_point(s.skin, outer.vertices)[1]
    assert bone.min() > 1.0 and abs(np.median(bone) - FSAVERAGE_SKULL_MM) < 1.5
    assert scalp.min() > FSAVERAGE_SCALP_MM - 0.5
