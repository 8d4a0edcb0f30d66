"""A synthetic head volume whose skin surface is known exactly: an ellipsoid with scalp,
skull and brain layers of T1-like contrast. For tests and benchmarks of skin extraction."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Phantom:
    data: np.ndarray
    image_from_voxel: np.ndarray
    center_mm: np.ndarray
    radii_mm: np.ndarray  # the skin: ellipsoid semi-axes

    def skin_distance(self, points_mm: np.ndarray) -> np.ndarray:
        """Distance from points to the true ellipsoidal skin (Newton on the foot point)."""
        return _ellipsoid_distance(np.asarray(points_mm, float) - self.center_mm, self.radii_mm)


def head_phantom(
    shape: tuple[int, int, int] = (96, 112, 96),
    voxel_mm: float = 2.0,
    radii_mm=(75.0, 95.0, 85.0),
    noise: float = 0.02,
    seed: int = 0,
    image_from_voxel: np.ndarray | None = None,
) -> Phantom:
    rng = np.random.default_rng(seed)
    if image_from_voxel is None:
        image_from_voxel = np.diag([voxel_mm, voxel_mm, voxel_mm, 1.0])
        image_from_voxel[:3, 3] = -0.5 * voxel_mm * (np.array(shape) - 1)
    radii = np.asarray(radii_mm, float)
    center = np.zeros(3)
    ijk = np.indices(shape, dtype=np.float32).reshape(3, -1).T
    xyz = ijk @ image_from_voxel[:3, :3].T.astype(np.float32) + image_from_voxel[:3, 3].astype(np.float32)
    # Normalised radius: 1 on the skin. Partial-volume the boundary over one voxel.
    rho = np.sqrt(np.sum((xyz / radii.astype(np.float32)) ** 2, axis=1)).reshape(shape)
    scale = float(np.mean(radii))
    vox = float(np.mean(np.linalg.norm(image_from_voxel[:3, :3], axis=0)))
    def inside(r):  # soft indicator of rho < r, about one voxel wide
        return np.clip(0.5 - (rho - r) * scale / vox, 0.0, 1.0)
    skin, skull, brain = inside(1.0), inside(1.0 - 6 / scale), inside(1.0 - 12 / scale)
    data = 0.55 * skin - 0.45 * skull + 0.30 * brain  # scalp 0.55, skull 0.10, brain 0.40
    data = data + noise * rng.standard_normal(shape).astype(np.float32) * (skin > 0.5)
    return Phantom(data.astype(np.float32), image_from_voxel, center, radii)


def _ellipsoid_distance(p: np.ndarray, r: np.ndarray) -> np.ndarray:
    # Minimise |x - p| on the ellipsoid via the Lagrange parameter t: x_i = p_i r_i^2 / (r_i^2 + t).
    t = np.zeros(len(p))
    for _ in range(60):
        d = r**2 + t[:, None]
        f = np.sum((p * r / d) ** 2, axis=1) - 1.0
        df = -2.0 * np.sum((p * r) ** 2 / d**3, axis=1)
        t = t - f / df
    x = p * r**2 / (r**2 + t[:, None])
    return np.linalg.norm(x - p, axis=1)
