"""Head-shape registration on real heads (issue 19): hair, disagreeing landmarks, wrong subjects.

Ground truth is constructed: a random image_from_tracker, the digitisation model's
acquisition (registration.digitisation_model), on colin27 and a real IXI head.  The
20-trial tables are in benchmarks/bench_registration_hair.py; here a few trials each.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from benchmarks._real_heads import LANDMARKS, colin27, ixi, trial, tre
from stimnav.registration import frames
from stimnav.registration.digitisation import head_frame
from stimnav.registration.digitisation import hair_mask
from stimnav.registration.digitisation_model import DigitisationModel, digitise
from stimnav.registration.errors import SurfaceRefinementError
from stimnav.registration.headshape import BARE, HAIR, _landmark_weights, register_head_shape, scalp_regions
from stimnav.registration.points import fit_points
from stimnav.registration.surface import _balance_weights, refine_on_surface
from tests.conftest import reference


def ixi012():
    return ixi(str(reference("real_heads", "ixi", "IXI012-HH-1211_T1.nii.gz")))


def rms(a) -> float:
    return float(np.sqrt(np.mean(np.square(a))))


def quiet(fn, *a, **k):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return fn(*a, **k)


def test_digitisation_model_puts_hair_on_the_vault_only():
    head = colin27()
    model = DigitisationModel(hair_mm=4.0, compression_mm=(0.0, 0.0), pointer_noise_mm=1e-9,
                              landmark_error_mm={k: 1e-9 for k in head.landmarks})
    d = digitise(head.skin, head.landmarks, model, np.eye(4), 3)
    hp = frames.apply(head_frame(head.landmarks), d.skin_points_image)
    nas = frames.apply(head_frame(head.landmarks), head.landmarks["nasion"])
    face = (hp[:, 1] > nas[1] - 45) & (hp[:, 2] < nas[2] + 40)  # nose bridge, orbits, low forehead
    ears = (np.abs(hp[:, 0]) > 60) & (hp[:, 2] < 30) & (hp[:, 1] > -30)
    assert d.on_hair.any() and not d.on_hair[face | ears].any()
    assert np.all(d.on_hair[hp[:, 2] > 115])  # the top of the head
    assert np.all((d.lift_mm[d.on_hair] >= 4.0 * 0.7 - 1e-9) & (d.lift_mm[d.on_hair] <= 4.0 * 1.3 + 1e-9))
    assert np.all(d.lift_mm[~d.on_hair] == 0)
    # the points sit lift_mm off the skin along its normal
    from stimnav.registration.skin_index import skin_index

    off = skin_index(head.skin).signed_distance(d.points_tracker)
    assert np.abs(off - d.lift_mm).max() < 0.3
    for k, p in head.landmarks.items():
        assert np.linalg.norm(d.landmarks_tracker[k] - p) < 1e-6


@pytest.mark.slow
def test_digitisation_model_errors_and_cap_have_the_stated_size():
    head = colin27()
    lpa, nasion, elec = [], [], []
    for seed in range(30):
        d = digitise(head.skin, head.landmarks, DigitisationModel(hair_mm=0.0, cap_mm=6.0, n_points=12, n_electrodes=8),
                     np.eye(4), seed)
        lpa.append(np.linalg.norm(d.landmarks_tracker["lpa"] - head.landmarks["lpa"]))
        nasion.append(np.linalg.norm(d.landmarks_tracker["nasion"] - head.landmarks["nasion"]))
        elec.append(d.electrodes_tracker)
    # 3-D RMS: definition error and 1 mm pointer noise add in quadrature
    assert rms(lpa) == pytest.approx(np.hypot(5.0, 1.0), rel=0.25)  # 30 draws: ~13 % SD of an RMS
    assert rms(nasion) == pytest.approx(np.hypot(2.0, 1.0), rel=0.25)
    from stimnav.registration.skin_index import skin_index

    e = np.vstack(elec)
    assert len(e) >= 8 * 25 and np.median(skin_index(head.skin).signed_distance(e)) == pytest.approx(6.0, abs=0.5)


@pytest.mark.slow
def test_refinement_holds_at_3_mm_of_hair_and_reports_the_lift():
    """Colin27 and IXI012, 3 trials each at 3 mm of hair: refined RMS <= 2 mm, max <= 3 mm,
    better than the landmarks and than plain ICP in every trial; the lift within 1 mm."""
    for head in (colin27(), ixi012()):
        for seed in range(3):
            truth, d, fit, touched = trial(head, DigitisationModel(hair_mm=3.0), 40 + seed)
            r = quiet(register_head_shape, fit, d.points_tracker, head.skin, head.landmarks, touched)
            plain = quiet(refine_on_surface, fit, d.points_tracker, head.skin, on_exceed="clip")
            e, e_lm, e_plain = (tre(truth, m, head.brain) for m in (r.refinement.refined, fit, plain.refined))
            assert rms(e) <= 2.0 and e.max() <= 3.0, (head.name, seed, rms(e), e.max())
            assert rms(e) < rms(e_lm) and rms(e) < rms(e_plain)
            assert abs(r.lift_mm - d.lift_mm[d.on_hair].mean()) < 1.0
            assert not r.diagnosis and r.landmarks_used == LANDMARKS


def test_no_hair_gives_no_lift_and_no_worse_than_landmarks():
    head = colin27()
    for seed in range(2):
        model = DigitisationModel(hair_mm=0.0, compression_mm=(0.0, 0.0))
        truth, d, fit, touched = trial(head, model, 60 + seed)
        r = quiet(register_head_shape, fit, d.points_tracker, head.skin, head.landmarks, touched)
        assert r.lift_mm < 0.6
        assert rms(tre(truth, r.refinement.refined, head.brain)) < rms(tre(truth, fit, head.brain))


def test_well_touched_landmarks_are_not_outvoted_at_5_mm_of_hair():
    """Colin27, 5 mm of hair, the benchmark's trial 20 (seed 1020): the landmarks happen to be
    good (1.06 mm RMS at the brain) and the head shape alone is worse (1.08 mm: hair scatters
    the points).  Weighted by the pointer noise alone the points outvoted such landmarks (on the
    landmarks before issue 29, seed 1019: 2.01 mm against the landmarks' 1.9); weighted by the
    scatter they show, the joint fit is better than either (0.82 mm)."""
    head = colin27()
    truth, d, fit, touched = trial(head, DigitisationModel(hair_mm=5.0), 1020)
    r = quiet(register_head_shape, fit, d.points_tracker, head.skin, head.landmarks, touched)
    e, e_lm, e_shape = (tre(truth, m, head.brain) for m in (r.refinement.refined, fit, r.shape_only.refined))
    assert rms(e_shape) > rms(e_lm)  # the case: the shape alone is worse than these landmarks
    assert rms(e) < 0.95 * rms(e_lm), (rms(e), rms(e_lm))
    assert r.landmarks_used == LANDMARKS and not r.diagnosis


def test_a_landmark_the_shape_disagrees_with_is_trusted_only_that_far():
    """A nasion touched 5 mm off (inside the diagnosis's tolerance) is weighted by its offset
    from the shape, not its 2 mm FLE; the ears, where the shape puts them, keep theirs."""
    head = colin27()
    truth, d, _, touched = trial(head, DigitisationModel(hair_mm=3.0, landmark_error_mm={"nasion": 1e-6, "lpa": 1e-6, "rpa": 1e-6}), 7)
    shape = quiet(register_head_shape, truth, d.points_tracker, head.skin, head.landmarks, touched).shape_only
    moved = dict(touched)
    moved["nasion"] = touched["nasion"] + np.array([5.0, 0.0, 0.0])
    fle = {"nasion": 2.0, "lpa": 5.0, "rpa": 5.0, "default": 4.0}
    w = _landmark_weights(shape, list(LANDMARKS), fle, head.landmarks, moved)
    assert w[0] > 1.8 * fle["nasion"]  # ~5 mm / hypot(2, 1.5) x 2 mm
    assert np.allclose(w[1:], [5.0, 5.0])


@pytest.mark.slow
def test_a_landmark_20_mm_off_is_named_and_the_nasion_only_alternative_registers():
    for head in (colin27(), ixi012()):
        for seed, name in ((70, "rpa"), (71, "lpa")):
            truth, d, _, touched = trial(head, DigitisationModel(hair_mm=3.0), seed)
            bad = dict(touched)
            direction = np.random.default_rng(seed).normal(size=3)
            bad[name] = bad[name] + 20.0 * direction / np.linalg.norm(direction)
            fit = fit_points({k: head.landmarks[k] for k in LANDMARKS}, bad).a_from_b
            r = quiet(register_head_shape, fit, d.points_tracker, head.skin, head.landmarks, bad)
            assert [x.name for x in r.diagnosis] == [name]
            assert 14.0 < r.diagnosis[0].off_mm < 26.0
            ear = "right" if name == "rpa" else "left"
            assert f"the {ear} ear landmark ({name}) is" in r.diagnosis[0].message
            assert "nasion only" in r.diagnosis[0].message
            assert name not in r.landmarks_used  # the default leaves it out...
            alt = quiet(register_head_shape, fit, d.points_tracker, head.skin, head.landmarks, bad,
                        use_landmarks="nasion")
            assert alt.landmarks_used == ("nasion",)
            e = tre(truth, alt.refinement.refined, head.brain)
            assert rms(e) < 2.0 and e.max() < 3.0, (head.name, rms(e), e.max())
            assert rms(tre(truth, r.refinement.refined, head.brain)) < 2.0  # ...and registers too
            assert rms(tre(truth, fit, head.brain)) > 4.0  # where the landmarks alone put it
            shape_only = quiet(register_head_shape, fit, d.points_tracker, head.skin, head.landmarks, bad,
                               use_landmarks="none")
            assert shape_only.landmarks_used == () and rms(tre(truth, shape_only.refinement.refined, head.brain)) < 2.0


@pytest.mark.slow
def test_a_wrong_subject_is_refused():
    colin, other = colin27(), ixi012()
    truth, d, _, touched = trial(other, DigitisationModel(hair_mm=1.5), 80)
    fit = fit_points({k: colin.landmarks[k] for k in LANDMARKS}, touched).a_from_b
    with pytest.raises(SurfaceRefinementError, match="fit no pose .* wrong subject"):
        quiet(register_head_shape, fit, d.points_tracker, colin.skin, colin.landmarks, touched)


def test_the_operators_hair_marks_are_used():
    head = colin27()
    truth, d, fit, touched = trial(head, DigitisationModel(hair_mm=4.0, hairline_mm=(30.0, 30.0)), 90)
    # a low hairline the region rule does not know: the operator's marks carry it
    marked = quiet(register_head_shape, fit, d.points_tracker, head.skin, head.landmarks, touched, on_hair=d.on_hair)
    assert np.array_equal(marked.groups == HAIR, d.on_hair)
    assert abs(marked.lift_mm - d.lift_mm[d.on_hair].mean()) < 1.0
    assert rms(tre(truth, marked.refinement.refined, head.brain)) < 2.0
    with pytest.raises(SurfaceRefinementError, match="one flag per head point"):
        register_head_shape(fit, d.points_tracker, head.skin, head.landmarks, touched, on_hair=d.on_hair[:5])


def test_electrodes_get_their_own_lift():
    head = colin27()
    truth, d, fit, touched = trial(head, DigitisationModel(hair_mm=2.0, cap_mm=6.0), 95)
    r = quiet(register_head_shape, fit, d.points_tracker, head.skin, head.landmarks, touched,
              electrodes_tracker=d.electrodes_tracker)
    assert r.cap_lift_mm == pytest.approx(6.0 - 0.0, abs=1.0)  # electrodes are not pressed in
    assert abs(r.lift_mm - d.lift_mm[d.on_hair].mean()) < 1.0
    assert rms(tre(truth, r.refinement.refined, head.brain)) < 2.0


def test_regions_and_balance():
    head = colin27()
    d = digitise(head.skin, head.landmarks, DigitisationModel(), np.eye(4), 5)
    regions = scalp_regions(d.skin_points_image, head.landmarks)
    assert {"face", "forehead", "top", "back", "left", "right"} <= set(regions)
    hp = frames.apply(head_frame(head.landmarks), d.skin_points_image)
    assert all(r == "top" for r, p in zip(regions, hp) if p[2] > 110)
    assert all(r in ("right", "back", "top") for r, p in zip(regions, hp) if p[0] > 60)
    labels = np.array(["a"] * 30 + ["b"] * 5 + ["c"] * 5)
    w = _balance_weights(labels, 40)
    per_region = {k: w[labels == k].sum() for k in "abc"}
    assert per_region["a"] == pytest.approx(40 / 3) and per_region["b"] == pytest.approx(5.0)
    # the region rule for hair: the top is hair, the nose bridge is not
    assert hair_mask(head.landmarks["vertex"][None] + [0, 0, 1], head.landmarks)[0]
    assert not hair_mask(head.landmarks["nasion"][None], head.landmarks)[0]
    assert BARE == 0


@pytest.mark.slow
def test_ixi_landmarks_sit_where_a_head_has_them():
    """The documented landmark placement on a real head: nasion on the midline in front, ears
    to either side, inion at the back; all on the skin."""
    head = ixi012()
    lm = head.landmarks
    hp = {k: frames.apply(head_frame(lm), v) for k, v in lm.items()}
    assert abs(hp["nasion"][0]) < 6 and 80 < hp["nasion"][1] < 120
    assert 130 < np.linalg.norm(lm["rpa"] - lm["lpa"]) < 175
    assert hp["inion"][1] < -80 and abs(hp["inion"][0]) < 15
    from stimnav.registration.skin_index import skin_index

    assert np.abs(skin_index(head.skin).signed_distance(np.array(list(lm.values())))).max() < 0.5


def test_the_bound_reports_refuses_or_clips():
    head = colin27()
    truth, d, _, touched = trial(head, DigitisationModel(hair_mm=3.0), 33)
    bad = dict(touched)
    bad["lpa"] = bad["lpa"] + [0.0, 30.0, 0.0]
    fit = fit_points({k: head.landmarks[k] for k in LANDMARKS}, bad).a_from_b
    args = (fit, d.points_tracker, head.skin, head.landmarks, bad)
    r = quiet(register_head_shape, *args, max_translation_mm=3.0, max_rotation_deg=3.0)
    assert r.diagnosis[0].name == "lpa" and any("beyond the bound 3 mm / 3 deg" in w for w in r.warnings)
    assert r.refinement.change_mm > 3.0 or r.refinement.change_deg > 3.0
    with pytest.raises(SurfaceRefinementError, match="beyond the bound .* see the diagnosis"):
        quiet(register_head_shape, *args, max_translation_mm=3.0, max_rotation_deg=3.0, on_exceed="raise")
    clipped = quiet(register_head_shape, *args, max_translation_mm=3.0, max_rotation_deg=3.0, on_exceed="clip")
    assert clipped.refinement.clipped and clipped.refinement.change_mm <= 3.0 + 1e-6
    assert clipped.refinement.change_deg <= 3.0 + 1e-6
    assert clipped.refinement.rms_after_mm > r.refinement.rms_after_mm
