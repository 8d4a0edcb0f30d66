"""Files the operator uploads from the browser: checked before anything is kept, stored only
inside the session folder, under a sanitised name."""

from __future__ import annotations

import gzip
import io
import os
import re
import struct
from pathlib import Path

MAX_NIFTI_MB = 400.0
MAX_PLAN_MB = 5.0


class UploadError(ValueError):
    """An uploaded file cannot be used; the message says why and what to send instead."""


def safe_name(name: str) -> str:
    """The file's base name with anything but letters, digits, dot, dash, underscore
    replaced: no path separators, no '..', never a hidden file."""
    base = os.path.basename(name.replace("\\", "/")) or "upload"
    base = re.sub(r"[^A-Za-z0-9._-]", "_", base).lstrip(".")
    return base[:120] or "upload"


def check_size(name: str, content: bytes, limit_mb: float) -> None:
    mb = len(content) / 1e6
    if mb > limit_mb:
        raise UploadError(f"{name} is {mb:.1f} MB, over the {limit_mb:g} MB limit for this upload; send a smaller file")
    if len(content) == 0:
        raise UploadError(f"{name} is empty; choose the file again")


def check_nifti(name: str, content: bytes) -> None:
    """Extension and header magic of a NIfTI-1/2 file (plain or gzipped)."""
    lower = name.lower()
    if not (lower.endswith(".nii") or lower.endswith(".nii.gz")):
        raise UploadError(f"{name} is not a NIfTI file (.nii or .nii.gz); convert DICOM with dcm2niix first")
    head = content[:600]
    if lower.endswith(".gz"):
        if content[:2] != b"\x1f\x8b":
            raise UploadError(f"{name} ends in .gz but is not gzip-compressed; send the original .nii.gz")
        try:
            with gzip.GzipFile(fileobj=io.BytesIO(content)) as g:
                head = g.read(600)
        except (OSError, EOFError) as e:
            raise UploadError(f"{name}: the gzip data is damaged ({e}); send the file again") from None
    if len(head) < 348:
        raise UploadError(f"{name} is too short to be a NIfTI image; send the whole file")
    for fmt in ("<i", ">i"):
        (size,) = struct.unpack(fmt, head[:4])
        if size == 348 and head[344:347] in (b"n+1", b"ni1"):
            return
        if size == 540 and head[4:7] in (b"n+2", b"ni2"):
            return
    raise UploadError(f"{name} does not have a NIfTI header; send a .nii or .nii.gz T1 image")


def store(session_folder: Path, sub: str, name: str, content: bytes) -> Path:
    """Write the upload atomically to <session>/<sub>/<safe name> and return its path."""
    folder = (Path(session_folder) / sub).resolve()
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / safe_name(name)
    if path.parent != folder:  # cannot happen after safe_name; kept as the guarantee
        raise UploadError(f"refusing to write {name} outside the session folder")
    tmp = folder / f".{path.name}.part"
    tmp.write_bytes(content)
    os.replace(tmp, path)
    return path

