"""Files written whole or not at all: the content goes to a hidden temporary file beside the
target, is flushed to disk, then renamed over it (os.replace is atomic on one file system), so
a kill or a full disk leaves the old file or none, never a shorter one that parses."""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path


@contextlib.contextmanager
def atomic_open(path: str | Path, mode: str = "w", **kw):
    """`open(path, mode)` whose file appears at `path` only when the block ends without error."""
    path = Path(path)
    if "w" not in mode:
        raise ValueError("atomic_open writes a whole file: use mode 'w' or 'wb'")
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".part", dir=path.parent if str(path.parent) else ".")
    try:
        with os.fdopen(fd, mode, **kw) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644 & ~_umask())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def write_bytes(path: str | Path, data: bytes) -> Path:
    with atomic_open(path, "wb") as f:
        f.write(data)
    return Path(path)


def write_text(path: str | Path, text: str, encoding: str = "utf-8") -> Path:
    with atomic_open(path, "w", encoding=encoding) as f:
        f.write(text)
    return Path(path)


def _umask() -> int:
    m = os.umask(0)
    os.umask(m)
    return m
