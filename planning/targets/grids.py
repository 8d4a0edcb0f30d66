"""Grids of targets around a seed target, projected on the scalp (as NaviNIBS and
InVesalius build mapping grids).

1. Place the coil on the seed target (Zorn's constraints, `planning.placement.coil`): contact s0,
   outward patch normal n0, handle h0, scalp-to-target depth d0 = |s0 - t0|.
2. Lay a rows x cols grid with `spacing_mm` in the tangent plane at s0: columns along
   the handle direction turned by `orientation_deg` about n0, rows across it, centred on
   s0 (node (i, j) at s0 + (j - (cols-1)/2) * sp * u + (i - (rows-1)/2) * sp * v).
3. Project each node onto the scalp along -n0 -> contact q.
4. The node's target is d0 below q along the patch normal n(q) (the seed's depth), or
   where that line meets the cortex (`target_on="cortex"`). The coil sits at q with
   normal n(q): its axis passes through the node's target by construction, so every
   node keeps Zorn's constraints without another solve.
5. The handle at each node is h0 turned minimally into the node's tangent plane, so the
   coil keeps its orientation across the grid.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
import trimesh

from stimnav.planning.placement.coil import CoilGeometry, CoilPlacement, coil_poses_at, place_coils
from stimnav.planning.placement.scalp import Surface, surface_of


@dataclass
class Grid:
    names: list[str]
    rows: int
    cols: int
    spacing_mm: float
    orientation_deg: float
    plane_mm: np.ndarray  # (N, 3) nodes in the seed's tangent plane
    targets_mm: np.ndarray  # (N, 3)
    placement: CoilPlacement  # poses per node


def make_grid(
    skin: Surface,
    seed_name: str,
    seed_mm,
    rows: int,
    cols: int,
    spacing_mm: float,
    *,
    angle_deg: float = 0.0,
    orientation_deg: float = 0.0,
    geometry: CoilGeometry = CoilGeometry(),
    target_on: Literal["depth", "cortex"] = "depth",
    cortex: trimesh.Trimesh | None = None,
) -> Grid:
    if not (isinstance(rows, int) and isinstance(cols, int) and rows >= 1 and cols >= 1 and rows * cols <= 10000):
        raise ValueError(f"grid {rows}x{cols}: rows and columns must be whole numbers >= 1 (at most 10000 nodes)")
    if not (np.isfinite(spacing_mm) and 0.1 <= spacing_mm <= 50.0):
        raise ValueError(f"grid spacing {spacing_mm} mm is out of range: give 0.1-50 mm")
    if target_on not in ("depth", "cortex"):
        raise ValueError("target_on must be 'depth' or 'cortex'")
    seed = place_coils(skin, np.asarray(seed_mm, float)[None], angle_deg, geometry)
    s0, n0 = seed.contact_mm[0], seed.normal[0]
    h0 = seed.image_from_tool[0, :3, 0]
    d0 = float(np.linalg.norm(s0 - np.asarray(seed_mm, float)))
    a = np.radians(orientation_deg)
    u = np.cos(a) * h0 + np.sin(a) * np.cross(n0, h0)
    v = np.cross(n0, u)
    ii, jj = np.meshgrid(np.arange(rows) - (rows - 1) / 2.0, np.arange(cols) - (cols - 1) / 2.0, indexing="ij")
    plane = s0 + spacing_mm * (jj.reshape(-1, 1) * u + ii.reshape(-1, 1) * v)
    n0s = np.broadcast_to(n0, plane.shape)
    q, _, tri = skin.first_hit(plane + 40.0 * n0s, -n0s, with_faces=True)
    miss = tri < 0
    if miss.any():
        raise ValueError(
            f"{int(miss.sum())} grid nodes miss the scalp (grid {rows}x{cols} x {spacing_mm} mm is too large here)"
        )
    n = skin.patch_normal(q, geometry.radius_mm)
    targets = q - d0 * n
    if target_on == "cortex":
        if cortex is None:
            raise ValueError("target_on='cortex' needs the cortex mesh")
        hit, dist = surface_of(cortex).first_hit(q, -n)
        ok = np.isfinite(dist)
        targets[ok] = hit[ok]
    # handles: h0 with its normal component removed at each node (the minimal rotation)
    h = h0 - np.einsum("ij,j->i", n, h0)[:, None] * n
    placement = coil_poses_at(skin, q, n, targets, np.zeros(len(q)), geometry, handles=h)
    names = [f"{seed_name}_r{i}c{j}" for i in range(rows) for j in range(cols)]
    return Grid(names, rows, cols, float(spacing_mm), float(orientation_deg), plane, targets, placement)


def parse_grid_shape(text: str) -> tuple[int, int]:
    """`ROWSxCOLS` -> (rows, cols)."""
    r, sep, c = str(text).lower().partition("x")
    try:
        rows, cols = int(r), int(c)
    except ValueError:
        rows = cols = 0
    if not sep or rows < 1 or cols < 1:
        raise ValueError(f"grid {text!r}: write ROWSxCOLS with whole numbers >= 1, e.g. 5x10")
    return rows, cols


__all__ = ["Grid", "make_grid", "parse_grid_shape"]
