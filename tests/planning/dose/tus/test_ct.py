"""The CT path (issue 27, point 2) on a CT synthesised from Colin 27's carried skull (no real CT
is in the reference data): known HU in the bone (so a known speed of sound), the whole CT placed
under a known rigid transform of the T1. ANTs must recover the transform, the stored HU must
sit on the T1's skull, and the field must read its bone from it (`skull_source: "ct"`)."""

from __future__ import annotations

import functools
import shutil

import nibabel as nib
import numpy as np
import pytest

from stimnav.planning.dose.tus.beam_grid import BONE
from stimnav.planning.dose.tus.ct import MAPPING, store_ct, subject_ct
from stimnav.planning.subject.model import load_subject

BONE_HU = 700.0  # porosity 0.3: c = 1500 + 1400 x 0.7 = 2480 m/s


def _rotation(deg_xyz):
    from scipy.spatial.transform import Rotation

    return Rotation.from_euler("xyz", deg_xyz, degrees=True).as_matrix()


@functools.lru_cache(maxsize=None)
def _hu_on_t1_grid(name: str) -> tuple[np.ndarray, np.ndarray]:
    """HU on a built-in subject's T1 voxels (air -1000, soft tissue 40, bone BONE_HU, brain 30):
    made once a process (three inside tests over its ~900k voxels, ~15 s), as both the CT and
    the truth it is checked against are this one grid. Returns (HU, the T1's image_from_voxel)."""
    subject = load_subject(name)
    v = subject.volume
    ijk = np.indices(v.shape).reshape(3, -1).T
    pts = ijk @ v.image_from_voxel[:3, :3].T + v.image_from_voxel[:3, 3]
    hu = np.full(len(pts), -1000.0, np.float32)
    hu[subject.mesh("skin").contains(pts)] = 40.0
    hu[subject.mesh("outer_skull").contains(pts)] = BONE_HU
    hu[subject.mesh("inner_skull").contains(pts)] = 30.0
    hu = hu.reshape(v.shape)
    hu.flags.writeable = False
    return hu, v.image_from_voxel.copy()


def synthetic_ct(name: str, ct_from_t1: np.ndarray) -> nib.Nifti1Image:
    """The built-in subject's HU grid, its world frame moved by ct_from_t1: a CT world point
    y = ct_from_t1 x is the T1 world point x."""
    hu, image_from_voxel = _hu_on_t1_grid(name)
    return nib.Nifti1Image(np.array(hu), ct_from_t1 @ image_from_voxel)


@pytest.fixture(scope="module")
def ct_subject(tmp_path_factory):
    src = load_subject("colin27")
    folder = tmp_path_factory.mktemp("ct-subject") / "colin27-ct"
    shutil.copytree(src.folder, folder, ignore=shutil.ignore_patterns("tus", "bem"))
    ct_from_t1 = np.eye(4)
    ct_from_t1[:3, :3] = _rotation([6.0, -4.0, 8.0])
    ct_from_t1[:3, 3] = [7.0, -5.0, 4.0]
    ct_path = folder.parent / "ct.nii.gz"
    nib.save(synthetic_ct("colin27", ct_from_t1), str(ct_path))
    meta = store_ct(folder, ct_path, folder / src.manifest.volume)
    return load_subject(folder), ct_from_t1, meta


@pytest.mark.slow
def test_ants_recovers_the_known_transform(ct_subject):
    _, ct_from_t1, meta = ct_subject
    t1_from_ct = np.asarray(meta["t1_from_ct"])
    err = t1_from_ct @ ct_from_t1  # identity when recovered
    ang = np.degrees(np.arccos(np.clip((np.trace(err[:3, :3]) - 1) / 2, -1, 1)))
    # the 10 deg / 10 mm move undone to a fraction of a degree and of a millimetre: mutual
    # information over every voxel, at 8 and 4 mm. Over 27 runs here, this move and two of 22 deg /
    # 25-35 mm: mean residual over the head 0.49-0.58 mm, maximum 1.0-1.3 mm, 0.16-0.24 deg (the CT
    # is drawn from the carried meshes, which sit ~0.5 mm off the T1's own edges). Before, a sampled
    # half of the voxels and a CT start thrown off by its negative background gave 0.4-2.8 mm.
    assert ang < 1.0 and np.linalg.norm(err[:3, 3]) < 1.5
    pts = np.random.default_rng(0).normal(size=(200, 3)) * 60.0
    d = np.linalg.norm(pts @ err[:3, :3].T + err[:3, 3] - pts, axis=1)
    assert d.mean() < 1.0 and d.max() < 2.5
    # the heads' outlines agree (a registration in a wrong minimum is retried, then refused)
    assert meta["head_overlap_dice"] > 0.9


@pytest.mark.slow
def test_stored_ct_sits_on_the_t1_skull(ct_subject):
    subject, _, _ = ct_subject
    ct = subject_ct(subject)
    assert ct is not None and ct.volume.shape == subject.volume.shape
    # the HU resampled onto the T1 is the synthetic CT's ground truth (made on the T1's grid)
    truth = np.asarray(synthetic_ct("colin27", np.eye(4)).dataobj)
    # (linear resampling blurs the edges: the bone, 2-4 voxels thick, is read where it was)
    bone = truth == BONE_HU
    assert (ct.volume.data[bone] > 0.5 * BONE_HU).mean() > 0.8
    assert (ct.volume.data[~bone] < 0.5 * BONE_HU).mean() > 0.97
    # deep in the bone (the carried skull's mid-surface) the CT reads the bone's HU
    outer, inner = subject.mesh("outer_skull"), subject.mesh("inner_skull")
    mid = 0.5 * (np.asarray(outer.vertices) + np.asarray(inner.vertices)[inner.kdtree.query(outer.vertices)[1]])
    hu = ct.volume.sample(mid)
    assert np.median(hu) > 0.8 * BONE_HU


@pytest.mark.slow
def test_field_reads_its_bone_from_the_ct(ct_subject, monkeypatch, tmp_path):
    from stimnav.planning.dose.tus import run
    from stimnav.planning.dose.tus.run import run_tus
    from stimnav.planning.dose.tus.transducers import get_transducer

    subject, _, _ = ct_subject
    monkeypatch.setattr(run, "subject_cache_dir", lambda s, kind: tmp_path)
    r = run_tus(subject, subject.mni_to_image(np.array([[-37.0, -21.0, 58.0]]))[0], get_transducer("itrusst-bowl"))
    assert r.out["skull_source"] == "ct"
    med = r.head.medium
    bone = med.labels == BONE
    c_want, rho_want, _ = MAPPING.acoustics(np.array([BONE_HU]), 500.0)
    assert c_want[0] == pytest.approx(2480.0)
    # the bone reaches the mapped speed and density in its core and never exceeds them (linear
    # resampling of the 2 mm CT only blurs the rim towards soft tissue)
    assert med.c[bone].max() <= 2480.0 + 0.5 and np.percentile(med.c[bone], 90) == pytest.approx(2480.0, rel=0.01)
    # the density to the same porosity (psi within ~0.02): 2 % of it (its 1000-2200 kg/m3 range
    # against the speed's 1500-2900 m/s makes the same porosity a larger fraction of it)
    assert med.rho[bone].max() <= rho_want[0] + 0.5 and np.percentile(med.rho[bone], 90) == pytest.approx(rho_want[0], rel=0.02)
    # slower, less dense bone than the template's cortical 2800 m/s: less loss than the template
    template = run_tus(load_subject("colin27"), r.out["target_mm"], get_transducer("itrusst-bowl"))
    assert r.out["pressure_loss_percent"] != pytest.approx(template.out["pressure_loss_percent"], abs=1.0)


@pytest.mark.slow  # over a second in the quick loop
def test_a_ct_not_in_hounsfield_units_is_refused(tmp_path):
    from stimnav.planning.dose.tus.ct import CtError, register_ct

    src = load_subject("colin27")
    p = tmp_path / "not_hu.nii.gz"
    nib.save(nib.Nifti1Image(np.random.default_rng(0).random((20, 20, 20)).astype(np.float32), np.eye(4)), str(p))
    with pytest.raises(CtError, match="Hounsfield"):
        register_ct(p, src.folder / src.manifest.volume)


@pytest.mark.slow
def test_a_ct_of_something_else_is_refused(tmp_path):
    # a 70 mm ball of bone in air is in Hounsfield units but no head: every seed's fit leaves the
    # outlines apart, and the CT is refused with the reason
    from stimnav.planning.dose.tus.ct import CtError, register_ct

    src = load_subject("colin27")
    ijk = np.indices((80, 80, 80)).reshape(3, -1).T
    hu = np.where(np.linalg.norm(ijk * 2.0 - 80.0, axis=1) < 35.0, BONE_HU, -1000.0).astype(np.float32)
    p = tmp_path / "ball.nii.gz"
    nib.save(nib.Nifti1Image(hu.reshape(80, 80, 80), np.diag([2.0, 2.0, 2.0, 1.0])), str(p))
    with pytest.raises(CtError, match="did not line up the heads"):
        register_ct(p, src.folder / src.manifest.volume)
