"""Landmark (paired-point) rigid registration with the checks a navigation system needs.

`fit_points(image, tracker)` returns `image_from_tracker`: Arun's SVD fit with Umeyama's
reflection fix (Arun, Huang & Blostein 1987; Umeyama 1991), optionally weighted, with the
pairs matched by landmark name.  Input that would give a wrong answer raises a
`RegistrationError` (a ValueError) naming the problem and the fix; a valid but nearly
degenerate set raises a `RegistrationWarning` and lists it in `result.warnings`.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from typing import Mapping, Sequence, Union

import numpy as np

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
from stimnav.registration.svd_fit import rigid_fit, to_matrix
from stimnav.registration.tre import DEFAULT_FLE_MM, fle_from_fre, predicted_tre, worst_tre_within

Landmarks = Union[Mapping[str, Sequence[float]], tuple[Sequence[str], np.ndarray]]

# sigma2/sigma1 of the centred landmarks: below MIN the set is rejected as collinear,
# below WARN it is accepted with a warning.  For three landmarks 100 mm apart these are
# the third one ~4 mm and ~22 mm off the line through the other two.
MIN_SPREAD_RATIO = 0.05
WARN_SPREAD_RATIO = 0.25
# Radius (mm) around the landmark centroid over which the warning quotes the worst TRE:
# about the distance from a head's landmarks to any cortical target.
WARN_TRE_RADIUS_MM = 100.0


@dataclass(frozen=True)
class PointRegistration:
    """Result of `fit_points`: `a_from_b` maps the b set onto the a set."""

    a_from_b: np.ndarray
    names: tuple[str, ...]
    residuals_mm: dict[str, float]  # |a_from_b @ b_i - a_i| by landmark name
    fre_mm: float  # RMS of the residuals (unweighted, as Localite and InVesalius report)
    spread_ratio: float  # sigma2 / sigma1 of the centred landmarks; 0 = collinear
    fiducials_a: np.ndarray  # (N, 3) landmarks in frame a, in `names` order
    fle_mm: float  # the FLE used for predictions (given, or the default)
    warnings: tuple[str, ...] = field(default=())

    def predicted_tre(self, targets_a, fle_mm: float | None = None) -> np.ndarray:
        """Predicted RMS TRE (mm) at target(s) given in frame a (FWM 1998, Eq. 46)."""
        return predicted_tre(self.fiducials_a, targets_a, self.fle_mm if fle_mm is None else fle_mm)

    def estimated_fle_mm(self) -> float:
        """RMS FLE implied by the observed FRE (FWM 1998, Eq. 10); needs N > 3 to mean much."""
        return fle_from_fre(self.fre_mm, len(self.names))


def fit_points(a: Landmarks, b: Landmarks, weights=None, *, fle_mm: float = DEFAULT_FLE_MM,
               min_spread_ratio: float = MIN_SPREAD_RATIO,
               warn_spread_ratio: float = WARN_SPREAD_RATIO,
               labels: tuple[str, str] = ("first", "second")) -> PointRegistration:
    """Rigid `a_from_b` from landmarks named in both sets (e.g. a = image, b = tracker).

    a, b: dict name -> (x, y, z) mm, or (names, (N, 3) array).  weights: dict name -> w > 0,
    or a sequence in the order of a's names; None for equal weights.  labels name the two
    sets in error messages (e.g. ("image", "tracker")).
    """
    names_a, xa = _landmarks(a, f"{labels[0]} landmark set")
    names_b, xb = _landmarks(b, f"{labels[1]} landmark set")
    _check_names(names_a, names_b, labels)
    order = {n: i for i, n in enumerate(names_b)}
    xb = xb[[order[n] for n in names_a]]
    names = tuple(names_a)
    w = _weights(weights, names)
    n = len(names)
    if n < 3:
        raise TooFewPairsError(
            f"{n} landmark pair(s) ({', '.join(names) or 'none'}); a rigid fit needs at least "
            "3 non-collinear landmarks: digitise more")
    if not np.isfinite(fle_mm) or fle_mm <= 0:
        raise RegistrationError(f"FLE must be a positive number of mm, got {fle_mm}")

    spread = _spread_ratio(xa, xb)
    if spread < min_spread_ratio:
        tre = worst_tre_within(xa, WARN_TRE_RADIUS_MM, fle_mm)
        tre_text = f"{tre:.3g} mm" if np.isfinite(tre) else "unbounded"
        raise CollinearError(
            f"landmarks {', '.join(names)} are nearly collinear (spread ratio {spread:.3g} < "
            f"{min_spread_ratio}; predicted TRE up to {tre_text} within "
            f"{WARN_TRE_RADIUS_MM:.0f} mm of their centroid): add a landmark well off their line")

    rot, t, s, d = rigid_fit(xa, xb, w)
    if d < 0 and _needs_reflection(xa, xb, w, s):
        raise ReflectionError(
            f"landmarks {', '.join(names)} are a mirror image of each other (the best fit is "
            "a reflection): check left/right landmark names and the tracker's handedness")

    m = to_matrix(rot, t)
    res = np.sqrt(((xb @ rot.T + t - xa) ** 2).sum(axis=1))
    notes = []
    if spread < warn_spread_ratio:
        tre = worst_tre_within(xa, WARN_TRE_RADIUS_MM, fle_mm)
        notes.append(
            f"landmarks are close to collinear (spread ratio {spread:.3g} < {warn_spread_ratio}): "
            f"predicted TRE up to {tre:.3g} mm within {WARN_TRE_RADIUS_MM:.0f} mm of their "
            f"centroid at FLE {fle_mm:.3g} mm; add a landmark off their line")
    for note in notes:
        warnings.warn(note, RegistrationWarning, stacklevel=2)
    return PointRegistration(
        a_from_b=m,
        names=names,
        residuals_mm=dict(zip(names, res.tolist())),
        fre_mm=float(np.sqrt((res**2).sum() / n)),
        spread_ratio=float(spread),
        fiducials_a=xa,
        fle_mm=float(fle_mm),
        warnings=tuple(notes),
    )


def _landmarks(x: Landmarks, which: str) -> tuple[list[str], np.ndarray]:
    if isinstance(x, Mapping):
        names = [str(k).strip() for k in x.keys()]
        vals = list(x.values())
    else:
        try:
            names_in, vals = x
        except (TypeError, ValueError):
            raise RegistrationError(
                f"{which} must be a dict name -> xyz or a (names, array) pair"
            ) from None
        names = [str(k).strip() for k in names_in]
    try:
        arr = np.asarray(vals, dtype=float).reshape(-1, 3) if len(vals) else np.zeros((0, 3))
    except (TypeError, ValueError):
        raise RegistrationError(f"{which}: coordinates must be numbers, 3 per landmark") from None
    if arr.shape[0] != len(names):
        raise RegistrationError(
            f"{which} has {len(names)} names but {arr.size} numbers; "
            "give x, y, z for each landmark")
    if not np.isfinite(arr).all():
        bad = [nm for nm, row in zip(names, arr) if not np.all(np.isfinite(row))]
        raise NonFiniteError(f"{which}: NaN or infinite coordinates at {', '.join(bad)}")
    if len(set(names)) != len(names):
        seen, dup = set(), []
        for nm in names:
            if nm in seen and nm not in dup:
                dup.append(nm)
            seen.add(nm)
        raise DuplicateNameError(f"{which} names {', '.join(dup)} more than once: keep one of each")
    return names, arr


def _check_names(names_a: list[str], names_b: list[str], labels: tuple[str, str]) -> None:
    set_a, set_b = set(names_a), set(names_b)
    if set_a == set_b:
        return
    only_a = [n for n in names_a if n not in set_b]
    only_b = [n for n in names_b if n not in set_a]
    if only_a or only_b:
        parts = []
        if only_a:
            parts.append(f"only in the {labels[0]} set: {', '.join(only_a)}")
        if only_b:
            parts.append(f"only in the {labels[1]} set: {', '.join(only_b)}")
        raise NameMismatchError(f"landmark names do not match ({'; '.join(parts)}): use the same names in both")


def _weights(weights, names: tuple[str, ...]) -> np.ndarray | None:
    if weights is None:
        return None
    if isinstance(weights, Mapping):
        missing = [n for n in names if n not in weights]
        if missing:
            raise NameMismatchError(f"no weight for landmark(s) {', '.join(missing)}")
        w = np.array([weights[n] for n in names], dtype=float)
    else:
        w = np.asarray(weights, dtype=float).ravel()
        if w.size != len(names):
            raise RegistrationError(f"{w.size} weights for {len(names)} landmarks: give one per landmark")
    if not np.all(np.isfinite(w)):
        raise NonFiniteError("NaN or infinite landmark weight")
    if np.any(w <= 0):
        raise RegistrationError("landmark weights must be > 0: leave a landmark out instead of weighting it 0")
    return w


def _spread_ratio(*sets: np.ndarray) -> float:
    """Smallest sigma2 / sigma1 of the centred point sets: 0 on a line, larger the better spread."""
    worst = 1.0
    for x in sets:
        sv = np.linalg.svd(x - x.sum(axis=0) / len(x), compute_uv=False)
        worst = min(worst, float(sv[1] / sv[0]) if sv[0] > 0 else 0.0)
    return worst


def _needs_reflection(xa, xb, w, s) -> bool:
    """True when a reflection would fit markedly better than the best rotation.

    Umeyama 1991: the weighted sum of squared residuals is E = |qa|^2 + |qb|^2 - 2 tr(D S),
    so the reflection beats the rotation by 4 s3.  With coplanar points s3 ~ 0 and both fit
    equally well (e.g. any 3 landmarks): no reflection is needed there.  We call it a mirror
    image when the rotation leaves at least 4x the squared error of the reflection.
    """
    # same scale as the kernel's H: plain sums unweighted, normalised weights otherwise
    ww = np.ones(len(xa)) if w is None else w / w.sum()
    ca, cb = ww @ xa / ww.sum(), ww @ xb / ww.sum()
    total = ww @ ((xa - ca) ** 2).sum(1) + ww @ ((xb - cb) ** 2).sum(1)
    e_rot = total - 2.0 * (s[0] + s[1] - s[2])
    e_ref = max(total - 2.0 * (s[0] + s[1] + s[2]), 0.0)
    if s[2] <= 1e-9 * s[0]:
        return False
    return e_rot > 4.0 * e_ref
