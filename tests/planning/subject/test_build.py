"""A new participant from a scanner's files (issue 14): DICOM / NIfTI / .mgz in, the subject's own
brain, skull, landmarks and MNI warp out; checked on real heads nobody here made."""

from __future__ import annotations

import json
import shutil
import zipfile
from pathlib import Path

import nibabel as nib
import numpy as np
import pytest
import trimesh

from stimnav.planning.subject.meshio import load_mesh
from stimnav.planning.subject.model import load_subject
from stimnav.registration.mesh_distance import closest_point
from tests.conftest import assert_one_line_error, reference, run_cli

DICOM = reference("real_heads", "trio_mprage_dicom")
IXI = {n: reference("real_heads", "ixi", f"{n}_T1.nii.gz") for n in ("IXI012-HH-1211", "IXI015-HH-1258")}
SPM_CORTEX = reference("colin27", "cortex_20484.surf.gii")
COLIN_T1 = reference("colin27", "single_subj_T1.nii")
ROLES = ("skin", "brain", "inner_skull", "outer_skull")
LANDMARKS = ("nasion", "inion", "vertex", "lpa", "rpa")

# Colin 27 as a new subject in "scanner space": its T1 moved by a known rigid transform, so the
# truth (SPM's cortex, the built-in landmarks, the MNI mapping) moves by that same transform.
SCANNER_FROM_MNI = np.eye(4)


def _rigid() -> np.ndarray:
    from scipy.spatial.transform import Rotation

    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("xyz", [10, -6, 15], degrees=True).as_matrix()
    T[:3, 3] = [12.0, -20.0, 35.0]
    return T


SCANNER_FROM_MNI = _rigid()


def _build(input_path, out: Path, *extra) -> dict:
    r = run_cli("subject", "build", input_path, "--out", out, "--json", *extra, timeout=900)
    assert r.returncode == 0, r.stderr
    return r.json()


@pytest.fixture
def dicom_zip(trio_dicom_zip) -> Path:
    return trio_dicom_zip


@pytest.fixture
def built(real_head_builds):
    """Each real head built once a test run (tests/conftest.py): name -> (CLI json, subject)."""
    return real_head_builds


@pytest.fixture(scope="module")
def colin_scanner_t1(tmp_path_factory) -> Path:
    """Colin 27's T1 moved into "scanner space" by SCANNER_FROM_MNI (one file, so that the builds
    of this module that start from it share its registration through the run's build cache)."""
    src = nib.load(str(COLIN_T1))
    t1 = tmp_path_factory.mktemp("colin_scanner") / "colin_scanner.nii.gz"
    nib.save(nib.Nifti1Image(np.asarray(src.dataobj), SCANNER_FROM_MNI @ src.affine), str(t1))
    return t1


@pytest.fixture(scope="module")
def colin_new(tmp_path_factory, colin_scanner_t1):
    root = tmp_path_factory.mktemp("colin_new")
    from stimnav.planning.subject.build import build_subject

    calls = []
    report = build_subject(colin_scanner_t1, root / "subject", progress=lambda *a: calls.append(a))
    return report, calls


@pytest.mark.slow
@pytest.mark.parametrize("name", ["IXI012-HH-1211", "IXI015-HH-1258", "dicom"])
def test_real_head_brain_inside_skin_and_skull_landmarks_on_skin(built, name):
    d, s = built(name)
    for role in ROLES:
        m = d["meshes"][role]
        assert m["watertight"] is True, role
        assert m["faces"] > 1000 and Path(m["file"]).is_file()
    assert 5_000 < d["meshes"]["brain"]["faces"] <= 36_000  # light enough for the browser
    # The skin to the same budget whatever the voxel size (the 1 mm DICOM too), still closed.
    assert 20_000 < d["meshes"]["skin"]["faces"] <= 40_000
    assert s.mesh("brain_full").is_watertight and len(s.mesh("brain_full").faces) >= d["meshes"]["brain"]["faces"]
    brain = s.mesh("brain")
    # A brain of a plausible size (an adult's is about 1000-1600 cm^3 with cerebellum; the
    # GM/CSF surface kept 3 mm inside the carried skull runs small: measured 844 (DICOM),
    # 854 (IXI015), 890 (IXI012) cm^3).
    assert 750e3 < brain.volume < 1800e3, brain.volume
    assert s.skin.contains(brain.vertices).all()
    inside = s.mesh("inner_skull").contains(brain.vertices)
    assert inside.mean() > 0.995, inside.mean()
    # The full-resolution surface (for picking) is the same surface (the DICOM's display mesh is
    # marching cubes on every third 1.5 mm voxel: 0.53 mm median from the full one).
    _, dd, _ = closest_point(s.mesh("brain_full"), brain.vertices[::20])
    assert np.median(dd) < 0.6
    lm = s.landmarks
    assert set(lm) == set(LANDMARKS)
    _, dist, _ = closest_point(s.skin, np.array([lm[k] for k in LANDMARKS]))
    assert np.all(dist < 1.0), dict(zip(LANDMARKS, dist))
    # Through the warp the landmarks land near Colin 27's (MNI) landmarks: the registration
    # found the head, whatever its position in the scanner.
    colin = load_subject("colin27").landmarks
    mni = s.image_to_mni(np.array([lm[k] for k in LANDMARKS]))
    err = np.linalg.norm(mni - np.array([colin[k] for k in LANDMARKS]), axis=1)
    assert np.all(err < 20.0), dict(zip(LANDMARKS, err.round(1)))
    # Anatomy in the subject's RAS frame: lpa left of rpa, nasion in front of the inion.
    assert lm["lpa"][0] < lm["rpa"][0] - 100 and lm["nasion"][1] > lm["inion"][1] + 120
    assert d["source"]["format"] == ("dicom-zip" if name == "dicom" else "nifti")
    assert d["source"]["orientation"] == ("RAS" if name == "dicom" else "PSR")
    assert set(d["seconds"]) >= {"read", "skin", "register", "brain", "skull", "landmarks", "write"}
    assert np.asarray(d["mni_from_image"]).shape == (4, 4)
    info = run_cli("subject", "info", s.folder, "--json").json()
    assert info["landmarks"] == d["landmarks"] and info["mni_from_image"] == d["mni_from_image"]
    assert {r: info["meshes"][r]["faces"] for r in ROLES} == {r: d["meshes"][r]["faces"] for r in ROLES}


@pytest.mark.slow
def test_dicom_temple_marker_comes_out_on_the_left(built):
    # The skin fiducial over the LEFT temple (reference README: about x -69, y +72, z +19 mm)
    # is a small bump on the head: what a 5 mm morphological opening of the head removes.
    from scipy import ndimage

    from stimnav.planning.subject.skin_from_t1 import head_mask
    from stimnav.planning.subject.volume import Volume

    _, s = built("dicom")
    v = s.volume
    half = Volume(v.data[::2, ::2, ::2], v.image_from_voxel @ np.diag([2, 2, 2, 1.0]))
    head = head_mask(half)
    r = 3
    ball = np.sum(np.mgrid[-r : r + 1, -r : r + 1, -r : r + 1] ** 2, 0) <= r * r
    bump = head & ~ndimage.binary_opening(head, structure=ball)
    lab, _ = ndimage.label(bump)
    A = half.image_from_voxel

    def blobs_near(c):
        found = []
        for k in np.unique(lab[bump]):
            ijk = np.argwhere(lab == k)
            p = ijk @ A[:3, :3].T + A[:3, 3]
            if len(p) >= 20 and np.linalg.norm(p.mean(0) - c) < 20:
                found.append(p.mean(0))
        return found

    left = blobs_near(np.array([-69.0, 72.0, 19.0]))
    right = blobs_near(np.array([69.0, 72.0, 19.0]))
    assert len(left) == 1 and not right, (left, right)
    marker = left[0]
    assert marker[0] < -50, marker
    # It is part of the subject's skin surface.
    _, dist, _ = closest_point(s.skin, marker[None])
    assert dist[0] < 8.0


@pytest.mark.slow
def test_dicom_subject_holds_nothing_identifying(built):
    import pydicom

    d, s = built("dicom")
    ds = pydicom.dcmread(str(sorted(DICOM.iterdir())[0]), stop_before_pixels=True)
    secrets = [str(getattr(ds, k, "") or "") for k in ("PatientName", "PatientID", "PatientBirthDate", "InstitutionName", "StudyDate")]
    secrets = [x for x in secrets if len(x) >= 4]
    assert secrets, "the sample series should carry header fields to check against"
    assert not list(s.folder.glob("*.json"))[1:]  # the manifest only: no sidecar
    blob = b""
    for f in s.folder.iterdir():
        raw = f.read_bytes()
        blob += raw
        if f.name.endswith(".gz"):
            import gzip

            blob += gzip.decompress(raw)
    blob += json.dumps(d).encode()
    for x in secrets:
        assert x.encode() not in blob, "a DICOM header field reached the subject folder"
    hdr = nib.load(str(s.folder / "T1.nii.gz")).header
    assert hdr["descrip"].tobytes().strip(b"\0") == b"" and hdr["aux_file"].tobytes().strip(b"\0") == b""


@pytest.mark.slow
def test_dicom_folder_and_zip_give_the_same_volume(built, tmp_path):
    from stimnav.planning.subject.t1_input import read_t1

    _, s = built("dicom")
    t = read_t1(DICOM, tmp_path)
    assert t.volume.shape == (176, 256, 256) == s.volume.shape
    assert np.allclose(t.volume.image_from_voxel, s.volume.image_from_voxel, atol=1e-4)
    assert np.array_equal(t.volume.data, s.volume.data)
    assert np.allclose(t.volume.voxel_size_mm, 1.0, atol=0.01)


@pytest.mark.slow
def test_colin27_as_a_new_subject(colin_new):
    """Colin 27's T1 moved into scanner space by a known rigid transform and built as if new:
    the brain surface against SPM12's FreeSurfer cortex of the same head, the landmarks against
    the built-in ones, the MNI mapping against the known transform."""
    report, calls = colin_new
    s = report.subject
    T = SCANNER_FROM_MNI
    cortex = load_mesh(SPM_CORTEX)
    cortex.apply_transform(T)
    d_env, d_ours = brain_vs_cortex_envelope(s.mesh("brain_full"), cortex, T)
    print(
        f"\nenvelope->ours median {np.median(d_env):.2f} p90 {np.percentile(d_env, 90):.2f} mm; "
        f"ours->cortex median {np.median(d_ours):.2f} p90 {np.percentile(d_ours, 90):.2f} mm"
    )
    # The target: a median <= 1.5 mm. Measured 1.45 (p90 3.53); ours -> cortex 2.08 (p90 5.14).
    assert np.median(d_env) <= 1.5, np.median(d_env)
    assert np.percentile(d_env, 90) <= 4.0
    colin = load_subject("colin27").landmarks
    err = {k: float(np.linalg.norm(s.landmarks[k] - (T[:3, :3] @ colin[k] + T[:3, 3]))) for k in LANDMARKS}
    print("landmark errors (mm):", {k: round(v, 2) for k, v in err.items()})
    assert max(err.values()) <= 4.0, err
    # The affine part recovers the known transform, the warp maps points exactly back.
    assert np.allclose(s.mni_from_image, np.linalg.inv(T), atol=0.05)
    p = cortex.vertices[::40]
    truth = (p - T[:3, 3]) @ T[:3, :3]
    assert np.percentile(np.linalg.norm(s.image_to_mni(p) - truth, axis=1), 90) < 1.0
    # Progress: every stage reported, fractions never go back, the last says done.
    fr = [c[1] for c in calls]
    assert all(b >= a - 1e-9 for a, b in zip(fr, fr[1:])) and calls[-1][:2] == ("done", 1.0)
    assert {c[0] for c in calls} >= {"read", "skin", "register", "brain", "skull", "landmarks", "write"}


def brain_vs_cortex_envelope(ours: trimesh.Trimesh, cortex: trimesh.Trimesh, scanner_from_mni: np.ndarray):
    """SPM's cortex is a FreeSurfer cortical sheet that dips into every sulcus; a GM/CSF
    surface at 1.5-2 mm does not, it wraps the gyri. So compare like with like: (1) the
    envelope -> ours distance, from each cortex vertex on the cortex's envelope (its morphological
    closing by a 6 mm ball: the gyral crowns) to our surface; (2) ours -> cortex, from each of our
    vertices above the cerebellum (MNI z > -20; SPM's cortex has no cerebellum) to the cortex."""
    from scipy import ndimage
    from skimage.measure import marching_cubes

    from stimnav.planning.subject.brain import mesh_mask

    lo = cortex.bounds[0] - 10
    n = tuple(int(x) for x in np.ceil(cortex.bounds[1] - cortex.bounds[0] + 20))
    G = np.eye(4)
    G[:3, 3] = lo
    r = 6
    solid = np.pad(mesh_mask(cortex, n, G), r + 1)
    # closing by the r-voxel ball through two Euclidean distance transforms: the same voxels as
    # ndimage.binary_closing with that ball (checked on this cortex), in a third of its 4-7 s
    grown = ndimage.distance_transform_edt(~solid) <= r
    closed = (ndimage.distance_transform_edt(np.pad(grown, 1)) > r)[1:-1, 1:-1, 1:-1]  # outside counts as empty
    env = ndimage.binary_fill_holes(closed)
    v, f, _, _ = marching_cubes(env.astype(np.float32), 0.5)
    envelope = trimesh.Trimesh(v - (r + 1) + lo, f)
    _, de, _ = closest_point(envelope, cortex.vertices)
    crowns = cortex.vertices[de < 1.5]
    _, d_env, _ = closest_point(ours, crowns)
    mni = (np.asarray(ours.vertices) - scanner_from_mni[:3, 3]) @ scanner_from_mni[:3, :3]
    _, d_ours, _ = closest_point(cortex, ours.vertices[mni[:, 2] > -20])
    return d_env, d_ours


@pytest.mark.slow
def test_initial_affine_is_written_as_itk_reads_it(tmp_path):
    """The skin-match start handed to ANTs (RAS 4x4 -> ITK's LPS MatrixOffsetTransform) reads back
    as the same mni_from_image, and maps points as the 4x4 does."""
    import ants
    from scipy.spatial.transform import Rotation

    from stimnav.planning.subject.mni import _itk_affine, mni_from_image_affine

    M = np.eye(4)
    M[:3, :3] = 0.96 * Rotation.from_euler("xyz", [-23, 5, 12], degrees=True).as_matrix()
    M[:3, 3] = [4.0, -31.0, 18.0]
    f = tmp_path / "init.mat"
    ants.write_transform(_itk_affine(M), str(f))
    assert np.allclose(mni_from_image_affine(f), M, atol=1e-9)
    p = np.array([10.0, 20.0, 30.0])
    lps = ants.read_transform(str(f)).apply_to_point(tuple(p * [-1, -1, 1]))
    assert np.allclose(np.asarray(lps) * [-1, -1, 1], M[:3, :3] @ p + M[:3, 3], atol=1e-6)


@pytest.mark.slow  # over a second: out of the quick loop
def test_builtin_colin_has_brain_role_and_identity_mni():
    d = run_cli("subject", "info", "colin27", "--json").json()
    assert d["meshes"]["brain"]["file"] == d["meshes"]["cortex"]["file"]
    assert d["mni_from_image"] == np.eye(4).tolist()
    s = load_subject("colin27")
    assert s.brain is s.cortex and s.warp is None
    p = np.array([[10.0, 20.0, 30.0]])
    assert np.allclose(s.image_to_mni(p), p) and np.allclose(s.mni_to_image(p), p)


@pytest.mark.slow
def test_warp_round_trip_and_direction(tmp_path):
    """A registration of Colin 27 to itself shifted by a known translation: image -> MNI is the
    known shift back, and mni_to_image inverts image_to_mni."""
    from stimnav.planning.subject.mni import RegistrationOptions, register_template
    from stimnav.planning.subject.volume import Volume

    colin = load_subject("colin27").volume
    shift = np.array([14.0, -9.0, 6.0])
    A = colin.image_from_voxel.copy()
    A[:3, 3] += shift
    w = register_template(Volume(colin.data, A), colin, tmp_path, RegistrationOptions(spacing_mm=4.0, syn_iterations=(20, 10)))
    p = np.array([[0.0, 0.0, 20.0], [40.0, -30.0, 10.0], [-50.0, 20.0, -10.0]]) + shift
    mni = w.image_to_mni(p)
    assert np.allclose(mni, p - shift, atol=1.5), mni - (p - shift)
    assert np.allclose(w.mni_to_image(mni), p, atol=0.2)
    assert np.allclose(w.mni_from_image()[:3, 3], -shift, atol=1.5)


def test_freesurfer_and_m2m_folders_give_their_surfaces(tmp_path):
    from stimnav.planning.subject.external_surfaces import external_surfaces

    cras = np.array([3.0, -7.0, 11.0])
    lh = trimesh.creation.icosphere(3, 30.0)
    lh.apply_translation([-35, 0, 10])
    rh = trimesh.creation.icosphere(3, 30.0)
    rh.apply_translation([35, 0, 10])
    fs = tmp_path / "fs"
    (fs / "surf").mkdir(parents=True)
    info = {"head": np.array([2, 0, 20], np.int32), "valid": "1  # volume info valid", "filename": "orig.mgz",
            "volume": np.array([256, 256, 256]), "voxelsize": np.array([1.0, 1.0, 1.0]),
            "xras": np.array([-1.0, 0, 0]), "yras": np.array([0, 0, -1.0]), "zras": np.array([0, 1.0, 0]), "cras": cras}
    for name, m in (("lh", lh), ("rh", rh)):
        nib.freesurfer.write_geometry(str(fs / "surf" / f"{name}.pial"), m.vertices - cras, m.faces, volume_info=info)
    got, note = external_surfaces(freesurfer=fs)
    assert "surf/lh.pial" in note and set(got) == {"brain"}
    assert np.allclose(np.sort(got["brain"].vertices, 0), np.sort(np.vstack([lh.vertices, rh.vertices]), 0), atol=1e-3)
    assert got["brain"].is_watertight
    m2m = tmp_path / "m2m_x"
    (m2m / "surfaces").mkdir(parents=True)
    for name, m in (("lh", lh), ("rh", rh)):
        g = nib.gifti.GiftiImage(darrays=[
            nib.gifti.GiftiDataArray(m.vertices.astype(np.float32), intent="NIFTI_INTENT_POINTSET"),
            nib.gifti.GiftiDataArray(m.faces.astype(np.int32), intent="NIFTI_INTENT_TRIANGLE")])
        nib.save(g, str(m2m / "surfaces" / f"{name}.pial.gii"))
    shell = trimesh.creation.icosphere(3, 80.0)
    shell.export(m2m / "csf.stl")
    got, _ = external_surfaces(m2m=m2m)
    assert set(got) == {"brain", "inner_skull"} and len(got["brain"].faces) == len(lh.faces) * 2
    # Bad folders: one line naming what is missing.
    with pytest.raises(ValueError, match="lh.pial"):
        external_surfaces(freesurfer=tmp_path)
    with pytest.raises(ValueError, match="m2m"):
        external_surfaces(m2m=tmp_path / "fs")


@pytest.mark.slow
def test_build_with_freesurfer_folder_uses_its_pial(tmp_path, colin_scanner_t1):
    # Colin's own SPM cortex (FreeSurfer) written as lh/rh.pial stands in for recon-all output, in
    # the moved T1's space (the T1 colin_new builds: its registration comes from the build cache)
    src = load_mesh(SPM_CORTEX)
    src.apply_transform(SCANNER_FROM_MNI)
    fs = tmp_path / "fs"
    (fs / "surf").mkdir(parents=True)
    half = len(src.vertices) // 2  # SPM's cortex stores the left hemisphere first
    for name, sel in (("lh", np.arange(half)), ("rh", np.arange(half, len(src.vertices)))):
        keep = np.all(np.isin(src.faces, sel), axis=1)
        faces = src.faces[keep] - sel[0]
        nib.freesurfer.write_geometry(str(fs / "surf" / f"{name}.pial"), src.vertices[sel], faces)
    d = _build(colin_scanner_t1, tmp_path / "s", "--freesurfer", fs)
    s = load_subject(tmp_path / "s")
    assert d["meshes"]["brain"]["faces"] == len(src.faces)
    assert "brain_full" not in d["meshes"]
    assert np.allclose(np.sort(s.brain.vertices, 0), np.sort(src.vertices, 0), atol=1e-3)
    assert s.cortex is s.brain  # code asking for "cortex" gets the given pial surface


def _series_copy(dest: Path, n: int, number: int, uid_suffix: str, description: str) -> None:
    import pydicom

    dest.mkdir(parents=True, exist_ok=True)
    for f in sorted(DICOM.iterdir())[:n]:
        ds = pydicom.dcmread(str(f))
        ds.SeriesNumber = number
        ds.SeriesInstanceUID = ds.SeriesInstanceUID + uid_suffix
        ds.SeriesDescription = description
        ds.save_as(str(dest / f"{number}_{f.name}"))


@pytest.mark.slow
def test_several_series_are_listed_and_one_is_chosen(tmp_path):
    import pydicom

    from stimnav.planning.subject.dicom import list_series
    from stimnav.planning.subject.t1_input import read_t1

    folder = tmp_path / "dicom"
    shutil.copytree(DICOM, folder)
    _series_copy(folder, 3, 5, ".5", "localizer")
    found = list_series(folder)
    assert [(s.number, s.slices) for s in found] == [(5, 3), (19, 176)]
    r = run_cli("subject", "build", folder, "--out", tmp_path / "o")
    assert_one_line_error(r, "2 series", "series 5 (localizer, 3 slices)", "series 19", "--series")
    name = str(pydicom.dcmread(str(sorted(DICOM.iterdir())[0]), stop_before_pixels=True).PatientName)
    assert name not in r.stderr
    assert not (tmp_path / "o").exists()
    assert read_t1(folder, tmp_path / "w19", series=19).volume.shape == (176, 256, 256)
    r = run_cli("subject", "build", folder, "--out", tmp_path / "o", "--series", "5")
    assert_one_line_error(r, "2-d", "3 slice")
    r = run_cli("subject", "build", folder, "--out", tmp_path / "o", "--series", "7")
    assert_one_line_error(r, "no series 7")
    assert not (tmp_path / "o").exists()


@pytest.mark.slow
def test_bad_inputs_one_line_exit_2_nothing_written(tmp_path):
    cases = {}
    (tmp_path / "notes.txt").write_text("not an image\n")
    cases["notes.txt"] = ("unknown input type",)
    (tmp_path / "fake.nii.gz").write_bytes(b"\x1f\x8b garbage")
    cases["fake.nii.gz"] = ("not a readable nifti",)
    nodicom = tmp_path / "nodicom"
    nodicom.mkdir()
    (nodicom / "readme.txt").write_text("hello")
    cases["nodicom"] = ("no dicom image series",)
    one = tmp_path / "one_slice"
    one.mkdir()
    shutil.copy(sorted(DICOM.iterdir())[0], one / "a.dcm")
    cases["one_slice"] = ("2-d",)
    # A zip cut in half, and one whose member is corrupted in place.
    good = tmp_path / "good.zip"
    with zipfile.ZipFile(good, "w", zipfile.ZIP_STORED) as zf:
        for f in sorted(DICOM.iterdir())[:5]:
            zf.write(f, f.name)
    raw = good.read_bytes()
    (tmp_path / "cut.zip").write_bytes(raw[: len(raw) // 2])
    cases["cut.zip"] = ("zip",)
    bad = bytearray(raw)
    bad[2000:2100] = b"\0" * 100
    (tmp_path / "crc.zip").write_bytes(bytes(bad))
    cases["crc.zip"] = ("corrupt zip",)
    nib.save(nib.Nifti1Image(np.zeros((40, 40, 40, 3), np.float32), np.eye(4)), str(tmp_path / "bold.nii.gz"))
    cases["bold.nii.gz"] = ("4 dimensions",)
    rng = np.random.default_rng(0)
    nib.save(nib.Nifti1Image(rng.random((64, 64, 64)).astype(np.float32), np.eye(4)), str(tmp_path / "noise.nii.gz"))
    cases["noise.nii.gz"] = ("no head",)
    nib.save(nib.Nifti1Image(np.zeros((64, 64, 64), np.float32), np.eye(4)), str(tmp_path / "empty.mgz"))
    cases["empty.mgz"] = ("no head",)
    for name, words in cases.items():
        out = tmp_path / f"out_{name}"
        r = run_cli("subject", "build", tmp_path / name, "--out", out)
        assert_one_line_error(r, *words)
        assert not out.exists(), name


def test_mgz_input_reads_with_its_orientation(tmp_path):
    from stimnav.planning.subject.t1_input import read_t1

    src = nib.load(str(IXI["IXI012-HH-1211"]))
    data = np.asarray(src.dataobj).astype(np.float32)
    nib.save(nib.MGHImage(data, src.affine), str(tmp_path / "t1.mgz"))
    t = read_t1(tmp_path / "t1.mgz", tmp_path)
    assert t.format == "mgz" and t.orientation == "PSR"
    assert np.allclose(t.volume.image_from_voxel, src.affine, atol=1e-4)
    assert np.allclose(t.volume.data, data, rtol=1e-5)
