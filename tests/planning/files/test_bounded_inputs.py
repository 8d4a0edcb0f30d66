"""A zip bomb and a JSON bomb cost almost nothing: measured, not assumed.

Peak memory is the process's resident high-water mark (/proc/self/status VmHWM, reset before
through /proc/self/clear_refs) above what it held before; peak disk is the largest total size
of the files under the build's $TMPDIR, sampled every millisecond while the input is read
(a file written and removed between two samples could be missed, so the refusal is also
checked to come before the first write: nothing is ever seen there). Both must stay under
50 MB; the figures are printed for the README.
"""

from __future__ import annotations

import os
import threading
import time
import zipfile
from pathlib import Path

import pytest

from tests.app.cli.bad_inputs import zeros_member

BOUND_MB = 50.0


def _rss_kb(field: str) -> int:
    for ln in Path("/proc/self/status").read_text().splitlines():
        if ln.startswith(field + ":"):
            return int(ln.split()[1])
    raise AssertionError(f"no {field} in /proc/self/status")


class Peak:
    """Peak extra resident memory of this process and peak bytes under `folder` meanwhile."""

    def __init__(self, folder: Path) -> None:
        self.folder = folder
        self.disk_bytes = 0
        self._stop = threading.Event()

    def _du(self) -> int:
        total = 0
        for root, _, files in os.walk(self.folder):
            for f in files:
                try:
                    total += os.lstat(os.path.join(root, f)).st_size
                except OSError:
                    pass
        return total

    def _watch(self) -> None:
        while not self._stop.is_set():
            self.disk_bytes = max(self.disk_bytes, self._du())
            time.sleep(0.001)

    def __enter__(self) -> "Peak":
        Path("/proc/self/clear_refs").write_text("5")  # resets VmHWM to the current RSS
        self.rss0_kb = _rss_kb("VmRSS")
        self._t = threading.Thread(target=self._watch, daemon=True)
        self._t.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._t.join()
        self.disk_bytes = max(self.disk_bytes, self._du())
        self.memory_mb = (_rss_kb("VmHWM") - self.rss0_kb) / 1024.0


@pytest.mark.slow
def test_a_zip_bomb_is_refused_before_it_is_unpacked(tmp_path, private_tmpdir):
    from stimnav.planning.subject.build import build_subject

    bomb = tmp_path / "bomb.zip"
    zeros_member(bomb, "IM0001.dcm", 1 << 30)  # 1 GiB of zeros in a 1 MB archive
    assert bomb.stat().st_size < 2e6 and zipfile.ZipFile(bomb).infolist()[0].file_size == 1 << 30
    many = tmp_path / "many.zip"  # the same through 64 members of 16 MiB, each under any per-file bound
    with zipfile.ZipFile(many, "w", zipfile.ZIP_DEFLATED) as z:
        for k in range(64):
            z.writestr(f"IM{k:04d}.dcm", b"\0" * (16 << 20))
    for path in (bomb, many):
        with Peak(private_tmpdir) as peak, pytest.raises(ValueError, match="expands to") as e:
            build_subject(path, tmp_path / "out", segment=False)
        print(f"\n{path.name} ({path.stat().st_size / 1e6:.1f} MB, 1 GiB inside): refused with peak extra disk "
              f"{peak.disk_bytes / 1e6:.2f} MB, memory {peak.memory_mb:.1f} MB: {e.value}")
        assert peak.disk_bytes < 64  # only the build folder's owner marker: refused from the declared sizes, before any write
        assert peak.memory_mb < BOUND_MB
        assert os.listdir(private_tmpdir) == [] and not (tmp_path / "out").exists()


@pytest.mark.slow
def test_a_zip_bomb_uploaded_in_the_browser_is_refused_the_same_way(tmp_path):
    from stimnav.app.controllers.subjects import extract_zip
    from stimnav.app.uploads import UploadError

    bomb = tmp_path / "bomb.zip"
    zeros_member(bomb, "IM0001.dcm", 1 << 30)
    content = bomb.read_bytes()
    dest = tmp_path / "dicom"
    with Peak(tmp_path) as peak, pytest.raises(UploadError, match="expands to"):
        extract_zip(content, dest, 3.2e9)  # the app's bound for a 400 MB upload (8 x)
    print(f"\nuploaded bomb: peak extra disk {peak.disk_bytes - len(content):.0f} B, memory {peak.memory_mb:.1f} MB")
    assert not dest.exists() and peak.memory_mb < BOUND_MB


def test_a_member_larger_than_its_header_says_is_cut_at_the_bound(tmp_path):
    """Unpacking stops writing at the bound whatever the sizes claim: a member whose local and
    central headers were edited to say 1 KB while it holds 40 MB."""
    from stimnav.planning.files.bounded_zip import ZipError, extract_flat

    liar = tmp_path / "liar.zip"
    with zipfile.ZipFile(liar, "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr("a.dcm", b"\0" * (40 << 20))
    raw = bytearray(liar.read_bytes())
    local, central = raw.find(b"PK\x03\x04"), raw.find(b"PK\x01\x02")
    raw[local + 22:local + 26] = (1024).to_bytes(4, "little")  # the uncompressed size, in both headers
    raw[central + 24:central + 28] = (1024).to_bytes(4, "little")
    liar.write_bytes(bytes(raw))
    assert zipfile.ZipFile(liar).infolist()[0].file_size == 1024
    with pytest.raises(ZipError):
        extract_flat(liar, tmp_path / "out", "liar.zip")
    written = sum(p.stat().st_size for p in (tmp_path / "out").iterdir())
    assert written <= 1024 + 1  # at most what the header allowed (zipfile stops there; the CRC then fails)


@pytest.mark.slow
def test_a_json_bomb_in_a_navinibs_session_is_refused_before_it_is_read(tmp_path):
    from stimnav.planning.plan.formats import read_file

    bomb = tmp_path / "session.navinibs"  # 261 KB holding a 256 MiB SessionConfig.json
    zeros_member(bomb, "SessionConfig.json", 256 << 20)
    with Peak(tmp_path) as peak, pytest.raises(ValueError, match="SessionConfig.json is 268.4 MB") as e:
        read_file(bomb)
    print(f"\nJSON bomb ({bomb.stat().st_size / 1e3:.0f} KB): peak extra memory {peak.memory_mb:.1f} MB, "
          f"disk {peak.disk_bytes - bomb.stat().st_size} B: {e.value}")
    assert peak.memory_mb < BOUND_MB and peak.disk_bytes == bomb.stat().st_size


def test_a_json_file_that_lies_by_growing_is_read_no_further_than_the_bound(tmp_path):
    """A JSON plan read through a FIFO (no size to stat): at most the bound plus one byte is read."""
    from stimnav.planning.files.bounded_read import TooLargeError, read_bytes

    fifo = tmp_path / "plan.json"
    os.mkfifo(fifo)
    sent = []

    def feed():
        with open(fifo, "wb") as f:
            try:
                for _ in range(64):
                    f.write(b" " * (1 << 20))
                    sent.append(1)
            except BrokenPipeError:
                pass

    t = threading.Thread(target=feed, daemon=True)
    t.start()
    with pytest.raises(TooLargeError, match="plan.json is 2.1 MB"):
        read_bytes(fifo, limit_bytes=2 << 20)
    t.join(timeout=10)
    assert len(sent) < 64  # the reader stopped; the rest of the 64 MB was never taken
