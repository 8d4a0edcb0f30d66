"""Skin extraction from a T1 and `stimnav subject build` (issue 2)."""

from __future__ import annotations

import gzip

import nibabel as nib
import numpy as np
import pytest

from stimnav.planning.subject.phantom import head_phantom
from stimnav.planning.subject.model import load_subject
from stimnav.planning.subject.skin_from_t1 import extract_skin
from stimnav.planning.subject.volume import Volume
from tests.conftest import assert_one_line_error, reference, run_cli


def _save(data, affine, path):
    nib.save(nib.Nifti1Image(np.asarray(data, np.float32), affine), str(path))
    return path


@pytest.mark.slow
def test_build_recovers_known_surface(tmp_path):
    ph = head_phantom((96, 112, 96), voxel_mm=2.0)
    t1 = _save(ph.data, ph.image_from_voxel, tmp_path / "head.nii.gz")
    # --skin-only: the skin is the same stage of a full build, and this phantom's registration
    # and brain (~25 CPU-s) are asserted nowhere here (the real heads' builds check them)
    r = run_cli("subject", "build", t1, "--out", tmp_path / "subj", "--json", "--skin-only")
    assert r.returncode == 0, r.stderr
    d = r.json()
    assert d["meshes"]["skin"]["watertight"] and d["meshes"]["skin"]["faces"] >= 20_000
    skin = load_subject(tmp_path / "subj").skin
    err = ph.skin_distance(skin.vertices)
    assert np.median(err) < 1.0 * 2.0, np.median(err)  # below one voxel
    assert err.max() < 3.0


@pytest.mark.slow
@pytest.mark.parametrize("flip", ["x", "oblique"])
def test_any_orientation_the_affine_describes(flip):
    # The same head written with a mirrored or rotated voxel grid gives the same world surface.
    ph = head_phantom((80, 96, 88), voxel_mm=2.0, radii_mm=(70, 88, 78))
    if flip == "x":
        data = ph.data[::-1]
        A = ph.image_from_voxel.copy()
        A[:3, 3] = A[:3, 3] + A[:3, 0] * (data.shape[0] - 1)
        A[:3, 0] = -A[:3, 0]
    else:
        from scipy.spatial.transform import Rotation

        R = np.eye(4)
        R[:3, :3] = Rotation.from_euler("xyz", [12, -20, 7], degrees=True).as_matrix()
        A = R @ ph.image_from_voxel
        data = ph.data
        # In world space the phantom is now rotated: rotate the truth the same way.
        ph.radii_mm = ph.radii_mm
    skin = extract_skin(Volume(data, A))
    assert skin.is_watertight and skin.volume > 0
    pts = skin.vertices if flip == "x" else (skin.vertices @ R[:3, :3])
    err = ph.skin_distance(pts)
    assert np.median(err) < 2.0


@pytest.mark.slow
def test_build_with_cortex_and_landmarks(tmp_path, real_head_builds):
    # IXI012 with the user's own cortex and landmarks: a full build whose registration comes from
    # the run's build cache (the run's IXI012 build made it), its segmentation left out for the
    # given cortex, and the landmarks kept as given, not found
    import trimesh

    _, built = real_head_builds("IXI012-HH-1211")
    centre = built.skin.bounding_box.centroid
    cortex = trimesh.creation.icosphere(subdivisions=3, radius=50.0)
    cortex.apply_translation(centre)
    cortex.export(tmp_path / "brain.stl")
    given = {k: np.round(built.landmarks[k] + [0.5, -0.5, 0.25], 3) for k in ("nasion", "lpa", "rpa")}
    (tmp_path / "lm.csv").write_text("name,x,y,z\n" + "".join(f"{k},{x},{y},{z}\n" for k, (x, y, z) in given.items()))
    t1 = reference("real_heads", "ixi", "IXI012-HH-1211_T1.nii.gz")
    r = run_cli(
        "subject", "build", t1, "--out", tmp_path / "s", "--cortex", tmp_path / "brain.stl",
        "--landmarks", tmp_path / "lm.csv", "--json", timeout=900,
    )
    assert r.returncode == 0, r.stderr
    d = r.json()
    assert d["meshes"]["cortex"]["vertices"] == len(cortex.vertices)
    assert "brain_full" not in d["meshes"]  # no segmentation of its own
    assert {k: d["landmarks"][k] for k in given} == pytest.approx({k: v.tolist() for k, v in given.items()}, abs=1e-9)
    assert set(d["landmarks"]) == set(given)  # none found beside them
    info = run_cli("subject", "info", tmp_path / "s", "--json").json()
    assert info["landmarks"] == d["landmarks"]
    # An existing subject folder is never overwritten.
    again = run_cli("subject", "build", t1, "--out", tmp_path / "s")
    assert_one_line_error(again, "already holds a subject")


def test_gifti_and_freesurfer_surfaces(tmp_path):
    import trimesh

    from stimnav.planning.subject.meshio import load_mesh

    s = trimesh.creation.icosphere(subdivisions=2, radius=40.0)
    g = nib.gifti.GiftiImage(
        darrays=[
            nib.gifti.GiftiDataArray(s.vertices.astype(np.float32), intent="NIFTI_INTENT_POINTSET"),
            nib.gifti.GiftiDataArray(s.faces.astype(np.int32), intent="NIFTI_INTENT_TRIANGLE"),
        ]
    )
    nib.save(g, str(tmp_path / "x.surf.gii"))
    assert np.allclose(load_mesh(tmp_path / "x.surf.gii").vertices, s.vertices, atol=1e-4)
    meta = {"head": np.array([2, 0, 20], dtype=np.int32), "valid": "1", "filename": "vol.nii",
            "volume": np.array([256, 256, 256]), "voxelsize": np.array([1.0, 1.0, 1.0]),
            "xras": np.array([-1.0, 0, 0]), "yras": np.array([0, 0, -1.0]), "zras": np.array([0, 1.0, 0]),
            "cras": np.array([1.5, -2.0, 3.0])}
    nib.freesurfer.write_geometry(str(tmp_path / "lh.pial"), s.vertices, s.faces, volume_info=meta)
    fs = load_mesh(tmp_path / "lh.pial")
    assert np.allclose(fs.vertices, s.vertices + [1.5, -2.0, 3.0], atol=1e-4)  # tkRAS -> scanner RAS


# --- bad input: one line, exit 2, nothing written -------------------------------------------


def test_missing_file(tmp_path):
    r = run_cli("subject", "build", tmp_path / "nope.nii.gz", "--out", tmp_path / "o")
    assert_one_line_error(r, "not found")
    assert not (tmp_path / "o").exists()


def test_not_nifti(tmp_path):
    (tmp_path / "t1.nii").write_text("this is not an image\n" * 20)
    r = run_cli("subject", "build", tmp_path / "t1.nii", "--out", tmp_path / "o")
    assert_one_line_error(r, "not a readable nifti")
    assert not (tmp_path / "o").exists()


def test_gz_that_is_not_gzip(tmp_path):
    (tmp_path / "t1.nii.gz").write_bytes(b"\x00" * 400)
    assert_one_line_error(run_cli("subject", "build", tmp_path / "t1.nii.gz", "--out", tmp_path / "o"), "nifti")


def test_4d_volume(tmp_path):
    _save(np.zeros((20, 20, 20, 3)), np.eye(4), tmp_path / "bold.nii.gz")
    assert_one_line_error(run_cli("subject", "build", tmp_path / "bold.nii.gz", "--out", tmp_path / "o"), "4 dimensions")


def test_zero_voxel_size(tmp_path):
    # nibabel refuses to write a zero voxel size, so patch the header bytes as a broken
    # converter would: pixdim[2] = 0 with no qform/sform, so the affine comes from pixdim.
    import struct

    path = _save(head_phantom((40, 48, 44), 4.0).data, np.diag([2.0, 2.0, 2.0, 1.0]), tmp_path / "z.nii")
    raw = bytearray(path.read_bytes())
    raw[84:88] = struct.pack("<f", 0.0)  # pixdim[2]
    raw[252:256] = struct.pack("<hh", 0, 0)  # qform_code, sform_code
    path.write_bytes(bytes(raw))
    r = run_cli("subject", "build", path, "--out", tmp_path / "o")
    assert_one_line_error(r)
    assert "voxel size" in r.stderr or "singular" in r.stderr


def test_singular_affine(tmp_path):
    A = np.array([[2.0, 2.0, 0, 0], [1.0, 1.0, 0, 0], [0, 0, 2.0, 0], [0, 0, 0, 1]])
    _save(head_phantom((40, 48, 44), 4.0).data, A, tmp_path / "s.nii.gz")
    r = run_cli("subject", "build", tmp_path / "s.nii.gz", "--out", tmp_path / "o")
    assert_one_line_error(r, "singular")


@pytest.mark.parametrize("kind", ["zeros", "noise", "speck"])
def test_volume_with_no_head(tmp_path, kind):
    rng = np.random.default_rng(1)
    data = {"zeros": np.zeros((40, 40, 40)), "noise": rng.random((40, 40, 40)) * 0.01}.get(kind)
    if data is None:
        data = np.zeros((40, 40, 40))
        data[20:22, 20:22, 20:22] = 1.0
    _save(data, np.diag([2.0, 2.0, 2.0, 1.0]), tmp_path / "empty.nii.gz")
    r = run_cli("subject", "build", tmp_path / "empty.nii.gz", "--out", tmp_path / "o")
    assert_one_line_error(r, "head")
    assert not (tmp_path / "o").exists()


@pytest.mark.slow
def test_mesh_that_does_not_parse(tmp_path):
    ph = head_phantom((40, 48, 44), 4.0)
    _save(ph.data, ph.image_from_voxel, tmp_path / "h.nii.gz")
    (tmp_path / "brain.stl").write_bytes(b"solid x\nfacet garbage\n")
    r = run_cli("subject", "build", tmp_path / "h.nii.gz", "--out", tmp_path / "o", "--cortex", tmp_path / "brain.stl")
    assert_one_line_error(r, "brain.stl")
    (tmp_path / "brain.gii").write_text("<xml>no</xml>")
    r = run_cli("subject", "build", tmp_path / "h.nii.gz", "--out", tmp_path / "o", "--cortex", tmp_path / "brain.gii")
    assert_one_line_error(r, "brain.gii")
    assert not (tmp_path / "o").exists()


def test_bad_landmarks_file(tmp_path):
    ph = head_phantom((40, 48, 44), 4.0)
    _save(ph.data, ph.image_from_voxel, tmp_path / "h.nii.gz")
    (tmp_path / "lm.csv").write_text("name,x,y,z\nnasion,0,abc,0\n")
    r = run_cli("subject", "build", tmp_path / "h.nii.gz", "--out", tmp_path / "o", "--landmarks", tmp_path / "lm.csv")
    assert_one_line_error(r, "line 2")
