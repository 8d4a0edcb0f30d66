"""The 10-10 construction (Jurcak 2007 UI) from first principles: a sphere where every position
has a closed form, a mirror-symmetric egg, Colin 27 against a published MNI table."""

from __future__ import annotations

import csv

import numpy as np
import pytest
import trimesh

from stimnav.planning.targets.eeg import (
    CORONAL,
    MIDLINE,
    SUBSET_10_20,
    UPPER_LEFT,
    EegError,
    canonical_name,
    eeg_positions,
    section_arc,
)
from stimnav.planning.subject.model import load_subject
from tests.conftest import DATA

R = 90.0


def _sphere():
    m = trimesh.creation.icosphere(subdivisions=6, radius=R)
    lm = {"nasion": [0, R, 0], "inion": [0, -R, 0], "lpa": [-R, 0, 0], "rpa": [R, 0, 0]}
    return m, {k: np.array(v, float) for k, v in lm.items()}


def _sph(az_deg: float, el_deg: float) -> np.ndarray:
    """A sphere point: azimuth from anterior (+y) towards the LEFT (-x), elevation above the
    Nz-LPA-Iz-RPA equator."""
    a, e = np.radians(az_deg), np.radians(el_deg)
    return R * np.array([-np.sin(a) * np.cos(e), np.cos(a) * np.cos(e), np.sin(e)])


def _small_circle_point(p, q, r, fraction):
    """The point `fraction` of the way from p to q along the circle through p, q, r (the arc
    not containing r), by circle geometry in the plane of the three points."""
    n = np.cross(q - p, r - p)
    n /= np.linalg.norm(n)
    c = n * (n @ p)  # the circle's centre: the plane's foot from the sphere's centre
    u, v = p - c, q - c
    rad = np.linalg.norm(u)
    ang = np.arccos(np.clip(u @ v / rad**2, -1, 1))
    w = np.cross(n, u)
    w = w if w @ v > 0 else -w
    w *= rad / np.linalg.norm(w)
    t = fraction * ang
    return c + np.cos(t) * u + np.sin(t) * w


@pytest.fixture(scope="module")
def sphere_positions():
    m, lm = _sphere()
    return eeg_positions(m, lm)


def test_sphere_positions_have_their_closed_form(sphere_positions):
    """On a sphere with Nz, LPA, Iz, RPA on the equator the midline and coronal curves are
    great semicircles (10 % = 18 deg), Cz is the pole, the upper circumference is the small
    circle at 18 deg elevation, and F3 is a quarter of the way along the F7-Fz-F8 circle."""
    p = sphere_positions.positions
    tol = 0.15  # mm: the chord error of 1.9 mm triangles on a 90 mm sphere is < 0.01 mm
    assert np.linalg.norm(p["Cz"] - [0, 0, R]) < tol
    for k, name in enumerate(MIDLINE):
        assert np.linalg.norm(p[name] - _sph(0 if k <= 5 else 180, 18 * k if k <= 5 else 180 - 18 * k)) < tol, name
    for k, name in enumerate(CORONAL):
        expect = _sph(90, 18 * k) if k <= 5 else _sph(-90, 180 - 18 * k)
        assert np.linalg.norm(p[name] - expect) < tol, name
    for k, name in enumerate(UPPER_LEFT):
        assert np.linalg.norm(p[name] - _sph(18 * k, 18)) < tol, name  # 10 % of 180 deg of azimuth
    f7, fz, f8 = _sph(54, 18), _sph(0, 54), _sph(-54, 18)
    assert np.linalg.norm(p["F3"] - _small_circle_point(f7, fz, f8, 0.5)) < tol
    assert np.linalg.norm(p["F5"] - _small_circle_point(f7, fz, f8, 0.25)) < tol
    assert sphere_positions.cz_mismatch_mm < 1e-6


def test_cz_halves_both_arcs_on_colin27():
    s = load_subject("colin27")
    e = eeg_positions(s.skin, s.landmarks)
    edge = float(s.skin.edges_unique_length.mean())
    cz = e.positions["Cz"]
    lm = e.landmarks
    sag = section_arc(s.skin, lm["nasion"], cz, lm["inion"])
    cor = section_arc(s.skin, lm["lpa"], cz, lm["rpa"])
    for arc in (sag, cor):
        s_cz = arc.param_mm(cz)
        assert abs(s_cz / arc.length_mm - 0.5) < 0.1 * edge / arc.length_mm  # to a tenth of an edge
    # Cz is on the skin and on both planes
    _, d, _ = s.skin.nearest.on_surface(cz[None])
    assert d[0] < 1e-6
    assert abs((cz - sag.origin) @ sag.normal) < 1e-6 and abs((cz - cor.origin) @ cor.normal) < 1e-6
    assert 300 < sag.length_mm < 420 and 300 < cor.length_mm < 420  # an adult head (mm)
    assert len(e.positions) == 77 and set(SUBSET_10_20) <= set(e.positions)


def test_arcs_split_in_the_stated_percentages():
    s = load_subject("colin27")
    e = eeg_positions(s.skin, s.landmarks)
    p = e.positions
    for key, names in (("Nz-Cz-Iz", MIDLINE), ("LPA-Cz-RPA", CORONAL), ("Fpz-T7-Oz", UPPER_LEFT)):
        arc = e.arcs[key]
        a = np.array([arc.param_mm(p[n]) for n in names])
        if key == "Fpz-T7-Oz":  # each half in fifths: T7 is the coronal curve's 10 % point
            assert np.allclose(a[:6] / a[5], np.arange(6) / 5, atol=1e-6)
            assert np.allclose((a[5:] - a[5]) / (arc.length_mm - a[5]), np.arange(6) / 5, atol=1e-6)
            assert abs(a[5] / arc.length_mm - 0.5) < 0.05  # and T7 lies near half way round
        else:
            assert np.allclose(a / arc.length_mm, np.arange(11) / 10, atol=1e-6), (key, a)
        # every position lies on its plane and on the skin
        for n in names:
            assert abs((p[n] - arc.origin) @ arc.normal) < 1e-6
    arc = e.arcs["F7-Fz-F8"]
    s_fz = arc.param_mm(p["Fz"])
    for n, f in (("F7", 0), ("F5", 0.25), ("F3", 0.5), ("F1", 0.75), ("Fz", 1.0)):
        assert abs(arc.param_mm(p[n]) / s_fz - f) < 1e-6, n
    for n, f in (("F2", 0.25), ("F4", 0.5), ("F6", 0.75), ("F8", 1.0)):
        assert abs((arc.param_mm(p[n]) - s_fz) / (arc.length_mm - s_fz) - f) < 1e-6, n
    _, d, _ = s.skin.nearest.on_surface(np.array(list(p.values())))
    assert d.max() < 1e-6


def _egg():
    """A head-like egg, mirror-symmetric in x and nothing else: longer at the back, flatter below."""
    m = trimesh.creation.icosphere(subdivisions=5, radius=1.0)
    v = m.vertices.copy()
    x, y, z = v.T
    v = np.c_[72 * x, 95 * y - 8 * y**2 + 6 * z, np.where(z > 0, 88 * z, 60 * z) + 10 * y]
    m = trimesh.Trimesh(v, m.faces, process=False)
    hit = lambda o, d: m.ray.intersects_location([o], [d], multiple_hits=False)[0][0]
    lm = {
        "nasion": hit([0, 300, -10], [0, -1, 0]),
        "inion": hit([0, -300, -20], [0, 1, 0]),
        "lpa": hit([-300, -15, -25], [1, 0, 0]),
        "rpa": hit([300, -15, -25], [-1, 0, 0]),
    }
    return m, lm


def _twin(name: str) -> str | None:
    """The right-hand twin of a left position (odd number -> next even), None for midline."""
    stem = name.rstrip("0123456789")
    num = name[len(stem):]
    if not num:
        return None
    return f"{stem}{int(num) + 1}" if int(num) % 2 else None


def test_left_and_right_mirror_on_a_symmetric_head():
    m, lm = _egg()
    mirror = np.array([-1.0, 1.0, 1.0])
    assert np.allclose(lm["lpa"] * mirror, lm["rpa"]) and abs(lm["nasion"][0]) < 1e-9
    p = eeg_positions(m, lm).positions
    pairs = [(n, _twin(n)) for n in p if _twin(n)]
    assert len(pairs) == 33  # every left position has its right twin
    worst = max(np.linalg.norm(p[a] * mirror - p[b]) for a, b in pairs)
    assert worst < 0.05, worst
    for n in p:
        if n.endswith("z") or n in ("Nz", "Iz"):
            assert abs(p[n][0]) < 0.05, n
    assert p["F3"][0] < 0 < p["F4"][0]  # left is -x (RAS)


def _reference():
    ref, fid = {}, {}
    with (DATA / "eeg1010_ui_mni_simnibs.csv").open() as f:
        for row in csv.DictReader(line for line in f if not line.startswith("#")):
            (ref if row["kind"] == "position" else fid)[row["name"]] = np.array([float(row[k]) for k in ("x_mm", "y_mm", "z_mm")])
    return ref, fid


def test_colin27_positions_near_the_published_mni_10_10():
    """Colin 27 is in MNI space: its 10-10 positions should lie near SimNIBS's MNI152 UI table
    (Jurcak 2007). Built from the same fiducials the table was built from, what is left is the
    difference between Colin's head and the MNI152 average head (4.6 / 9.0 mm). With stimnav's
    own landmarks, placed by the table's convention (planning.subject.landmark_conventions,
    jurcak2007: the fiducials snapped onto Colin's skin), issue 29 asks median <= 5 mm, max <= 10 mm
    (4.7 / 9.1 mm here); by the fsaverage convention stimnav used before, 8.4 / 19 mm (Iz)."""
    from stimnav.planning.subject.landmark_conventions import subject_landmarks

    s = load_subject("colin27")
    ref, fid = _reference()
    assert len(ref) == 76
    assert s.manifest.landmark_convention == "jurcak2007"
    same = {"nasion": fid["Nz"], "inion": fid["Iz"], "lpa": fid["LPA"], "rpa": fid["RPA"]}
    for lm, med_max, worst_max in ((same, 5.0, 10.0), (s.landmarks, 5.0, 10.0)):
        p = eeg_positions(s.skin, lm).positions
        d = np.array([np.linalg.norm(s.image_to_mni(p[k]) - v) for k, v in ref.items()])
        assert np.median(d) <= med_max and d.max() <= worst_max, (np.median(d), d.max())
    p = eeg_positions(s.skin, subject_landmarks(s, "mne")).positions  # the old convention: the ears and Iz miss
    d = np.array([np.linalg.norm(s.image_to_mni(p[k]) - v) for k, v in ref.items()])
    assert np.median(d) > 7.0 and d.max() > 15.0, (np.median(d), d.max())


def test_names_as_typed():
    known = ["F3", "Fp1", "T7", "P8", "Cz"]
    assert canonical_name("f3", known) == "F3"
    assert canonical_name("FP1", known) == "Fp1"
    assert canonical_name("T3", known) == "T7" and canonical_name("t6", known) == "P8"
    with pytest.raises(EegError, match="unknown 10-10 position 'X1'"):
        canonical_name("X1", known)


def test_missing_or_swapped_landmarks_are_named():
    m, lm = _sphere()
    with pytest.raises(EegError, match="no inion landmark"):
        eeg_positions(m, {k: v for k, v in lm.items() if k != "inion"})
    with pytest.raises(EegError, match="swapped"):
        eeg_positions(m, dict(lm, lpa=lm["rpa"], rpa=lm["lpa"]))
