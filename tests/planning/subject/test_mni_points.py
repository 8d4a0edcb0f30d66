"""The subject <-> MNI point mapping (planning.subject.mni._map) computed without ANTsPy gives
what ANTs' own `apply_transforms_to_points` gives, on a real head's registration (IXI012's
affine and SyN fields, as `stimnav subject build` wrote them): inside the head, across the whole
field, outside it and on its edges, both ways."""

from __future__ import annotations

import numpy as np
import pytest

from stimnav.planning.subject import mni

pytestmark = pytest.mark.slow  # a real head's build (shared by the run) and ANTs


def _ants_map(points, transforms, invert):
    import ants
    import pandas as pd

    df = pd.DataFrame(np.asarray(points, float) * [-1.0, -1.0, 1.0], columns=["x", "y", "z"])
    out = ants.apply_transforms_to_points(3, df, [str(t) for t in transforms], whichtoinvert=invert)
    return out[["x", "y", "z"]].to_numpy(float) * [-1.0, -1.0, 1.0]


def _points(subject, warp_file, rng) -> np.ndarray:
    import nibabel as nib

    skin = np.asarray(subject.skin.vertices)
    inside = skin[rng.choice(len(skin), 400)] * 0.8 + 0.2 * skin.mean(0)  # in the head
    im = nib.load(str(warp_file))
    n = np.array(im.shape[:3], float)
    ijk = np.vstack([rng.uniform(-3.0, n + 2.0, (3000, 3)),  # the whole field and beyond it
                     [[-0.5, 10, 10], [-0.49, 10, 10], [n[0] - 0.5, 10, 10], [n[0] - 0.51, 10, 10],
                      [n[0] - 1, 10, 10], [0, 0, 0]]])  # its edges, where ITK stops interpolating
    return np.vstack([inside, skin[:200], ijk @ im.affine[:3, :3].T + im.affine[:3, 3]])


def test_points_map_as_ants_maps_them_on_a_real_heads_warps(real_head_builds):
    _, subject = real_head_builds("IXI012-HH-1211")
    w = mni.MniWarp(subject.folder)
    f = subject.folder
    pts = _points(subject, f / w.warp, np.random.default_rng(0))
    forward = w.image_to_mni(pts)
    back = w.mni_to_image(forward)
    assert np.abs(forward - _ants_map(pts, [f / w.warp, f / w.affine], [False, False])).max() < 1e-4
    assert np.abs(back - _ants_map(forward, [f / w.affine, f / w.inverse_warp], [True, False])).max() < 1e-4
    # a real warp: far from the affine alone inside the head, and the round trip closes there
    A = w.mni_from_image()
    affine_only = pts[:400] @ A[:3, :3].T + A[:3, 3]
    assert np.linalg.norm(forward[:400] - affine_only, axis=1).max() > 2.0
    assert np.linalg.norm(back[:400] - pts[:400], axis=1).max() < 1.0


def test_the_affine_file_reads_as_ants_reads_it(real_head_builds):
    import ants

    _, subject = real_head_builds("IXI012-HH-1211")
    path = subject.folder / mni.AFFINE_FILE
    tx = ants.read_transform(str(path))
    A, t, c = mni._read_itk_affine(path)
    assert np.array_equal(np.concatenate([A.ravel(), t]), np.asarray(tx.parameters, float))
    assert np.array_equal(c, np.asarray(tx.fixed_parameters, float))
    p = np.array([[10.0, -20.0, 30.0]])
    M = mni.mni_from_image_affine(path)
    assert np.allclose(p @ M[:3, :3].T + M[:3, 3], _ants_map(p, [path], [False]), atol=1e-4)


def test_a_file_that_is_not_a_transform_is_named(tmp_path):
    from scipy.io import savemat

    bad = tmp_path / "mni_affine.mat"
    savemat(str(bad), {"something": np.zeros(3)}, format="4")
    with pytest.raises(ValueError, match="mni_affine.mat: not an ITK affine"):
        mni._map(np.zeros((1, 3)), [bad], [False])
