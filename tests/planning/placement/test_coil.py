"""Coil placement: Zorn's constraints on a sphere, an ellipsoid, and the built-in head."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from stimnav.planning.placement.coil import CoilGeometry, place_coils
from stimnav.planning.placement.scalp import Surface, surface_of
from stimnav.planning.subject.model import load_subject


@pytest.fixture(scope="module")
def head():
    s = load_subject("colin27")
    return s, surface_of(s.skin)


_CONVEXITY: dict[int, np.ndarray] = {}


def convexity_targets(subject, n: int, seed: int = 0) -> np.ndarray:
    """Cortex vertices over the convexity: z > 20 mm, facing outward, within 25 mm of the skin."""
    key = id(subject.cortex)
    if key not in _CONVEXITY:
        cv = np.asarray(subject.cortex.vertices)
        cn = np.asarray(subject.cortex.vertex_normals)
        c0 = cv.mean(0)
        radial = (cv - c0) / np.linalg.norm(cv - c0, axis=1, keepdims=True)
        d, _ = surface_of(subject.skin).vertex_tree.query(cv)
        ok = (cv[:, 2] > 20) & (np.einsum("ij,ij->i", cn, radial) > 0.3) & (d < 25)
        _CONVEXITY[key] = cv[ok]
    pool = _CONVEXITY[key]
    return pool[np.random.default_rng(seed).choice(len(pool), n, replace=False)]


def brute_patch_normal(mesh: trimesh.Trimesh, p: np.ndarray, r: float) -> np.ndarray:
    """The patch normal's definition evaluated on every raw face (no cells, no caches)."""
    c = mesh.triangles_center
    d2 = np.sum((c - p) ** 2, axis=1)
    w = np.where(d2 < r * r, (1 - d2 / r**2) ** 2, 0.0) * mesh.area_faces
    v = (mesh.face_normals * w[:, None]).sum(0)
    return v / np.linalg.norm(v)


def _deg(a, b):
    return np.degrees(np.arccos(np.clip(np.sum(a * b, axis=-1), -1, 1)))


def test_sphere_contact_is_radial():
    R = 90.0
    sphere = trimesh.creation.icosphere(subdivisions=5, radius=R)
    surf = Surface(sphere)
    rng = np.random.default_rng(1)
    d = rng.normal(size=(20, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    t = 65.0 * d
    pl = place_coils(surf, t, 0.0, CoilGeometry(radius_mm=35))
    assert pl.converged.all()
    np.testing.assert_allclose(pl.contact_mm, R * d, atol=0.15)  # facets sit <= 0.1 mm inside the sphere
    assert _deg(pl.normal, d).max() < 0.5
    np.testing.assert_allclose(pl.residuals["depth_mm"], np.linalg.norm(pl.contact_mm - t, axis=1), atol=1e-9)
    T = pl.image_from_tool
    np.testing.assert_allclose(np.linalg.det(T[:, :3, :3]), 1.0, atol=1e-12)
    assert np.all(np.einsum("ij,ij->i", T[:, :3, 2], d) < -0.999)  # z points into the head (d is outward)


@pytest.mark.slow
def test_ellipsoid_contact_is_the_foot_point():
    # On a smooth surface the normal at the point nearest an interior target passes through
    # it; with a small patch the fixed point must find that point (trimesh's answer).
    e = trimesh.creation.icosphere(subdivisions=6, radius=1.0)
    e.vertices *= np.array([75.0, 95.0, 85.0])
    surf = Surface(e, cell_mm=2.0)
    rng = np.random.default_rng(2)
    d = rng.normal(size=(15, 3))
    d[:, 2] = np.abs(d[:, 2])
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    t = d * np.array([55.0, 75.0, 65.0])
    pl = place_coils(surf, t, 0.0, CoilGeometry(radius_mm=8))
    foot, _, _ = trimesh.proximity.closest_point(e, t)
    assert np.linalg.norm(pl.contact_mm - foot, axis=1).max() < 0.5
    assert pl.residuals["axis_to_target_mm"].max() < 0.1


@pytest.mark.slow
def test_100_convexity_targets_on_the_head(head):
    subject, surf = head
    t = convexity_targets(subject, 100)
    pl = place_coils(surf, t, -45.0)
    res = pl.residuals
    assert pl.converged.all()
    assert res["axis_to_target_mm"].max() <= 0.1
    assert res["normal_angle_deg"].max() <= 2.0
    # independent checks: coil centre on the scalp (trimesh), tangency against the raw-face patch
    _, dist, _ = trimesh.proximity.closest_point(subject.skin, pl.image_from_tool[:, :3, 3])
    assert dist.max() <= 0.5
    brute = np.array([brute_patch_normal(subject.skin, s, 35.0) for s in pl.contact_mm])
    tilt = _deg(pl.normal, brute)
    assert tilt.max() <= 2.0
    # axis through the target, measured from the pose matrix alone
    T = pl.image_from_tool
    rel = t - T[:, :3, 3]
    assert np.linalg.norm(np.cross(rel, T[:, :3, 2]), axis=1).max() <= 0.1
    assert np.all(np.einsum("ij,ij->i", rel, T[:, :3, 2]) > 0)  # target ahead of the face, into the head
    np.testing.assert_allclose(res["angle_deg"], -45.0, atol=1e-6)
    print(
        "\n100 convexity targets: tilt vs raw patch (deg) median %.3f p95 %.3f max %.3f; "
        "axis-to-target max %.2e mm; centre-to-scalp max %.2e mm; depth %.1f-%.1f mm"
        % (np.median(tilt), np.percentile(tilt, 95), tilt.max(), res["axis_to_target_mm"].max(), dist.max(),
           res["depth_mm"].min(), res["depth_mm"].max())
    )


@pytest.mark.slow
def test_gap_lifts_the_coil_along_its_normal(head):
    subject, surf = head
    t = convexity_targets(subject, 10, seed=5)
    g0 = place_coils(surf, t, 0.0, CoilGeometry(gap_mm=0.0))
    g4 = place_coils(surf, t, 0.0, CoilGeometry(gap_mm=4.0))
    np.testing.assert_allclose(g4.residuals["scalp_gap_mm"], 4.0, atol=0.05)
    _, dist, _ = trimesh.proximity.closest_point(subject.skin, g4.image_from_tool[:, :3, 3])
    np.testing.assert_allclose(dist, 4.0, atol=0.5)
    np.testing.assert_allclose(g4.contact_mm, g0.contact_mm, atol=1e-6)
    np.testing.assert_allclose(g4.residuals["depth_mm"] - g0.residuals["depth_mm"], 4.0, atol=1e-6)


def test_self_rotation_turns_about_the_coil_normal(head):
    subject, surf = head
    t = convexity_targets(subject, 5, seed=7)
    a = place_coils(surf, t, 0.0)
    b = place_coils(surf, t, 30.0)
    np.testing.assert_allclose(a.image_from_tool[:, :3, 2:], b.image_from_tool[:, :3, 2:], atol=1e-12)
    np.testing.assert_allclose(a.image_from_tool[:, :3, 3], b.image_from_tool[:, :3, 3], atol=1e-12)
    rel = np.einsum("nji,njk->nik", a.image_from_tool[:, :3, :3], b.image_from_tool[:, :3, :3])
    # seen from outside (about -z_tool) the handle turned +30 deg: about +z_tool that is -30
    np.testing.assert_allclose(np.degrees(np.arctan2(rel[:, 1, 0], rel[:, 0, 0])), -30.0, atol=1e-9)
    np.testing.assert_allclose(b.residuals["angle_deg"], 30.0, atol=1e-9)


def test_bad_geometry_is_rejected():
    with pytest.raises(ValueError, match="radius"):
        CoilGeometry(radius_mm=0)
    with pytest.raises(ValueError, match="gap"):
        CoilGeometry(gap_mm=-1)
