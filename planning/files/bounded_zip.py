"""Zip archives unpacked or read within bounds: member count, the sizes the archive declares,
and the bytes actually written (a member that lies about its size is stopped at the bound,
not after it). Every path that opens a user's zip goes through here: `subject build x.zip`,
a browser upload, a `.navinibs` session.

No path from the archive is used on disk: members are written under numbered names, so
nothing lands outside the destination and no identifying folder or file name is kept.
"""

from __future__ import annotations

import io
import os
import zipfile
from pathlib import Path

from stimnav.planning.files.bounded_read import refuse_size

MAX_MEMBERS = 20_000  # a T1 series is 150-400 files; a whole PACS export is not one series
MAX_UNPACKED_BYTES = 2 * 1024**3  # 2 GiB: a 0.5 mm whole head is ~1 GB of DICOM
CHUNK = 1 << 20
# DICOM compresses about 2.5 : 1 (the Siemens T1 series of the reference data: 2.4); zeros
# compress 1000 : 1. An archive may unpack to at most this many times its own size, plus a
# little for a tiny one: a 1 MB zip "holding" 1 GiB is refused before a byte is written.
MAX_RATIO = 20.0
RATIO_SLACK_BYTES = 8 * 1024 * 1024


class ZipError(ValueError):
    """An archive that is damaged, empty or over its bounds; one line saying what to do."""


def open_zip(source: str | Path | bytes, what: str) -> zipfile.ZipFile:
    try:
        return zipfile.ZipFile(io.BytesIO(source) if isinstance(source, (bytes, bytearray)) else source)
    except zipfile.BadZipFile:
        raise ZipError(f"{what} is a damaged or truncated zip (no readable central directory); zip the folder again") from None
    except (OSError, EOFError) as e:
        raise ZipError(f"{what} cannot be opened as a zip ({type(e).__name__}); zip the folder again") from None


def file_members(zf: zipfile.ZipFile, what: str, max_members: int = MAX_MEMBERS) -> list[zipfile.ZipInfo]:
    """The regular-file members, refused when there are none or too many."""
    infos = zf.infolist()
    if len(infos) > max_members:
        raise ZipError(f"{what} holds {len(infos)} members, over the {max_members} limit; zip the folder of one series")
    # Hidden files and macOS resource forks (__MACOSX/._x) are not the series.
    files = [i for i in infos if not i.is_dir() and not i.filename.rsplit("/", 1)[-1].startswith(".")
             and "__MACOSX" not in i.filename.split("/")]
    if not files:
        raise ZipError(f"{what} holds no files; zip the folder of DICOM files")
    return files


def extract_flat(source: str | Path | bytes, dest: Path, what: str, limit_bytes: int = MAX_UNPACKED_BYTES,
                 max_members: int = MAX_MEMBERS, suffix: str = ".dcm") -> int:
    """Unpack every regular member of the zip into `dest` as 000000.dcm, 000001.dcm, ...
    within the bounds; returns the number written. On refusal what was written stays in
    `dest` for the caller, who owns it, to remove (it is a temporary folder)."""
    archive_bytes = len(source) if isinstance(source, (bytes, bytearray)) else os.path.getsize(source)
    with open_zip(source, what) as zf:
        infos = file_members(zf, what, max_members)
        declared = sum(i.file_size for i in infos)
        if declared > limit_bytes:
            raise _too_big(what, declared, limit_bytes)
        by_ratio = int(MAX_RATIO * archive_bytes + RATIO_SLACK_BYTES)
        if declared > by_ratio:
            raise ZipError(
                f"{what} expands to {declared / 1e6:.0f} MB from {archive_bytes / 1e6:.1f} MB, over {MAX_RATIO:g} times its size "
                "(a DICOM series zips about 2.5 : 1); it is not a zipped DICOM series: zip the series folder itself"
            )
        limit_bytes = min(limit_bytes, by_ratio)
        dest.mkdir(parents=True, exist_ok=True)
        written = 0
        try:
            for k, info in enumerate(infos):
                # 0600: the members are a participant's scans, whatever the process umask.
                fd = os.open(dest / f"{k:06d}{suffix}", os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
                with zf.open(info) as src, os.fdopen(fd, "wb") as dst:
                    while True:
                        # Never more than the bound: read at most what is left under it, plus one byte to see it is over.
                        chunk = src.read(min(CHUNK, limit_bytes - written + 1))
                        if not chunk:
                            break
                        written += len(chunk)
                        if written > limit_bytes:  # a member larger than its header said
                            raise _too_big(what, written, limit_bytes, more=True)
                        dst.write(chunk)
        except (zipfile.BadZipFile, EOFError, zipfile.LargeZipFile) as e:
            raise ZipError(f"{what} is a corrupt zip (a member fails to unpack: {type(e).__name__}); zip the folder again") from None
        except (RuntimeError, NotImplementedError):  # zipfile's words for a password and for deflate64, bzip2 variants...
            raise ZipError(f"{what} is encrypted or compressed in a way stimnav cannot unpack; zip the folder again "
                           "without a password, with ordinary (deflate) compression") from None
        except OSError as e:
            raise ZipError(f"{what} cannot be unpacked ({type(e).__name__}: {e.strerror or e}); check the disk space and zip it again") from None
    return len(infos)


def _too_big(what: str, size_bytes: int, limit_bytes: int, more: bool = False) -> ZipError:
    over = "over " if more else ""
    return ZipError(f"{what} expands to {over}{size_bytes / 1e6:.0f} MB, over the {limit_bytes / 1e6:.0f} MB limit; zip the folder of one series")


def read_member(zf: zipfile.ZipFile, name: str, limit_bytes: int, what: str) -> bytes:
    """One member's bytes, at most `limit_bytes` whatever its header claims."""
    info = zf.getinfo(name)
    if info.file_size > limit_bytes:
        raise refuse_size(what, info.file_size, limit_bytes)
    try:
        with zf.open(info) as f:
            data = f.read(limit_bytes + 1)
    except (zipfile.BadZipFile, EOFError, OSError) as e:
        raise ZipError(f"{what} is a corrupt zip member ({type(e).__name__}); copy the file again") from None
    if len(data) > limit_bytes:
        raise refuse_size(what, len(data), limit_bytes)
    return data
