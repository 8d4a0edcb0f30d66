"""Predicted TRE (Fitzpatrick, West & Maurer 1998, Eq. 46) against Monte-Carlo simulation."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from stimnav.registration import frames
from stimnav.registration.points import fit_points
from stimnav.registration.svd_fit import rigid_fit
from stimnav.registration.tre import (
    fle_from_fre,
    predicted_tre,
    simulate_tre,
    tre_factor,
    worst_tre_within,
)
from tests.registration.test_points import head_landmarks


@pytest.mark.parametrize("seed", range(12))
def test_predicted_tre_matches_monte_carlo_within_10_percent(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(3, 11))
    fid = head_landmarks(rng, n)
    targets = rng.normal(size=(6, 3)) * 40 + [0, 0, 40]  # cortex-like points inside the head
    fle = rng.uniform(0.5, 3.0)
    pred = predicted_tre(fid, targets, fle)
    mc = simulate_tre(fid, targets, fle, trials=4000, seed=1000 + seed)
    assert np.all(np.abs(mc / pred - 1) < 0.10), (n, fle, pred, mc)


def test_tre_at_centroid_is_fle_over_sqrt_n_and_grows_off_axis():
    rng = np.random.default_rng(1)
    fid = head_landmarks(rng, 5)
    c = fid.mean(axis=0)
    assert predicted_tre(fid, c, 2.0) == pytest.approx(2.0 / np.sqrt(5))
    far = predicted_tre(fid, np.array([c + [0, 0, d] for d in (0, 50, 100, 200)]), 2.0)
    assert np.all(np.diff(far) > 0)


def test_eq46_by_hand_for_a_planar_square():
    # fiducials at (+-a, +-a, 0): principal axes x, y, z; Lambda_x^2 = Lambda_y^2 = a^2
    a = 50.0
    fid = np.array([[a, a, 0], [a, -a, 0], [-a, a, 0], [-a, -a, 0]])
    r = np.array([10.0, 20.0, 30.0])
    f2 = {"x": a**2, "y": a**2, "z": 2 * a**2}  # RMS squared distance from each axis
    d2 = {"x": 20**2 + 30**2, "y": 10**2 + 30**2, "z": 10**2 + 20**2}
    expect = (1 + sum(d2[k] / f2[k] for k in "xyz") / 3) / 4
    assert tre_factor(fid, r)[0] == pytest.approx(expect, rel=1e-12)


def test_worst_tre_within_is_the_max_over_the_sphere():
    rng = np.random.default_rng(2)
    fid = head_landmarks(rng, 4)
    c = fid.mean(axis=0)
    u = rng.normal(size=(20000, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    sampled = predicted_tre(fid, c + 100 * u, 2.0).max()
    worst = worst_tre_within(fid, 100.0, 2.0)
    assert sampled <= worst + 1e-9 and sampled > 0.999 * worst


def test_fle_from_fre_inverts_expected_fre():
    # <FRE^2> = (1 - 2/N) <FLE^2>: simulate FRE and recover the FLE
    rng = np.random.default_rng(3)
    fid = head_landmarks(rng, 6)
    fle = 2.0
    noisy = fid + rng.normal(scale=fle / np.sqrt(3), size=(20000,) + fid.shape)
    rot, t, _, _ = rigid_fit(np.broadcast_to(fid, noisy.shape), noisy)
    fre2 = (((noisy @ np.swapaxes(rot, -1, -2) + t[:, None]) - fid) ** 2).sum(-1).mean()
    assert fle_from_fre(np.sqrt(fre2), 6) == pytest.approx(fle, rel=0.02)
    with pytest.raises(ValueError):
        fle_from_fre(1.0, 2)


def test_registration_result_predicts_in_image_space():
    rng = np.random.default_rng(4)
    img = head_landmarks(rng, 4)
    truth = frames.make_pose(frames.axis_angle([1, 2, 3], 0.7), [10, -40, 300])
    trk = frames.apply(frames.invert(truth), img)
    names = list("abcd")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        fit = fit_points((names, img), (names, trk), fle_mm=1.5)
    target = np.array([-37.0, -21.0, 58.0])
    assert fit.predicted_tre(target) == pytest.approx(predicted_tre(img, target, 1.5))
    assert fit.predicted_tre(target, fle_mm=3.0) == pytest.approx(2 * predicted_tre(img, target, 1.5))


def test_bad_fle():
    fid = head_landmarks(np.random.default_rng(0), 4)
    for bad in (0.0, -1.0, np.nan):
        with pytest.raises(ValueError, match="FLE"):
            predicted_tre(fid, fid[0], bad)
