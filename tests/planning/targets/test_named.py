"""Named targets: MNI through the subject's mapping, Beam F3, the hand knob, N cm anterior, depths."""

from __future__ import annotations

import json

import numpy as np
import pytest

from stimnav.planning.targets import named as nt
from stimnav.planning.subject.model import load_subject

from tests.planning.targets.test_eeg import R, _small_circle_point, _sph, _sphere


@pytest.fixture(scope="module")
def colin():
    return load_subject("colin27")


@pytest.fixture(scope="module")
def builtin(colin):
    """A built-in subject by name, loaded once for the module (the tests only read them)."""
    loaded = {"colin27": colin}

    def get(name: str):
        if name not in loaded:
            loaded[name] = load_subject(name)
        return loaded[name]

    return get


def _moved_subject(tmp_path, mni_from_image: np.ndarray):
    """Colin 27 rigidly moved and scaled out of MNI space: its meshes and landmarks carried by
    image_from_mni, and the manifest saying mni_from_image, so MNI -> image is known exactly."""
    src = load_subject("colin27")
    image_from_mni = np.linalg.inv(mni_from_image)
    folder = tmp_path / "moved"
    folder.mkdir()
    man = src.manifest.model_copy(deep=True)
    for role in ("skin", "cortex"):
        m = src.mesh(role).copy()
        m.apply_transform(image_from_mni)
        m.export(folder / f"{role}.ply")
    man.meshes = {"skin": "skin.ply", "cortex": "cortex.ply"}
    man.volume = None
    man.notice = None
    man.landmarks = {k: (image_from_mni[:3, :3] @ v + image_from_mni[:3, 3]).tolist() for k, v in src.landmarks.items()}
    man.mni_from_image = mni_from_image.tolist()
    (folder / "subject.json").write_text(json.dumps(man.model_dump(mode="json", exclude_none=True)))
    return load_subject(folder)


def _similarity(angle_deg=20.0, scale=1.08, t=(12.0, -30.0, 25.0)) -> np.ndarray:
    a = np.radians(angle_deg)
    Rz = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    M = np.eye(4)
    M[:3, :3] = scale * Rz
    M[:3, 3] = t
    return M


@pytest.mark.slow
def test_mni_round_trip_on_builtin_heads(colin, builtin):
    for s in (colin, builtin("fsaverage")):
        m = np.array([-38.0, 44.0, 26.0])
        t = nt.mni_target(s, m)
        assert np.allclose(s.image_to_mni(t.image_mm), m, atol=1e-9)
        assert np.allclose(t.image_mm, m)  # both are in MNI space


@pytest.mark.slow
def test_mni_goes_through_the_subjects_mapping(tmp_path, colin):
    M = _similarity()
    moved = _moved_subject(tmp_path, M)
    m = np.array([-38.0, 44.0, 26.0])
    t = nt.mni_target(moved, m)
    expect = np.linalg.inv(M)[:3, :3] @ m + np.linalg.inv(M)[:3, 3]
    assert np.allclose(t.image_mm, expect, atol=1e-9)
    assert np.allclose(moved.image_to_mni(t.image_mm), m, atol=1e-9)
    # the same anatomy: the cortex point and depth match the unmoved head's, carried over
    t0 = nt.mni_target(colin, m)
    assert np.linalg.norm(moved.image_to_mni(t.cortex_mm) - t0.cortex_mm) < 0.5
    assert t.depth_mm / t0.depth_mm == pytest.approx(1 / 1.08, rel=0.02)
    # and the 10-10 construction is carried with the head
    f3 = nt.eeg_target(moved, "F3").entry_mm
    assert np.linalg.norm(moved.image_to_mni(f3) - nt.eeg_target(colin, "F3").entry_mm) < 0.5


def test_mni_target_lies_on_cortex_with_entry_above(colin):
    t = nt.mni_target(colin, [-38, 44, 26])
    _, d, _ = colin.cortex.nearest.on_surface(t.cortex_mm[None])
    assert d[0] < 1e-6
    _, d, _ = colin.skin.nearest.on_surface(t.entry_mm[None])
    assert d[0] < 1e-3
    # the coil axis at the entry passes through the target, so along-axis >= nearest
    assert t.axis_depth_mm >= t.depth_mm - 1e-6
    assert 10 < t.depth_mm < 35


def test_outside_the_head_is_refused(colin):
    with pytest.raises(nt.NamedTargetError, match="outside the head"):
        nt.mni_target(colin, [0, 0, 200])


def test_depths_are_distances_to_the_cortex(colin):
    ts = {t.name: t for t in nt.eeg_targets(colin, "10-20")}
    assert len(ts) == 21
    v = np.asarray(colin.cortex.vertices)
    for t in ts.values():
        brute = np.linalg.norm(v - t.entry_mm, axis=1).min()
        assert t.depth_mm <= brute + 1e-9 and t.depth_mm > brute - 3.0  # the surface is nearer than any vertex
        assert np.isclose(np.linalg.norm(t.cortex_mm - t.entry_mm), t.depth_mm)
        if t.axis_depth_mm is not None:
            assert t.axis_depth_mm >= t.depth_mm - 1e-6


def test_beam_formula_matches_a_sphere_10_20():
    """On a sphere the 10-20 F3 lies 0.2616 (NI + TT) / 2 from Cz (closed form below); Beam's
    regression constant is 0.2637, so on a sphere the Beam F3 and the 10-10 F3 nearly coincide."""
    f7, fz, f8 = _sph(54, 18), _sph(0, 54), _sph(-54, 18)
    f3 = _small_circle_point(f7, fz, f8, 0.5)
    polar = np.arccos(f3[2] / R)
    ni = np.pi * R  # Nz over Cz to Iz on the equator: half a great circle
    assert polar * R / ni == pytest.approx(nt.BEAM_Y_PER_MEAN, abs=0.003)


@pytest.mark.slow
def test_beam_f3_on_a_sphere_is_near_the_10_10_f3(tmp_path):
    m, lm = _sphere()
    folder = tmp_path / "sphere"
    folder.mkdir()
    m.export(folder / "skin.ply")
    man = {"format": "stimnav-subject", "version": 1, "name": "sphere", "meshes": {"skin": "skin.ply"},
           "landmarks": {k: v.tolist() for k, v in lm.items()}}
    (folder / "subject.json").write_text(json.dumps(man))
    s = load_subject(folder)
    b = nt.beam_f3(s)
    meas = b.extra["measurements"]
    assert meas["nasion_inion_mm"] == pytest.approx(np.pi * R, rel=1e-3)
    assert meas["tragus_tragus_mm"] == pytest.approx(np.pi * R, rel=1e-3)
    assert meas["circumference_mm"] == pytest.approx(2 * np.pi * R * np.cos(np.radians(18)), rel=1e-3)
    assert b.cortex_mm is None and b.depth_mm is None  # no cortex on this subject
    assert b.extra["to_eeg_f3_mm"] < 6.0


@pytest.mark.parametrize("name", ["colin27", "fsaverage"])
def test_beam_f3_within_a_centimetre_of_the_10_10_f3(name, builtin):
    s = builtin(name)
    b = nt.beam_f3(s)
    m = b.extra["measurements"]
    assert 300 < m["nasion_inion_mm"] < 420 and 300 < m["tragus_tragus_mm"] < 420 and 520 < m["circumference_mm"] < 650
    assert m["x_mm"] == pytest.approx(0.1154 * m["circumference_mm"])
    assert m["y_mm"] == pytest.approx(0.2637 * (m["nasion_inion_mm"] + m["tragus_tragus_mm"]) / 2)
    assert b.extra["to_eeg_f3_mm"] < 10.0  # literature: Beam F3 within about 1 cm of the 10-20 F3
    assert b.entry_mm[0] < -30 and b.entry_mm[1] > 20  # left, frontal


def test_hand_knob_on_the_cortex(colin):
    t = nt.m1_hand(colin)
    assert np.linalg.norm(t.cortex_mm - nt.M1_HAND_MNI) < 5.0  # Colin 27 is in MNI space
    assert t.entry_mm[2] > t.cortex_mm[2] and t.entry_mm[0] < t.cortex_mm[0]  # scalp above and lateral
    assert 15 < t.depth_mm < 35


def test_five_cm_anterior_along_the_scalp(colin):
    hand = nt.m1_hand(colin)
    a = nt.anterior_of(colin, hand, 50.0)
    assert a.extra["along_scalp_mm"] == pytest.approx(50.0)
    step = a.entry_mm - hand.entry_mm
    assert step[1] > 40 and abs(step[0]) < 15  # forwards, not sideways
    assert 40 < np.linalg.norm(step) <= 50.0 + 1e-9  # a chord is shorter than the arc
    _, d, _ = colin.skin.nearest.on_surface(a.entry_mm[None])
    assert d[0] < 1e-3
    with pytest.raises(nt.NamedTargetError, match="> 0 mm"):
        nt.anterior_of(colin, hand, -1)


def test_targets_csv_is_read_by_the_planner(tmp_path, colin):
    from stimnav.planning.targets.target import read_targets_csv, validate_targets

    ts = [nt.eeg_target(colin, "F3"), nt.m1_hand(colin)]
    path = nt.write_targets_csv(ts, tmp_path / "t.csv")
    back = read_targets_csv(path)
    assert [t.name for t in back] == ["F3", "m1-hand"]
    assert np.allclose(back[0].point_mm, ts[0].cortex_mm, atol=1e-3)
    assert np.allclose(back[0].entry_mm, ts[0].entry_mm, atol=1e-3)
    validate_targets(back, colin.skin)


REAL_HEADS = {"IXI012": "IXI012-HH-1211", "IXI015": "IXI015-HH-1258", "trio": "dicom"}  # names in tests/conftest.py


@pytest.fixture
def built(real_head_builds):
    """Each real head built by the participant pipeline as a user runs it (`stimnav subject build`:
    the ANTs warp of Colin 27, its own brain, landmarks found on its own skin), once a test run
    (tests/conftest.py): name -> Subject; `built.warnings(name)`: what the build warned."""

    def get(name: str):
        return real_head_builds(REAL_HEADS[name])[1]

    get.warnings = lambda name: real_head_builds(REAL_HEADS[name])[0]["warnings"]
    return get


def _pitch_deg(s) -> float:
    """The registration's rotation of this head about the left-right axis (image -> MNI)."""
    from scipy.linalg import polar

    u, _ = polar(s.mni_from_image[:3, :3])
    return float(np.degrees(np.arctan2(u[2, 1], u[2, 2])))


@pytest.mark.slow
@pytest.mark.parametrize("name", list(REAL_HEADS))
def test_real_head_beam_f3_vs_10_10(built, name):
    s = built(name)
    m = nt.beam_measurements(s)
    # Every real head here (IXI lie ~20 deg nose-up in the scanner, the Trio is oblique) gives
    # landmarks an adult head has, with no warning: the registration starts from a skin match.
    assert built.warnings(name) == [] and nt.landmark_warnings(s) == [], (name, m, f"pitch {_pitch_deg(s):.1f} deg")
    e = nt.subject_eeg(s)
    assert e.cz_mismatch_mm < 0.1 and len(e.positions) == 77
    b = nt.beam_f3(s)
    # literature: within about a centimetre (on the 10-20 convention's landmarks, issue 29, the
    # Trio head's is 10.5 mm: the lower Iz and ears move the 10-10 F3 and the tape alike, not equally)
    assert b.extra["to_eeg_f3_mm"] < 11.0, (b.extra["to_eeg_f3_mm"], b.extra["measurements"], f"pitch {_pitch_deg(s):.1f} deg")
    # the same side as the 10-10 F3 (left), not mirrored: left of the midline through Nz and Iz
    lm = s.landmarks
    mid = (lm["nasion"] + lm["inion"]) / 2
    right = lm["rpa"] - lm["lpa"]
    assert np.dot(b.entry_mm - mid, right) < 0 and np.dot(np.asarray(b.extra["eeg_f3_mm"]) - mid, right) < 0
    # the subject's own brain: Beam F3 has a cortex below it, at a scalp depth an adult has
    assert b.cortex_mm is not None and 8 < b.depth_mm < 35, b.depth_mm


@pytest.mark.slow
def test_the_scanner_dicom_head_measures_like_an_adult(built):
    """The Trio MPRAGE (1 mm DICOM, scanner space) through the whole pipeline: NI and TT
    33-38 cm and HC 53-61 cm (plane sections run 5-19 mm longer than a taut tape), no warning."""
    s = built("trio")
    m = nt.beam_measurements(s)
    assert 320 < m.nasion_inion_mm < 390 and 320 < m.tragus_tragus_mm < 390 and 520 < m.circumference_mm < 640, m
    assert built.warnings("trio") == []


def test_a_nasion_on_the_nose_tip_is_warned_about(builtin):
    """Landmarks no adult head has are named: Colin 27's nasion moved down onto the nose (as an
    under-rotated registration of a pitched head puts it) makes nasion-inion too long."""
    s = builtin("colin27")
    assert nt.landmark_warnings(s) == []
    lm = dict(s.manifest.landmarks)
    skin = s.skin
    target = np.asarray(lm["nasion"]) + [0.0, 0.0, -45.0]
    q, _, _ = skin.nearest.on_surface(target[None])
    lm["nasion"] = [float(v) for v in q[0]]
    moved = type(s)(folder=s.folder, manifest=s.manifest.model_copy(update={"landmarks": lm}))
    w = nt.landmark_warnings(moved)
    assert w and "nasion" in w[0], (w, nt.beam_measurements(moved))


@pytest.mark.slow
def test_real_head_mni_round_trip_and_hand_knob(built):
    s = built("IXI015")  # one real head is enough for the warp
    colin = load_subject("colin27")
    pts = np.asarray(colin.cortex.vertices)[::100]  # Colin 27 is in MNI space
    back = s.image_to_mni(s.mni_to_image(pts))
    err = np.linalg.norm(back - pts, axis=1)
    assert np.median(err) < 0.5 and err.max() < 2.0, (np.median(err), err.max())
    # the warp is not the affine: the nonlinear part moves points by more than the round trip error
    M = np.linalg.inv(s.mni_from_image)
    affine_only = pts @ M[:3, :3].T + M[:3, 3]
    assert np.median(np.linalg.norm(s.mni_to_image(pts) - affine_only, axis=1)) > np.median(err)
    hand = nt.m1_hand(s)
    # on the subject's own cortex, under the scalp
    _, d, _ = s.cortex.nearest.on_surface(hand.cortex_mm[None])
    assert d[0] < 1e-3
    # (the depth is to the cortex point nearest the MNI point, in the central sulcus: deeper
    # than the crown; 25-27 mm on the built-in heads)
    assert 10 < hand.depth_mm < 40, hand.depth_mm
    # it is the hand knob of this head: back through the warp it lies near the MNI point
    assert np.linalg.norm(s.image_to_mni(hand.cortex_mm) - nt.M1_HAND_MNI) < 12.0
