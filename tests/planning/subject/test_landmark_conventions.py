"""Landmarks by the conventions labs use (issue 29): the published MNI fiducials on the built-in
heads and on real heads through their warp, the convention a subject records, and every 10-10
position and registration following the one the operator picks."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from stimnav.planning.subject.landmark_conventions import (
    CONVENTIONS, ConventionError, convention, subject_landmarks, with_convention)
from stimnav.planning.subject.model import load_subject
from stimnav.planning.targets.eeg import eeg_positions
from stimnav.registration import frames
from stimnav.registration.skin_index import skin_index
from tests.conftest import DATA, assert_one_line_error

# The table's own fiducial rows (SimNIBS's copy of Jurcak 2007, tests/data): the ground truth the
# convention's constants must equal.
TABLE = {}
with (DATA / "eeg1010_ui_mni_simnibs.csv").open() as f:
    for row in csv.DictReader(line for line in f if not line.startswith("#")):
        if row["kind"] == "fiducial":
            TABLE[{"Nz": "nasion", "Iz": "inion", "LPA": "lpa", "RPA": "rpa"}[row["name"]]] = np.array(
                [float(row[k]) for k in ("x_mm", "y_mm", "z_mm")])


def on_skin_mm(subject, points) -> float:
    return float(np.abs(skin_index(subject.skin).signed_distance(np.atleast_2d(points))).max())


def test_the_default_convention_is_the_published_10_10_table():
    c = convention(None)
    assert c.name == "jurcak2007" and convention("10-20") is c and convention("Preauricular") is c
    for k, v in TABLE.items():
        assert np.allclose(c.mni[k], v)
    with pytest.raises(ConventionError, match="unknown landmark convention 'tragus-tip': use one of jurcak2007, spm, mne"):
        convention("tragus-tip")


@pytest.mark.parametrize("name", ["colin27", "fsaverage"])
def test_the_builtin_landmarks_follow_jurcak_2007(name):
    """Colin 27 and fsaverage are in MNI space: their landmarks are the published fiducials
    snapped onto their own skin. Before (fsaverage priors, the most posterior point as inion)
    Colin 27's lpa was 14 mm and its inion 19 mm from the published ones."""
    s = load_subject(name)
    assert s.manifest.landmark_convention == "jurcak2007" and "jurcak2007" in s.manifest.landmark_method
    lm = s.landmarks
    assert on_skin_mm(s, np.array([lm[k] for k in TABLE])) < 0.5
    off = {k: float(np.linalg.norm(lm[k] - TABLE[k])) for k in TABLE}
    assert max(off.values()) < 8.0, off
    assert off["inion"] < 4.0, off  # the protuberance, not the most posterior point (Colin 27: 19 mm before)
    assert abs(lm["inion"][2] - TABLE["inion"][2]) < 1.5


def test_another_convention_moves_the_ears_and_every_position_follows():
    """SPM's template puts the ear points 16 mm lower than the 10-20 pre-auricular points; the 10-10
    T9/T10 (the ear points of the UI system) move with them, and the subject says which it is."""
    s = load_subject("colin27")
    before = eeg_positions(s.skin, s.landmarks).positions
    assert s.landmarks["lpa"][2] == pytest.approx(TABLE["lpa"][2], abs=0.5)
    s.derived["stale"] = True
    spm = with_convention(s, "spm")
    assert spm.manifest.landmark_convention == "spm" and "spm" in spm.manifest.landmark_method
    assert "stale" not in spm.derived  # what was made on the old landmarks is dropped
    for side in ("lpa", "rpa"):
        assert spm.landmarks[side][2] == pytest.approx(CONVENTIONS["spm"].mni[side][2], abs=0.5)
    after = eeg_positions(spm.skin, spm.landmarks).positions
    assert np.allclose(after["T9"], spm.landmarks["lpa"], atol=0.5)
    assert before["T9"][2] - after["T9"][2] > 14.0
    assert on_skin_mm(spm, np.array([spm.landmarks[k] for k in ("lpa", "rpa")])) < 0.5
    assert with_convention(spm, "spm12") is spm and with_convention(spm, None) is spm


def test_a_subject_without_an_mni_registration_is_refused_a_convention():
    s = load_subject("colin27")
    s.manifest.source = {"format": "nifti", "orientation": "RAS"}  # as a --skin-only build writes it
    with pytest.raises(ConventionError, match="no MNI registration .*--skin-only"):
        with_convention(s, "spm")


@pytest.mark.slow  # over a second: out of the quick loop
def test_targets_and_register_take_the_convention(cli, tmp_path):
    """`targets --position T9` follows --landmark-convention; `register --subject` without --image
    registers on the subject's landmarks under it: landmarks touched where SPM's template puts
    them fit the spm convention (FRE ~ 0) and miss the default by the convention's difference."""
    r = cli("targets", "--subject", "colin27", "--position", "T9", "--landmark-convention", "spm", "--json")
    assert r.returncode == 0, r.stderr
    assert r.json()["entry_mm"][2] == pytest.approx(-65.0, abs=0.5)
    r = cli("targets", "--subject", "colin27", "--position", "T9", "--json")
    assert r.json()["entry_mm"][2] == pytest.approx(-48.6, abs=0.5)
    assert_one_line_error(cli("targets", "--subject", "colin27", "--eeg", "10-20", "--landmark-convention", "ear"),
                          "--landmark-convention", "jurcak2007")

    s = with_convention(load_subject("colin27"), "spm")
    truth = frames.make_pose(frames.axis_angle(np.array([0.2, 1.0, 0.3]), 0.7), np.array([310.0, -40.0, 95.0]))
    tracker = tmp_path / "tracker.csv"
    rows = [f"{k},{','.join(f'{x:.4f}' for x in frames.apply(frames.invert(truth), s.landmarks[k]))}"
            for k in ("nasion", "lpa", "rpa", "inion")]
    tracker.write_text("name,x,y,z\n" + "\n".join(rows) + "\n")
    spm = cli("register", "--tracker", tracker, "--subject", "colin27", "--landmark-convention", "spm", "--json")
    assert spm.returncode == 0, spm.stderr
    assert spm.json()["fre_mm"] < 0.01 and np.allclose(spm.json()["image_from_tracker"], truth, atol=1e-3)
    default = cli("register", "--tracker", tracker, "--subject", "colin27", "--json")
    assert default.returncode == 0, default.stderr
    assert default.json()["fre_mm"] > 5.0
    assert_one_line_error(cli("register", "--tracker", tracker, "--landmark-convention", "spm"), "--subject")


@pytest.mark.slow
def test_real_heads_get_the_convention_through_their_warp(real_head_builds):
    """A built real head records jurcak2007; its landmarks are on its own skin and, carried back
    to MNI by its warp, near the published fiducials; its 10-10 positions through the warp lie
    near the published table (before: 10.9-12.3 mm median, 21-30 mm max)."""
    from tests.planning.targets.test_eeg import _reference

    ref, _ = _reference()
    for name in ("IXI012-HH-1211", "IXI015-HH-1258", "dicom"):
        info, s = real_head_builds(name)
        assert info["landmark_convention"] == "jurcak2007" and s.manifest.landmark_convention == "jurcak2007"
        lm = s.landmarks
        assert on_skin_mm(s, np.array([lm[k] for k in TABLE])) < 0.5
        back = s.image_to_mni(np.array([lm[k] for k in TABLE]))
        off = np.linalg.norm(back - np.array([TABLE[k] for k in TABLE]), axis=1)
        assert off.max() < 15.0, (name, off)
        p = eeg_positions(s.skin, lm).positions
        names = list(ref)
        d = np.linalg.norm(s.image_to_mni(np.array([p[k] for k in names])) - np.array([ref[k] for k in names]), axis=1)
        assert np.median(d) < 7.0 and d.max() < 13.5, (name, np.median(d), d.max())
