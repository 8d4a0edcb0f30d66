"""Focused-ultrasound transducer placement (Kim & Lee 2016, Sec. II and III-D).

The beam of a single-element focused transducer runs along its axis; the -3 dB focal zone
is an ellipsoid about 5 mm wide and 40 mm long at 500 kHz (Sec. II, Fig. 1b). The operator
puts the target at the zone's centroid, or at its near or far edge (Sec. III-D), along a
line of stimulation from an entry point through the target; without an entry the normal
incidence on the scalp "leading to the highest ultrasound transmission" is chosen.

Geometry (all along the beam, from the transducer's radiating face towards the head):
the focal zone centroid ("focus", the tool origin) lies `focal_distance_mm` from the face;
its near/far edges lie `focal_zone_length_mm / 2` before/after it. The skin must lie
between the face and the aim point with a coupling standoff (gel pad, water cone) of
`min_standoff_mm`..`max_standoff_mm` between face and skin: that is the transducer's reach.

Tool frame (`image_from_tool`): origin at the focus, z along the beam (into the head), x
along the handle/cable side at `angle_deg` (convention in `planning.targets.target`).

Incidence angle at a surface: the angle between the beam and the inward patch normal of
that surface over the transducer's aperture (radius `aperture_mm / 2`), where the beam
crosses it; 0 deg is normal incidence.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from scipy.optimize import minimize

from stimnav.planning.placement.coil import solve_contact
from stimnav.planning.placement.scalp import Surface, angle_of, frames, handle_direction

FocusMode = Literal["centroid", "near_edge", "far_edge"]
FOCUS_MODES = ("centroid", "near_edge", "far_edge")


@dataclass(frozen=True)
class TransducerGeometry:
    """Defaults: a 500 kHz single-element focused transducer, 30 mm aperture, focal zone
    5 x 40 mm (Kim & Lee 2016, Fig. 1b), focus 60 mm from the face."""

    frequency_khz: float = 500.0
    focal_distance_mm: float = 60.0
    focal_zone_length_mm: float = 40.0
    focal_zone_width_mm: float = 5.0
    aperture_mm: float = 30.0
    min_standoff_mm: float = 5.0
    max_standoff_mm: float = 50.0

    def __post_init__(self) -> None:
        for k in ("frequency_khz", "focal_distance_mm", "focal_zone_length_mm", "focal_zone_width_mm", "aperture_mm"):
            v = getattr(self, k)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"transducer {k} must be a positive number (got {v})")
        if not (0 <= self.min_standoff_mm <= self.max_standoff_mm):
            raise ValueError("transducer standoff: need 0 <= min_standoff_mm <= max_standoff_mm")

    def aim_offset_mm(self, mode: FocusMode) -> float:
        """Signed distance along the beam from the focus to the point put on the target."""
        if mode not in FOCUS_MODES:
            raise ValueError(f"focus mode {mode!r}: use centroid, near_edge or far_edge")
        return {"centroid": 0.0, "near_edge": -0.5, "far_edge": 0.5}[mode] * self.focal_zone_length_mm

    def reach_mm(self, mode: FocusMode) -> tuple[float, float]:
        """Skin-to-target distances this transducer can serve with the given focus mode."""
        face_to_aim = self.focal_distance_mm + self.aim_offset_mm(mode)
        return max(face_to_aim - self.max_standoff_mm, 0.0), face_to_aim - self.min_standoff_mm


@dataclass
class TransducerPlacement:
    image_from_tool: np.ndarray  # (4, 4)
    entry_mm: np.ndarray  # where the beam axis crosses the skin
    residuals: dict[str, float] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)


def incidence(
    skin: Surface, target_mm: np.ndarray, directions: np.ndarray, radius_mm: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For beams (N, 3) into the head through the target: (incidence_deg, entry points,
    skin-to-target distance). The entry is the first skin crossing outward from the target."""
    d = np.atleast_2d(directions)
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    t = np.broadcast_to(np.asarray(target_mm, float), d.shape)
    hit, dist, tri = skin.first_hit(t, -d, with_faces=True)
    inc = np.full(len(d), 180.0)
    ok = tri >= 0
    if ok.any():
        n = skin.patch_normal(hit[ok], radius_mm)
        inc[ok] = np.degrees(np.arccos(np.clip(-np.einsum("ij,ij->i", n, d[ok]), -1.0, 1.0)))
    return inc, hit, dist


def place_transducer(
    skin: Surface,
    target_mm,
    geometry: TransducerGeometry = TransducerGeometry(),
    *,
    entry_mm=None,
    focus_mode: FocusMode = "centroid",
    angle_deg: float = 0.0,
    skull: Surface | None = None,
    skull_weight: float = 0.0,
) -> TransducerPlacement:
    """Place the transducer so the chosen focal-zone point sits on the target.

    With `entry_mm` the beam runs from it through the target. Without, the beam minimises
    the scalp incidence angle (plus `skull_weight` x the outer-skull incidence, when
    `skull` is given) over all beams whose skin-to-target distance is within reach.
    """
    t = np.asarray(target_mm, float)
    r_ap = geometry.aperture_mm / 2.0
    lo, hi = geometry.reach_mm(focus_mode)
    warnings: list[str] = []
    if entry_mm is not None:
        d = t - np.asarray(entry_mm, float)
        d /= np.linalg.norm(d)
    else:
        d = _best_direction(skin, t, r_ap, lo, hi, skull, skull_weight)
    inc, hit, dist = incidence(skin, t, d[None], r_ap)
    if not np.isfinite(dist[0]):
        raise ValueError("the beam line does not cross the skin: is the target inside the head?")
    skin_to_target = float(dist[0])
    offset = geometry.aim_offset_mm(focus_mode)
    focus = t - offset * d
    n_out = -d
    x = handle_direction(n_out[None], np.radians(angle_deg))[0]
    T = frames(focus[None], d[None], x[None])[0]
    aim = T[:3, 3] + offset * T[:3, 2]
    face = T[:3, 3] - geometry.focal_distance_mm * T[:3, 2]
    res = {
        "incidence_skin_deg": float(inc[0]),
        "skin_to_target_mm": skin_to_target,
        "focus_to_target_mm": float(np.linalg.norm(aim - t)),
        "axis_to_target_mm": float(np.linalg.norm(np.cross(t - T[:3, 3], T[:3, 2]))),
        "standoff_mm": float((hit[0] - face) @ T[:3, 2]),
        "angle_deg": float(np.degrees(angle_of(n_out[None], T[None, :3, 0])[0])),
    }
    if skull is not None:
        inc_s, _, _ = incidence(skull, t, d[None], r_ap)
        res["incidence_skull_deg"] = float(inc_s[0])
    if not (lo - 1e-6 <= skin_to_target <= hi + 1e-6):
        warnings.append(
            f"skin-to-target {skin_to_target:.1f} mm is outside this transducer's reach "
            f"{lo:.1f}-{hi:.1f} mm for focus mode {focus_mode}"
        )
    return TransducerPlacement(T, hit[0], res, warnings)


def _best_direction(skin, t, r_ap, lo, hi, skull, skull_weight) -> np.ndarray:
    """Normal incidence within reach: the patch-normal fixed point (the same problem as
    the coil's axis through the target) when it is within reach; otherwise the best of a
    search over skin vertices within reach, refined continuously."""
    s, n, conv = solve_contact(skin, t[None], r_ap)
    if conv[0] and skull is None:
        depth = float(np.linalg.norm(s[0] - t))
        if lo <= depth <= hi:
            return -n[0]

    def cost(inc_skin, dirs, dist):
        c = inc_skin.copy()
        if skull is not None and skull_weight > 0:
            c = c + skull_weight * incidence(skull, t, dirs, r_ap)[0]
        # beams whose skin crossing is out of reach cost more than any in-reach one
        c[(dist < lo) | (dist > hi) | ~np.isfinite(dist)] += 1000.0
        return c

    v = skin.vertices
    r = np.linalg.norm(v - t, axis=1)
    cand = np.flatnonzero((r >= lo) & (r <= hi))
    if len(cand) == 0:
        raise ValueError(
            f"no scalp point lies {lo:.0f}-{hi:.0f} mm from the target: this transducer cannot reach it "
            "(change the focus mode or the standoff range)"
        )
    dirs = (t - v[cand]) / r[cand, None]
    inc, hit, dist = incidence(skin, t, dirs, r_ap)
    # the entry must be the vertex itself (the first crossing), not a fold in front of it
    first = np.abs(dist - r[cand]) < 0.5
    c = cost(inc, dirs, dist)
    c[~first] += 1000.0
    best = dirs[int(np.argmin(c))]
    if c.min() >= 1000.0:
        raise ValueError("no beam through the target crosses the skin within reach: the target cannot be reached")

    # refine in the tangent plane of the best beam
    e1 = np.cross(best, [1.0, 0.0, 0.0] if abs(best[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(best, e1)

    def f(ab):
        dd = best + ab[0] * e1 + ab[1] * e2
        dd = (dd / np.linalg.norm(dd))[None]
        i, _, di = incidence(skin, t, dd, r_ap)
        return float(cost(i, dd, di)[0])

    opt = minimize(f, np.zeros(2), method="Nelder-Mead", options={"xatol": 1e-4, "fatol": 1e-3, "initial_simplex": [[0, 0], [0.03, 0], [0, 0.03]]})
    if opt.fun <= f(np.zeros(2)):
        dd = best + opt.x[0] * e1 + opt.x[1] * e2
        return dd / np.linalg.norm(dd)
    return best


__all__ = ["FOCUS_MODES", "FocusMode", "TransducerGeometry", "TransducerPlacement", "incidence", "place_transducer"]
