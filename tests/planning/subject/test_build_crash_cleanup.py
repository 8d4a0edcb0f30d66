"""kill -9 during a DICOM build leaves no participant data once stimnav next starts.

A build killed outright cannot clean up: its private folder ($TMPDIR/stimnav-build-*, 0700)
holds the raw DICOM (names, birth dates, institution) until the next `stimnav subject build`
or `stimnav serve` sweeps it (planning.subject.build_folder). Here the real Siemens series is built
from the command line and from the server (the server-side path of a browser upload:
`app.subjects.start_build` with the .zip's bytes), killed with SIGKILL at several stages, and
then: the folder is still there with DICOM in it (so the test could fail), the build child
died with its server, the next command starts, and no DICOM file is left anywhere under
$TMPDIR, the session or the output folder.
"""

from __future__ import annotations

import os
import signal
import stat
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import pytest

from tests.conftest import REPO, reference

DICOM = ("real_heads", "trio_mprage_dicom")
pytestmark = pytest.mark.slow


def _env(tmp: Path) -> dict[str, str]:
    return dict(os.environ, PYTHONPATH=str(REPO), TMPDIR=str(tmp))


def is_dicom(p: Path) -> bool:
    try:
        with open(p, "rb") as f:
            return f.read(132)[128:132] == b"DICM"
    except OSError:
        return False


def dicom_files(*roots: Path) -> list[Path]:
    return [p for r in roots if r.exists() for p in r.rglob("*") if p.is_file() and is_dicom(p)]


def wait_for(cond, proc: subprocess.Popen, timeout: float = 120.0) -> None:
    """Poll the file system every 2 ms until `cond()` (the build's files are the only event
    a killed process can be timed on); fail if the build ended first."""
    t0 = time.monotonic()
    while not cond():
        if proc.poll() is not None:
            raise AssertionError(f"the build ended (exit {proc.returncode}) before the stage")
        if time.monotonic() - t0 > timeout:
            raise TimeoutError("the stage never came")
        time.sleep(0.002)


def children_of(pid: int) -> list[int]:
    out = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                fields = (d / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[1]) == pid:
                out.append(int(d.name))
    return out


def alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def build_dirs(tmp: Path) -> list[Path]:
    return sorted(tmp.glob("stimnav-build-*"))


def in_build(tmp: Path, pattern: str) -> bool:
    return any(True for d in build_dirs(tmp) for _ in d.glob(pattern))


STAGES = {
    "copying the series": "work/series/*.dcm",
    "dcm2niix converting": "work/converted",
    "de-identified volume written": "work/dicom_t1.nii.gz",
}


@pytest.mark.parametrize("stage", list(STAGES))
def test_cli_build_killed_leaves_no_dicom_after_the_next_build_starts(stage, tmp_path):
    tmp, out = tmp_path / "tmp", tmp_path / "out"
    tmp.mkdir()
    p = subprocess.Popen([sys.executable, "-m", "stimnav", "subject", "build", str(reference(*DICOM)), "--out", str(out), "--skin-only"],
                         cwd=REPO, env=_env(tmp), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        wait_for(lambda: in_build(tmp, STAGES[stage]), p)
        kids = children_of(p.pid)
        os.kill(p.pid, signal.SIGKILL)
    finally:
        p.kill()
        p.wait()
    left = dicom_files(tmp)
    folder = build_dirs(tmp)
    assert folder and stat.S_IMODE(folder[0].stat().st_mode) == 0o700
    assert all(stat.S_IMODE(f.stat().st_mode) == 0o600 for f in left)
    print(f"\nkilled while {stage}: {len(left)} DICOM files left in {folder[0].name} (0700, files 0600), children {kids}")
    if stage == "copying the series" or stage == "dcm2niix converting":
        assert left  # the raw DICOM was there: the sweep has something to remove
    # the next build starts (any input: the sweep runs first) and the killed one's folder goes
    r = subprocess.run([sys.executable, "-m", "stimnav", "subject", "build", str(tmp_path / "none.nii.gz"), "--out", str(tmp_path / "o2")],
                       cwd=REPO, env=_env(tmp), capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "none.nii.gz" in r.stderr
    assert dicom_files(tmp, out, tmp_path / "o2") == [] and build_dirs(tmp) == []
    assert not any(alive(k) for k in kids)  # dcm2niix died with its build
    assert not out.exists() or not any(out.iterdir())


SERVER = r"""
import sys, time
from stimnav.app.server import AppConfig, StimnavApp
app = StimnavApp(AppConfig(port=0, session_dir=sys.argv[1]))
app.subjects.start_build("scan.zip", open(sys.argv[2], "rb").read(), "p01")
print("started", flush=True)
while True:
    time.sleep(1)
"""


@pytest.fixture(scope="module")
def series_zip(tmp_path_factory):
    z = tmp_path_factory.mktemp("zip") / "series.zip"
    with zipfile.ZipFile(z, "w", zipfile.ZIP_STORED) as f:
        for p in sorted(reference(*DICOM).iterdir()):
            f.write(p, p.name)
    return z


@pytest.mark.parametrize("stage", ["upload unpacked, child starting", "dcm2niix converting"])
def test_server_killed_during_an_upload_build_leaves_no_dicom_after_the_next_serve_starts(stage, tmp_path, series_zip):
    tmp, session = tmp_path / "tmp", tmp_path / "session"
    tmp.mkdir()
    err = open(tmp_path / "server.err", "w+")
    p = subprocess.Popen([sys.executable, "-c", SERVER, str(session), str(series_zip)], cwd=REPO, env=_env(tmp),
                         stdout=subprocess.PIPE, stderr=err, text=True)
    try:
        for line in p.stdout:  # viser prints its banner first
            if line.strip() == "started":
                break
        else:
            raise AssertionError(f"the server did not start the build: {(tmp_path / 'server.err').read_text()[-3000:]}")
        pattern = "tmp" if stage.startswith("upload") else "work/converted"  # tmp: the child has begun its build
        wait_for(lambda: in_build(tmp, pattern), p)
        kids = children_of(p.pid)
        os.kill(p.pid, signal.SIGKILL)
    finally:
        p.kill()
        p.wait()
    deadline = time.monotonic() + 10
    while any(alive(k) for k in kids) and time.monotonic() < deadline:  # SIGKILL from the kernel, at once
        time.sleep(0.01)
    assert kids and not any(alive(k) for k in kids), "the build child outlived its server"
    left = dicom_files(tmp, session)
    print(f"\nserver killed while {stage}: {len(left)} DICOM files left, build children {kids} gone")
    assert left and all(stat.S_IMODE(f.stat().st_mode) == 0o600 for f in left)
    # the next server starts on another session: the sweep is not tied to the session folder
    nxt = subprocess.Popen([sys.executable, "-m", "stimnav", "serve", "--port", "0", "--session", str(tmp_path / "other")],
                           cwd=REPO, env=_env(tmp), stdout=subprocess.PIPE, stderr=err, text=True)
    try:
        assert any(line.startswith("stimnav serving") for line in nxt.stdout), (tmp_path / "server.err").read_text()[-3000:]
        assert dicom_files(tmp, session, tmp_path / "other") == [] and build_dirs(tmp) == []
    finally:
        nxt.terminate()
        nxt.wait(timeout=20)
