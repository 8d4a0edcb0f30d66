"""Which landmark disagrees with the head shape, by how much, and what to do about it.

The head shape alone (the scalp points fitted without any landmark) puts each landmark
somewhere: T_shape @ touched_k.  A touched landmark farther than `tolerance_mm` from its
image position there was touched (or marked in the image) somewhere else.  Tolerances are
2.5 x the landmark's own FLE combined with the shape pose's error at it (3-D RMS, in
quadrature; nasion 6 mm, ears 13 mm): a Gaussian error exceeds that with probability 3e-4
(chi, 3 dof), so a named landmark is almost surely wrong (the factor of
surface.LANDMARK_WARN_FLE).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stimnav.registration import frames

# 3-D RMS definition + pointer error of a touched landmark (mm): the nasion is a sharp
# notch, the ear points (tragus / preauricular) are ambiguous by several mm.
DEFAULT_FLE_MM = {"nasion": 2.0, "lpa": 5.0, "rpa": 5.0, "inion": 4.0, "vertex": 4.0, "default": 4.0}
TOLERANCE_FLE = 2.5
SHAPE_ERROR_MM = 1.5  # 3-D RMS error of the head-shape pose at a landmark, added in quadrature
SPOKEN = {"nasion": "nasion", "lpa": "left ear landmark (lpa)", "rpa": "right ear landmark (rpa)",
          "inion": "inion", "vertex": "vertex"}


@dataclass(frozen=True)
class LandmarkDisagreement:
    name: str
    off_mm: float  # |T_shape @ touched - image landmark|
    tolerance_mm: float
    message: str
    alternative: str = "nasion"  # use_landmarks of the offered alternative: "nasion", or "none"

    def as_dict(self) -> dict:
        return {"landmark": self.name, "off_mm": self.off_mm, "tolerance_mm": self.tolerance_mm,
                "message": self.message, "alternative": {"use_landmarks": self.alternative}}


def landmark_fle(fle_mm=None) -> dict:
    """name -> FLE (mm): the defaults, overridden by fle_mm (a dict, or one number for all)."""
    out = dict(DEFAULT_FLE_MM)
    if fle_mm is None:
        return out
    if isinstance(fle_mm, dict):
        out.update({k: float(v) for k, v in fle_mm.items()})
        return out
    return {k: float(fle_mm) for k in out}


def landmark_offsets(image_from_tracker, image_landmarks, tracker_landmarks) -> dict:
    """name -> distance (mm) between where the transform puts the touched landmark and the image one."""
    return {k: float(np.linalg.norm(frames.apply(image_from_tracker, np.asarray(v, float)) - np.asarray(image_landmarks[k], float)))
            for k, v in tracker_landmarks.items() if k in image_landmarks}


def diagnose(shape_image_from_tracker, image_landmarks, tracker_landmarks, fle=None,
             shape_error_mm: dict | None = None) -> list[LandmarkDisagreement]:
    """Landmarks the head shape disagrees with, worst first (empty when all agree).

    shape_error_mm: name -> the shape pose's predicted error at that landmark (its covariance),
    used where larger than SHAPE_ERROR_MM: a real digitiser's 2-5 mm scatter leaves the shape pose
    3-5 mm uncertain at the landmarks, and a tolerance for 1.5 mm named good landmarks.
    """
    fle = landmark_fle(fle) if not isinstance(fle, dict) or "default" not in fle else fle
    off = landmark_offsets(shape_image_from_tracker, image_landmarks, tracker_landmarks)
    bad = []
    for name, d in sorted(off.items(), key=lambda kv: -kv[1]):
        shape_err = max(SHAPE_ERROR_MM, float((shape_error_mm or {}).get(name, 0.0)))
        tol = TOLERANCE_FLE * float(np.hypot(fle.get(name, fle["default"]), shape_err))
        if d > tol:
            bad.append((name, d, tol))
    out = []
    for name, d, tol in bad:
        alternative = "none" if name == "nasion" or any(b[0] == "nasion" for b in bad) else "nasion"
        fix = ("or register on the head shape alone" if alternative == "none"
               else "or register on the head shape with the nasion only")
        spoken = SPOKEN.get(name, f"landmark {name}")
        out.append(LandmarkDisagreement(
            name, d, tol, f"the {spoken} is {d:.0f} mm from where the head shape puts it "
                          f"(tolerance {tol:.0f} mm): touch it again, {fix}", alternative))
    return out
