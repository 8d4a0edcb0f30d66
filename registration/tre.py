"""Predicted target registration error (TRE) of a landmark registration.

Fitzpatrick, West & Maurer 1998, "Predicting error in rigid-body point-based registration",
IEEE TMI 17:694, Eq. 46:

    <TRE^2(r)> = <FLE^2> / N * (1 + 1/3 * sum_k d_k^2 / f_k^2)

with <FLE^2> the mean squared 3-D fiducial localisation error, d_k the target's distance from
principal axis k of the fiducial configuration and f_k the fiducials' RMS distance from that
axis.  It assumes isotropic, identical, independent FLE and equal weights; it is first order
in FLE / (fiducial spread).  When both spaces carry localisation error, <FLE^2> is the sum
of the two.  Eq. 10 relates the expected FRE: <FRE^2> = (1 - 2/N) <FLE^2>.

`simulate_tre` is the Monte-Carlo check used by the tests: perturb the fiducials, fit, and
measure how far the target moves.
"""

from __future__ import annotations

import numpy as np

from stimnav.registration.svd_fit import rigid_fit

DEFAULT_FLE_MM = 2.0  # anatomical landmarks touched with a tracked pointer


def principal_axes(fiducials: np.ndarray):
    """Centroid, principal axes (rows, by decreasing spread) and f_k^2 of a fiducial set.

    f_k^2 is the mean squared distance of the fiducials from axis k (through the centroid).
    """
    x = np.asarray(fiducials, dtype=float)
    c = x.mean(axis=0)
    _, sv, axes = np.linalg.svd(x - c, full_matrices=False)
    lam2 = np.zeros(3)
    lam2[: sv.size] = sv**2 / x.shape[0]  # mean squared coordinate along each axis
    if axes.shape[0] < 3:  # fewer than 3 points: complete the frame
        axes = np.vstack([axes, np.linalg.svd(axes)[2][axes.shape[0]:]])
    f2 = lam2.sum() - lam2  # distance from axis k: the other two coordinates
    return c, axes, f2


def tre_factor(fiducials: np.ndarray, targets: np.ndarray) -> np.ndarray:
    """<TRE^2> / <FLE^2> at each target (Eq. 46 without the FLE); inf if collinear."""
    x = np.asarray(fiducials, dtype=float)
    r = np.atleast_2d(np.asarray(targets, dtype=float))
    c, axes, f2 = principal_axes(x)
    proj = (r - c) @ axes.T  # target coordinates along the principal axes
    d2 = (proj**2).sum(axis=1, keepdims=True) - proj**2  # distance from each axis
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(d2 > 0, d2 / f2, 0.0)
    return (1.0 + ratio.sum(axis=1) / 3.0) / x.shape[0]


def predicted_tre(fiducials, targets, fle_mm: float = DEFAULT_FLE_MM) -> np.ndarray:
    """Predicted RMS TRE (mm) at each target: sqrt of Eq. 46.  targets: (3,) or (M, 3)."""
    _check_fle(fle_mm)
    out = fle_mm * np.sqrt(tre_factor(fiducials, targets))
    return out if np.ndim(targets) > 1 else out[0]


def fle_from_fre(fre_mm: float, n: int) -> float:
    """RMS FLE estimated from an observed FRE: <FRE^2> = (1 - 2/N) <FLE^2> (FWM 1998, Eq. 10)."""
    if n < 3:
        raise ValueError(f"FLE from FRE needs at least 3 landmarks, got {n}")
    return float(fre_mm) / np.sqrt(1.0 - 2.0 / n)


def worst_tre_within(fiducials, radius_mm: float, fle_mm: float = DEFAULT_FLE_MM) -> float:
    """Largest predicted RMS TRE on a sphere of radius_mm around the fiducial centroid.

    With the target at distance R along unit u, sum_k d_k^2/f_k^2 = R^2 sum_k (1-u_k^2)/f_k^2,
    largest for u along the axis with the largest f_k.
    """
    _check_fle(fle_mm)
    x = np.asarray(fiducials, dtype=float)
    _, _, f2 = principal_axes(x)
    if np.any(f2 <= 0):
        return float("inf")
    s = (1.0 / f2).sum() - 1.0 / f2.max()
    return float(fle_mm * np.sqrt((1.0 + radius_mm**2 * s / 3.0) / x.shape[0]))


def simulate_tre(fiducials, targets, fle_mm: float = DEFAULT_FLE_MM, trials: int = 2000,
                 seed: int = 0) -> np.ndarray:
    """Monte-Carlo RMS TRE (mm) at each target.

    Each trial adds isotropic Gaussian noise of 3-D RMS fle_mm (per-axis sigma fle/sqrt 3) to
    the fiducials, fits the rigid transform back onto the true positions (Arun), and measures
    the displacement of each target.
    """
    _check_fle(fle_mm)
    x = np.asarray(fiducials, dtype=float)
    r = np.atleast_2d(np.asarray(targets, dtype=float))
    rng = np.random.default_rng(seed)
    noisy = x + rng.normal(scale=fle_mm / np.sqrt(3.0), size=(trials,) + x.shape)
    rot, t, _, _ = rigid_fit(np.broadcast_to(x, noisy.shape), noisy)
    moved = r @ np.swapaxes(rot, -1, -2) + t[:, None, :]
    out = np.sqrt(((moved - r) ** 2).sum(axis=-1).mean(axis=0))
    return out if np.ndim(targets) > 1 else out[0]


def _check_fle(fle_mm: float) -> None:
    if not np.isfinite(fle_mm) or fle_mm <= 0:
        raise ValueError(f"FLE must be a positive number of mm, got {fle_mm}")
