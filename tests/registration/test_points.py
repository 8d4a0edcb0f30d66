"""Landmark registration against constructed ground truth, Localite, and trimesh."""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest
import trimesh

from stimnav.registration import frames
from stimnav.registration.errors import (
    CollinearError,
    DuplicateNameError,
    NameMismatchError,
    NonFiniteError,
    ReflectionError,
    RegistrationError,
    RegistrationWarning,
    TooFewPairsError,
)
from stimnav.registration.points import fit_points
from tests.conftest import DATA


def random_rigid(rng) -> np.ndarray:
    axis = rng.normal(size=3)
    return frames.make_pose(frames.axis_angle(axis, rng.uniform(0, np.pi)), rng.normal(scale=200, size=3))


def head_landmarks(rng, n: int) -> np.ndarray:
    """n points spread over a head-sized ellipsoid shell (mm), not collinear."""
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return d * [75, 95, 85]


@pytest.mark.parametrize("seed", range(20))
def test_noise_free_recovery_is_exact(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(3, 11))
    truth = random_rigid(rng)  # image_from_tracker
    img = head_landmarks(rng, n)
    trk = frames.apply(frames.invert(truth), img)
    names = [f"L{i}" for i in range(n)]
    perm = rng.permutation(n)  # pairs are matched by name, not by order
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RegistrationWarning)
        fit = fit_points(dict(zip(names, img)), ([names[i] for i in perm], trk[perm]))
    assert np.abs(fit.a_from_b - truth).max() < 1e-9
    assert fit.fre_mm < 1e-9
    assert frames.is_rigid(fit.a_from_b)


@pytest.mark.parametrize("seed", range(20))
def test_noisy_fit_residuals_and_fre(seed):
    rng = np.random.default_rng(100 + seed)
    n = int(rng.integers(3, 11))
    sigma = rng.uniform(0, 3)
    truth = random_rigid(rng)
    img = head_landmarks(rng, n)
    trk = frames.apply(frames.invert(truth), img) + rng.normal(scale=sigma, size=(n, 3))
    names = [f"L{i}" for i in range(n)]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RegistrationWarning)
        fit = fit_points((names, img), (names, trk))
    # residuals are what the returned transform leaves, by name
    moved = frames.apply(fit.a_from_b, trk)
    expect = np.linalg.norm(moved - img, axis=1)
    assert np.allclose([fit.residuals_mm[nm] for nm in names], expect, atol=1e-12)
    assert fit.fre_mm == pytest.approx(np.sqrt(np.mean(expect**2)), abs=1e-12)
    # least squares: the fit leaves no more error than the truth does
    truth_res = np.linalg.norm(frames.apply(truth, trk) - img, axis=1)
    assert np.sum(expect**2) <= np.sum(truth_res**2) + 1e-9
    # and it is a local optimum: perturbing it only increases the squared error
    for k in range(6):
        dt = np.eye(4)
        if k < 3:
            dt[:3, :3] = frames.axis_angle(np.eye(3)[k], 1e-4)
        else:
            dt[k - 3, 3] = 1e-3
        worse = np.linalg.norm(frames.apply(dt @ fit.a_from_b, trk) - img, axis=1)
        assert np.sum(worse**2) >= np.sum(expect**2) - 1e-12


def test_weights_pull_fit_toward_trusted_landmarks():
    rng = np.random.default_rng(7)
    img = head_landmarks(rng, 6)
    trk = img.copy()
    trk[0] += [4.0, 0, 0]  # one badly digitised landmark
    names = [f"L{i}" for i in range(6)]
    plain = fit_points((names, img), (names, trk))
    w = {nm: (0.01 if nm == "L0" else 1.0) for nm in names}
    weighted = fit_points((names, img), (names, trk), weights=w)
    good = [nm for nm in names if nm != "L0"]
    assert max(weighted.residuals_mm[nm] for nm in good) < max(plain.residuals_mm[nm] for nm in good)
    assert weighted.residuals_mm["L0"] > plain.residuals_mm["L0"]
    # weights as a sequence in the order of the first set give the same answer
    seq = fit_points((names, img), (names, trk), weights=[w[nm] for nm in names])
    assert np.allclose(seq.a_from_b, weighted.a_from_b)


def _localite():
    d = json.loads((DATA / "localite_registration_reference.json").read_text())
    return d, (d["names"], np.array(d["planned_MRI_BaseMarker"])), (d["names"], np.array(d["sampled_instrument_MixMarker"]))


def test_reproduces_localite_residuals():
    d, image, tracker = _localite()
    with pytest.warns(RegistrationWarning, match="collinear"):
        fit = fit_points(image, tracker)
    got = [round(fit.residuals_mm[n], 2) for n in d["names"]]
    assert got == d["localite_reported_landmark_residuals_mm"]  # 3.22 / 5.65 / 3.26
    assert round(fit.fre_mm, 2) == d["localite_reported_landmark_RMS_mm"]  # 4.20


def test_matches_trimesh_procrustes():
    _, (names, img), (_, trk) = _localite()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RegistrationWarning)
        fit = fit_points((names, img), (names, trk))
    # procrustes(a, b) returns the matrix mapping a onto b
    m, _, cost = trimesh.registration.procrustes(trk, img, reflection=False, scale=False)
    assert np.allclose(fit.a_from_b, m, atol=1e-9)
    assert cost == pytest.approx(fit.fre_mm**2, rel=1e-9)  # trimesh's cost is the mean square
    rng = np.random.default_rng(3)
    for _ in range(5):
        a = head_landmarks(rng, 8)
        b = frames.apply(random_rigid(rng), a) + rng.normal(scale=2, size=a.shape)
        m, _, _ = trimesh.registration.procrustes(b, a, reflection=False, scale=False)
        ours = fit_points(({f"{i}": p for i, p in enumerate(a)}), ({f"{i}": p for i, p in enumerate(b)}))
        assert np.allclose(ours.a_from_b, m, atol=1e-9)


def test_localite_final_transform_convention():
    """Localite's `final_transform_after_surface_registration` is image_from_tracker.

    It maps the tracker (MixMarker) landmarks into MRI space (residuals 5-23 mm, while its
    inverse puts them 130-160 mm away), i.e. the same direction as our landmark fit, and it
    is that fit moved by Localite's surface registration: the rotation between the two is
    34.5 deg and the difference of their translation columns 84.1 mm, exactly the
    `rotation_deg` / `translation_mm` Localite reports for the surface step.  So Localite
    quotes the surface step as (angle of R_landmark^T R_final, |t_final - t_landmark|),
    measured at the tracker origin, which lies far from the head: the landmarks themselves
    move by only 5-23 mm.
    """
    d, image, tracker = _localite()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RegistrationWarning)
        fit = fit_points(image, tracker)
    final = np.array(d["final_transform_after_surface_registration"])
    assert frames.is_rigid(final, tol=1e-6)
    img, trk = image[1], tracker[1]
    fwd = np.linalg.norm(frames.apply(final, trk) - img, axis=1)
    inv = np.linalg.norm(frames.apply(frames.invert(final), trk) - img, axis=1)
    assert fwd.max() < 25 and inv.min() > 100
    surf = d["localite_surface_registration"]
    assert round(np.degrees(frames.rotation_between(fit.a_from_b, final)), 1) == surf["rotation_deg"]
    assert round(frames.translation_between(fit.a_from_b, final), 1) == surf["translation_mm"]
    moved = frames.displacement_at(fit.a_from_b, final, trk)
    assert 4 < moved.min() and moved.max() < 25


# ---- degenerate input: each gets its own error -------------------------------------

TRI = {"nasion": [0, 90, 0], "lpa": [-75, 0, -20], "rpa": [75, 0, -20]}


def test_fewer_than_three_pairs():
    two = {k: TRI[k] for k in ("nasion", "lpa")}
    with pytest.raises(TooFewPairsError, match="at least 3"):
        fit_points(two, two)


def test_nan_and_inf():
    bad = dict(TRI, lpa=[np.nan, 0, 0])
    with pytest.raises(NonFiniteError, match="lpa"):
        fit_points(TRI, bad)
    with pytest.raises(NonFiniteError):
        fit_points(dict(TRI, rpa=[np.inf, 0, 0]), TRI)
    with pytest.raises(NonFiniteError):
        fit_points(TRI, TRI, weights={"nasion": np.nan, "lpa": 1, "rpa": 1})


def test_duplicate_names():
    names = ["nasion", "lpa", "lpa", "rpa"]
    pts = np.array([TRI["nasion"], TRI["lpa"], [-70, 5, -20], TRI["rpa"]])
    with pytest.raises(DuplicateNameError, match="lpa"):
        fit_points((names, pts), TRI)


def test_mismatched_names_are_listed():
    other = {"nasion": TRI["nasion"], "LPA": TRI["lpa"], "rpa": TRI["rpa"]}
    with pytest.raises(NameMismatchError) as e:
        fit_points(TRI, other)
    assert "lpa" in str(e.value) and "LPA" in str(e.value)


def test_collinear_and_nearly_collinear():
    line = {"a": [0, 0, 0], "b": [50, 0, 0], "c": [100, 0, 0]}
    with pytest.raises(CollinearError, match="spread ratio 0 "):
        fit_points(line, line)
    near = dict(line, b=[50, 2, 0])  # 2 mm off a 100 mm line
    with pytest.raises(CollinearError, match=r"predicted TRE up to \d"):
        fit_points(near, near)


def test_almost_degenerate_warns_with_predicted_tre():
    near = {"a": [0, 0, 0], "b": [50, 12, 0], "c": [100, 0, 0]}  # 12 mm off the line
    with pytest.warns(RegistrationWarning, match="predicted TRE up to"):
        fit = fit_points(near, near)
    assert fit.warnings and "collinear" in fit.warnings[0]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        good = fit_points(TRI, TRI)  # a well spread set gives no warning
    assert good.warnings == ()


def test_mirror_image_needs_reflection():
    rng = np.random.default_rng(5)
    img = head_landmarks(rng, 6)
    mirrored = img * [-1, 1, 1]  # e.g. a left-handed tracker frame
    names = [f"L{i}" for i in range(6)]
    with pytest.raises(ReflectionError, match="mirror"):
        fit_points((names, img), (names, mirrored))
    # three landmarks are always coplanar: a mirrored triangle is a rotated triangle
    tri_names = list(TRI)
    tri = np.array(list(TRI.values()), dtype=float)
    fit = fit_points((tri_names, tri), (tri_names, tri * [-1, 1, 1]))
    assert fit.fre_mm < 1e-9 and np.linalg.det(fit.a_from_b[:3, :3]) > 0


def test_noisy_near_planar_set_is_not_called_a_reflection():
    """Four landmarks nearly in a plane (0.5 mm out of it) with 2 mm tracker noise: the
    unconstrained best fit is often a reflection, yet the sets are not mirror images (the
    second is the first plus noise). Each is fitted with a proper rotation (or refused as
    collinear, never as a reflection), and its FRE is no worse than the identity's, the
    ground truth, which is a proper rigid map too."""
    rng = np.random.default_rng(11)
    fitted = 0
    for _ in range(200):
        img = np.c_[rng.uniform(-80, 80, (4, 2)), rng.normal(scale=0.5, size=4)]
        trk = img + rng.normal(scale=2, size=img.shape)
        names = list("abcd")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RegistrationWarning)
            try:
                fit = fit_points((names, img), (names, trk))
            except CollinearError:
                continue
        fitted += 1
        R, t = fit.a_from_b[:3, :3], fit.a_from_b[:3, 3]
        assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-9)
        rms = np.sqrt((((trk @ R.T + t) - img) ** 2).sum(axis=1).mean())
        assert fit.fre_mm == pytest.approx(rms, abs=1e-9)
        assert fit.fre_mm <= np.sqrt(((trk - img) ** 2).sum(axis=1).mean()) + 1e-9
    assert fitted >= 190  # the sets are fitted, not waved through as collinear


def test_all_errors_are_value_errors():
    for cls in (TooFewPairsError, NonFiniteError, DuplicateNameError, NameMismatchError,
                CollinearError, ReflectionError):
        assert issubclass(cls, RegistrationError) and issubclass(cls, ValueError)


def test_malformed_sets():
    with pytest.raises(RegistrationError, match="3 per landmark|x, y, z"):
        fit_points({"a": [1, 2], "b": [1, 2, 3], "c": [4, 5, 6]}, TRI)
    with pytest.raises(RegistrationError, match="weights must be > 0"):
        fit_points(TRI, TRI, weights=[1, 0, 1])
