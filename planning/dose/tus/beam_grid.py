"""The simulation grid, aligned with the transducer, and the head's tissues voxelised onto it.

Beam frame (`beam`): origin at the bowl's apex, w (the third axis) along the beam into the head,
x and y the tool frame's (planning.placement.transducer: tool origin at the geometric focus, z
along the beam), so `tool_from_beam` is a shift of -R along z. Planes w_k = w0 + k dz from just
past the bowl's rim; columns x_i = (i - (n-1)/2) dx, the axis on the middle column.

Voxelisation by ray parity along the columns: every triangle of a closed surface is rasterised
onto the columns its projection covers (barycentric test in the x-y plane), each crossing counted
in the first plane at or beyond it; a voxel is inside when an odd number of crossings lie before
it (a cumulative sum along w). Exact for closed surfaces; a column grazing an edge is avoided by
offsetting the columns by an irrational fraction of a micrometre.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from stimnav.planning.dose.tus.transducers import Bowl

# voxel labels (media.TISSUES order)
WATER, SKIN, BONE, BRAIN = 0, 1, 2, 3
_JITTER_MM = 1e-4 * np.sqrt(2.0) / 3.0


@dataclass(frozen=True)
class BeamGrid:
    dx_mm: float
    n: int  # columns per side (odd)
    w0_mm: float
    n_planes: int
    roc_mm: float  # apex to the tool origin: the focus the bowl is aimed with (its ROC unless steered)

    @classmethod
    def for_bowl(cls, bowl: Bowl, dx_mm: float, beyond_focus_mm: float | None = None, margin_mm: float = 16.0) -> "BeamGrid":
        """Square planes covering the aperture plus `margin_mm`, from 1 mm past the rim to
        `beyond_focus_mm` past the geometric focus (default: most of the -6 dB focal length,
        ~7 lambda F#^2 for a bowl, within 20-80 mm)."""
        half = bowl.radius_mm + margin_mm
        n = 2 * int(np.ceil(half / dx_mm)) + 1
        w0 = bowl.depth_mm + max(1.0, dx_mm)
        if beyond_focus_mm is None:
            beyond_focus_mm = float(np.clip(0.75 * 7 * bowl.wavelength_mm() * bowl.f_number**2, 20.0, 80.0))
        nz = int(np.ceil((bowl.focal_distance_mm + beyond_focus_mm - w0) / dx_mm)) + 1
        return cls(dx_mm, n, w0, nz, bowl.focal_distance_mm)

    @property
    def x_mm(self) -> np.ndarray:
        return (np.arange(self.n) - (self.n - 1) / 2) * self.dx_mm

    @property
    def w_mm(self) -> np.ndarray:
        return self.w0_mm + self.dx_mm * np.arange(self.n_planes)

    @property
    def shape(self) -> tuple[int, int, int]:
        return (self.n_planes, self.n, self.n)

    @property
    def tool_from_beam(self) -> np.ndarray:
        T = np.eye(4)
        T[2, 3] = -self.roc_mm
        return T

    def beam_points(self, idx: np.ndarray) -> np.ndarray:
        """(N, 3) beam-frame mm of fractional voxel indices (N, 3: k, j, i) = (w, y, x)."""
        idx = np.atleast_2d(np.asarray(idx, float))
        return np.c_[(idx[:, 2] - (self.n - 1) / 2) * self.dx_mm, (idx[:, 1] - (self.n - 1) / 2) * self.dx_mm,
                     self.w0_mm + idx[:, 0] * self.dx_mm]

    def index_of(self, beam_mm: np.ndarray) -> np.ndarray:
        """Fractional (k, j, i) of beam-frame points (N, 3)."""
        p = np.atleast_2d(beam_mm)
        c = (self.n - 1) / 2
        return np.c_[(p[:, 2] - self.w0_mm) / self.dx_mm, p[:, 1] / self.dx_mm + c, p[:, 0] / self.dx_mm + c]


def inside_mask(grid: BeamGrid, vertices_beam: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(nz, ny, nx) bool: voxels inside the closed surface (vertices in beam-frame mm)."""
    nz, n = grid.n_planes, grid.n
    dx = grid.dx_mm
    c0 = (n - 1) / 2
    tri = np.asarray(vertices_beam, float)[faces]  # (F, 3, 3)
    # columns in index units, jittered: column i sits at x = (i - c0) dx + jitter
    tx = (tri[:, :, 0] - _JITTER_MM) / dx + c0
    ty = (tri[:, :, 1] - 2 * _JITTER_MM) / dx + c0
    i0 = np.ceil(tx.min(1)).astype(np.int64)
    i1 = np.floor(tx.max(1)).astype(np.int64)
    j0 = np.ceil(ty.min(1)).astype(np.int64)
    j1 = np.floor(ty.max(1)).astype(np.int64)
    counts = np.zeros((nz + 1, n, n), np.int16)
    _count_crossings(tx, ty, np.ascontiguousarray(tri[:, :, 2]), i0, i1, j0, j1, float(grid.w0_mm), float(dx), counts)
    inside = np.empty((nz, n, n), np.bool_)
    _parity_along_w(counts, inside)
    return inside


@numba.njit(cache=True)
def _parity_along_w(counts, inside):
    """inside[k] = an odd number of crossings in planes 0..k (the cumulative sum's parity)."""
    odd = np.zeros(counts.shape[1:], np.bool_)
    for k in range(inside.shape[0]):
        for j in range(counts.shape[1]):
            for i in range(counts.shape[2]):
                if counts[k, j, i] & 1:
                    odd[j, i] = not odd[j, i]
                inside[k, j, i] = odd[j, i]


@numba.njit(cache=True)
def _count_crossings(tx, ty, tw, i0, i1, j0, j1, w0_mm, dx_mm, counts):
    """Each triangle's crossing of every column of the grid its x-y projection covers (columns
    i0..i1, j0..j1, clipped to the grid; barycentric u, v in index units; no fastmath, so the
    arithmetic is IEEE's, the same as numpy's), counted in the first plane at or beyond it
    (clipped to the extra plane nz)."""
    nz = counts.shape[0] - 1
    n = counts.shape[1]
    for f in range(tx.shape[0]):
        ax, ay = tx[f, 0], ty[f, 0]
        e1x, e1y = tx[f, 1] - ax, ty[f, 1] - ay
        e2x, e2y = tx[f, 2] - ax, ty[f, 2] - ay
        det = e1x * e2y - e2x * e1y
        if not abs(det) > 1e-12:
            continue
        for jj in range(max(j0[f], 0), min(j1[f], n - 1) + 1):
            py = jj - ay
            for ii in range(max(i0[f], 0), min(i1[f], n - 1) + 1):
                px = ii - ax
                u = (px * e2y - e2x * py) / det
                v = (e1x * py - px * e1y) / det
                if u >= 0 and v >= 0 and u + v <= 1:
                    w = tw[f, 0] + u * (tw[f, 1] - tw[f, 0]) + v * (tw[f, 2] - tw[f, 0])
                    kk = min(max(np.ceil((w - w0_mm) / dx_mm), 0.0), float(nz))
                    counts[int(kk), jj, ii] += 1


def head_labels(grid: BeamGrid, beam_from_image: np.ndarray, skin, outer_skull, inner_skull) -> np.ndarray:
    """uint8 labels (WATER, SKIN, BONE, BRAIN) from the subject's three closed surfaces (trimesh)."""

    def mask(m):
        v = np.asarray(m.vertices, float) @ beam_from_image[:3, :3].T + beam_from_image[:3, 3]
        return inside_mask(grid, v, np.asarray(m.faces))

    lab = np.zeros(grid.shape, np.uint8)
    lab[mask(skin)] = SKIN
    lab[mask(outer_skull)] = BONE
    lab[mask(inner_skull)] = BRAIN
    return lab


__all__ = ["BONE", "BRAIN", "BeamGrid", "SKIN", "WATER", "head_labels", "inside_mask"]
