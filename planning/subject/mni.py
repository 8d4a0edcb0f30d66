"""The subject <-> MNI152 mapping: Colin 27 (in MNI space) registered to the subject's T1 with
ANTs, affine then SyN (Avants et al. 2008, Med Image Anal 12:26), and point mapping through it.

Registration: fixed = the subject's T1, moving = Colin 27's T1, both resampled to a coarse
isotropic grid (the warp only has to carry template surfaces, a brain prior and landmark
priors; the subject's own surfaces come from its full-resolution T1). ANTs' forward transforms
(warp, affine) then map *points* subject -> template (point mapping runs opposite to image
resampling), and the inverse pair (affine inverted, inverse warp) maps template -> subject.
ANTs points are in ITK's LPS frame; image mm here are RAS, so x and y flip at the boundary.
"""

from __future__ import annotations

import contextlib
import functools
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np

LPS = np.diag([-1.0, -1.0, 1.0, 1.0])
_FLIP = np.diag(LPS)[:3]  # RAS <-> LPS on points

AFFINE_FILE = "mni_affine.mat"
WARP_FILE = "mni_warp.nii.gz"
INVERSE_WARP_FILE = "mni_inverse_warp.nii.gz"


@dataclass
class RegistrationOptions:
    spacing_mm: float = 3.0  # coarse grid both images are resampled to
    aff_iterations: tuple[int, ...] = (500, 250, 50)
    aff_shrink_factors: tuple[int, ...] = (4, 2, 1)
    aff_smoothing_sigmas: tuple[int, ...] = (2, 1, 0)
    syn_iterations: tuple[int, ...] = (40, 20, 5)
    brain_margin_mm: float = 9.0  # the template brain region the affine is first fitted in, grown by this
    # Starts of that fit, pitched from the given one (positive: less nose-up). A skin match pitches
    # real heads 4-14 deg further nose-up than their brains lie (IXI: -34/-37 against -23/-22 deg),
    # and the fit stays near a start 10-20 deg off; the brain-region MI tells the basins apart
    # (IXI012: -0.40 in the right one, -0.17..-0.21 in the over-rotated one).
    pitch_offsets_deg: tuple[float, ...] = (-10.0, 0.0, 10.0, 20.0)
    threads: int = 1  # one ITK thread: a multithreaded metric sums in a varying order and the same input gave different registrations


@dataclass
class MniWarp:
    """ANTs transform files in `folder` mapping this subject's image mm <-> MNI152 mm."""

    folder: Path
    affine: str = AFFINE_FILE
    warp: str = WARP_FILE
    inverse_warp: str = INVERSE_WARP_FILE

    def files(self) -> dict[str, str]:
        return {"affine": self.affine, "warp": self.warp, "inverse_warp": self.inverse_warp}

    def mni_from_image(self) -> np.ndarray:
        """The affine part (4x4, RAS mm)."""
        return mni_from_image_affine(self.folder / self.affine)

    def image_to_mni(self, points_mm: np.ndarray) -> np.ndarray:
        return _map(points_mm, [self.folder / self.warp, self.folder / self.affine], [False, False])

    def mni_to_image(self, points_mni: np.ndarray) -> np.ndarray:
        return _map(points_mni, [self.folder / self.affine, self.folder / self.inverse_warp], [True, False])


def _map(points: np.ndarray, transforms: list[Path], invert: list[bool]) -> np.ndarray:
    """Points (RAS mm) through ANTs' transform files as `ants.apply_transforms_to_points` maps
    them (the transforms in the order listed; `invert` for affines only), computed here so that
    mapping a point does not import ANTsPy (~2 s a process: its matplotlib, scikit-learn and
    statsmodels). tests/planning/subject/test_mni_points.py checks it against ANTs on a real
    head's warps, inside the field and out (within 1e-4 mm: the fields are float32)."""
    p = np.asarray(points, float)
    q = p.reshape(-1, 3) * _FLIP
    for path, inv in zip(transforms, invert):
        if Path(path).suffix == ".mat":
            A, t, c = _read_itk_affine(Path(path))
            q = (q - t - c) @ np.linalg.inv(A).T + c if inv else (q - c) @ A.T + t + c
        else:
            if inv:
                raise ValueError(f"{path}: a displacement field is not inverted here; give its inverse field")
            q = q + _displacement(q, *_by_stat(_field_at, Path(path)))
    return (q * _FLIP).reshape(p.shape)


def _read_itk_affine(mat_file: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """ITK's MatrixOffsetTransform file (MATLAB v4, as ANTs writes it): the 3x3 matrix A, the
    translation t and the centre c of y = A (x - c) + t + c, LPS mm."""
    return _by_stat(_affine_at, Path(mat_file))


def _by_stat(read, path: Path):
    """`read(path, mtime, size)`, kept per file while it is unchanged: a subject's points are
    mapped call after call (a named target, a click's MNI readout) through the same files."""
    st = path.stat()
    return read(str(path), st.st_mtime_ns, st.st_size)


def _frozen(*arrays: np.ndarray) -> tuple[np.ndarray, ...]:
    for a in arrays:
        a.flags.writeable = False  # shared by every call on this file
    return arrays


@functools.lru_cache(maxsize=4)
def _affine_at(path: str, mtime_ns: int, size: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    from scipy.io import loadmat

    m = loadmat(path)
    key = next((k for k in m if k.startswith("AffineTransform_")), None)
    if key is None or "fixed" not in m:
        raise ValueError(f"{path}: not an ITK affine transform file (no AffineTransform_* and fixed): rebuild the subject")
    par = np.asarray(m[key], float).ravel()
    return _frozen(par[:9].reshape(3, 3), par[9:12], np.asarray(m["fixed"], float).ravel())


@functools.lru_cache(maxsize=4)
def _field_at(path: str, mtime_ns: int, size: int) -> tuple[np.ndarray, np.ndarray]:
    import nibabel as nib

    im = nib.load(path)
    d = np.asarray(im.dataobj, np.float64)
    if d.ndim != 5 or d.shape[3:] != (1, 3):
        raise ValueError(f"{path}: not a 3-D displacement field (shape {d.shape}): rebuild the subject")
    return _frozen(d.reshape(d.shape[:3] + (3,)), np.asarray(im.affine, float))


def _displacement(q_lps: np.ndarray, field: np.ndarray, voxel_to_ras: np.ndarray) -> np.ndarray:
    """ITK's DisplacementFieldTransform: the field's vectors (LPS) linearly interpolated at the
    points, border voxels repeated within half a voxel of the grid's edge, and no displacement
    outside that."""
    ijk = (q_lps * _FLIP - voxel_to_ras[:3, 3]) @ np.linalg.inv(voxel_to_ras[:3, :3]).T
    n = np.array(field.shape[:3])
    inside = np.all((ijk >= -0.5) & (ijk < n - 0.5), axis=1)
    f = np.floor(ijk)
    w = ijk - f
    f = f.astype(np.int64)
    out = np.zeros_like(q_lps)
    for corner in np.ndindex(2, 2, 2):
        idx = np.clip(f + corner, 0, n - 1)
        wt = np.prod(np.where(np.array(corner, bool), w, 1.0 - w), axis=1)
        out += wt[:, None] * field[idx[:, 0], idx[:, 1], idx[:, 2]]
    out[~inside] = 0.0
    return out


def mni_from_image_affine(mat_file: Path) -> np.ndarray:
    """ITK's MatrixOffsetTransform y = A (x - c) + t + c (LPS) as a 4x4 RAS matrix."""
    A, t, c = _read_itk_affine(mat_file)
    M = np.eye(4)
    M[:3, :3] = A
    M[:3, 3] = t + c - A @ c
    return LPS @ M @ LPS


def _itk_affine(mni_from_image: np.ndarray):
    """The ITK transform (LPS; fixed = subject points -> moving = template points) of a RAS 4x4."""
    import ants

    M = LPS @ np.asarray(mni_from_image, float) @ LPS
    return ants.create_ants_transform(transform_type="AffineTransform", dimension=3, matrix=M[:3, :3],
                                      translation=M[:3, 3], center=np.zeros(3))


def _to_ants(volume, spacing_mm: float):
    """An ANTs image of the Volume resampled to an isotropic grid, intensities scaled to 0..1."""
    import ants

    R = volume.image_from_voxel
    lps = LPS @ R
    zooms = np.linalg.norm(lps[:3, :3], axis=0)
    direction = lps[:3, :3] / zooms
    data = volume.data.astype(np.float32)
    hi = float(np.percentile(data, 99.5)) or 1.0
    img = ants.from_numpy(np.clip(data / hi, 0, 1.5), origin=tuple(lps[:3, 3]), spacing=tuple(zooms), direction=direction)
    return ants.resample_image(img, (spacing_mm,) * 3, use_voxels=False, interp_type=0)


def register_template(subject_volume, template_volume, folder: Path, options: RegistrationOptions | None = None,
                      initial_mni_from_image: np.ndarray | None = None, template_brain=None) -> MniWarp:
    """Register the template (Colin 27, MNI) to the subject; write the transforms to `folder`.

    `initial_mni_from_image` (4x4, RAS mm) starts the affine instead of ANTs' centre-of-mass
    match. With `template_brain` (a closed mesh in template mm, e.g. its inner skull) the affine
    is first fitted inside that region (and where the start puts it on the subject), grown by
    `options.brain_margin_mm`, from the start and from it pitched by `options.pitch_offsets_deg`,
    and the fit whose template brain region matches best (Mattes MI) is kept: a whole-head metric
    is swayed by neck, face and field of view, and from a start 10 deg off in pitch it stays there.
    """
    import os

    import ants

    o = options or RegistrationOptions()
    os.environ["ITK_GLOBAL_DEFAULT_NUMBER_OF_THREADS"] = str(o.threads)
    # Mattes samples voxels at random: seeded, the same input gives the same subject
    with ants_seed(1):
        return _register(ants, subject_volume, template_volume, folder, o, initial_mni_from_image, template_brain)


@contextlib.contextmanager
def ants_seed(seed: int):
    """ANTs registrations inside the block seeded with `seed`. ANTsPy 0.6 reads the seed only
    from `ants.config._random_seed` (a `random_seed=` keyword is swallowed by its **kwargs), and
    its public `set_ants_deterministic` also forces one thread and seeds numpy's global generator."""
    import ants

    saved = ants.config._random_seed
    ants.config._random_seed = seed
    try:
        yield
    finally:
        ants.config._random_seed = saved


def _register(ants, subject_volume, template_volume, folder: Path, o: RegistrationOptions,
              initial_mni_from_image: np.ndarray | None, template_brain) -> MniWarp:
    fixed = _to_ants(subject_volume, o.spacing_mm)
    moving = _to_ants(template_volume, o.spacing_mm)
    folder.mkdir(parents=True, exist_ok=True)
    initial = None
    if initial_mni_from_image is not None:
        initial = str(folder / "initial_affine.mat")
        ants.write_transform(_itk_affine(initial_mni_from_image), initial)
        if template_brain is not None:
            best = _brain_affine(fixed, moving, initial_mni_from_image, template_brain, o, folder)
            shutil.move(best, initial)
    reg = ants.registration(
        fixed=fixed,
        moving=moving,
        type_of_transform="SyN",
        initial_transform=initial,
        aff_metric="mattes",
        syn_metric="mattes",
        aff_iterations=o.aff_iterations,
        aff_shrink_factors=o.aff_shrink_factors,
        aff_smoothing_sigmas=o.aff_smoothing_sigmas,
        reg_iterations=o.syn_iterations,
        verbose=False,
    )
    if initial:
        Path(initial).unlink()  # ANTs collapsed it into the affine it wrote
    warp_src, aff_src = reg["fwdtransforms"]
    inv_src = reg["invtransforms"][1]
    shutil.move(aff_src, folder / AFFINE_FILE)
    shutil.move(warp_src, folder / WARP_FILE)
    shutil.move(inv_src, folder / INVERSE_WARP_FILE)
    return MniWarp(folder=folder)


def _brain_affine(fixed, moving, start: np.ndarray, template_brain, o: RegistrationOptions, folder: Path) -> str:
    """The affine fitted inside the brain region from each pitched start; the best one's file."""
    import ants

    from stimnav.registration.frames import make_pose, rx

    centre = np.asarray(template_brain.centroid, float)
    about = np.eye(4)
    about[:3, 3] = centre
    template_mask = _region(moving, template_brain, o.brain_margin_mm)
    fits = []
    for k, deg in enumerate(o.pitch_offsets_deg):
        mni_from_image = about @ make_pose(rx(np.radians(deg))) @ np.linalg.inv(about) @ start
        on_subject = template_brain.copy()
        on_subject.apply_transform(np.linalg.inv(mni_from_image))
        f = str(folder / f"start_{k}.mat")
        ants.write_transform(_itk_affine(mni_from_image), f)
        reg = ants.registration(
            fixed=fixed,
            moving=moving,
            type_of_transform="Affine",
            initial_transform=f,
            mask=_region(fixed, on_subject, o.brain_margin_mm),
            moving_mask=template_mask,
            mask_all_stages=True,
            aff_metric="mattes",
            aff_iterations=o.aff_iterations,
            aff_shrink_factors=o.aff_shrink_factors,
            aff_smoothing_sigmas=o.aff_smoothing_sigmas,
            verbose=False,
        )
        Path(f).unlink()
        # scored in the template's frame, inside its own brain region: the same voxels for every start
        mi = float(ants.image_similarity(moving, reg["warpedfixout"], metric_type="MattesMutualInformation",
                                         fixed_mask=template_mask))
        fits.append((mi, reg["fwdtransforms"][0]))
    return min(fits)[1]  # ITK's MI is negated: lower matches better


def _region(image, mesh, margin_mm: float):
    """An ANTs mask on `image`'s grid: the voxels inside `mesh` (RAS mm), grown by `margin_mm`."""
    from scipy import ndimage

    from stimnav.planning.subject.brain import mesh_mask

    grid = np.eye(4)
    grid[:3, :3] = np.asarray(image.direction) * np.asarray(image.spacing)
    grid[:3, 3] = image.origin
    inside = mesh_mask(mesh, image.shape, LPS @ grid)
    steps = int(round(margin_mm / float(np.mean(image.spacing))))
    if steps:
        inside = ndimage.binary_dilation(inside, iterations=steps)
    return image.new_image_like(inside.astype(np.float32))
