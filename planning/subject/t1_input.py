"""A user's T1 in any of the forms a lab has it -> one checked, de-identified Volume.

NIfTI (.nii/.nii.gz, any orientation, scaled integers), FreeSurfer .mgz, a DICOM folder or a
.zip of one. The volume kept in the subject folder is rewritten from voxels and affine only,
so header text (descriptions, DICOM remnants) never reaches the subject folder.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from stimnav.planning.subject.model import SubjectError
from stimnav.planning.subject.volume import Volume, VolumeError, load_volume


@dataclass
class T1Input:
    volume: Volume
    format: str  # "nifti" | "mgz" | "dicom" | "dicom-zip"
    orientation: str  # axis codes of the input voxel axes, e.g. "PSR"
    series: str | None = None  # "series N (description, K slices)" for DICOM


def input_format(path: Path) -> str:
    name = path.name.lower()
    if path.is_dir():
        return "dicom"
    if name.endswith(".zip"):
        return "dicom-zip"
    if name.endswith(".mgz") or name.endswith(".mgh"):
        return "mgz"
    if name.endswith(".nii") or name.endswith(".nii.gz"):
        return "nifti"
    raise SubjectError(
        f"{path.name}: unknown input type; give a T1 as .nii/.nii.gz, FreeSurfer .mgz, a DICOM folder or a .zip of one"
    )


def read_t1(path: str | Path, workdir: Path, series: int | None = None) -> T1Input:
    """Read and check the input; temporary files go in `workdir` (the caller removes it)."""
    import nibabel as nib

    path = Path(path)
    if not path.exists():
        raise SubjectError(f"input not found: {path} (give a NIfTI, .mgz, DICOM folder or .zip of one)")
    fmt = input_format(path)
    label = None
    if fmt in ("dicom", "dicom-zip"):
        from stimnav.planning.subject.dicom import convert_dicom

        nii, chosen = convert_dicom(path, workdir, series=series)
        label = chosen.label()
    elif series is not None:
        raise SubjectError("--series chooses a DICOM series; this input is not DICOM (drop --series)")
    elif fmt == "mgz":
        try:
            img = nib.load(str(path))
            data = np.asarray(img.dataobj)
        except Exception as e:  # nibabel raises many types for a broken file
            raise SubjectError(f"{path.name} is not a readable FreeSurfer .mgz ({type(e).__name__}); check the file") from None
        nii = workdir / "mgz_t1.nii.gz"
        nib.save(nib.Nifti1Image(data, img.affine), str(nii))
    else:
        nii = path
    try:
        volume = load_volume(nii)
    except VolumeError as e:
        raise SubjectError(f"{path.name}: {e}" if path.name not in str(e) else str(e)) from None
    codes = "".join(nib.aff2axcodes(volume.image_from_voxel))
    return T1Input(volume=volume, format=fmt, orientation=codes, series=label)


def write_clean_volume(volume: Volume, dest: Path) -> None:
    """The T1 from voxels and affine only: integers stay integers (smaller file)."""
    import nibabel as nib

    data = volume.data
    rounded = np.rint(data)
    if np.allclose(rounded, data, atol=1e-3) and data.min() >= -32768 and data.max() <= 32767:
        data = rounded.astype(np.int16)
    img = nib.Nifti1Image(data, volume.image_from_voxel)
    img.set_qform(volume.image_from_voxel, code=1)
    img.set_sform(volume.image_from_voxel, code=1)
    nib.save(img, str(dest))
