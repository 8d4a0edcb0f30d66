"""The study file is checked whole before any work: each problem the file alone shows is one
line naming the file, the line and the fix."""

from __future__ import annotations

from pathlib import Path

import pytest

from stimnav.planning.study.study_file import StudyError, parse_target, read_study


@pytest.fixture
def files(tmp_path) -> Path:
    (tmp_path / "p01_T1.nii.gz").write_bytes(b"not read here")
    (tmp_path / "dicom").mkdir()
    (tmp_path / "fid.csv").write_text("name,x,y,z\n")
    return tmp_path


def _study(folder: Path, text: str) -> Path:
    p = folder / "study.csv"
    p.write_text(text)
    return p


def test_a_good_study_resolves_paths_from_its_folder(files, tmp_path):
    s = read_study(_study(files, "id,mri,targets,landmarks,coil,series\n"
                                 "p01,p01_T1.nii.gz,C3|t3|M1-HAND|mni:-37;-21;58,fid.csv,round-90,\n"
                                 f"p02,{files / 'dicom'},F3,,,19\n"))
    a, b = s.participants
    assert a.mri == files / "p01_T1.nii.gz" and a.landmarks == files / "fid.csv" and a.coil == "round-90"
    assert [(t.text, t.kind, t.name) for t in a.targets] == [
        ("C3", "eeg", "C3"), ("t3", "eeg", "T7"), ("M1-HAND", "preset", "m1-hand"), ("mni:-37;-21;58", "mni", "mni")]
    assert a.targets[3].mni_mm == (-37.0, -21.0, 58.0)
    assert b.mri == files / "dicom" and b.landmarks is None and b.coil == "fig8-70" and b.line == 3
    assert (a.series, b.series) == (None, 19)


@pytest.mark.parametrize("text, words", [
    ("id,targets\np01,C3\n", ["no column mri", "id,mri,targets"]),
    ("id,mri,targets,age\np01,p01_T1.nii.gz,C3,30\n", ["unknown column 'age'"]),
    ("id,mri,targets\np01,p01_T1.nii.gz,C3\nP01,p01_T1.nii.gz,F3\n", ["line 3", "'P01' already on line 2"]),
    ("id,mri,targets\np01,p01_T1.nii.gz,C3|Q7\n", ["line 2", "unknown target 'Q7'", "mni:X;Y;Z"]),
    ("id,mri,targets\np01,p01_T1.nii.gz,mni:1;2\n", ["mni:X;Y;Z in mm"]),
    ("id,mri,targets\np01,p01_T1.nii.gz,C3||F3\n", ["empty target"]),
    ("id,mri,targets\np01,p01_T1.nii.gz,\n", ["no targets"]),
    ("id,mri,targets\np01,missing.nii.gz,C3\n", ["line 2", "mri 'missing.nii.gz'", "no such file"]),
    ("id,mri,targets,head_points\np01,p01_T1.nii.gz,C3,gone.pos\n", ["head_points 'gone.pos'"]),
    ("id,mri,targets\n../p01,p01_T1.nii.gz,C3\n", ["id '../p01'", "folder"]),
    ("id,mri,targets\nResults.csv,p01_T1.nii.gz,C3\n", ["'Results.csv' is the name of the study's own table"]),
    ("id,mri,targets,coil\np01,p01_T1.nii.gz,C3,h-coil\n", ["unknown coil 'h-coil'", "fig8-70"]),
    ("id,mri,targets\np01,p01_T1.nii.gz\n", ["line 2", "expected 3 columns"]),
    ("id,mri,targets,series\np01,p01_T1.nii.gz,C3,first\n", ["series 'first'", "DICOM series number"]),
    ("id,mri,targets\n", ["no participants"]),
    ("", ["is empty"]),
])
def test_what_the_file_alone_shows_is_refused_in_one_line(files, text, words):
    with pytest.raises(StudyError) as e:
        read_study(_study(files, text))
    msg = str(e.value)
    assert "\n" not in msg and "study.csv" in msg
    for w in words:
        assert w in msg, (w, msg)


def test_a_target_names_the_same_site_as_the_other_commands():
    assert parse_target("T4").name == "T8"  # the old names, as `stimnav targets --position` takes them
    assert parse_target("beam-f3").kind == "preset"
    with pytest.raises(StudyError, match="unknown target"):
        parse_target("hand-knob")
