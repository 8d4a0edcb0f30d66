"""Skin surface from a whole-head T1: threshold, largest component, hole filling, marching
cubes, light smoothing, decimation; watertight with outward normals, in image mm."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

from stimnav.planning.subject.volume import Volume, VolumeError


@dataclass
class SkinOptions:
    threshold_fraction_of_otsu: float = 0.5  # scalp is darker than brain in T1: half Otsu keeps it
    smoothing_sigma_vox: float = 0.8  # blur of the binary mask before marching cubes
    taubin_iterations: int = 5
    target_faces: int = 40_000
    mesh_spacing_mm: float = 2.0  # finer heads are meshed on every n-th voxel: a 1 mm head gives 2 mm heads' triangles


def head_mask(volume: Volume, options: SkinOptions | None = None) -> np.ndarray:
    """Boolean mask of the head: everything inside the skin, holes filled."""
    from scipy import ndimage
    from skimage.filters import threshold_otsu

    o = options or SkinOptions()
    data = volume.data
    hi = float(np.percentile(data, 99.5))
    lo = float(data.min())
    if not np.isfinite(hi) or hi - lo <= 1e-6 * max(1.0, abs(hi)):
        raise VolumeError("the volume is constant: there is no head in it (check the file is the T1)")
    # Otsu on a subsample keeps the 256^3 case fast; the histogram is what matters.
    step = max(1, int(round((data.size / 2e6) ** (1 / 3))))
    sub = np.clip(data[::step, ::step, ::step], lo, hi)
    thr = o.threshold_fraction_of_otsu * threshold_otsu(sub)
    mask = data > thr
    labels, n = ndimage.label(mask)
    if n == 0:
        raise VolumeError("no voxel is above the head threshold: there is no head in this volume")
    sizes = np.bincount(labels.ravel())
    sizes[0] = 0
    mask = labels == int(np.argmax(sizes))
    frac = mask.mean()
    if frac < 0.02:
        raise VolumeError(
            f"the largest bright object fills only {100 * frac:.2f} % of the volume: no head found "
            "(is this a whole-head T1? skull-stripped images have no scalp)"
        )
    border = np.ones(mask.shape, bool)
    border[1:-1, 1:-1, 1:-1] = False
    on_border = float(mask[border].mean())
    if on_border > 0.5:
        # A head is an object in air: most of the field of view's edge is background. Noise
        # or a cropped brain-only volume fills the edge instead.
        raise VolumeError(
            f"the bright region covers {100 * on_border:.0f} % of the volume's edge: no head in air found "
            "(is this a whole-head T1 with background around the head?)"
        )
    mask = ndimage.binary_closing(mask, structure=ndimage.generate_binary_structure(3, 1), iterations=2)
    mask = fill_holes(mask)
    # The head is open where the field of view cuts it (neck, face); fill slice by slice along
    # each axis so cavities reaching the cut (mouth, sinuses, ear canals) are filled too.
    for axis in range(3):
        mask = fill_holes(mask, within_slices_of=axis)
    return mask


def fill_holes(mask: np.ndarray, within_slices_of: int | None = None) -> np.ndarray:
    """Fill every background region that does not reach the array's border: in 3-D, or in
    each 2-D slice across `within_slices_of`. One labelling pass instead of scipy's iterated
    dilation, which is seconds slower on a 256^3 head."""
    from scipy import ndimage

    structure = ndimage.generate_binary_structure(3, 1)
    border = np.ones(mask.shape, bool)
    border[1:-1, 1:-1, 1:-1] = False
    if within_slices_of is not None:
        structure = structure.copy()
        idx = [slice(None)] * 3
        for k in (0, 2):
            idx[within_slices_of] = k
            structure[tuple(idx)] = False
        # A slice's own border: the volume faces other than the two across the axis.
        border = np.zeros(mask.shape, bool)
        for ax in range(3):
            if ax == within_slices_of:
                continue
            idx = [slice(None)] * 3
            idx[ax] = 0
            border[tuple(idx)] = True
            idx[ax] = -1
            border[tuple(idx)] = True
    labels, _ = ndimage.label(~mask, structure=structure)
    outside = np.unique(labels[border & ~mask])
    return mask | ~np.isin(labels, outside)


def extract_skin(volume: Volume, options: SkinOptions | None = None) -> trimesh.Trimesh:
    """Watertight skin mesh in image (RAS) mm, normals pointing out of the head."""
    from scipy import ndimage
    from skimage.measure import marching_cubes

    o = options or SkinOptions()
    mask = head_mask(volume, o)
    # Quadric decimation of a 1 mm head's ~450k faces to the browser budget pinches it open;
    # marching cubes on every second voxel of the same field (blurred by the same mm) is closed
    # by construction and leaves a 2 mm head's ~110k faces, which decimate cleanly.
    step = max(1, int(round(o.mesh_spacing_mm / float(volume.voxel_size_mm.min()))))
    # Pad so the surface closes where the head touches the edge of the field of view.
    field = np.pad(mask.astype(np.float32), 2)
    if o.smoothing_sigma_vox > 0:
        field = ndimage.gaussian_filter(field, o.smoothing_sigma_vox * step)
    while True:
        verts, faces, _, _ = marching_cubes(field, level=0.5, step_size=step, allow_degenerate=False)
        verts -= 2.0
        verts_mm = verts @ volume.image_from_voxel[:3, :3].T + volume.image_from_voxel[:3, 3]
        mesh = largest_component(trimesh.Trimesh(verts_mm, faces, process=True))
        if o.taubin_iterations:
            trimesh.smoothing.filter_taubin(mesh, iterations=o.taubin_iterations)
        if len(mesh.faces) > o.target_faces:
            mesh = decimate(mesh, o.target_faces)
        if len(mesh.faces) <= 2 * o.target_faces or step >= 4:
            break
        step += 1  # decimation kept the input (it would have opened): a coarser grid instead
    orient_outward(mesh)
    return mesh


def largest_component(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    if mesh.body_count <= 1:
        return mesh
    parts = mesh.split(only_watertight=False)
    if len(parts) <= 1:
        return mesh
    return max(parts, key=lambda m: len(m.faces))


def decimate(mesh: trimesh.Trimesh, target_faces: int) -> trimesh.Trimesh:
    """Quadric decimation; keeps the input if the result would not stay watertight."""
    import fast_simplification

    reduction = 1.0 - target_faces / len(mesh.faces)
    v, f = fast_simplification.simplify(
        np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces, np.int64), target_reduction=reduction
    )
    out = trimesh.Trimesh(v, f, process=True)
    out = largest_component(out)
    return out if out.is_watertight or not mesh.is_watertight else mesh


def orient_outward(mesh: trimesh.Trimesh) -> None:
    """Consistent winding with positive volume (normals out). A mirrored affine (det < 0)
    flips marching cubes' winding, so this is needed for any orientation."""
    trimesh.repair.fix_winding(mesh)
    if mesh.volume < 0:
        mesh.invert()
