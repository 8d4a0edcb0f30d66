"""Files read whole, with a size bound: a navigator file, a plan, landmarks, a config.

A file read into memory at once is refused when it is larger than the bound, reading at most
`limit + 1` bytes (a file that grows while read, or a pipe, cannot push memory past the bound).
Messages name the file, its size and the bound, and what to do.
"""

from __future__ import annotations

import os
from pathlib import Path

# Navigator sessions, plans, landmark and target files are kilobytes to a few MB; a JSON or XML
# this large is a mistake or an attack, and parsing it costs several times its size in memory.
MAX_TEXT_FILE_BYTES = 16_000_000


class TooLargeError(ValueError):
    """A file or archive member over its size bound."""


def refuse_size(what: str, size_bytes: int, limit_bytes: int) -> TooLargeError:
    return TooLargeError(
        f"{what} is {size_bytes / 1e6:.1f} MB, over the {limit_bytes / 1e6:.0f} MB limit for this kind of file; "
        "give the right file (or split it)"
    )


def read_bytes(path: str | Path, limit_bytes: int = MAX_TEXT_FILE_BYTES, what: str | None = None) -> bytes:
    """The whole file, if it is at most `limit_bytes`; a one-line error naming it otherwise."""
    p = Path(path)
    what = what or p.name
    if p.is_dir():
        raise IsADirectoryError(f"{what} is a folder; give a file")
    try:
        size = os.stat(p).st_size
    except FileNotFoundError:
        raise FileNotFoundError(f"file not found: {p}") from None
    if size > limit_bytes:
        raise refuse_size(what, size, limit_bytes)
    with open(p, "rb") as f:
        data = f.read(limit_bytes + 1)
    if len(data) > limit_bytes:  # grew while being read
        raise refuse_size(what, len(data), limit_bytes)
    return data


def read_text(path: str | Path, limit_bytes: int = MAX_TEXT_FILE_BYTES, what: str | None = None,
              encoding: str = "utf-8", errors: str = "strict") -> str:
    p = Path(path)
    data = read_bytes(p, limit_bytes, what)
    try:
        return data.decode(encoding, errors)
    except UnicodeDecodeError as e:
        raise ValueError(f"{what or p.name} is not {encoding} text (byte {e.start}); give the file the program exported") from None
