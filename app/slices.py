"""MRI slices: three orthogonal planes through a point, resampled in image (RAS) mm.

Each plane is sampled on a regular grid in image space (not voxel space), so the same code
works for oblique affines and could reslice along any axis. A plane is described by its
centre and two in-plane unit axes `u` (image columns, left to right) and `v` (image rows,
bottom to top); the 3D textured plane in the scene uses the same axes, so the 2D view and
the 3D plane show the same pixels.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stimnav.planning.subject.volume import Volume

# Plane name -> (normal axis index, u axis, v axis). Axial is seen from above with anterior
# up, coronal from the front, sagittal from the subject's right: anatomical "neurological"
# convention (the subject's right on the image's right in axial and coronal).
PLANES: dict[str, tuple[int, np.ndarray, np.ndarray]] = {
    "axial": (2, np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])),
    "coronal": (1, np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0])),
    "sagittal": (0, np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, 1.0])),
}


@dataclass
class Window:
    """Display window: intensities `level - width/2 .. level + width/2` map to black..white."""

    level: float
    width: float

    def apply(self, values: np.ndarray) -> np.ndarray:
        if not np.isfinite(self.width) or self.width <= 0:
            raise ValueError(f"window width must be a positive number (got {self.width})")
        lo = self.level - 0.5 * self.width
        g = np.clip((values - lo) / self.width, 0.0, 1.0)
        return (g * 255.0 + 0.5).astype(np.uint8)


def default_window(volume: Volume) -> Window:
    """A window from the head's intensity distribution (1st..99.5th percentile of the
    non-background voxels), so a T1 of any scaling opens readable."""
    d = volume.data
    fg = d[d > np.percentile(d, 20)]
    if fg.size == 0:
        fg = d.ravel()
    lo, hi = np.percentile(fg, [1.0, 99.5])
    if hi <= lo:
        hi = lo + 1.0
    return Window(level=float(0.5 * (lo + hi)), width=float(hi - lo))


@dataclass
class SliceImage:
    plane: str
    pixels: np.ndarray  # (H, W) uint8 grey, row 0 at the top (max v)
    centre_mm: np.ndarray  # image-space centre of the plane
    image_from_plane: np.ndarray  # 4x4: plane x = u, y = v, z = normal, origin = centre
    width_mm: float
    height_mm: float
    u_range: tuple[float, float]  # u coordinate (mm) of the left and right edges
    v_range: tuple[float, float]  # v coordinate (mm) of the bottom and top edges


class SliceSampler:
    """Resamples a volume on the three orthogonal planes at a given spacing (mm/pixel)."""

    def __init__(self, volume: Volume, spacing_mm: float | None = None) -> None:
        self.volume = volume
        self.spacing_mm = float(spacing_mm or min(1.0, float(np.min(volume.voxel_size_mm))))
        b = volume.bounds_mm()
        pad = 0.5 * volume.voxel_size_mm.max()
        self.lo = b[0] - pad
        self.hi = b[1] + pad

    def centre(self) -> np.ndarray:
        return 0.5 * (self.lo + self.hi)

    def plane(self, name: str, point_mm: np.ndarray, window: Window) -> SliceImage:
        if name not in PLANES:
            raise ValueError(f"unknown plane {name!r}; use one of {', '.join(PLANES)}")
        normal_axis, u, v = PLANES[name]
        p = np.asarray(point_mm, float)
        ui, vi = int(np.argmax(np.abs(u))), int(np.argmax(np.abs(v)))
        s = self.spacing_mm
        us = np.arange(self.lo[ui] + 0.5 * s, self.hi[ui], s)
        vs = np.arange(self.hi[vi] - 0.5 * s, self.lo[vi], -s)  # top row first
        uu, vv = np.meshgrid(us, vs)
        pts = np.zeros(uu.shape + (3,))
        pts[..., ui] = uu
        pts[..., vi] = vv
        pts[..., normal_axis] = p[normal_axis]
        values = self.volume.sample(pts.reshape(-1, 3)).reshape(uu.shape)
        pixels = window.apply(values)
        u_range = (float(us[0] - 0.5 * s), float(us[-1] + 0.5 * s))
        v_range = (float(vs[-1] - 0.5 * s), float(vs[0] + 0.5 * s))
        centre = np.zeros(3)
        centre[ui] = 0.5 * sum(u_range)
        centre[vi] = 0.5 * sum(v_range)
        centre[normal_axis] = p[normal_axis]
        T = np.eye(4)
        T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = u, v, np.cross(u, v), centre
        return SliceImage(
            plane=name,
            pixels=pixels,
            centre_mm=centre,
            image_from_plane=T,
            width_mm=u_range[1] - u_range[0],
            height_mm=v_range[1] - v_range[0],
            u_range=u_range,
            v_range=v_range,
        )

    def pixel_of(self, sl: SliceImage, point_mm: np.ndarray) -> tuple[float, float]:
        """(column, row) of an image-space point projected onto the slice."""
        _, u, v = PLANES[sl.plane]
        p = np.asarray(point_mm, float)
        col = (p @ u - sl.u_range[0]) / self.spacing_mm
        row = (sl.v_range[1] - p @ v) / self.spacing_mm
        return float(col), float(row)


def with_crosshair(
    sl: SliceImage,
    sampler: SliceSampler,
    point_mm: np.ndarray | None,
    markers: list[tuple[np.ndarray, tuple[int, int, int]]] = (),
    scale: int = 2,
) -> np.ndarray:
    """RGB view of a slice, upscaled `scale` times, with a yellow crosshair at `point_mm`
    and small coloured squares at `markers` lying within 3 mm of the plane."""
    grey = np.repeat(np.repeat(sl.pixels, scale, axis=0), scale, axis=1)
    rgb = np.stack([grey] * 3, axis=-1)
    h, w = grey.shape
    normal = sl.image_from_plane[:3, 2]
    if point_mm is not None:
        c, r = sampler.pixel_of(sl, point_mm)
        ci, ri = int(round(c * scale)), int(round(r * scale))
        gap = 4 * scale
        if 0 <= ri < h:
            for a, b in ((0, max(ci - gap, 0)), (min(ci + gap, w), w)):
                rgb[ri, a:b] = (255, 220, 0)
        if 0 <= ci < w:
            for a, b in ((0, max(ri - gap, 0)), (min(ri + gap, h), h)):
                rgb[a:b, ci] = (255, 220, 0)
    for p, colour in markers:
        p = np.asarray(p, float)
        if abs((p - sl.centre_mm) @ normal) > 3.0:
            continue
        c, r = sampler.pixel_of(sl, p)
        ci, ri = int(round(c * scale)), int(round(r * scale))
        k = 2 * scale
        rgb[max(ri - k, 0) : max(min(ri + k + 1, h), 0), max(ci - k, 0) : max(min(ci + k + 1, w), 0)] = colour
    return rgb


def oblique(sampler: SliceSampler, origin_mm, u, v, window: Window, half_size_mm: float = 70.0) -> np.ndarray:
    """A square reslice through `origin_mm` spanned by unit vectors u (columns, left to right)
    and v (rows, bottom to top), e.g. along a tool's axis: u = tool x, v = -tool z, so the
    beam or coil axis runs down the middle column from the top. Returns (H, W) uint8."""
    u = np.asarray(u, float) / np.linalg.norm(u)
    v = np.asarray(v, float) / np.linalg.norm(v)
    s = sampler.spacing_mm
    r = np.arange(-half_size_mm + 0.5 * s, half_size_mm, s)
    uu, vv = np.meshgrid(r, r[::-1])
    pts = np.asarray(origin_mm, float) + uu[..., None] * u + vv[..., None] * v
    return window.apply(sampler.volume.sample(pts.reshape(-1, 3)).reshape(uu.shape))


def with_axis_marks(grey: np.ndarray, spacing_mm: float, scale: int = 2) -> np.ndarray:
    """RGB of a tool-axis reslice: the axis as a green line down the middle column, the tool
    origin (focus or coil centre) as an orange cross at the image centre."""
    g = np.repeat(np.repeat(grey, scale, axis=0), scale, axis=1)
    rgb = np.stack([g] * 3, axis=-1)
    h, w = g.shape
    c, r = w // 2, h // 2
    rgb[:r, c] = (40, 220, 80)
    k = int(round(3.0 / spacing_mm)) * scale
    rgb[r, max(c - k, 0) : c + k + 1] = (255, 120, 0)
    rgb[max(r - k, 0) : r + k + 1, c] = (255, 120, 0)
    return rgb
