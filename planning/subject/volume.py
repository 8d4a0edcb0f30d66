"""Loading and checking an MRI volume (NIfTI) in world (RAS) millimetres."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np


class VolumeError(ValueError):
    """The volume file cannot be used; the message says why and what to do."""


@dataclass
class Volume:
    """A 3-D scalar image. `image_from_voxel` maps voxel indices (i, j, k) to RAS mm."""

    data: np.ndarray  # float32, shape (I, J, K)
    image_from_voxel: np.ndarray  # 4x4
    path: Path | None = None

    @property
    def shape(self) -> tuple[int, int, int]:
        return tuple(int(s) for s in self.data.shape)  # type: ignore[return-value]

    @property
    def voxel_size_mm(self) -> np.ndarray:
        return np.linalg.norm(self.image_from_voxel[:3, :3], axis=0)

    @property
    def voxel_from_image(self) -> np.ndarray:
        return np.linalg.inv(self.image_from_voxel)

    def bounds_mm(self) -> np.ndarray:
        """(2, 3) min/max corner of the volume's voxel centres in image space."""
        corners = np.array(np.meshgrid(*[[0, s - 1] for s in self.shape], indexing="ij")).reshape(3, -1).T
        pts = corners @ self.image_from_voxel[:3, :3].T + self.image_from_voxel[:3, 3]
        return np.stack([pts.min(0), pts.max(0)])

    def sample(self, points_mm: np.ndarray, order: int = 1) -> np.ndarray:
        """Intensity at image-space points (trilinear by default, 0 outside)."""
        from scipy.ndimage import map_coordinates

        p = np.asarray(points_mm, float).reshape(-1, 3)
        ijk = p @ self.voxel_from_image[:3, :3].T + self.voxel_from_image[:3, 3]
        return map_coordinates(self.data, ijk.T, order=order, mode="constant", cval=0.0)


MAX_VOXELS = 160_000_000  # 0.5 mm over a 256 x 256 x 300 mm field of view is ~157 million


def load_volume(path: str | Path) -> Volume:
    """Read a 3-D NIfTI (.nii / .nii.gz). Raises VolumeError naming the problem."""
    import nibabel as nib

    path = Path(path)
    if not path.exists():
        raise VolumeError(f"MRI file not found: {path} (give the path to a .nii or .nii.gz file)")
    if path.is_dir():
        raise VolumeError(f"{path} is a folder, not an MRI file (give a .nii or .nii.gz file)")
    try:
        _check_raw_pixdim(path)
        with _quiet_nibabel():
            img = nib.load(str(path))
    except VolumeError:
        raise
    except Exception as e:  # nibabel raises many types for a file it cannot parse
        raise VolumeError(
            f"{path.name} is not a readable NIfTI image ({type(e).__name__}: {e}); "
            "give a .nii or .nii.gz file (convert DICOM with dcm2niix)"
        ) from None
    if not isinstance(img, (nib.Nifti1Image, nib.Nifti2Image)):
        raise VolumeError(f"{path.name} is a {type(img).__name__}, not NIfTI; convert it to .nii.gz first")
    shape = img.shape
    if len(shape) == 4 and shape[3] == 1:
        shape = shape[:3]
    if len(shape) != 3:
        raise VolumeError(
            f"{path.name} has {len(img.shape)} dimensions {tuple(img.shape)}; a 3-D T1 volume is needed "
            "(extract one volume, e.g. with fslroi)"
        )
    if min(shape) < 8:
        raise VolumeError(f"{path.name} is only {tuple(shape)} voxels; a whole-head 3-D volume is needed")
    affine = np.asarray(img.affine, float)
    check_affine(affine, path.name)
    n_voxels = int(np.prod([int(x) for x in shape]))
    if n_voxels > MAX_VOXELS:  # checked on the header, before a byte of data is allocated
        raise VolumeError(
            f"{path.name}: its header says {'x'.join(str(int(x)) for x in shape)} voxels ({n_voxels / 1e6:.0f} million), over "
            f"the {MAX_VOXELS / 1e6:.0f} million a whole-head T1 needs at 0.5 mm; the header is damaged or this is not a T1"
        )
    try:
        data = np.asarray(img.dataobj, dtype=np.float32).reshape(shape)
    except MemoryError:
        raise VolumeError(f"{path.name}: not enough memory for its {n_voxels / 1e6:.0f} million voxels; free memory or resample the image") from None
    except Exception as e:
        why = f"{type(e).__name__}: {e}" if str(e) else type(e).__name__
        raise VolumeError(f"{path.name}: the image data cannot be read ({why}); the file is truncated or its header is damaged") from None
    data = finite_head(data, path.name)
    return Volume(data=data, image_from_voxel=affine, path=path.resolve())


def finite_head(data: np.ndarray, name: str) -> np.ndarray:
    """The voxels with every NaN/inf refused inside the head, and set to 0 outside it.

    A scanner's T1 has none; processing tools write NaN for "no data" in a masked background
    (SPM, some defacing tools), which is air and is taken as 0. A NaN inside the head (any in
    the box around the voxels brighter than a tenth of the 99th percentile) is
    a hole in the anatomy the skin, the registration and the brain would silently go round:
    refused, naming how many and the first voxel."""
    bad = ~np.isfinite(data)
    if not bad.any():
        return data
    n_bad = int(np.count_nonzero(bad))
    finite = data[~bad]
    if finite.size == 0:
        raise VolumeError(f"{name}: every voxel is NaN or inf; the image is unusable, export it again")
    hi = float(np.percentile(finite, 99.0))
    fg = np.zeros(data.shape, bool)
    fg[~bad] = finite > 0.1 * hi if hi > 0 else False
    if fg.any():
        idx = np.nonzero(fg)
        lo_ijk = [int(a.min()) for a in idx]
        hi_ijk = [int(a.max()) + 1 for a in idx]
        box = tuple(slice(a, b) for a, b in zip(lo_ijk, hi_ijk))
        inside = bad[box]
        if inside.any():
            first = tuple(int(a[0]) + o for a, o in zip(np.nonzero(inside), lo_ijk))
            raise VolumeError(
                f"{name}: {int(np.count_nonzero(inside))} voxels inside the head are NaN or inf (the first at voxel "
                f"{first}); a scanner's T1 has none: export it again from the scanner or the converter"
            )
    if n_bad > 0.5 * data.size and not fg.any():
        raise VolumeError(f"{name}: {n_bad} of {data.size} voxels are NaN or inf and no head is left; the image is unusable")
    return np.where(bad, np.float32(0.0), data)


def _check_raw_pixdim(path: Path) -> None:
    """nibabel silently turns a zero voxel size into 1 mm on load; a header that says 0 is
    broken and must be fixed, not guessed, so read the raw header first."""
    import nibabel as nib
    from nibabel.openers import ImageOpener

    with ImageOpener(str(path)) as f:
        head = f.read(352)
    if len(head) < 348:
        return  # too short to be NIfTI-1: nib.load will say so
    for klass in (nib.Nifti1Header, nib.Nifti2Header):
        try:
            hdr = klass.from_fileobj(__import__("io").BytesIO(head + b"\0" * 1024), check=False)
        except Exception:
            continue
        if hdr.sizeof_hdr != klass.sizeof_hdr:
            continue
        ndim = int(hdr["dim"][0])
        zooms = np.asarray(hdr["pixdim"][1 : 1 + min(3, max(ndim, 0))], float)
        if zooms.size and (not np.all(np.isfinite(zooms)) or np.any(zooms == 0)) and hdr["sform_code"] == 0:
            raise VolumeError(
                f"{path.name}: voxel size {zooms.tolist()} mm has a zero; fix the NIfTI header (pixdim/sform)"
            )
        return


class _quiet_nibabel:
    """nibabel logs header fixes to stderr; our errors say what matters in one line."""

    def __enter__(self):
        import logging

        self._log = logging.getLogger("nibabel.global")
        self._level = self._log.level
        self._log.setLevel(logging.CRITICAL)

    def __exit__(self, *exc):
        self._log.setLevel(self._level)


def check_affine(affine: np.ndarray, label: str = "volume") -> None:
    if affine.shape != (4, 4) or not np.all(np.isfinite(affine)):
        raise VolumeError(f"{label}: the affine is not a finite 4x4; fix the NIfTI header (qform/sform)")
    zooms = np.linalg.norm(affine[:3, :3], axis=0)
    if np.any(zooms < 1e-6):
        raise VolumeError(
            f"{label}: voxel size {np.round(zooms, 6).tolist()} mm has a zero; fix the NIfTI header (pixdim/sform)"
        )
    cond = np.linalg.cond(affine[:3, :3])
    if not np.isfinite(cond) or cond > 1e6:
        raise VolumeError(f"{label}: the affine is singular (condition number {cond:.3g}); fix the NIfTI header")
