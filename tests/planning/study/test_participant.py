"""The per-participant job: a plain function that never raises for the participant's own
problems, keeps a subject built from the same inputs, and writes its completion record last.
Run here on Colin 27 laid out as a participant already built (a real build is the slow CLI
test's: tests/app/cli/test_batch.py)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from stimnav.assets import SUBJECTS_DIR
from stimnav.planning.study.participant import (BUILD_RECORD, FAILED, RECORD, DoseOptions, build_key,
                                                finished_record, row_key, run_participant)
from stimnav.planning.study.study_file import Participant, parse_target


def _colin_built(out: Path, targets: str, pid: str = "colin") -> Participant:
    """Colin 27 as if `batch` had built it for participant `pid` (its subject folder and build record)."""
    folder = out / pid
    shutil.copytree(SUBJECTS_DIR / "colin27", folder / "subject")
    p = Participant(pid, folder / "subject" / "T1.nii.gz", tuple(parse_target(t) for t in targets.split("|")))
    (folder / BUILD_RECORD).write_text(json.dumps({"key": build_key(p), "warnings": []}))
    return p


def test_targets_depths_and_dose_on_a_built_subject(tmp_path):
    p = _colin_built(tmp_path, "C3|mni:-37;-21;58|mni:0;0;200")
    opts = DoseOptions(field_v_m=80.0, didt_max_a_per_us=150.0)
    rec = run_participant(p, tmp_path, opts)
    assert rec["status"] == "done" and rec["seconds"]["build"] == 0.0  # the subject was kept, not rebuilt
    c3, knob, outside = rec["rows"]
    # an MNI point outside the head fails its own row; the others are done
    assert outside["status"] == "failed" and "outside the head" in outside["error"]
    assert c3["status"] == knob["status"] == "done"
    # Colin 27 is in MNI space: the cortex point in image and in MNI mm is the same point,
    # and the knob's cortex point is the cortex next to the MNI point asked for
    for r in (c3, knob):
        img = np.array([r["image_x_mm"], r["image_y_mm"], r["image_z_mm"]])
        assert np.allclose(img, [r["mni_x_mm"], r["mni_y_mm"], r["mni_z_mm"]], atol=1e-6)
        scalp = np.array([r["scalp_x_mm"], r["scalp_y_mm"], r["scalp_z_mm"]])
        # a 10-10 position's cortex point is the nearest below its scalp point; an MNI point's
        # scalp entry is where the coil axis through it leaves the head
        along = "depth_mm" if r is c3 else "axis_depth_mm"
        assert r[along] == pytest.approx(np.linalg.norm(scalp - img), abs=1e-3)
        assert 5 < r["depth_mm"] <= r["axis_depth_mm"] + 1e-6 < 45  # nearest cortex no further than along the axis
        # %MSO: the wanted field over what the stimulator's dI/dt at 100 % gives there
        assert r["mso_percent"] == pytest.approx(100 * 80.0 / (r["e_v_m_per_a_us"] * 150.0))
        # a figure-of-eight 1-4 cm above the cortex: ~0.5-2 V/m per A/us (100-200 V/m at 100 A/us, Deng 2013)
        assert 0.3 < r["e_v_m_per_a_us"] < 3.0
    assert np.linalg.norm(np.array([knob["image_x_mm"], knob["image_y_mm"], knob["image_z_mm"]]) - [-37, -21, 58]) < 10
    # the completion record is on disk, with the targets file `stimnav plan --targets` reads
    assert json.loads((tmp_path / "colin" / RECORD).read_text())["rows"] == rec["rows"]
    from stimnav.planning.targets.target import read_targets_csv

    assert [t.name for t in read_targets_csv(tmp_path / "colin" / "targets.csv")] == ["C3", "mni:-37;-21;58"]
    assert finished_record(p, tmp_path, opts) == rec
    assert finished_record(p, tmp_path, DoseOptions()) is None  # another wanted field is other results


@pytest.mark.slow
def test_a_finished_participant_is_not_redone_and_changed_inputs_are(tmp_path):
    p = _colin_built(tmp_path, "Cz")
    first = run_participant(p, tmp_path)
    mtime = (tmp_path / "colin" / RECORD).stat().st_mtime_ns
    assert run_participant(p, tmp_path) == first  # finished: the record, as it was
    assert (tmp_path / "colin" / RECORD).stat().st_mtime_ns == mtime
    more = Participant(p.id, p.mri, p.targets + (parse_target("C4"),))
    assert row_key(more, DoseOptions()) != row_key(p, DoseOptions()) and build_key(more) == build_key(p)
    assert finished_record(more, tmp_path, DoseOptions()) is None
    again = run_participant(more, tmp_path)  # the targets redone on the same subject
    assert [r["target"] for r in again["rows"]] == ["Cz", "C4"] and again["seconds"]["build"] == 0.0
    assert again["rows"][0] == first["rows"][0]
    # a T1 that changes on disk changes the build key (it would be built again)
    before = build_key(p)
    p.mri.write_bytes(p.mri.read_bytes() + b"\0")
    assert build_key(p) != before and finished_record(more, tmp_path, DoseOptions()) is None


def test_a_broken_participant_returns_why_and_raises_nothing(tmp_path):
    t1 = tmp_path / "broken_T1.nii.gz"
    t1.write_bytes((SUBJECTS_DIR / "colin27" / "T1.nii.gz").read_bytes()[:5000])  # cut short, as a failed copy is
    p = Participant("p09", t1, (parse_target("C3"), parse_target("m1-hand")))
    rec = run_participant(p, tmp_path / "out")
    assert rec["status"] == "failed" and "broken_T1.nii.gz" in rec["error"] and "\n" not in rec["error"]
    assert [(r["target"], r["status"], r["error"]) for r in rec["rows"]] == [
        ("C3", "failed", rec["error"]), ("m1-hand", "failed", rec["error"])]
    folder = tmp_path / "out" / "p09"
    assert (folder / FAILED).is_file() and not (folder / RECORD).exists()  # tried again next run
    assert not (folder / "subject").exists()  # no half subject folder
    assert finished_record(p, tmp_path / "out", DoseOptions()) is None


def test_a_dicom_folder_of_two_series_without_a_series_fails_alone_naming_them(tmp_path):
    from tests.conftest import trio_with_a_second_series

    folder = tmp_path / "export"
    for rel, data in trio_with_a_second_series().items():
        (folder / rel).parent.mkdir(parents=True, exist_ok=True)
        (folder / rel).write_bytes(data)
    p = Participant("p02", folder, (parse_target("C3"),))
    rec = run_participant(p, tmp_path / "out")
    assert rec["status"] == "failed" and "series" in rec["error"].lower() and "99" in rec["error"], rec["error"]
    # the column picks one: a different build, so a different key
    assert build_key(Participant("p02", folder, p.targets, series=99)) != build_key(p)
