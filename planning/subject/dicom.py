"""DICOM series -> one de-identified 3-D NIfTI, through the dcm2niix wheel.

dcm2niix does the hard parts (slice order, oblique acquisitions, LPS -> RAS, mosaics); this
module finds the series, lets the caller choose one, and keeps only the volume: the NIfTI is
rewritten from its voxels and affine, so no header text (names, dates, IDs, times) survives,
and no JSON sidecar is ever written. Messages name a series only by number, description and
slice count.
"""

from __future__ import annotations

import shutil
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from stimnav.planning.files.bounded_zip import extract_flat
from stimnav.planning.subject.build_folder import die_with_parent
from stimnav.planning.subject.model import SubjectError


@dataclass(frozen=True)
class SeriesInfo:
    number: int | None
    description: str
    slices: int
    uid: str  # internal only: never shown, never written

    def label(self) -> str:
        num = "?" if self.number is None else str(self.number)
        desc = self.description or "no description"
        return f"series {num} ({desc}, {self.slices} slices)"


def is_dicom_input(path: Path) -> bool:
    return path.is_dir() or path.suffix.lower() == ".zip"


def unpacked(path: str | Path, workdir: Path) -> Path:
    """The folder to read DICOM from: `path` itself, or a zip extracted into `workdir`."""
    path = Path(path)
    if not path.exists():
        raise SubjectError(f"input not found: {path} (give a NIfTI, .mgz, DICOM folder or .zip of one)")
    if path.is_dir():
        return path
    if path.suffix.lower() != ".zip":
        raise SubjectError(f"{path.name} is not a DICOM folder or .zip")
    dest = workdir / "unzipped"
    extract_flat(path, dest, path.name)
    return dest


def _dicom_files(folder: Path) -> list[Path]:
    return [p for p in sorted(folder.rglob("*")) if p.is_file() and not p.name.startswith(".")]


def list_series(path: str | Path) -> list[SeriesInfo]:
    """The image series in a DICOM folder (or .zip of one), by series number. Reads headers only."""
    with tempfile.TemporaryDirectory(prefix="stimnav-dicom-") as tmp:
        return _list_series(unpacked(path, Path(tmp)))


def _list_series(folder: Path) -> list[SeriesInfo]:
    import pydicom
    from pydicom.errors import InvalidDicomError

    tags = ["SeriesInstanceUID", "SeriesNumber", "SeriesDescription", "Rows", "Columns", "NumberOfFrames"]
    groups: dict[str, dict] = {}
    for f in _dicom_files(folder):
        try:
            ds = pydicom.dcmread(str(f), stop_before_pixels=True, specific_tags=tags)
        except (InvalidDicomError, OSError, ValueError, EOFError, KeyError, TypeError, AttributeError):
            continue
        uid = str(getattr(ds, "SeriesInstanceUID", "") or "")
        if not uid or not getattr(ds, "Rows", None):
            continue  # not an image (structured reports, DICOMDIR, presentation states)
        g = groups.setdefault(uid, {"number": None, "description": "", "slices": 0})
        try:
            g["number"] = int(ds.SeriesNumber) if getattr(ds, "SeriesNumber", None) not in (None, "") else None
        except (TypeError, ValueError):
            pass
        g["description"] = str(getattr(ds, "SeriesDescription", "") or "").strip()
        frames = getattr(ds, "NumberOfFrames", None)
        try:
            g["slices"] += int(frames) if frames not in (None, "") else 1
        except (TypeError, ValueError):
            g["slices"] += 1
    out = [SeriesInfo(g["number"], g["description"], g["slices"], uid) for uid, g in groups.items()]
    return sorted(out, key=lambda s: (s.number is None, s.number or 0, s.description))


def convert_dicom(path: str | Path, workdir: Path, series: int | None = None) -> tuple[Path, SeriesInfo]:
    """Convert one image series to `workdir/dicom_t1.nii.gz` (de-identified). Raises SubjectError
    when the folder has no image series, several and none chosen, or the series is not 3-D."""
    path = Path(path)
    folder = unpacked(path, workdir)
    found = _list_series(folder)
    if not found:
        raise SubjectError(f"{path.name} holds no DICOM image series (give the folder of a T1 series, or a NIfTI)")
    if series is None:
        if len(found) > 1:
            listing = "; ".join(s.label() for s in found)
            raise SubjectError(f"{path.name} holds {len(found)} series: {listing}; choose one with --series N")
        chosen = found[0]
    else:
        matches = [s for s in found if s.number == series]
        if not matches:
            listing = "; ".join(s.label() for s in found)
            raise SubjectError(f"{path.name} has no series {series}: {listing}; choose one with --series N")
        chosen = matches[0]
    if chosen.slices < 8:
        raise SubjectError(f"{chosen.label()} is 2-D ({chosen.slices} slice(s)); a 3-D whole-head T1 series is needed")
    # Copy the chosen series alone so dcm2niix converts exactly it.
    src = workdir / "series"
    src.mkdir(parents=True)
    _copy_series(folder, chosen.uid, src)
    out = workdir / "converted"
    out.mkdir()
    exe = shutil.which("dcm2niix") or _wheel_binary()
    # -b n: no sidecar (it would carry header fields); -ba y belt and braces; -f fixed name
    # (no %n/%i patient fields); -z n: nibabel compresses our clean rewrite.
    cmd = [exe, "-b", "n", "-ba", "y", "-z", "n", "-f", "vol", "-o", str(out), str(src)]
    try:
        # It dies with the build: a killed build leaves no converter writing into its folder.
        run = subprocess.run(cmd, capture_output=True, text=True, timeout=300, preexec_fn=die_with_parent)
    except (OSError, subprocess.TimeoutExpired) as e:
        raise SubjectError(f"dcm2niix could not run ({type(e).__name__}); reinstall it with pip install dcm2niix") from None
    niis = sorted(out.glob("*.nii"))
    if run.returncode != 0 or not niis:
        raise SubjectError(f"dcm2niix could not convert {chosen.label()}; export the series as NIfTI and give that file")
    if len(niis) > 1:
        raise SubjectError(
            f"{chosen.label()} converts to {len(niis)} volumes (echoes or repeats); give one volume as NIfTI"
        )
    return deidentified(niis[0], workdir / "dicom_t1.nii.gz", chosen), chosen


def deidentified(src: Path, dest: Path, chosen: SeriesInfo) -> Path:
    """Rewrite a NIfTI with its voxels and affine only (header text fields empty)."""
    import nibabel as nib

    img = nib.load(str(src))
    shape = img.shape
    if len(shape) == 4 and shape[3] == 1:
        shape = shape[:3]
    if len(shape) != 3:
        raise SubjectError(f"{chosen.label()} is {len(img.shape)}-D {tuple(img.shape)}; a 3-D whole-head T1 series is needed")
    if min(shape) < 8:
        raise SubjectError(f"{chosen.label()} is {tuple(shape)} voxels: 2-D, not a whole-head 3-D T1 series")
    data = np.asarray(img.dataobj).reshape(shape)
    clean = nib.Nifti1Image(data, img.affine)
    clean.set_qform(img.affine, code=1)
    clean.set_sform(img.affine, code=1)
    nib.save(clean, str(dest))
    return dest


def _copy_series(folder: Path, uid: str, dest: Path) -> None:
    import pydicom

    for i, f in enumerate(_dicom_files(folder)):
        try:
            ds = pydicom.dcmread(str(f), stop_before_pixels=True, specific_tags=["SeriesInstanceUID"])
        except Exception:  # noqa: BLE001 - anything unreadable is simply not part of the series
            continue
        if str(getattr(ds, "SeriesInstanceUID", "")) == uid:
            # Numbered names: the original file names may themselves carry identifiers.
            shutil.copyfile(f, dest / f"{i:06d}.dcm")


def _wheel_binary() -> str:
    import dcm2niix

    return str(Path(dcm2niix.__file__).parent / "dcm2niix")
