"""Registration on a real head's shape: hair, landmarks that disagree, and no dead ends.

`register_head_shape` refines a landmark fit with digitised head points the way they are on
a real person:

1. Regions.  Each point is placed in the head frame of the image landmarks (through the
   landmark fit) and labelled by where it is (face, forehead, top, back, left, right) and
   whether it is over hair (`digitisation.hair_mask`, hairline 60 mm above the nasion)
   unless the operator marked it (`on_hair`).  Points over hair share one unknown lift l >= 0
   (EEG electrodes, group 2, another), fitted with the pose (`surface.refine_on_surface`,
   `lift_groups`): the forehead, face and ears carry none and pin the head.  Points in the
   band where hairlines vary (40-80 mm above the nasion at the front) are then given to the
   group their residual fits better, and the fit is run again.  Region balancing keeps one
   densely sampled patch from outvoting the rest; Tukey weights drop strays.
2. Start.  The fit starts from the landmark fit and from it turned 15 deg about each axis
   through the points' centroid (7 starts, a short robust fit from each; the lowest robust
   cost wins), so one badly touched ear, which tilts the landmark fit, does not trap ICP.
3. Shape alone first: the pose the head shape gives without any landmark.  A shape that cannot
   belong to this head is refused (`registration.headshape_check`): its median distance from the
   skin beyond what the noisiest real digitisation shows (`max_scatter_mm`), or a misfit that is
   coherent over the head (a different head's shape) well beyond the skin model's own error,
   or under `MIN_INLIER_FRACTION` of the points kept.
4. Diagnosis (`diagnosis.diagnose`): each touched landmark against where the shape puts it.
5. The answer: the shape fit jointly with the landmarks chosen by `use_landmarks` ("auto":
   those the diagnosis does not name; "all"; "none"; or names, e.g. ("nasion",)), each
   weighted by its own FLE, or by its distance from where the shape puts it when that is
   larger (`_landmark_weights`), the points by the scatter the shape fit measured
   (`_scatter`: hair scatters a pointer as much as its own noise; weighted by the pointer
   noise alone the points outvoted well-touched landmarks, and at 5 mm of hair one colin27
   trial in 20 came out worse than the landmarks alone).  A change from the landmark fit beyond the bound is reported
   with the diagnosis (on_exceed="diagnose", the default), refused ("raise") or clipped.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
import trimesh

from stimnav.registration import frames
from stimnav.registration.diagnosis import SHAPE_ERROR_MM, LandmarkDisagreement, diagnose, landmark_fle, landmark_offsets
from stimnav.registration.digitisation import head_frame
from stimnav.registration.digitisation import hair_mask
from stimnav.registration.errors import RegistrationWarning, SurfaceRefinementError
from stimnav.registration.headshape_check import MAX_SCATTER_MM, check_belongs, check_near_landmarks, check_size
from stimnav.registration.skin_index import SkinIndex, skin_index
from stimnav.registration.surface import SurfaceRefinement, refine_on_surface, require_points

BARE, HAIR, CAP = 0, 1, 2
HAIRLINE_MM = 60.0  # assumed forehead hairline above the nasion (adults: ~50-70 mm)
HAIRLINE_BAND_MM = (40.0, 80.0)  # front points in this band are assigned by their residual
START_TURN_DEG = 15.0
START_ITERATIONS = 12
REGION_NAMES = ("face", "forehead", "top", "back", "left", "right")


@dataclass(frozen=True)
class HeadShapeRegistration:
    refinement: SurfaceRefinement  # the answer (refined image_from_tracker and its statistics)
    shape_only: SurfaceRefinement  # the head shape alone (no landmark in the fit)
    lift_mm: float  # estimated hair lift (NaN when no point is over hair)
    cap_lift_mm: float  # estimated electrode height (NaN without electrodes)
    groups: np.ndarray  # (N,) BARE / HAIR / CAP per point, as fitted
    regions: tuple[str, ...]  # (N,) where each point is
    diagnosis: tuple[LandmarkDisagreement, ...]
    landmarks_used: tuple[str, ...]
    warnings: tuple[str, ...]


def scalp_regions(points_image, image_landmarks) -> tuple[str, ...]:
    """Where each point is on the head: face, forehead, top, back, left or right."""
    h = head_frame(image_landmarks)
    hp = frames.apply(h, np.atleast_2d(points_image))
    nas = frames.apply(h, np.asarray(image_landmarks["nasion"], float))
    out = []
    for x, y, z in hp:
        if z > 110:
            out.append("top")
        elif y > nas[1] - 45 and abs(x) < 55:
            out.append("face" if z < nas[2] + 15 else "forehead")
        elif y < -40:
            out.append("back")
        else:
            out.append("right" if x > 0 else "left")
    return tuple(out)


def hair_groups(points_image, image_landmarks, on_hair=None) -> np.ndarray:
    """BARE / HAIR per point: the operator's marks when given, else the region rule."""
    if on_hair is not None:
        flags = np.asarray(on_hair, dtype=bool)
        if flags.shape != (len(points_image),):
            raise SurfaceRefinementError(f"on_hair must give one flag per head point ({len(points_image)}), got {flags.shape}")
        return np.where(flags, HAIR, BARE)
    return np.where(hair_mask(points_image, image_landmarks, HAIRLINE_MM), HAIR, BARE)


def register_head_shape(image_from_tracker, points_tracker, skin, image_landmarks, tracker_landmarks=None, *,
                        on_hair=None, electrodes_tracker=None, use_landmarks="auto", fle_mm=None,
                        point_noise_mm: float = 1.0, max_translation_mm: float = 10.0,
                        max_rotation_deg: float = 10.0, on_exceed: str = "diagnose",
                        max_scatter_mm: float = MAX_SCATTER_MM) -> HeadShapeRegistration:
    """Hair-aware, robust head-shape registration with a diagnosis; see the module doc.

    image_from_tracker: the landmark fit.  points_tracker (N, 3): head points; electrodes_tracker
    (M, 3): EEG electrode positions (their own lift).  image_landmarks / tracker_landmarks:
    name -> xyz (image needs nasion, lpa, rpa).  fle_mm: name -> 3-D RMS FLE (default
    `diagnosis.landmark_fle`).  on_hair: (N,) operator flags, or None for the region rule.
    max_scatter_mm: the largest point-to-skin scatter (SD along the normal, mm) a digitisation of
    this head may show before the head shape is refused (`headshape_check`).
    """
    if on_exceed not in ("diagnose", "raise", "clip"):
        raise ValueError(f"on_exceed must be 'diagnose', 'raise' or 'clip', got {on_exceed!r}")
    missing = [k for k in ("nasion", "lpa", "rpa") if k not in image_landmarks]
    if missing:
        raise SurfaceRefinementError(f"head-shape registration needs image landmarks {', '.join(missing)} "
                                     "(to know which points are on the face and which over hair)")
    start = np.asarray(image_from_tracker, dtype=float)
    pts = np.asarray(points_tracker, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise SurfaceRefinementError(f"head points must be an (N, 3) array of mm, got shape {pts.shape}")
    elec = np.zeros((0, 3)) if electrodes_tracker is None else np.asarray(electrodes_tracker, float).reshape(-1, 3)
    allp = np.vstack([pts, elec])
    index = skin if isinstance(skin, SkinIndex) else skin_index(skin if isinstance(skin, trimesh.Trimesh) else _bad_skin(skin))

    require_points(allp)  # too few to say anything, their size included
    check_size(allp, index.points)
    p_image = frames.apply(start, allp)
    groups = np.concatenate([hair_groups(p_image[: len(pts)], image_landmarks, on_hair),
                             np.full(len(elec), CAP)])
    regions = scalp_regions(p_image, image_landmarks)
    common = dict(point_noise_mm=point_noise_mm, balance=np.array(regions), max_translation_mm=np.inf,
                  max_rotation_deg=np.inf, on_exceed="clip")

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        best = _best_start(start, allp, index, _compact(groups), common)
        shape = refine_on_surface(best, allp, index, lift_groups=_compact(groups), **common)
        if on_hair is None:  # the hairline band: bare or hair, by which fits better
            groups = _reassign_band(shape, allp, groups, image_landmarks)
            shape = refine_on_surface(shape.refined, allp, index, lift_groups=_compact(groups), **common)
    check_belongs(shape, frames.apply(shape.refined, allp), max(max_scatter_mm, point_noise_mm / np.sqrt(3.0)))

    fle = landmark_fle(fle_mm)
    touched = [k for k in (tracker_landmarks or {}) if k in image_landmarks]
    predicted = dict(zip(touched, np.atleast_1d(shape.predicted_tre(np.array([image_landmarks[k] for k in touched], float)))
                         if touched else []))
    diag = diagnose(shape.refined, image_landmarks, tracker_landmarks or {}, fle, shape_error_mm=predicted)
    if use_landmarks != "none":
        from stimnav.registration.surface import _change

        moved = _change(shape.refined @ frames.invert(start), frames.apply(start, allp).mean(axis=0))
        check_near_landmarks(moved, touched, {d.name for d in diag})
    used = _landmarks_used(use_landmarks, tracker_landmarks or {}, image_landmarks, diag)
    notes = list(d.message for d in diag)
    if used:
        pairs = (np.array([image_landmarks[k] for k in used], float),
                 np.array([tracker_landmarks[k] for k in used], float))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            final = refine_on_surface(shape.refined, allp, index, lift_groups=_compact(groups), landmarks=pairs,
                                      fle_mm=_landmark_weights(shape, used, fle, image_landmarks, tracker_landmarks),
                                      **dict(common, point_noise_mm=_scatter(shape, point_noise_mm)))
    else:
        final = shape
    final = _rebase(final, start, max_translation_mm, max_rotation_deg, on_exceed, bool(diag), notes, index, allp)
    notes = list(dict.fromkeys(notes + [w for w in final.warnings if "barely constrain" in w]))
    for n in notes:
        warnings.warn(n, RegistrationWarning, stacklevel=2)
    lifts = dict(zip(_group_ids(groups), final.lift_mm))
    return HeadShapeRegistration(
        refinement=final, shape_only=shape,
        lift_mm=float(lifts.get(HAIR, np.nan)), cap_lift_mm=float(lifts.get(CAP, np.nan)),
        groups=groups, regions=regions, diagnosis=tuple(diag), landmarks_used=tuple(used), warnings=tuple(notes))


def _bad_skin(skin):
    raise SurfaceRefinementError(f"skin must be a trimesh.Trimesh or SkinIndex, got {type(skin).__name__}")


def _group_ids(groups: np.ndarray) -> list[int]:
    return [g for g in (HAIR, CAP) if np.any(groups == g)]


def _compact(groups: np.ndarray) -> np.ndarray:
    """Group labels renumbered 0, 1, 2... over the groups present (0 stays bare skin)."""
    out = np.zeros(len(groups), dtype=int)
    for i, g in enumerate(_group_ids(groups), start=1):
        out[groups == g] = i
    return out


def _cost(res: SurfaceRefinement, scale_mm: float = 1.0) -> float:
    """Robust cost of a fit: mean Tukey loss of the residuals at a common scale (mm)."""
    u = np.clip(np.abs(res.residuals_mm) / (4.685 * scale_mm), 0, 1)
    return float(np.mean(1 - (1 - u**2) ** 3))


def _best_start(start, pts, index, groups, common) -> np.ndarray:
    c = frames.apply(start, pts).mean(axis=0)
    candidates = [start]
    for axis in np.eye(3):
        for sign in (-1, 1):
            rot = frames.axis_angle(axis, sign * np.radians(START_TURN_DEG))
            candidates.append(frames.make_pose(rot, c - rot @ c) @ start)
    fits = [refine_on_surface(s, pts, index, lift_groups=groups, max_iterations=START_ITERATIONS, **common)
            for s in candidates]
    # One scale for all candidates, the scatter the points show (at least 1 mm): at a fixed 1 mm a
    # real digitiser's 2-5 mm scatter saturates every point's loss, and the costs no longer tell
    # the right basin from one 15 deg off.
    scale = max(1.0, float(np.median([1.4826 * np.median(np.abs(f.residuals_mm)) for f in fits])))
    costs = [_cost(f, scale) for f in fits]
    best = int(np.argmin(costs))
    # A turned start wins only by more than the costs' sampling error (2 SE of the mean loss
    # difference, paired over the points): at 5 mm of scatter two basins 15 deg apart can fit
    # equally well, and then the landmark fit's own basin is the better bet.
    diff = _losses(fits[0], scale) - _losses(fits[best], scale)
    if best and diff.mean() < 2.0 * diff.std() / np.sqrt(len(diff)):
        best = 0
    return fits[best].refined


def _losses(res: SurfaceRefinement, scale_mm: float) -> np.ndarray:
    u = np.clip(np.abs(res.residuals_mm) / (4.685 * scale_mm), 0, 1)
    return 1 - (1 - u**2) ** 3


def _reassign_band(res: SurfaceRefinement, pts, groups, image_landmarks) -> np.ndarray:
    h = head_frame(image_landmarks)
    hp = frames.apply(h @ res.refined, pts)
    nas = frames.apply(h, np.asarray(image_landmarks["nasion"], float))
    rise = hp[:, 2] - nas[2]
    band = (groups != CAP) & (hp[:, 1] > nas[1] - 60) & (rise > HAIRLINE_BAND_MM[0]) & (rise < HAIRLINE_BAND_MM[1])
    lift = dict(zip(_group_ids(groups), res.lift_mm)).get(HAIR, 0.0)
    raw = res.residuals_mm + np.where(groups == HAIR, lift, 0.0)  # offset from the skin itself
    out = groups.copy()
    out[band] = np.where(np.abs(raw[band] - lift) < np.abs(raw[band]), HAIR, BARE)
    if not np.any(out == BARE):
        return groups
    return out


def _landmark_weights(shape: SurfaceRefinement, used, fle: dict, image_landmarks, tracker_landmarks) -> np.ndarray:
    """Per used landmark, the FLE (mm) the joint fit weights it by: its own, or more when the shape disagrees.

    A landmark the head shape puts farther off than its expected error, hypot(FLE, the shape
    pose's error), is trusted only as far as that distance (its FLE scaled by the ratio): one
    ear touched 10 mm off, or a nasion 4 mm off, inside the diagnosis's 2.5 x tolerance,
    otherwise pulls the fit by millimetres.  Only the touched landmarks and the shape fit are
    used.
    """
    base = np.array([fle.get(k, fle["default"]) for k in used], dtype=float)
    off = landmark_offsets(shape.refined, image_landmarks, {k: tracker_landmarks[k] for k in used})
    ratio = np.array([off[k] for k in used]) / np.hypot(base, SHAPE_ERROR_MM)
    return base * np.maximum(1.0, ratio)


def _scatter(res: SurfaceRefinement, nominal_mm: float) -> float:
    """3-D RMS scatter of the points about the skin as the shape fit measured it, at least the nominal.

    Hair adds its own scatter (the layer under the pointer varies from stroke to stroke: at
    5 mm of hair about as much again as the pointer's), so the nominal pointer noise would
    weight the points several times too heavily against the landmarks in the joint fit.  One
    pooled figure over the inliers: split by group, its sampling error (~30 points each) costs
    more than it gains.
    """
    keep = np.ones(len(res.residuals_mm), bool)
    keep[list(res.outliers)] = False
    if keep.sum() < 16:
        return float(nominal_mm)
    dof = keep.sum() - 6 - len(res.lift_mm)  # the residuals of a fit of 6 + lifts parameters
    return max(float(nominal_mm), float(np.sqrt(3.0 * np.sum(res.residuals_mm[keep] ** 2) / dof)))


def _landmarks_used(use, tracker_landmarks, image_landmarks, diag) -> list[str]:
    have = [k for k in tracker_landmarks if k in image_landmarks]
    if isinstance(use, str):
        if use == "auto":
            bad = {d.name for d in diag}
            return [k for k in have if k not in bad]
        if use == "all":
            return have
        if use == "none":
            return []
        use = [u.strip() for u in use.split(",") if u.strip()]
    unknown = [k for k in use if k not in have]
    if unknown:
        raise SurfaceRefinementError(f"landmark(s) {', '.join(unknown)} were not touched (have: {', '.join(have) or 'none'}): "
                                     "name touched landmarks, or 'none'")
    return list(use)


def _rebase(res: SurfaceRefinement, start, max_mm, max_deg, on_exceed, diagnosed: bool, notes: list,
            index, pts) -> SurfaceRefinement:
    """The result measured from the landmark fit, with the bound applied as asked."""
    from dataclasses import replace

    from stimnav.registration.surface import _change, _clip

    delta = res.refined @ frames.invert(start)
    p0 = frames.apply(start, pts)
    c = p0.mean(axis=0)  # the change is measured about the points' centroid under the landmark fit
    mm, deg = _change(delta, c)
    clipped = False
    if mm > max_mm or deg > max_deg:
        text = (f"the head shape moves the landmark registration by {mm:.1f} mm / {deg:.1f} deg, beyond the bound "
                f"{max_mm:g} mm / {max_deg:g} deg")
        if on_exceed == "raise":
            raise SurfaceRefinementError(text + (": see the diagnosis, touch the named landmark again" if diagnosed
                                                 else ": check the landmarks and the subject, or raise the bound"))
        if on_exceed == "clip":
            delta = _clip(delta, c, max_mm, max_deg)
            mm, deg = _change(delta, c)
            clipped = True
            notes.append(text + "; clipped to the bound")
        else:
            notes.append(text + ("; the landmarks disagree with the head shape (see the diagnosis)" if diagnosed
                                 else "; check the landmarks"))
    d0 = index.signed_distance(p0)
    extra = {}
    if clipped:  # the statistics of the clipped transform, not of the fit it was cut from
        d1 = index.signed_distance(frames.apply(delta, p0))
        extra = dict(rms_after_mm=float(np.sqrt(np.mean(d1**2))), residuals_mm=d1, converged=False)
    return replace(res, initial=start, refined=delta @ start, change_mm=mm, change_deg=deg, clipped=clipped,
                   rms_before_mm=float(np.sqrt(np.mean(d0**2))), **extra)

