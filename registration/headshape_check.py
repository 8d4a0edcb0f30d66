"""Can this head shape belong to this head?  The refusal of `registration.headshape`, from the model.

A real digitisation lies 2-5 mm (SD along the normal) from a T1-derived skin, with a tail of
points up to 30 mm off (neck, ears, a slipped pointer), points below the image's field of view,
and a skin model itself 0.5-1 mm off (`digitisation_model.REAL_SESSION`; MNE's sample subject:
139 Polhemus points a median 1.97 mm, p90 4.9 mm, max 31 mm from the skin under the lab's
expert transform).  An RMS threshold tuned on a 1 mm pointer refused that set.  Two tests, both
on the shape-only fit, derived from that model:

1. Too far: the median |distance| (robust to a tail of up to half the points) above what the
   noisiest session of the model gives.  With scatter SD s_max, pointer noise, hair spread and
   skin error adding to sigma = sqrt(s_max^2 + EXTRA_VAR_MM2), and a fraction TAIL_FRACTION of
   the points in the tail, the median of |d| is the (1 + 0.5 / (1 - tail)) / 2 quantile of the
   Gaussian part (0.744 sigma at 8 %); its sampling SD over N points is
   1 / (2 f sqrt N) = 0.826 sigma / sqrt N (f the density of |d| there).  Refused beyond
   Z_REFUSE (4) of those SDs: at 5 mm, 139 points, 5.3 mm; 60 points, 6.0 mm.  This is what a
   head shape in another frame or a much larger/smaller head trips.
2. Coherent misfit: a different head's shape is off in patches (a flatter back, another
   forehead), noise is not.  The mean product of the residuals of neighbouring points (4
   nearest within 40 mm, residuals centred and winsorised at 2.5 robust SD) estimates the part
   of the residual variance that neighbours share.  On the right head that share (rho, over the
   residual variance) grows with the scatter (unexplained by independent noise: the hairline
   band's bare/hair assignment and the skin index's point-to-plane distances in creases): on the
   model's right-head trials on the four heads here, ~0.15 at 2.5 mm robust SD, at most 0.30 at 5 mm,
   so the limit is min(RHO_RIGHT, RHO_PER_MM x SD) plus its sampling error 2 / sqrt(pairs); a
   coherent misfit is refused when it is both above that share and larger than the skin model's
   own error can make it (COHERENT_MIN_MM2: (1.5 mm)^2, 2.25 times the variance of a 1 mm skin
   error).  This is what catches a clean head shape of another head or of a sphere.

Before either, the size: a head shape spans the head (the 95th percentile of its points' distance
from their centroid is 0.3-3 times the skin's); a file in cm or m read as mm spans a tenth or a
thousandth of it, and is refused naming the unit option.

What the model does not allow: a different real head of similar size and shape is not told
apart.  Noise-free, the head shape of one real adult head lies a median 1.3-1.9 mm from
another's skin after the best fit (benchmarks/bench_headshape_real.py), closer than a real
session lies to its own skin (2-3.6 mm); at real scatter no statistic of the fit can refuse the
one and pass the other (wrong heads refused in 39 of 120 real-session trials, right ones in 0 of 40).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from stimnav.registration.errors import SurfaceRefinementError

MAX_SCATTER_MM = 5.0  # the largest per-session point-to-skin SD real digitisations show
# pointer noise normal part (1/3 mm^2), skin error (1 mm^2), hair spread and compression (~0.35 mm^2)
EXTRA_VAR_MM2 = 1.7
TAIL_FRACTION = 0.08  # outliers + points below the FOV in REAL_SESSION
Z_REFUSE = 4.0
RHO_RIGHT = 0.30
RHO_PER_MM = 0.06  # ... growing with the scatter: ~0.15 at 2.5 mm robust SD, 0.30 at 5 mm
COHERENT_MIN_MM2 = 2.25
NEIGHBOURS, NEIGHBOUR_MM = 4, 40.0
MIN_INLIER_FRACTION = 0.8


SIZE_RATIO = (0.3, 3.0)
# the shape-only fit this far (mm, deg) from the landmark fit, with at most one landmark agreeing,
# cannot be a pointer's slip: 3-4 times the default bound on what the head shape may move
FAR_FROM_LANDMARKS = (40.0, 30.0)


def check_size(points: np.ndarray, skin_vertices: np.ndarray) -> None:
    """Refuse head points whose spread is not a head's (a unit error), before any fit."""
    def spread(p):
        p = np.asarray(p, float)
        return float(np.percentile(np.linalg.norm(p - np.median(p, axis=0), axis=1), 95))

    ratio = spread(points) / max(spread(skin_vertices), 1e-9)
    if not SIZE_RATIO[0] <= ratio <= SIZE_RATIO[1]:
        raise SurfaceRefinementError(
            f"the head points span {spread(points):.3g} mm, the skin {spread(skin_vertices):.0f} mm ({ratio:.3g} times): "
            "wrong unit (--head-points-unit cm or m for a file in cm or metres), or not a head shape")


def median_limit_mm(n_points: int, max_scatter_mm: float = MAX_SCATTER_MM) -> float:
    """The largest median |distance| (mm) a head shape of n points of this head shows (test 1)."""
    sigma = np.sqrt(max_scatter_mm**2 + EXTRA_VAR_MM2)
    from scipy.stats import norm

    q = norm.ppf((1 + 0.5 / (1 - TAIL_FRACTION)) / 2)
    f = 2 * norm.pdf(q) / sigma
    return float(q * sigma + Z_REFUSE / (2 * f * np.sqrt(max(n_points, 1))))


def coherent_misfit(points_image: np.ndarray, residuals_mm: np.ndarray) -> tuple[float, float, int]:
    """(shared variance C mm^2, its share rho of the residual variance, neighbour pairs) (test 2)."""
    r = np.asarray(residuals_mm, float)
    if len(r) < NEIGHBOURS + 2:
        return 0.0, 0.0, 0
    r = r - np.median(r)
    s = max(1.4826 * np.median(np.abs(r)), 1e-9)
    r = np.clip(r, -2.5 * s, 2.5 * s)
    d, nn = cKDTree(points_image).query(points_image, k=NEIGHBOURS + 1)
    near = d[:, 1:] < NEIGHBOUR_MM
    i = np.repeat(np.arange(len(r)), NEIGHBOURS)[near.ravel()]
    j = nn[:, 1:].ravel()[near.ravel()]
    if len(i) == 0:
        return 0.0, 0.0, 0
    c = float(np.mean(r[i] * r[j]))
    return c, c / float(np.mean(r**2)), int(len(i))


def check_belongs(shape, points_image: np.ndarray, max_scatter_mm: float = MAX_SCATTER_MM) -> dict:
    """Refuse (SurfaceRefinementError) a shape-only fit whose head shape cannot be this head's.

    shape: the `SurfaceRefinement` of the head shape alone; points_image: its points under that
    fit (image mm).  Returns the statistics when it passes.
    """
    res = np.asarray(shape.residuals_mm, float)
    n = len(res)
    keep = np.ones(n, bool)
    keep[list(shape.outliers)] = False
    med = float(np.median(np.abs(res)))
    limit = median_limit_mm(n, max_scatter_mm)
    c, rho, pairs = coherent_misfit(np.asarray(points_image)[keep], res[keep])
    s = 1.4826 * float(np.median(np.abs(res[keep] - np.median(res[keep])))) if keep.any() else 0.0
    rho_limit = min(RHO_RIGHT, RHO_PER_MM * s) + 2.0 / np.sqrt(max(pairs, 1))
    stats = dict(median_mm=med, median_limit_mm=limit, coherent_mm2=c, coherent_share=rho,
                 coherent_share_limit=float(rho_limit), kept=int(keep.sum()), points=n)
    why = None
    if keep.sum() < MIN_INLIER_FRACTION * n:
        why = f"only {keep.sum()} of {n} points within reach of the skin"
    elif not med <= limit:
        why = (f"the points lie a median {med:.1f} mm from the skin after the best fit, beyond the {limit:.1f} mm a "
               f"digitisation of this head shows at up to {max_scatter_mm:g} mm scatter (--max-scatter-mm)")
    elif rho > rho_limit and c > COHERENT_MIN_MM2:
        why = (f"the misfit is coherent over the head ({np.sqrt(c):.1f} mm shared by neighbouring points, "
               f"{rho:.0%} of the residual variance; this head's own skin gives under {rho_limit:.0%}): another head's shape")
    if why:
        raise SurfaceRefinementError(
            f"the head points fit no pose on this skin ({why}): wrong subject, wrong unit (--head-points-unit) "
            "or wrong frame; check --subject and the file")
    return stats


def check_near_landmarks(moved: tuple[float, float], touched, disagreeing: set[str]) -> None:
    """Refuse a head shape that fits only far from where nearly all touched landmarks put the
    head. moved: (mm, deg) from the landmark fit to the shape-only fit; disagreeing: the
    landmarks beyond their tolerance of where the shape puts them."""
    touched = list(touched)
    agree = [k for k in touched if k not in disagreeing]
    if len(touched) >= 3 and len(agree) <= 1 and (moved[0] > FAR_FROM_LANDMARKS[0] or moved[1] > FAR_FROM_LANDMARKS[1]):
        # a landmark touched wrong is named and left out; nearly all of them far from where the
        # shape puts the head, and the shape fitting only a large turn away, is no slip of the
        # pointer but a shape that fits this skin elsewhere (a sphere fits a scalp's top in any turn)
        raise SurfaceRefinementError(
            f"the head points fit no pose on this skin near the landmarks (only {moved[0]:.0f} mm / {moved[1]:.0f} deg "
            f"away, where {len(touched) - len(agree)} of {len(touched)} landmarks are beyond their tolerance): wrong "
            "subject or wrong head-point file; check --subject and the file, or --use-landmarks none to trust the shape")
