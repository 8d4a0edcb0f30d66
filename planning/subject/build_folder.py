"""One private folder per subject build, and the sweep of those a killed build left behind.

Everything a build writes before the subject folder (the upload or its unpacked DICOM, the
chosen series' copies, dcm2niix's output, ANTs' temporary warps and tissue maps) goes inside
one folder `$TMPDIR/stimnav-build-*`, created 0700; while the build runs the process umask is
077 (files 0600) and Python's temporary directory points inside it, which is where ANTsPy's
`mktemp()` files (`antsr*prob*.nii.gz`, `tmp*GenericAffine.mat`) land. The folder is removed
when the build ends or fails. A build killed outright (kill -9, power loss) cannot clean up:
its folder names its owner (pid and process start time), and the next `stimnav serve` or
`stimnav subject build` removes every such folder whose owner is gone.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
import time
from pathlib import Path

PREFIX = "stimnav-build-"
OWNER_FILE = "owner"
ORPHAN_GRACE_S = 60.0  # a folder with no owner file yet may be a build starting this instant


def _start_time(pid: int) -> str | None:
    """The process's start time in clock ticks since boot (/proc/PID/stat field 22): with the
    pid, it names one process even after the pid is reused."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    return stat.rsplit(")", 1)[1].split()[19]


def owner_alive(text: str) -> bool:
    try:
        pid_s, start = text.split()
        pid = int(pid_s)
    except ValueError:
        return False
    if not Path("/proc").is_dir():  # not Linux: trust the pid alone
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return False
        except PermissionError:
            return True
        return True
    return _start_time(pid) == start


def new_build_folder(root: str | Path | None = None, pid: int | None = None) -> Path:
    """A fresh private folder for one build (0700), owned by process `pid` (default: this one)."""
    folder = Path(tempfile.mkdtemp(prefix=PREFIX, dir=None if root is None else str(root)))
    os.chmod(folder, 0o700)
    pid = os.getpid() if pid is None else pid
    (folder / OWNER_FILE).write_text(f"{pid} {_start_time(pid) or 0}\n")
    return folder


def sweep_dead_builds(root: str | Path | None = None) -> int:
    """Remove the build folders under `root` (default: the temporary directory) whose owner
    process is gone; returns how many were removed. Folders of other users are left alone."""
    root = Path(root or tempfile.gettempdir())
    removed = 0
    try:
        entries = list(root.iterdir())
    except OSError:
        return 0
    for d in entries:
        if not d.name.startswith(PREFIX):
            continue
        try:
            st = d.lstat()
            if not d.is_dir() or d.is_symlink() or st.st_uid != os.getuid():
                continue
            owner = (d / OWNER_FILE).read_text() if (d / OWNER_FILE).is_file() else None
        except OSError:
            continue
        dead = owner_alive(owner) is False if owner is not None else time.time() - st.st_mtime > ORPHAN_GRACE_S
        if dead:
            shutil.rmtree(d, ignore_errors=True)
            removed += not d.exists()
    return removed


@contextlib.contextmanager
def private_temp(folder: Path):
    """While the block runs: files created 0600 (umask 077) and Python's temporary directory
    (tempfile, $TMPDIR for the converters it starts) inside `folder`. The umask is the
    process's: a build runs in its own process (the server's child, or the CLI)."""
    tmp = folder / "tmp"
    tmp.mkdir(mode=0o700, exist_ok=True)
    old_umask = os.umask(0o077)
    old_tempdir, old_env = tempfile.tempdir, os.environ.get("TMPDIR")
    tempfile.tempdir = str(tmp)
    os.environ["TMPDIR"] = str(tmp)
    try:
        yield tmp
    finally:
        os.umask(old_umask)
        tempfile.tempdir = old_tempdir
        if old_env is None:
            os.environ.pop("TMPDIR", None)
        else:
            os.environ["TMPDIR"] = old_env


def die_with_parent(parent_pid: int | None = None) -> None:
    """Linux: this process gets SIGKILL when its parent dies (prctl PR_SET_PDEATHSIG), so a
    build never outlives the server that started it; if the parent is already gone (it died
    before the call), exit now. Elsewhere only that last check."""
    import ctypes
    import signal

    try:
        libc = ctypes.CDLL(None, use_errno=True)
        PR_SET_PDEATHSIG = 1
        libc.prctl(PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
    except (OSError, AttributeError):
        pass
    if parent_pid is not None and os.getppid() != parent_pid:
        os._exit(1)
