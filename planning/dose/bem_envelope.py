"""The brain/CSF boundary of a four-compartment BEM head, made from the cortex the field is read on.

On Colin 27 and built heads the cortex is the GM/CSF (pial) surface itself; a decimated copy of
it cannot bound a compartment without read-out points on both sides of a charged sheet. As
Stenroos & Koponen (NeuroImage 2019, "Real-time computation of the TMS-induced electric field in
a realistic head model": brain, CSF, skull, scalp) do, the brain compartment is bounded instead by
a closed, smooth envelope of the cortex (the sulci filled): the cortex filled, closed
morphologically with a ball of `CLOSING_MM`, grown by `MARGIN_MM` so every read-out point lies
inside it with a margin, and clipped to stay `GAP_MM` inside the inner skull; between the
envelope and the inner skull is CSF. All on a `PITCH_MM` voxel grid with exact Euclidean distance
transforms (scipy.ndimage), meshed by marching cubes (scikit-image), smoothed and decimated.

Where the inner skull (carried over from Colin 27 on a built head) comes closer to the cortex
than MARGIN_MM + GAP_MM, the clip wins: the envelope keeps GAP_MM from the skull, and margin and
gap shrink together down to MIN_MM; a cortical point still closer to the inner skull than
2 MIN_MM is left in the CSF layer (its field is the CSF's: `Envelope.csf_points` counts them).
Only a cortex that is not inside the inner skull cannot be handled (BemError).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh
from scipy import ndimage

from stimnav.registration.mesh_distance import closest_point

PITCH_MM = 1.0
CLOSING_MM = 6.0  # fills sulci narrower than ~12 mm (the sulcal CSF becomes part of the brain compartment)
MARGIN_MM = 2.0  # envelope beyond the cortex
GAP_MM = 2.0  # envelope inside the inner skull
MIN_MM = 0.75  # the least margin / gap kept where the skull is close
INFLATE_MM = 1.0  # the decimated envelope moved out by up to this (its chords cut the convex parts)
VERSION = 2  # of the recipe: part of the BEM cache key (2: inflated after decimation)


@dataclass
class Envelope:
    mesh: trimesh.Trimesh  # outward, closed, decimated
    min_margin_mm: float  # least distance of an enclosed cortical point to the envelope
    min_gap_mm: float  # least distance of an envelope vertex inside the inner skull
    csf_points: int  # cortical points left outside the envelope (in the CSF layer)


def _filled(mesh: trimesh.Trimesh, origin: np.ndarray, shape: tuple, h: float, strict: bool = False) -> np.ndarray:
    """Voxels inside or on a closed surface: its surface sampled at < h/2, marked, one voxel
    thickened (no pinholes), holes filled; with `strict` without the thickened shell (only
    voxels wholly inside: what the skull's side needs, conservatively)."""
    area = float(mesh.area)
    pts = trimesh.sample.sample_surface(mesh, int(8 * area / h**2) + 1000, seed=0)[0]
    pts = np.vstack([pts, mesh.vertices])
    ijk = np.clip(np.round((pts - origin) / h).astype(int), 0, np.array(shape) - 1)
    surf = np.zeros(shape, bool)
    surf[ijk[:, 0], ijk[:, 1], ijk[:, 2]] = True
    surf = ndimage.binary_dilation(surf, iterations=1)
    full = ndimage.binary_fill_holes(surf)
    return full & ~surf if strict else full


def _distance_outside(mask: np.ndarray, h: float) -> np.ndarray:
    """Distance (mm) of every voxel outside `mask` to it (0 inside)."""
    return ndimage.distance_transform_edt(~mask, sampling=h)


def _distance_inside(mask: np.ndarray, h: float) -> np.ndarray:
    return ndimage.distance_transform_edt(mask, sampling=h)


def make_envelope(cortex: trimesh.Trimesh, inner_skull: trimesh.Trimesh, faces: int = 1280) -> Envelope:
    from stimnav.planning.dose.bem_head import BemError, _outward, _winding_number
    from stimnav.planning.subject.skin_from_t1 import decimate

    h = PITCH_MM
    cx = np.asarray(cortex.vertices, float)
    sv, sf = np.asarray(inner_skull.vertices, float), np.asarray(inner_skull.faces)
    w = _winding_number(cx, sv, sf)
    if np.any(w < 0.5):
        raise BemError(f"{int((w < 0.5).sum())} cortex points lie outside the inner skull: no brain/CSF boundary can "
                       "lie between them; fix the meshes (or rebuild the subject), or use --model sphere")
    lo = np.minimum(sv.min(0), cx.min(0)) - 4 * h - CLOSING_MM
    hi = np.maximum(sv.max(0), cx.max(0)) + 4 * h + CLOSING_MM
    shape = tuple(int(x) for x in np.ceil((hi - lo) / h) + 1)
    solid = _filled(cortex, lo, shape, h)
    # closing: grow by CLOSING_MM, shrink back by CLOSING_MM (exact distances)
    grown = _distance_outside(solid, h) <= CLOSING_MM
    closed = _distance_inside(grown, h) > CLOSING_MM
    closed |= solid
    skull_depth = _distance_inside(_filled(inner_skull, lo, shape, h, strict=True), h)  # mm inside the inner skull
    d_cortex = _distance_outside(closed, h)
    # margin and gap shrink together where the skull is close: a voxel joins the envelope when it
    # is within MARGIN of the closed cortex and GAP inside the skull, or (near the skull) within
    # t of the cortex and t inside the skull, t >= MIN_MM
    t = np.clip(0.5 * (d_cortex + skull_depth), MIN_MM, None)
    env = ((d_cortex <= MARGIN_MM) & (skull_depth >= GAP_MM)) | ((d_cortex <= np.minimum(t, MARGIN_MM))
                                                                   & (skull_depth >= np.minimum(t, GAP_MM)))
    env &= skull_depth >= MIN_MM
    lab, k = ndimage.label(env)
    if k > 1:
        env = lab == (1 + int(np.argmax(ndimage.sum(env, lab, range(1, k + 1)))))
    env = ndimage.binary_fill_holes(env)
    from skimage.measure import marching_cubes

    vol = ndimage.gaussian_filter(env.astype(np.float32), 0.7)
    # the smoothed level set sits a little inside the voxels' boundary on convex parts: level 0.45
    v, f, _, _ = marching_cubes(np.pad(vol, 1), 0.45, spacing=(h, h, h))
    m = trimesh.Trimesh(v - h + lo, f, process=True)
    m = _outward(m)
    trimesh.smoothing.filter_taubin(m, iterations=10)
    m = _outward(decimate(m, faces))
    if not m.is_watertight or m.body_count != 1:
        raise BemError("the brain envelope made from the cortex is not one closed surface: check the cortex mesh, "
                       "or use --model sphere")
    # decimation's flat triangles cut the envelope's convex parts (up to ~3 mm at a temporal pole):
    # move each vertex out along its normal by up to INFLATE_MM, as far as the skull leaves room
    gap = _surface_distance(inner_skull, m.vertices)
    wv = _winding_number(np.asarray(m.vertices), sv, sf)
    push = np.where(wv > 0.5, np.clip(gap - MIN_MM, 0.0, INFLATE_MM), 0.0)
    m = trimesh.Trimesh(np.asarray(m.vertices) + push[:, None] * np.asarray(m.vertex_normals), m.faces, process=False)
    # keep the envelope inside the skull where decimation moved a vertex out
    gap = _surface_distance(inner_skull, m.vertices)
    wv = _winding_number(np.asarray(m.vertices), sv, sf)
    bad = (wv < 0.5) | (gap < 0.5 * MIN_MM)
    if bad.any():
        c = np.asarray(m.vertices).mean(0)
        v = np.asarray(m.vertices).copy()
        v[bad] = c + (v[bad] - c) * 0.98
        m = trimesh.Trimesh(v, m.faces, process=False)
        gap = _surface_distance(inner_skull, m.vertices)
        wv = _winding_number(np.asarray(m.vertices), sv, sf)
        if np.any(wv < 0.5):
            raise BemError("the brain envelope cannot be kept inside the inner skull: the inner skull is too close "
                           "to the cortex; fix the meshes, or use --model sphere")
    inside = _winding_number(cx, np.asarray(m.vertices), np.asarray(m.faces)) > 0.5
    margin = _surface_distance(m, cx[inside])
    return Envelope(m, float(margin.min()) if inside.any() else 0.0, float(gap.min()), int((~inside).sum()))


def _surface_distance(mesh: trimesh.Trimesh, points: np.ndarray) -> np.ndarray:
    """Unsigned distance (mm) of points to a surface (closest point on its triangles)."""
    if len(points) == 0:
        return np.zeros(0)
    _, d, _ = closest_point(mesh, np.asarray(points, float))
    return d


__all__ = ["Envelope", "make_envelope", "CLOSING_MM", "MARGIN_MM", "GAP_MM", "MIN_MM"]
