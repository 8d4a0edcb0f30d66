"""The subject's own brain surface from their T1: tissue classes inside a template prior, then
the grey-matter/CSF boundary meshed.

The prior is the template's inner skull carried onto the subject by the registration
(planning.subject.mni): inside it lie only CSF, grey and white matter. ANTs Atropos (Avants et al.
2011, Neuroinformatics 9:381) classifies those voxels into three Gaussian classes (k-means
start, no Markov random field); the brain is P(GM) + P(WM), and the grey-matter/CSF
boundary is its 0.65 level (BrainOptions.level: partial volume), meshed with marching cubes
at sub-voxel precision. The result is clipped to the inner skull so the brain never pokes through it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

from stimnav.planning.subject.skin_from_t1 import decimate, largest_component, orient_outward
from stimnav.planning.subject.volume import Volume


class BrainError(ValueError):
    """No brain could be segmented from this T1."""


@dataclass
class BrainOptions:
    work_spacing_mm: float = 1.5  # finer input is resampled to this grid (1 mm T1 -> 1.5 mm)
    classes: int = 3  # CSF, GM, WM (4 splits real scans' grey matter; the brain is the top two)
    opening_vox: int = 1  # cuts thin bridges from the brain to dura and vessels
    prior_erosion_mm: float = 3.0  # the carried BEM inner skull holds dura and sinuses too: shrink it before classifying
    # The iso-level of P(GM) + P(WM) meshed. Above 0.5 because a voxel straddling the pial
    # surface is part grey matter, part sulcal/subarachnoid CSF (and, at the vertex, dura and
    # sinus, which are grey-matter bright in a T1): 0.65 puts the surface where the tissue is
    # mostly brain. Measured on Colin 27 built as a new subject (tests): envelope -> ours median
    # 2.12 mm at 0.5 (with MRF 0.1, opening 2, blur 0.6), 1.45 mm here.
    level: float = 0.65
    # No Markov smoothing of the classes: it drags the thin cortical ribbon's partial-volume
    # voxels to whichever class surrounds them, which is what moved the surface outwards.
    mrf_weight: float = 0.0
    atropos_iterations: int = 5
    skull_margin_vox: int = 1  # the brain stays this many work voxels inside the inner skull
    smoothing_sigma_vox: float = 0.0  # the posterior is smooth already; Taubin smooths the mesh instead
    taubin_iterations: int = 10
    display_faces: int = 30_000


@dataclass
class BrainResult:
    full: trimesh.Trimesh  # full resolution (picking)
    display: trimesh.Trimesh  # decimated (browser)
    work_from_voxel: np.ndarray  # the work grid, image mm
    classes_mean: list[float]  # CSF, GM, WM mean intensity (as given)


def work_grid(volume: Volume, spacing_mm: float) -> tuple[np.ndarray, np.ndarray]:
    """The volume resampled along its own axes to about `spacing_mm` (never finer than it is):
    (data, image_from_work_voxel)."""
    from scipy import ndimage

    zooms = volume.voxel_size_mm
    n = np.array(volume.shape)
    m = np.maximum(2, np.round((n - 1) * zooms / max(spacing_mm, float(zooms.min()))).astype(int) + 1)
    m = np.minimum(m, n)
    if np.all(m == n):
        return volume.data.astype(np.float32), volume.image_from_voxel.copy()
    scale = (n - 1) / (m - 1)
    grid = [np.arange(k) * s for k, s in zip(m, scale)]
    data = ndimage.map_coordinates(volume.data, np.meshgrid(*grid, indexing="ij"), order=1, mode="nearest")
    return data.astype(np.float32), volume.image_from_voxel @ np.diag([*scale, 1.0])


def mesh_mask(mesh: trimesh.Trimesh, shape: tuple[int, ...], image_from_voxel: np.ndarray) -> np.ndarray:
    """Voxels whose centre lies inside a closed surface, by ray parity along the third voxel
    axis: every triangle is projected onto the (i, j) plane, the columns whose centre it covers
    get a crossing at its depth, and each column is filled between successive crossings."""
    inv = np.linalg.inv(image_from_voxel)
    tri = (np.asarray(mesh.vertices) @ inv[:3, :3].T + inv[:3, 3])[np.asarray(mesh.faces)]  # (F, 3, 3)
    lo = np.ceil(tri[:, :, :2].min(1)).astype(int)
    hi = np.floor(tri[:, :, :2].max(1)).astype(int)
    span = np.maximum(hi - lo + 1, 0)
    cols_i, cols_j, depth = [], [], []
    for di in range(int(span[:, 0].max(initial=0))):
        for dj in range(int(span[:, 1].max(initial=0))):
            sel = np.nonzero((di < span[:, 0]) & (dj < span[:, 1]))[0]
            if not len(sel):
                continue
            q = (lo[sel] + [di, dj]).astype(float) + 1e-7  # nudged off edges: no double counts
            a, b, c = tri[sel, 0], tri[sel, 1], tri[sel, 2]
            d = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (c[:, 0] - a[:, 0]) * (b[:, 1] - a[:, 1])
            with np.errstate(divide="ignore", invalid="ignore"):
                u = ((b[:, 0] - q[:, 0]) * (c[:, 1] - q[:, 1]) - (c[:, 0] - q[:, 0]) * (b[:, 1] - q[:, 1])) / d
                v = ((c[:, 0] - q[:, 0]) * (a[:, 1] - q[:, 1]) - (a[:, 0] - q[:, 0]) * (c[:, 1] - q[:, 1])) / d
            w = 1.0 - u - v
            hit = (d != 0) & (u >= 0) & (v >= 0) & (w >= 0)
            z = u * a[:, 2] + v * b[:, 2] + w * c[:, 2]
            cols_i.append(lo[sel][hit, 0] + di)
            cols_j.append(lo[sel][hit, 1] + dj)
            depth.append(z[hit])
    out = np.zeros(shape, bool)
    if not cols_i:
        return out
    ci, cj, z = np.concatenate(cols_i), np.concatenate(cols_j), np.concatenate(depth)
    order = np.lexsort((z, cj, ci))
    ci, cj, z = ci[order], cj[order], z[order]
    key = ci * (shape[1] + 1) + cj
    starts = np.r_[0, np.nonzero(np.diff(key))[0] + 1]
    ends = np.r_[starts[1:], len(key)]
    ks = np.arange(shape[2])
    for s0, e0 in zip(starts, ends):
        i, j = ci[s0], cj[s0]
        if not (0 <= i < shape[0] and 0 <= j < shape[1]) or (e0 - s0) % 2:
            continue  # outside the grid, or grazing an edge: leave the column to its neighbours
        zz = z[s0:e0]
        col = np.zeros(shape[2], bool)
        for z0, z1 in zip(zz[0::2], zz[1::2]):
            col |= (ks >= z0) & (ks <= z1)
        out[i, j] = col
    return out


def _surface(field: np.ndarray, W: np.ndarray, step: int, taubin: int, level: float = 0.5) -> trimesh.Trimesh:
    """The `level` iso-surface of a field padded by 2 voxels, in image mm, closed, normals out."""
    from skimage.measure import marching_cubes

    verts, faces, _, _ = marching_cubes(field, level=level, step_size=step, allow_degenerate=False)
    verts -= 2.0
    mesh = largest_component(trimesh.Trimesh(verts @ W[:3, :3].T + W[:3, 3], faces, process=True))
    if taubin:
        trimesh.smoothing.filter_taubin(mesh, iterations=taubin)
    orient_outward(mesh)
    return mesh


def segment_brain(volume: Volume, inner_skull: trimesh.Trimesh, options: BrainOptions | None = None) -> BrainResult:
    """GM/CSF surface of the subject's brain (image mm), inside `inner_skull` (image mm)."""
    import ants
    from scipy import ndimage

    o = options or BrainOptions()
    data, W = work_grid(volume, o.work_spacing_mm)
    prior = mesh_mask(inner_skull, data.shape, W)
    if prior.sum() < 1000:
        raise BrainError("the template's inner skull does not land inside this volume: the registration failed (is this a whole-head T1?)")
    if o.prior_erosion_mm > 0:
        it = int(round(o.prior_erosion_mm / float(np.linalg.norm(W[:3, :3], axis=0).mean())))
        prior = ndimage.binary_erosion(prior, iterations=it) if it else prior
    img = ants.from_numpy(data)
    mask = ants.from_numpy(prior.astype(np.float32))
    seg = ants.atropos(
        a=img,
        x=mask,
        i=f"kmeans[{o.classes}]",
        m=f"[{o.mrf_weight},1x1x1]",
        c=f"[{o.atropos_iterations},0]",
        verbose=0,
    )
    probs = [p.numpy() for p in seg["probabilityimages"]]
    labels = seg["segmentation"].numpy().astype(int)
    means = [float(data[labels == k].mean()) if np.any(labels == k) else float("nan") for k in range(1, o.classes + 1)]
    if not all(a < b for a, b in zip(means, means[1:])):
        raise BrainError(
            "the tissue classes inside the skull are not ordered CSF < GM < WM: this does not look like a T1-weighted image"
        )
    brain = (probs[-2] + probs[-1]) * prior
    # Keep the one brain: the largest connected part of P(brain) > level (plus a voxel of
    # margin for the sub-voxel level set), ventricles and other enclosed CSF filled.
    core = brain > o.level
    if o.opening_vox:
        core = ndimage.binary_opening(core, iterations=o.opening_vox)
    lab, n = ndimage.label(core)
    if n == 0:
        raise BrainError("no brain tissue found inside the skull (is this a T1-weighted whole-head image?)")
    sizes = np.bincount(lab.ravel())
    sizes[0] = 0
    core = ndimage.binary_fill_holes(lab == int(np.argmax(sizes)))
    keep = ndimage.binary_dilation(core, iterations=1)
    inside = ndimage.binary_erosion(prior, iterations=o.skull_margin_vox) if o.skull_margin_vox else prior
    field = np.where(core, 1.0, brain) * keep * inside
    field = np.pad(field.astype(np.float32), 2)
    if o.smoothing_sigma_vox > 0:
        field = ndimage.gaussian_filter(field, o.smoothing_sigma_vox)
    full = _surface(field, W, 1, o.taubin_iterations, o.level)
    display = decimate(full, o.display_faces) if len(full.faces) > o.display_faces else full.copy()
    for step in (2, 3):
        if display.is_watertight and len(display.faces) <= 1.2 * o.display_faces:
            break
        # Quadric decimation can pinch a many-handled cortex where two gyral banks touch into
        # non-manifold edges (then it keeps its input); a coarser marching-cubes pass over the
        # same field is closed by construction (the 1 mm DICOM's display comes from step 3).
        display = _surface(field, W, step, o.taubin_iterations, o.level)
        if len(display.faces) > o.display_faces:
            display = decimate(display, o.display_faces)
    orient_outward(display)
    return BrainResult(full=full, display=display, work_from_voxel=W, classes_mean=means)
