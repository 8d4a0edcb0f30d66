"""MRI slices and click picking, against volumes and meshes with known answers."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from stimnav.app.picking import first_hit
from stimnav.app.slices import SliceSampler, Window, default_window, with_crosshair
from stimnav.planning.subject.volume import Volume


def ramp_volume():
    # Intensity = x + 2y + 3z (mm) on an oblique-free 2 mm grid with a shifted origin:
    # trilinear sampling reproduces a linear field exactly, so every pixel has a known value.
    I, J, K = 40, 50, 30
    aff = np.diag([2.0, 2.0, 2.0, 1.0])
    aff[:3, 3] = [-40.0, -60.0, -20.0]
    ijk = np.stack(np.meshgrid(np.arange(I), np.arange(J), np.arange(K), indexing="ij"), -1).reshape(-1, 3)
    xyz = ijk * 2.0 + aff[:3, 3]
    data = (xyz @ [1.0, 2.0, 3.0]).reshape(I, J, K).astype(np.float32)
    return Volume(data=data, image_from_voxel=aff)


@pytest.mark.parametrize("plane", ["axial", "coronal", "sagittal"])
def test_slice_pixels_are_the_volume_at_their_mm_position(plane):
    vol = ramp_volume()
    s = SliceSampler(vol, spacing_mm=1.0)
    p = np.array([3.0, -7.0, 11.0])
    win = Window(level=0.0, width=1000.0)
    sl = s.plane(plane, p, win)
    T = sl.image_from_plane
    H, W = sl.pixels.shape
    for row, col in [(H // 2, W // 2), (5, 7), (H - 6, W - 9)]:
        u = sl.u_range[0] + (col + 0.5) * s.spacing_mm
        v = sl.v_range[1] - (row + 0.5) * s.spacing_mm
        # The 3D quad: plane x along u, y along v, centred at the slice centre.
        du = u - 0.5 * sum(sl.u_range)
        dv = v - 0.5 * sum(sl.v_range)
        world = T[:3, 3] + du * T[:3, 0] + dv * T[:3, 1]
        expected = win.apply(np.array([world @ [1.0, 2.0, 3.0]]))[0]
        assert abs(int(sl.pixels[row, col]) - int(expected)) <= 1
        # The plane passes through the requested point along its normal.
        assert abs((world - p) @ T[:3, 2]) < 1e-9
    c, r = s.pixel_of(sl, p)
    assert 0 <= c < W and 0 <= r < H
    rgb = with_crosshair(sl, s, p, scale=1)
    assert tuple(rgb[int(round(r)), 0]) == (255, 220, 0)


def test_window_rejects_bad_width_and_default_window_is_readable():
    with pytest.raises(ValueError, match="window width"):
        Window(0.5, 0.0).apply(np.zeros(3))
    vol = ramp_volume()
    w = default_window(vol)
    assert w.width > 0 and vol.data.min() <= w.level <= vol.data.max()


def test_pick_returns_the_first_hit_of_the_click_ray():
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=50.0)
    hit = first_hit(sphere, [0.0, 0.0, 200.0], [0.0, 0.0, -1.0])
    assert hit is not None and abs(hit[2] - 50.0) < 0.5 and np.hypot(hit[0], hit[1]) < 1e-6
    # From inside, the ray meets the far wall ahead, never a point behind the origin.
    hit = first_hit(sphere, [0.0, 0.0, 0.0], [1.0, 0.0, 0.0])
    assert hit is not None and abs(hit[0] - 50.0) < 0.5
    assert first_hit(sphere, [0.0, 0.0, 200.0], [0.0, 0.0, 1.0]) is None
    assert first_hit(sphere, [0.0, 0.0, 200.0], [0.0, 0.0, 0.0]) is None


def test_reslice_along_a_tool_axis_samples_the_right_points():
    from stimnav.app.slices import oblique, with_axis_marks

    vol = ramp_volume()
    s = SliceSampler(vol, spacing_mm=1.0)
    win = Window(level=0.0, width=1000.0)
    origin = np.array([2.0, -5.0, 10.0])
    u = np.array([1.0, 1.0, 0.0]) / np.sqrt(2)  # an oblique plane
    v = np.array([0.0, 0.0, 1.0])
    img = oblique(s, origin, u, v, win, half_size_mm=10.0)
    H, W = img.shape
    assert (H, W) == (20, 20)
    for row, col in [(0, 0), (9, 10), (19, 5)]:
        du = -10.0 + 0.5 + col
        dv = 10.0 - 0.5 - row
        p = origin + du * u + dv * v
        assert abs(int(img[row, col]) - int(win.apply(np.array([p @ [1.0, 2.0, 3.0]]))[0])) <= 1
    rgb = with_axis_marks(img, 1.0)
    assert tuple(rgb[0, rgb.shape[1] // 2]) == (40, 220, 80)
