"""A DICOM folder on the server's computer, typed into the browser: checked before anything is
written, then copied flat under neutral names into the build's work folder, so the build sees
exactly what an uploaded .zip gives it.

Participant data: folder and file names of scans often carry the participant's name or date,
so no message here names the path (they say "that folder"); the copy keeps no original name,
and the user's folder is only ever read, never changed or deleted.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from stimnav.app.uploads import UploadError
from stimnav.planning.subject.dicom import list_series

MAX_FOLDER_FILES = 50_000  # a whole archive (or "/") typed by mistake is refused, not walked on
MIN_SLICES_3D = 8  # as planning.subject.dicom: fewer slices is a 2-D series


@dataclass(frozen=True)
class FolderInput:
    path: Path
    files: tuple[Path, ...]
    size_bytes: int
    series: tuple[str, ...]  # labels (number, description, slices) of its image series


def _files(folder: Path, limit_bytes: float) -> tuple[list[Path], int]:
    """Regular, non-hidden files under `folder` (as planning.subject.dicom reads them), stopping as soon
    as the count or the size is over the limits."""
    files, total = [], 0
    for root, dirs, names in os.walk(folder, onerror=_raise):
        dirs[:] = sorted(d for d in dirs if not d.startswith("."))
        for n in sorted(names):
            p = Path(root) / n
            if n.startswith(".") or not p.is_file():
                continue
            files.append(p)
            total += p.stat().st_size
            if len(files) > MAX_FOLDER_FILES:
                raise UploadError(f"that folder holds over {MAX_FOLDER_FILES} files; give the folder of one DICOM series")
            if total > limit_bytes:
                raise UploadError(f"that folder holds over {limit_bytes / 1e6:.0f} MB, the limit; give the folder of one DICOM series")
    return files, total


def _raise(e: OSError) -> None:
    raise e


def check_dicom_folder(text: str, limit_bytes: float) -> FolderInput:
    """The folder typed by the operator, if it holds at least one 3-D DICOM image series;
    otherwise an UploadError of one line saying what to give instead."""
    raw = (text or "").strip().strip("'\"")
    if not raw:
        raise UploadError("type the full path of a DICOM series folder in 'DICOM folder on this computer'")
    path = Path(os.path.expanduser(raw))
    if not path.is_absolute():
        raise UploadError("type the full path of the DICOM folder (starting with / or ~), not a relative one")
    if not path.exists():
        raise UploadError("there is no file or folder at that path; check it and type the full path of the DICOM series folder")
    if not path.is_dir():
        raise UploadError("that path is a file, not a folder; give the folder of the DICOM series (or upload the file: .zip, .nii, .mgz)")
    if not os.access(path, os.R_OK | os.X_OK):
        raise UploadError("that folder cannot be read (no permission); give a folder the user running stimnav can read")
    try:
        files, total = _files(path, limit_bytes)
    except PermissionError:
        raise UploadError("part of that folder cannot be read (no permission); give a folder the user running stimnav can read") from None
    except OSError as e:
        raise UploadError(f"that folder cannot be read ({type(e).__name__}); check the disk and the path") from None
    if not files:
        raise UploadError("that folder holds no files; give the folder holding the DICOM series")
    series = list_series(path)
    if not series:
        raise UploadError("that folder holds no DICOM image series; give the folder of a T1 series (or upload a NIfTI)")
    if all(s.slices < MIN_SLICES_3D for s in series):
        labels = "; ".join(s.label() for s in series)
        raise UploadError(f"that folder holds only 2-D DICOM series ({labels}); give the folder of a 3-D whole-head T1 series")
    return FolderInput(path, tuple(files), total, tuple(s.label() for s in series))


def copy_flat(files: tuple[Path, ...], dest: Path, progress=None, limit_bytes: float = float("inf")) -> int:
    """Copy `files` into `dest` as 000000.dcm, 000001.dcm, ... (no original name is kept, each
    0600); `progress(k, n)` now and then. Raises UploadError (one line) if a file cannot be
    read, or when the bytes copied pass `limit_bytes` (files may have grown since the check):
    the copy stops there."""
    dest.mkdir(parents=True, exist_ok=True)
    n = len(files)
    left = limit_bytes
    for k, f in enumerate(files):
        try:
            with open(f, "rb") as src, os.fdopen(os.open(dest / f"{k:06d}.dcm", os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600), "wb") as dst:
                while chunk := src.read(1 << 20):
                    left -= len(chunk)
                    if left < 0:
                        raise UploadError(f"that folder holds over {limit_bytes / 1e6:.0f} MB, the limit; give the folder of one DICOM series")
                    dst.write(chunk)
        except OSError as e:
            raise UploadError(f"a file in that folder cannot be read ({type(e).__name__}); check the folder and build again") from None
        if progress is not None and (k % 20 == 0 or k == n - 1):
            progress(k + 1, n)
    return n
