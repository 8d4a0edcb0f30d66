"""A subject built from a DICOM folder on this computer (typed path, no upload): bad folders
refused in one line with nothing written, several series asked for, the real Trio MPRAGE
folder built into the live subject with no header identity and no path kept, and the user's
folder left as it was."""

from __future__ import annotations

import shutil
import time

import numpy as np
import pytest

from stimnav.app.uploads import UploadError
from tests.conftest import reference, trio_with_a_second_series

TRIO = ("real_heads", "trio_mprage_dicom")
# Header identity of the Trio series (patient name, birth date, institution) and its folder's name.
IDS = ("Rorden", "Upgrade Test", "Upgrade^Test", "19701112", "GSU/GT CABI", "trio_mprage_dicom")


@pytest.fixture(scope="module")
def live(tmp_path_factory):
    from tests.app_harness import running_app

    yield from running_app(tmp_path_factory, "folder")


def _snapshot(app):
    root = app.subjects.home
    return sorted(str(p) for p in root.rglob("*") if p.name != "record.jsonl")


def _records(app) -> bytes:
    return b"".join(p.read_bytes() for p in app.subjects.home.rglob("record.jsonl"))


def _wait(app, timeout):
    t0 = time.monotonic()
    while app.subjects.status.state == "running":
        assert time.monotonic() - t0 < timeout, app.subjects.status
        time.sleep(0.2)
    return app.subjects.status


def _tree(folder):
    return sorted((p.relative_to(folder).as_posix(), p.stat().st_size, p.stat().st_mtime_ns) for p in folder.rglob("*"))


def test_bad_folders_get_one_line_and_nothing_is_written(live, tmp_path):
    app = live
    trio = sorted(reference(*TRIO).glob("*.dcm"))
    secret = tmp_path / "Smith_John_19700101"  # a folder name that identifies: never echoed or kept
    secret.mkdir()
    (secret / "notes.txt").write_text("hello")
    (secret / "scan.dcm").write_bytes(b"\0" * 2000)
    empty = tmp_path / "Doe_Jane_empty"
    empty.mkdir()
    (empty / ".DS_Store").write_bytes(b"x")  # hidden files do not count
    flat = tmp_path / "Roe_Rick_localiser"
    flat.mkdir()
    for p in trio[:3]:  # three slices of the series: a 2-D stack
        shutil.copyfile(p, flat / p.name)
    cases = (
        ("", "type the full path"),
        ("relative/dicom", "not a relative one"),
        (str(tmp_path / "Nobody_Here"), "no file or folder at that path"),
        (str(trio[0]), "is a file, not a folder"),
        (str(empty), "holds no files"),
        (str(secret), "no DICOM image series"),
        (str(flat), "only 2-D DICOM series"),
    )
    before = _snapshot(app)
    for text, msg in cases:
        with pytest.raises(UploadError, match=msg) as e:
            app.subjects.start_folder_build(text, "bad")
        m = str(e.value)
        print(f"\n{text[-30:]!r}: {m}")
        assert "\n" not in m and not any(s in m for s in ("Smith", "Doe", "Roe", "Nobody", "00001", str(tmp_path)))
        assert app.subjects.status is None and not app.subjects.busy
    assert _snapshot(app) == before  # nothing written (the record says what was refused, not where)
    rec = _records(app)
    assert rec.count(b"upload_rejected") >= len(cases)
    assert not any(s.encode() in rec for s in ("Smith", "Doe_Jane", "Roe_Rick", str(tmp_path)))


def _write_trio_with_a_second_series(folder):
    """The Trio series and a short second one in `folder`; returns what the folder holds."""
    for rel, data in trio_with_a_second_series().items():
        (folder / rel).parent.mkdir(parents=True, exist_ok=True)
        (folder / rel).write_bytes(data)
    return _tree(folder)


@pytest.mark.slow
def test_a_folder_with_two_series_asks_which_and_cancel_keeps_the_users_folder(live, tmp_path):
    app = live
    folder = tmp_path / "Rorden_two_series"
    tree = _write_trio_with_a_second_series(folder)
    app.subjects.start_folder_build(f"  '{folder}'  ", "two")  # pasted with quotes and spaces
    st = _wait(app, 120)
    assert st.state == "choose", st.message
    labels = list(app.subjects.series_choices)
    assert len(labels) == 2 and any("176 slices" in s for s in labels) and any("20 slices" in s for s in labels)
    assert "in the folder" in st.message and not any(s in "".join(labels) + st.text() for s in ("Rorden", str(tmp_path)))
    work = app.subjects.pending[3]
    assert work.is_dir() and len(list((work / "dicom").iterdir())) == 196
    assert sorted(p.name for p in (work / "dicom").iterdir())[:2] == ["000000.dcm", "000001.dcm"]  # neutral names
    app.subjects.cancel_pending()
    assert not work.exists() and app.subjects.status is None
    assert _tree(folder) == tree  # the user's folder: only read
    assert not (app.subjects.home / "subjects" / "two").exists()


@pytest.mark.slow
def test_the_trio_dicom_folder_becomes_the_live_subject_without_identifiers(live, tmp_path):
    app = live
    # the Trio series beside a short second one, as a scanner export holds several: the chosen
    # series is built (the same path as for a zip upload with several)
    folder = tmp_path / "trio_mprage_dicom"
    tree = _write_trio_with_a_second_series(folder)
    home = app.subjects.home
    h0 = len(app.subjects.history)  # this build's progress, not an earlier one's
    app.subjects.start_folder_build(str(folder), "")  # no name given: a neutral one
    with pytest.raises(UploadError, match="being built"):
        app.subjects.start_folder_build(str(folder), "again")
    st = _wait(app, 120)
    assert st.state == "choose", st.message
    h1 = len(app.subjects.history)  # the build's own progress starts here (the scan's was before)
    app.subjects.build_series(next(s for s in app.subjects.series_choices if "176 slices" in s))
    st = _wait(app, 400)
    stages = [s for s, _ in app.subjects.history[h0:]]
    print(f"\nbuild {st.message}; stages {sorted(set(stages), key=stages.index)}")
    assert st.state == "done", st.message
    fr = [f for _, f in app.subjects.history[h1:]]
    assert fr == sorted(fr) and fr[-1] > fr[0]
    assert any(s.startswith("copying the folder") for s in stages) and "register" in stages
    name = app.subject.name
    assert name.startswith("subject-") and app.session.folder == home / "subject-sessions" / name
    subj = app.subject
    assert sorted(app.sampler.volume.shape) == [176, 256, 256]
    for role in ("skin", "brain", "inner_skull", "outer_skull"):
        m = subj.mesh(role)
        assert subj.has_mesh(role) and m.is_watertight and len(m.faces) > 1000, role
    assert "cortex" in app.meshes
    lm = subj.landmarks
    assert all(k in lm for k in ("nasion", "inion", "vertex", "lpa", "rpa"))
    skin = app.meshes["skin"]
    for k in ("nasion", "vertex", "lpa", "rpa"):
        d = np.min(np.linalg.norm(skin.vertices - np.asarray(lm[k]), axis=1))
        assert d < 3.0, (k, d)  # on the skin
    assert lm["lpa"][0] < lm["rpa"][0]  # left is left (RAS x < 0 side)
    assert subj.manifest.source["format"] == "dicom"
    assert not any((home / "uploads").glob("*"))  # the copy is gone
    assert _tree(folder) == tree  # the user's folder is as it was
    for p in home.rglob("*"):
        if p.is_file():
            data = p.read_bytes()
            assert not any(s.encode() in data for s in IDS + (str(folder),)), p
