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
    try:
        data = np.asarray(img.dataobj, dtype=np.float32).reshape(shape)
    except Exception as e:
        raise VolumeError(f"{path.name}: the image data cannot be read ({e}); the file may be truncated") from None
    if not np.all(np.isfinite(data)):
        bad = int(np.count_nonzero(~np.isfinite(data)))
        data = np.nan_to_num(data, nan=0.0, posinf=0.0, neginf=0.0)
        if bad > 0.5 * data.size:
            raise VolumeError(f"{path.name}: {bad} of {data.size} voxels are NaN or inf; the image is unusable")
    return Volume(data=data, image_from_voxel=affine, path=path.resolve())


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
